"""Calibration JSON shared by every command.

``{"image_size": [W, H], "K": 3x3, "dist": [k1, k2, p1, p2, k3], "R": 3x3, "t": [3]}`` with
``X_cam = R @ X_cloud + t`` in mm and OpenCV's distortion model (``dist`` may have 0-5 entries,
``R``/``t`` default to identity/zero); or ``{"P": 3x4}`` (optionally with ``image_size``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera
from fusedge.io._atomic import write_json_atomic


def _matrix(obj: dict, key: str, shape: tuple, path) -> np.ndarray:
    try:
        a = np.asarray(obj[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"`{key}` must be a numeric array of shape {shape}", path) from None
    if a.shape != shape:
        raise InputError(f"`{key}` must have shape {shape}, got {a.shape}", path)
    if not np.all(np.isfinite(a)):
        raise InputError(f"`{key}` contains NaN or infinite values", path)
    return a


def camera_from_dict(obj, path=None) -> Camera:
    """Validate a calibration mapping and build a :class:`Camera`; InputError on any problem."""
    if not isinstance(obj, dict):
        raise InputError("calibration must be a JSON object", path)
    size = None
    if "image_size" in obj:
        s = obj["image_size"]
        if (not isinstance(s, (list, tuple)) or len(s) != 2
                or not all(isinstance(v, (int, float)) and float(v).is_integer() and v > 0 for v in s)):
            raise InputError(f"`image_size` must be [W, H] with positive integers, got {s!r}", path)
        size = (int(s[0]), int(s[1]))
    if "P" in obj:
        P = _matrix(obj, "P", (3, 4), path)
        try:
            return Camera.from_projection_matrix(P, image_size=size)
        except ValueError as e:
            raise InputError(str(e), path) from None
    missing = [k for k in ("image_size", "K") if k not in obj]
    if missing:
        raise InputError(f"missing key(s) {', '.join(missing)} (or give a 3x4 `P`)", path)
    K = _matrix(obj, "K", (3, 3), path)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise InputError("`K` must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", path)
    dist = obj.get("dist", [])
    try:
        dist = np.asarray(dist if dist is not None else [], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise InputError("`dist` must be a list of numbers", path) from None
    if dist.size > 5:
        raise InputError(f"`dist` must have 0-5 coefficients (k1, k2, p1, p2, k3), got {dist.size}", path)
    if not np.all(np.isfinite(dist)):
        raise InputError("`dist` contains NaN or infinite values", path)
    R = _matrix(obj, "R", (3, 3), path) if "R" in obj else np.eye(3)
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InputError("`R` is not a rotation matrix (R^T R != I or det(R) < 0)", path)
    t = _matrix(obj, "t", (3,), path) if "t" in obj else np.zeros(3)
    return Camera.create(K, dist, R, t, size)


def read_json_file(path: str | os.PathLike, what: str = "calibration") -> tuple[object, Path]:
    """Parse a JSON file; InputError naming the file when it is missing, a folder, not text or bad JSON."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} file not found", p)
    if p.is_dir():
        raise InputError(f"is a directory, expected a {what} JSON file", p)
    try:
        return json.loads(p.read_text(encoding="utf-8")), p
    except UnicodeDecodeError:
        raise InputError("not a text (JSON) file", p) from None
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}", p) from None


def read_calibration(path: str | os.PathLike) -> Camera:
    """Read and validate a calibration JSON file."""
    obj, p = read_json_file(path, "calibration")
    return camera_from_dict(obj, p)


def write_calibration(path: str | os.PathLike, camera: Camera) -> Path:
    return write_json_atomic(path, camera.to_dict())


def check_image_fits(camera: Camera, image_shape: tuple, path=None) -> None:
    """The calibration's image_size must equal the image's (W, H)."""
    if camera.image_size is None:
        return
    h, w = image_shape[:2]
    if tuple(camera.image_size) != (w, h):
        raise InputError(
            f"calibration is for a {camera.image_size[0]} x {camera.image_size[1]} image, "
            f"the image is {w} x {h}", path)


def check_cloud_projects(camera: Camera, points_mm: np.ndarray, path=None, *, min_fraction: float = 0.05) -> float:
    """Check that the cloud lands in front of the camera and inside the image.

    Returns the fraction of (a subsample of) the points that project into the image; raises
    InputError naming the calibration file when it is below ``min_fraction``.
    """
    P = np.asarray(points_mm, float)
    if len(P) > 20000:
        P = P[np.linspace(0, len(P) - 1, 20000).astype(int)]
    uv, z = camera.project(P, return_depth=True)
    ok = (z > 0) & np.all(np.isfinite(uv), axis=1)
    if camera.image_size is not None:
        ok &= camera.in_image(np.nan_to_num(uv, nan=-1e9))
    frac = float(ok.mean()) if len(ok) else 0.0
    if frac < min_fraction:
        where = (f"the {camera.image_size[0]} x {camera.image_size[1]} image" if camera.image_size
                 else "front of the camera")
        raise InputError(
            f"calibration does not fit the cloud: only {100 * frac:.1f} % of the points project into {where}",
            path)
    return frac
