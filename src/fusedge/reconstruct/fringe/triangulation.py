"""Phase (projector coordinate) to 3-D points.

Camera-projector triangulation (the projector as an inverse camera)
-------------------------------------------------------------------
A camera pixel's ray is ``X = Z d`` in the camera frame, ``d = (x, y, 1)`` with ``(x, y)`` the
undistorted normalised coordinates, so the ray parameter is the depth ``Z`` (mm). The decoded
phase gives the projector pixel coordinate ``u_p`` along the coded axis; the point lies on the
projector's surface of constant ``u_p``. Without projector distortion that surface is the plane
through the projector centre, and ``Z`` has a closed form; with distortion it is curved, so the
closed form only starts a Newton iteration on

    f(Z) = u_proj(R (Z d) + t) - u_p = 0,

with the analytic derivative of the projector's OpenCV projection (distortion included). Three
to four iterations reach 1e-10 px on realistic lenses.

Reference-plane phase-to-height model
-------------------------------------
Camera axis perpendicular to a flat reference plane at distance ``L``; projector pupil at the same
distance from the plane, displaced by ``D`` along the coded axis (``+x`` of the camera for
``axis = "x"``), its axis parallel to the camera's; ``s`` projector px per mm on the reference
plane. For the same camera pixel, ``du = u_object - u_reference`` gives (exactly, for that geometry)

    h = L du / (du - s D),   Z = L - h,   i.e. 1/Z = 1/L - du / (s D L),

which is Takeda's ``h = L dphi / (dphi - 2 pi f0 D)`` with ``dphi = 2 pi du / p``, ``f0 = s / p``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from fusedge.errors import ShapeError
from fusedge.geometry.camera import Camera


def camera_rays(camera: Camera, uv_px) -> np.ndarray:
    """(N, 2) distorted camera pixels -> (N, 3) rays ``(x, y, 1)`` (camera frame, Z = 1)."""
    xy = camera.undistort_normalized(camera.pixels_to_normalized(uv_px))
    return np.column_stack([xy, np.ones(len(xy))])


def _project_axis(projector: Camera, Xp: np.ndarray, axis: int):
    """Projector pixel coordinate along ``axis`` of projector-frame points and d/dXp (N, 3)."""
    K = projector.K
    k1, k2, p1, p2, k3 = projector.dist
    z = Xp[:, 2]
    x, y = Xp[:, 0] / z, Xp[:, 1] / z
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    j11 = radial + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    j12 = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    j22 = radial + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    if axis == 0:
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        du_dx = K[0, 0] * j11 + K[0, 1] * j12
        du_dy = K[0, 0] * j12 + K[0, 1] * j22
    else:
        u = K[1, 1] * yd + K[1, 2]
        du_dx = K[1, 1] * j12
        du_dy = K[1, 1] * j22
    return u, du_dx, du_dy, x, y, z


def triangulate(uv_px, coordinate_px, *, camera: Camera, projector: Camera, axis: str = "x",
                iterations: int = 5) -> np.ndarray:
    """Intersect camera rays with the projector's surfaces of constant coordinate.

    Parameters
    ----------
    uv_px : ndarray (N, 2)
        Distorted camera pixel positions (x, y).
    coordinate_px : ndarray (N,)
        Decoded projector coordinate along ``axis`` (px, pixel centres at integers).
    camera : Camera
        Camera intrinsics/distortion; its R, t are ignored (output is in the camera frame).
    projector : Camera
        Projector as an inverse camera: ``X_proj = projector.R @ X_cam + projector.t`` (mm).
    axis : "x" or "y"
    iterations : int
        Newton iterations for the projector distortion (none are run without distortion).

    Returns
    -------
    ndarray (N, 3)
        Points in the camera frame, mm; NaN where the ray misses (behind a centre, parallel).
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    c = np.asarray(coordinate_px, dtype=np.float64).ravel()
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) != len(c):
        raise ShapeError(f"`uv_px` must be (N, 2) and `coordinate_px` (N,), got {uv.shape} and {c.shape}")
    ax = 0 if axis == "x" else 1
    d = camera_rays(camera, uv)
    a = d @ projector.R.T  # X_proj = Z a + b
    b = projector.t
    K = projector.K
    # closed form for the undistorted projector (skew ignored in the start value only)
    if ax == 0:
        xt = (c - K[0, 2]) / K[0, 0]
        num, den = xt * b[2] - b[0], a[:, 0] - xt * a[:, 2]
    else:
        yt = (c - K[1, 2]) / K[1, 1]
        num, den = yt * b[2] - b[1], a[:, 1] - yt * a[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        Z = num / den
        if projector.has_distortion or (ax == 0 and K[0, 1] != 0):
            for _ in range(iterations):
                Xp = Z[:, None] * a + b
                u, du_dx, du_dy, x, y, zp = _project_axis(projector, Xp, ax)
                # d x / d Z = (a_x zp - Xp_x a_z) / zp^2, same for y
                dx = (a[:, 0] * zp - Xp[:, 0] * a[:, 2]) / (zp * zp)
                dy = (a[:, 1] * zp - Xp[:, 1] * a[:, 2]) / (zp * zp)
                step = (u - c) / (du_dx * dx + du_dy * dy)
                Z = Z - step
                if np.nanmax(np.abs(step), initial=0.0) < 1e-9:
                    break
        zp = Z * a[:, 2] + b[2]
    bad = ~np.isfinite(Z) | (Z <= 0) | ~(zp > 0)
    Z = np.where(bad, np.nan, Z)
    return Z[:, None] * d


@lru_cache(maxsize=8)
def _ray_grid_cached(key: tuple, step: int) -> np.ndarray:
    K, dist, size = np.array(key[0]).reshape(3, 3), np.array(key[1]), key[2]
    grid = _ray_grid(Camera.create(K, dist, image_size=size), step)
    grid.setflags(write=False)  # shared between calls
    return grid


def camera_ray_grid(camera: Camera, *, step: int = 8) -> np.ndarray:
    """Undistorted normalised coordinates of every pixel: (2, H, W) float32 (x plane, y plane).

    Cached per camera (K, dist, image size): repeated captures with one calibration reuse it.
    """
    key = (tuple(camera.K.ravel()), tuple(camera.dist), tuple(camera.image_size))
    return _ray_grid_cached(key, step)


def _ray_grid(camera: Camera, step: int) -> np.ndarray:
    """Undistorted normalised coordinates ``(x, y)`` of every pixel: (2, H, W) float32.

    The exact (Newton) undistortion is evaluated on a grid every ``step`` px (plus the last row and
    column) and interpolated bicubically in between: the distortion field is a smooth polynomial,
    so the interpolation error is small: <= 0.002 px at the corners for a strong lens
    (k1 = -0.15, k2 = 0.08) at step 8 (OpenCV's cubic kernel, a = -0.75, is second-order), i.e.
    < 0.1 um on the part at 0.04 mm/px (tested against the exact inverse).
    """
    import cv2

    w, h = camera.image_size
    if not camera.has_distortion:
        x = (np.arange(w) - camera.K[0, 2]) / camera.K[0, 0]
        y = (np.arange(h) - camera.K[1, 2]) / camera.K[1, 1]
        yy, xx = np.meshgrid(y, x, indexing="ij")
        xx = xx - camera.K[0, 1] * yy / camera.K[0, 0]
        return np.stack([xx, yy]).astype(np.float32)
    # a uniform grid from -step to beyond the last pixel (bicubic needs one extra node each side)
    nx, ny = int(np.ceil((w - 1) / step)) + 1, int(np.ceil((h - 1) / step)) + 1
    gx = step * np.arange(nx + 3, dtype=np.float64) - step
    gy = step * np.arange(ny + 3, dtype=np.float64) - step
    GX, GY = np.meshgrid(gx, gy)
    xy = camera.undistort_normalized(camera.pixels_to_normalized(np.column_stack([GX.ravel(), GY.ravel()])))
    # interpolate the correction (ideal - distorted normalised), which is small and smooth
    dist_n = camera.pixels_to_normalized(np.column_stack([GX.ravel(), GY.ravel()]))
    corr = (xy - dist_n).reshape(len(gy), len(gx), 2).astype(np.float32)
    # the maps are separable: one row / one column broadcast (float32, as remap takes them)
    mx = np.ascontiguousarray(np.broadcast_to(((np.arange(w) + step) / step).astype(np.float32), (h, w)))
    my = np.ascontiguousarray(np.broadcast_to(((np.arange(h) + step) / step).astype(np.float32)[:, None], (h, w)))
    cx = cv2.remap(corr[:, :, 0], mx, my, cv2.INTER_CUBIC)
    cy = cv2.remap(corr[:, :, 1], mx, my, cv2.INTER_CUBIC)
    K = camera.K
    y = ((np.arange(h) - K[1, 2]) / K[1, 1])[:, None]
    x = ((np.arange(w) - K[0, 2]) / K[0, 0])[None, :]
    out = np.empty((2, h, w), np.float32)
    out[0] = (x - K[0, 1] * y / K[0, 0]) + cx
    out[1] = y + cy
    return out


def triangulate_fast(x, y, coordinate_px, *, projector: Camera, axis: str = "x", iterations: int = 3) -> np.ndarray:
    """Float32 version of :func:`triangulate` for whole images: depth Z from rays ``(x, y, 1)``.

    Parameters
    ----------
    x, y : ndarray float32, any shape (e.g. (H, W) planes of :func:`camera_ray_grid`)
        Undistorted normalised camera coordinates.
    coordinate_px : ndarray, same shape
        Projector coordinate along ``axis`` (NaN gives NaN).

    Returns
    -------
    ndarray float32, same shape
        Depth Z (mm); NaN where the ray misses. Float32 round-off is ~1e-4 mm at 200 mm in the
        worst case; three Newton steps from the distortion-free closed form reach that floor for
        projector distortion up to |k1| ~ 0.1 (tested against the float64 :func:`triangulate`).

    The pixels are processed in blocks of ``_BLOCK`` (their ~30 temporaries stay in the CPU cache
    instead of streaming whole-image arrays through memory), on two threads (NumPy releases the
    GIL in its loops); each block runs its own Newton steps to the same convergence test.
    """
    f32 = np.float32
    c = np.asarray(coordinate_px, f32)
    shape = c.shape
    x = np.ascontiguousarray(np.broadcast_to(np.asarray(x, f32), shape)).reshape(-1)
    y = np.ascontiguousarray(np.broadcast_to(np.asarray(y, f32), shape)).reshape(-1)
    c = np.ascontiguousarray(c).reshape(-1)
    out = np.empty(c.size, f32)
    blocks = [slice(a, min(a + _BLOCK, c.size)) for a in range(0, c.size, _BLOCK)]

    def one(sl):
        out[sl] = _triangulate_block(x[sl], y[sl], c[sl], projector, axis, iterations)

    if len(blocks) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=2) as ex:
            list(ex.map(one, blocks))
    else:
        for sl in blocks:
            one(sl)
    return out.reshape(shape)


