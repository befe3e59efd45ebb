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
    from fusedge.validate import out_paths

    out_paths(files=[("out", out)], folders=[("report_dir", report_dir)])  # before any work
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


def calibrate_extrinsics_files(view_dirs, camera_path, *, out=None, report_dir=None, n_bootstrap: int = 200) -> dict:
    """``fusedge calibrate extrinsics``: holes in every VIEW_DIR's cloud and image, one pose, write."""
    from fusedge.validate import out_paths

    out_paths(files=[("out", out)], folders=[("report_dir", report_dir)])  # before any work
    from fusedge.calibrate.extrinsics import calibrate_extrinsics, find_cloud_holes, find_image_holes, match_view
    from fusedge.calibrate.pictures import holes_overlay
    from fusedge.io.calibration import check_image_fits, read_calibration
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    cam = read_calibration(camera_path)
    if cam.image_size is None:
        raise InputError("the camera calibration has no image_size", camera_path)
    intr = type(cam).create(cam.K, cam.dist, image_size=cam.image_size)
    dirs = [Path(d) for d in view_dirs]
    if len(dirs) < 2:
        raise InputError(f"{len(dirs)} view folder(s) given: extrinsics need >= 2 views of the plate")
    pairs, images = [], []
    for d in dirs:
        if not d.is_dir():
            raise InputError("view folder not found", d)
        img = read_image(d / "image.png")
        check_image_fits(intr, img.shape, d / "image.png")
        cloud = read_cloud(d / "cloud.ply")
        ch = find_cloud_holes(cloud.points_mm, view=str(d))
        ih = find_image_holes(img, view=str(d))
        pairs.append(match_view(ch, ih, intr, str(d)))
        images.append(img)
    cal = calibrate_extrinsics(pairs, intr, n_bootstrap=n_bootstrap)
    r = {**cal.camera.to_dict(), "schema_version": 1, "rms_px": cal.rms_px, "residual_mm": cal.residual_mm,
         "std": cal.std, "per_view": cal.per_view, "n_pairs": cal.n_pairs,
         "max_ellipse_bias_px": cal.max_ellipse_bias_px, "warnings": cal.warnings,
         "camera_calibration": str(camera_path), "views": [str(d) for d in dirs],
         "frame": "X_cam = R X_cloud + t, mm (the 3-D sensor's frame)"}
    if out is not None:
        out = Path(out)
        rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
        pics = {f"view_{i:02d}_{d.name}.png": holes_overlay(img, p, cal.camera, label=f"{d.name}: {v['matched']} holes, "
                                                           f"rms {v['rms_px']:.3f} px")
                for i, (img, p, d, v) in enumerate(zip(images, pairs, dirs, cal.per_view))}
        write_picture_dir(rep, pics)
        write_json_atomic(out, r)
        r["out"], r["report_dir"] = str(out), str(rep)
    return r


def scan_layout(scan_dir) -> list[tuple[str, list[str]]]:
    """The view folders of a scan (sub-folders holding ``frame_*.png``, sorted) and their frames."""
    scan_dir = Path(scan_dir)
    if not scan_dir.is_dir():
        raise InputError("scan folder not found", scan_dir)
    views = [(d.name, sorted(p.name for p in d.glob("frame_*.png"))) for d in sorted(scan_dir.iterdir()) if d.is_dir()]
    views = [v for v in views if v[1]]
    if not views:
        raise InputError("no view folder with frame_*.png files", scan_dir)
    return views


