"""File-level calibration jobs: read the captures, run the stage, write the calibration file and its
pictures.  Nothing is written unless the calibration passed its checks; the JSON is written to a
temporary name and renamed, the pictures into a temporary folder renamed onto the report folder."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from fusedge.calibrate.boards import Board, detect_board
from fusedge.errors import InputError
from fusedge.io._atomic import write_json_atomic


def read_views(paths) -> tuple[list, tuple[int, int]]:
    """Read images (grey); InputError naming the file when missing or of another size than the first."""
    from fusedge.io.images import read_image

    images, size = [], None
    for p in paths:
        img = read_image(p)
        s = (img.shape[1], img.shape[0])
        if size is not None and s != size:
            raise InputError(f"image is {s[0]}x{s[1]} px, the first was {size[0]}x{size[1]}", p)
        size = s
        images.append(img)
    if not images:
        raise InputError("no images given")
    return images, size


def write_picture_dir(folder: str | os.PathLike, pictures: dict) -> Path:
    """Write ``{name.png: BGR array}`` into ``folder`` (replaced whole: temporary folder, then rename)."""
    import cv2

    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        for name, img in pictures.items():
            ok, buf = cv2.imencode(".png", img)
            if not ok:  # pragma: no cover - OpenCV failure
                raise RuntimeError(f"PNG encoding of {name} failed")
            (tmp / name).write_bytes(buf.tobytes())
        os.chmod(tmp, 0o755)
        old = None
        if folder.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old.", dir=folder.parent))
            os.replace(folder, old / "x")
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def board_view_camera(camera, rvec, tvec):
    """``camera``'s intrinsics with a board pose (Rodrigues vector, translation) as its extrinsics."""
    import cv2

    from fusedge.geometry.camera import Camera

    return Camera.create(camera.K, camera.dist, cv2.Rodrigues(np.asarray(rvec, float))[0], np.ravel(tvec),
                         camera.image_size)


def default_report_dir(out: Path) -> Path:
    return out.parent / f"{out.stem}_views"


def calibrate_camera_files(images, board: Board, *, out=None, report_dir=None, scale=None, n_radial=None,
                           tangential=None, fix_principal_point=None, max_rms_px: float = 2.0) -> dict:
    """``fusedge calibrate camera``: detect the board in every image, calibrate, check, write.

    Returns the result dict (the calibration JSON's content plus ``out`` / ``report_dir``).
    """
    from fusedge.calibrate.camera import calibrate_camera, calibration_dict, coverage_fraction
    from fusedge.calibrate.pictures import coverage_picture, features_overlay

    paths = [Path(p) for p in images]
    imgs, size = read_views(paths)
    views = [detect_board(img, board, scale=scale, view=str(p)) for img, p in zip(imgs, paths)]
    cal = calibrate_camera(views, size, board=board, n_radial=n_radial, tangential=tangential,
                           fix_principal_point=fix_principal_point, max_rms_px=max_rms_px)
    r = calibration_dict(cal)
    r["images"] = [str(p) for p in paths]
    r["board"] = board.to_dict()
    r["detect_scale"] = [v.scale for v in views]
    r["detection_notes"] = [n for v in views for n in v.notes]
    if out is not None:
        out = Path(out)
        rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
        pics = {}
        for i, (img, v, p) in enumerate(zip(imgs, views, paths)):
            proj = board_view_camera(cal.camera, *cal.board_poses[i]).project(v.board_mm)
            pics[f"view_{i:02d}_{p.stem}.png"] = features_overlay(
                img, v.uv_px, reprojected_px=proj, label=f"{p.name}: {len(v.uv_px)} features, rms {cal.per_view_rms_px[i]:.3f} px")
        cov, counts = coverage_fraction([v.uv_px for v in views], size)
        pics["coverage.png"] = coverage_picture([v.uv_px for v in views], size, counts)
        write_picture_dir(rep, pics)
        write_json_atomic(out, r)
        r["out"], r["report_dir"] = str(out), str(rep)
    return r
