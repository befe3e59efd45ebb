"""3-D edge detectors of the 2018 paper on the orthographic grid.

* :func:`step_edges` — Algorithm 1: every object point whose sum of 2-D vectors to its neighbouring
  object points (within ``radius_cells``) is not zero lies on the object's border. On a grid the
  vector sum is a correlation of the object mask with the offset kernels ``dx`` and ``dy``.
* :func:`laplacian_edges` — eq. (1)-(4): the discrete Laplacian of the depth ``z = f(x, y)``;
  cells where ``|lap| > threshold_mm`` are depth edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from fusedge.edges3d._morph import erode
from fusedge.edges3d.preprocess import OrthoGrid


@dataclass(frozen=True)
class Edges3D:
    """3-D edge points.

    Attributes
    ----------
    points_mm : ndarray (N, 3)   edge points in the cloud frame
    cells : ndarray (N, 2) int   their (row, col) grid cells
    mask : ndarray (H, W) bool   edge cells
    method : str                 "step" or "laplacian"
    """

    points_mm: np.ndarray
    cells: np.ndarray
    mask: np.ndarray
    method: str


@lru_cache(maxsize=8)
def _disc_offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
    """The offset kernels (dx, dy) of the disc of ``radius`` cells (float32, read-only: cached)."""
    r = int(radius)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    inside = (dx * dx + dy * dy) <= r * r
    kx = np.where(inside, dx, 0).astype(np.float32)
    ky = np.where(inside, dy, 0).astype(np.float32)
    kx.flags.writeable = ky.flags.writeable = False
    return kx, ky


def _vector_sums(mask: np.ndarray, radius_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """The (H, W) float32 x and y sums of :func:`neighbour_vector_sum`."""
    kx, ky = _disc_offsets(radius_cells)
    m = mask.astype(np.float32)
    # filter2D computes correlation: out[i, j] = sum_k m[i + dy, j + dx] * k[dy, dx].
    sx = cv2.filter2D(m, cv2.CV_32F, kx, borderType=cv2.BORDER_CONSTANT)
    sy = cv2.filter2D(m, cv2.CV_32F, ky, borderType=cv2.BORDER_CONSTANT)
    return sx, sy


def neighbour_vector_sum(mask: np.ndarray, *, radius_cells: int = 3) -> np.ndarray:
    """(H, W, 2) sum of the vectors (dx, dy) from each cell to the object cells within the disc."""
    return np.stack(_vector_sums(mask, radius_cells), axis=-1)


def _result(grid: OrthoGrid, edge: np.ndarray, method: str) -> Edges3D:
    # (the edge cells' flat indices once, for their (row, col) and their points: np.argwhere's values)
    flat = np.flatnonzero(edge)
    rc = np.empty((len(flat), 2), np.intp)
    np.divmod(flat, edge.shape[1], out=(rc[:, 0], rc[:, 1]))
    pts = grid.xyz_mm.reshape(-1, grid.xyz_mm.shape[-1]).take(flat, axis=0)
    return Edges3D(points_mm=pts, cells=rc, mask=edge, method=method)


def step_edges(grid: OrthoGrid, object_mask: np.ndarray, *, radius_cells: int = 3,
               min_sum_fraction: float = 0.25, support_mask: np.ndarray | None = None) -> Edges3D:
    """Algorithm 1 (3-D step edge detector) on the object's cells.

    Parameters
    ----------
    object_mask : (H, W) bool
        The segmented object's cells (e.g. the plate top).
    radius_cells : int
        Neighbourhood radius, in grid cells.
    min_sum_fraction : float
        "Not equal to zero" with a tolerance: ``|sum| > min_sum_fraction * S_half`` where ``S_half``
        is the sum for a straight border (half disc, ~ 2/3 r^3). A lone missing neighbour inside the
        surface gives at most ``r`` and is not an edge.
    support_mask : (H, W) bool, optional
        The sensor's field of view; object cells whose disc leaves it are not edges (the end of the
        data is not an edge of the part).
    """
    # The mask may include filled drop-out cells (see segment_top_surface); edges are reported only
    # at cells that hold a point.
    obj = object_mask.astype(bool)
    sx, sy = _vector_sums(obj, radius_cells)
    kx, _ = _disc_offsets(radius_cells)
    s_half = float(np.clip(kx, 0, None).sum())
    thr = min_sum_fraction * s_half
    if (4 * thr).is_integer() and s_half < 2048:
        # |sum| > t as sx^2 + sy^2 > t^2 (7x cheaper than np.hypot): the sums are integers of at most
        # s_half (0/1 cells times integer offsets), so their squares' sum K is exact in float32; with
        # t a multiple of 1/4, an integer K is either t^2 or at least 1/16 from it, farther than
        # hypot's rounding can move sqrt(K) across t: the same cells (tested against np.hypot).
        sx *= sx
        sy *= sy
        sx += sy
        big = sx > thr * thr
    else:
        big = np.hypot(sx, sy) > thr
    edge = obj & grid.occupied & big
    if support_mask is not None:
        edge &= erode(support_mask, radius_cells + 1)
    return _result(grid, edge, "step")


def laplacian_edges(grid: OrthoGrid, object_mask: np.ndarray | None = None, *, threshold_mm: float = 0.5,
                    smooth: bool = True, support_mask: np.ndarray | None = None) -> Edges3D:
    """Discrete-Laplacian depth edges (eq. (4)): ``f(x+1,y)+f(x-1,y)+f(x,y+1)+f(x,y-1)-4f(x,y)``.

    Empty cells are filled with the nearest valid depth first; with ``smooth`` a 3x3 median
    suppresses depth noise. A cell on the near (object) side of a step has a positive Laplacian
    (its neighbours are deeper), so edge cells are those with ``lap > threshold_mm`` that belong to
    ``object_mask`` (all occupied cells if None).
    """
    from scipy import ndimage  # (the nearest-valid fill; the default "step" detector does without)

    z = grid.z_mm.copy()
    valid = np.isfinite(z)
    if not valid.any():
        return _result(grid, np.zeros(grid.shape, bool), "laplacian")
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    zf = z[tuple(idx)].astype(np.float32)
    if smooth:
        zf = cv2.medianBlur(zf, 3)
    k = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], np.float32)
    lap = cv2.filter2D(zf, cv2.CV_32F, k, borderType=cv2.BORDER_REPLICATE)
    obj = grid.occupied if object_mask is None else (object_mask & grid.occupied)
    # Empty cells (edge drop-outs) take the label of the valid cell they were filled from, so the
    # step inside a drop-out band is still found on the object's side.
    obj_f = obj[tuple(idx)]
    edge = obj_f & (lap > threshold_mm)
    if support_mask is not None:
        edge &= erode(support_mask, 2)
    rc = np.argwhere(edge)
    xy = grid.origin_mm + rc[:, ::-1] * grid.pitch_mm
    pts = np.column_stack([xy, zf[edge].astype(np.float64)])
    return Edges3D(points_mm=pts, cells=rc, mask=edge, method="laplacian")