def calibrate_laser_files(pose_dirs, camera_path, board: Board, *, scan_dir=None, n_frames=None, out=None,
                          report_dir=None, rotations=None, board_thickness_mm: float = 0.0) -> dict:
    """``fusedge calibrate laser``: board planes, stripe points, one moving sheet, LASER.json."""
    from fusedge.validate import out_paths

    out_paths(files=[("out", out)], folders=[("report_dir", report_dir)])  # before any work
    from fusedge.calibrate.laser import board_plane, calibrate_sheet, stripe_centres
    from fusedge.calibrate.pictures import features_overlay
    from fusedge.io.calibration import check_image_fits, read_calibration, read_json_file
    from fusedge.io.images import read_image

    cam = read_calibration(camera_path)
    if cam.image_size is None:
        raise InputError("the camera calibration has no image_size", camera_path)
    intr = type(cam).create(cam.K, cam.dist, image_size=cam.image_size)
    dirs = [Path(d) for d in pose_dirs]
    if len(dirs) < 2:
        raise InputError(f"{len(dirs)} pose folder(s) given: the laser sheet needs >= 2 board poses")
    obs, platform, pics, poses = [], None, {}, []
    for j, d in enumerate(dirs):
        meta, mp = read_json_file(d / "scan.json", "stripe frame list")
        frames = meta.get("frames") if isinstance(meta, dict) else None
        if not isinstance(frames, list) or not frames or not all(
                isinstance(f, dict) and isinstance(f.get("file"), str) and isinstance(f.get("index"), int)
                and not isinstance(f.get("index"), bool) and f["index"] >= 0 for f in frames):
            raise InputError("`frames` must list {\"file\", \"index\" >= 0} objects", mp)
        bimg = read_image(d / meta.get("board_image", "board.png"))
        check_image_fits(intr, bimg.shape, d / "board.png")
        corners = detect_board(bimg, board, view=str(d))
        plane, hull, rms = board_plane(corners, intr, offset_mm=board_thickness_mm if j == 0 else 0.0)
        if j == 0:
            platform = plane
        face = plane if j else board_plane(corners, intr)[0]
        pose_pts = []
        for f in frames:
            img = read_image(d / f["file"])
            check_image_fits(intr, img.shape, d / f["file"])
            uv = stripe_centres(img, mask_hull=hull)
            X = intr.intersect_plane(uv, face) if len(uv) else np.zeros((0, 3))
            X = X[np.all(np.isfinite(X), axis=1)]
            obs.append({"pose": str(d), "index": int(f["index"]), "points_mm": X})
            pose_pts.append(uv)
        poses.append({"pose": str(d), "board_rms_px": rms, "board_plane_cam": [*map(float, face.normal), face.d_mm],
                      "n_corners": int(len(corners.uv_px))})
        pics[f"pose_{j:02d}_{d.name}.png"] = features_overlay(
            bimg, corners.uv_px, reprojected_px=np.vstack(pose_pts) if pose_pts else None,
            label=f"{d.name}: {len(corners.uv_px)} corners, stripes green")
    sheet = calibrate_sheet(obs, platform)
    views = scan_layout(scan_dir) if scan_dir is not None else [("view0", [f"frame_{k:03d}.png" for k in range(n_frames or 1)])]
    rots = rotations or [0.0, 90.0, 180.0, 270.0]
    laser = {"kind": "sheet", "image_size": list(intr.image_size), "K": intr.K.tolist(), "dist": intr.dist.tolist(),
             "platform_plane_cam": [*map(float, platform.normal), float(platform.d_mm)],
             "views": [{"folder": name, "nominal_rotation_deg": float(rots[i % len(rots)]) if i < len(rots) else 0.0,
                        "frames": [{"file": fn, "laser_plane_cam": sheet.plane(k)} for k, fn in enumerate(frs)]}
                       for i, (name, frs) in enumerate(views)]}
    r = {"schema_version": 1, "sheet_normal_cam": sheet.normal, "d0_mm": sheet.d0_mm, "step_mm": sheet.step_mm,
         "rms_mm": sheet.rms_mm, "std": sheet.std, "per_frame": sheet.per_frame, "poses": poses,
         "warnings": sheet.warnings, "n_views": len(views), "n_frames": [len(v[1]) for v in views]}
    if out is not None:
        out = Path(out)
        write_picture_dir(Path(report_dir) if report_dir is not None else default_report_dir(out), pics)
        write_json_atomic(out, {**laser, "calibration": r})
        r["out"] = str(out)
        r["report_dir"] = str(Path(report_dir) if report_dir is not None else default_report_dir(out))
    r["laser_json"] = laser if out is None else None
    return r
