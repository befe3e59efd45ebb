"""The calibration jobs (one per ``fusedge calibrate`` command): read the captures, run the stage
(:mod:`fusedge.calibrate`, arrays and typed objects in, results out), write the calibration file and
its pictures.  Nothing is written unless the calibration passed its checks; the JSON is written to a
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


def _camera_intrinsics(camera_path):
    """The intrinsics (K, dist, image_size) of a camera calibration file; the pose it may hold is dropped."""
    from fusedge.io.calibration import read_calibration

    cam = read_calibration(camera_path)
    if cam.image_size is None:
        raise InputError("the camera calibration has no image_size", camera_path)
    return type(cam).create(cam.K, cam.dist, image_size=cam.image_size)


def calibrate_extrinsics_files(view_dirs, camera_path, *, out=None, report_dir=None, n_bootstrap: int = 200,
                               max_levels: int = 2, cloud_z: str = "auto", scale_to_mm: float = 1.0) -> dict:
    """``fusedge calibrate extrinsics``: holes in every VIEW_DIR's cloud and image, one pose, write
    (``max_levels``: the levels of a stepped plate whose holes are used, 1 = the top-most only;
    ``cloud_z``: the clouds' z towards the camera ``"up"``, away from it ``"away"``, or ``"auto"``, see
    :func:`fusedge.calibrate.extrinsics.pair_views`; ``scale_to_mm``: mm per cloud unit)."""
    from fusedge.validate import out_paths

    out_paths(files=[("out", out)], folders=[("report_dir", report_dir)])  # before any work
    from fusedge.calibrate.extrinsics import CLOUD_Z, calibrate_extrinsics_views
    from fusedge.calibrate.pictures import holes_overlay
    from fusedge.io.calibration import check_image_fits, read_json_file
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    if cloud_z not in CLOUD_Z:
        raise InputError(f"`cloud_z` must be one of {', '.join(CLOUD_Z)}, got {cloud_z!r}")
    intr = _camera_intrinsics(camera_path)
    dirs = [Path(d) for d in view_dirs]
    if len(dirs) < 2:
        raise InputError(f"{len(dirs)} view folder(s) given: extrinsics need >= 2 views of the plate")
    views, images = [], []
    for d in dirs:
        if not d.is_dir():
            raise InputError("view folder not found", d)
        img = read_image(d / "image.png")
        check_image_fits(intr, img.shape, d / "image.png")
        views.append((str(d), img, read_cloud(d / "cloud.ply", scale_to_mm=scale_to_mm).points_mm))
        images.append(img)
    cal, pairs, conv = calibrate_extrinsics_views(views, intr, max_levels=max_levels, cloud_z=cloud_z,
                                                  n_bootstrap=n_bootstrap)
    # the uncertainty `measure` propagates (io/calibration.py): the pose's, and the intrinsics' from cam.json
    cam_obj = read_json_file(camera_path, "camera calibration")[0]
    intr_unc = {k: cam_obj[k] for k in ("rms_px", "corner_noise_px", "std_fx_px", "std_fy_px") if k in cam_obj}
    r = {**cal.camera.to_dict(), "schema_version": 1, "rms_px": cal.rms_px, "residual_mm": cal.residual_mm,
         "std": cal.std, "pose_std": cal.std, "per_view": cal.per_view, "n_pairs": cal.n_pairs,
         "view_geometry": cal.geometry, "intrinsics": intr_unc,
         **({"pose_cov": cal.pose_cov.tolist(),
             "pose_cov_units": "w (rad, camera axes), d (mm): X_cam' = X_cam + w x X_cam + d"}
            if cal.pose_cov is not None else {}),
         "max_ellipse_bias_px": cal.max_ellipse_bias_px, "warnings": cal.warnings,
         "camera_calibration": str(camera_path), "views": [str(d) for d in dirs],
         "frame": "X_cam = R X_cloud + t, mm (the 3-D sensor's frame)", "cloud_z_axis": conv}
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
    from fusedge.io.calibration import check_image_fits, read_json_file
    from fusedge.io.images import read_image

    intr = _camera_intrinsics(camera_path)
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


def read_fringe_capture(view_dir) -> dict:
    """A fringe calibration view's ``capture.json``: board image, projector resolution, the frames of both
    axes (FrameSpec lists, validated as FRINGE.json's) and an optional grey ramp."""
    from fusedge.io.calibration import read_json_file
    from fusedge.reconstruct.fringe.calib import _frames, _size

    d = Path(view_dir)
    if not d.is_dir():
        raise InputError("view folder not found", d)
    obj, p = read_json_file(d / "capture.json", "fringe calibration capture")
    if not isinstance(obj, dict):
        raise InputError("must be a JSON object", p)
    res = _size(obj.get("projector_resolution"), "projector_resolution", p)
    frames = obj.get("frames")
    if not isinstance(frames, list) or not all(isinstance(f, dict) for f in frames):
        raise InputError("`frames` must be a list of objects", p)
    axes = {}
    for ax in ("x", "y"):
        lst = [f for f in frames if f.get("axis", "x") == ax]
        if not lst:
            raise InputError(f"no frames of projector axis {ax!r}: the projector needs the fringes of both axes", p)
        axes[ax] = _frames(lst, p, where=f"{ax}-axis ")
    bad = sorted({str(f.get("axis")) for f in frames} - {"x", "y"})
    if bad:
        raise InputError(f"frame `axis` must be \"x\" or \"y\", got {', '.join(bad)}", p)
    ramp = obj.get("ramp", [])
    if not isinstance(ramp, list) or not all(
            isinstance(r, dict) and isinstance(r.get("file"), str) and isinstance(r.get("level"), (int, float))
            and not isinstance(r.get("level"), bool) and 0 <= r["level"] <= 1 for r in ramp):
        raise InputError("`ramp` must list {\"file\", \"level\" in [0, 1]} objects", p)
    if ramp and len({r["level"] for r in ramp}) < 3:
        raise InputError("`ramp` needs >= 3 distinct levels", p)
    board = obj.get("board_image", "board.png")
    if not isinstance(board, str) or not board:
        raise InputError("`board_image` must be a file name", p)
    return {"dir": d, "board_image": d / board, "projector_resolution": res, "frames": axes,
            "frame_dicts": {ax: [f for f in frames if f.get("axis", "x") == ax] for ax in ("x", "y")},
            "ramp": ramp, "path": p}


def _gamma_samples(cap, coords, masks, mod, *, ramp: bool, rng, n_max: int = 4000):
    """(intensity, pattern value) samples of well-lit, unsaturated pixels for :func:`estimate_gamma`."""
    from fusedge.calibrate.fringe import pattern_values
    from fusedge.io.images import read_image

    ok = masks["x"] & masks["y"] & (mod > 20.0)
    idx = np.flatnonzero(ok.ravel())
    if idx.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    idx = rng.choice(idx, min(n_max, idx.size), replace=False)
    I, V = [], []
    if ramp:
        for r in cap["ramp"]:
            I.append(read_image(cap["dir"] / r["file"]).ravel()[idx].astype(np.float64))
            V.append(np.full(idx.size, float(r["level"])))
    else:
        for ax in ("x", "y"):
            u = coords[ax].ravel()[idx]
            specs = cap["frames"][ax]
            finest = min(f.period_px for f in specs)
            for f in specs:
                if f.period_px == finest and len({g.period_px for g in specs}) > 1:
                    continue  # the blur bends the finest profile; the coarse ones are exact
                I.append(read_image(cap["dir"] / f.file).ravel()[idx].astype(np.float64))
                V.append(pattern_values(u, f.period_px, f.shift_index, f.steps))
    I, V = np.array(I).T, np.array(V).T
    keep = (I.max(axis=1) < 250) & (I.min(axis=1) > 0)
    return I[keep], V[keep]


def _decode_fringe_view(cap, gamma, *, gamma_check: bool = True) -> dict:
    """Both axes of a calibration view decoded (``gamma``: None estimates it from the captures, a number
    is checked against them unless ``gamma_check`` is False). Returns ``coords``, ``masks``, ``mods``
    and, per axis, the ``gamma`` decoded with and the ``checks`` (:class:`GammaCheck` or None)."""
    from fusedge.reconstruct.fringe.pipeline import decode_fringes, load_stacks

    out = {k: {} for k in ("coords", "masks", "mods", "gamma", "checks")}
    for k, ax in enumerate(("x", "y")):
        stacks, sat = load_stacks(cap["dir"], cap["frames"][ax])
        dec = decode_fringes(stacks, coordinate_range_px=cap["projector_resolution"][k], gamma=gamma,
                             saturation_level=sat, gamma_check=gamma_check)
        out["coords"][ax], out["masks"][ax], out["mods"][ax] = dec.coordinate_px, dec.mask, dec.modulation
        out["gamma"][ax], out["checks"][ax] = dec.gamma, dec.gamma_check
    return out


def _board_gamma(caps, decoded, *, use_ramp: bool, rng) -> dict:
    """One projector gamma of all views (:func:`estimate_gamma` on the ramp's or the coarse fringe
    frames' samples of the decoded board pixels); refused when too few pixels or implausible."""
    from fusedge.calibrate.fringe import estimate_gamma
    from fusedge.errors import EstimationError, NothingFoundError

    I, V = [], []
    for c, d in zip(caps, decoded):
        i, v = _gamma_samples(c, d["coords"], d["masks"], d["mods"]["x"], ramp=use_ramp, rng=rng)
        if len(i):  # (a view without decoded fringes gives none; its refusal comes with its corners)
            I.append(i)
            V.append(v)
    if sum(map(len, I)) < 100:
        raise NothingFoundError("fewer than 100 well-lit, unsaturated board pixels carry decoded fringes in all "
                                "views together: gamma cannot be estimated (expose the fringes brighter, or give "
                                "--gamma)")
    fit = estimate_gamma(np.vstack(I), np.vstack(V))
    fit["source"] = "ramp" if use_ramp else "fringes"
    g = fit["gamma"]
    if not 0.5 <= g <= 4.0:
        raise EstimationError(f"projector gamma {g:.3f} from the {fit['source']} is implausible (0.5-4): "
                              f"the camera saturates or the projector's black level is not uniform")
    return fit


def _gamma_disagreements(checks) -> tuple[list, list]:
    """The (view, axis, GammaCheck) whose captures contradicted the gamma decoded with, and those whose
    captures could not check it."""
    bad = [(v, ax, ch) for v, chs in checks for ax, ch in chs.items() if ch is not None and ch.used == "captures"]
    unchecked = [(v, ax, ch) for v, chs in checks for ax, ch in chs.items()
                 if ch is not None and ch.used != "captures" and ch.reason is not None]
    return bad, unchecked


def calibrate_fringe_files(view_dirs, board: Board, *, out=None, report_dir=None, axis: str = "x", gamma="auto",
                           n_radial: int = 1, tangential: bool = False, n_bootstrap: int = 30, check_dirs=()) -> dict:
    """``fusedge calibrate fringe``: board corners, projector gamma, both axes' phases, stereo calibration,
    FRINGE.json.  ``gamma``: "auto" (from the ramp when every view has one, else from the fringes),
    None (linear) or a number.  ``check_dirs``: further views (same layout, not used for the
    calibration) whose corners are triangulated with the result (:func:`fringe_corner_check`)."""
    from fusedge.validate import out_paths

    out_paths(files=[("out", out)], folders=[("report_dir", report_dir)])  # before any work
    from fusedge.calibrate.fringe import FringeView, calibrate_fringe, projector_corners
    from fusedge.calibrate.pictures import coverage_picture, features_overlay
    from fusedge.calibrate.camera import coverage_fraction
    from fusedge.io.images import read_image

    if axis not in ("x", "y"):
        raise InputError(f"the coded axis must be x or y, got {axis!r}", "axis")
    dirs = [Path(d) for d in view_dirs]
    if len(dirs) < 3:
        raise InputError(f"{len(dirs)} view folder(s) given: the camera and the projector need >= 3 board poses")
    caps = [read_fringe_capture(d) for d in dirs]
    for c in caps[1:]:
        if c["projector_resolution"] != caps[0]["projector_resolution"]:
            raise InputError(f"projector_resolution {list(c['projector_resolution'])} differs from the first view's "
                             f"{list(caps[0]['projector_resolution'])}", c["path"])
        if [f.file for f in c["frames"][axis]] != [f.file for f in caps[0]["frames"][axis]]:
            raise InputError(f"the {axis}-axis frames differ from the first view's", c["path"])
    res = caps[0]["projector_resolution"]
    images, corners, size = [], [], None
    for c in caps:
        img = read_image(c["board_image"])
        s = (img.shape[1], img.shape[0])
        if size is not None and s != size:
            raise InputError(f"image is {s[0]}x{s[1]} px, the first view's {size[0]}x{size[1]}", c["board_image"])
        size = s
        images.append(img)
        corners.append(detect_board(img, board, view=str(c["dir"])))
    rng = np.random.default_rng(0)
    gamma_fit = None
    use_ramp = all(c["ramp"] for c in caps)
    if gamma == "auto":
        gamma_fit = _board_gamma(caps, [_decode_fringe_view(c, None) for c in caps], use_ramp=use_ramp, rng=rng)
        gamma_value = gamma_fit["gamma"]
    else:
        # a given gamma (none: linear, 1) is checked against each view's fringes, as `reconstruct
        # fringe` checks a calibration's: the board must be decoded with the gamma FRINGE.json records
        gamma_value = 1.0 if gamma is None else float(gamma)
    decoded = [_decode_fringe_view(c, gamma_value) for c in caps]
    bad, unchecked = _gamma_disagreements([(str(c["dir"]), d["checks"]) for c, d in zip(caps, decoded)])
    gamma_warnings = []
    if bad:
        views = sorted({v for v, _, _ in bad})
        est = [ch.estimate if ch.estimate is not None else 1.0 for _, _, ch in bad]
        what = (f"the board's fringes give {min(est):.3f}" + ("" if max(est) - min(est) < 5e-4 else f"-{max(est):.3f}")
                + f" ({bad[0][2].source}) in {len(views)} of {len(caps)} views")
        if gamma_fit is None:
            # the given gamma is wrong: one gamma of all views from the captures (as --gamma auto)
            given = gamma_value
            gamma_fit = _board_gamma(caps, decoded, use_ramp=use_ramp, rng=rng)
            gamma_fit["given"] = given
            gamma_value = gamma_fit["gamma"]
            gamma_warnings.append(f"the given projector gamma {given:g}{' (linear)' if given == 1 else ''} disagrees "
                                  f"with the board: {what}; calibrated "
                                  f"and recorded with the {gamma_fit['source']}'s {gamma_value:.4f} +- "
                                  f"{gamma_fit['std']:.4f}: check the projector's gamma setting")
        else:
            gamma_warnings.append(f"the {gamma_fit['source']}'s projector gamma {gamma_value:.4f} disagrees with the "
                                  f"board's fringes: {what}; calibrated and recorded with {gamma_value:.4f}")
        # every view decoded with the recorded gamma (a view decoded with its own is decoded again)
        decoded = [d if all(gd == gamma_value for gd in d["gamma"].values())
                   else _decode_fringe_view(c, gamma_value, gamma_check=False) for c, d in zip(caps, decoded)]
    elif unchecked:
        views = sorted({v for v, _, _ in unchecked})
        gamma_warnings.append(f"the projector gamma {gamma_value:g} could not be checked against the board's fringes "
                              f"in {len(views)} of {len(caps)} views: {unchecked[0][2].reason}")
    fviews = []
    for c, cr, d in zip(caps, corners, decoded):
        coords, mods = d["coords"], d["mods"]
        nx, ny = cr.grid_shape
        grid = cr.uv_px.reshape(ny, nx, 2)
        spacing = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
        P, valid = projector_corners(coords["x"], coords["y"], mods["x"], mods["y"], cr.uv_px, 0.5 * spacing)
        fviews.append(FringeView(str(c["dir"]), cr, P, valid))
    cal = calibrate_fringe(fviews, size, res, axis=axis, n_radial=n_radial, tangential=tangential,
                           n_bootstrap=n_bootstrap)
    r = {"schema_version": 1, "kind": "triangulation",
         "camera": {"image_size": list(size), "K": cal.camera.K.tolist(), "dist": cal.camera.dist.tolist()},
         "projector": {"resolution": list(res), "K": cal.projector.K.tolist(), "dist": cal.projector.dist.tolist(),
                       "R": cal.projector.R.tolist(), "t": cal.projector.t.tolist()},
         "pattern": {"axis": axis, "gamma": gamma_value},
         "frames": [{k: f[k] for k in ("file", "period_px", "steps", "shift_index")} for f in caps[0]["frame_dicts"][axis]],
         "calibration": {"rms_px": cal.rms_px, "std": cal.std, "per_view": cal.per_view,
                         "corner_distance_um": cal.corner_distance_um, "triangulation_deg": cal.triangulation_deg,
                         "baseline_mm": float(np.linalg.norm(cal.projector.center_mm)), "gamma": gamma_fit,
                         "model": {"radial": n_radial, "tangential": tangential}, "board": board.to_dict(),
                         "views": [str(d) for d in dirs], "warnings": [*cal.warnings, *gamma_warnings],
                         "frame": "camera frame, mm; X_proj = R X_cam + t"}}
    if check_dirs:
        r["calibration"]["check"] = []
        for c in fringe_corner_check(check_dirs, board, r):
            e = 1e3 * c["distance_err_mm"]
            r["calibration"]["check"].append({"view": c["view"], "corners": c["corners"],
                                              "corner_distance_rms_um": float(np.sqrt(np.mean(e ** 2))),
                                              "corner_distance_max_um": float(np.abs(e).max())})
    if out is not None:
        import cv2

        out = Path(out)
        rep = Path(report_dir) if report_dir is not None else default_report_dir(out)
        pics = {}
        for i, (img, v, d, pv) in enumerate(zip(images, fviews, dirs, cal.per_view)):
            m = v.valid
            ok, rv, tv = cv2.solvePnP(v.camera.board_mm[m], v.camera.uv_px[m], cal.camera.K, cal.camera.dist)
            proj = board_view_camera(cal.camera, rv, tv).project(v.camera.board_mm[m]) if ok else None
            pics[f"view_{i:02d}_{d.name}.png"] = features_overlay(
                img, v.camera.uv_px[m], reprojected_px=proj,
                label=f"{d.name}: {pv['corners']} corners, rms camera {pv['camera_rms_px']:.3f} / projector "
                      f"{pv['projector_rms_px']:.3f} px")
        for name, uv, sz in (("coverage.png", [v.camera.uv_px[v.valid] for v in fviews], size),
                             ("projector_coverage.png", [v.projector_uv_px[v.valid] for v in fviews], res)):
            pics[name] = coverage_picture(uv, sz, coverage_fraction(uv, sz)[1])
        write_picture_dir(rep, pics)
        write_json_atomic(out, r)
        r = {**r, "out": str(out), "report_dir": str(rep)}
    return r


def fringe_corner_check(view_dirs, board: Board, calibration: dict) -> list[dict]:
    """Board corners of further views triangulated with a FRINGE.json (as ``reconstruct fringe`` does:
    camera ray and the decoded coordinate of the coded axis) against the board's own distances.

    Returns per view ``{"view", "corners", "distance_err_mm": (n_pairs,) array}``.
    """
    from fusedge.calibrate.fringe import FringeView, corner_distance_errors, projector_corners
    from fusedge.io.images import read_image
    from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict

    cal = fringe_calibration_from_dict(calibration)
    out = []
    for d in view_dirs:
        cap = read_fringe_capture(d)
        cr = detect_board(read_image(cap["board_image"]), board, view=str(d))
        dv = _decode_fringe_view(cap, cal.gamma)
        coords, mods = dv["coords"], dv["mods"]
        nx, ny = cr.grid_shape
        spacing = float(np.median(np.linalg.norm(np.diff(cr.uv_px.reshape(ny, nx, 2), axis=1), axis=2)))
        P, valid = projector_corners(coords["x"], coords["y"], mods["x"], mods["y"], cr.uv_px, 0.5 * spacing)
        err = corner_distance_errors([FringeView(str(d), cr, P, valid)], cal.camera, cal.projector, cal.axis)[0]
        out.append({"view": str(d), "corners": int(valid.sum()), "distance_err_mm": err})
    return out
