"""Integration of registered views (the paper's section II.D) and the edges of the model.

Platform removal, detection and merging of overlapping points (no duplicated surface), surface
fitting on a regular grid by cubic interpolation on a Delaunay triangulation (SciPy's ``griddata``
"cubic" = Clough-Tocher, the same as MATLAB's ``griddata`` of the paper), a 5 x 5 median filter,
a triangle mesh from the height map, and the LoG edge map of the model's depth.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.interpolate import CloughTocher2DInterpolator
from scipy.spatial import cKDTree

from fusedge.errors import EstimationError, ShapeError


def remove_platform(points_mm, *, threshold_mm: float = 1.0) -> np.ndarray:
    """(N,) bool mask of the object points: height above the platform (z) > ``threshold_mm``."""
    P = np.asarray(points_mm, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ShapeError(f"`points_mm` must have shape (N, 3), got {P.shape}")
    return P[:, 2] > threshold_mm


def drop_small_clusters(points_mm, *, cell_mm: float = 1.0, min_fraction: float = 0.05,
                        bridge_mm: float = 8.0) -> np.ndarray:
    """(N,) bool mask keeping the points of the large connected parts of a view.

    The points are binned on an xy grid of ``cell_mm`` cells; 8-connected groups of occupied cells
    with fewer points than ``min_fraction`` of the largest group are stray (a reflection taken for
    the stripe where the stripe itself is shadowed, a few speckle columns) and dropped.  Gaps up to
    ``bridge_mm`` (several stripe steps: a stripe missing at an edge) do not separate groups.
    """
    P = np.asarray(points_mm, dtype=np.float64)
    if len(P) == 0:
        return np.zeros(0, dtype=bool)
    ij = np.floor((P[:, :2] - P[:, :2].min(0)) / cell_mm).astype(np.int64)
    h, w = ij[:, 1].max() + 1, ij[:, 0].max() + 1
    occ = np.zeros((h, w), dtype=bool)
    occ[ij[:, 1], ij[:, 0]] = True
    # Dilate across the gaps between stripes so that one face is one group.
    r = max(1, int(np.ceil(bridge_mm / cell_mm / 2)))
    closed = ndimage.binary_dilation(occ, structure=np.ones((2 * r + 1, 2 * r + 1), bool))
    lab, n = ndimage.label(closed, structure=np.ones((3, 3), bool))
    if n <= 1:
        return np.ones(len(P), dtype=bool)
    pl = lab[ij[:, 1], ij[:, 0]]
    counts = np.bincount(pl, minlength=n + 1)
    counts[0] = 0
    return counts[pl] >= min_fraction * counts.max()


@dataclass(frozen=True)
class MergeResult:
    """Merged cloud.

    Attributes
    ----------
    points_mm : ndarray (M, 3)
    view_index : ndarray (M,) of int
        The first view that saw each merged point.
    n_overlap : int
        Points of later views that fell on an earlier view's surface and were merged into it.
    """

    points_mm: np.ndarray
    view_index: np.ndarray
    n_overlap: int


def merge_views(views_mm: list[np.ndarray], *, radius_mm: float = 0.25) -> MergeResult:
    """Merge registered views: a point of view k closer than ``radius_mm`` to a point already in the
    model is an overlap -- the pair is replaced by its mean (running average); other points are added.
    """
    acc = None
    cnt = None
    vidx = None
    n_overlap = 0
    for k, V in enumerate(views_mm):
        V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
        if acc is None:
            acc, cnt, vidx = V.copy(), np.ones(len(V)), np.full(len(V), k)
            continue
        if len(V) == 0:
            continue
        # (sliding-midpoint splits, uncompacted: 2-3x faster to build and faster to query than the
        # median-balanced tree, the same nearest neighbours; queried by 2 threads, SciPy splits
        # the queries)
        tree = cKDTree(acc, balanced_tree=False, compact_nodes=False)
        d, nn = tree.query(V, distance_upper_bound=radius_mm, workers=2)
        hit = np.isfinite(d)
        # Several new points may hit the same old one: average them all into it (the sums in the
        # points' order, as np.add.at adds them, by one bincount per coordinate).
        tgt = nn[hit]
        Vh = V[hit]
        add = np.column_stack([np.bincount(tgt, weights=Vh[:, i], minlength=len(acc)) for i in range(3)])
        c_add = np.bincount(tgt, minlength=len(acc)).astype(np.float64)
        acc = (acc * cnt[:, None] + add) / (cnt + c_add)[:, None]
        cnt = cnt + c_add
        n_overlap += int(hit.sum())
        acc = np.vstack([acc, V[~hit]])
        cnt = np.r_[cnt, np.ones(int((~hit).sum()))]
        vidx = np.r_[vidx, np.full(int((~hit).sum()), k)]
    if acc is None:
        raise EstimationError("no views to merge")
    return MergeResult(acc, vidx.astype(int), n_overlap)


@dataclass(frozen=True)
class HeightMap:
    """A height map on a regular grid of the platform frame, north-up.

    Row 0 is the largest y: the raster looks like the platform seen from above (from the camera),
    x to the right and y up, so that an image of the part maps onto it by a proper affine (the
    other row order would be its mirror image, which no rotation undoes).

    Attributes
    ----------
    height_mm : ndarray (H, W) float64
        Height above the platform (0 on the platform where it was measured), NaN where there is
        no data; cell (r, c) holds the height at ``(x0 + c * pitch_mm, y0 - r * pitch_mm)``.
    origin_xy_mm : ndarray (2,)
        ``(x0, y0)``: the centre of cell (0, 0), the top-left one.
    pitch_mm : float
    """

    height_mm: np.ndarray
    origin_xy_mm: np.ndarray
    pitch_mm: float

    @property
    def px_to_mm(self) -> np.ndarray:
        """3x3: homogeneous cell (x = col, y = row, 1) -> platform (x, y, 1) mm."""
        x0, y0 = self.origin_xy_mm
        p = self.pitch_mm
        return np.array([[p, 0.0, x0], [0.0, -p, y0], [0.0, 0.0, 1.0]])

    def cell_centres_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) x and y coordinates of the cells."""
        h, w = self.height_mm.shape
        return np.meshgrid(self.origin_xy_mm[0] + self.pitch_mm * np.arange(w),
                           self.origin_xy_mm[1] - self.pitch_mm * np.arange(h))