#: Pixels per block of :func:`triangulate_fast` (64 K float32: 256 KB per temporary).
_BLOCK = 1 << 16


def _triangulate_block(x, y, c, projector: Camera, axis: str, iterations: int) -> np.ndarray:
    """:func:`triangulate_fast` on 1-D float32 arrays."""
    f32 = np.float32
    R = projector.R.astype(f32)
    b = projector.t.astype(f32)
    K = projector.K
    ax = 0 if axis == "x" else 1
    a0 = R[0, 0] * x + R[0, 1] * y + R[0, 2]
    a1 = R[1, 0] * x + R[1, 1] * y + R[1, 2]
    a2 = R[2, 0] * x + R[2, 1] * y + R[2, 2]
    if ax == 0:
        xt = (c - f32(K[0, 2])) * f32(1 / K[0, 0])
        Z = (xt * b[2] - b[0]) / (a0 - xt * a2)
    else:
        yt = (c - f32(K[1, 2])) * f32(1 / K[1, 1])
        Z = (yt * b[2] - b[1]) / (a1 - yt * a2)
    if projector.has_distortion or K[0, 1] != 0:
        # Newton on f(Z) = u_proj(Z) - u_measured with the analytic derivative (distortion
        # included), from the distortion-free closed form; ~50 operations per pixel per step.
        k1, k2, p1, p2, k3 = (f32(v) for v in projector.dist)
        fx, s_, cx, fy, cy = (f32(K[0, 0]), f32(K[0, 1]), f32(K[0, 2]), f32(K[1, 1]), f32(K[1, 2]))
        tangential = p1 != 0 or p2 != 0
        for _ in range(iterations):
            iz = f32(1) / (Z * a2 + b[2])
            xn = (Z * a0 + b[0]) * iz
            yn = (Z * a1 + b[1]) * iz
            r2 = xn * xn + yn * yn
            radial = f32(1) + r2 * (k1 + r2 * (k2 + r2 * k3))
            if ax == 0 or s_ != 0:
                xd = xn * radial
                yd = yn * radial
                if tangential:
                    xd += f32(2) * p1 * xn * yn + p2 * (r2 + f32(2) * xn * xn)
                    yd += p1 * (r2 + f32(2) * yn * yn) + f32(2) * p2 * xn * yn
            else:
                yd = yn * radial
                if tangential:
                    yd += p1 * (r2 + f32(2) * yn * yn) + f32(2) * p2 * xn * yn
            u = (fx * xd + s_ * yd + cx) if ax == 0 else (fy * yd + cy)
            dx = (a0 - xn * a2) * iz  # d xn / dZ
            dy = (a1 - yn * a2) * iz
            drad = k1 + r2 * (f32(2) * k2 + f32(3) * k3 * r2)
            j12 = f32(2) * xn * yn * drad + f32(2) * p1 * xn + f32(2) * p2 * yn
            if ax == 0:
                j11 = radial + f32(2) * xn * xn * drad + f32(2) * p1 * yn + f32(6) * p2 * xn
                du = fx * (j11 * dx + j12 * dy)
                if s_ != 0:
                    j22 = radial + f32(2) * yn * yn * drad + f32(6) * p1 * yn + f32(2) * p2 * xn
                    du = du + s_ * (j12 * dx + j22 * dy)
            else:
                j22 = radial + f32(2) * yn * yn * drad + f32(6) * p1 * yn + f32(2) * p2 * xn
                du = fy * (j12 * dx + j22 * dy)
            step = (u - c) / du
            Z = Z - step
            # quadratic convergence: the error left after a step of size e is ~ e^2 / (2 Z) < 1e-8 mm
            # once e < 1e-3 mm, so further steps cannot change anything
            if np.nanmax(np.abs(step), initial=0.0) < 1e-3:
                break
    with np.errstate(invalid="ignore"):
        bad = ~(Z > 0) | ~(Z * a2 + b[2] > 0)
    Z[bad] = np.nan
    return Z


def depth_from_reference(coordinate_px, reference_px, *, distance_mm: float, baseline_mm: float,
                         projector_px_per_mm: float) -> np.ndarray:
    """Reference-plane model: depth Z (mm) from object and reference projector coordinates.

    ``1/Z = 1/L - (u_obj - u_ref) / (s D L)``; see the module docstring. Same-shape arrays.
    """
    du = np.asarray(coordinate_px, np.float64) - np.asarray(reference_px, np.float64)
    L, D, s = float(distance_mm), float(baseline_mm), float(projector_px_per_mm)
    with np.errstate(divide="ignore", invalid="ignore"):
        Z = 1.0 / (1.0 / L - du / (s * D * L))
    return np.where(Z > 0, Z, np.nan)


def points_from_depth(camera: Camera, uv_px, depth_mm) -> np.ndarray:
    """(N, 3) camera-frame points ``Z (x, y, 1)`` for distorted pixels with depth Z (mm)."""
    return np.asarray(depth_mm, np.float64).ravel()[:, None] * camera_rays(camera, uv_px)
