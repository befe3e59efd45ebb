"""LASER.json: the sheet-of-light calibration of a laser-stripe scan.

General kind (default, ``"kind": "sheet"``)::

    {"image_size": [W, H], "K": 3x3, "dist": [k1, k2, p1, p2, k3],
     "platform_plane_cam": [nx, ny, nz, d],          # n . X_cam = d (mm), unit n toward the camera
     "views": [{"folder": "view0", "nominal_rotation_deg": 0,
                "frames": [{"file": "frame_000.png", "laser_plane_cam": [nx, ny, nz, d]}, ...]}, ...]}

The 2009 paper's simplified kind (``"kind": "paper2009"``, its eq. (2))::

    {"kind": "paper2009", "theta_deg": .., "beta_deg": .., "xcoeff_mm_per_px": ..,
     "ycoeff_mm_per_px": .., "scan_step_mm": .., "height_sign": -1,
     "views": [{"folder": "view0", "nominal_rotation_deg": 0, "frames": [{"file": ...}, ...]}, ...]}

where the stripe on the platform is the base line of each frame, a point ``y`` px (times
``ycoeff``) off the base line has height ``h = y tan(theta) tan(beta) / (tan(theta) + tan(beta))``,
``X = col * xcoeff`` and ``Y = frame_index * scan_step``.  ``height_sign`` says whether a raised
point moves toward smaller rows (-1, the default) or larger rows (+1).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera
from fusedge.io.calibration import camera_from_dict
from fusedge.types import Plane

KINDS = ("sheet", "paper2009")


@dataclass(frozen=True)
class LaserFrame:
    """One frame: its image file and (sheet kind) its laser plane in the camera frame."""

    path: Path
    laser_plane_cam: Plane | None = None
    index: int = 0


@dataclass(frozen=True)
class LaserView:
    folder: str
    nominal_rotation_deg: float
    frames: tuple[LaserFrame, ...]


@dataclass(frozen=True)
class LaserCalibration:
    """Validated LASER.json.

    Attributes
    ----------
    kind : {"sheet", "paper2009"}
    camera : Camera or None
        Sheet kind: intrinsics and distortion (R = I, t = 0: the camera frame is the scan frame).
    platform_plane_cam : Plane or None
        Sheet kind: the platform plane in the camera frame, unit normal toward the camera.
    paper : dict
        paper2009 kind: theta_deg, beta_deg, xcoeff_mm_per_px, ycoeff_mm_per_px, scan_step_mm,
        height_sign.
    views : tuple of LaserView
    """

    kind: str
    views: tuple[LaserView, ...]
    camera: Camera | None = None
    platform_plane_cam: Plane | None = None
    paper: dict = field(default_factory=dict)
    source: str = ""


def _plane(v, what: str, path, *, toward_origin: bool = False) -> Plane:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be [nx, ny, nz, d] numbers", path) from None
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be 4 finite numbers [nx, ny, nz, d], got {v!r}", path)
    n = a[:3]
    nn = np.linalg.norm(n)
    if nn < 1e-9:
        raise InputError(f"{what} has a zero normal", path)
    if abs(nn - 1.0) > 1e-3:
        raise InputError(f"{what} normal must be a unit vector (|n| = {nn:.6g})", path)
    n = n / nn
    d = float(a[3]) / nn
    if toward_origin and d >= 0:
        # n . X = d with the camera (origin) on the side n points to means d < 0.
        raise InputError(f"{what}: the normal must point toward the camera (need d < 0, got d = {d:g})", path)
    return Plane(normal=n, d_mm=d)


def _number(obj: dict, key: str, path, *, positive: bool = False, lo=None, hi=None) -> float:
    if key not in obj:
        raise InputError(f"missing key `{key}`", path)
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise InputError(f"`{key}` must be a finite number, got {v!r}", path)
    v = float(v)
    if positive and v <= 0:
        raise InputError(f"`{key}` must be > 0, got {v:g}", path)
    if lo is not None and not (lo < v < hi):
        raise InputError(f"`{key}` must be in ({lo}, {hi}), got {v:g}", path)
    return v


def laser_calibration_from_dict(obj, scan_dir: str | os.PathLike, path=None, *, check_files: bool = True) -> LaserCalibration:
    """Validate a LASER.json mapping; frame files are resolved against ``scan_dir``."""
    if not isinstance(obj, dict):
        raise InputError("laser calibration must be a JSON object", path)
    kind = obj.get("kind", "sheet")
    if kind not in KINDS:
        raise InputError(f"unknown `kind` {kind!r}; choose one of {', '.join(KINDS)}", path)
    scan_dir = Path(scan_dir)
    camera = platform = None
    paper: dict = {}
    if kind == "sheet":
        cam_keys = {k: obj[k] for k in ("image_size", "K", "dist") if k in obj}
        camera = camera_from_dict(cam_keys, path)
        if "platform_plane_cam" not in obj:
            raise InputError("missing key `platform_plane_cam`", path)
        platform = _plane(obj["platform_plane_cam"], "`platform_plane_cam`", path, toward_origin=True)
    else:
        paper = {
            "theta_deg": _number(obj, "theta_deg", path, lo=0, hi=90),
            "beta_deg": _number(obj, "beta_deg", path, lo=0, hi=90),
            "xcoeff_mm_per_px": _number(obj, "xcoeff_mm_per_px", path, positive=True),
            "ycoeff_mm_per_px": _number(obj, "ycoeff_mm_per_px", path, positive=True),
            "scan_step_mm": _number(obj, "scan_step_mm", path, positive=True),
            "height_sign": float(obj.get("height_sign", -1)),
        }
        if paper["height_sign"] not in (-1.0, 1.0):
            raise InputError("`height_sign` must be -1 or +1", path)
    views_raw = obj.get("views")
    if not isinstance(views_raw, list) or not views_raw:
        raise InputError("`views` must be a non-empty list", path)
    views = []
    for iv, v in enumerate(views_raw):
        where = f"views[{iv}]"
        if not isinstance(v, dict):
            raise InputError(f"{where} must be an object", path)
        folder = v.get("folder", "")
        if not isinstance(folder, str):
            raise InputError(f"{where}.folder must be a string", path)
        rot = v.get("nominal_rotation_deg", 0.0)
        if isinstance(rot, bool) or not isinstance(rot, (int, float)) or not np.isfinite(rot):
            raise InputError(f"{where}.nominal_rotation_deg must be a finite number", path)
        frames_raw = v.get("frames")
        if not isinstance(frames_raw, list) or not frames_raw:
            raise InputError(f"{where}.frames must be a non-empty list", path)
        if len(frames_raw) < 2:
            # one stripe is one profile, not a surface: the scan step, the surface between stripes
            # and the view's registration all need consecutive frames
            raise InputError(f"{where} ({folder or 'no folder'}) has 1 frame; a view needs at least 2 frames "
                             f"of the sweeping stripe", path)
        frames = []
        for jf, f in enumerate(frames_raw):
            fw = f"{where}.frames[{jf}]"
            if not isinstance(f, dict) or not isinstance(f.get("file"), str):
                raise InputError(f"{fw} must be an object with a `file` string", path)
            fp = scan_dir / folder / f["file"]
            if check_files and not fp.is_file():
                raise InputError(f"frame file listed in {fw} not found", fp)
            lp = None
            if kind == "sheet":
                if "laser_plane_cam" not in f:
                    raise InputError(f"{fw} is missing `laser_plane_cam`", path)
                lp = _plane(f["laser_plane_cam"], f"{fw}.laser_plane_cam", path)
                # The camera must not lie in the laser plane (no triangulation possible).
                if abs(lp.d_mm) < 1e-6:
                    raise InputError(f"{fw}.laser_plane_cam passes through the camera centre", path)
            frames.append(LaserFrame(path=fp, laser_plane_cam=lp, index=jf))
        views.append(LaserView(folder=folder, nominal_rotation_deg=float(rot), frames=tuple(frames)))
    return LaserCalibration(kind=kind, views=tuple(views), camera=camera, platform_plane_cam=platform,
                            paper=paper, source=str(path or ""))


def read_laser_calibration(path: str | os.PathLike, scan_dir: str | os.PathLike | None = None, *,
                           check_files: bool = True) -> LaserCalibration:
    """Read and validate LASER.json (frames resolved against ``scan_dir``, default its folder)."""
    from fusedge.io.calibration import read_json_file

    obj, p = read_json_file(path, "laser calibration")
    return laser_calibration_from_dict(obj, p.parent if scan_dir is None else scan_dir, p, check_files=check_files)


def platform_frame(platform_plane_cam: Plane) -> np.ndarray:
    """The platform frame of the issue as a 4x4 ``T_platform_from_cam``.

    Origin where the optical axis (camera z) meets the platform plane; z along the platform normal
    toward the camera; x along the camera's x axis projected onto the platform; y = z x x.
    """
    n = np.asarray(platform_plane_cam.normal, dtype=np.float64)
    d = float(platform_plane_cam.d_mm)
    if abs(n[2]) < 1e-9:
        raise InputError("the camera's optical axis is parallel to the platform plane")
    origin = np.array([0.0, 0.0, d / n[2]])
    if origin[2] <= 0:
        raise InputError("the platform plane is behind the camera")
    ex = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(ex) < 1e-6:
        raise InputError("the camera's x axis is perpendicular to the platform")
    ex /= np.linalg.norm(ex)
    ez = n
    ey = np.cross(ez, ex)
    R_cam_from_plat = np.column_stack([ex, ey, ez])
    T = np.eye(4)
    T[:3, :3] = R_cam_from_plat.T
    T[:3, 3] = -R_cam_from_plat.T @ origin
    return T
