"""The simulator's own camera model and its supersampled ray-cast renderer.

Written independently of :mod:`fusedge.geometry` on purpose: the simulator must not share code
with what it tests.

Camera model (OpenCV's, exactly): ``X_cam = R @ X + t`` (mm, ``X`` in the sensor frame); normalised
``x = X_cam[0] / X_cam[2]``, ``y = X_cam[1] / X_cam[2]``, ``r2 = x^2 + y^2``;
``x_d = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)``,
``y_d = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 y^2) + 2 p2 x y``;
pixel ``u = fx x_d + s y_d + cx``, ``v = fy y_d + cy``. Pixel centres are at integer
coordinates; pixel ``(col, row)`` spans ``[col - 0.5, col + 0.5] x [row - 0.5, row + 0.5]``.

Rendering: one ray per pixel centre, then, where the surface label changes between a pixel and
one of its 4-neighbours, ``n x n`` sub-pixel rays on a regular grid over the pixel's area, so an edge
pixel holds the area average of the radiance (anti-aliasing); then a Gaussian PSF, Gaussian + shot
noise and 8-bit quantisation (:func:`expose`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from fusedge.errors import InputError

_CHUNK = 1 << 18  # rays per intersection chunk (bounds memory, keeps arrays cache-friendly)


def rowdot(a: np.ndarray, M) -> np.ndarray:
    """``a @ M`` for a tall, skinny ``a`` (N, k) and a small ``M`` (k,) or (k, j), column by column.

    Elementwise arithmetic: BLAS matrix products on (N, 3) arrays are slow and start threads.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.ndim == 1:
        out = a[:, 0] * M[0]
        for i in range(1, M.shape[0]):
            out = out + a[:, i] * M[i]
        return out
    return np.stack([rowdot(a, M[:, j]) for j in range(M.shape[1])], axis=1)


