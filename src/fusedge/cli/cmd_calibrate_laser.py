"""`fusedge calibrate laser`: the laser sheet and the scan step from stripe images on a flat board."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import calibrate_app
from fusedge.cli._common import JSON_OPTION, emit


def _human(r: dict) -> str:
    n, s = r["sheet_normal_cam"], r["std"]
    lines = [f"laser sheet from {len(r['poses'])} board poses, {len(r['per_frame'])} stripe frames: rms {1000 * r['rms_mm']:.1f} um",
             f"  normal ({n[0]:.5f}, {n[1]:.5f}, {n[2]:.5f}) +- {s['normal_deg']:.4f} deg, d0 {r['d0_mm']:.4f} +- "
             f"{s['d0_mm']:.4f} mm, step {r['step_mm']:.5f} +- {s['step_mm']:.5f} mm per frame",
             "  pose / frame                      points   rms um"]
    lines += [f"  {v['pose'][-26:]:26s} {v['index']:5d}  {v['n_points']:6d}   {1000 * v['rms_mm']:.1f}" for v in r["per_frame"]]
    lines += [f"  warning: {w}" for w in r["warnings"]]
    if r.get("out"):
        lines.append(f"  written: {r['out']} ({r['n_views']} view(s), frames {r['n_frames']}; pictures: {r['report_dir']})")
    return "\n".join(lines)


@calibrate_app.command("laser")
def calibrate_laser_cmd(
    poses: list[Path] = typer.Argument(..., help="Board pose folders (board.png, stripe frames, scan.json); the first lies on the platform."),
    camera: Path = typer.Option(..., "--camera", help="Camera intrinsics (calibration JSON)."),
    board: Path = typer.Option(..., "--board", help="Board description (TOML)."),
    out: Path = typer.Option(None, "--out", help="Write LASER.json here."),
    scan: Path = typer.Option(None, "--scan", help="The scan the LASER.json is for (its view folders and frame_*.png)."),
    frames: int = typer.Option(None, "--frames", help="Without --scan: frames of one view folder `view0`."),
    rotations: str = typer.Option("0,90,180,270", "--rotations", help="Nominal rotation of each view (deg), comma-separated."),
    thickness: float = typer.Option(0.0, "--board-thickness-mm", help="Board thickness on the platform (mm)."),
    report_dir: Path = typer.Option(None, "--report-dir", help="Folder for the per-pose pictures."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Calibrate a laser-stripe scanner's sheet and scan step; writes LASER.json (sheet kind)."""
    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import calibrate_laser_files
    from fusedge.errors import InputError

    try:
        rots = [float(v) for v in rotations.split(",")]
    except ValueError:
        raise InputError(f"--rotations must be comma-separated numbers, got {rotations!r}") from None
    if scan is None and (frames is None or frames < 1):
        raise InputError("give --scan SCAN_DIR, or --frames N for one view folder")
    if not 0 <= thickness < 50:
        raise InputError(f"--board-thickness-mm must be in [0, 50), got {thickness}")
    r = calibrate_laser_files(poses, camera, read_board(board), scan_dir=scan, n_frames=frames, out=out,
                              report_dir=report_dir, rotations=rots, board_thickness_mm=thickness)
    r.pop("laser_json", None) if not as_json else None
    emit(r, as_json, _human)
