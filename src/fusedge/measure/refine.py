"""3-D-guided 2-D refinement of one hole or one boundary line (the 2018 method's steps 3-5, then beyond).

A coarse feature (from the 3-D edges, or from a 2-D Hough detection) gives a region of interest in the
image. Inside it: Canny edges refined to sub-pixel positions, filtered by the direction of their normal,
back-projected through the calibrated (distorted) camera onto the part's top plane, a Hough vote in the
plane seeded by the coarse geometry (radius about the coarse centre for a hole, offset along the normal
for a line, counted as angular/length coverage so that a fibre segment cannot outvote a whole rim), and
finally a robust geometric fit in millimetres.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from fusedge._scratch import work_buffer
from fusedge.edges2d.subpixel import SubpixelEdges, canny_subpixel
from fusedge.errors import EstimationError
from fusedge.geometry.camera import Camera
from fusedge.geometry.fit2d import CircleFit, LineFit, circumcircles, fit_circle, fit_line
from fusedge.geometry.plane import PlaneFrame
from fusedge.geometry.stats import median, median_in_place, quantile  # np.median / np.quantile by one partition
from fusedge.measure import rim_parallax


@dataclass(frozen=True)
class RefinedHole:
    fit: CircleFit
    edges: SubpixelEdges          # accepted edge points (image)
    roi_px: list                  # polygons (K, 2) outlining the ROI
    mm_per_px: float
    polarity: int                 # +1: brighter outside the hole, -1 darker, 0 mixed around the rim
    choice: dict = None           # which edge was taken and why, the competing edges
    stats: dict = None            # noise, contrast, expected edge noise, seed (for the quality block)
    edges_ab_mm: np.ndarray = None  # ``edges`` on the top plane (mm), as the fit saw them (None: not kept)


@dataclass(frozen=True)
class RefinedLine:
    fit: LineFit
    edges: SubpixelEdges
    roi_px: list
    mm_per_px: float
    polarity: int
    choice: dict = None
    stats: dict = None
    edges_ab_mm: np.ndarray = None  # ``edges`` on the top plane (mm), as the fit saw them (None: not kept)


# Convergence of the robust circle fits, relative to max(1, radius mm): fits that only place the next
# fit's selection window, and the final fit (0.1 nm: at 1 pm the final fit took 2 - 3 more IRLS steps of
# its 6 - 9, for answers that moved by at most 3e-4 um on the speed scenes).
_TOL_WINDOW, _TOL_FINAL = 1e-6, 1e-7


def _rows(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``a[m]`` for a bool mask or indices ``m`` over the rows of ``a``, by ``take`` (the same rows; NumPy's
    row gather of an (N, 2) or (N, 3) array by a mask or a fancy index costs 10-25x more). (Here and below
    ``m.ravel().nonzero()[0]`` is ``np.flatnonzero(m)``, the same indices without its two wrapper calls.)"""
    m = np.asarray(m)
    return a.take(m.ravel().nonzero()[0] if m.dtype == bool else m, axis=0)