@dataclass(frozen=True)
class SimCamera:
    """A pinhole camera with OpenCV radial/tangential distortion.

    Attributes
    ----------
    K : ndarray (3, 3)
        Intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in px.
    dist : ndarray (5,)
        ``k1, k2, p1, p2, k3`` (OpenCV order).
    R : ndarray (3, 3)
        Rotation sensor frame -> camera frame.
    t : ndarray (3,)
        Translation in mm: ``X_cam = R @ X_sensor + t``.
    image_size : (W, H)
        Image width and height in px.
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int]

    @property
    def centre_mm(self) -> np.ndarray:
        """Projection centre in the sensor frame, (3,) mm: ``-R.T @ t``."""
        return -self.R.T @ self.t

    def to_calib_dict(self) -> dict:
        """The calibration JSON object (``image_size``, ``K``, ``dist``, ``R``, ``t``)."""
        return {"image_size": [int(self.image_size[0]), int(self.image_size[1])],
                "K": self.K.tolist(), "dist": self.dist.tolist(),
                "R": self.R.tolist(), "t": self.t.tolist()}

    # -- normalised <-> pixel ------------------------------------------------------------------

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalised (N, 2) -> distorted normalised (N, 2) coordinates."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort(self, xy_d: np.ndarray, *, max_iter: int = 30, tol: float = 1e-9,
                  init: np.ndarray | None = None) -> np.ndarray:
        """Invert :meth:`distort` by Newton's method with the analytic 2x2 Jacobian.

        Newton converges quadratically: after a step of size ``delta`` the remaining error is about
        ``K delta^2`` with ``K`` ~ |d2 distort / dx2| / |d distort / dx| (< 1 for realistic lenses),
        so iterating until every step is below ``tol = 1e-9`` leaves errors at the rounding level
        (~1e-16 normalised, ~1e-12 px).

        Parameters
        ----------
        xy_d : ndarray (N, 2)
            Distorted normalised coordinates.
        init : ndarray (N, 2), optional
            Starting point, e.g. a nearby solution (default: ``xy_d`` divided by its radial factor).

        Returns
        -------
        ndarray (N, 2)
            Ideal normalised coordinates ``xy`` with ``distort(xy) == xy_d``.
        """
        k1, k2, p1, p2, k3 = self.dist
        xy_d = np.asarray(xy_d, dtype=np.float64)
        if init is None:  # one fixed-point step of the radial part: a close start
            r2d = xy_d[:, 0] ** 2 + xy_d[:, 1] ** 2
            inv = 1.0 / (1.0 + r2d * (k1 + r2d * (k2 + r2d * k3)))
            x, y = xy_d[:, 0] * inv, xy_d[:, 1] * inv
        else:
            x = np.array(init[:, 0], dtype=np.float64)
            y = np.array(init[:, 1], dtype=np.float64)
        for _ in range(max_iter):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xy_d[:, 0]
            fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - xy_d[:, 1]
            a = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            d = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * b
            dx = (d * fx - b * fy) / det
            dy = (a * fy - b * fx) / det
            x -= dx
            y -= dy
            if max(np.max(np.abs(dx), initial=0.0), np.max(np.abs(dy), initial=0.0)) < tol:
                break
        return np.stack([x, y], axis=1)

    def normalised_to_pixel(self, xy_d: np.ndarray) -> np.ndarray:
        """Distorted normalised (N, 2) -> pixel (N, 2) (x, y) = (col, row)."""
        K = self.K
        u = K[0, 0] * xy_d[:, 0] + K[0, 1] * xy_d[:, 1] + K[0, 2]
        v = K[1, 1] * xy_d[:, 1] + K[1, 2]
        return np.stack([u, v], axis=1)

    def pixel_to_normalised(self, uv_px: np.ndarray) -> np.ndarray:
        """Pixel (N, 2) -> distorted normalised (N, 2) coordinates."""
        K = self.K
        yd = (uv_px[:, 1] - K[1, 2]) / K[1, 1]
        xd = (uv_px[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        return np.stack([xd, yd], axis=1)

    # -- 3-D ------------------------------------------------------------------------------------

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Sensor-frame points (N, 3) mm -> distorted pixel coordinates (N, 2) (x, y).

        Points must lie in front of the camera (``Z_cam > 0``).
        """
        p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        pc = rowdot(p, self.R.T) + self.t
        if np.any(pc[:, 2] <= 0):
            raise InputError("point behind the camera", path="project")
        xy = pc[:, :2] / pc[:, 2:3]
        return self.normalised_to_pixel(self.distort(xy))

    def pixel_rays(self, uv_px: np.ndarray, *, init_xy: np.ndarray | None = None) -> np.ndarray:
        """Unit ray directions (N, 3) in the sensor frame through distorted pixel positions (N, 2).

        All rays start at :attr:`centre_mm`. ``init_xy`` (N, 2): optional starting point for the
        undistortion (ideal normalised coordinates of a nearby position).
        """
        xy = self.undistort(self.pixel_to_normalised(np.asarray(uv_px, dtype=np.float64)), init=init_xy)
        x, y = xy[:, 0], xy[:, 1]
        R = self.R
        inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
        return np.stack([(R[0, j] * x + R[1, j] * y + R[2, j]) * inv for j in range(3)], axis=1)


def look_at_camera(target_mm, *, distance_mm: float, tilt_deg: float, azimuth_deg: float, roll_deg: float,
                   focal_px: float, image_size: tuple[int, int], principal_offset_px=(0.0, 0.0),
                   aspect: float = 1.0, dist=(0.0, 0.0, 0.0, 0.0, 0.0)) -> SimCamera:
    """A camera whose optical axis passes through ``target_mm``, tilted from the sensor's +z axis.

    Parameters
    ----------
    target_mm : (3,)
        Point on the optical axis (sensor frame, mm), ``distance_mm`` in front of the camera.
    tilt_deg, azimuth_deg : float
        The axis is +z tilted by ``tilt_deg`` toward the direction ``azimuth_deg`` in the x-y plane.
    roll_deg : float
        Rotation of the image about the optical axis.
    focal_px : float
        ``fx``; ``fy = aspect * fx``.
    image_size : (W, H)
    principal_offset_px : (2,)
        Principal point relative to the image centre ``((W - 1) / 2, (H - 1) / 2)``.
    dist : (5,)
        ``k1, k2, p1, p2, k3``.
    """
    tl, az, ro = np.deg2rad([tilt_deg, azimuth_deg, roll_deg])
    axis = np.array([np.sin(tl) * np.cos(az), np.sin(tl) * np.sin(az), np.cos(tl)])
    xc = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
    xc /= np.linalg.norm(xc)
    yc = np.cross(axis, xc)
    xc, yc = np.cos(ro) * xc + np.sin(ro) * yc, -np.sin(ro) * xc + np.cos(ro) * yc
    R = np.stack([xc, yc, axis])
    centre = np.asarray(target_mm, float) - distance_mm * axis
    w, h = image_size
    K = np.array([[focal_px, 0.0, (w - 1) / 2 + principal_offset_px[0]],
                  [0.0, focal_px * aspect, (h - 1) / 2 + principal_offset_px[1]],
                  [0.0, 0.0, 1.0]])
    return SimCamera(K=K, dist=np.asarray(dist, float).copy(), R=R, t=-R @ centre,
                     image_size=(int(w), int(h)))


