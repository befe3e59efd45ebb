"""Triangulation of stripe centres to 3-D points.

* Sheet of light: the ray of every stripe pixel (``Camera.pixel_rays``, distortion undone) is
  intersected with the frame's laser plane (camera frame); the points are then expressed in the
  platform frame (:func:`fusedge.reconstruct.laser.calib.platform_frame`).
* The 2009 paper's eq. (2): ``h = y tan(theta) tan(beta) / (tan(theta) + tan(beta))`` with ``y`` the
  distance (mm, ``ycoeff`` times px) between the stripe on the object and the base line, the
  stripe on the platform of the same frame.
"""

from __future__ import annotations

import numpy as np

from fusedge.errors import EstimationError
from fusedge.geometry.camera import Camera, intersect_rays_plane
from fusedge.geometry.transforms import apply_transform
from fusedge.types import Plane


def triangulate_sheet(uv_px: np.ndarray, camera: Camera, laser_plane_cam: Plane,
                      T_platform_from_cam: np.ndarray | None = None) -> np.ndarray:
    """Ray / laser-plane intersection.

    Parameters
    ----------
    uv_px : ndarray (N, 2)
        Distorted stripe centres (x, y) px.
    camera : Camera
        Intrinsics + distortion; its extrinsics define the frame of ``laser_plane_cam`` (normally
        R = I, t = 0: the camera frame).
    laser_plane_cam : Plane
    T_platform_from_cam : ndarray (4, 4), optional
        If given, the points are returned in the platform frame.

    Returns
    -------
    points_mm : ndarray (N, 3)
        NaN rows where a ray misses the plane (parallel or behind the camera).
    """
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros((0, 3))
    o, d = camera.pixel_rays(uv)
    X = intersect_rays_plane(o, d, laser_plane_cam)
    if T_platform_from_cam is not None:
        X = apply_transform(T_platform_from_cam, X)
    return X


def triangulate_sheet_frames(uv_px: list, camera: Camera, laser_planes_cam: list,
                             T_platform_from_cam: np.ndarray | None = None) -> list:
    """:func:`triangulate_sheet` of many frames at once (a view's): ``uv_px[j]`` (N_j, 2) the centres of
    frame j, ``laser_planes_cam[j]`` its plane; returns the list of (N_j, 3) points, bit for bit
    those of one :func:`triangulate_sheet` call per frame (the distortion is undone for all the
    frames in one vectorised pass, each frame's Newton iterations stopping as they would alone)."""
    uvs = [np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in uv_px]
    if len(uvs) != len(laser_planes_cam):
        raise ValueError(f"{len(uvs)} frames of stripe centres, {len(laser_planes_cam)} laser planes")
    sizes = [len(u) for u in uvs]
    if sum(sizes) == 0:
        return [np.zeros((0, 3)) for _ in uvs]
    o, d = camera.pixel_rays(np.vstack(uvs), groups=sizes)
    ends = np.cumsum(sizes)
    X = [intersect_rays_plane(o, d[e - n:e], plane) if n else np.zeros((0, 3))
         for n, e, plane in zip(sizes, ends, laser_planes_cam)]
    if T_platform_from_cam is not None:
        X = np.split(apply_transform(T_platform_from_cam, np.vstack(X)), ends[:-1])
    return X


def paper_height_mm(y_mm, theta_deg: float, beta_deg: float) -> np.ndarray:
    """The paper's eq. (2): height from the stripe displacement ``y_mm`` (mm on the platform)."""
    tt, tb = np.tan(np.radians(theta_deg)), np.tan(np.radians(beta_deg))
    return np.asarray(y_mm, dtype=np.float64) * tt * tb / (tt + tb)


def fit_base_line(uv_px: np.ndarray, *, edge_fraction: float = 0.12, threshold_px: float = 1.5) -> np.ndarray:
    """Base line ``row = a * col + b`` of a frame: the stripe on the platform.

    The platform shows at both ends of the stripe (the paper: "part of the laser stripe falls on both
    sides of the object on the platform"); a line is fitted to the first and last ``edge_fraction``
    of the detected columns, then refitted to every centre within ``threshold_px`` of it.

    Returns
    -------
    ndarray (2,) : (a, b)
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    if len(uv) < 4:
        raise EstimationError(f"too few stripe points ({len(uv)}) to find the base line")
    c = uv[:, 0]
    lo, hi = np.quantile(c, [edge_fraction, 1 - edge_fraction])
    sel = (c <= lo) | (c >= hi)
    if sel.sum() < 2 or np.ptp(c[sel]) == 0:
        raise EstimationError("cannot find the base line: the stripe does not reach the platform on both sides")
    ab = np.polyfit(c[sel], uv[sel, 1], 1)
    for _ in range(3):
        res = uv[:, 1] - np.polyval(ab, c)
        inl = np.abs(res) <= threshold_px
        inl &= sel | inl
        if inl.sum() < 2:
            break
        ab = np.polyfit(c[inl], uv[inl, 1], 1)
    return ab


def triangulate_paper(uv_px: np.ndarray, frame_index: int, paper: dict) -> np.ndarray:
    """The paper's simplified triangulation (eq. (2)) of one frame.

    ``X = col * xcoeff``, ``Y = frame_index * scan_step``, ``Z = h`` from eq. (2) with
    ``y = height_sign * (row - base_row) * ycoeff`` (positive for raised points).

    Returns
    -------
    points_mm : ndarray (N, 3)
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    if len(uv) == 0:
        return np.zeros((0, 3))
    ab = fit_base_line(uv)
    dy_px = uv[:, 1] - np.polyval(ab, uv[:, 0])  # + toward larger rows
    # height_sign = -1: raised points move to smaller rows, so y = -dy is positive for them.
    y_mm = paper["height_sign"] * dy_px * paper["ycoeff_mm_per_px"]
    h = paper_height_mm(y_mm, paper["theta_deg"], paper["beta_deg"])
    X = uv[:, 0] * paper["xcoeff_mm_per_px"]
    Y = np.full(len(uv), frame_index * paper["scan_step_mm"])
    return np.column_stack([X, Y, h])
