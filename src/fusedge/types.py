"""Small frozen data types shared by the stages.

Conventions: images are (H, W) arrays indexed [row, col]; pixel points are (N, 2) float64
(x, y) = (col, row) with integers at pixel centres; 3-D points are (N, 3) float64 in mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Version of every result dict's schema (``result.json``, ``repeat.json``, the ``--json`` outputs).
SCHEMA_VERSION = 1


def rc_to_uv(rc_px: np.ndarray) -> np.ndarray:
    """(N, 2) (row, col) -> (N, 2) (x, y) = (col, row)."""
    rc_px = np.asarray(rc_px, dtype=np.float64)
    return rc_px[:, ::-1].copy()


def uv_to_rc(uv_px: np.ndarray) -> np.ndarray:
    """(N, 2) (x, y) = (col, row) -> (N, 2) (row, col)."""
    uv_px = np.asarray(uv_px, dtype=np.float64)
    return uv_px[:, ::-1].copy()


@dataclass(frozen=True)
class PointCloud:
    """A point cloud in mm.

    Attributes
    ----------
    points_mm : ndarray of shape (N, 3)
        Finite points, float64, in the file's frame (mm).
    grid_shape : tuple (H, W) or None
        For an organised cloud, the grid it came on.
    grid_index : ndarray of shape (N,) or None
        For an organised cloud, the flat index ``row * W + col`` of each point in that grid
        (missing grid cells are simply absent).
    source : str
        Where it came from (file name), for messages.
    quality : dict or None
        ``{name: (N,)}``: a per-point quality read with the points (PLY ``sigma_mm`` of a fringe
        cloud, ``residual_mm`` of a laser cloud, in mm; NaN = unknown), one value per point.
    """

    points_mm: np.ndarray
    grid_shape: tuple[int, int] | None = None
    grid_index: np.ndarray | None = None
    source: str = ""
    quality: dict | None = None

    @property
    def n_points(self) -> int:
        return int(self.points_mm.shape[0])

    @property
    def is_organised(self) -> bool:
        return self.grid_shape is not None

    def grid_xyz(self) -> np.ndarray:
        """Organised clouds only: (H, W, 3) array with NaN where no point."""
        if self.grid_shape is None or self.grid_index is None:
            raise ValueError("cloud is not organised")
        h, w = self.grid_shape
        out = np.full((h * w, 3), np.nan)
        out[self.grid_index] = self.points_mm
        return out.reshape(h, w, 3)


@dataclass(frozen=True)
class Plane:
    """Plane n . X = d, unit normal n (3,), offset d in mm."""

    normal: np.ndarray
    d_mm: float
    rms_mm: float = 0.0
    n_inliers: int = 0
    inlier_mask: np.ndarray | None = field(default=None, repr=False)

    def signed_distance_mm(self, points_mm: np.ndarray) -> np.ndarray:
        return np.asarray(points_mm, dtype=np.float64) @ self.normal - self.d_mm