def back_project_to_plane(camera: SimCamera, uv_px: np.ndarray, normal: np.ndarray, d_mm: float) -> np.ndarray:
    """Pixel positions (N, 2) -> points (N, 3) where their rays meet the plane ``normal . X = d``."""
    dirs = camera.pixel_rays(np.asarray(uv_px, float).reshape(-1, 2))
    c = camera.centre_mm
    t = (d_mm - c @ normal) / rowdot(dirs, normal)
    return c + t[:, None] * dirs


def plane_scale_mm_per_px(camera: SimCamera, uv_px, normal, d_mm: float, basis: np.ndarray) -> np.ndarray:
    """Local scale of the image on a plane at a pixel: ``[sqrt|det J|, |J[:, 0]|, |J[:, 1]|]`` mm/px,
    with J the 2x2 Jacobian d(plane coordinates in ``basis`` (3, 2)) / d(pixel), by central
    differences of +-0.5 px."""
    p = np.asarray(uv_px, float)
    steps = np.array([[0.5, 0], [-0.5, 0], [0, 0.5], [0, -0.5]])
    q = rowdot(back_project_to_plane(camera, p[None, :] + steps, normal, d_mm), basis)
    J = np.stack([q[0] - q[1], q[2] - q[3]], axis=1)
    return np.array([np.sqrt(abs(np.linalg.det(J))), np.linalg.norm(J[:, 0]), np.linalg.norm(J[:, 1])])


def subpixel_offsets(n: int) -> np.ndarray:
    """Fixed multi-jittered ``n x n`` sample offsets (n*n, 2) over a pixel ``[-0.5, 0.5]^2``.

    One sample per cell of the ``n x n`` grid, and (n-rooks) one per row and column of the finer
    ``n^2 x n^2`` grid, using fixed permutations: a straight edge's area fraction is estimated
    to about 0.005 rms and 0.02 worst case for ``n = 16`` (a plain regular grid: 0.008 / 0.031,
    1/(2n) for axis-aligned edges). The samples' mean is exactly the pixel centre.
    """
    perm = np.random.default_rng(7)
    px, py = perm.permutation(n), perm.permutation(n)
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    x = (i + (py[j] + 0.5) / n) / n - 0.5
    y = (j + (px[i] + 0.5) / n) / n - 0.5
    return np.stack([x.ravel(), y.ravel()], axis=1)


# A scene for the renderer: ``cast(origin (3,), dirs (N, 3), filtered) -> (radiance (N,), label (N,))``.
CastFn = Callable[[np.ndarray, np.ndarray, bool], tuple[np.ndarray, np.ndarray]]


def _cast_chunked(cast: CastFn, camera: SimCamera, uv_px: np.ndarray, filtered: bool, init_xy=None):
    n = uv_px.shape[0]
    radiance = np.empty(n)
    label = np.empty(n, dtype=np.int8)
    origin = camera.centre_mm
    for s in range(0, n, _CHUNK):
        sl = slice(s, min(n, s + _CHUNK))
        dirs = camera.pixel_rays(uv_px[sl], init_xy=None if init_xy is None else init_xy[sl])
        radiance[sl], label[sl] = cast(origin, dirs, filtered)
    return radiance, label


