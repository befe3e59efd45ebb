"""`fusedge calibrate camera`: camera intrinsics from views of a calibration board, checked."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import calibrate_app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.errors import InputError


def _parse_pattern(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--pattern must be COLSxROWS inner corners (e.g. 9x6), got {text!r}") from None
    if a < 2 or b < 2:
        raise InputError(f"--pattern needs at least 2x2 inner corners, got {text!r}")
    return a, b


def _human(r: dict) -> str:
    K, s = r["K"], r["std"]
    lines = [
        f"camera calibration from {len(r['n_corners'])} view(s), {sum(r['n_corners'])} features: "
        f"rms {r['rms_px']:.3f} px (corner noise {r['corner_noise_px']:.3f} px), coverage {100 * r['coverage']:.0f} %",
        f"  fx {K[0][0]:.2f} +- {s['fx']:.2f} px, fy {K[1][1]:.2f} +- {s['fy']:.2f}, "
        f"cx {K[0][2]:.2f} +- {s['cx']:.2f}, cy {K[1][2]:.2f} +- {s['cy']:.2f}",
        f"  dist {', '.join(f'{v:.5g}' for v in r['dist'])}; fixed: {', '.join(r['flags']) or '-'}",
        "  per view rms px: " + ", ".join(f"{v:.3f}" for v in r["per_view_rms_px"]),
    ]
    lines += [f"  warning: {w}" for w in r["warnings"]]
    if r.get("out"):
        lines.append(f"  written: {r['out']} (pictures: {r['report_dir']})")
    return "\n".join(lines)


@calibrate_app.command("camera")
def calibrate_camera_cmd(
    images: list[Path] = typer.Argument(..., help="Views of the board (one or more; 10-20 tilted views for a full calibration)."),
    board: Path = typer.Option(None, "--board", help="Board description (TOML: checkerboard, charuco or circles)."),
    square: float = typer.Option(None, "--square-mm", help="Checkerboard shortcut without --board: side of one square (mm)."),
    pattern: str = typer.Option(None, "--pattern", help="Checkerboard shortcut: inner corners COLSxROWS (at least)."),
    out: Path = typer.Option(None, "--out", help="Write the calibration JSON here (and pictures into OUT_STEM_views/)."),
    report_dir: Path = typer.Option(None, "--report-dir", help="Folder for the per-view overlays and the coverage picture."),
    scale: float = typer.Option(None, "--detect-scale", help="Checkerboards: detect only at this image scale (default: search)."),
    radial: int = typer.Option(None, "--radial", help="Radial distortion terms 0-3 (default: 1 for < 3 views, else 2)."),
    no_tangential: bool = typer.Option(False, "--no-tangential", help="Hold p1 = p2 = 0."),
    max_rms: float = typer.Option(2.0, "--max-rms-px", help="Refuse a calibration above this reprojection rms."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Calibrate a camera from board views; writes fusedge's calibration JSON (exit 3 if it fails its checks)."""
    from fusedge.calibrate.boards import Board, read_board
    from fusedge.jobs.calibrate import calibrate_camera_files

    if board is not None:
        if square is not None or pattern is not None:
            raise InputError("give either --board or --square-mm with --pattern, not both")
        b = read_board(board)
    else:
        if square is None or pattern is None:
            raise InputError("give --board B.toml, or --square-mm and --pattern for a checkerboard")
        if not 0 < square < float("inf"):
            raise InputError(f"--square-mm must be a number > 0 (mm), got {square}")
        b = Board.checkerboard(_parse_pattern(pattern), square)
    if scale is not None and not 0 < scale <= 1:
        raise InputError(f"--detect-scale must be in (0, 1], got {scale}")
    if radial is not None and not 0 <= radial <= 3:
        raise InputError(f"--radial must be 0-3, got {radial}")
    if not max_rms > 0:
        raise InputError(f"--max-rms-px must be > 0, got {max_rms}")
    r = calibrate_camera_files(images, b, out=out, report_dir=report_dir, scale=scale, n_radial=radial,
                               tangential=False if no_tangential else None, max_rms_px=max_rms)
    emit(r, as_json, _human)
