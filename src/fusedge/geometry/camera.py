"""Pinhole camera with OpenCV's distortion model.

``X_cam = R @ X_cloud + t`` (mm); normalised ``x = X_cam[:2] / Z``; distorted
``x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + [2 p1 x y + p2 (r^2 + 2 x^2), p1 (r^2 + 2 y^2) + 2 p2 x y]``;
pixels ``uv = K @ [x_d, 1]``. Pixel centres are at integer coordinates (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from fusedge.errors import ShapeError
from fusedge.types import Plane


def _as_points(a, name: str, dim: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ShapeError(f"`{name}` must have shape (N, {dim}), got {a.shape}")
    return a


@dataclass(frozen=True)
class Camera:
    """A calibrated camera.

    Attributes
    ----------
    K : ndarray (3, 3)
        Intrinsics (fx, fy, cx, cy in px; skew allowed).
    dist : ndarray (5,)
        OpenCV distortion ``k1, k2, p1, p2, k3`` (shorter inputs are zero-padded).
    R : ndarray (3, 3), t : ndarray (3,)
        Extrinsics ``X_cam = R @ X_cloud + t`` in mm.
    image_size : (W, H) or None
        Image width and height in px, if known.
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int] | None = None

    @classmethod
    def create(cls, K, dist=(), R=None, t=None, image_size=None) -> "Camera":
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ShapeError(f"`K` must have shape (3, 3), got {K.shape}")
        d = np.zeros(5)
        dist = np.asarray(dist, dtype=np.float64).ravel()
        if dist.size > 5:
            raise ShapeError(f"`dist` must have 0-5 coefficients (k1, k2, p1, p2, k3), got {dist.size}")
        d[: dist.size] = dist
        R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64).ravel()
        if R.shape != (3, 3):
            raise ShapeError(f"`R` must have shape (3, 3), got {R.shape}")
        if t.shape != (3,):
            raise ShapeError(f"`t` must have 3 elements, got {t.shape}")
        size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        return cls(K=K, dist=d, R=R, t=t, image_size=size)

    @classmethod
    def from_projection_matrix(cls, P, image_size=None) -> "Camera":
        """Decompose a 3x4 projection matrix ``P ~ K [R | t]`` (no distortion)."""
        import cv2

        P = np.asarray(P, dtype=np.float64)
        if P.shape != (3, 4):
            raise ShapeError(f"`P` must have shape (3, 4), got {P.shape}")
        M = P[:, :3]
        if abs(np.linalg.det(M)) < 1e-12 * max(1.0, np.abs(M).max() ** 3):
            raise ShapeError("`P` is singular: its left 3x3 block has no inverse")
        K, R, C_h = cv2.decomposeProjectionMatrix(P)[:3]
        C = (C_h[:3] / C_h[3]).ravel()
        K = K / K[2, 2]
        # OpenCV may return K with negative diagonal entries; fold signs into R.
        S = np.diag(np.sign(np.diag(K)))
        K, R = K @ S, S @ R
        if np.linalg.det(R) < 0:  # P was given with a negative scale
            R = -R
        t = -R @ C
        return cls.create(K, (), R, t, image_size)

    # --- properties ---------------------------------------------------------------------
    @property
    def center_mm(self) -> np.ndarray:
        """Camera centre in the cloud frame, mm."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.c_[self.R, self.t]

    @cached_property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero (computed once per camera: every projection asks)."""
        return bool(np.any(self.dist != 0))

    @cached_property
    def max_radius_normalized(self) -> float:
        """Largest ideal normalised radius where the radial distortion is still monotonic.

        Beyond it OpenCV's polynomial folds back (points far outside the view land inside the image);
        :meth:`project` returns NaN there. Computed once per camera (a 40 k-sample scan: every
        projection asks for it).
        """
        k1, k2, _, _, k3 = self.dist
        r = np.linspace(0.0, 4.0, 40001)
        r2 = r * r
        deriv = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2 + 7 * k3 * r2 * r2 * r2
        bad = np.flatnonzero(deriv <= 0)
        return float(r[bad[0]]) if len(bad) else np.inf

    # --- projection ---------------------------------------------------------------------
    def to_camera(self, points_mm) -> np.ndarray:
        """(N, 3) cloud-frame points -> (N, 3) camera-frame points, mm."""
        X = _as_points(points_mm, "points_mm", 3)
        return X @ self.R.T + self.t

    def distort_normalized(self, xy) -> np.ndarray:
        """Apply the distortion model to (N, 2) ideal normalised coordinates."""
        xy = _as_points(xy, "xy", 2)
        out = np.empty((len(xy), 2))  # (the columns written in place: np.column_stack costs more)
        out[:, 0], out[:, 1] = self._distort_columns(xy[:, 0], xy[:, 1])
        return out

    def normalized_to_pixels(self, xy_d) -> np.ndarray:
        return self._pixels_of_columns(xy_d[:, 0], xy_d[:, 1])

    def _pixels_of_columns(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`normalized_to_pixels` of the columns ``x``, ``y``: (N, 2) pixels."""
        K = self.K
        out = np.empty((len(x), 2))
        out[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        out[:, 1] = K[1, 1] * y + K[1, 2]
        return out

    def pixels_to_normalized(self, uv_px) -> np.ndarray:
        """Distorted pixels -> distorted normalised coordinates (inverse of K only)."""
        uv = _as_points(uv_px, "uv_px", 2)
        K = self.K
        out = np.empty((len(uv), 2))
        out[:, 1] = y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        out[:, 0] = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return out

    def project(self, points_mm, *, return_depth: bool = False):
        """Project (N, 3) cloud-frame points to (N, 2) distorted pixel coordinates (x, y).

        With ``return_depth`` also returns the (N,) camera-frame depth Z in mm (points with
        Z <= 0 are behind the camera; their pixels are NaN).
        """
        X = _as_points(points_mm, "points_mm", 3)
        XR, t = X @ self.R.T, self.t
        # Column by column, on contiguous columns (the values of to_camera's ``X @ R.T + t`` and of the
        # (N, 2) expressions ``Xc[:, :2] / z[:, None]``, the row masks and distort_normalized /
        # normalized_to_pixels, whose broadcasts and strided columns cost more on ROI-sized point sets)
        z = XR[:, 2] + t[2]
        x, y = XR[:, 0] + t[0], XR[:, 1] + t[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            x /= z
            y /= z
        bad = z <= 0
        if self.has_distortion:
            rmax = self.max_radius_normalized
            if np.isfinite(rmax):
                bad |= x * x + y * y > rmax * rmax
        if bad.any():
            x[bad] = np.nan
            y[bad] = np.nan
        uv = self._pixels_of_columns(*(self._distort_columns(x, y) if self.has_distortion else (x, y)))
        return (uv, z) if return_depth else uv

    def _distort_columns(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`distort_normalized` on the columns ``x``, ``y``: the same expressions, the same values."""
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)

    def undistort_normalized(self, xy_d, *, iterations: int = 20, groups=None) -> np.ndarray:
        """Invert the distortion model: (N, 2) distorted -> ideal normalised coordinates.

        Newton's method with the analytic Jacobian; converges to ~1e-15 for any lens that
        OpenCV's model describes monotonically over the image.  ``groups`` (sizes of consecutive
        runs of the points, summing to N; e.g. the frames of a scan): each run stops iterating when
        it has converged, so that the result is bit for bit that of one call per run.
        """
        xy_d = _as_points(xy_d, "xy_d", 2)
        if not self.has_distortion:
            return xy_d.copy()
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy_d[:, 0].copy(), xy_d[:, 1].copy()
        if groups is not None:
            sizes = np.asarray(groups, dtype=np.int64).reshape(-1)
            if sizes.sum() != len(x) or np.any(sizes < 0):
                raise ValueError(f"`groups` must be run sizes summing to {len(x)}")
            starts = (np.cumsum(sizes) - sizes)[sizes > 0]  # reduceat needs non-empty runs
            sizes = sizes[sizes > 0]
            active = np.ones(len(x), dtype=bool)
        # The Newton step's terms, each product formed once and shared (in the order and grouping of
        # the written-out expressions, so the same values: e.g. 2 * x * x is (2 * x) * x in both
        # ``fx`` and ``j11``; the Jacobian is symmetric, j21 is j12), in place where a temporary is
        # not needed again. The coefficients' products are numbers, formed once.
        c2k2, c3k3, c2p1, c2p2, c6p1, c6p2 = 2 * k2, 3 * k3, 2 * p1, 2 * p2, 6 * p1, 6 * p2
        xd, yd = xy_d[:, 0], xy_d[:, 1]
        for _ in range(iterations):
            r2 = x * x
            r2 += y * y
            radial = r2 * k3
            radial += k2
            radial *= r2
            radial += k1
            radial *= r2
            radial += 1  # 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = c3k3 * r2
            dradial += c2k2
            dradial *= r2
            dradial += k1  # d radial / d r2: k1 + r2 * (2 k2 + 3 k3 r2)
            x2 = 2 * x
            y2 = 2 * y
            xx2, yy2, xy2 = x2 * x, y2 * y, x2 * y
            p1x, p2x = c2p1 * x, c2p2 * x
            # fx = x radial + 2 p1 x y + p2 (r2 + 2 x x) - x_d
            fx = x * radial
            fx += p1x * y
            t = r2 + xx2
            t *= p2
            fx += t
            fx -= xd
            # fy = y radial + p1 (r2 + 2 y y) + 2 p2 x y - y_d
            fy = y * radial
            t = r2 + yy2
            t *= p1
            fy += t
            fy += p2x * y
            fy -= yd
            # j11 = radial + 2 x x dradial + 2 p1 y + 6 p2 x, j22 = radial + 2 y y dradial + 6 p1 y + 2 p2 x
            j11 = xx2 * dradial
            j11 += radial
            j11 += c2p1 * y
            j11 += c6p2 * x
            j22 = yy2 * dradial
            j22 += radial
            j22 += c6p1 * y
            j22 += p2x
            # j12 = j21 = 2 x y dradial + 2 p1 x + 2 p2 y
            j12 = xy2 * dradial
            j12 += p1x
            j12 += c2p2 * y
            det = j11 * j22
            det -= j12 * j12
            dx = j22 * fx
            dx -= j12 * fy
            dx /= det
            dy = j11 * fy
            dy -= j12 * fx  # (-j21 fx + j11 fy: the same sum)
            dy /= det
            if groups is None:
                x -= dx
                y -= dy
                # (np.nanmax(..., initial=0.0)'s value: its maximum ignoring NaN, without its wrapper)
                np.abs(dx, out=dx)
                dx += np.abs(dy, out=dy)
                if np.fmax.reduce(dx, initial=0.0) < 1e-15:
                    break
                continue
            x -= np.where(active, dx, 0.0)  # a converged run keeps its values (x - 0.0 == x)
            y -= np.where(active, dy, 0.0)
            step = np.abs(dx) + np.abs(dy)
            step = np.maximum.reduceat(np.where(np.isnan(step), 0.0, step), starts) if len(starts) else step
            done = step < 1e-15  # per run: nanmax(..., initial=0.0) < 1e-15 of one call per run
            active &= np.repeat(~done, sizes)
            if not active.any():
                break
        return np.column_stack([x, y])

    def undistort_pixels(self, uv_px) -> np.ndarray:
        """Distorted pixels -> ideal (undistorted) pixels with the same K."""
        xy = self.undistort_normalized(self.pixels_to_normalized(uv_px))
        return self.normalized_to_pixels(xy)

    def pixel_rays(self, uv_px, *, groups=None) -> tuple[np.ndarray, np.ndarray]:
        """Back-project (N, 2) distorted pixels to rays in the cloud frame (``groups``: see
        :meth:`undistort_normalized`).

        Returns
        -------
        origin_mm : ndarray (3,)
            The camera centre in the cloud frame.
        dirs : ndarray (N, 3)
            Unit ray directions in the cloud frame.
        """
        xy = self.undistort_normalized(self.pixels_to_normalized(uv_px), groups=groups)
        d_cam = np.empty((len(xy), 3))
        d_cam[:, :2] = xy
        d_cam[:, 2] = 1.0
        d = d_cam @ self.R  # R^T d_cam for each row
        # (np.linalg.norm(d, axis=1)'s values column by column: its reduction across the 3 columns is slower;
        # each column divided by it: the values of ``d /= norm[:, None]``, without its broadcast along rows of 3)
        norm = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        for k in range(3):
            d[:, k] /= norm
        return self.center_mm, d

    def intersect_plane(self, uv_px, plane: Plane) -> np.ndarray:
        """Intersect the rays of (N, 2) distorted pixels with ``plane``: (N, 3) points, mm.

        Rays parallel to the plane (or hitting it behind the camera) give NaN.
        """
        o, d = self.pixel_rays(uv_px)
        return intersect_rays_plane(o, d, plane)

    def in_image(self, uv_px, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: pixel inside the image (needs ``image_size``)."""
        if self.image_size is None:
            raise ValueError("camera has no image_size")
        w, h = self.image_size
        u, v = uv_px[:, 0], uv_px[:, 1]
        return (u >= -0.5 + margin_px) & (u <= w - 0.5 - margin_px) & (v >= -0.5 + margin_px) & (
            v <= h - 0.5 - margin_px
        )

    def to_dict(self) -> dict:
        out = {"K": self.K.tolist(), "dist": self.dist.tolist(), "R": self.R.tolist(), "t": self.t.tolist()}
        if self.image_size is not None:
            out = {"image_size": list(self.image_size), **out}
        return out


def intersect_rays_plane(origin_mm, dirs, plane: Plane) -> np.ndarray:
    """Intersect rays ``origin + s * dirs`` (s > 0) with ``plane``; (N, 3) points or NaN."""
    o = np.asarray(origin_mm, dtype=np.float64).reshape(-1, 3)
    d = _as_points(dirs, "dirs", 3)
    n = np.asarray(plane.normal, dtype=np.float64)
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (plane.d_mm - o @ n) / denom
    bad = ~np.isfinite(s) | (s <= 0) | (np.abs(denom) < 1e-12)
    s = np.where(bad, np.nan, s)
    if len(o) != 1:
        return o + s[:, None] * d
    # (one origin: column by column, the values of ``o + s[:, None] * d`` without its broadcasts along rows of 3)
    out = np.empty(d.shape)
    for k in range(3):
        out[:, k] = o[0, k] + s * d[:, k]
    return out