def edge_pixel_mask(label: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels whose label differs from one of their 4-neighbours (or theirs from it).

    A straight edge that crosses a pixel's square always separates the pixel centre from one of
    its 4-neighbours' centres, so this flags every pixel an edge passes through.
    """
    lab = label.astype(np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    hi = cv2.dilate(lab, cross, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(lab, cross, borderType=cv2.BORDER_REPLICATE)
    return hi != lo


def render_radiance(cast: CastFn, camera: SimCamera, *, supersample: int = 16) -> tuple[np.ndarray, np.ndarray, int]:
    """Ray-cast an anti-aliased radiance image (grey levels, float, not yet blurred or clipped).

    Parameters
    ----------
    cast : callable
        ``cast(origin_mm (3,), dirs (N, 3), filtered) -> (radiance (N,), label (N,) int8)``;
        ``filtered=True`` asks for texture pre-filtered to the pixel footprint (one sample per
        pixel), ``False`` for the raw texture (sub-pixel samples).
    camera : SimCamera
    supersample : int
        Edge pixels get ``supersample x supersample`` rays; 1 disables anti-aliasing.

    Returns
    -------
    radiance : ndarray (H, W) float64
    label : ndarray (H, W) int8
        Surface label at each pixel centre.
    n_edge : int
        Number of supersampled pixels.
    """
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([cols.ravel(), rows.ravel()], axis=1)
    rad, lab = _cast_chunked(cast, camera, uv, True)
    radiance = rad.reshape(h, w)
    label = lab.reshape(h, w)
    if supersample <= 1:
        return radiance, label, 0
    r_idx, c_idx = np.nonzero(edge_pixel_mask(label))
    offs = subpixel_offsets(supersample)
    ns = offs.shape[0]
    per_chunk = max(1, _CHUNK // ns)
    for s in range(0, r_idx.size, per_chunk):
        rr, cc = r_idx[s:s + per_chunk], c_idx[s:s + per_chunk]
        centres = np.stack([cc, rr], axis=1).astype(np.float64)
        samples = (centres[:, None, :] + offs[None, :, :]).reshape(-1, 2)
        # start each sample's undistortion from its pixel centre's solution (2-3 Newton steps)
        xy0 = camera.undistort(camera.pixel_to_normalised(centres))
        init = (xy0[:, None, :] + (offs / np.diag(camera.K)[:2])[None, :, :]).reshape(-1, 2)
        rad_s, _ = _cast_chunked(cast, camera, samples, False, init)
        radiance[rr, cc] = rad_s.reshape(-1, ns).mean(axis=1)
    return radiance, label, int(r_idx.size)


def expose(radiance: np.ndarray, *, blur_sigma_px: float, noise_sigma_gl: float, shot_gain_gl: float,
           rng: np.random.Generator) -> np.ndarray:
    """Optics and sensor: Gaussian PSF, Gaussian read noise + shot noise, 8-bit quantisation.

    Parameters
    ----------
    radiance : ndarray (H, W) float
        Anti-aliased scene radiance in grey levels (may exceed 255: saturates after the blur).
    blur_sigma_px : float
        PSF standard deviation in px (0: none).
    noise_sigma_gl : float
        Read-noise standard deviation in grey levels.
    shot_gain_gl : float
        Shot-noise variance per grey level of signal (variance = noise_sigma^2 + gain * signal).
    rng : numpy Generator
        Source of the noise.

    Returns
    -------
    ndarray (H, W) uint8
    """
    img = np.asarray(radiance, dtype=np.float64)
    if blur_sigma_px > 0:
        ksize = 2 * int(np.ceil(4.0 * blur_sigma_px)) + 1
        img = cv2.GaussianBlur(img, (ksize, ksize), sigmaX=blur_sigma_px, sigmaY=blur_sigma_px,
                               borderType=cv2.BORDER_REFLECT)
    var = noise_sigma_gl ** 2 + shot_gain_gl * np.clip(img, 0.0, None)
    if noise_sigma_gl > 0 or shot_gain_gl > 0:
        img = img + rng.standard_normal(img.shape) * np.sqrt(var)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
