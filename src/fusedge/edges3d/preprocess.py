"""Point-cloud pre-processing on the orthographic grid (the 2018 paper's Step 2 and Algorithm 1 step 1-2).

A structured-light probe's cloud is sampled on a lateral grid: projecting it orthographically onto a
plane perpendicular to the sensor axis (z) and binning at the lateral resolution gives an image-like
grid in which neighbours are array neighbours. Everything here exploits that: outlier removal, down
-sampling and segmentation are array operations instead of generic k-NN searches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fusedge.edges3d._morph import dilate, label
from fusedge.errors import EstimationError, InputError
from fusedge.geometry.stats import median, median_in_place, nanmedian_columns  # np.median by one partition
from fusedge.geometry.plane import fit_plane
from fusedge.types import Plane


@dataclass(frozen=True)
class OrthoGrid:
    """A cloud binned on a lateral (x, y) grid (orthographic projection along the sensor's z axis).

    Attributes
    ----------
    xyz_mm : ndarray (H, W, 3)
        Mean point of each cell, NaN where the cell is empty.
    count : ndarray (H, W) int
        Points in each cell.
    origin_mm : ndarray (2,)
        (x, y) of the centre of cell [0, 0].
    pitch_mm : float
        Cell size.
    cloud_pitch_mm : float or None
        The binned cloud's own lateral pitch (its median nearest-neighbour distance), where it was
        estimated (the automatic pitch); None for a grid of a given pitch.
    """

    xyz_mm: np.ndarray
    count: np.ndarray
    origin_mm: np.ndarray
    pitch_mm: float
    cloud_pitch_mm: float | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.count.shape

    @property
    def occupied(self) -> np.ndarray:
        return self.count > 0

    @property
    def z_mm(self) -> np.ndarray:
        return self.xyz_mm[..., 2]

    def points(self, mask=None) -> np.ndarray:
        """(N, 3) mean points of the occupied cells (within ``mask``)."""
        m = self.occupied if mask is None else (mask & self.occupied)
        return cells_of(self.xyz_mm, m)


def cells_of(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values[mask]`` for an (H, W, k) array and an (H, W) mask: (N, k) rows in raster order (a
    gather by flat index, several times cheaper than boolean indexing over the trailing axis)."""
    return values.reshape(-1, values.shape[-1]).take(np.flatnonzero(mask), axis=0)


def _nn_distances(xy: np.ndarray, block: int = 64, max_sweep: int = 64) -> np.ndarray:
    """Distance from each of a small set of (M, 2) points to its nearest other point.

    A sweep over the points sorted by x: the pairs k apart in that order, k = 1, 2, ..., until every
    pair k apart is farther apart in x alone than both its points' nearest so far (then no pair
    farther apart in the order can be nearer: its x gap, hence its distance, is no smaller). On a
    lateral grid that takes a few columns' worth of k. Where ``max_sweep`` steps do not suffice, brute
    force in blocks of ``block`` rows on two reused buffers (the (M, M) matrix never exists at once).
    Either way each pair's squared distance is ``dx * dx + dy * dy`` (the same value in both orders),
    so both give the same values.
    """
    M = len(xy)
    o = np.argsort(xy[:, 0], kind="stable")
    x, y = xy[o, 0], xy[o, 1]
    best = np.full(M, np.inf)
    for k in range(1, min(M, max_sweep + 1)):
        d = x[k:] - x[:-k]
        d *= d
        if (d >= best[k:]).all() and (d >= best[:-k]).all():
            break
        e = y[k:] - y[:-k]
        e *= e
        d += e
        np.minimum(best[k:], d, out=best[k:])
        np.minimum(best[:-k], d, out=best[:-k])
    else:
        if M - 1 > max_sweep:
            return _nn_distances_brute(xy, block)
    out = np.empty(M)
    out[o] = np.sqrt(best, out=best)
    return out


def _nn_distances_brute(xy: np.ndarray, block: int = 64) -> np.ndarray:
    """:func:`_nn_distances` by brute force (in blocks of ``block`` rows on two reused buffers)."""
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    M = len(x)
    out = np.empty(M)
    d2, dy = np.empty((min(block, M), M)), np.empty((min(block, M), M))
    for k in range(0, M, block):
        b = min(block, M - k)
        d, e = d2[:b], dy[:b]
        np.subtract(x[k:k + b, None], x[None, :], out=d)
        d *= d
        np.subtract(y[k:k + b, None], y[None, :], out=e)
        e *= e
        d += e
        d[np.arange(b), np.arange(k, k + b)] = np.inf
        d.min(axis=1, out=out[k:k + b])
    return np.sqrt(out, out=out)


def estimate_pitch_mm(points_mm: np.ndarray, *, sample: int = 600) -> float:
    """Median lateral nearest-neighbour distance (the probe's grid pitch).

    Over the ``sample`` points nearest (Chebyshev) to a data point near the median: a square window
    of the cloud, in which every point's nearest neighbour is found by brute force (no tree over the
    whole cloud, no scipy.spatial on the measuring path).
    """
    return _pitch_of_cloud(np.asarray(points_mm, float), sample=sample)


#: Rows of the cloud per chunk in the grid's passes: a chunk's x and y columns (two 256 kB float64
#: buffers) stay in the core's cache while every operation of the pass runs on them (measured on the
#: speed scenes' grids: 16 k rows 1.2x the time of 24 - 32 k, 128 k rows 1.4x).
_CHUNK = 1 << 15


def _chunks(n: int):
    return ((i, min(i + _CHUNK, n)) for i in range(0, n, _CHUNK))


def _window_centre(P: np.ndarray, sample: int) -> tuple:
    """The pitch window's centre (the finite point of a strided sample nearest its median) and the
    half width expected to hold ~2 samples' worth of points: ``(cx, cy, half)``."""
    n = len(P)
    st = max(1, n // 10000)
    xs, ys = np.ascontiguousarray(P[::st, 0]), np.ascontiguousarray(P[::st, 1])
    ok = np.isfinite(xs) & np.isfinite(ys)
    xs, ys = xs[ok], ys[ok]
    if len(xs) == 0:
        raise EstimationError("no finite point to estimate the lateral pitch")
    k = int(np.argmin((xs - median(xs)) ** 2 + (ys - median(ys)) ** 2))
    area = max(float(np.ptp(xs) * np.ptp(ys)), 1e-300)
    return xs[k], ys[k], 0.5 * np.sqrt(area * 2 * sample / n)


def _in_window(xc: np.ndarray, yc: np.ndarray, cx, cy, half) -> np.ndarray:
    """Indices of the chunk's points within ``half`` (Chebyshev) of (cx, cy): the x band first (a few
    % of the points), then y on the band only."""
    win = np.flatnonzero((xc >= cx - half) & (xc <= cx + half))
    yw = yc[win]
    return win[(yw >= cy - half) & (yw <= cy + half)]


def _window_points(P: np.ndarray, cx, cy, half, xb: np.ndarray, yb: np.ndarray) -> np.ndarray:
    """Cloud indices (ascending) of the points within ``half`` of (cx, cy), chunk by chunk."""
    parts = []
    for i, j in _chunks(len(P)):
        xc, yc = xb[: j - i], yb[: j - i]
        np.copyto(xc, P[i:j, 0])
        np.copyto(yc, P[i:j, 1])
        parts.append(_in_window(xc, yc, cx, cy, half) + i)
    return np.concatenate(parts)


def _pitch_of_window(P: np.ndarray, win: np.ndarray, cx, cy, sample: int) -> float:
    """The median nearest-neighbour distance among the ``sample`` window points nearest (Chebyshev) to
    (cx, cy) (all of them when fewer)."""
    xy = np.column_stack([P[win, 0], P[win, 1]])
    if len(xy) > sample:
        cheb = np.maximum(np.abs(xy[:, 0] - cx), np.abs(xy[:, 1] - cy))
        xy = xy[np.argpartition(cheb, sample - 1)[:sample]]
    xy = xy[np.isfinite(xy).all(axis=1)]
    if len(xy) < 2:
        raise EstimationError("too few finite points to estimate the lateral pitch")
    d = _nn_distances(xy)
    d = d[d > 0]
    if len(d) == 0:
        raise EstimationError("all points share the same (x, y): not a lateral grid")
    return float(median(d))


def _too_few_for_pitch(n: int) -> None:
    if n < 10:
        raise EstimationError(f"need >= 10 points to estimate the lateral pitch, got {n}")


def _pitch_of_cloud(P: np.ndarray, *, sample: int = 600, window=None) -> float:
    """:func:`estimate_pitch_mm` of an (N, >= 2) cloud; ``window``: ``(cx, cy, half, win)`` where the
    caller already found the first window's points (:func:`build_ortho_grid`'s first pass)."""
    n = len(P)
    _too_few_for_pitch(n)
    if n <= sample:
        return _pitch_of_window(P, np.arange(n), 0.0, 0.0, sample)
    if window is None:
        cx, cy, half = _window_centre(P, sample)
        win = None
    else:
        cx, cy, half, win = window
    xb, yb = np.empty(min(_CHUNK, n)), np.empty(min(_CHUNK, n))
    for it in range(60):  # (the window grows until it holds the sample; the 60th is kept whatever it holds)
        if win is None:
            win = _window_points(P, cx, cy, half, xb, yb)
        if len(win) >= sample or it == 59:
            break
        half *= 1.5
        win = None
    return _pitch_of_window(P, win, cx, cy, sample)


def _cell_coordinate(c: np.ndarray, origin: float, pitch: float) -> np.ndarray:
    """``rint((c - origin) / pitch)`` (float64, integral values), in place: ``c`` is overwritten."""
    c -= origin
    c /= pitch
    return np.rint(c, out=c)


def build_ortho_grid(points_mm, *, pitch_mm: float | None = None, max_cells: int | None = None,
                     reduce: str = "mean") -> OrthoGrid:
    """Bin (N, 3) points on a lateral grid of ``pitch_mm`` (default: the cloud's own pitch).

    A pitch larger than the cloud's is the paper's down-sampling "with certain lateral resolution".
    With ``max_cells`` and no ``pitch_mm``, the pitch is the cloud's own times the smallest integer that
    keeps the grid's occupied cells below ``max_cells``. Each cell holds the mean of its points
    (``reduce="mean"``) or one of them (``reduce="pick"``, a down-sampling by selection: cheaper, and
    an outlier survives in a cell only if it is the one picked: the last of the cell's points).
    """
    P = np.asarray(points_mm, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise InputError(f"cloud must be a non-empty (N, 3) array, got {P.shape}")
    n = len(P)
    # Two passes over the cloud in chunks of _CHUNK rows (no copy of a whole column, no temporary of
    # the cloud's size: on a 0.6 M-point cloud each pass over a 5 MB array costs about as much as the
    # arithmetic in it, cache misses and fresh pages included). Each chunk's x and y are copied into
    # two small reused buffers (arithmetic on the columns of an (N, 3) array is several times
    # slower). The first pass takes the extremes and the pitch window's points, the second the cells.
    auto = pitch_mm is None and n > 600
    if pitch_mm is None:
        _too_few_for_pitch(n)
    if auto:
        cx, cy, half = _window_centre(P, 600)
    xb, yb = np.empty(min(_CHUNK, n)), np.empty(min(_CHUNK, n))
    ext = np.empty((4, -(-n // _CHUNK)))
    parts = []
    for k, (i, j) in enumerate(_chunks(n)):
        xc, yc = xb[: j - i], yb[: j - i]
        np.copyto(xc, P[i:j, 0])
        np.copyto(yc, P[i:j, 1])
        ext[:, k] = lo_x, lo_y, hi_x, hi_y = xc.min(), yc.min(), xc.max(), yc.max()
        # (a chunk whose extent misses the window holds none of its points: most, on a scanned cloud)
        if auto and lo_x <= cx + half and hi_x >= cx - half and lo_y <= cy + half and hi_y >= cy - half:
            parts.append(_in_window(xc, yc, cx, cy, half) + i)
    own = None
    if pitch_mm is None:
        own = _pitch_of_cloud(P, window=(cx, cy, half, np.concatenate(parts or [np.zeros(0, np.intp)])) if auto else None)
    p = own if pitch_mm is None else float(pitch_mm)
    if pitch_mm is None and max_cells:
        p *= max(1, int(np.ceil(np.sqrt(n / max_cells))))
    # (a NaN in a column makes its extreme NaN; the extremes of the chunks' extremes are the columns')
    lo = np.array([ext[0].min(), ext[1].min()])
    # The grid's size from the extreme points (rint((c - origin) / pitch) does not decrease with c:
    # its largest value is that of the largest c, the same float operations on one number).
    ext = [np.rint((c - o) / p) for c, o in ((ext[2].max(), lo[0]), (ext[3].max(), lo[1]))]
    if not np.all(np.isfinite(ext + list(lo))):
        raise InputError("cloud holds non-finite x or y coordinates")
    w, h = int(ext[0]) + 1, int(ext[1]) + 1
    if h * w > 60_000_000:
        raise InputError(f"cloud spans {w} x {h} cells at pitch {p:.4f} mm: too large a grid")
    # The flat cell index row * w + column, chunk by chunk in place on the columns' copies (the cell
    # coordinates are integral float64 values below 2^53: exact), one conversion to integers; for a
    # pick, each chunk's points are written into their cells at once (in cloud order: the last of a
    # cell's points stays), so the cloud's flat index never exists whole.
    pick = np.full(h * w, -1, np.intp) if reduce == "pick" else None
    flat = np.empty(n, np.intp) if pick is None else np.empty(min(_CHUNK, n), np.intp)
    for i, j in _chunks(n):
        xc, yc = xb[: j - i], yb[: j - i]
        np.copyto(xc, P[i:j, 0])
        np.copyto(yc, P[i:j, 1])
        fy = _cell_coordinate(yc, lo[1], p)
        fy *= w
        fy += _cell_coordinate(xc, lo[0], p)
        if pick is None:
            np.copyto(flat[i:j], fy, casting="unsafe")
        else:
            fc = flat[: j - i]
            np.copyto(fc, fy, casting="unsafe")
            pick[fc] = np.arange(i, j)
    count = None if reduce == "pick" else np.bincount(flat, minlength=h * w)
    if reduce == "pick" or count.max() == 1:
        # One point per cell (the cloud's own pitch), or down-sampling by selection: the index of
        # each cell's last point, then one gather of the picked rows.
        if pick is None:
            pick = np.full(h * w, -1, np.intp)
            pick[flat] = np.arange(n)
        xyz = P.take(np.maximum(pick, 0), axis=0)
        empty = pick < 0
        xyz[empty] = np.nan
        if reduce == "pick":
            count = (~empty).astype(np.intp)
    else:
        sums = np.stack([np.bincount(flat, weights=P[:, k], minlength=h * w) for k in range(3)], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            xyz = sums / count[:, None]
    return OrthoGrid(xyz_mm=xyz.reshape(h, w, 3), count=count.reshape(h, w), origin_mm=lo, pitch_mm=p, cloud_pitch_mm=own)


_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
# Batcher's odd-even merge sort of 8 values: 19 compare-exchanges, each one vectorised over all cells.
_SORT8 = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (1, 2), (5, 6),
          (0, 4), (1, 5), (2, 6), (3, 7), (2, 4), (3, 5), (1, 2), (3, 4), (5, 6)]


#: The neighbour (row, col) offset of each of :func:`_neighbour_distance_views`' planes.
_VIEW_DIRECTIONS = [(0, 1), (0, -1), (1, -1), (-1, 1), (1, 0), (-1, 0), (1, 1), (-1, -1)]


def _neighbour_distance_views(grid: OrthoGrid) -> tuple[list, list]:
    """The 8 (H, W) float32 planes of :func:`neighbour_distances_mm` (in the order of :data:`_VIEW_DIRECTIONS`),
    +inf where a neighbour is absent, as
    views of 4 arrays (each of the 4 neighbour directions' distances computed once, on the grid padded
    by a cell of NaN, serves both cells of every pair: never write into them); and each view's
    ``(array, row offset, col offset)`` in the padded frame (plane k at cell (i, j) is
    ``array[i + row offset, j + col offset]``)."""
    # Relative to a reference point (float32 then keeps ~1e-6 mm resolution on part-sized data).
    ref = nanmedian_columns(grid.xyz_mm[:: max(1, grid.shape[0] // 64), :: max(1, grid.shape[1] // 64)].reshape(-1, 3))
    h, w = grid.shape
    W, L = w + 2, (h + 2) * (w + 2)
    C = []
    for k in range(3):  # (the values of (xyz[..., k] - ref[k]).astype(float32), in a padded frame)
        c = np.full((h + 2, W), np.nan, np.float32)
        c[1:-1, 1:-1] = grid.xyz_mm[..., k] - ref[k]
        C.append(c.ravel())
    e = np.empty(L, np.float32)
    views, where = [], []
    for dy, dx in ((0, 1), (1, -1), (1, 0), (1, 1)):
        # D[r, c]: the distance from padded cell (r, c) to (r + dy, c + dx), on the flat padded frame (one
        # contiguous pass: the pair of flat index p is p + off; where that wraps past a row's end, one of
        # the two is a padding cell (NaN): +inf, as for the pairs that leave the frame)
        off = dy * W + dx
        D = np.full(L, np.inf, np.float32)
        d, t = D[: L - off], e[: L - off]
        np.subtract(C[0][off:], C[0][: L - off], out=d)
        d *= d
        for A in C[1:]:
            np.subtract(A[off:], A[: L - off], out=t)
            t *= t
            d += t
        np.sqrt(d, out=d)
        np.fmin(d, np.inf, out=d)  # (NaN, a pair with an absent cell: +inf)
        D = D.reshape(h + 2, W)
        # the neighbour at (+dy, +dx) of cell (i, j) is D[i + 1, j + 1]; at (-dy, -dx), D[i + 1 - dy, j + 1 - dx]
        for oy, ox in ((1, 1), (1 - dy, 1 - dx)):
            views.append(D[oy:oy + h, ox:ox + w])
            where.append((D, oy, ox))
    return views, where


def neighbour_distances_mm(grid: OrthoGrid) -> np.ndarray:
    """(H, W, 8) float32 3-D distance from each cell's point to its 8 grid neighbours' (NaN if absent)."""
    views = _neighbour_distance_views(grid)[0]
    out = np.stack([views[_VIEW_DIRECTIONS.index(d)] for d in _NEIGHBOURS], axis=-1)
    out[out == np.inf] = np.nan
    return out


def _pruned_network(network: list, outputs: set) -> list:
    """``network``'s compare-exchanges that the sorted ``outputs`` (wire indices) depend on, as
    ``(i, j, need_min, need_max)``: the same values on those wires, without the operations whose
    results no output reads."""
    live, out = set(outputs), []
    for i, j in reversed(network):
        lo, hi = i in live, j in live
        if lo or hi:
            out.append((i, j, lo, hi))
            live |= {i, j}
    return out[::-1]


# Of the 8 sorted values of a cell with all its neighbours, its median needs ranks 3 and 4; the
# largest (rank 7) tells which cells lack a neighbour (29 of the network's 38 minima and maxima).
_MEDIAN8 = _pruned_network(_SORT8, {3, 4, 7})


def _neighbour_median_mm(grid: OrthoGrid) -> np.ndarray:
    """(H, W) float32 median of each cell's 3-D distances to its grid neighbours present (NaN where
    none): the values of ``np.nanmedian(neighbour_distances_mm(grid), axis=-1)``.

    The 8 neighbours' planes are views of 4 arrays (:func:`_neighbour_distance_views`: each pair's
    distance computed once, absent: +inf). A sorting network (vectorised over the cells, pruned to the ranks it needs) gives
    ranks 3 and 4 of the 8 values and their maximum; the cells that lack a neighbour (the maximum is
    inf: the border, next to gaps) are sorted apart, their few values gathered by index.
    """
    h, w = grid.shape
    views, where = _neighbour_distance_views(grid)
    # The network on the planes as flat runs of h full padded rows (contiguous: several times cheaper
    # than the (H, W) views; the 2 padding columns of each row are computed and dropped)
    W = w + 2
    s = [D.ravel()[oy * W + ox: oy * W + ox + h * W] for D, oy, ox in where]
    # Each wire's own buffer once written (a view of D is shared by two wires: never written in place),
    # reused from compare-exchange to compare-exchange (no fresh memory per operation)
    own, spare = [None] * 8, []

    def buffer():
        return spare.pop() if spare else np.empty(h * W, np.float32)

    for i, j, need_lo, need_hi in _MEDIAN8:
        a, b = s[i], s[j]
        if need_lo and need_hi:
            lo = np.minimum(a, b, out=buffer())
            hi = np.maximum(a, b, out=own[j] if own[j] is not None else buffer())
            if own[i] is not None:
                spare.append(own[i])
            own[i], own[j] = s[i], s[j] = lo, hi
        elif need_lo:
            own[i] = s[i] = np.minimum(a, b, out=own[i] if own[i] is not None else buffer())
        else:
            own[j] = s[j] = np.maximum(a, b, out=own[j] if own[j] is not None else buffer())
    out = np.empty((h, w), np.float32)
    np.multiply(np.add(s[3], s[4]).reshape(h, W)[:, :w], np.float32(0.5), out=out)
    # An empty cell (NaN: every distance from it NaN) has no neighbour: NaN.
    occ = grid.occupied
    out[~occ] = np.nan
    odd = np.flatnonzero((s[7].reshape(h, W)[:, :w] == np.inf) & occ)
    if len(odd):
        # Occupied cells lacking a neighbour: the middle pair of their n sorted finite values (those of
        # the 8 planes at the cell, gathered by flat index in the padded frame).
        r, c = np.divmod(odd, w)
        pf = (r + 1) * (w + 2) + (c + 1)
        S = np.sort(np.stack([D.ravel().take(pf + (oy - 1) * (w + 2) + (ox - 1)) for D, oy, ox in where], axis=1), axis=1)
        n = (S < np.inf).sum(axis=1)
        rows = np.arange(len(odd))
        v = np.add(S[rows, np.maximum((n - 1) // 2, 0)], S[rows, np.minimum(n // 2, 7)])
        v *= np.float32(0.5)
        v[n == 0] = np.nan
        out.ravel()[odd] = v
    return out


def remove_outliers_grid(grid: OrthoGrid, *, std_ratio: float = 4.0) -> tuple[OrthoGrid, np.ndarray]:
    """Statistical outlier removal on the grid (the paper's Step 2, structured).

    For every cell, the *median* 3-D distance to its 8 grid neighbours (the grid's k-NN with k = 8);
    cells above ``median + max(std_ratio * 1.4826 * MAD, median / 2)`` of that distribution, or with no
    neighbour at all, are removed. The median (rather than the paper's mean) keeps points beside a depth step,
    where 3 of 8 neighbours lie across the step, while an outlier has all 8 neighbours far away.

    Returns the cleaned grid and the (H, W) bool mask of removed cells.
    """
    occ = grid.occupied
    med = _neighbour_median_mm(grid)
    vals = med[occ & np.isfinite(med)]
    if len(vals) == 0:
        raise EstimationError("no cell has a neighbour: the cloud is not a lateral grid at this pitch")
    m = median_in_place(vals)  # (vals is this function's own copy: its order does not matter below)
    mad = 1.4826 * median_in_place(np.abs(np.subtract(vals, m, out=vals), out=vals))
    # A floor of half the typical distance keeps noisy-but-valid cells; a displaced point (an
    # outlier 0.2 mm or more off the surface) is far above it at any probe pitch.
    thr = m + max(std_ratio * mad, 0.5 * m)
    removed = occ & (~np.isfinite(med) | (med > thr))
    xyz = grid.xyz_mm.copy()
    xyz.reshape(-1, 3)[np.flatnonzero(removed)] = np.nan  # (the few removed cells by index: no mask scan of xyz)
    count = np.where(removed, 0, grid.count)
    return OrthoGrid(xyz, count, grid.origin_mm, grid.pitch_mm, grid.cloud_pitch_mm), removed


def remove_outliers_knn(points_mm, *, k: int = 8, std_ratio: float = 1.0, workers: int = -1) -> np.ndarray:
    """The paper's statistical outlier removal on an unstructured cloud (PCL semantics).

    Mean distance of each point to its ``k`` nearest neighbours; points beyond
    ``mean + std_ratio * std`` of that distribution are outliers. Returns the (N,) bool keep-mask.
    """
    from scipy.spatial import cKDTree  # (not on the measuring path)

    P = np.asarray(points_mm, float)
    if len(P) <= k:
        raise EstimationError(f"outlier removal needs more than k={k} points, got {len(P)}")
    d, _ = cKDTree(P).query(P, k=k + 1, workers=workers)
    md = d[:, 1:].mean(axis=1)
    return md <= md.mean() + std_ratio * md.std()


def voxel_downsample(points_mm, *, voxel_mm: float) -> np.ndarray:
    """Voxel-grid down-sampling (small_gicp): one averaged point per occupied voxel."""
    import small_gicp

    P = np.ascontiguousarray(points_mm, dtype=np.float64)
    return np.asarray(small_gicp.voxelgrid_sampling(P, voxel_mm).points())[:, :3].copy()


@dataclass(frozen=True)
class Segmentation:
    plane: Plane            # the part's top surface
    top_mask: np.ndarray    # (H, W) bool cells of the part's top surface (largest connected component)
    support_mask: np.ndarray  # (H, W) bool: inside the sensor's field of view (convex hull of the data)
    other_planes: tuple = ()


def is_round(region: np.ndarray, min_axis_ratio: float = 0.6) -> bool:
    """Second-moment axis ratio of a region >= ``min_axis_ratio`` (a disc: 1, a streak: << 1)."""
    ys, xs = np.nonzero(region)
    if len(xs) < 5:
        return False
    ev = np.linalg.eigvalsh(np.cov(np.vstack([xs, ys]).astype(float)))
    return bool(ev[0] > 0 and np.sqrt(ev[0] / ev[1]) >= min_axis_ratio)


def segment_top_surface(grid: OrthoGrid, *, threshold_mm: float | None = None, min_fraction: float = 0.05,
                        fill_gaps_mm: float = 0.5, keep_round_gaps_mm: float | None = 0.4, rng=0) -> Segmentation:
    """Dominant planes by RANSAC; the part's top = the supported plane nearest the sensor.

    Up to three planes are extracted in turn (plate top, table, ...); among those holding at least
    ``min_fraction`` of the cells the one with the smallest mean depth is the part's top surface.
    Its cells are then reduced to the largest 8-connected component (object segmentation). Gaps in
    the data inside it are filled, except round ones of at least ``keep_round_gaps_mm`` radius
    (possible through-holes without a floor in the data).
    """
    occ = grid.occupied
    n_occ = int(occ.sum())
    if n_occ < 100:
        raise EstimationError(f"only {n_occ} valid cells: too few for plane segmentation")
    if threshold_mm is None:
        threshold_mm = max(0.05, 8 * _local_noise_mm(grid))
    # Plane hypotheses on a decimated set of cells (every k-th occupied cell in raster order, ~20 k):
    # as good for choosing the planes, and the top plane is refitted on all its cells below.
    cells = np.flatnonzero(occ)
    pts = grid.xyz_mm.reshape(-1, 3).take(cells[:: -(-len(cells) // 20000)], axis=0)
    remaining = np.ones(len(pts), bool)
    planes = []
    for _ in range(3):
        if remaining.sum() < min_fraction * len(pts):
            break
        pl = fit_plane(pts[remaining], method="ransac", threshold_mm=threshold_mm, max_iterations=200, rng=rng)
        inl = np.abs(pts @ pl.normal - pl.d_mm) < threshold_mm
        if inl[remaining].sum() < min_fraction * len(pts):
            break
        planes.append((pl, float(median(pts[:, 2][inl]))))
        remaining &= ~inl
    if not planes:
        raise EstimationError("no dominant plane found in the cloud")
    top_i = int(np.argmin([dep for _, dep in planes]))
    plane = planes[top_i][0]
    with np.errstate(invalid="ignore"):
        top = occ & (np.abs(grid.xyz_mm @ plane.normal - plane.d_mm) < threshold_mm)
    planes = [(p, None) for p, _ in planes]
    comp = label(top, connectivity=8, ordered=False)  # (the largest component, ties to the first in raster order)
    if comp.n > 1:
        top = comp.lab == comp.largest()
    # Refit the plane on the segmented top surface (least squares on inliers).
    plane = fit_plane(grid.points(top), method="lsq")
    if fill_gaps_mm > 0:
        # Missing data is not a feature. A gap (connected cells without any point: speculars,
        # shadows, removed outliers) that touches no point of another surface and not the end of
        # the data lies inside the top surface and is filled, whatever its size; gaps touching
        # another surface (drop-outs at steps, shadows inside holes) or the end of the data (the
        # outside of a part with nothing behind it) stay open. Small gaps anywhere are filled too.
        other = occ & ~top
        gaps = ~occ & ~top
        comp_g = label(gaps, connectivity=8, ordered=False)  # (per-gap marks: any numbering)
        lab_g, n_g = comp_g.lab, comp_g.n
        if n_g:
            fill = np.ones(n_g + 1, bool)
            fill[0] = False
            fill[lab_g[dilate(other, square=True) & gaps]] = False  # (marks: no sort as np.unique)
            # A gap that reaches the end of the data is the outside of the part (nothing behind it
            # returns points: a void, a dark table), not a hole in its surface.
            for border in (lab_g[0], lab_g[-1], lab_g[:, 0], lab_g[:, -1]):
                fill[border] = False
            if keep_round_gaps_mm:
                # A round gap as large as a hole may be a through-hole with no floor in the data
                # (nothing behind it returns points): left open, the 2-D image judges it.
                min_area = np.pi * (keep_round_gaps_mm / grid.pitch_mm) ** 2 * 0.5
                sizes = comp_g.area
                # (the shape test on the large gaps still to fill only: most gaps are a few cells)
                for k in np.flatnonzero(fill & (sizes >= min_area)).tolist():
                    if is_round(lab_g[comp_g.box(k)] == k):
                        fill[k] = False
            top = top | fill[lab_g]
        area = int(np.pi * (fill_gaps_mm / 2 / grid.pitch_mm) ** 2)
        top = fill_small_holes(top, max_size=max(area, 1))
    support = _convex_support(occ)
    others = tuple(p for i, (p, _) in enumerate(planes) if i != top_i)
    return Segmentation(plane=plane, top_mask=top, support_mask=support, other_planes=others)


def fill_small_holes(mask: np.ndarray, *, max_size: int) -> np.ndarray:
    """``mask`` with its holes (4-connected components of ``~mask``) of <= ``max_size`` cells filled.

    What ``skimage.morphology.remove_small_holes(mask, max_size=max_size)`` does (tested against
    it), without importing scikit-image on the measuring path.
    """
    comp = label(~mask, connectivity=4, ordered=False)
    if comp.n == 0:
        return mask.copy()
    small = comp.area <= max_size
    small[0] = False
    return mask | small[comp.lab]


def _local_noise_mm(grid: OrthoGrid) -> float:
    """Robust depth noise from horizontal neighbour differences (sigma of one point)."""
    z = grid.z_mm
    dz = np.subtract(z[:, 1:], z[:, :-1]).ravel()
    dz = dz[np.isfinite(dz)]
    if len(dz) == 0:
        return 0.01
    # (both medians partition dz in place: what follows each does not depend on the values' order)
    med = median_in_place(dz)
    np.subtract(dz, med, out=dz)
    return float(1.4826 * median_in_place(np.abs(dz, out=dz)) / np.sqrt(2))


def _convex_support(occ: np.ndarray) -> np.ndarray:
    import cv2

    # The hull of each row's first and last occupied cell is the hull of all of them.
    # (each row's first occupied cell by argmax; the rows holding any: that cell occupied. A bool
    # any() along the rows takes NumPy's slow reduction path)
    first = np.argmax(occ, axis=1)
    rows = np.flatnonzero(occ[np.arange(occ.shape[0]), first])
    if len(rows) == 0:
        return np.zeros(occ.shape, bool)
    first = first[rows]
    last = occ.shape[1] - 1 - np.argmax(occ[rows, ::-1], axis=1)
    pts = np.concatenate([np.column_stack([first, rows]), np.column_stack([last, rows])]).astype(np.int32)
    hull = cv2.convexHull(pts)
    m = np.zeros(occ.shape, np.uint8)
    cv2.fillConvexPoly(m, hull, 1)
    return m.astype(bool)
