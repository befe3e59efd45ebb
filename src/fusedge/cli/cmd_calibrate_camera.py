"""`fusedge calibrate camera`: intrinsic calibration from checkerboard photos (OpenCV)."""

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
    K = r["K"]
    return "\n".join([
        f"camera calibration from {len(r['n_corners'])} photo(s), {sum(r['n_corners'])} corners: "
        f"rms {r['rms_px']:.3f} px",
        f"  fx {K[0][0]:.2f} px (+- {r['std_fx_px']:.2f}), fy {K[1][1]:.2f} px, cx {K[0][2]:.2f}, cy {K[1][2]:.2f}",
        f"  dist {', '.join(f'{v:.5g}' for v in r['dist'])}",
        f"  board distance {', '.join(f'{v:.1f}' for v in r['board_distance_mm'])} mm; fixed: {', '.join(r['flags']) or '-'}",
        f"  written: {r['out']}" if r.get("out") else "",
    ])


@calibrate_app.command("camera")
def calibrate_camera_cmd(
    images: list[Path] = typer.Argument(..., help="Checkerboard photos (one or more)."),
    square: float = typer.Option(..., "--square-mm", help="Side of one checkerboard square (mm)."),
    pattern: str = typer.Option(..., "--pattern", help="Inner corners COLSxROWS (at least; larger boards are found)."),
    out: Path = typer.Option(None, "--out", help="Write the calibration JSON here."),
    scale: float = typer.Option(1.0, "--detect-scale", help="Detect the board on the image resized by this factor (speed)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Calibrate a camera from checkerboard photos; writes fusedge's calibration JSON."""
    import cv2

    from fusedge.io._atomic import write_json_atomic
    from fusedge.reconstruct.calibrate_camera import calibrate_camera, calibration_dict, find_board_corners

    if square <= 0:
        raise InputError(f"--square-mm must be > 0, got {square}")
    if not 0 < scale <= 1:
        raise InputError(f"--detect-scale must be in (0, 1], got {scale}")
    pat = _parse_pattern(pattern)
    boards, size = [], None
    for p in images:
        if not p.is_file():
            raise InputError("image not found", p)
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError("cannot read image", p)
        s = (img.shape[1], img.shape[0])
        if size is not None and s != size:
            raise InputError(f"image is {s[0]}x{s[1]} px, the first was {size[0]}x{size[1]}", p)
        size = s
        boards.append(find_board_corners(img, pat, square_mm=square, scale=scale))
    cal = calibrate_camera(boards, size)
    r = calibration_dict(cal)
    r["images"] = [str(p) for p in images]
    r["square_mm"] = square
    if out is not None:
        write_json_atomic(out, r)
        r["out"] = str(out)
    emit(r, as_json, _human)