#: A sloped face in the height map (:func:`grid_height_map`): a triangle of samples with no side
#: longer than this (neighbouring stripes, nothing hidden between them) ...
SLOPE_EDGE_MM = 1.6
#: ... rising between these angles (deg): a flat face's triangles keep the step rule, a wall's
#: (and the transitions from a face to the points on a wall the camera sees) are steeper.
SLOPE_FACE_DEG = (10.0, 60.0)
#: ... and each of its samples a cell whose points span no more height than such a face across the
#: cell's diagonal plus this (mm; the stripes' noise): a cell on a wall holds points all down it.
SLOPE_CELL_NOISE_MM = 0.2


def grid_height_map(points_mm, *, pitch_mm: float = 0.5, support_mm: float = 2.0, median_size: int = 5,
                    margin_mm: float = 5.0, platform_mm=None, platform_level_mm: float = 1.0,
                    max_edge_mm: float = 3.0, step_mm: float = 1.0, upper_reach_mm: float = 0.5,
                    face_mm=None, slope_edge_mm: float | None = None, slope_deg: tuple | None = None,
                    grad_maxiter: int = 100, grad_tol: float = 1e-4) -> HeightMap:
    """Surface fitting on a grid.

    The points are first binned into the grid's cells (the point of median height of each cell is
    the cell's one sample for the interpolation, which keeps the Delaunay triangulation small), interpolated with
    ``scipy.interpolate.griddata(..., method="cubic")`` (Clough-Tocher on the Delaunay
    triangulation; ``grad_maxiter``/``grad_tol`` bound its gradient estimation), masked to cells within ``support_mm`` of an
    occupied cell and to triangles with no side longer than ``max_edge_mm`` (no bridging of
    shadows), clipped to the range of the
    measured cells within ``support_mm`` (no cubic overshoot), then filtered by a
    ``median_size`` x ``median_size`` median.

    The grid spans the object points plus ``margin_mm``; ``platform_mm`` (measured platform points,
    z ~ 0) take part in the interpolation within that margin, so that the map holds the platform
    around the part and its outline is a step (for LoG edges and ``fusedge fuse --height``); gaps
    that touch the platform (cells below ``platform_level_mm``: the part's shadows on it) are set to
    the platform's 0.
    Returned north-up (see :class:`HeightMap`).

    At a step (the local range of the data over ``step_mm``) the upper face's samples reach its
    edge (nothing hides the top of a wall) while the lower face is hidden near the wall's foot, so a
    cell there belongs to the upper face only if it holds one of its samples: of ``face_mm`` when
    given (each view's points spread over one scan step along its scan direction, i.e. the face
    as the stripes stand for it: unbiased across the stripes, exact along them), else within
    ``upper_reach_mm`` of an upper-face sample.  Without this rule the interpolation ramps across
    the hidden strip and puts the outline half of it outside (0.7-0.9 mm on the test scan).
    A sloped face (a chamfer, a ramp) also spans more than ``step_mm`` over the window, but its
    samples lie on it: a cell inside a triangle of the samples with no side longer than
    ``slope_edge_mm`` (neighbouring stripes, no hidden strip between them; default ``SLOPE_EDGE_MM``)
    and rising at an angle within ``slope_deg`` (default ``SLOPE_FACE_DEG``) keeps the interpolation (the rule above put the outer half of a 45 deg
    chamfer on its lowest samples: a staircase ~1 mm low).  A wall's hidden strip or shadow is
    bridged by longer or steeper triangles and stays a step.
    """
    P = np.asarray(points_mm, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 4:
        raise EstimationError(f"too few points for a height map ({len(P)})")
    if pitch_mm <= 0:
        raise ShapeError("pitch_mm must be > 0")
    lo = np.floor((P[:, :2].min(0) - margin_mm) / pitch_mm) * pitch_mm
    hi = P[:, :2].max(0) + margin_mm
    w = int(np.ceil((hi[0] - lo[0]) / pitch_mm)) + 1
    h = int(np.ceil((hi[1] - lo[1]) / pitch_mm)) + 1
    if platform_mm is not None and len(platform_mm):
        Q = np.asarray(platform_mm, dtype=np.float64).reshape(-1, 3)
        inside = np.all((Q[:, :2] >= lo - 0.5 * pitch_mm) & (Q[:, :2] <= lo + (np.array([w, h]) - 0.5) * pitch_mm),
                        axis=1)
        P = np.vstack([P, Q[inside]])
    c = np.rint((P[:, 0] - lo[0]) / pitch_mm).astype(np.int64)
    r = np.rint((P[:, 1] - lo[1]) / pitch_mm).astype(np.int64)
    ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    Pk = P
    if not ok.all():  # (no copies when the grid holds every point: it spans them)
        c, r, Pk = c[ok], r[ok], P[ok]
    flat = r * w + c
    order = np.lexsort((Pk[:, 2], flat))
    flat_s = flat[order]
    # the runs of one cell in the sorted list (= np.unique(flat_s, return_index=True,
    # return_counts=True), without sorting it again)
    start = np.flatnonzero(np.r_[True, flat_s[1:] != flat_s[:-1]])
    cells = flat_s[start]
    counts = np.diff(np.r_[start, len(flat_s)])
    # One sample per cell: the point of median height (its own xy: cell centres would form a
    # regular, co-circular grid that makes the Delaunay triangulation degenerate and slow).
    pick = order[start + (counts - 1) // 2]
    med = Pk[pick, 2]
    xy_cells = Pk[pick, :2]
    # each cell's height range (its points sorted by height): a face's cell spans little, a cell on
    # a wall the camera sees holds points all down the wall
    spread = Pk[order[start + counts - 1], 2] - Pk[order[start], 2]
    cr, cc = np.divmod(cells, w)
    fitting = None
    if len(cells) >= 4:
        # = griddata(..., method="cubic"), its global gradient estimation capped at 100 iterations /
        # 1e-4 (scipy's 400 / 1e-6 took 3x longer on a benchmark scan; the height maps
        # differ by < 1e-5 mm there); in a worker thread (Qhull, SciPy's gradient loop and the
        # barycentric transforms release the GIL) while this one prepares what does not depend on it.
        pool = ThreadPoolExecutor(max_workers=1)
        fitting = pool.submit(_clough_tocher, xy_cells, med, grad_maxiter, grad_tol)
        pool.shutdown(wait=False)
    gx, gy = np.meshgrid(lo[0] + pitch_mm * np.arange(w), lo[1] + pitch_mm * np.arange(h))
    occupied = np.zeros((h, w), dtype=bool)
    occupied[cr, cc] = True
    support = ndimage.distance_transform_edt(~occupied) * pitch_mm <= support_mm
    hgt = np.full((h, w), np.nan)
    if fitting is not None:
        q = np.column_stack([gx[support], gy[support]])
        # Cubic interpolation overshoots at steps and in long boundary triangles; no fitted value may
        # leave the range of the measured cells around it (within ``support_mm``).
        r = max(1, int(np.ceil(support_mm / pitch_mm)))
        lo_g = np.full((h, w), np.inf)
        hi_g = np.full((h, w), -np.inf)
        lo_g[cr, cc] = med
        hi_g[cr, cc] = med
        lo_g = ndimage.minimum_filter(lo_g, size=2 * r + 1, mode="nearest")
        hi_g = ndimage.maximum_filter(hi_g, size=2 * r + 1, mode="nearest")
        # At a step: the upper face where its samples are, else the lower face (see above).
        if face_mm is not None and len(face_mm):
            # the faces as each stripe stands for them (see the parameter): cells holding one
            F = np.asarray(face_mm, dtype=np.float64).reshape(-1, 3)
            fc = np.rint((F[:, 0] - lo[0]) / pitch_mm).astype(np.int64)
            fr = np.rint((F[:, 1] - lo[1]) / pitch_mm).astype(np.int64)
            okf = (fc >= 0) & (fc < w) & (fr >= 0) & (fr < h)
            fz = F[:, 2]
            if not okf.all():
                fc, fr, fz = fc[okf], fr[okf], fz[okf]
            top = fz >= hi_g[fr, fc] - step_mm
            near_up = np.zeros((h, w), dtype=bool)
            near_up[fr[top], fc[top]] = True
        else:
            upper = np.zeros((h, w), dtype=bool)
            upper[cr, cc] = med >= hi_g[cr, cc] - step_mm
            near_up = ndimage.distance_transform_edt(~upper) * pitch_mm <= upper_reach_mm
        interp, side, slope = fitting.result()
        # No bridging of gaps: a triangle with a side longer than ``max_edge_mm`` spans a shadow
        # (no data: without this the clip below would extend a face into it by ``support_mm``).
        # (the cells' triangles found in a second thread while the interpolant is evaluated)
        with ThreadPoolExecutor(max_workers=1) as pool:
            simplex = pool.submit(interp.tri.find_simplex, q)
            vals = interp(q)
            simp = simplex.result()
        vals[(simp < 0) | (side[np.maximum(simp, 0)] > max_edge_mm)] = np.nan
        hgt[support] = vals
        hgt = np.clip(hgt, lo_g, hi_g)
        step = np.isfinite(hgt) & (hi_g - lo_g > step_mm)
        # a sloped face's cells: inside a short, not too steep triangle of its own samples (see
        # above); by a step, the plane through the triangle's samples (the cubic's gradients there
        # feel the step: on a chamfer's foot it rose up to 0.9 mm above the face)
        s0 = np.maximum(simp, 0)
        lo_deg, hi_deg = SLOPE_FACE_DEG if slope_deg is None else slope_deg
        tan_hi = np.tan(np.radians(hi_deg))
        clean = spread <= tan_hi * pitch_mm * np.sqrt(2.0) + SLOPE_CELL_NOISE_MM  # a face's cell, not a wall's
        face_q = (simp >= 0) & (side[s0] <= (SLOPE_EDGE_MM if slope_edge_mm is None else slope_edge_mm)) \
            & (slope[s0] >= np.tan(np.radians(lo_deg))) & (slope[s0] <= tan_hi) \
            & clean[interp.tri.simplices[s0]].all(axis=1)
        on_face = np.zeros((h, w), dtype=bool)
        on_face[support] = face_q
        on_face &= step
        if on_face.any():
            fq = face_q & step[support]
            hgt.flat[np.flatnonzero(support)[fq]] = _linear_in_triangles(interp.tri, med, q[fq], simp[fq])
        lower = step & ~near_up & ~(occupied & (hgt >= hi_g - step_mm)) & ~on_face
        if lower.any():
            # the height of the nearest sample of the lower face (the local minimum itself would
            # be biased low by the noise)
            low_data = np.zeros((h, w), dtype=bool)
            low_data[cr, cc] = (med <= lo_g[cr, cc] + step_mm) & (hi_g[cr, cc] - lo_g[cr, cc] > step_mm)
            med_grid = np.full((h, w), np.nan)
            med_grid[cr, cc] = med
            idx = ndimage.distance_transform_edt(~low_data, return_distances=False, return_indices=True)
            hgt[lower] = med_grid[tuple(i[lower] for i in idx)]
    if median_size > 1:
        finite = np.isfinite(hgt)
        if finite.any():
            # Fill the holes with the nearest value so the median does not eat the borders.
            idx = ndimage.distance_transform_edt(~finite, return_distances=False, return_indices=True)
            filled = hgt[tuple(idx)]
            hgt = np.where(finite, ndimage.median_filter(filled, size=median_size, mode="nearest"), np.nan)
    if platform_mm is not None and len(platform_mm):
        # Gaps that touch the platform (or the map's border) are platform the laser or the camera
        # did not reach (the shadows cast by the part): height 0.  Gaps enclosed by the part (in a
        # pocket) stay NaN.
        gaps, _ = ndimage.label(~np.isfinite(hgt))
        low = np.isfinite(hgt) & (hgt < platform_level_mm)
        touch = ndimage.binary_dilation(low) & (gaps > 0)
        ids = np.unique(np.r_[gaps[touch], gaps[0], gaps[-1], gaps[:, 0], gaps[:, -1]])
        hgt[np.isin(gaps, ids[ids > 0])] = 0.0
    # north-up: row 0 is the largest y
    return HeightMap(hgt[::-1].copy(), np.array([lo[0], lo[1] + (h - 1) * pitch_mm]), float(pitch_mm))


def _clough_tocher(xy, z, maxiter: int, tol: float):
    """The Clough-Tocher interpolant of the samples ``z`` at ``xy`` on their Delaunay triangulation
    (SciPy's ``CloughTocher2DInterpolator``), the longest side of each of the triangulation's
    triangles and the slope of each (:func:`triangle_slopes`); the triangles' barycentric transforms
    (which every evaluation uses) computed in closed form (:func:`barycentric_transforms`)."""
    from scipy.spatial import Delaunay

    tri = Delaunay(xy)
    sides = _transforms_and_sides(tri)
    z = np.asarray(z, dtype=np.float64)
    return (CloughTocher2DInterpolator(tri, z, maxiter=maxiter, tol=tol), sides,
            triangle_slopes(tri.transform, z[tri.simplices]))


def _linear_in_triangles(tri, z: np.ndarray, q: np.ndarray, simp: np.ndarray) -> np.ndarray:
    """(N,) the linear (barycentric) interpolation of the vertex values ``z`` at the points ``q``
    (N, 2) inside the triangles ``simp`` (N,) of ``tri``."""
    T = tri.transform[simp]  # (N, 3, 2)
    b = np.einsum("nij,nj->ni", T[:, :2], q - T[:, 2])
    lam = np.column_stack([b, 1.0 - b.sum(axis=1)])
    return np.einsum("ni,ni->n", lam, np.asarray(z, dtype=np.float64)[tri.simplices[simp]])


def triangle_slopes(transforms: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(S,) the gradient magnitude (rise over run) of the plane through each triangle's three
    samples: ``transforms`` (S, 3, 2) their barycentric transforms (``Delaunay.transform``),
    ``z`` (S, 3) the vertices' heights; inf for a degenerate triangle (NaN transform)."""
    inv = transforms[:, :2]  # (S, 2, 2): barycentric (l0, l1) = inv @ (x - p2)
    dz = z[:, :2] - z[:, 2:3]  # z(x) = z2 + dz . (inv @ (x - p2))
    g = np.einsum("sji,sj->si", inv, dz)
    out = np.hypot(g[:, 0], g[:, 1])
    out[~np.isfinite(out)] = np.inf
    return out


def barycentric_transforms(points: np.ndarray, simplices: np.ndarray) -> np.ndarray:
    """(S, 3, 2) the barycentric transforms of the triangles ``simplices`` (S, 3) of the 2-D
    ``points``, as ``scipy.spatial.Delaunay.transform`` holds them: ``[:, :2]`` the inverse of
    ``T = [p0 - p2, p1 - p2]`` (columns), ``[:, 2]`` the vertex ``p2``; NaN for a triangle whose
    ``T`` has a reciprocal condition number (1-norm) below the float64 epsilon, as SciPy's.

    SciPy computes them triangle by triangle with LAPACK (LU, a condition estimate, a solve: ~1.5 us
    each, 0.2-1 s for a scan's 130 000 triangles); the 2 x 2 inverse in closed form gives the same
    values to a few units in the last place (within 4e-12 relative on the speed scan's
    triangulation, sliver triangles included) in ~10 ms."""
    V = np.asarray(points, dtype=np.float64)[simplices]  # (S, 3, 2)
    r = V[:, 2]
    a, b = V[:, 0, 0] - r[:, 0], V[:, 1, 0] - r[:, 0]
    c, d = V[:, 0, 1] - r[:, 1], V[:, 1, 1] - r[:, 1]
    out = np.empty((len(V), 3, 2))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        det = a * d - b * c
        inv = np.stack([np.stack([d / det, -b / det], axis=-1), np.stack([-c / det, a / det], axis=-1)], axis=1)
        # 1-norm (largest column sum) of T and of its inverse
        nt = np.maximum(np.abs(a) + np.abs(c), np.abs(b) + np.abs(d))
        ni = np.maximum(np.abs(inv[:, 0, 0]) + np.abs(inv[:, 1, 0]), np.abs(inv[:, 0, 1]) + np.abs(inv[:, 1, 1]))
        singular = ~(1.0 / (nt * ni) >= np.finfo(np.float64).eps)
    out[:, :2] = inv
    out[:, 2] = r
    out[singular] = np.nan
    return out


def _transforms_and_sides(tri) -> np.ndarray:
    """(S,) the longest side of each triangle of ``tri``; its barycentric transforms set (SciPy
    caches them on ``tri`` in ``_transform``: :func:`barycentric_transforms` there, or SciPy's own)."""
    if getattr(tri, "_transform", 0) is None and tri.ndim == 2:
        tri._transform = barycentric_transforms(tri.points, tri.simplices)
    tri.transform  # noqa: B018 - computed once here (unless set above), used by every evaluation
    V = tri.points[tri.simplices]  # (S, 3, 2)
    return np.max(np.linalg.norm(V - np.roll(V, 1, axis=1), axis=2), axis=1)


def point_residuals(points_mm, hm: HeightMap) -> np.ndarray:
    """(N,) float: each point's height minus the height map's (bilinear) at its (x, y), mm; NaN where
    the map has no data around it. The per-point quality of the integrated cloud: ~the stripe noise
    on a face, large on a wall's edge or on a stray point the integration outvoted."""
    from scipy.ndimage import map_coordinates

    P = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    x0, y0 = hm.origin_xy_mm
    col = (P[:, 0] - x0) / hm.pitch_mm
    row = (y0 - P[:, 1]) / hm.pitch_mm
    h = map_coordinates(hm.height_mm, [row, col], order=1, mode="constant", cval=np.nan)
    return P[:, 2] - h


@dataclass(frozen=True)
class HeightMesh:
    """Triangle mesh of a height map (:func:`mesh_from_height_map`).

    Attributes
    ----------
    vertices : ndarray (V, 3) float64
        The cell centres with a height, mm.
    faces : ndarray (F, 3) int64
        Vertex indices (each grid quad split into two triangles).
    """

    vertices: np.ndarray
    faces: np.ndarray


def mesh_from_height_map(hm: HeightMap) -> HeightMesh:
    """Triangle mesh of the height map: two triangles per grid quad whose four corners all have a
    height (:class:`HeightMesh`; :func:`fusedge.io.mesh.write_mesh` writes it as PLY or STL)."""
    H = hm.height_mm
    h, w = H.shape
    gx, gy = hm.cell_centres_mm()
    finite = np.isfinite(H)
    vid = -np.ones((h, w), dtype=np.int64)
    vid[finite] = np.arange(int(finite.sum()))
    verts = np.column_stack([gx[finite], gy[finite], H[finite]])
    a, b = vid[:-1, :-1], vid[:-1, 1:]
    c, d = vid[1:, :-1], vid[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    f1 = np.column_stack([a[quad], b[quad], d[quad]])
    f2 = np.column_stack([a[quad], d[quad], c[quad]])
    faces = np.vstack([f1, f2])
    return HeightMesh(verts, faces)


def log_edge_map(hm: HeightMap, *, sigma_mm: float = 1.0, min_step_mm: float = 1.0) -> np.ndarray:
    """Edges of the model's depth: zero crossings of the Laplacian of Gaussian of the height map.

    A zero crossing counts where the LoG changes sign between 4-neighbours and the LoG swing across
    it corresponds to a step of at least ``min_step_mm`` (a step of height s blurred by sigma gives an
    LoG extremum of about ``s / (sigma^2 sqrt(2 pi e))``).

    Returns
    -------
    ndarray (H, W) of bool
    """
    H = hm.height_mm
    finite = np.isfinite(H)
    if not finite.any():
        return np.zeros(H.shape, dtype=bool)
    filled = np.where(finite, H, 0.0)
    # Holes (off the model) are at platform height: the object's outline is an edge too.
    s = sigma_mm / hm.pitch_mm
    L = ndimage.gaussian_laplace(filled, s) / hm.pitch_mm**2
    thr = min_step_mm / (sigma_mm**2 * np.sqrt(2 * np.pi * np.e))
    e = np.zeros(H.shape, dtype=bool)
    for ax in (0, 1):
        a = L
        b = np.roll(L, -1, axis=ax)
        zc = (np.sign(a) != np.sign(b)) & (np.abs(a - b) > thr)
        if ax == 0:
            zc[-1] = False
        else:
            zc[:, -1] = False
        # Mark the side closer to zero.
        pick_a = np.abs(a) <= np.abs(b)
        e |= zc & pick_a
        e |= np.roll(zc & ~pick_a, 1, axis=ax)
    return e