def _norm2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``sqrt(x^2 + y^2)`` elementwise: within 1 ulp of ``np.hypot`` (which guards against overflow, never
    near at mm and px scales) at a fifth to an eighth of its cost."""
    return np.sqrt(x * x + y * y)


# atan on [0, 1] (|error| < 1.7e-6 rad, float32 or float64 evaluation): the first guess of _sectors
_ATAN_POLY = (-0.01172120, 0.05265332, -0.11643287, 0.19354346, -0.33262347, 0.99997726)
_SECTOR_MARGIN = 2e-3  # sector units: the guess decides only this far from a sector boundary
_SECTOR_DIRECT = 1024  # fewer elements: the expression itself (callgrind, the speed scenes' replays)


def _sectors(y: np.ndarray, x: np.ndarray, n_sec: int) -> np.ndarray:
    """``floor((arctan2(y, x) + pi) / (2 pi) * n_sec).astype(intp) % n_sec`` elementwise, in the arrays'
    own float dtype (float32 or float64), the same integers, at a fraction of the cost: the angle from a
    polynomial (a few SIMD array operations instead of one libm call per element), its sector taken
    wherever it lies more than ``_SECTOR_MARGIN`` from a boundary (the polynomial's error and the
    expression's rounding in either dtype stay below 1e-4 sector there: the floor is that of the
    expression); the few others, and NaN, by the expression itself. On float64, or under ``_SECTOR_DIRECT``
    elements, the expression alone (libm's float64 atan2 is cheap enough, and on few elements the
    polynomial's array operations cost more than the angles they save)."""
    if y.dtype != np.float32 or y.size < _SECTOR_DIRECT:
        return np.floor((np.arctan2(y, x) + np.pi) / (2 * np.pi) * n_sec).astype(np.intp) % n_sec
    ax, ay = np.abs(x), np.abs(y)
    mx, t = np.maximum(ax, ay), np.minimum(ax, ay)
    with np.errstate(divide="ignore", invalid="ignore"):
        t /= mx  # (0 / 0: NaN, decided below by the expression)
    z = t * t
    a = np.full_like(t, _ATAN_POLY[0])
    for c in _ATAN_POLY[1:]:
        a *= z
        a += c
    a *= t  # atan(min / max) in [0, pi / 4]
    a = np.where(ay > ax, np.pi / 2 - a, a)
    a = np.where(x < 0, np.pi - a, a)
    a = np.where(y < 0, -a, a)  # ~ arctan2(y, x)
    v = (a + np.pi) * (n_sec / (2 * np.pi))
    fl = np.floor(v)
    v -= fl
    sure = (v > _SECTOR_MARGIN) & (v < 1 - _SECTOR_MARGIN)  # (NaN: not sure)
    with np.errstate(invalid="ignore"):
        out = fl.astype(np.intp)
    unsure = (~sure).nonzero()[0]
    if len(unsure):
        out[unsure] = np.floor((np.arctan2(y.take(unsure), x.take(unsure)) + np.pi) / (2 * np.pi) * n_sec).astype(np.intp)
    out %= n_sec
    return out


def _project_ab(cam: Camera, frame: PlaneFrame, ab: np.ndarray) -> np.ndarray:
    return cam.project(frame.to_3d(ab))


def _roi_mask(polys_in: list, polys_out: list, image_shape) -> tuple[np.ndarray, tuple]:
    """Mask of (union of polys_in) minus (union of polys_out), on its bounding box. The mask is a view of
    this thread's work buffer (fusedge._scratch): valid until the next call in the thread."""
    H, W = image_shape[:2]
    # (the finite rows and the extremes column by column: the values of np.all(..., axis=1) and of
    # min(0) / max(0), which take NumPy's slow path across the two columns; one polygon, no vstack)
    ins = [p for p in polys_in if len(p)]
    allp = ins[0] if len(ins) == 1 else np.vstack(ins)
    px_, py_ = allp[:, 0], allp[:, 1]
    fin = np.isfinite(px_)
    fin &= np.isfinite(py_)
    if not fin.all():
        i_ = fin.nonzero()[0]
        px_, py_ = px_.take(i_), py_.take(i_)
    if len(px_) == 0:
        return np.zeros((0, 0), bool), (0, 0, 0, 0)
    x0, y0 = math.floor(px_.min()) - 2, math.floor(py_.min()) - 2
    x1, y1 = math.ceil(px_.max()) + 3, math.ceil(py_.max()) + 3
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 - x0 < 5 or y1 - y0 < 5:
        return np.zeros((0, 0), bool), (0, 0, 0, 0)
    # (the mask drawn in a work buffer, its bool view returned: the values of a fresh zeros array's
    # ``astype(bool)``, without two fresh arrays the size of the box; used only inside _roi_edges' call)
    m = work_buffer("roi_mask", (y1 - y0) * (x1 - x0), np.uint8).reshape(y1 - y0, x1 - x0)
    m[:] = 0
    shift = np.array([x0, y0], float)
    def pts(p):
        f = np.isfinite(p[:, 0])  # (the finite rows column by column, as above)
        f &= np.isfinite(p[:, 1])
        q = (p if f.all() else p.take(f.nonzero()[0], axis=0)) - shift
        q *= 16
        return [q.round().astype(np.int32)]
    for p in polys_in:
        cv2.fillPoly(m, pts(p), 1, lineType=cv2.LINE_8, shift=4)
    for p in polys_out:
        cv2.fillPoly(m, pts(p), 0, lineType=cv2.LINE_8, shift=4)
    return m.view(bool), (x0, y0, x1, y1)  # (fillPoly wrote 0 and 1 only: valid bools)


def _tiles(mask: np.ndarray, bbox: tuple, width: int = 96) -> list:
    """A region of interest cut into strips ``width`` px wide across its longer side, each cropped to
    its own pixels: ``[(mask, bbox), ...]``, disjoint, together the whole region. A long oblique band
    (a boundary's ROI) covers a small part of its bounding box; its pieces cover little more."""
    h, w = mask.shape
    if h * w <= 4 * width * width:
        return [(mask, bbox)]
    x0, y0 = bbox[:2]
    across = 1 if w >= h else 0
    # Pieces across the columns (a wide box): every piece's occupied rows by one OR over each piece's
    # columns (reduceat) and the occupied columns by one reduction of the whole mask, instead of each
    # narrow piece's reductions (strided, slow): the same flags as each piece's ``any``. (Across the rows
    # the pieces' own reductions are the faster.)
    rows_of = np.logical_or.reduceat(mask, np.arange(0, w, width), axis=1) if across == 1 else None
    cols_all = mask.any(axis=0) if across == 1 else None
    out = []
    for j, a in enumerate(range(0, mask.shape[across], width)):
        piece = mask[:, a : a + width] if across == 1 else mask[a : a + width, :]
        if across == 1:
            rows, cols = rows_of[:, j].ravel().nonzero()[0], cols_all[a : a + width].ravel().nonzero()[0]
        else:
            rows, cols = piece.any(axis=1).ravel().nonzero()[0], piece.any(axis=0).ravel().nonzero()[0]
        if len(rows) == 0:
            continue
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        bx, by = x0 + c0 + a * across, y0 + r0 + a * (1 - across)
        out.append((piece[r0:r1, c0:c1], (bx, by, bx + c1 - c0, by + r1 - r0)))
    return out


def _grid_tiles(mask: np.ndarray, bbox: tuple, size: int = 128) -> list:
    """A region of interest cut into ``size`` x ``size`` squares, each cropped to its own pixels and
    those without any left out: ``[(mask, bbox), ...]``, disjoint, together the whole region. An
    annulus (a hole's ROI) covers a third of its bounding box or less; its squares cover little more.
    A box up to 3 x 3 squares stays whole (it fits the cache: pieces only add their overhead)."""
    h, w = mask.shape
    if h * w <= 9 * size * size:
        return [(mask, bbox)]
    x0, y0 = bbox[:2]
    nr, nc = -(-h // size), -(-w // size)
    m = np.zeros((nr * size, nc * size), bool)
    m[:h, :w] = mask
    m = m.reshape(nr, size, nc, size)
    rows_any, cols_any = m.any(axis=3), m.any(axis=1)  # (nr, size, nc): a square's rows; (nr, nc, size)
    out = []
    for i, j in zip(*np.nonzero(cols_any.any(axis=2))):
        rows, cols = rows_any[i, :, j].ravel().nonzero()[0], cols_any[i, j].ravel().nonzero()[0]
        r0, r1 = i * size + rows[0], i * size + rows[-1] + 1
        c0, c1 = j * size + cols[0], j * size + cols[-1] + 1
        out.append((mask[r0:r1, c0:c1], (x0 + c0, y0 + r0, x0 + c1, y0 + r1)))
    return out


def _backproject(cam, frame, e: SubpixelEdges):
    X = cam.intersect_plane(e.uv_px, frame.plane)
    # (column by column: a reduction across the 3 columns of an (N, 3) array takes NumPy's slow path)
    ok = np.isfinite(X[:, 0]) & np.isfinite(X[:, 1]) & np.isfinite(X[:, 2])
    return frame.to_2d(_rows(X, ok)), ok


def _roi_edges(image, cam, frame, polys_in, polys_out, sigma_px, what, *, tile: bool = False,
               noise_grid: bool = False):
    """Sub-pixel Canny edges inside the ROI, their plane coordinates (mm) and the ROI's image noise.
    With ``tile`` (a long band), the edges are found on the band's pieces (:func:`_tiles`). With
    ``noise_grid`` (an annulus), the noise is computed on the ROI's squares (:func:`_grid_tiles`:
    the same value on less area) while the edges are found on the whole box."""
    mask, bbox = _roi_mask(polys_in, polys_out, image.shape)
    if mask.size == 0:
        raise EstimationError(f"{what} ROI falls outside the image")
    tiles = _tiles(mask, bbox) if tile else [(mask, bbox)]
    # (An annulus' Canny on its squares as well, 5 % less CPU per hole, moved a fibre hole of
    # benchmarks/measure_variety.py from 1.7 um (ok) to 11 um (doubtful): the pieces' common int16 scaling
    # and hysteresis differ from the box's; the box stays.)
    e = canny_subpixel(image, tiles=tiles, sigma_px=sigma_px, high_fraction_of_peak=0.25)
    if len(e) < 12:
        raise EstimationError(f"no 2-D edges in the {what}'s region of interest")
    ab, ok = _backproject(cam, frame, e)
    return e.select(ok), ab, _roi_noise_gl(image, mask, bbox, _grid_tiles(mask, bbox) if noise_grid else tiles)


def _image_direction(cam, frame, ab, dir_ab, uv):
    """Unit image direction of the plane direction ``dir_ab`` at plane points ``ab`` (pixels ``uv``)."""
    step_mm = 0.01
    dir_ab = np.asarray(dir_ab, float)
    if dir_ab.ndim == 1:  # (one direction: the shifted points column by column, the broadcast's values)
        moved = np.empty(ab.shape)
        moved[:, 0], moved[:, 1] = ab[:, 0] + step_mm * dir_ab[0], ab[:, 1] + step_mm * dir_ab[1]
    else:
        moved = ab + step_mm * dir_ab
    uv2 = _project_ab(cam, frame, moved)
    # (column by column: the values of ``d / L[:, None]``, whose broadcast along rows of two costs more)
    dx, dy = uv2[:, 0] - uv[:, 0], uv2[:, 1] - uv[:, 1]
    L = np.maximum(_norm2(dx, dy), 1e-12)  # (np.linalg.norm's values; along axis 1 it is slower)
    out = np.empty((len(L), 2))
    out[:, 0], out[:, 1] = dx / L, dy / L
    return out, step_mm / L


def _coverage_vote(values, sectors, n_sectors, lo, hi, bin_w, halfwidth_bins=2):
    """For each value bin in [lo, hi): how many sectors hold a value within +-halfwidth bins."""
    nb = max(int(np.ceil((hi - lo) / bin_w)), 1)
    b = np.floor((values - lo) / bin_w).astype(int)
    ok = (b >= 0) & (b < nb)
    occ = np.zeros((nb, n_sectors), bool)
    occ[b[ok], sectors[ok]] = True
    # dilate along the value axis
    k = halfwidth_bins
    dil = occ.copy()
    for s in range(1, k + 1):
        dil[s:] |= occ[:-s]
        dil[:-s] |= occ[s:]
    cov = dil.sum(1)
    return cov, lo + (np.arange(nb) + 0.5) * bin_w


def _inliers_of(fit, sel: np.ndarray) -> np.ndarray:
    """The fit's inlier flags spread back onto the full point set (False outside ``sel``)."""
    out = np.zeros(len(sel), bool)
    out[sel.ravel().nonzero()[0][fit.inliers]] = True
    return out


def _window(residuals: np.ndarray, scale_mm_per_px: float) -> float:
    """Re-selection half-width: 4 robust sigmas of the inliers' residuals, within 0.5-3 px.

    From the robust scale (MAD), never the RMS, so that outliers cannot widen their own window.
    ``residuals`` (a fresh array of the caller's) is left reordered: its medians are taken in place.
    """
    if len(residuals) < 3:
        return 3 * scale_mm_per_px
    sig = 1.4826 * median_in_place(np.abs(residuals - median_in_place(residuals)))
    return float(min(max(4 * sig, 0.5 * scale_mm_per_px), 3 * scale_mm_per_px))  # (np.clip's value; on a number it costs more)


def _edge_candidates(values, sectors, n_sec, lo, hi, bin_w, *, min_cov, rel=0.5, min_per_sector=1):
    """Long edges in a coverage vote: contiguous runs of value bins whose sector coverage is at least
    ``max(min_cov, rel * best)``; one candidate per run, ``(value, coverage_sectors)``, at the
    coverage-weighted centre of the run. A sector counts when it holds ``min_per_sector`` edge points
    within +-1 bin (an edge crossing a sector of L px gives about L points there; texture clutter
    scatters fewer into any one bin). Bins are dilated by one bin only, so that two parallel edges
    2 px apart stay two candidates."""
    nb = max(int(np.ceil((hi - lo) / bin_w)), 1)
    b = np.floor((values - lo) / bin_w).astype(int)
    ok = (b >= 0) & (b < nb)
    # counts per (bin, sector) by one bincount of the flat index (np.add.at costs ~10x more)
    cnt = np.bincount((b[ok] + 1) * n_sec + sectors[ok], minlength=(nb + 2) * n_sec).reshape(nb + 2, n_sec)
    win = cnt[:-2] + cnt[1:-1] + cnt[2:]
    cov = (win >= min_per_sector).sum(1)
    centres = lo + (np.arange(nb) + 0.5) * bin_w
    if cov.size == 0 or cov.max() < min_cov:
        return []
    thr = max(min_cov, rel * cov.max())
    above = np.concatenate(([False], cov >= thr, [False]))  # (np.r_'s values; its parsing costs ~20x more)
    starts = (~above[:-1] & above[1:]).ravel().nonzero()[0]
    stops = (above[:-1] & ~above[1:]).ravel().nonzero()[0]
    out = []
    for a, b_ in zip(starts, stops):
        w = cov[a:b_].astype(float)
        out.append((float(np.sum(w * centres[a:b_]) / w.sum()), int(cov[a:b_].max())))
    return out


def _polarity(cos_sel: np.ndarray) -> tuple[int, float]:
    """Learnt polarity of a feature's edge points: (+1 all brighter outside / on the part, -1 all
    darker, 0 mixed), and the fraction of points with a positive sign."""
    if len(cos_sel) == 0:
        return 0, float("nan")
    f = float(np.mean(cos_sel > 0))
    return (1 if f >= 0.9 else -1 if f <= 0.1 else 0), f


def _window_between(cands, chosen, scale):
    """Half-width (mm) of the point selection about the chosen edge: 3 px, or less than half the way
    to the nearest competing edge, so that a side-face strip's far edge never enters the fit."""
    others = [abs(v - chosen) for v, _ in cands if abs(v - chosen) > 1e-9]
    w = 3 * scale
    if others:
        w = min(w, max(0.45 * min(others), 0.5 * scale))
    return w


def _ransac_rim(pts: np.ndarray, c0, r_in, r_out, search, scale, n_sec, *, n_hyp: int = 300, rng=0):
    """Best circle (coverage, centre, radius) through 3 of ``pts``, centre within ``search`` of ``c0``."""
    n = len(pts)
    if n < 12:
        return None
    rng = np.random.default_rng(rng)
    idx = rng.integers(0, n, size=(n_hyp, 3))
    cen, rad, ok = circumcircles(*(pts.take(idx[:, j], axis=0) for j in range(3)))  # (take: the rows of pts[idx[:, j]])
    dc = cen - c0
    ok &= (rad >= r_in) & (rad <= r_out) & (_norm2(dc[:, 0], dc[:, 1]) <= search)
    ok = ok.ravel().nonzero()[0]
    cen, rad = cen.take(ok, axis=0), rad.take(ok)
    if len(cen) == 0:
        return None
    # float32 about the seed centre: ~1e-7 mm on ROI-sized offsets, for a 1 px inlier band.
    px, py = (np.ascontiguousarray(pts[:, k] - c0[k], dtype=np.float32) for k in range(2))
    cen = cen - np.asarray(c0, float)
    if n > RIM_SAMPLE:
        # Every hypothesis scored on an even sample of the points, the best few again on all of them.
        st = -(-n // RIM_SAMPLE)
        cov = _rim_coverage(px[::st], py[::st], cen, rad, scale, n_sec, enough=RIM_RESCORE, full=n_sec - 2)
        top = np.sort(np.argsort(-cov, kind="stable")[:RIM_RESCORE])
        cen, rad = cen[top], rad[top]
    # (scoring stops at the chunk where a circle covers all sectors but two: the search only seeds the vote's
    # centre, whose radius bins and windows then place the fits; 300 hypotheses, the best 12 rescored: on the
    # speed scenes the same fits as 600 and 24, 3.5 % less per hole)
    cov = _rim_coverage(px, py, cen, rad, scale, n_sec, enough=1, full=n_sec - 2)
    j = int(np.argmax(cov))
    return int(cov[j]), cen[j] + c0, float(rad[j])


RIM_SAMPLE = 1500  # points that score every rim hypothesis ...
RIM_RESCORE = 12  # ... and the hypotheses scored again on all points


def _rim_coverage(px, py, cen, rad, tol, n_sec, *, enough: int | None = None, chunk: int = 50,
                  full: int | None = None) -> np.ndarray:
    """Sectors (of ``n_sec`` about each centre) holding a point within ``tol`` of each circle
    ``(cen[k], rad[k])``; points ``(px, py)`` float32, relative to the centres' origin.

    With ``enough``: the circles are scored in index order, and scoring stops once ``enough`` of them
    cover all ``n_sec`` sectors (the most any can); the rest get -1. The first ``enough`` circles by
    coverage, ties in index order (``argmax``, a stable sort), are then the same as with every circle
    scored: a clean full rim needs the first chunk (a quarter of ``chunk``) of hypotheses instead of all.
    With ``full`` (< ``n_sec``), circles covering ``full`` sectors count toward ``enough`` (on a sparse
    sample of a rim's points no circle may cover every sector): the first ``enough`` by coverage are
    then those of the circles scored."""
    out = np.full(len(cen), -1, int)
    n_full = 0
    n = len(px)
    # A first chunk of a quarter (a clean rim's first full circles come early), then whole chunks.
    first = max(1, chunk // 4) if enough is not None else chunk
    # (the centres and the squared band limits as float32 once for every circle: each chunk's values)
    cen32 = cen.astype(np.float32)
    lo_all, hi_all = (np.maximum(rad - tol, 0.0) ** 2).astype(np.float32), ((rad + tol) ** 2).astype(np.float32)
    for k, k1 in zip([0] + list(range(first, len(cen), chunk)), list(range(first, len(cen), chunk)) + [len(cen)]):
        cc = cen32[k:k1]
        dx = px[None, :] - cc[:, :1]
        dy = py[None, :] - cc[:, 1:]
        # |distance - radius| < tol, on squared distances (no square root per point and hypothesis).
        d2 = dx * dx
        d2 += dy * dy
        inl = d2 > lo_all[k:k1, None]
        inl &= d2 < hi_all[k:k1, None]
        f = inl.ravel().nonzero()[0]  # (hypothesis, point) pairs by flat index: gathers by a 2-D index cost more
        # The sector of each inlier only (the angle of every point is the costly part; _sectors: its values).
        sec = _sectors(dy.ravel().take(f), dx.ravel().take(f), n_sec)
        occ = np.zeros((len(cc), n_sec), bool)
        occ.ravel()[(f // n) * n_sec + sec] = True
        out[k:k1] = c = occ.sum(1)
        if enough is not None:
            n_full += int(np.count_nonzero(c >= (n_sec if full is None else full)))
            if n_full >= enough:
                break
    return out


def _roi_noise_gl(image, mask, bbox, tiles=None) -> float:
    """Image noise (grey levels) in a region of interest: RMS of horizontal neighbour differences
    / sqrt(2), over the ROI's flattest third (lowest local activity, a 5 x 5 mean of |difference|),
    trimmed at 4 sigma. The RMS (not a median) is not fooled by 8-bit quantisation of low noise;
    texture left in the flat third errs on the generous side. With ``tiles`` (pieces of the ROI,
    :func:`_tiles`), computed piece by piece on crops 3 px larger: the same values, on less area.

    On 8- and 16-bit images in integers (the same value bit for bit): the differences are integers, the
    activity is their 5 x 5 box sum (the float 5 x 5 mean is a strictly increasing function of it, so the
    flattest third is the pairs whose sum is at most the third's order statistic: the quantile lies between
    it and the next larger value), and the RMS of integers is exact in float64 in any order (on 8 bits from
    the flat pairs' histogram of differences)."""
    x0, y0, x1, y1 = bbox
    if x1 - x0 < 8 or y1 - y0 < 8:
        return float("nan")
    integer = image.dtype == np.uint8 or image.dtype == np.uint16
    ds, acts = [], []
    for _, (tx0, ty0, tx1, ty1) in (tiles or [(mask, bbox)]):
        # The piece's crop with 3 px of context inside the ROI's box (the 5 x 5 mean needs 2): the
        # activity there is what it is on the whole box; pairs are counted by their left pixel.
        cx0, cy0, cx1, cy1 = max(tx0 - 3, x0), max(ty0 - 3, y0), min(tx1 + 3, x1), min(ty1 + 3, y1)
        crop = image[cy0:cy1, cx0:cx1]
        if crop.shape[1] < 2:
            continue
        # |difference| only (the noise is an RMS: no sign is read), by one absdiff: in the image's own
        # unsigned integers (exact; the activity their 5 x 5 box sum, 25 times the mean, uint16 on 8 bits),
        # else on the float32 crop (the values of ``np.abs(f[:, 1:] - f[:, :-1])``) and its 5 x 5 mean
        if integer:
            d = cv2.absdiff(crop[:, 1:], crop[:, :-1])
            act = cv2.boxFilter(d, cv2.CV_16U if d.dtype == np.uint8 else cv2.CV_32S, (5, 5), normalize=False,
                                borderType=cv2.BORDER_REFLECT)
        else:
            f = crop.astype(np.float32)
            d = cv2.absdiff(f[:, 1:], f[:, :-1])
            act = cv2.blur(d, (5, 5), borderType=cv2.BORDER_REFLECT)
        # the pairs whose left pixel is the piece's own (both pixels in the ROI), on the piece's rows and
        # columns only: the pairs, in the order, of the crop's pair mask cut to the piece
        r0_, r1_, c0_ = ty0 - cy0, ty1 - cy0, tx0 - cx0
        c1_ = min(tx1 - cx0, d.shape[1])
        m = mask[cy0 - y0 + r0_ : cy0 - y0 + r1_, cx0 - x0 + c0_ : cx0 - x0 + c1_ + 1]
        ok = m[:, 1:] & m[:, :-1]
        ds.append(d[r0_:r1_, c0_:c1_][ok])
        acts.append(act[r0_:r1_, c0_:c1_][ok])
    d = np.concatenate(ds)
    act = np.concatenate(acts)
    n = len(d)
    if n < 30:
        return float("nan")
    if integer:
        # the flattest third: activity at most the order statistic below quantile(act, 1 / 3)'s position
        # (the float quantile lies in [it, the next larger value): at least 1/75 above it, far above rounding)
        lo = min(math.floor((n - 1) * float(1 / 3)), n - 1)
        if d.dtype == np.uint8:
            # (by counts: the sums' cumulative histogram gives the order statistic and the flat pairs' number,
            # their differences' histogram the sums of squares, integers, the values of the float sums)
            cum = np.bincount(act).cumsum()
            s_lo = int(np.searchsorted(cum, lo + 1))
            n_flat = int(cum[s_lo])
            if n_flat < 20:
                return float("nan")
            h = np.bincount(d[act <= s_lo])
            h2 = h * np.arange(len(h), dtype=np.int64) ** 2
            s0 = math.sqrt(int(h2.sum()) / n_flat)
            k = min(len(h), math.floor(4 * max(s0, 0.5)) + 1)  # (the differences up to 4 sigma: 0 ... k - 1)
            n_kept = int(h[:k].sum())
            return math.sqrt(int(h2[:k].sum()) / n_kept / 2) if n_kept else float("nan")
        p = act.copy()
        p.partition(lo)
        flat = act <= p[lo]
    else:
        flat = act <= quantile(act, 1 / 3)
    v = d[flat].astype(np.float64)
    if v.size < 20:
        return float("nan")
    # (the squares once; each mean as its sum over the count, np.mean's value without its wrapper)
    v2 = v * v
    s0 = math.sqrt(v2.sum() / len(v2))
    v2 = v2[v <= 4 * max(s0, 0.5)]  # (v = |d| >= 0)
    return math.sqrt(v2.sum() / len(v2) / 2) if len(v2) else float("nan")  # (none: NaN in the image)


def _saturated_fraction(image, e: SubpixelEdges, reach_px: float = 3.0) -> float:
    """Fraction of the edge points whose brighter side, within ``reach_px`` along the gradient,
    touches the image's saturation level (255 for 8-bit, 65535 for 16-bit, else its maximum). The
    smoothing before the gradient then sees a clipped step and pulls the edge toward the dark side."""
    if len(e) == 0:
        return 0.0
    top = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(image.dtype, None)
    if top is None:
        return 0.0
    H, W = image.shape[:2]
    sat = np.zeros(len(e), bool)
    # (a grey image, as every caller's) the pixels column by column and by flat index (gathers of (N, 2)
    # rows by a mask and a 2-D fancy index cost several times more); a pixel outside the image reads as
    # not saturated.
    u, v, nx, ny = e.uv_px[:, 0], e.uv_px[:, 1], e.normal[:, 0], e.normal[:, 1]
    flat_img = image.ravel()
    for k in np.arange(1.0, reach_px + 0.5):
        px, py = np.rint(u + k * nx).astype(int), np.rint(v + k * ny).astype(int)
        ok = (px >= 0) & (px < W) & (py >= 0) & (py < H)
        sat |= ok & (flat_img.take(np.where(ok, py * W + px, 0)) >= top)
    return float(sat.mean())


def _expected_edge_noise_px(noise_gl, magnitude, sigma_px) -> tuple[float, float]:
    """D.1 of the limits note for one edge point: sigma = 1.88 (noise / contrast) sqrt(sigma_b), with
    the contrast from the edge points' gradient peak (a step of height h blurred by sigma_b has
    peak gradient h / (sqrt(2 pi) sigma_b)) and sigma_b = sqrt(1 + smoothing^2) px (a lens and pixel
    blur of about 1 px assumed). Returns (sigma_px, contrast_gl)."""
    sb = float(np.hypot(1.0, sigma_px))
    h = float(median(magnitude)) * np.sqrt(2 * np.pi) * sb if len(magnitude) else float("nan")
    if not (np.isfinite(noise_gl) and h > 0):
        return float("nan"), h
    return float(1.88 * max(noise_gl, 0.3) / h * np.sqrt(sb)), h


RIM_PARTIAL = 0.4      # a rim held over this share of its sectors gets the band search where more is required
RIM_BAND_PX = 3.0      # the band's half-width about the partial rim's circle
RIM_BAND_SIGMAS = 14.0  # the band's Canny high threshold, in sigmas of the gradient's noise (low: high / 2.5)
RIM_SAME_LEVEL_SIGMAS = 3.0  # the hole's inside and the top closer than this (noise sigmas): "as bright as the top"


@functools.lru_cache(maxsize=8)
def _gradient_noise_gain(sigma_px: float) -> float:
    """Standard deviation of one gradient component (:func:`fusedge.edges2d.subpixel.gradients`) per grey
    level of white image noise: the root sum of squares of its kernel (0.143 at a 1 px smoothing)."""
    from fusedge.edges2d.subpixel import gradients

    n = 2 * int(np.ceil(4 * sigma_px)) + 9
    delta = np.zeros((n, n), np.float32)
    delta[n // 2, n // 2] = 1.0
    gx, _ = gradients(delta, sigma_px=sigma_px)
    return float(np.sqrt(np.sum(gx.astype(np.float64) ** 2)))


def _band_threshold(noise_gl: float, sigma_px: float) -> float:
    """The band search's Canny high threshold (grey levels per px): ``RIM_BAND_SIGMAS`` sigmas of the
    gradient's noise (the image noise at least 0.3 gl, as for the expected edge noise)."""
    return float(RIM_BAND_SIGMAS * max(noise_gl, 0.3) * _gradient_noise_gain(sigma_px))


def _rim_band_edges(image, cam: Camera, frame: PlaneFrame, center, radius: float, scale: float, sigma_px: float,
                    noise_gl: float):
    """Sub-pixel Canny edges within ``RIM_BAND_PX`` of the circle ``(center, radius)`` (plane, mm), with
    hysteresis thresholds from the image noise (:func:`_band_threshold`) instead of the ROI's strongest
    gradients: the weak arcs of a rim whose other arcs are strong (a bright disc against a texture about
    as bright in places, a dark wall crescent on one side). Returns ``(edges, ab_mm)`` or None."""
    if not np.isfinite(noise_gl):
        return None
    circ = _CIRCLE_721
    po = _project_ab(cam, frame, center + (radius + RIM_BAND_PX * scale) * circ)
    pi = _project_ab(cam, frame, center + max(radius - RIM_BAND_PX * scale, 0.5 * radius) * circ)
    mask, bbox = _roi_mask([po], [pi], image.shape)
    if mask.size == 0:
        return None
    high = _band_threshold(noise_gl, sigma_px)
    e = canny_subpixel(image, mask=mask, bbox=bbox, sigma_px=sigma_px, high=high, low=high / 2.5)
    if len(e) < 12:
        return None
    ab, ok = _backproject(cam, frame, e)
    return e.select(ok), ab


def _no_rim_reason(image, cam: Camera, frame: PlaneFrame, partial, scale: float, coverage: float,
                   min_coverage: float, noise_gl: float) -> str:
    """Why a hole seed is refused: no closed rim, with the share of the turn its best closed edge holds;
    with a partial rim's circle ``partial`` (a fit, or None), the grey levels inside it and on the top
    around it, and, where they differ by less than ``RIM_SAME_LEVEL_SIGMAS`` noise sigmas, that the hole
    shows as bright as the top (only the wall's crescent has an edge: nothing there places the rest)."""
    head = (f"no closed rim found in the hole's region of interest (its best closed edge holds "
            f"{100 * coverage:.0f} % of the turn, {100 * min_coverage:.0f} % required")
    if partial is None:
        return head + ")"
    r, c = partial.radius, partial.center
    rho_in = np.linspace(0.3 * r, max(r - 4 * scale, 0.35 * r), 6)
    rho_out = np.linspace(r + 4 * scale, r + max(0.25, 8 * scale), 6)
    def level(rho):
        pts = (c[None, None, :] + rho[:, None, None] * _CIRCLE_721[None, ::4, :]).reshape(-1, 2)
        uv = np.rint(_project_ab(cam, frame, pts))
        H, W = image.shape[:2]
        ok = np.isfinite(uv[:, 0]) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        return float(median(image[uv[ok, 1].astype(int), uv[ok, 0].astype(int)].astype(np.float64))) if ok.any() else np.nan
    inside, top = level(rho_in), level(rho_out)
    if not (np.isfinite(inside) and np.isfinite(top)):
        return head + ")"
    same = abs(inside - top) < RIM_SAME_LEVEL_SIGMAS * max(noise_gl, 0.3)
    return head + (f"; the hole shows as bright as the top around it ({inside:.0f} against {top:.0f} grey levels, "
                   f"noise {noise_gl:.1f}): only the wall's crescent has an edge, nothing places the rest of the rim)"
                   if same else f"; inside {inside:.0f}, top {top:.0f} grey levels, noise {noise_gl:.1f})")


_CIRCLE_721 = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 721)), np.sin(np.linspace(0, 2 * np.pi, 721))])
_CIRCLE_721.flags.writeable = False  # the ROI outline's unit circle (shared by every call: read-only)


def refine_hole(image, cam: Camera, frame: PlaneFrame, center_ab, radius_mm, *, inner_mm, outer_mm,
                sigma_px=1.0, max_angle_deg=30.0, min_coverage: float = 0.4,
                thickness_mm: float | None = None, _band: dict | None = None) -> RefinedHole:
    """Measure one hole's rim in the image, seeded by a coarse circle in the plane.

    The edge polarity is learnt per hole (dark hole in a bright plate, bright hole in a darker one,
    or mixed around the rim where a back-light is seen on one side and the lit wall on the other):
    edges of either sign vote. Among the closed edges the top rim is the one with the largest
    angular coverage, and the outermost of those within 85 % of it: everything else inside a
    through-hole (the far rim of the visible wall, the see-through aperture) lies inside the top
    rim and covers only part of a turn. ``min_coverage`` is the fraction of the rim's angular
    sectors that must hold edge points. Where the hole's visible wall blurs into the rim, the rim's
    points are moved by the pull its radial profiles give (:func:`_rim_wall_profile`; the plate
    thickness ``thickness_mm``, else the wall's far rim's, else the profiles'). Where more of the turn is
    required than the ROI's edges hold (``min_coverage`` over ``RIM_PARTIAL``), the rim is searched again
    with the edges of a band about the partial one (:func:`_rim_band_edges`; ``_band``: that search's
    edges, their plane points, the noise and the partial rim's centre). Raises EstimationError when no
    rim is found in the ROI, with the cause where it shows (:func:`_no_rim_reason`).
    """
    c0 = np.asarray(center_ab, float)
    r_in = max(radius_mm - inner_mm, 0.25 * radius_mm)
    r_out = radius_mm + outer_mm
    circ = _CIRCLE_721
    poly_out = _project_ab(cam, frame, c0 + r_out * circ)
    poly_in = _project_ab(cam, frame, c0 + r_in * circ)
    if _band is None:
        e, ab, noise_gl = _roi_edges(image, cam, frame, [poly_out], [poly_in], sigma_px, "hole", noise_grid=True)
    else:
        e, ab, noise_gl = _band["edges"], _band["ab_mm"], _band["noise_gl"]
    # Local linear map from plane directions to image directions at every edge point.
    # (both plane axes in one projection: the same values point by point)
    n_pts = len(ab)
    dirs = np.zeros((2 * n_pts, 2))
    dirs[:n_pts, 0] = dirs[n_pts:, 1] = 1.0
    J, mm_uv = _image_direction(cam, frame, np.vstack([ab, ab]), dirs, np.vstack([e.uv_px, e.uv_px]))
    mm_u, mm_v = mm_uv[:n_pts], mm_uv[n_pts:]
    scale = float(median(mm_uv))  # (mm_u then mm_v: np.r_[mm_u, mm_v]'s values, without its ~40 us)
    cmin = np.cos(np.radians(max_angle_deg))
    n_sec = 90

    # The map (px per mm: J / mm_uv), the points and the normals column by column (the values of the (N, 2)
    # expressions, whose broadcasts across two columns take NumPy's slow paths).
    ju_x, ju_y, jv_x, jv_y = J[:n_pts, 0] / mm_u, J[:n_pts, 1] / mm_u, J[n_pts:, 0] / mm_v, J[n_pts:, 1] / mm_v
    ab_x, ab_y, n_x, n_y = (np.ascontiguousarray(a[:, k]) for a in (ab, e.normal) for k in range(2))

    def expected_cos(c):
        rx, ry = ab_x - c[0], ab_y - c[1]
        d_c = _norm2(rx, ry)
        m = np.maximum(d_c, 1e-12)
        ux, uy = rx / m, ry / m  # the unit radial direction in the plane ...
        ix, iy = ju_x * ux + jv_x * uy, ju_y * ux + jv_y * uy  # ... in the image
        m = np.maximum(_norm2(ix, iy), 1e-12)
        ix /= m
        iy /= m
        return n_x * ix + n_y * iy, d_c, rx, ry  # (einsum "ij,ij->i"'s values)

    def vote(c):
        cosang, dist, rx, ry = expected_cos(c)
        keep = np.abs(cosang) > cmin
        kept = keep.nonzero()[0]
        if len(kept) < 12:
            return cosang, dist, keep, []
        # the angular sector of the kept points only (their values of the sector of every point; the
        # angle is the costly part; _sectors: its values)
        sec = _sectors(ry.take(kept), rx.take(kept), n_sec)
        cands = _edge_candidates(dist.take(kept), sec, n_sec, r_in, r_out, 0.5 * scale, min_cov=0.25 * n_sec,
                                 min_per_sector=per_sector)
        return cosang, dist, keep, cands

    # Hough vote seeded by the 3-D circle: radius about the coarse centre, within the ROI, scored by
    # the angular coverage of each radius bin (a fibre segment cannot outvote a whole rim).
    search = min(0.35, 0.5 * radius_mm)
    per_sector = max(1, int(0.3 * 2 * np.pi * radius_mm / n_sec / scale))
    cosang, dist, keep, cands = vote(c0 if _band is None else _band["center_ab_mm"])
    best_cov = max((cv for _, cv in cands), default=0)
    if best_cov < 0.75 * n_sec:
        # The coarse centre does not see most of a rim (drop-outs or shadows cut into the 3-D rim):
        # RANSAC circles through three edge points, scored by the angular coverage of their points
        # within 1 px; the rim (a full circle) outscores the wall's far rim (part of a circle),
        # highlights and fibres.
        cand = _ransac_rim(_rows(ab, keep), c0, r_in, r_out, search, scale, n_sec)
        if cand is not None and cand[0] > best_cov:
            c0 = cand[1]
            cosang, dist, keep, cands = vote(c0)
            best_cov = max((cv for _, cv in cands), default=0)
    fit_p = None
    if _band is None and min_coverage * n_sec > best_cov >= RIM_PARTIAL * n_sec:
        # A partial rim where a nearly closed one is required (a seed without floor points): where the
        # top's texture is about as bright as what the hole shows, the ROI's Canny thresholds (set by
        # its strongest edges and the texture) drop the rim's weak arcs. A second look in a narrow band
        # about the partial rim's circle, with thresholds from the image noise (:func:`_rim_band_edges`):
        # its edges there, the ROI's elsewhere.
        r_part = max(v for v, cv in cands if cv == best_cov)
        fit_p, _ = _fit_rim_window(ab, keep, dist, c0, r_part, _window_between(cands, r_part, scale), scale)
        found = _rim_band_edges(image, cam, frame, fit_p.center, fit_p.radius, scale, sigma_px, noise_gl)
        if found is not None:
            e_b, ab_b = found
            away = (np.abs(_norm2(ab[:, 0] - fit_p.center[0], ab[:, 1] - fit_p.center[1]) - fit_p.radius)
                                  > RIM_BAND_PX * scale).ravel().nonzero()[0]
            band = {"edges": SubpixelEdges(np.vstack([e.uv_px.take(away, axis=0), e_b.uv_px]),
                                           np.vstack([e.normal.take(away, axis=0), e_b.normal]),
                                           np.r_[e.magnitude.take(away), e_b.magnitude]),
                    "ab_mm": np.vstack([_rows(ab, away), ab_b]), "noise_gl": noise_gl, "center_ab_mm": fit_p.center,
                    "partial_coverage": best_cov / n_sec}
            try:
                return refine_hole(image, cam, frame, center_ab, radius_mm, inner_mm=inner_mm, outer_mm=outer_mm,
                                   sigma_px=sigma_px, max_angle_deg=max_angle_deg, min_coverage=min_coverage,
                                   thickness_mm=thickness_mm, _band=band)
            except EstimationError:
                pass  # the band holds no more of the rim: refused below, with the partial rim's reason
    if best_cov < min_coverage * n_sec:
        raise EstimationError(_no_rim_reason(image, cam, frame, fit_p, scale, best_cov / n_sec, min_coverage, noise_gl))
    strong = [(v, cv) for v, cv in cands if cv >= 0.85 * best_cov]
    r0 = max(v for v, _ in strong)
    win = _window_between(cands, r0, scale)
    fit, sel = _fit_rim_window(ab, keep, dist, c0, r0, win, scale)
    idx = sel.ravel().nonzero()[0][fit.inliers]
    pol, frac = _polarity(cosang[idx])
    # A bright aperture (a back-light through the hole) is bounded by the bottom rim wherever the camera
    # sees the wall: where the top rim shows outside it as the parallax predicts, that is the top rim.
    _, _, h_cam = _plane_towards(cam, frame)
    foot = frame.to_2d(np.asarray(cam.center_mm, float)[None])[0]
    outside = (rim_parallax.top_rim_outside(ab, keep, cosang, fit.center, fit.radius, foot, h_cam, scale,
                                            thickness_mm) if pol == -1 else None)
    if outside is not None:
        c0 = outside["center_ab_mm"]
        cosang, dist, keep, cands = vote(c0)
        near_r = [v for v, _ in cands if abs(v - outside["radius_mm"]) < scale]
        r0 = near_r[0] if near_r else outside["radius_mm"]
        win = _window_between(cands, r0, scale)
        fit, sel = _fit_rim_window(ab, keep, dist, c0, r0, win, scale)
        idx = sel.ravel().nonzero()[0][fit.inliers]
        pol, frac = _polarity(cosang[idx])
    others = [{"radius_mm": v, "coverage": cv / n_sec, "offset_px": (v - fit.radius) / scale,
               "role": ("inside the top rim: far rim of the visible wall or the see-through aperture"
                        if v < fit.radius else "outside the top rim: texture on the top surface")}
              for v, cv in cands if abs(v - r0) > 1e-9]
    why = ("the closed edge with the largest angular coverage" if len(strong) == 1 else
           f"the outermost of {len(strong)} closed edges of near-full coverage (the others lie inside the hole)")
    if outside is not None:
        why = (f"the closed edge outside the bright aperture where the parallax puts the top rim (plate thickness "
               f"{outside['thickness_mm']:.2f} mm{'' if thickness_mm is None else ' near the known one'}: the "
               f"aperture is bounded by the bottom rim, {rim_parallax.PARALLAX_SEP_PX:.0f} px or more inside the top rim, "
               f"over {4 * outside['sectors_apart']} deg, where the top rim's edge shows over "
               f"{4 * outside['sectors_held']} deg)")
    sig_px, contrast = _expected_edge_noise_px(noise_gl, e.magnitude[idx], sigma_px)
    wall = _wall_rim_thickness(ab, keep, fit, cam, frame, scale)
    edges = top_edges = e.select(idx)
    edges_ab = _rows(ab, idx)
    prof = _rim_wall_profile(image, cam, frame, fit, edges_ab, scale,
                             thickness_mm if thickness_mm is not None else (wall or {}).get("thickness_mm"),
                             noise_gl, sigma_px)
    wall_profile = None
    corrected = None if prof is None else _rim_wall_correction(cam, frame, fit, e.select(sel.ravel().nonzero()[0]),
                                                                _rows(ab, sel), scale, prof)
    if corrected is not None:
        fit0 = fit
        fit, edges, edges_ab = corrected
        wall_profile = {k: v for k, v in prof.items() if k not in ("shift_px", "theta")}
        wall_profile.update(largest_shift_px=float(prof["shift_px"][np.argmax(np.abs(prof["shift_px"]))]),
                            correction_diameter_mm=float(2 * (fit.radius - fit0.radius)),
                            correction_center_mm=float(np.hypot(*(fit.center - fit0.center))))
    t_par = thickness_mm if thickness_mm is not None else (outside or wall or {}).get("thickness_mm")
    pull = (rim_parallax.dark_wall_pull(image, cam, frame, fit.center, fit.radius, foot, h_cam, scale, t_par, sigma_px)
            if wall_profile is None else None)
    parallax = {"bright_aperture": bool(pol == -1), "top_rim_outside": outside,
                **rim_parallax.bottom_rim_offset(fit.center, fit.radius, foot, h_cam, scale, t_par),
                "thickness_mm": t_par, "dark_wall_pull": pull}
    choice = {"edge": "top rim", "why": why, "polarity": pol, "positive_fraction": frac,
              "competing_edges": others}
    if _band is not None:
        band = {"partial_coverage": _band["partial_coverage"], "band_px": RIM_BAND_PX,
                "high_gl_per_px": _band_threshold(noise_gl, sigma_px)}
        choice["why"] += (f"; completed by a second edge search within {RIM_BAND_PX:.0f} px of the partial rim "
                          f"({100 * band['partial_coverage']:.0f} % of the turn) at a noise-set threshold "
                          f"({band['high_gl_per_px']:.2f} grey levels per px)")
        choice["band_search"] = band
    if parallax["bright_aperture"] or outside is not None or pull is not None:  # (only there: a dark hole's top rim is its outermost)
        choice["parallax"] = parallax
    stats = {"noise_gl": noise_gl, "contrast_gl": contrast, "expected_edge_noise_px": sig_px,
             "fit_rms_px": fit.rms / scale, "seed_center_ab_mm": np.asarray(center_ab, float),
             "seed_radius_mm": float(radius_mm), "roi_radii_mm": (r_in, r_out), "wall_rim": wall,
             "wall_profile": wall_profile, "saturated_fraction": _saturated_fraction(image, top_edges)}
    return RefinedHole(fit=fit, edges=edges, roi_px=[poly_out, poly_in], mm_per_px=scale, polarity=pol,
                       choice=choice, stats=stats, edges_ab_mm=edges_ab)


def _fit_rim_window(ab, keep, dist, c0, r0: float, win: float, scale: float):
    """The rim's robust circle from the kept points within ``win`` of radius ``r0`` about ``c0``
    (``dist``: the points' distances from ``c0``), then twice from those within the inliers' window
    (:func:`_window`, at most ``win``) of the last circle. Returns ``(fit, selection)``."""
    sel = keep & (np.abs(dist - r0) < win)
    # The first two fits only place the window of the next one (>= 0.5 px wide): converged to 1 nm;
    # the last one to 0.1 nm (the IRLS converges linearly: a tighter tolerance only adds iterations).
    # (Two fits instead of three, the final one on the first one's window, moved an ok hole of
    # benchmarks/measure_variety.py from 8 to 60 um (doubtful) onto another edge: the third stays.)
    # (the coverage of the final fit only: the others' is never read)
    fit = fit_circle(_rows(ab, sel), init=(c0, r0), robust=True, scale_floor=0.02 * scale, tol=_TOL_WINDOW,
                     coverage=False)
    for k in range(2):
        d2 = _norm2(ab[:, 0] - fit.center[0], ab[:, 1] - fit.center[1]) - fit.radius  # (ab - center by column)
        sel = keep & (np.abs(d2) < min(_window(d2[sel & _inliers_of(fit, sel)], scale), win))
        fit = fit_circle(_rows(ab, sel), init=(fit.center, fit.radius), robust=True, scale_floor=0.02 * scale,
                         tol=_TOL_WINDOW if k == 0 else _TOL_FINAL, coverage=k == 1)
    return fit, sel


def _plane_towards(cam: Camera, frame: PlaneFrame):
    """The top plane's (normal, d) with the normal toward the camera, and the camera's height above it."""
    n, d = frame.plane.normal, frame.plane.d_mm
    C = np.asarray(cam.center_mm, float)
    if C @ n < d:
        n, d = -n, -d
    return n, d, float(C @ n - d)


_WALL_T = np.geomspace(0.2, 30.0, 160)  # the far rim's thickness grid, mm (3 % steps)
_WALL_T.flags.writeable = False


def _wall_rim_thickness(ab, keep, fit, cam: Camera, frame: PlaneFrame, scale: float, n_sec: int = 90):
    """Plate thickness from the far rim of a through-hole's visible wall.

    The hole's bottom rim, ``T`` below the top, back-projects through the camera onto the top plane as
    the rim circle scaled by ``1 - s`` about the camera's foot ``C_ab`` (``s = T / (h + T)``, ``h``
    the camera's height above the plate): centre ``c + s (C_ab - c)``, radius ``r (1 - s)``. The
    part of it the camera sees (the far side) is an edge inside the top rim. ``T`` is searched on a
    geometric grid (0.2 - 30 mm, 3 % steps) for the circle that the most angular sectors of those
    inner edge points support (within 1 px). Within 1 px a band of neighbouring steps ties (a
    plateau 10-20 % of ``T`` wide), so ``T`` is then fitted by least squares to the points near the
    plateau's middle circle (``_wall_rim_fit``). Returns ``{"thickness_mm", "coverage",
    "n_points", "rms_px"}`` or None (no such rim: the wall looks like what lies behind it, or the
    camera looks straight down the hole).
    """
    dist = _norm2(ab[:, 0] - fit.center[0], ab[:, 1] - fit.center[1])  # (ab - center by column)
    inner = keep & (dist < fit.radius - 2 * scale) & (dist > 0.5 * fit.radius)
    if inner.sum() < 12:
        return None
    _, _, h = _plane_towards(cam, frame)
    c_ab = frame.to_2d(np.asarray(cam.center_mm, float)[None])[0]
    T = _WALL_T
    sf = T / (h + T)
    cen = fit.center[None, :] + sf[:, None] * (c_ab - fit.center)[None, :]
    rad = fit.radius * (1 - sf)
    P = _rows(ab, inner)
    px, py = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    occ = np.zeros((len(T), n_sec), bool)
    # In blocks of thicknesses whose (block, points) arrays stay in cache (160 x 3000 float64 do not).
    blk = max(1, 16384 // len(P))
    for k0 in range(0, len(T), blk):
        dx = px[None, :] - cen[k0 : k0 + blk, :1]
        dy = py[None, :] - cen[k0 : k0 + blk, 1:]
        d = dx * dx  # (the distance in place: np.hypot costs 5-8x more)
        d += dy * dy
        np.sqrt(d, out=d)
        d -= rad[k0 : k0 + blk, None]
        f = (np.abs(d, out=d) < scale).ravel().nonzero()[0]  # (thickness, point) pairs by flat index
        # The sector of the hits only (the angle of every point and thickness is the costly part; _sectors:
        # its values).
        sec = _sectors(dy.ravel().take(f), dx.ravel().take(f), n_sec)
        occ[k0 : k0 + blk].ravel()[(f // len(P)) * n_sec + sec] = True
    cov = occ.sum(1)
    k = int(np.argmax(cov))
    if cov[k] < 0.2 * n_sec:
        return None
    # The plateau: the run of steps about the best within 90 % of its coverage; its middle (geometric)
    # starts the fit.
    lo = hi = k
    while lo > 0 and cov[lo - 1] >= 0.9 * cov[k]:
        lo -= 1
    while hi < len(T) - 1 and cov[hi + 1] >= 0.9 * cov[k]:
        hi += 1
    fitted = _wall_rim_fit(P, fit.center, fit.radius, c_ab, h, float(np.sqrt(T[lo] * T[hi])), scale)
    if fitted is None:
        return {"thickness_mm": float(T[k]), "coverage": float(cov[k] / n_sec), "n_points": 0, "rms_px": None}
    t_fit, n_fit, rms = fitted
    return {"thickness_mm": t_fit, "coverage": float(cov[k] / n_sec), "n_points": n_fit, "rms_px": rms}


def _wall_rim_fit(P, center, radius: float, c_ab, h: float, t0: float, scale: float, iters: int = 30):
    """Least-squares plate thickness from the wall's far-rim points ``P`` (plane coordinates, mm):
    Gauss-Newton on ``s = T / (h + T)`` of the radial residuals ``|P - c - s (C_ab - c)| - r (1 - s)``
    over the points within a window of the current circle (1 px, then three robust sigmas, at least
    0.3 px). Returns ``(T_mm, n_points, rms_px)`` or None (fewer than 12 points)."""
    v = np.asarray(c_ab, float) - center
    s_ = t0 / (h + t0)
    win = scale
    for _ in range(iters):
        d = P - (center + s_ * v)
        rho = _norm2(d[:, 0], d[:, 1])
        res = rho - radius * (1 - s_)
        # (the window's points by index, their residuals gathered once: the values of d[sel], rho[sel], res[sel])
        sel = (np.abs(res) < win).nonzero()[0]
        if len(sel) < 12:
            return None
        res_s = res.take(sel)
        jac = radius - (d.take(sel, axis=0) @ v) / np.maximum(rho.take(sel), 1e-12)
        ds = -float(jac @ res_s) / max(float(jac @ jac), 1e-300)
        s_ = float(min(max(s_ + ds, 1e-6), 0.5))  # (np.clip's value, without its cost on a number)
        # (res_s is not needed in its order again: both medians in place)
        mad = float(median_in_place(np.abs(res_s - median_in_place(res_s))))
        new_win = float(min(max(3 * 1.4826 * mad, 0.3 * scale), scale))
        if abs(ds) * (h + radius) < 1e-7 and new_win == win:
            break
        win = new_win
    d = P - (center + s_ * v)
    res = _norm2(d[:, 0], d[:, 1]) - radius * (1 - s_)
    sel = np.abs(res) < win
    return float(s_ * h / (1 - s_)), int(sel.sum()), float(np.sqrt(np.mean(res[sel] ** 2)) / scale)


def face_strip_prediction(cam: Camera, frame: PlaneFrame, point_ab, outward_ab, thickness_mm: float | None):
    """Where the camera sees the side face below a straight top edge.

    The face is the plane through the edge perpendicular to the top. The camera sees it when its
    centre lies on the face's outer side; the face's bottom edge (``thickness_mm`` below the top)
    then back-projects onto the top plane ``strip`` mm beyond the top edge (along ``outward_ab``).
    Returns ``(visible, strip_mm or None)``.
    """
    return _face_strip_predictor(cam, frame, outward_ab, thickness_mm)(point_ab)


def _face_strip_predictor(cam: Camera, frame: PlaneFrame, outward_ab, thickness_mm: float | None):
    """:func:`face_strip_prediction` along one boundary (one outward direction): the camera's centre and
    height and the direction computed once; returns ``point_ab -> (visible, strip_mm or None)``."""
    C = np.asarray(cam.center_mm, float)
    m3 = frame.direction_to_3d(np.asarray(outward_ab, float)[None])[0]
    _, _, h = _plane_towards(cam, frame)
    known = thickness_mm is not None and np.isfinite(thickness_mm)
    s_ = thickness_mm / (h + thickness_mm) if known else None

    def at(point_ab):
        x_top = frame.to_3d(np.asarray(point_ab, float)[None])[0]
        lever = float((C - x_top) @ m3)
        return (lever > 0, float(s_ * lever)) if known else (lever > 0, None)
    return at


def _top_side_scores(cloud_mm, frame: PlaneFrame, p0, toward_ab, d_ab, t_range, positions, *, halfwidth_mm: float,
                     height_tol_mm: float):
    """How well each offset in ``positions`` (mm along ``toward_ab``, the in-plane direction onto the part,
    from ``p0``) separates the cloud's top surface from what lies beyond it: the top surface's points
    (within ``height_tol_mm`` of the plane) ``halfwidth_mm`` on either side of it, along the line's
    extent ``t_range``. A step from the top surface's point density to none is where the 3-D data see
    the top surface end. Returns ``[(log-likelihood ratio of a density step against none, n_part_side,
    n_beyond), ...]``; the ratio is 0 where the part side is not the denser one."""
    P = np.asarray(cloud_mm, float)
    n, dpl = frame.plane.normal, frame.plane.d_mm
    X0 = frame.to_3d(np.asarray(p0, float)[None])[0]
    m3 = frame.direction_to_3d(np.asarray(toward_ab, float)[None])[0]
    d3 = frame.direction_to_3d(np.asarray(d_ab, float)[None])[0]
    pos = np.asarray(positions, float)
    lo, hi = pos.min() - halfwidth_mm, pos.max() + halfwidth_mm
    # The band first, by one projection of the raw points (no (N, 3) difference array): with a
    # 1 nm margin, then the exact test on the band's points (the same points as testing them all).
    # OpenCV's transform, not ``P @ m3``: NumPy hands that to OpenBLAS's threaded matrix-vector product,
    # which on a loaded machine costs ten times as much (the same values either way).
    # (the offset from the band's middle in the same pass; in chunks of TOP_SIDE_CHUNK points on two reused
    # buffers, so that the projection, its magnitude and the test stay in cache and no fresh array of the
    # cloud's size is touched: the same values and indices)
    mid = float(X0 @ m3) + 0.5 * (lo + hi)
    M, half_w, P3 = np.append(m3, -mid).reshape(1, 4), 0.5 * (hi - lo) + 1e-6, P.reshape(-1, 1, 3)
    C = max(min(TOP_SIDE_CHUNK, len(P)), 1)
    vb, fb = work_buffer("top_side.v", C, float).reshape(C, 1), work_buffer("top_side.flags", C, bool)
    band = [np.zeros(0, np.intp)]
    for a in range(0, len(P), C):
        n_ = min(C, len(P) - a)
        v = cv2.transform(P3[a:a + n_], M, dst=vb[:n_]).reshape(-1)
        band.append(np.less(np.abs(v, out=v), half_w, out=fb[:n_]).ravel().nonzero()[0] + a)
    band = np.concatenate(band)
    # The band's rows by take and their coordinates column by column (P[band] and (N, 3) - (3,) take
    # NumPy's slow paths for rows of three: several times the time, the same values).
    rel = P.take(band, axis=0)
    r0, r1, r2 = rel[:, 0] - X0[0], rel[:, 1] - X0[1], rel[:, 2] - X0[2]
    dot = lambda v3: r0 * v3[0] + r1 * v3[1] + r2 * v3[2]  # noqa: E731 (by column: see refine_line)
    off = dot(m3)
    near = ((off > lo) & (off < hi)).ravel().nonzero()[0]
    r0, r1, r2, off = r0[near], r1[near], r2[near], off[near]
    along = dot(d3)
    top = (np.abs(dot(n) + (X0 @ n - dpl)) < height_tol_mm) & (along >= t_range[0]) & (along <= t_range[1])
    # the top points in [x, x + halfwidth) (part side) and [x - halfwidth, x) (beyond), by sorted counts
    o = np.sort(off[top])
    c_lo, c_x, c_hi = (np.searchsorted(o, e, side="left").tolist()
                       for e in (pos - halfwidth_mm, pos, pos + halfwidth_mm))
    out = []
    for n_in, n_out in zip((b - a for a, b in zip(c_x, c_hi)), (b - a for a, b in zip(c_lo, c_x))):
        N = n_in + n_out
        if N == 0 or n_in <= n_out:
            out.append((0.0, n_in, n_out))
            continue
        ll = n_in * np.log(2 * n_in / N) + (n_out * np.log(2 * n_out / N) if n_out else 0.0)
        out.append((float(ll), n_in, n_out))
    return out


TOP_SIDE_CHUNK = 65536  # cloud points per pass of _top_side_scores' band test
TOP_END_BEYOND = 0.15  # top-surface points beyond a position where the top surface ends, per point on its part side
NARROW_STRIP_PX = 6.0  # a predicted strip narrower than this: its far edge pulls the top edge (blurs into it under 3 px)
MERGED_STRIP_PX = 3.0  # under this the far edge and the top edge make one gradient peak
NARROW_MODEL_PX = 0.05  # error of the two-step profile model (Gaussian blur, uniform face) in px
_PHI = None  # the CDF's cubic pieces on [-8, 8], 1e-3 wide: four coefficient tables (built on first use)


def _phi(z: np.ndarray) -> np.ndarray:
    """Standard normal CDF (no SciPy on the measuring path): on each 1e-3 step of [-8, 8] the cubic that
    takes the CDF's values and slopes (the normal density) at both ends (cubic Hermite, error below
    2e-15, and continuously differentiable: the profile fits' analytic Jacobians are its derivative);
    clipped to the ends of the table beyond (within 7e-16 of 0 and 1). Arrays of any shape, or a number."""
    global _PHI
    if _PHI is None:
        import math

        z_ = np.linspace(-8.0, 8.0, 16001)
        f = np.array([0.5 * (1.0 + math.erf(v / math.sqrt(2.0))) for v in z_])
        d = 1e-3 * np.exp(-0.5 * z_ * z_) / math.sqrt(2.0 * math.pi)  # slope per step
        df = np.diff(f)
        # f(i + t) = c0 + t (c1 + t (c2 + t c3)), t in [0, 1); the last node's row is its value alone
        c1, c2, c3 = (np.append(v, 0.0) for v in (d[:-1], 3 * df - 2 * d[:-1] - d[1:], d[:-1] + d[1:] - 2 * df))
        _PHI = (f, c1, c2, c3)
    if np.ndim(z) == 0:  # (a number: the same steps on a one-element array)
        return _phi(np.reshape(z, 1))[0]
    # the position in the table by direct index, in place (np.clip's and np.interp's wrappers cost more
    # than these ufuncs on the profile fits' small arrays)
    t = np.maximum(z, -8.0)
    np.minimum(t, 8.0, out=t)
    t += 8.0
    t *= 1000.0
    i = t.astype(np.intp)
    t -= i
    c0, c1, c2, c3 = _PHI
    out = c3.take(i)  # (take: the fancy index's values, faster)
    out *= t
    out += c2.take(i)
    out *= t
    out += c1.take(i)
    out *= t
    out += c0.take(i)
    return out


def _two_step_design(o, x, S, strip_mm):
    """The two blurred steps' columns (far edge at ``x - strip_mm``, top edge at ``x``) for every (x, S)
    pair: ``(K, n)`` each."""
    z = np.empty((2, len(x), len(o)))  # (both steps' CDFs in one call)
    np.divide(o[None, :] - (x[:, None] - strip_mm), S[:, None], out=z[0])
    np.divide(o[None, :] - x[:, None], S[:, None], out=z[1])
    f1, f2 = _phi(z)
    return f1, f2


def _two_step_levels(prof, f1, f2):
    """Levels (a, b, c) of ``a + b f1 + c f2`` by linear least squares for each row, and the row's SSE:
    ``prof`` (n,) with ``f1``, ``f2`` (K, n); or profiles ``prof`` (P, n) with ``f1`` (P, K, n) or
    (K, n) (the same columns for every profile) and ``f2`` (K, n): ``(P, K, 3)`` and ``(P, K)``."""
    one = prof.ndim == 1
    if one:
        prof, f1 = prof[None], f1[None]
    n = f1.shape[-1]
    # the normal equations from the columns' sums and products (no (K, n, 3) design array)
    AtA = np.empty(f1.shape[:-1] + (3, 3))
    AtA[..., 0, 0] = n
    AtA[..., 0, 1] = AtA[..., 1, 0] = f1.sum(axis=-1)
    AtA[..., 0, 2] = AtA[..., 2, 0] = f2.sum(axis=-1)
    AtA[..., 1, 1] = np.einsum("...n,...n->...", f1, f1)
    AtA[..., 1, 2] = AtA[..., 2, 1] = np.einsum("...n,...n->...", f1, f2)
    AtA[..., 2, 2] = np.einsum("kn,kn->k", f2, f2)
    AtA += 1e-9 * np.eye(3)
    P, K = len(prof), f2.shape[0]
    Atb = np.empty((P, K, 3))
    Atb[..., 0] = prof.sum(axis=1)[:, None]
    Atb[..., 1] = (f1 @ prof[:, :, None])[..., 0] if f1.ndim == 3 else prof @ f1.T
    Atb[..., 2] = prof @ f2.T
    if AtA.ndim == 3:  # one design for every profile: one factorisation, the profiles as columns
        coef = np.linalg.solve(AtA, Atb.transpose(1, 2, 0)).transpose(2, 0, 1)
        AtA = AtA[None]
    else:
        coef = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    # SSE = |p|^2 - 2 c.Atb + c.AtA.c (= |p|^2 - c.Atb at the solution, up to the 1e-9 ridge); c.AtA.c as
    # the sum of its nine products (c_i AtA_ij) c_j in (i, j) order: the values of
    # np.einsum("pki,pkij,pkj->pk", ...), whose three-operand loop costs several times more
    quad = np.zeros(coef.shape[:2])
    AtA_b = np.broadcast_to(AtA, coef.shape + (3,))
    for i in range(3):
        c_i = coef[..., i]
        for j in range(3):
            quad += c_i * AtA_b[..., i, j] * coef[..., j]
    sse = np.einsum("pn,pn->p", prof, prof)[:, None] - 2 * np.einsum("pki,pki->pk", coef, Atb) + quad
    sse = np.maximum(sse, 0.0)
    return (coef[0], sse[0]) if one else (coef, sse)


def _two_step_fit(o, prof, strip_mm: float, x_lo: float, x_hi: float, s_lo: float, s_hi: float):
    """Least-squares fit of ``a + b Phi((o - x + strip) / S) + c Phi((o - x) / S)`` to ``prof``: a coarse
    grid (0.5 px in ``x`` over ``[x_lo, x_hi]``, 0.4 px in ``S`` over ``[s_lo, s_hi]``; ``o`` and the
    bounds in px units of the caller's choosing), the levels by linear least squares at each node, then
    Levenberg-Marquardt on all five parameters (analytic Jacobian) from the best node, ``x`` and ``S``
    kept within 0.1 of the bounds. Returns ``(x, S, (a, b, c), sse)``."""
    return _two_step_fits([o], [prof], [strip_mm], [x_hi], x_lo, s_lo, s_hi)[0]


def _two_step_fits(os_, profs, strips, x_his, x_lo: float, s_lo: float, s_hi: float) -> list:
    """:func:`_two_step_fit` of several profiles, each with its own offsets, strip and upper position bound:
    the grid profile by profile, one Levenberg-Marquardt for the profiles of equal length (each row
    converges on its own, as alone; the cost of a step is its number of array operations, not its rows)."""
    starts, sse0 = [], []
    for o, prof, strip, x_hi in zip(os_, profs, strips, x_his):
        xs = np.arange(x_lo, x_hi + 1e-12, 0.5)
        ss = np.arange(s_lo, s_hi + 1e-12, 0.4)
        X, S = np.repeat(xs, len(ss)), np.tile(ss, len(xs))  # every (x, S) node, x slowest (meshgrid's "ij")
        coef, sse = _two_step_levels(prof, *_two_step_design(o, X, S, strip))
        k = int(np.argmin(sse))
        starts.append([*coef[k], X[k], S[k]])
        sse0.append(sse[k])
    out = [None] * len(profs)
    groups = {}
    for i, o in enumerate(os_):
        groups.setdefault(len(o), []).append(i)
    for rows in groups.values():
        o = np.array([os_[i] for i in rows])
        p, best = _two_step_lm(o if len(rows) > 1 else o[0], np.array([profs[i] for i in rows]),
                               np.array([starts[i] for i in rows]), [sse0[i] for i in rows],
                               np.array([strips[i] for i in rows], float),
                               (x_lo, np.array([x_his[i] for i in rows], float)), (s_lo, s_hi))
        for j, i in enumerate(rows):
            out[i] = (float(p[j, 3]), float(p[j, 4]), (float(p[j, 0]), float(p[j, 1]), float(p[j, 2])), float(best[j]))
    return out


_LM_TRIALS = 4  # the most dampings _two_step_lm tries in one pass


def _two_step_lm(o, prof, p, best, strip, x_b, s_b, g_b=None, tol=(1e-12, 1e-6), iters: int = 50):
    """Levenberg-Marquardt on ``a + b Phi((o - x + g) / S) + c Phi((o - x) / S)``, for K profiles at once
    (``prof`` (K, n), ``p`` (K, 5) = (a, b, c, x, S) with the strips ``strip`` (K,) fixed, or (K, 6) with
    ``g`` free within ``g_b``; ``best`` (K,) the starting sums of squares; ``o`` (n,) the offsets of every
    profile or (K, n) each its own, and a bound may be a number or (K,) per profile): analytic Jacobian, one damping
    per profile, ``x``, ``S`` and ``g`` kept within 0.1 of their bounds; a profile stops when a step lowers
    its sum of squares by less than ``tol[0]`` of it or moves ``x``, ``S`` and ``g`` by less than ``tol[1]``,
    when a step that moves them by less than ``tol[1]`` does not lower it, or after ``iters`` steps.
    Returns ``(p, sse)``, (K, .) and (K,).

    The profiles are small (K of 1 - 10, n ~50): the cost is the number of array operations, not their
    size, so both steps' CDFs are evaluated in one call, and the CDFs and residuals of an accepted step
    are kept for the next Jacobian (the same values it would compute again)."""
    free = g_b is not None
    p = np.array(p, float)
    best = [float(v) for v in np.asarray(best, float).reshape(-1)]  # (plain floats: see the steps below)
    K, m = p.shape
    o = np.asarray(o, float)
    prof = np.asarray(prof, float)
    strip = None if free else np.broadcast_to(np.asarray(strip, float), (K,))
    lam = [1e-3] * K
    tries = [1] * K  # the dampings each row tried at its last step
    active = np.arange(K)
    inv_sqrt_2pi = 1.0 / np.sqrt(2.0 * np.pi)
    eye = np.eye(m)
    # the bounds of (x, S[, g]) widened by 0.1: (m - 3,), or (K, m - 3) where one differs by profile
    bnd = [x_b, s_b] + ([g_b] if free else [])
    lo_b = np.column_stack(np.broadcast_arrays(*[b[0] for b in bnd])) - 0.1
    hi_b = np.column_stack(np.broadcast_arrays(*[b[1] for b in bnd])) + 0.1
    per_row = lo_b.ndim == 2 and (lo_b.shape[0] > 1 or hi_b.shape[0] > 1)
    lo_b, hi_b = (np.broadcast_to(v, (K, m - 3)) if per_row else v.reshape(-1) for v in (lo_b, hi_b))
    o_rows = o.ndim == 2  # each profile its own offsets

    def evaluate(q, rows):
        """z of both steps (k, 2, n), their CDFs and the residuals at parameters ``q`` of ``rows``
        (None: every profile, without gathers)."""
        st = q[:, 5] if free else (strip if rows is None else strip.take(rows))
        z = np.empty((len(q), 2, o.shape[-1]))
        np.subtract(o.take(rows, axis=0) if o_rows and rows is not None else o if o_rows else o[None, :], q[:, 3:4],
                    out=z[:, 1])
        np.add(z[:, 1], st[:, None], out=z[:, 0])
        z /= q[:, 4:5, None]
        f = _phi(z)
        r = q[:, :1] + q[:, 1:2] * f[:, 0] + q[:, 2:3] * f[:, 1] - (prof if rows is None else prof.take(rows, axis=0))
        return z, f, r

    Z, F, Rs = evaluate(p, None)
    J = np.empty((K, m, o.shape[-1]))
    J[:, 0] = 1.0
    for _ in range(iters):
        if not len(active):
            break
        # While every profile is active, the arrays themselves (no gathers; a row's values change only
        # once it has taken its step, after its last use below). Gathers by take (a fancy index of the
        # rows costs ~5x more on these small arrays; the same values).
        full = len(active) == K
        q0 = p if full else p.take(active, axis=0)
        z, f, r = (Z, F, Rs) if full else (Z.take(active, axis=0), F.take(active, axis=0), Rs.take(active, axis=0))
        b, c, s_ = q0[:, 1:2], q0[:, 2:3], q0[:, 4:5]
        gz = np.exp(-0.5 * z * z) * inv_sqrt_2pi  # (k, 2, n)
        bg1, cg2 = b * gz[:, 0], c * gz[:, 1]
        Ja = J[: len(active)]
        Ja[:, 1:3] = f
        np.divide(-(bg1 + cg2), s_, out=Ja[:, 3])
        np.divide(-(bg1 * z[:, 0] + cg2 * z[:, 1]), s_, out=Ja[:, 4])
        if free:
            np.divide(bg1, s_, out=Ja[:, 5])
        JtJ = Ja @ Ja.transpose(0, 2, 1)
        g = (Ja @ r[:, :, None])[..., 0]
        dg = JtJ.reshape(len(JtJ), m * m)[:, :: m + 1] + 1e-12  # (the diagonal: a strided view of the product)
        # The rows' acceptance, damping and stopping decisions in plain floats (K is small: a NumPy
        # call per decision costs more than the step's arithmetic; the same float64 comparisons).
        # A rejected step only raises the damping tenfold and solves again with the same JtJ and g, so
        # each pass solves and evaluates the next few dampings of every pending row at once and each
        # row walks its own in order: the same steps, decisions and values as one damping per pass, in
        # fewer passes (the cost of a pass is its number of array operations, not its rows). A row's
        # first pass tries as many dampings as it needed at its previous step (up to _LM_TRIALS), later
        # passes _LM_TRIALS.
        pend = list(range(len(active)))  # positions in `active` of the rows still looking for a step
        stop = [False] * len(active)
        first = True
        while pend:
            every = len(pend) == len(active)  # (every row: the arrays themselves, no gathers)
            if every:
                pi, rows, JtJ_p, dg_p, g_p, q0_p = None, active, JtJ, dg, g, q0
            else:
                pi = np.array(pend)
                rows, JtJ_p, dg_p, g_p, q0_p = (v.take(pi, axis=0) for v in (active, JtJ, dg, g, q0))
            rl = rows.tolist()
            n_c = [min(tries[k], _LM_TRIALS) for k in rl] if first else [_LM_TRIALS] * len(rl)
            lams = []  # each row's dampings, by the same tenfold products as one rejection after another
            for k, nk in zip(rl, n_c):
                lk = [lam[k]]
                for _ in range(nk - 1):
                    lk.append(lk[-1] * 10)
                lams.extend(lk)
            single = len(lams) == len(rl)
            if not single:  # the trials of a row side by side: (sum of n_c, ...)
                rows_c = np.repeat(rows, n_c)
                JtJ_p, dg_p, g_p, q0_p = (np.repeat(v, n_c, axis=0) for v in (JtJ_p, dg_p, g_p, q0_p))
            else:
                rows_c = rows
            A = JtJ_p + np.array(lams)[:, None, None] * dg_p[:, :, None] * eye
            q = q0_p + np.linalg.solve(A, -g_p[..., None])[..., 0]
            qb = q[:, 3:]
            if per_row:
                np.minimum(np.maximum(qb, lo_b.take(rows_c, axis=0), out=qb), hi_b.take(rows_c, axis=0), out=qb)
            else:
                np.minimum(np.maximum(qb, lo_b, out=qb), hi_b, out=qb)
            allk = every and full and single
            zq, fq, rq = evaluate(q, None if allk else rows_c)
            sq = np.einsum("kn,kn->k", rq, rq).tolist()
            # how far each trial moved its row's (x, S[, g]) (the largest of them)
            mv = np.abs(qb - (p[:, 3:] if allk else p.take(rows_c, axis=0)[:, 3:])).max(axis=1).tolist()
            nxt, took = [], []
            j0 = 0
            for i, k, nk in zip(pend, rl, n_c):
                b0 = best[k]
                if first:
                    tries[k] = 0
                for jc in range(j0, j0 + nk):
                    moved = mv[jc]
                    tries[k] += 1
                    if sq[jc] <= b0:
                        stop[i] = b0 - sq[jc] <= tol[0] * max(b0, 1e-30) or moved < tol[1]
                        best[k], lam[k] = sq[jc], max(lam[k] / 10, 1e-9)
                        took.append(jc)
                        break
                    # A step that moves less than the tolerance and still does not lower the sum of
                    # squares: the minimum is reached to rounding (more damping only shrinks the step).
                    lam[k] *= 10
                    if lam[k] > 1e8 or moved < tol[1]:
                        stop[i] = True
                        break
                else:
                    nxt.append(i)
                j0 += nk
            if len(took) == len(rl) and allk:  # every profile took its step: the new arrays themselves
                p, Z, F, Rs = q, zq, fq, rq
            elif len(took) == len(rl) and single:
                p[rows], Z[rows], F[rows], Rs[rows] = q, zq, fq, rq
            elif took:
                tj = np.array(took)
                ra = rows_c[tj]
                p[ra], Z[ra], F[ra], Rs[ra] = (v.take(tj, axis=0) for v in (q, zq, fq, rq))
            pend = nxt
            first = False
        if any(stop):
            active = active[~np.array(stop, bool)]
    return p, np.array(best)


def _two_step_top_offset(image, cam: Camera, frame: PlaneFrame, point_ab, dir_ab, toward_ab, length_mm: float,
                         strip_mm: float, scale: float):
    """The top edge of a narrow side-face strip whose far edge blurs into it, from the mean grey-level
    profile across the boundary (:func:`_two_step_profiles`): two blurred steps ``strip_mm`` apart
    (background -> face at ``x - strip``, face -> top at ``x``, offsets toward the part), any three levels,
    one blur. ``x`` from 1 px beyond ``point_ab`` to one strip and 1 px onto the part (the merged edge lies
    between the two), the blur 0.6 - 3 px: :func:`_two_step_fit`. Returns ``{"offset_mm"`` (from
    ``point_ab``), ``"blur_px", "levels", "rms_gl"}`` or None (too few samples). (refine_line fits both
    halves of a boundary at once: :func:`_two_step_top_offsets`.)"""
    return _two_step_top_offsets(image, cam, frame, [point_ab], dir_ab, toward_ab, length_mm, [strip_mm], scale)[0]


def _two_step_top_offsets(image, cam: Camera, frame: PlaneFrame, points_ab, dir_ab, toward_ab, length_mm: float,
                          strips_mm, scale: float) -> list:
    """:func:`_two_step_top_offset` at several points of one boundary (each with its own strip), the
    profiles fitted together (:func:`_two_step_fits`): a list of its results (None where too few samples)."""
    sampled = _two_step_profiles(image, cam, frame, points_ab, dir_ab, toward_ab, length_mm, strips_mm, scale)
    have = [i for i, v in enumerate(sampled) if v is not None]
    # in px units (the fit's grid steps and bounds are in px)
    fits = _two_step_fits([sampled[i][0] / scale for i in have], [sampled[i][1] for i in have],
                          [strips_mm[i] / scale for i in have], [strips_mm[i] / scale + 1.0 for i in have],
                          -1.0, 0.6, 3.0) if have else []
    out = [None] * len(sampled)
    for i, (x, S, (a, b, c), sse) in zip(have, fits):
        out[i] = {"offset_mm": float(x * scale), "blur_px": float(S), "levels": [float(a), float(a + b), float(a + b + c)],
                  "rms_gl": float(np.sqrt(sse / len(sampled[i][0])))}
    return out


def _two_step_profiles(image, cam: Camera, frame: PlaneFrame, points_ab, dir_ab, toward_ab, length_mm: float,
                       strips_mm, scale: float) -> list:
    """The mean grey-level profile across a boundary at each of ``points_ab``: rows across it over 90 % of
    ``length_mm`` (240 of them), sampled every 0.25 px from the point's strip and 6 px beyond it to as far
    onto the part. Returns ``[(o, profile) or None, ...]`` (offsets in mm toward the part, (n,) each; None:
    fewer than 20 rows inside the image)."""
    D, N = (np.asarray(v, float) for v in (dir_ab, toward_ab))
    t = np.linspace(-0.45 * length_mm, 0.45 * length_mm, 240)
    # Each row projected at three offsets (its ends and its middle), the samples between them by the
    # quadratic through those (the lens map's curvature over a row of ~20 px: well under 1e-4 px); every
    # point's rows in one projection.
    nodes = [np.array([-(w + 6 * scale), 0.0, w + 6 * scale]) for w in strips_mm]
    rows = [np.asarray(p_, float) + t[:, None, None] * D + nd[None, :, None] * N for p_, nd in zip(points_ab, nodes)]
    uv3s = _project_ab(cam, frame, np.concatenate(rows).reshape(-1, 2)).reshape(len(rows), len(t), 3, 2)
    H, W = image.shape[:2]
    out = []
    for uv3, nd in zip(uv3s, nodes):
        o = np.arange(nd[0], nd[2] + 1e-12, 0.25 * scale)
        lag = np.stack([(o - nd[1]) * (o - nd[2]) / ((nd[0] - nd[1]) * (nd[0] - nd[2])),
                        (o - nd[0]) * (o - nd[2]) / ((nd[1] - nd[0]) * (nd[1] - nd[2])),
                        (o - nd[0]) * (o - nd[1]) / ((nd[2] - nd[0]) * (nd[2] - nd[1]))])  # (3, n)
        # rows inside the image: their three nodes within it by 0.5 px (the samples lie between them)
        # (node by node and coordinate by coordinate: reductions across short axes cost more)
        ok = np.ones(len(uv3), bool)
        for j in range(3):
            x, y = uv3[:, j, 0], uv3[:, j, 1]
            ok &= np.isfinite(x) & np.isfinite(y) & (x >= 0.5) & (x <= W - 1.5) & (y >= 0.5) & (y <= H - 1.5)
        if ok.sum() < 20:
            out.append(None)
            continue
        u3 = uv3 if ok.all() else uv3.take(ok.ravel().nonzero()[0], axis=0)  # (the rows inside: uv3[ok], by take)
        uv = (lag.T @ u3).reshape(-1, 2).astype(np.float32)  # (rows, n, 2)
        # the samples' bounding box only, as float32 (bilinear: the same values as on the whole image)
        xs_, ys_ = u3[..., 0], u3[..., 1]
        lo_, hi_ = (xs_.min(), ys_.min()), (xs_.max(), ys_.max())
        c0, r0 = max(int(lo_[0]) - 2, 0), max(int(lo_[1]) - 2, 0)
        src = image[r0:int(hi_[1]) + 4, c0:int(hi_[0]) + 4]
        crop = work_buffer("two_step.crop", src.size, np.float32).reshape(src.shape)  # (src.astype's values)
        np.copyto(crop, src)
        # (the maps as (rows, n): the same value at every sample as an (N, 1) map, whose one-pixel rows
        # cost remap ~4x more)
        vals = cv2.remap(crop, (uv[:, 0] - c0).reshape(-1, len(o)), (uv[:, 1] - r0).reshape(-1, len(o)), cv2.INTER_LINEAR)
        out.append((o, vals.mean(axis=0, dtype=np.float64)))
    return out


WALL_PROFILE_SECTORS = 48      # angular sectors of a hole's rim profile (7.5 deg)
WALL_PROFILE_RAYS = 4          # radial profiles averaged per sector
WALL_RESOLVED_PX = 1.2         # a wall strip at least this wide is resolved by the raw image's profile
WALL_MIN_FIT_SHARE = 0.5       # share of the resolved wall sectors whose profile fit must be good
WALL_APART_BLURS = 3.5         # a strip wider than this many (lens + smoothing) blurs no longer pulls the rim
WALL_NEAR_SECTORS = 3          # a sector without a good fit takes the wall level of a good one this near
WALL_CHECK_PX = 0.06           # a good sector's edge points lie within this of where its profile puts them
WALL_LM_STEPS = 8              # Levenberg-Marquardt steps of the sectors' profile fits (most stop after 2 - 4;
#                                4 moved an ok hole of benchmarks/measure_independent.py scene 2 from -0.4 to +4.8 um)
WALL_SHARE_AGREE = 0.2         # a wall beyond both levels: the good sectors' shares agree within this (median)


def _peak_shift_px(b, c, g, S, sigma_px: float):
    """Where the sub-pixel Canny detector (Gaussian ``sigma_px``, central difference, log-parabola through
    three pixels) puts the edge on a profile ``b Phi((o + g) / S) + c Phi(o / S)`` (top edge at 0, the
    wall's far edge ``g`` inside), minus where it puts it on the single step ``(b + c) Phi(o / S)``:
    the wall's pull in px, averaged over ten pixel phases (the rim crosses the pixel grid at every
    phase). Negative: toward the wall. Scalars or arrays of one shape (one pull each)."""
    b, c, g, S = (np.asarray(v, float) for v in (b, c, g, S))
    shape = np.broadcast_shapes(b.shape, c.shape, g.shape, S.shape)
    b, c, g, S = (np.broadcast_to(v, shape).reshape(-1, 1, 1) for v in (b, c, g, S))
    St = np.hypot(S, sigma_px)
    k = _PEAK_K
    # The four CDFs in one call (elementwise: the values of four calls): the wall's step at ``g`` and the
    # top's at 0, one pixel either side of each sample.
    z = np.empty((4,) + np.broadcast_shapes(g.shape, k.shape))
    np.add(k + 1, g, out=z[0])
    np.add(k - 1, g, out=z[1])
    z[2], z[3] = k + 1, k - 1
    z /= St
    f = _phi(z)
    top = f[2] - f[3]  # the top step's central difference per unit height (both estimates use it)

    def est(D):
        # the local maximum nearest the top edge (the wall's far edge, resolved, is another one)
        peak = (D[..., 1:-1] >= D[..., :-2]) & (D[..., 1:-1] > D[..., 2:])
        w = np.where(peak, _PEAK_ABS_K, np.inf)
        j = np.argmin(w, axis=-1).ravel()  # (the peak's sample less one: 0 .. 10)
        # D and k at the peak and its neighbours by flat index (np.take_along_axis's values: its overhead
        # costs more than the arithmetic here)
        n_k = D.shape[-1]
        at = np.arange(0, D.size, n_k) + j
        ix = np.concatenate([at, at + 1, at + 2])
        kx = at % _PEAK_K.size + 1
        none = np.isinf(w.take(np.arange(0, w.size, n_k - 2) + j))
        if none.any():  # no local maximum in a row: the first sample (j = 0, its left neighbour the last one)
            row = at - j
            ix = np.where(np.concatenate([none] * 3), np.concatenate([row + n_k - 1, row, row + 1]), ix)
            kx = np.where(none, kx - j - 1, kx)
        lm, l0, lp = np.log(np.maximum(D.take(ix), 1e-300)).reshape(3, *D.shape[:-1])
        den = lm - 2 * l0 + lp
        kj = _PEAK_K.take(kx).reshape(D.shape[:-1])
        return np.mean(kj + 0.5 * (lm - lp) / np.where(den < 0, den, -1e-300), axis=-1)

    # The single step (b + c) Phi(o / S): |(b + c) top|, the values of the two-step expression with the
    # wall's height and strip 0 (0 * a finite number adds nothing). Where every profile has the same
    # height and blur (a back-lit hole's levels, one blur), one row of it serves all.
    bc = b + c
    one = len(bc) > 1 and bool(np.all(bc == bc[0]) and np.all(St == St[0]))
    single = est(np.abs(bc[:1] * top[:1] if one else bc * top))
    out = est(np.abs(b * (f[0] - f[1]) + c * top)) - single
    return float(out[0]) if shape == () else out.reshape(shape)


_PEAK_K = np.arange(-6.0, 7.0)[None, None, :] + np.linspace(0.0, 1.0, 10, endpoint=False)[None, :, None]  # (1, 10, 13)
_PEAK_K.flags.writeable = False  # _peak_shift_px's samples: 13 pixels about the edge at ten phases
_PEAK_ABS_K = np.abs(_PEAK_K[..., 1:-1])  # (the interior samples' distances from the edge)
_PEAK_ABS_K.flags.writeable = False


_WALL_O = np.arange(-6.0, 6.0 + 1e-9, 0.25)  # the rim profiles' radial samples, px from the rim
_WALL_O.flags.writeable = False
_WALL_GRIDS = {}


def _wall_grid(free: bool):
    """The wall profile fits' coarse grid (:func:`_rim_wall_profile`'s ``fit_sectors``), the same for
    every hole: its nodes ``X, S, G`` (0.5 px in x and g, 0.4 px in S; ``G`` zero for fixed strips),
    ``o - X`` per node, and the top step's columns ``f2`` with, for free strips, the wall's ``f1``
    (None for fixed strips: each sector's own). Built on first use, read-only."""
    if free not in _WALL_GRIDS:
        o = _WALL_O
        xs, ss = np.arange(-1.5, 1.51, 0.5), np.arange(0.4, 2.41, 0.4)
        gs = np.arange(0.5, 6.01, 0.5) if free else np.zeros(1)
        X, S, G = (v.ravel() for v in np.meshgrid(xs, ss, gs, indexing="ij"))
        oX = o[None, :] - X[:, None]
        f2 = _phi(oX / S[:, None])
        f1 = _phi((oX + G[:, None]) / S[:, None]) if free else None
        for v in (X, S, G, oX, f2) + ((f1,) if free else ()):
            v.flags.writeable = False
        _WALL_GRIDS[free] = (X, S, G, oX, f1, f2)
    return _WALL_GRIDS[free]


def _rim_wall_profile(image, cam: Camera, frame: PlaneFrame, fit, ab_edges, scale: float,
                      thickness_mm: float | None, noise_gl: float, sigma_px: float) -> dict | None:
    """The pull of a through-hole's visible wall on its top rim, from the rim's radial grey-level profiles.

    Inside the far side of the rim (away from the camera's foot ``F``) the camera sees the wall as a
    strip ``g = s (R + (c - F) . u) / mm_per_px`` px wide (``s = T / (h + T)``). Per angular sector the
    mean radial profile of the raw image (not pre-smoothed, where a strip of ``WALL_RESOLVED_PX`` or more
    is resolved) is fitted as two blurred steps ``g`` apart (hole -> wall -> top: three levels, one blur,
    the top edge's position free; :func:`_two_step_fit`). With the thickness unknown, the strip is first
    fitted free on the sectors of the longest lever and ``s`` taken as their median. The wall's grey level
    and the blur give the pull the sub-pixel detector gets there (:func:`_peak_shift_px`); sectors whose
    strip is too narrow to resolve, or whose fit is poor, take the wall level of a good sector at most
    ``WALL_NEAR_SECTORS`` away when it lies between the hole's and the top's (else no pull is taken
    there). A fit is good when its rms is within three times the mean profile's noise plus 1 % of the
    step, its blur within 25 % and its top edge within 0.25 px of the sectors' medians, and the
    detector's own points ``ab_edges`` (the rim's inliers, plane mm) in the sector lie within
    ``WALL_CHECK_PX`` of the profile's top edge plus the pull. At least three sectors and half the
    resolved ones must be good. Only the sectors that are fitted are sampled.

    Returns ``{"shift_px": (K,) pull per sector (negative: inward), "theta": (K,) sector angles,
    "thickness_mm", "thickness_source", "blur_px", "wall_level" (median share of the step at the wall's
    far edge), "sectors_fitted", "sectors_wall", "check_px" (median miss of that check),
    "sectors_uncorrected"}``, or None (the camera looks down the hole, no wall strip, a fitted sector's
    profile leaves the image, or too few good fits: the budget's wall term then bounds the pull)."""
    K, n_r = WALL_PROFILE_SECTORS, WALL_PROFILE_RAYS
    c = np.asarray(fit.center, float)
    R = float(fit.radius)
    _, _, h = _plane_towards(cam, frame)
    F = frame.to_2d(np.asarray(cam.center_mm, float)[None])[0]
    theta = -np.pi + (np.arange(K) + 0.5) * 2 * np.pi / K
    rays = theta[:, None] + (np.arange(n_r) - (n_r - 1) / 2)[None, :] * (2 * np.pi / K / n_r)
    u = np.stack([np.cos(rays), np.sin(rays)], axis=-1)  # (K, n_r, 2)
    lever = R + u @ (c - F)  # mm, (K, n_r)
    if lever.max() <= 0:
        return None
    lev_mean = lever.mean(axis=1)

    def strips(T):
        """The strip per sector (px) for thickness T, and the sectors where it merges with the rim or
        pulls it (a wider strip is a separate edge: its pull under 0.01 px)."""
        g_ = np.maximum(T / (h + T) * lever / scale, 0.0).mean(axis=1)
        return g_, ((g_ > 0.3) & (g_ < WALL_APART_BLURS * np.hypot(1.2, sigma_px))).ravel().nonzero()[0]

    # The detector's own points check the model: in a sector where the profile puts the top edge x px
    # from the circle and the pull at p px, the sector's edge points lie x + p from it.
    rel = ab_edges - c
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    res_px = (_norm2(rel[:, 0], rel[:, 1]) - R) / scale
    sec = np.floor((ang + np.pi) / (2 * np.pi) * K).astype(int) % K
    pts_k = np.bincount(sec, minlength=K)
    # A sector with fewer than the check's 3 edge points (a rim of few px: a 2 mm hole at 0.05 mm/px has
    # ~2.6 a sector) is checked on its own points and its two neighbours' (the profile's top edge plus the
    # pull varies little over 22.5 deg); a sector with 3 or more, on its own, as before.
    thin = pts_k < 3
    pts_k = np.where(thin, pts_k + np.roll(pts_k, 1) + np.roll(pts_k, -1), pts_k)

    def too_few(ks, resolved):
        """Whether fewer of the sectors ``ks`` than the resolved ones need (at least 3, and
        WALL_MIN_FIT_SHARE of ``resolved``) have the 3 edge points a sector's check needs (below): then
        the answer is None whatever the fits give, and they are not made."""
        return sum(1 for k in ks if pts_k[k] >= 3) < max(3, WALL_MIN_FIT_SHARE * len(resolved))

    if thickness_mm is not None:
        g, wall = strips(float(thickness_mm))
        resolved = [k for k in wall if g[k] >= WALL_RESOLVED_PX]
        if len(wall) < 3 or too_few(resolved, resolved):
            return None
    o = _WALL_O
    H, W = image.shape[:2]
    prof = np.full((K, len(o)), np.nan)  # the mean radial profile of each sector, once sampled
    sampled = np.zeros(K, bool)

    def sample(ks) -> bool:
        """Sample the profiles of the sectors ``ks`` (those not sampled yet; the others are never
        fitted): False where a sample would leave the image (then no answer)."""
        ks = [k for k in ks if not sampled[k]]
        if not ks:
            return True
        ab = c + (R + o[None, None, :, None] * scale) * u[ks][:, :, None, :]
        uv = _project_ab(cam, frame, ab.reshape(-1, 2))
        if not np.all(np.isfinite(uv)):
            return False
        # (column by column: a reduction along axis 0 of an (N, 2) array is ~25x slower)
        lo, hi = np.array([uv[:, 0].min(), uv[:, 1].min()]), np.array([uv[:, 0].max(), uv[:, 1].max()])
        if lo[0] < 1 or lo[1] < 1 or hi[0] > W - 2 or hi[1] > H - 2:
            return False
        x0, y0 = int(lo[0]) - 1, int(lo[1]) - 1
        crop = image[y0:int(hi[1]) + 3, x0:int(hi[0]) + 3].astype(np.float32)
        uv = (uv - [x0, y0]).astype(np.float32)
        # (maps of one row per ray, its samples along it: the samples of (N, 1) maps, which cost ~4x more)
        vals = cv2.remap(crop, np.ascontiguousarray(uv[:, 0]).reshape(-1, len(o)),
                         np.ascontiguousarray(uv[:, 1]).reshape(-1, len(o)), cv2.INTER_LINEAR)
        # The rays' mean per sector in float64: the sum ray by ray, then / n_r (the values of
        # .mean(axis=1, dtype=np.float64), whose cast reduction across the middle axis costs ~10x more).
        vals = vals.reshape(len(ks), n_r, len(o))
        acc = vals[:, 0].astype(np.float64)
        for j in range(1, n_r):
            acc += vals[:, j]
        prof[ks] = acc / n_r
        sampled[ks] = True
        return True

    noise = noise_gl / np.sqrt(n_r)

    def fit_sectors(ks, g_px=None):
        """{k: (x, S, (a, b, c), rms, g)} of sectors ``ks``: the strips fixed at ``g_px`` (per sector), or
        free (0.5 - 6 px). The best node of a coarse grid (0.5 px in x and g, 0.4 px in S; the levels
        linear at each node), then Levenberg-Marquardt on all the sectors at once (at most WALL_LM_STEPS
        steps: a row still moving then moves by well under 0.01 px)."""
        ks = list(ks)
        if not ks:
            return {}
        X, S, G, oX, f1, f2 = _wall_grid(g_px is None)
        # every sector's grid at once: the strips free (one design for all), or each sector's own
        if g_px is not None:
            f1 = _phi((oX[None] + np.asarray(g_px, float)[:, None, None]) / S[None, :, None])
        coef, sse = _two_step_levels(prof[ks], f1, f2)
        j = np.argmin(sse, axis=1)
        r_ = np.arange(len(ks))
        start = np.column_stack([coef[r_, j], X[j], S[j]] + ([G[j]] if g_px is None else []))
        sse0 = sse[r_, j]
        p, best = _two_step_lm(o, prof[ks], start, sse0, None if g_px is None else np.asarray(g_px, float),
                               (-1.5, 1.5), (0.4, 2.4), (0.5, 6.0) if g_px is None else None, tol=(1e-7, 1e-4), iters=WALL_LM_STEPS)
        return {k: (p[i, 3], p[i, 4], tuple(p[i, :3]), float(np.sqrt(best[i] / len(o))),
                    p[i, 5] if g_px is None else g_px[i]) for i, k in enumerate(ks)}

    def good(fits, pull=None):
        """Indices of the fits (dict k -> fit) that pass the rms, blur and position checks. With ``pull``
        (k -> the detector's pull there), the position checked is where the detector puts the edge
        (the top edge plus the pull) instead of the top edge."""
        if not fits:
            return []
        S_med = median(np.array([f[1] for f in fits.values()]))
        xs = {k: f[0] + (0.0 if pull is None else pull[k]) for k, f in fits.items()}
        x_med = median(np.array(list(xs.values())))
        return [k for k, (x, S, lv, rms, _) in fits.items()
                if rms <= 3 * noise + 0.01 * abs(lv[1] + lv[2]) and abs(S / S_med - 1) <= 0.25
                and abs(xs[k] - x_med) <= 0.25 and abs(lv[1] + lv[2]) > 10 * noise]

    if thickness_mm is None:
        far = [k for k in np.argsort(-lev_mean)[: K // 6] if lev_mean[k] > 0]
        if not sample(far):
            return None
        fits = fit_sectors(far)
        ok = [k for k in good(fits) if fits[k][4] >= WALL_RESOLVED_PX]
        if len(ok) < 3:
            return None
        s_k = np.array([fits[k][4] * scale / lev_mean[k] for k in ok])
        s_ = float(median(s_k))
        if float(median(np.abs(s_k / s_ - 1))) > 0.1:
            return None
        T, src = s_ * h / (1 - s_), "the wall strip in the rim's profile"
    else:
        T, src = float(thickness_mm), "plate thickness"
    g, wall = strips(T)  # px per sector
    if len(wall) < 3:
        return None
    resolved = [k for k in wall if g[k] >= WALL_RESOLVED_PX]
    if too_few(resolved, resolved) or not sample(resolved):
        return None
    fits = fit_sectors(resolved, [float(g[k]) for k in resolved])
    shift = np.zeros(K)
    ok, miss = [], []
    gk = good(fits)
    if too_few(gk, resolved) and fits:
        # The top edge's place against the circle varies around the rim by more than the check allows
        # where the pull does (a wall darker than both the top and a back-light behind the hole: the
        # two edges of opposite sign push each other apart by up to ~1 px): the place the detector
        # should see, the top edge plus its pull, is checked instead (its points then check it again).
        ks = list(fits)
        pulls = _peak_shift_px([fits[k][2][1] for k in ks], [fits[k][2][2] for k in ks], g[ks],
                               [fits[k][1] for k in ks], sigma_px)
        gk = good(fits, dict(zip(ks, np.atleast_1d(pulls))))
    if too_few(gk, resolved):  # (a sector passes only with a good fit)
        return None
    if gk:
        shift[gk] = _peak_shift_px([fits[k][2][1] for k in gk], [fits[k][2][2] for k in gk], g[gk],
                                   [fits[k][1] for k in gk], sigma_px)
    for k in gk:
        x = fits[k][0]
        r_k = res_px[(sec - k + 1) % K < 3] if thin[k] else res_px[sec == k]
        if len(r_k) >= 3:
            miss.append(abs(x + shift[k] - float(median(r_k))))
            if miss[-1] <= WALL_CHECK_PX:
                ok.append(k)
                continue
        shift[k] = 0.0  # not checked, or the check failed: as a sector without a good fit (below)
    if len(ok) < 3 or len(ok) < WALL_MIN_FIT_SHARE * len(resolved):
        return None
    S_med = float(median(np.array([fits[k][1] for k in ok])))
    # The wall's share of the step (b / (b + c)) per sector; elsewhere that of the nearest good sectors
    # within WALL_NEAR_SECTORS, where it lies between the hole's and the top's levels (the pull is then
    # under that share of the strip), or where every good sector sees the wall beyond both levels (a wall
    # darker than the top and a back-light behind the hole: share > 1) with shares that agree within
    # WALL_SHARE_AGREE; otherwise none is taken.
    Wk = np.array([fits[k][2][1] / (fits[k][2][1] + fits[k][2][2]) for k in ok])
    th_ok = theta[ok]
    order = np.argsort(th_ok)
    W_all = np.interp(theta, th_ok[order], Wk[order], period=2 * np.pi)
    near = np.min(np.abs((np.arange(K)[:, None] - np.asarray(ok)[None, :] + K // 2) % K - K // 2), axis=1)
    W_med = float(median(Wk))
    beyond = bool((np.all(Wk > 1.0) or np.all(Wk < 0.0)) and median(np.abs(Wk / W_med - 1)) <= WALL_SHARE_AGREE)
    rest = [k for k in wall if k not in ok and near[k] <= WALL_NEAR_SECTORS
            and (0.0 <= W_all[k] <= 1.0 or beyond)]
    if rest:
        shift[rest] = _peak_shift_px(W_all[rest], 1.0 - W_all[rest], g[rest], S_med, sigma_px)
    return {"shift_px": shift, "theta": theta, "thickness_mm": float(T), "thickness_source": src,
            "blur_px": S_med, "wall_level": float(median(Wk)), "sectors_fitted": len(ok), "sectors_wall": int(len(wall)),
            "check_px": float(median(np.array(miss))),
            "sectors_uncorrected": int(sum(1 for k in wall if shift[k] == 0.0 and k not in ok))}


def _rim_wall_correction(cam: Camera, frame: PlaneFrame, fit, edges: SubpixelEdges, ab, scale: float, prof: dict):
    """The final fit's points (``edges``, ``ab`` in the plane) moved outward by the wall's pull at their
    angle (``prof["shift_px"]``, interpolated between sectors) and the circle refitted as the final fit
    was (no pull: the same circle). Returns ``(fit, inlier edges, their moved plane points)``, or None
    when the refit moves the circle by more than 1 px."""
    rel = ab - fit.center
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    sh = np.interp(ang, prof["theta"], prof["shift_px"], period=2 * np.pi)
    ab2 = ab - (sh * scale / np.maximum(_norm2(rel[:, 0], rel[:, 1]), 1e-12))[:, None] * rel
    new = fit_circle(ab2, init=(fit.center, fit.radius), robust=True, scale_floor=0.02 * scale, tol=_TOL_FINAL)
    if abs(new.radius - fit.radius) > scale or np.hypot(*(new.center - fit.center)) > scale:
        return None
    ab_in = _rows(ab2, new.inliers)  # (the rows of ab2[idx], by take, once)
    return new, replace(edges.select(new.inliers), uv_px=_project_ab(cam, frame, ab_in)), ab_in


def _line_extent(cam: Camera, frame: PlaneFrame, p0, d, image_shape):
    """The part of the plane line ``p0 + t d`` (``t`` in mm, -200 .. 200 in 0.1 mm steps) that projects
    into the image (2 px inside its border): ``(t_first, t_last)`` of the positions that do, or None where
    fewer than two do. Every 10th position first (an image holds a few cm of the line: most positions
    fall outside); where those inside form one run, only the positions between its ends and their
    outside neighbours are projected besides (the positions inside are one interval: the same extent),
    otherwise all of them."""
    t = np.linspace(-200, 200, 4001)
    H, W = image_shape[:2]

    def inside_of(tt):
        uv = _project_ab(cam, frame, p0 + tt[:, None] * d)
        x, y = uv[:, 0], uv[:, 1]  # (column by column: see refine_line)
        return np.isfinite(x) & np.isfinite(y) & (x > 2) & (x < W - 3) & (y > 2) & (y < H - 3)

    run = inside_of(t[::10]).ravel().nonzero()[0]
    if len(run) and run[-1] - run[0] + 1 == len(run):
        j0, j1 = 10 * int(run[0]), 10 * int(run[-1])
        # (np.r_'s and np.unique's indices by plain ranges: ~50 us less, the same positions)
        near = t[list(range(max(j0 - 9, 0), j0)) + list(range(j1 + 1, min(j1 + 10, len(t))))]
        t_in = np.concatenate([near[inside_of(near)], t[[j0] if j0 == j1 else [j0, j1]]])
    else:
        t_in = t[inside_of(t)]
    return (float(t_in.min()), float(t_in.max())) if len(t_in) >= 2 else None


def refine_line(image, cam: Camera, frame: PlaneFrame, point_ab, direction_ab, *, object_side: float | None,
                inner_mm, outer_mm, sigma_px=1.0, max_angle_deg=30.0, thickness_mm: float | None = None,
                max_inward_mm: float | None = None, cloud_mm=None, cloud_pitch_mm: float | None = None,
                thickness_u: tuple = (0.01, "fit")) -> RefinedLine:
    """Measure one straight boundary in the image, seeded by a coarse line in the plane.

    ``object_side`` (+1/-1: the part lies on the +normal/-normal side) makes the ROI asymmetric
    (``outer_mm`` onto the part, ``inner_mm`` off it); None for a symmetric ROI of ``inner_mm``.
    ``max_inward_mm``: the top edge lies at most this far inside the seed (the 3-D data see the top
    surface out to the seed); ``thickness_mm``: the plate's, for the side-face prediction;
    ``cloud_pitch_mm``: the raw cloud's lateral pitch (3-D hypotheses closer than it are not resolved).

    Edge choice: the long straight edges in the ROI (coverage of the line's length >= 30 % and >= 60 %
    of the best) are the top edge and whatever lies beyond it: the side face as a strip when the
    camera sees it (its far edge), a shadow, the background. The top surface ends at the first of
    them seen from the part, so the innermost is the top edge. With the plate thickness (the table
    plane of the cloud) the camera pose predicts the strip's width, which names the far edge.

    The 3-D side (``cloud_mm``, the raw cloud; where the camera sees the side face): the cloud's top
    surface ends at the top edge. Each 2-D edge, and each position one predicted strip inside a long edge
    (the top edge of a face as bright as the top shows no 2-D edge), is scored by the step of the top
    surface's point density there (:func:`_top_side_scores`); a clear winner is the top edge. A
    predicted one is measured on the face's far edge and moved one predicted strip onto the part
    (``thickness_u``: the relative uncertainty of ``thickness_mm`` and its basis, for the budget).
    """
    p0 = np.asarray(point_ab, float)
    d = np.asarray(direction_ab, float)
    d = d / np.linalg.norm(d)
    nrm = np.array([-d[1], d[0]])
    s = 1.0 if object_side is None else float(np.sign(object_side) or 1.0)
    lo, hi = (-inner_mm, outer_mm) if object_side is not None else (-inner_mm, inner_mm)
    face_at = _face_strip_predictor(cam, frame, -s * nrm, thickness_mm)  # the side face below a top-edge point
    if object_side is not None:
        # Where the camera sees the side face, the ROI reaches one predicted strip further off the
        # part, so that the strip's far edge is seen too (it names the top edge).
        vis0, strip0 = face_at(p0)
        if vis0 and strip0 is not None and strip0 > 0:
            lo -= min(strip0, 2.0)
    # Extent along the line that projects into the image.
    t_in = _line_extent(cam, frame, p0, d, image.shape)
    if t_in is None:
        raise EstimationError("line ROI falls outside the image")
    t = np.linspace(t_in[0], t_in[1], 200)
    side_a, side_b = _project_ab(cam, frame, np.concatenate([p0 + t[:, None] * d + (s * hi) * nrm,
                                                             p0 + t[:, None] * d + (s * lo) * nrm])).reshape(2, -1, 2)
    poly = np.vstack([side_a, side_b[::-1]])
    e, ab, noise_gl = _roi_edges(image, cam, frame, [poly], [], sigma_px, "boundary", tile=True)
    # (products by column: NumPy 2's reductions across the short axis of an (N, 2) array, a matrix-vector
    # product or an einsum, cost several times the two columns' arithmetic)
    ra_, rb_ = ab[:, 0] - p0[0], ab[:, 1] - p0[1]
    off = ra_ * (s * nrm[0]) + rb_ * (s * nrm[1])
    along = ra_ * d[0] + rb_ * d[1]
    duv, mm_per_px = _image_direction(cam, frame, ab, s * nrm, e.uv_px)  # (one direction: broadcast)
    scale = float(median(mm_per_px))
    cosang = e.normal[:, 0] * duv[:, 0] + e.normal[:, 1] * duv[:, 1]
    cmin = np.cos(np.radians(max_angle_deg))
    L = max(float(t.max() - t.min()), 1e-6)
    n_sec = int(min(max(L / 0.25, 8), 400))  # (np.clip's value; on numbers it costs ~100x more)
    sectors = np.minimum(np.maximum(((along - t.min()) / L * n_sec).astype(int), 0), n_sec - 1)  # (np.clip's values)
    keep = np.abs(cosang) > cmin  # polarity learnt below: either sign, or mixed along a textured edge
    per_sector = max(1, int(0.3 * L / n_sec / scale))
    cands = _edge_candidates(off[keep], sectors[keep], n_sec, lo, hi, 0.5 * scale, min_cov=0.3 * n_sec, rel=0.3,
                             min_per_sector=per_sector) if keep.sum() >= 12 else []
    if not cands:
        raise EstimationError("no straight boundary found in its region of interest")
    # The 3-D side: the cloud holds top-surface points out to the seed (its outer envelope), so the
    # top edge is not further inside than that; edges there are texture on the top.
    allowed = [(v, cv) for v, cv in cands if max_inward_mm is None or v <= max_inward_mm]
    if not allowed:
        raise EstimationError("the only long edges lie on the top surface the cloud sees (texture)")
    best_cov = max(cv for _, cv in allowed)
    strong = [(v, cv) for v, cv in allowed if cv >= 0.6 * best_cov]
    o0 = max(v for v, _ in strong)  # innermost (toward the part)
    # With the plate thickness, the camera pose predicts the strip: a pair of edges the strip's
    # width apart is the top edge (inner) and the face's far edge (outer).
    visible, strip = face_at(p0 + o0 * s * nrm)
    paired = None
    if visible and strip is not None and strip > scale:
        tol = max(1.5 * scale, 0.25 * strip)
        pairs = [(a, ca + cb) for a, ca in allowed for b, cb in cands if abs(a - b - strip) < tol]
        if pairs:
            paired = max(pairs, key=lambda c: (c[1], c[0]))[0]
            o0 = paired
    three_d, far_of_predicted = None, None
    if cloud_mm is not None and visible:
        sep = max(1.5 * scale, 0.25 * strip) if strip is not None else 1.5 * scale
        hyps = [(v, "edge") for v, _ in cands]
        if strip is not None and strip > scale:
            hyps += [(v + strip, "predicted") for v, _ in strong if all(abs(v + strip - a) >= sep for a, _ in cands)]
        if hyps:
            pos = np.array([h_[0] for h_ in hyps])
            gaps = np.abs(pos[:, None] - pos[None, :])[~np.eye(len(pos), dtype=bool)]
            if not len(gaps):  # one edge only: is it where the top surface ends?
                gaps = np.array([strip if strip is not None and strip > scale else 6 * scale])
            half = float(min(max(0.8 * gaps.min(), 2 * scale), 0.15))  # (np.clip's value)
            rms = getattr(frame.plane, "rms_mm", None)
            tol_h = max(3 * rms if rms and np.isfinite(rms) else 0.03, 0.005)
            sc = _top_side_scores(cloud_mm, frame, p0, s * nrm, d, (t.min(), t.max()), pos, halfwidth_mm=half,
                                  height_tol_mm=tol_h)
            # Where the top surface ends, next to nothing of it lies beyond (outliers, the sensor's edge
            # band): a position with more than TOP_END_BEYOND of its part side's points beyond it lies on
            # the top surface (texture along the edge), whatever its density step; the winner is chosen
            # among the others.
            ends = [k_ for k_ in range(len(sc)) if sc[k_][2] <= TOP_END_BEYOND * sc[k_][1]]
            order = sorted(ends, key=lambda k_: -sc[k_][0])
            b1 = int(order[0]) if order else int(np.argmax([c[0] for c in sc]))
            second = sc[int(order[1])][0] if len(order) > 1 else 0.0
            resolvable = cloud_pitch_mm is None or gaps.min() >= cloud_pitch_mm
            decisive = bool(resolvable and order and sc[b1][0] >= 20 and sc[b1][0] - second >= 10)
            three_d = {"decisive": decisive, "halfwidth_mm": half,
                       "hypotheses": [{"offset_mm": float(pos[k]), "kind": hyps[k][1], "llr": sc[k][0],
                                       "n_part_side": sc[k][1], "n_beyond": sc[k][2]} for k in range(len(hyps))]}
            if decisive:
                if hyps[b1][1] == "edge":
                    o0 = float(pos[b1])
                else:
                    far_of_predicted = float(pos[b1] - strip)
                    o0 = far_of_predicted
    win = _window_between(cands, o0, scale)
    sel = keep & (np.abs(off - o0) < win)
    # (as for the holes: the first fit places the final one's window, its weights to 0.1 %; one refit on
    # the inliers' window: a third fit moved the line by 0 - 0.09 um on the speed scenes)
    # (the window's points by take: ab[sel]'s rows, faster on (N, 2))
    fit = fit_line(ab.take(sel.ravel().nonzero()[0], axis=0), init=(p0 + o0 * s * nrm, d), robust=True,
                   scale_floor=0.02 * scale, tol=1e-3)
    r = (ab[:, 0] - fit.point[0]) * fit.normal[0] + (ab[:, 1] - fit.point[1]) * fit.normal[1]
    sel = keep & (np.abs(r) < min(_window(r[sel & _inliers_of(fit, sel)], scale), win))
    fit = fit_line(ab.take(sel.ravel().nonzero()[0], axis=0), init=(fit.point, fit.direction), robust=True,
                   scale_floor=0.02 * scale, tol=1e-5)
    idx = sel.ravel().nonzero()[0][fit.inliers]
    pol, frac = _polarity(cosang[idx])
    predicted = None
    if far_of_predicted is not None:
        # The fit is the face's far edge: the top edge lies one strip onto the part at each end (the
        # strip is predicted at the top edge itself, a fixed point: three steps).
        ends = fit.point + np.array([[-0.5], [0.5]]) * fit.length * fit.direction
        tops, strips = [], []
        for e_ in ends:
            x_ = e_.copy()
            for _ in range(3):
                w_ = face_at(x_)[1]
                x_ = e_ + w_ * s * nrm
            tops.append(x_)
            strips.append(w_)
        dn = tops[1] - tops[0]
        dn /= np.linalg.norm(dn)
        fit = replace(fit, point=0.5 * (tops[0] + tops[1]), direction=dn if dn @ fit.direction > 0 else -dn)
        w_mid = float(np.mean(strips))
        predicted = {"strip_mm": w_mid, "strip_px": w_mid / scale, "thickness_mm": float(thickness_mm),
                     "u_mm": float(w_mid * thickness_u[0]), "basis": thickness_u[1]}
    narrow = None
    # Above 3 px the two edges are resolved and the pull is a fraction of a px: the profile is used
    # there only with a thickness whose strip is known to 1 % (the table plane), not the wall rims'.
    if (visible and strip is not None and predicted is None and scale < strip < NARROW_STRIP_PX * scale
            and (strip < MERGED_STRIP_PX * scale or thickness_u[1] == "fit")):
        # The face's far edge blurs into the top edge: the gradient peak lies between the two. The top
        # edge from the two-step profile with the predicted strip width, on each half of the line (the
        # strip, and so the pull, changes along it).
        c_hs = [fit.point + tau * fit.length * fit.direction for tau in (-0.25, 0.25)]
        w_hs = [face_at(c_h)[1] for c_h in c_hs]
        r2s = _two_step_top_offsets(image, cam, frame, c_hs, fit.direction, s * nrm, 0.5 * fit.length, w_hs, scale)
        halves = [(c_h + r2["offset_mm"] * s * nrm, r2, w_h) for c_h, r2, w_h in zip(c_hs, r2s, w_hs) if r2 is not None]
        if len(halves) == 2:
            (q1, ra, wa), (q2, rb, wb) = halves
            dn = (q2 - q1) / np.linalg.norm(q2 - q1)
            fit = replace(fit, point=0.5 * (q1 + q2), direction=dn if dn @ fit.direction > 0 else -dn)
            narrow = {"shift_px": [ra["offset_mm"] / scale, rb["offset_mm"] / scale],
                      "strip_px": 0.5 * (wa + wb) / scale, "blur_px": 0.5 * (ra["blur_px"] + rb["blur_px"]),
                      "levels": [ra["levels"], rb["levels"]], "rms_gl": [ra["rms_gl"], rb["rms_gl"]],
                      # the strip's width (the plate thickness's) and the profile model's own error
                      "u_mm": float(np.hypot(0.5 * (wa + wb) * thickness_u[0], NARROW_MODEL_PX * scale)),
                      "basis": thickness_u[1]}
    # The side face as the camera pose predicts it, at the middle of the measured edge.
    visible, strip = face_at(fit.point)
    o_fit = float((fit.point - p0) @ (s * nrm))
    others = []
    for v, cv in cands:
        if abs(v - o0) <= 1e-9:
            continue
        gap_px = (o_fit - v) / scale  # > 0: beyond the top edge (off the part)
        if gap_px < 0:
            role = "on the top surface: texture"
        elif strip is not None and visible and abs(gap_px * scale - strip) < max(2 * scale, 0.3 * strip):
            role = "far edge of the side face"
        else:
            role = "beyond the top edge: side face, shadow or background"
        others.append({"offset_mm": -gap_px * scale, "offset_px": -gap_px, "coverage": cv / n_sec,
                       "long": bool(cv >= 0.6 * best_cov), "role": role})
    n_beyond = sum(1 for o in others if o["long"] and o["offset_px"] < 0)
    # Were the taken edge the face's far edge, the top edge would lie one strip width inside it:
    # impossible where the cloud sees the top surface go on there.
    far_excluded = bool(visible and strip is not None and max_inward_mm is not None
                        and o_fit + strip > max_inward_mm)
    face = ("the camera sees the side face" + (f" (predicted strip {strip / scale:.1f} px)" if strip is not None else "")
            if visible else "the camera cannot see the side face")
    if predicted is not None:
        why = (f"one predicted strip ({predicted['strip_px']:.1f} px, plate thickness {thickness_mm:.2f} mm) onto the "
               f"part from the face's far edge: the cloud's top surface ends there, and the top edge shows no 2-D edge "
               f"(a face as bright as the top); {face}")
    elif three_d is not None and three_d["decisive"]:
        why = (f"the 2-D edge where the cloud's top surface ends (of {len(three_d['hypotheses'])} candidate "
               f"position(s)); {face}")
    elif paired is not None:
        why = (f"the inner edge of the pair of long edges the predicted strip width apart (the top edge and the "
               f"face's far edge; plate thickness {thickness_mm:.2f} mm); {face}")
    elif n_beyond == 0:
        why = f"the only long straight edge; {face}"
    else:
        why = (f"the innermost of {n_beyond + 1} long parallel edges: the top surface ends at the first of them "
               f"seen from the part, the others lie beyond it; {face}")
    sig_px, contrast = _expected_edge_noise_px(noise_gl, e.magnitude[idx], sigma_px)
    occ = np.zeros(n_sec, bool)
    occ[sectors[idx]] = True
    choice = {"edge": "top edge", "why": why, "polarity": pol, "positive_fraction": frac,
              "paired": paired is not None, "far_edge_reading_excluded": far_excluded,
              "top_side_3d": three_d, "top_edge_predicted": predicted, "narrow_strip_profile": narrow, "toward_part": frame.direction_to_3d((s * nrm)[None])[0],
              "side_face_visible": bool(visible), "side_face_strip_px": None if strip is None else strip / scale,
              "competing_edges": others}
    stats = {"noise_gl": noise_gl, "contrast_gl": contrast, "expected_edge_noise_px": sig_px,
             "fit_rms_px": fit.rms / scale, "coverage": float(occ.mean()), "seed_offset_mm": o_fit,
             "saturated_fraction": _saturated_fraction(image, e.select(idx)),
             "roi_offsets_mm": (lo, hi)}
    return RefinedLine(fit=fit, edges=e.select(idx), roi_px=[poly], mm_per_px=scale, polarity=pol,
                       choice=choice, stats=stats, edges_ab_mm=ab.take(idx, axis=0))
