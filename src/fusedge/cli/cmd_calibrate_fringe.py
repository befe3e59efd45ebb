"""`fusedge calibrate fringe`: the camera and the projector of a fringe-projection head from board views."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import calibrate_app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.errors import InputError


def _human(r: dict) -> str:
    c, s = r["calibration"], r["calibration"]["std"]
    K, Kp = r["camera"]["K"], r["projector"]["K"]
    g = c["gamma"]
    gam = (f"gamma {g['gamma']:.4f} +- {g['std']:.4f} (from the {g['source']})" if g
           else f"gamma {r['pattern']['gamma']} (given)")
    lines = [f"camera + projector from {len(c['views'])} board views: stereo rms {c['rms_px']:.3f} px, "
             f"corner distances {c['corner_distance_um']['rms']:.1f} um rms ({c['corner_distance_um']['max']:.1f} max), {gam}",
             f"  camera    f {K[0][0]:.2f} +- {s['camera_f_px']:.2f} px, c ({K[0][2]:.2f}, {K[1][2]:.2f}), dist "
             f"{', '.join(f'{v:.4g}' for v in r['camera']['dist'])}",
             f"  projector f {Kp[0][0]:.2f} +- {s['projector_f_px']:.2f} px, c ({Kp[0][2]:.2f}, {Kp[1][2]:.2f}), dist "
             f"{', '.join(f'{v:.4g}' for v in r['projector']['dist'])}",
             f"  baseline {c['baseline_mm']:.3f} +- {s['baseline_mm']:.3f} mm, triangulation {c['triangulation_deg']:.2f} deg, "
             f"rotation std {s['rx_deg']:.4f} {s['ry_deg']:.4f} {s['rz_deg']:.4f} deg",
             "  view                          corners  camera px  projector px  corner distances um"]
    lines += [f"  {v['view'][-28:]:28s}  {v['corners']:5d}    {v['camera_rms_px']:.3f}      {v['projector_rms_px']:.3f}"
              f"         {v['corner_distance_rms_um']:.1f}" for v in c["per_view"]]
    lines.append(f"  the focal length's std moves absolute depths by {s['depth_at_working_distance_um']:.0f} um at "
                 f"{s['working_distance_mm']:.0f} mm, lengths and heights by {1e6 * s['camera_f_px'] / K[0][0]:.0f} ppm")
    lines += [f"  check {v['view'][-28:]:28s} {v['corners']:5d} corners: distances {v['corner_distance_rms_um']:.1f} um "
              f"rms, {v['corner_distance_max_um']:.1f} max" for v in c.get("check", [])]
    lines += [f"  warning: {w}" for w in c["warnings"]]
    if r.get("out"):
        lines.append(f"  written: {r['out']} (coded axis {r['pattern']['axis']}, {len(r['frames'])} frames; "
                     f"pictures: {r['report_dir']})")
    return "\n".join(lines)


@calibrate_app.command("fringe")
def calibrate_fringe_cmd(
    views: list[Path] = typer.Argument(..., help="View folders (capture.json, board.png, both axes' fringe frames), >= 3 board poses."),
    board: Path = typer.Option(..., "--board", help="Board description (TOML)."),
    out: Path = typer.Option(None, "--out", help="Write FRINGE.json here (what `reconstruct fringe` reads)."),
    axis: str = typer.Option("x", "--axis", help="Projector axis the measurement's fringes code (its frames go into FRINGE.json)."),
    gamma: str = typer.Option("auto", "--gamma", help="Projector gamma: auto (from the ramp, else from the fringes), none, or a number."),
    radial: int = typer.Option(1, "--radial", help="Radial distortion terms of both lenses, 0-3."),
    tangential: bool = typer.Option(False, "--tangential", help="Also fit p1, p2."),
    bootstrap: int = typer.Option(30, "--bootstrap", help="Bootstrap resamples of the views for the standard deviations."),
    report_dir: Path = typer.Option(None, "--report-dir", help="Folder for the per-view overlays (default OUT_STEM_views/)."),
    check: list[Path] = typer.Option([], "--check", help="A further view (same layout, not used to calibrate) whose corners are triangulated with the result; repeatable."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Calibrate a camera-projector head; writes FRINGE.json (exit 3 if not trustworthy)."""
    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import calibrate_fringe_files

    if axis not in ("x", "y"):
        raise InputError(f"--axis must be x or y, got {axis!r}")
    g = gamma.strip().lower()
    if g == "none":
        gval = None
    elif g == "auto":
        gval = "auto"
    else:
        try:
            gval = float(g)
        except ValueError:
            raise InputError(f"--gamma must be auto, none or a number, got {gamma!r}") from None
        if not 0.2 <= gval <= 5:
            raise InputError(f"--gamma must be in [0.2, 5], got {gamma}")
    if not 0 <= radial <= 3:
        raise InputError(f"--radial must be 0-3, got {radial}")
    if not 0 <= bootstrap <= 1000:
        raise InputError(f"--bootstrap must be 0-1000, got {bootstrap}")
    emit(calibrate_fringe_files(views, read_board(board), out=out, report_dir=report_dir, axis=axis, gamma=gval,
                                n_radial=radial, tangential=tangential, n_bootstrap=bootstrap, check_dirs=check), as_json, _human)
