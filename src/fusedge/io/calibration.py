"""Calibration JSON shared by every command.

``{"image_size": [W, H], "K": 3x3, "dist": [k1, k2, p1, p2, k3], "R": 3x3, "t": [3]}`` with
``X_cam = R @ X_cloud + t`` in mm and OpenCV's distortion model (``dist`` may have 0-5 entries,
``R``/``t`` default to identity/zero); or ``{"P": 3x4}`` (optionally with ``image_size``).

Optional keys stating the calibration's uncertainty (written by ``fusedge calibrate camera`` and
``fusedge calibrate extrinsics``; a file without them is read as a calibration of unknown uncertainty):

``rms_px``, ``corner_noise_px``
    the camera calibration's reprojection rms and the corner detector's noise (px): their difference in
    quadrature is the lens model's residual. In a file that also states a pose uncertainty (an extrinsics
    file, whose ``rms_px`` is that of the hole centres), the intrinsics' figures are read from its
    ``intrinsics`` block instead.
``pose_cov`` (6 x 6) or ``pose_std`` (``rx_deg, ry_deg, rz_deg, tx_mm, ty_mm, tz_mm``)
    the covariance / standard deviations of a small perturbation of the pose, ``X_cam' = X_cam + w x X_cam
    + d`` (``w`` rad in the camera frame, ``d`` mm); ``pose_cov`` in rad and mm, rotation first.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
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


@dataclass(frozen=True)
class CalibratedCamera(Camera):
    """A :class:`Camera` with the uncertainty its calibration file states (None: not stated).

    lens_residual_px : the lens model's residual at a point (reprojection rms beyond the corner noise), px
    pose_cov : (6, 6) covariance of the pose perturbation ``(w rad, d mm)``, ``X_cam' = X_cam + w x X_cam + d``
    """

    lens_residual_px: float | None = None
    pose_cov: np.ndarray | None = None


POSE_STD_KEYS = ("rx_deg", "ry_deg", "rz_deg", "tx_mm", "ty_mm", "tz_mm")


def _number(obj: dict, key: str, path, where: str = "") -> float | None:
    if key not in obj or obj[key] is None:
        return None
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
        raise InputError(f"`{where}{key}` must be a non-negative number, got {v!r}", path)
    return float(v)


def calibration_uncertainty(obj: dict, path=None) -> tuple[float | None, np.ndarray | None]:
    """(lens residual px, pose covariance (6, 6)) from the optional keys of a calibration mapping."""
    cov = None
    if obj.get("pose_cov") is not None:
        cov = _matrix(obj, "pose_cov", (6, 6), path)
        if not np.allclose(cov, cov.T, atol=1e-12 * max(1.0, np.abs(cov).max())) or np.any(np.diag(cov) < 0):
            raise InputError("`pose_cov` must be a symmetric 6 x 6 covariance (non-negative diagonal)", path)
    else:
        std = obj.get("pose_std")
        if std is None and isinstance(obj.get("std"), dict) and "rx_deg" in obj["std"]:
            std = obj["std"]  # extrinsics files written before `pose_std`
        if std is not None:
            if not isinstance(std, dict) or any(k not in std for k in POSE_STD_KEYS):
                raise InputError(f"`pose_std` must hold {', '.join(POSE_STD_KEYS)}", path)
            vals = [std[k] for k in POSE_STD_KEYS]
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) or x < 0 for x in vals if x is not None):
                raise InputError(f"`pose_std` values must be non-negative numbers, got {vals!r}", path)
            v = np.array([np.nan if x is None else x for x in vals], float)
            if np.all(np.isfinite(v)):  # a bootstrap that failed writes NaN: the pose uncertainty is unknown
                v[:3] = np.radians(v[:3])
                cov = np.diag(v ** 2)
    src = obj
    if cov is not None:  # an extrinsics file: its rms_px is the hole centres'; the lens's is in `intrinsics`
        src = obj.get("intrinsics") if isinstance(obj.get("intrinsics"), dict) else {}
    where = "intrinsics." if src is not obj else ""
    rms, noise = _number(src, "rms_px", path, where), _number(src, "corner_noise_px", path, where)
    lens = None if rms is None else float(np.sqrt(max(rms * rms - (noise or 0.0) ** 2, 0.0)))
    return lens, cov


def camera_from_dict(obj, path=None) -> CalibratedCamera:
    """Validate a calibration mapping and build a :class:`CalibratedCamera` (a :class:`Camera` with the
    uncertainty the optional keys state); InputError on any problem."""
    if not isinstance(obj, dict):
        raise InputError("calibration must be a JSON object", path)
    size = None
    if "image_size" in obj:
        s = obj["image_size"]
        if (not isinstance(s, (list, tuple)) or len(s) != 2
                or not all(isinstance(v, (int, float)) and float(v).is_integer() and v > 0 for v in s)):
            raise InputError(f"`image_size` must be [W, H] with positive integers, got {s!r}", path)
        size = (int(s[0]), int(s[1]))
    lens, cov = calibration_uncertainty(obj, path)
    if "P" in obj:
        P = _matrix(obj, "P", (3, 4), path)
        try:
            c = Camera.from_projection_matrix(P, image_size=size)
        except ValueError as e:
            raise InputError(str(e), path) from None
        return CalibratedCamera(c.K, c.dist, c.R, c.t, c.image_size, lens_residual_px=lens, pose_cov=cov)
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
    c = Camera.create(K, dist, R, t, size)
    return CalibratedCamera(c.K, c.dist, c.R, c.t, c.image_size, lens_residual_px=lens, pose_cov=cov)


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


def read_calibration(path: str | os.PathLike) -> CalibratedCamera:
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
