"""Rim features of a view's top face from the ends of its stripes, and what they say about a registration.

A stripe on the top face ends where the face does: at the part's outline and at the rims of its
pockets.  Where a rim crosses the stripes the end of every stripe is a sample of the rim to a
fraction of a pixel along the stripe, and exact across it (the stripe's place is the laser
sheet's); the outline and rims between the stripes -- all the height-image alignment of
:func:`fusedge.reconstruct.laser.registration.align_height_images` has where a rim runs along the
stripes -- are only known to a fraction of the scan step.  So the ends give an independent check of
a registration:

* :func:`stripe_ends` -- the ends of the top-face segments of every stripe;
* :func:`rim_features` -- circles (bores, round pockets: least-squares circle,
  ``skimage.measure.CircleModel``) and straight rims (RANSAC lines, :func:`ransac_line`, tested
  against ``skimage.measure.ransac``) fitted to the ends;
* :func:`crease_line` -- where a stripe runs on down a chamfer or a ramp, its end is no rim's:
  the crease there is where the planes of the top face's and the sloped face's points meet;
* :func:`pose_check` -- the features of a registered view matched with view 0's: the planar
  correction (rotation, translation) that every shared rim and pocket circle asks for, with its
  standard deviation from the data: how far the data confirm the registration.

All coordinates are xy mm of a platform frame (z = height); a feature is fitted in its own view's
frame and compared after the view's transform.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusedge.geometry.stats import robust_scale
from fusedge.reconstruct.laser.outline import stripe_runs


@dataclass(frozen=True)
class RimFeatures:
    """Circles and straight rims of one view's top face (xy mm, the view's own frame).

    Attributes
    ----------
    circles : list of dict
        ``centre_xy_mm`` (2,), ``radius_mm``, ``rms_mm``, ``n``.
    lines : list of dict
        ``point_xy_mm`` (2,) (the middle of the inliers), ``direction_xy`` (2,) unit, ``length_mm``
        (extent of the inliers), ``rms_mm``, ``n``, ``ends_xy_mm`` (2, 2).
    n_ends : int
        Stripe ends found on the top face.
    creases : list of dict
        The creases where the top face meets a chamfer or a ramp (:func:`crease_line`).
    ends_cut : ndarray (M,) bool or None
        Which of ``ends_xy_mm`` are a slope's cuts (:func:`slope_cuts`); None where none is.
    """

    circles: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    n_ends: int = 0
    ends_xy_mm: np.ndarray | None = None
    stripe_dir_xy: np.ndarray | None = None
    ends_out_xy: np.ndarray | None = None
    n_slope_cuts: int = 0
    creases: list = field(default_factory=list)
    ends_cut: np.ndarray | None = None


def _segments(P: np.ndarray, f: np.ndarray, direction_xy, gap_mm: float, min_points: int):
    """Each stripe's top-face segments (see :func:`stripe_ends`): (the points' order by frame and
    along the stripe, the segments' first and last positions in it, the unit vector along the stripe)."""
    order, brk, e = stripe_runs(P, f, direction_xy, gap_mm)
    starts = np.r_[0, np.flatnonzero(brk) + 1]
    stops = np.r_[starts[1:], len(order)]
    ok = stops - starts >= min_points
    return order, starts[ok], stops[ok] - 1, e


def stripe_ends(top_mm: np.ndarray, frame_ids: np.ndarray, direction_xy, *, gap_mm: float = 1.5,
                min_points: int = 4, with_frames: bool = False) -> tuple:
    """The ends of every stripe's top-face segments: ((M, 2) xy, (M, 2) outward unit direction),
    and with ``with_frames`` (M,) the frame of each end.

    Per frame, the top-face points are ordered along the stripe (perpendicular to the scan
    ``direction_xy``); a gap wider than ``gap_mm`` separates two segments; each segment of at
    least ``min_points`` points gives its two outermost points, each with the direction along the
    stripe pointing away from its segment."""
    P = np.asarray(top_mm, dtype=np.float64)
    f = np.asarray(frame_ids, dtype=np.int64)
    if len(P) == 0:
        none = (np.zeros((0, 2)), np.zeros((0, 2)))
        return none + (np.zeros(0, dtype=np.int64),) if with_frames else none
    order, first, last, e = _segments(P, f, direction_xy, gap_mm, min_points)
    idx = np.r_[order[first], order[last]]
    n = len(first)
    out = np.r_[np.tile(-e, (n, 1)), np.tile(e, (n, 1))].reshape(-1, 2)
    return (P[idx, :2], out, f[idx]) if with_frames else (P[idx, :2], out)


#: An end is a sloped face's cut (:func:`slope_cuts`), not a rim, where its own stripe goes on
#: beyond it, within ``SLOPE_CUT_CORRIDOR_MM`` of its line, at least ``SLOPE_CUT_REACH_MM`` out and
#: no steeper than ``SLOPE_CUT_MAX_DEG`` below the top face (a chamfer: 45 deg, the independent
#: renderer's ramp 18 deg); a wall's points (steeper) and a pocket floor's (the inclined sheet
#: lights it elsewhere along the scan, off the end's line) do not make an end a cut.
SLOPE_CUT_CORRIDOR_MM = 0.4
SLOPE_CUT_REACH_MM = 0.6
SLOPE_CUT_MAX_DEG = 60.0
#: A line (or circle) more than this share of whose ends are such cuts is a sloped face's edge, not
#: a rim (:func:`rim_features`): the stripes that run on down a chamfer are not all seen to (on the
#: independent renderer's chamfered part 30-60 % of a chamfer edge's ends are told; of a pocket
#: block's rims' 0 of 438-447 per view).
SLOPE_CUT_SHARE = 0.25


def slope_cuts(ends_xy: np.ndarray, outward_xy: np.ndarray, end_frames: np.ndarray, level_mm: float,
               rest_mm: np.ndarray, rest_frames: np.ndarray, *, span_mm: float = 2.0) -> np.ndarray:
    """(M,) bool: the stripe ends ``ends_xy`` (outward ``outward_xy``, frames ``end_frames``) of a
    top face at ``level_mm`` where the same stripe runs on down a sloped face (see
    ``SLOPE_CUT_*``), from the view's points below the top face ``rest_mm`` (frames ``rest_frames``)."""
    from scipy.spatial import cKDTree

    E = np.asarray(ends_xy, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(E), dtype=bool)
    R = np.asarray(rest_mm, dtype=np.float64).reshape(-1, 3)
    if len(E) == 0 or len(R) == 0:
        return out
    rf = np.asarray(rest_frames, dtype=np.int64)
    ef = np.asarray(end_frames, dtype=np.int64)
    drop = level_mm - R[:, 2]
    near = (drop > 0.0) & (drop < np.tan(np.radians(SLOPE_CUT_MAX_DEG)) * span_mm + 0.5)
    R, rf, drop = R[near], rf[near], drop[near]
    if len(R) == 0:
        return out
    # frames far apart in a third coordinate: neighbours share the end's frame
    big = 10.0 * (span_mm + 1.0)
    tree = cKDTree(np.column_stack([R[:, :2], rf * big]))
    cand = tree.query_ball_point(np.column_stack([E, ef * big]), r=span_mm + SLOPE_CUT_CORRIDOR_MM)
    t = np.tan(np.radians(SLOPE_CUT_MAX_DEG))
    for i, idx in enumerate(cand):
        if not idx:
            continue
        d = R[idx, :2] - E[i]
        o = outward_xy[i]
        s = d @ o
        c = np.abs(d[:, 0] * o[1] - d[:, 1] * o[0])
        m = (s > 0.0) & (s <= span_mm) & (c <= SLOPE_CUT_CORRIDOR_MM) & (drop[idx] <= t * s + 0.15)
        out[i] = bool(m.sum() >= 2 and s[m].max() >= SLOPE_CUT_REACH_MM)
    return out


def _fit_circle(xy: np.ndarray):
    from skimage.measure import CircleModel

    m = CircleModel.from_estimate(xy)
    if not m:
        return None
    (xc, yc), r = (float(v) for v in m.center), float(m.radius)
    res = np.abs(np.hypot(xy[:, 0] - xc, xy[:, 1] - yc) - r)
    return np.array([xc, yc]), r, res


def _two_point_draws(rng: np.random.Generator, n: int, trials: int) -> np.ndarray:
    """(trials, 2) pairs of distinct indices in [0, n) (n >= 2), every ordered pair equally likely:
    ``a`` uniform, ``b = (a + o) % n`` with the offset ``o`` uniform in [1, n - 1]."""
    a = rng.integers(0, n, size=trials)
    return np.column_stack([a, (a + rng.integers(1, n, size=trials)) % n])


def ransac_line(xy: np.ndarray, tol_mm: float, *, trials: int = 150, rng=None) -> np.ndarray | None:
    """RANSAC for the 2-D line with the most points within ``tol_mm``: the inlier mask (N,) or None.

    All ``trials`` two-point hypotheses are scored at once (one (trials, N) distance array), the one
    with most inliers kept (ties: the smaller sum of inlier distances, then the first drawn) -- the
    selection of ``skimage.measure.ransac`` with ``LineModelND``, which it is tested against,
    without its per-trial Python overhead (6000 trials per scan: 13 s of a loaded 2-core machine).
    """
    P = np.asarray(xy, dtype=np.float64)
    if len(P) < 2:
        return None
    rng = np.random.default_rng(rng)
    ij = _two_point_draws(rng, len(P), trials)
    a, b = P[ij[:, 0]], P[ij[:, 1]]
    u = b - a
    norm = np.hypot(u[:, 0], u[:, 1])
    good = norm > 0
    if not good.any():
        return None
    a, u = a[good], u[good] / norm[good, None]
    d = np.abs((P[None, :, 0] - a[:, None, 0]) * u[:, None, 1] - (P[None, :, 1] - a[:, None, 1]) * u[:, None, 0])
    inl = d <= tol_mm
    cnt = inl.sum(axis=1)
    cost = np.where(inl, d, 0.0).sum(axis=1)
    best = np.lexsort((np.arange(len(cnt)), cost, -cnt))[0]
    return inl[best]


def rim_features(top_mm: np.ndarray, frame_ids: np.ndarray, direction_xy, *, pitch_mm: float = 0.5,
                 fill_mm: float = 3.0, max_circle_rms_mm: float = 0.3, min_radius_mm: float = 2.0,
                 line_tol_mm: float = 0.12, min_line_mm: float = 20.0, min_line_points: int = 8,
                 max_lines: int = 10, seed: int = 0, rest_mm: np.ndarray | None = None,
                 rest_frames: np.ndarray | None = None) -> RimFeatures:
    """Circles and straight rims of a view's top face from its stripe ends (see the module).

    Circles: every pocket (a hole in the top face's occupancy, stripe gaps closed over ``fill_mm``)
    whose nearby ends fit a circle to ``max_circle_rms_mm``. Lines: sequential RANSAC over the
    remaining ends (inlier band ``line_tol_mm``), kept when at least ``min_line_points`` ends span
    ``min_line_mm``; deterministic (``seed``).

    ``rest_mm`` / ``rest_frames``: the view's other points (below the top face) and their frames;
    with them, an end where its stripe runs on down a sloped face (a chamfer, a ramp:
    :func:`slope_cuts`) is no rim's, and a line or circle of such ends (``SLOPE_CUT_SHARE``) is
    left out (``RimFeatures.n_slope_cuts``: the ends told).
    """
    from scipy import ndimage

    P = np.asarray(top_mm, dtype=np.float64)
    if len(P) < 10:
        return RimFeatures()
    ends, outward, ef = stripe_ends(P, frame_ids, direction_xy, with_frames=True)
    if rest_mm is None or not len(ends):
        ef = None
    lo = P[:, :2].min(0) - 2 * fill_mm
    ij = np.floor((P[:, :2] - lo) / pitch_mm).astype(np.int64)
    w, h = ij.max(0) + 1 + int(np.ceil(2 * fill_mm / pitch_mm))
    occ = np.zeros((h, w), dtype=bool)
    occ[ij[:, 1], ij[:, 0]] = True
    r = max(1, int(np.ceil(fill_mm / pitch_mm / 2)))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    closed = ndimage.binary_closing(occ, structure=xx * xx + yy * yy <= r * r, border_value=0)
    # a rim end has no face beyond it (a gap inside the face, which the closing fills, is no rim)
    beyond = np.floor((ends + 0.6 * fill_mm * outward - lo) / pitch_mm).astype(np.int64)
    inside = (beyond[:, 0] >= 0) & (beyond[:, 0] < w) & (beyond[:, 1] >= 0) & (beyond[:, 1] < h)
    rim = np.ones(len(ends), dtype=bool)
    rim[inside] = ~closed[beyond[inside, 1], beyond[inside, 0]]
    ends, outward = ends[rim], outward[rim]
    # (each end told on its own: only the rim ends are)
    is_cut = np.zeros(len(ends), dtype=bool)
    if ef is not None and len(ends):
        is_cut = slope_cuts(ends, outward, ef[rim], float(np.median(P[:, 2])), rest_mm, rest_frames)
    dd = np.asarray(direction_xy, dtype=np.float64)[:2]
    dd = dd / np.linalg.norm(dd)
    out = RimFeatures(n_ends=int(len(ends)), ends_xy_mm=ends, stripe_dir_xy=np.array([-dd[1], dd[0]]),
                      ends_out_xy=outward, n_slope_cuts=int(is_cut.sum()),
                      ends_cut=is_cut if is_cut.any() else None)
    if len(ends) < 10:
        return out
    holes, n_holes = ndimage.label(ndimage.binary_fill_holes(closed) & ~closed)
    used = np.zeros(len(ends), dtype=bool)
    if n_holes:
        # distance of every end to each pocket: ends within 2 cells of a pocket are its rim's
        eij = np.floor((ends - lo) / pitch_mm).astype(np.int64)
        eij = np.clip(eij, 0, [w - 1, h - 1])
        dist, (ir, ic) = ndimage.distance_transform_edt(holes == 0, return_indices=True)
        near = dist[eij[:, 1], eij[:, 0]] <= 2.0
        owner = holes[ir[eij[:, 1], eij[:, 0]], ic[eij[:, 1], eij[:, 0]]]
        for k in range(1, n_holes + 1):
            sel = np.flatnonzero(near & (owner == k))
            if len(sel) < 12:
                continue
            fit = _fit_circle(ends[sel])
            for _ in range(3):  # drop outliers (3.5 robust sigma; the ends of stripes that graze the rim)
                if fit is None:
                    break
                keep = fit[2] <= max(3.5 * 1.4826 * float(np.median(fit[2])), 0.05)
                if keep.all() or keep.sum() < 12:
                    break
                sel = sel[keep]
                fit = _fit_circle(ends[sel])
            if fit is None:
                continue
            c, rad, res = fit
            rms = float(np.sqrt(np.mean(res ** 2)))
            if rms <= max_circle_rms_mm and rad >= min_radius_mm:
                if is_cut[sel].mean() <= SLOPE_CUT_SHARE:  # else a countersink's cut, no rim
                    out.circles.append({"centre_xy_mm": c, "radius_mm": rad, "rms_mm": rms, "n": int(len(sel))})
                used[sel] = True
    free, free_out, free_cut = ends[~used], outward[~used], is_cut[~used]
    alive = np.ones(len(free), dtype=bool)  # the ends no rim has taken yet
    rng = np.random.default_rng(seed)
    for _ in range(max_lines):
        idx = np.flatnonzero(alive)
        if len(idx) < min_line_points:
            break
        inl = ransac_line(free[idx], line_tol_mm, trials=150, rng=rng)
        if inl is None or inl.sum() < min_line_points:
            break
        sel = idx[inl]
        Q = free[sel]
        c = Q.mean(0)
        _, _, vt = np.linalg.svd(Q - c)
        dirn = vt[0]
        t = (Q - c) @ dirn
        # the longest run of inliers without a gap over 10 mm (collinear rims apart are two lines)
        o = np.argsort(t)
        cut = np.flatnonzero(np.diff(t[o]) > 10.0) + 1
        best = sel[max(np.split(o, cut), key=len)]
        alive[best] = False
        if len(best) < min_line_points:
            continue
        Qb, Qbo = free[best], free_out[best]
        c = Qb.mean(0)
        _, _, vt = np.linalg.svd(Qb - c)
        dirn = vt[0]
        t = (Qb - c) @ dirn
        if t.max() - t.min() < min_line_mm:
            continue
        on_line = best
        scatter = _line_scatter(ends, c, dirn, t.min(), t.max(), line_tol_mm)
        e0, e1 = c + t.min() * dirn, c + t.max() * dirn
        m = _refit_line(free, c, dirn, t.min(), t.max(), line_tol_mm, scatter)
        if m is not None:
            # every end of the rim is its (the ends beyond the inlier band would make a second,
            # parallel line of the same rim): taken from the ends left
            alive &= ~m
            on_line = m
            Qb, Qbo = free[m], free_out[m]
            c = Qb.mean(0)
            _, _, vt = np.linalg.svd(Qb - c)
            dirn = vt[0] if vt[0] @ dirn >= 0 else -vt[0]
            e0, e1 = c + ((e0 - c) @ dirn) * dirn, c + ((e1 - c) @ dirn) * dirn
            scatter = robust_scale((Qb - c) @ np.array([-dirn[1], dirn[0]])) / TRUNC_MAD
        nrm = np.array([-dirn[1], dirn[0]])
        res = (Qb - c) @ nrm
        outn = float(np.mean(Qbo @ nrm))
        line = {"point_xy_mm": c, "direction_xy": dirn, "length_mm": float(np.linalg.norm(e1 - e0)),
                "rms_mm": float(np.sqrt(np.mean(res ** 2))), "n": int(len(Qb)), "outward_n": outn,
                "pocket": _beyond_is_pocket(holes, lo, pitch_mm, c, nrm * np.sign(outn), fill_mm),
                "scatter_mm": scatter, "ends_xy_mm": np.array([e0, e1])}
        if any(np.sign(l2["outward_n"]) == np.sign(outn) for l2 in _same_rim(line, out.lines)):
            continue  # a rim already fitted (its refit took the ends of this one too)
        if free_cut[on_line].mean() > SLOPE_CUT_SHARE:
            # a chamfer's or a ramp's edge, no rim (its ends taken: no second line of them); where
            # the view's points fix the faces either side, the crease where they meet
            if rest_mm is not None:
                cr = crease_line(P, rest_mm, line)
                if cr is not None and not any(_same_rim(cr, [c2]) for c2 in out.creases):
                    out.creases.append(cr)
            continue
        out.lines.append(line)
    return out


#: A crease (:func:`crease_line`): the top face's points from ``CREASE_TOP_MM`` inside the edge its
#: stripe ends give and the sloped face's from ``CREASE_SLOPE_MM`` beyond it (clear of the ~1 mm
#: about an edge where a thick sheet's band wraps round it: there the points lie 0.1-0.4 mm off
#: both faces), a plane fitted to each (robust, 3 sigma); the slope kept between
#: ``CREASE_MIN_DEG`` and ``SLOPE_CUT_MAX_DEG`` with at least ``CREASE_MIN_POINTS`` points.
CREASE_TOP_MM = (-5.0, -1.0)
CREASE_SLOPE_MM = (1.0, 3.0)
CREASE_MIN_DEG = 10.0
CREASE_MIN_POINTS = 40


def _plane(Q: np.ndarray):
    """Least-squares plane z = a + b x + c y of ``Q`` (3 robust 3-sigma passes): (coefficients (3,),
    their covariance (3, 3), the points used (n,), the residual scatter) or None."""
    X = np.column_stack([np.ones(len(Q)), Q[:, 0], Q[:, 1]])
    m = np.ones(len(Q), dtype=bool)
    for _ in range(3):
        if m.sum() < CREASE_MIN_POINTS:
            return None
        coef, *_ = np.linalg.lstsq(X[m], Q[m, 2], rcond=None)
        r = Q[:, 2] - X @ coef
        sig = robust_scale(r[m])
        new = np.abs(r) <= max(3.0 * sig, 1e-3)
        if np.array_equal(new, m):
            break
        m = new
    if m.sum() < CREASE_MIN_POINTS:
        return None
    coef, *_ = np.linalg.lstsq(X[m], Q[m, 2], rcond=None)
    r = Q[m, 2] - X[m] @ coef
    s2 = float(r @ r) / max(1, int(m.sum()) - 3)
    return coef, s2 * np.linalg.inv(X[m].T @ X[m]), int(m.sum()), float(np.sqrt(s2))


def crease_line(top_mm: np.ndarray, rest_mm: np.ndarray, edge: dict, iters: int = 3) -> dict | None:
    """The crease where a view's top face meets a sloped face (a chamfer, a ramp), near the edge
    ``edge`` (a line of :func:`rim_features` fitted to the stripe ends there, ``outward_n`` its
    side): the line where a plane fitted to the top face's points and one fitted to the sloped
    face's meet (see ``CREASE_*``), iterated from the ends' line to the crease.  The ends of a
    stripe that runs on down a slope sit where it leaves the top face's band, about ``band /
    tan(slope)`` beyond the crease, scattered by the noise over that slope (0.2-0.6 mm); the faces'
    planes place the crease from every point either side, independent of the ends.

    Returns None where either face has too few points or the slope is out of range, else a dict
    like a line's (``point_xy_mm`` the crease's point of least uncertainty, ``direction_xy``,
    ``length_mm``, ``ends_xy_mm``, ``outward_n`` +-1 along its normal) with ``offset_var_mm2`` (its
    place across it at ``point_xy_mm``), ``angle_var_rad2``, ``slope_deg``, ``n_top``, ``n_slope``,
    ``rms_mm`` (the sloped face's residual scatter)."""
    T = np.asarray(top_mm, dtype=np.float64)
    R = np.asarray(rest_mm, dtype=np.float64)
    d = np.asarray(edge["direction_xy"], dtype=np.float64)
    n = np.array([-d[1], d[0]]) * np.sign(edge["outward_n"])  # outward across the edge
    c = np.asarray(edge["point_xy_mm"], dtype=np.float64)
    te = (edge["ends_xy_mm"] - c) @ d
    t0, t1 = float(te.min()), float(te.max())
    tt, rt = (T[:, :2] - c) @ d, (T[:, :2] - c) @ n
    tr, rr = (R[:, :2] - c) @ d, (R[:, :2] - c) @ n
    along_t, along_r = (tt >= t0) & (tt <= t1), (tr >= t0) & (tr <= t1)
    off = 0.0
    for _ in range(iters):
        top = _plane(T[along_t & (rt >= off + CREASE_TOP_MM[0]) & (rt <= off + CREASE_TOP_MM[1])])
        slope = _plane(R[along_r & (rr >= off + CREASE_SLOPE_MM[0]) & (rr <= off + CREASE_SLOPE_MM[1])])
        if top is None or slope is None:
            return None
        g = slope[0] - top[0]  # the planes' difference: g0 + g1 x + g2 y = 0 on the crease
        grad = g[1:]
        gn = float(np.hypot(*grad))
        ang = float(np.degrees(np.arctan(gn)))
        if not CREASE_MIN_DEG <= ang <= SLOPE_CUT_MAX_DEG or float(grad @ n) >= 0.0:
            return None  # no slope, a wall, or a face rising beyond the edge
        # the crease's offset from the edge's middle along n: where g vanishes on c + s n
        new = -float(g[0] + grad @ c) / float(grad @ n)
        if abs(new) > 2.0:
            return None
        done = abs(new - off) < 0.01
        off = new
        if done:
            break
    dc = np.array([-grad[1], grad[0]]) / gn
    dc = dc if dc @ d >= 0 else -dc
    nc = np.array([-dc[1], dc[0]])
    p0 = c + off * n
    # across-crease variance at p0 + t dc: [1, x, y] C [1, x, y]^T / |grad|^2 = v0 + 2 v1 t + v2 t^2
    C = top[1] + slope[1]
    u0, u1 = np.r_[1.0, p0], np.r_[0.0, dc]
    v0, v1, v2 = (float(a @ C @ b) / gn ** 2 for a, b in ((u0, u0), (u0, u1), (u1, u1)))
    ts = -v1 / v2 if v2 > 0 else 0.0
    p = p0 + ts * dc
    e = np.array([p0 + (t0 - ts) * dc, p0 + (t1 - ts) * dc])
    e = np.array([c + t0 * d + off * n, c + t1 * d + off * n])
    return {"point_xy_mm": p, "direction_xy": dc, "length_mm": float(t1 - t0), "ends_xy_mm": e,
            "outward_n": float(np.sign(nc @ n)), "offset_var_mm2": max(v0 - v1 * v1 / v2, 0.0) if v2 > 0 else v0,
            "angle_var_rad2": v2, "slope_deg": ang, "n_top": top[2], "n_slope": slope[2], "rms_mm": slope[3]}


#: Each straight rim is refitted to every end within ``REFIT_SIGMA`` of its scatter (iterated), not
#: to the RANSAC inliers alone: the 0.12 mm inlier band is narrower than the ends' scatter under
#: speckle (0.13-0.25 mm), so the inliers are a slice of the ends wherever the band fell (against
#: the simulator's rims, seed 10: lines 0.09-0.17 mm off, 2-7 times their stated error, before;
#: 0.00-0.06 mm after).
REFIT_SIGMA = 2.5
#: 1.4826 x the median absolute deviation of a normal sample cut at +-2.5 sigma, in sigma
TRUNC_MAD = 0.9661


def _refit_line(E: np.ndarray, c: np.ndarray, d: np.ndarray, t0: float, t1: float, tol_mm: float,
                sig: float, iters: int = 4) -> np.ndarray | None:
    """The mask of the ends ``E`` on the rim through ``c`` along ``d`` (extent ``t0..t1``): within
    ``REFIT_SIGMA`` x its scatter (at least ``tol_mm``), the line refitted to them and the band
    recentred, ``iters`` times. None where fewer than 3 remain."""
    m = None
    for _ in range(iters):
        n = np.array([-d[1], d[0]])
        q = E - c
        t, r = q @ d, q @ n
        new = (t >= t0 - 0.5) & (t <= t1 + 0.5) & (np.abs(r) <= max(REFIT_SIGMA * sig, tol_mm))
        if new.sum() < 3:
            return m
        if m is not None and np.array_equal(new, m):
            break
        m = new
        Q = E[m]
        c2 = Q.mean(0)
        _, _, vt = np.linalg.svd(Q - c2)
        d2 = vt[0] if vt[0] @ d >= 0 else -vt[0]
        t0, t1 = t0 + (c - c2) @ d, t1 + (c - c2) @ d
        c, d = c2, d2
        sig = robust_scale((Q - c) @ np.array([-d[1], d[0]])) / TRUNC_MAD
    return m


def _beyond_is_pocket(holes: np.ndarray, lo: np.ndarray, pitch_mm: float, c: np.ndarray, out_n: np.ndarray,
                      fill_mm: float) -> bool:
    """Whether the face beyond a rim (``fill_mm`` past its middle ``c`` along its outward normal) is
    a pocket: a hole the top face encloses (``holes``, labelled), not the outside of the part."""
    q = np.floor((c + fill_mm * out_n - lo) / pitch_mm).astype(np.int64)
    h, w = holes.shape
    return bool(0 <= q[0] < w and 0 <= q[1] < h and holes[q[1], q[0]] > 0)


def _line_scatter(ends: np.ndarray, c: np.ndarray, dirn: np.ndarray, t0: float, t1: float, tol_mm: float,
                  band: float = 5.0) -> float:
    """The scatter of the ends about a fitted rim (mm, 1.4826 x the median absolute distance of
    the ends within ``band`` x ``tol_mm`` of it, inside its extent): the RANSAC inliers lie within
    ``tol_mm`` by construction, so their rms is at most ``tol_mm`` / sqrt(3) whatever the ends'
    scatter (speckle 20 %: inlier rms 0.06 mm, the ends 0.17 mm about the true rim)."""
    q = ends - c
    t = q @ dirn
    r = q @ np.array([-dirn[1], dirn[0]])
    m = (t >= t0) & (t <= t1) & (np.abs(r) <= band * tol_mm)
    return robust_scale(r[m]) if m.any() else 0.0


def _moved(F: RimFeatures, T: np.ndarray) -> RimFeatures:
    R, t = np.asarray(T)[:2, :2], np.asarray(T)[:2, 3]
    circles = [{**c, "centre_xy_mm": R @ c["centre_xy_mm"] + t} for c in F.circles]
    lines = [{**ln, "point_xy_mm": R @ ln["point_xy_mm"] + t, "direction_xy": R @ ln["direction_xy"],
              "ends_xy_mm": ln["ends_xy_mm"] @ R.T + t} for ln in F.lines]
    ends = None if F.ends_xy_mm is None else F.ends_xy_mm @ R.T + t
    sd = None if F.stripe_dir_xy is None else R @ F.stripe_dir_xy
    eo = None if F.ends_out_xy is None else F.ends_out_xy @ R.T
    creases = [_moved_line(cr, T) for cr in F.creases]
    return RimFeatures(circles, lines, F.n_ends, ends, sd, eo, F.n_slope_cuts, creases, F.ends_cut)


def _moved_line(ln: dict, T: np.ndarray) -> dict:
    R, t = np.asarray(T)[:2, :2], np.asarray(T)[:2, 3]
    return {**ln, "point_xy_mm": R @ ln["point_xy_mm"] + t, "direction_xy": R @ ln["direction_xy"],
            "ends_xy_mm": ln["ends_xy_mm"] @ R.T + t}


def _end_sigma(F: RimFeatures, default: float = 0.1) -> float:
    """One stripe end's scatter along its stripe (mm), from the view's own straight rims: each
    line's rms over the part of it along the stripes (lines crossed at over 45 degrees)."""
    s = F.stripe_dir_xy
    vals = []
    for ln in F.lines:
        n = np.array([-ln["direction_xy"][1], ln["direction_xy"][0]])
        c = abs(float(n @ s)) if s is not None else 0.0
        if c > 0.7 and ln["n"] >= 12:
            vals.append(ln.get("scatter_mm", ln["rms_mm"]) / c)
    return float(np.median(vals)) if vals else default


#: Two rims whose directions differ by more than asin(this) (10 degrees) are different rims.
OTHER_RIM_SIN = 0.17


def _own_rims(F: RimFeatures, tol_mm: float = 0.12) -> list:
    """Per straight rim of ``F``: (its direction, the mask of ``F``'s ends on it: within 3 x its
    scatter (at least ``tol_mm``) and inside its extent)."""
    out = []
    for ln in F.lines:
        d = ln["direction_xy"]
        q = F.ends_xy_mm - ln["point_xy_mm"]
        t = q @ d
        te = (ln["ends_xy_mm"] - ln["point_xy_mm"]) @ d
        band = max(tol_mm, 3.0 * ln.get("scatter_mm", ln["rms_mm"]))
        on = (np.abs(q @ np.array([-d[1], d[0]])) <= band) & (t >= te.min() - 0.5) & (t <= te.max() + 0.5)
        out.append((d, on))
    return out


def _J(v: np.ndarray) -> np.ndarray:
    """The derivative of a rotation about z applied to (N, 2) vectors: (-y, x)."""
    v = np.atleast_2d(v)
    return np.column_stack([-v[:, 1], v[:, 0]])


def pose_check(F0: RimFeatures, Fk: RimFeatures, T_k: np.ndarray, *, centre_xy=(0.0, 0.0),
               gate_mm: float = 0.4, floor_mm: float = 0.015, min_line_mm: float = 20.0,
               max_centre_mm: float = 1.5, min_groups: int = 3, report_centre_mm: float = 3.0,
               labels: tuple | None = None) -> dict:
    """The planar correction (rotation about ``centre_xy``, translation) that brings view k's rim
    features, registered by ``T_k``, onto view 0's, with its uncertainty -- from every feature both
    views share.

    Observations (weighted least squares, three unknowns):

    * every rim end of one view within ``gate_mm`` of a straight rim of the other (within its
      extent): its distance to the rim.  An end is sharp across its stripe and scattered along it
      (``sigma_end``, from the view's own rims crossed steeply by its stripes), so its variance is
      ``(sigma_end |n . s|)^2 + floor^2`` (``n`` the rim's normal, ``s`` the end's stripe direction)
      plus the rim's own (``rms^2 / n`` at its centroid, its slope's over the lever): the ends of
      one view where its stripes graze a rim that the other view's stripes cross steeply pin
      that rim across;
    * the matched circle centres (a pocket, a bore): their offset, with ``rms / sqrt(n / 2)`` each.
    * the creases both views' ends show (:func:`crease_line`, ``USE_CREASES``): view k's across
      view 0's at its point and the angle between them, with the planes' fit errors; a rim of
      one view on a crease of the other is left out (a chamfer's edge whose stripes leave toward a
      face its camera does not see), and so is every end that is a slope's cut (no rim's).

    The covariance is scaled by the fit's reduced chi-square when above 1, and a jackknife over
    the features (each rim, the circle: leave one out) stands in for the systematic errors that
    one feature's ends share; the larger is used.

    Returns
    -------
    dict
        ``rotation_deg`` (to add to view k's rotation), ``rotation_sigma_deg``, ``translation_mm``
        (2,) at ``centre_xy``, ``translation_sigma_mm`` (largest axis), ``bound_deg`` = |rotation|
        + 2 sigma, ``bound_mm`` = |translation| + 2 sigma (None when the features do not fix all
        three: fewer than ``min_groups`` features, or parallel rims only), ``n_points``,
        ``n_features``, ``chi2``, ``T_correction`` (4, 4) to apply after ``T_k``;
        ``circle_offset_mm`` and ``circle_sigma_mm``: the matched circles' centres apart under
        ``T_k`` (None without a circle), also when the rest cannot fix the pose -- matched within
        ``report_centre_mm`` (a pocket's rim 1.5-3 mm off is still that pocket's: its offset is
        reported), while the pose solve takes only circles within ``max_centre_mm``.
        With ``labels`` (the two views' names, for :func:`pose_graph`): ``sources``, the
        correction's linear response to each error source of the fit's model (names, (S, 4)
        responses: :func:`_error_sources`) and ``model_covariance``, the fit's before its scaling.
    """
    c0 = np.asarray(centre_xy, dtype=np.float64)[:2]
    circle = _matched_circles(F0, _moved(Fk, T_k), report_centre_mm)
    Tc = np.eye(4)
    for _ in range(4):  # gather, solve, move view k by the correction, gather again (the gate)
        out = _pose_step(F0, _moved(Fk, Tc @ np.asarray(T_k)), c0, gate_mm=gate_mm, floor_mm=floor_mm,
                         min_line_mm=min_line_mm, max_centre_mm=max_centre_mm, min_groups=min_groups,
                         labels=labels)
        if out["bound_deg"] is None:
            break
        Tc = out["T_correction"] @ Tc
        if abs(out["rotation_deg"]) < 1e-4 and np.linalg.norm(out["translation_mm"]) < 1e-4:
            break
    out["circle_offset_mm"], out["circle_sigma_mm"] = (None, None) if circle is None else (
        float(np.linalg.norm(circle[0]["centre_xy_mm"] - circle[1]["centre_xy_mm"])), float(np.sqrt(circle[2])))
    if "source_inputs" in out:
        out["sources"] = _error_sources(*out.pop("source_inputs"))
    if out["bound_deg"] is None:
        return out
    # the total correction, with the last step's uncertainty
    th = float(np.arctan2(Tc[1, 0], Tc[0, 0]))
    tr = Tc[:2, :2] @ c0 + Tc[:2, 3] - c0
    out.update(rotation_deg=float(np.degrees(th)), translation_mm=tr, T_correction=Tc,
               bound_deg=float(np.degrees(abs(th)) + 2 * out["rotation_sigma_deg"]),
               bound_mm=float(np.linalg.norm(tr) + 2 * out["translation_sigma_mm"]))
    return out


def _matched_circles(F0: RimFeatures, G: RimFeatures, max_centre_mm: float):
    """The closest pair of circles (view 0's, view k's registered) within ``max_centre_mm`` and 1 mm
    in radius: (a, b, variance of their centres' offset per axis), or None."""
    best = None
    for a in F0.circles:
        for c in G.circles:
            dd = float(np.linalg.norm(a["centre_xy_mm"] - c["centre_xy_mm"]))
            if dd <= max_centre_mm and abs(a["radius_mm"] - c["radius_mm"]) <= 1.0 and (best is None or dd < best[0]):
                best = (dd, a, c)
    if best is None:
        return None
    _, a, c = best
    return a, c, a["rms_mm"] ** 2 / (a["n"] / 2) + c["rms_mm"] ** 2 / (c["n"] / 2)


#: The rim fit's error model (:func:`_pose_step`), from the benchmark scans' stripe ends against the
#: simulator's true rims (benchmarks/results/laser.md, "The rim fit's error model"):
#:
#: * a rim's fitted place is shared by every end of the other view on it: its offset and slope
#:   errors (``scatter^2 / n``, at least what its view's ends scatter across it) enter each
#:   group's covariance ``D + U P U^T`` (U = [1, t]), not each end's own variance;
#: * the stripe ends of every view sit outward of the rim along their stripe by a common amount
#:   (0.01-0.04 mm): one unknown per pair, prior ``END_BIAS_PRIOR_MM``; it cancels between views
#:   whose stripes cross a rim the same way and not where one view's stripes graze it;
#: * the ends where a view's stripes graze a rim (``|n . s| < GRAZE_NS``) scatter across it by
#:   0.03-0.08 mm, not the 0.015 mm floor: each class's variance (steep, grazing) is scaled by
#:   its own robust residual scatter about its rims where above 1;
#: * a feature's place is off by more than its scatter says (a systematic offset per feature,
#:   variance ``tau^2`` from the groups' mean residuals, per pair), and the jackknife leaves out a
#:   physical rim (its line in both views) at a time;
#: * ``POCKET_TAU_MM``: a further systematic of a pocket's rim (a line with a pocket beyond it, a
#:   circle), whose ends sit off it by an amount that differs from view to view under defocus and
#:   saturated cores (0.05-0.16 mm on seed 14). Off (0): at 0.05 mm the benchmark scans had one
#:   view more beyond the tolerance (seed 7: 0.055 deg) and none fewer (laser.md).
END_BIAS_PRIOR_MM = 0.1
GRAZE_NS = 0.3
POCKET_TAU_MM = 0.0


def _group_info(w: np.ndarray, A: np.ndarray, y: np.ndarray, U: np.ndarray, grp: np.ndarray, P: np.ndarray):
    """Per group g: the information ``A_g^T W_g A_g`` (G, p, p), ``A_g^T W_g y_g`` (G, p) and
    ``y_g^T W_g y_g`` (G,) of observations with the covariance ``diag(1 / w) + U_g diag(P_g) U_g^T``
    (Woodbury; ``w`` 0 drops an observation; a group with ``P`` 0 has no shared error)."""
    n_g, p = len(P), A.shape[1]
    Fg, hg, AU = np.zeros((n_g, p, p)), np.zeros((n_g, p)), np.zeros((n_g, p, 2))
    UU, Uy, yy = np.zeros((n_g, 2, 2)), np.zeros((n_g, 2)), np.zeros(n_g)
    np.add.at(Fg, grp, w[:, None, None] * A[:, :, None] * A[:, None, :])
    np.add.at(hg, grp, (w * y)[:, None] * A)
    np.add.at(AU, grp, w[:, None, None] * A[:, :, None] * U[:, None, :])
    np.add.at(UU, grp, w[:, None, None] * U[:, :, None] * U[:, None, :])
    np.add.at(Uy, grp, (w * y)[:, None] * U)
    np.add.at(yy, grp, w * y * y)
    sh = np.all(P > 0, axis=1)
    if sh.any():
        M = UU[sh] + np.eye(2)[None] / P[sh][:, None, :]
        Mi = np.linalg.inv(M)
        Fg[sh] -= AU[sh] @ Mi @ np.transpose(AU[sh], (0, 2, 1))
        hg[sh] -= (AU[sh] @ (Mi @ Uy[sh][:, :, None]))[:, :, 0]
        yy[sh] -= np.einsum("gi,gij,gj->g", Uy[sh], Mi, Uy[sh])
    return Fg, hg, yy


def _pose_step(F0: RimFeatures, G: RimFeatures, c0: np.ndarray, *, gate_mm: float, floor_mm: float,
               min_line_mm: float, max_centre_mm: float, min_groups: int, labels: tuple | None = None) -> dict:
    """One linearised solve of :func:`pose_check` (view k's features ``G`` already registered).

    Unknowns: the rotation (rad, about ``c0``), the translation (mm) and the ends' common outward
    bias (mm); the error model above. With ``labels`` (view 0's and view k's names), also
    ``source_inputs`` (:func:`_error_sources`' arguments) and ``model_covariance``."""
    A, y, var, grp, U, cls, P0, rim_of = [], [], [], [], [], [], [], []
    # per observation block: what its errors are made of (the ends', the rims' places), by name
    src: list = []
    for Fa, Fb, sgn in ((F0, G, -1.0), (G, F0, 1.0)):  # view k's ends on view 0's rims; view 0's on view k's
        if Fb.ends_xy_mm is None or len(Fb.ends_xy_mm) == 0:
            continue
        q, s, qo = Fb.ends_xy_mm, Fb.stripe_dir_xy, Fb.ends_out_xy
        se, se_a = _end_sigma(Fb), _end_sigma(Fa)
        own = _own_rims(Fb)
        la, lb = (None, None) if labels is None else ((labels[0], labels[1]) if sgn < 0 else (labels[1], labels[0]))
        for li, ln in enumerate(Fa.lines):
            if ln["length_mm"] < min_line_mm:
                continue
            if USE_CREASES and _same_rim(ln, Fb.creases):
                # the other view sees a crease there: this "rim" is a chamfer's edge whose stripes
                # leave toward a face this view does not see (its ends are no rim's)
                continue
            d = ln["direction_xy"]
            n = np.array([-d[1], d[0]])
            t = (q - ln["point_xy_mm"]) @ d
            r = (q - ln["point_xy_mm"]) @ n
            te = (ln["ends_xy_mm"] - ln["point_xy_mm"]) @ d
            sel = (np.abs(r) <= gate_mm) & (t >= te.min() - 1.0) & (t <= te.max() + 1.0)
            # an end on a rim of its own view that runs another way is a sample of that rim (a
            # corner's end, within the gate of the other rim without lying on it)
            for dirn, on in own:
                if abs(float(dirn @ n)) > OTHER_RIM_SIN:
                    sel &= ~on
            # a stripe that ends on this rim leaves the face across it: its end points out of the face
            # as the rim's own ends do (an end pointing the other way ends on another face: a corner)
            if qo is not None and "outward_n" in ln:
                sel &= (qo @ n) * ln["outward_n"] > 0
            if USE_CREASES and Fb.ends_cut is not None:
                sel &= ~Fb.ends_cut  # a stripe that runs on down a slope ends on no rim
            if sel.sum() < 3:
                continue
            m = int(sel.sum())
            ns = abs(float(n @ s))
            # the ends' outward bias across the rim, less the rim's own (its view's ends')
            bias = np.zeros(m) if qo is None or "outward_n" not in ln else sgn * (qo[sel] @ n - ln["outward_n"])
            A.append(np.column_stack([_J(q[sel] - c0) @ n, np.tile(n, (m, 1)), bias]))
            y.append(sgn * r[sel])
            var.append(np.full(m, (se * ns) ** 2 + floor_mm ** 2))
            U.append(np.column_stack([np.ones(m), t[sel]]))
            # the rim's place: its ends' scatter, at least what its view's ends scatter across it (a
            # rim whose ends lie tighter than that is no better placed), and a pocket's systematic
            sc = max(ln.get("scatter_mm", ln["rms_mm"]),
                     se_a * abs(float(n @ Fa.stripe_dir_xy)) if Fa.stripe_dir_xy is not None else 0.0)
            pocket = ln.get("pocket") or any(l2.get("pocket") for l2 in _same_rim(ln, Fb.lines))
            P0.append((sc ** 2 / ln["n"] + (POCKET_TAU_MM ** 2 if pocket else 0.0),
                       12.0 * sc ** 2 / (ln["n"] * ln["length_mm"] ** 2)))
            cls.append(np.full(m, 0 if ns >= GRAZE_NS else 1))
            grp.append(np.full(m, len(P0) - 1))
            rim_of.append(_physical_rim(ln, F0.lines if sgn > 0 else [], rim_of))
            src.append(("rim", la, li, lb, np.flatnonzero(sel), sgn * se * float(n @ s), sgn * floor_mm * n, -sgn,
                        0 if ns >= GRAZE_NS else 1))
    for a, b in _matched_creases(F0, G) if USE_CREASES else ():
        # a crease of both views: view k's across view 0's at its point, and the angle between them
        d, pb = a["direction_xy"], b["point_xy_mm"]
        n = np.array([-d[1], d[0]])
        db = b["direction_xy"] if b["direction_xy"] @ d >= 0 else -b["direction_xy"]
        ta = float((pb - a["point_xy_mm"]) @ d)
        A.append(np.array([np.r_[_J(pb - c0)[0] @ n, n, 0.0], [1.0, 0.0, 0.0, 0.0]]))
        y.append(np.array([-float((pb - a["point_xy_mm"]) @ n), float(np.arctan2(d[0] * db[1] - d[1] * db[0], d @ db))
                           * -1.0]))
        var.append(np.array([a["offset_var_mm2"] + ta * ta * a["angle_var_rad2"] + b["offset_var_mm2"]
                             + 2 * CREASE_FLOOR_MM ** 2, a["angle_var_rad2"] + b["angle_var_rad2"]]))
        U.append(np.array([[1.0, 0.0], [0.0, 0.0]]))  # the crease pair's systematic offset: tau (below)
        P0.append((0.0, 0.0))
        cls.append(np.array([2, 3]))
        grp.append(np.full(2, len(P0) - 1))
        rim_of.append(("crease", id(a)))
        src.append(("crease", labels, _index_of(a, F0.creases), _index_of(b, G.creases), ta,
                    a["offset_var_mm2"], a["angle_var_rad2"], b["offset_var_mm2"], b["angle_var_rad2"]))
    best = _matched_circles(F0, G, max_centre_mm)
    if best is not None:
        a, c, sc2 = best
        Jc = _J(c["centre_xy_mm"] - c0)[0]
        A.append(np.array([[Jc[0], 1.0, 0.0, 0.0], [Jc[1], 0.0, 1.0, 0.0]]))
        y.append(a["centre_xy_mm"] - c["centre_xy_mm"])
        var.append(np.full(2, sc2 + POCKET_TAU_MM ** 2))
        U.append(np.eye(2))  # the centres' systematic offset per axis: tau (below)
        P0.append((0.0, 0.0))
        cls.append(np.full(2, 2))
        grp.append(np.full(2, len(P0) - 1))
        rim_of.append(("circle",))
        src.append(("circle", labels, _index_of(a, F0.circles), _index_of(c, G.circles),
                    a["rms_mm"] ** 2 / (a["n"] / 2), c["rms_mm"] ** 2 / (c["n"] / 2)))
    out = {"rotation_deg": None, "rotation_sigma_deg": None, "translation_mm": None, "translation_sigma_mm": None,
           "bound_deg": None, "bound_mm": None, "n_points": 0, "n_features": 0, "chi2": None,
           "T_correction": np.eye(4)}
    if not A:
        return out
    A, y, var, grp, U, cls = (np.vstack(A), np.concatenate(y), np.concatenate(var), np.concatenate(grp),
                              np.vstack(U), np.concatenate(cls))
    P0 = np.asarray(P0)
    n_g = len(P0)
    line_g = P0[:, 0] > 0
    prior = np.diag([0.0, 0.0, 0.0, 1.0 / END_BIAS_PRIOR_MM ** 2])
    scale = np.ones(4)  # per class: steep, grazing, circle or crease offset, crease angle
    tau2 = 0.0

    def shared():
        P = P0.copy()
        P[line_g, 0] += tau2
        P[~line_g] = tau2
        return P

    def solve(Fg, hg, keep=None):
        F = prior + (Fg.sum(0) if keep is None else Fg[keep].sum(0))
        h = hg.sum(0) if keep is None else hg[keep].sum(0)
        if np.linalg.cond(F[:3, :3]) > 1e12:
            return None, None
        return np.linalg.solve(F, h), np.linalg.inv(F)

    use = np.ones(len(y), dtype=bool)
    Fg, hg, _ = _group_info(1.0 / var, A, y, U, grp, shared())
    x, C = solve(Fg, hg)
    for _ in range(4):  # drop the ends 4 sigma off the fit (a stripe grazing a rim, a corner); the variances' scales
        if x is None:
            break
        P = shared()
        rr = y - A @ x
        new = np.abs(rr) <= 4.0 * np.sqrt(var * scale[cls] + U[:, 0] ** 2 * P[grp, 0] + U[:, 1] ** 2 * P[grp, 1])
        w = np.where(new, 1.0 / (var * scale[cls]), 0.0)
        sw = np.bincount(grp, w, minlength=n_g)
        cnt = np.bincount(grp, new.astype(float), minlength=n_g)
        mg = np.bincount(grp, w * rr, minlength=n_g) / np.maximum(sw, 1e-300)
        changed = False
        # each class's ends about their rim's mean against their own variances (robust: 1.4826 x
        # the median absolute z; the tails are the 4-sigma cut's)
        zd = np.abs(rr - mg[grp]) * np.sqrt(w / np.maximum(1.0 - 1.0 / np.maximum(cnt[grp], 1.0), 1e-9))
        for k in range(2):
            mk = new & (cls == k) & (cnt[grp] >= 2)
            if mk.sum() >= 5:
                f = robust_scale(zd[mk]) ** 2  # (zd >= 0: |zd| is zd)
                if f > 1.05:
                    scale[k] *= f
                    changed = True
        # the rims' mean residuals and the circles' centres against their stated errors: tau^2
        gm, cm = line_g & (cnt >= 3), new & (cls == 2)
        if gm.sum() + cm.sum() >= 3:
            t2 = max(0.0, float(np.mean(np.r_[mg[gm] ** 2 - 1.0 / np.maximum(sw[gm], 1e-300) - P0[gm, 0],
                                              rr[cm] ** 2 - var[cm]])))
            if abs(t2 - tau2) > 0.05 * t2 + 1e-6:
                tau2, changed = t2, True
        if new.sum() < 6 or (np.array_equal(new, use) and not changed):
            break
        use = new
        Fg, hg, _ = _group_info(np.where(use, 1.0 / (var * scale[cls]), 0.0), A, y, U, grp, shared())
        x, C = solve(Fg, hg)
    groups = np.unique(grp[use])
    out.update(n_points=int(use.sum()), n_features=int(len(groups)))
    if x is None or len(groups) < min_groups:
        return out
    C_model = C[:3, :3].copy()  # (before the chi-square's and the jackknife's scaling)
    # reduced chi-square with the shared errors (r^T C_g^-1 r per group)
    _, _, q = _group_info(np.where(use, 1.0 / (var * scale[cls]), 0.0), A, y - A @ x, U, grp, shared())
    chi2 = float(q.sum() / max(1, int(use.sum()) - 4))
    C = C * max(1.0, chi2)
    # jackknife over the physical rims (one rim's line in both views shares its systematic error)
    xs = []
    jk = {}
    for gg in groups:
        jk.setdefault(rim_of[gg], []).append(gg)
    for gs in jk.values():
        xj, Cj = solve(Fg, hg, keep=~np.isin(np.arange(n_g), gs))
        # a feature without which the rest cannot fix the pose (the only circle beside parallel
        # rims) says nothing about the others' errors: left out of the jackknife
        if xj is not None and np.all(np.diag(Cj)[:3] <= 25.0 * np.diag(C)[:3]):
            xs.append(xj)
    if len(xs) >= min_groups:
        xs = np.asarray(xs)
        CJ = (len(xs) - 1) / len(xs) * (xs - xs.mean(0)).T @ (xs - xs.mean(0))
        # each unknown's variance raised to the jackknife's where that is larger, the correlations
        # kept (a positive definite covariance, which the pose graph inverts)
        f = np.sqrt(np.maximum(1.0, np.diag(CJ) / np.diag(C)))
        C = C * f[:, None] * f[None, :]
    C = C[:3, :3]
    sig_th = float(np.sqrt(C[0, 0]))
    sig_t = float(np.sqrt(np.max(np.linalg.eigvalsh(C[1:, 1:]))))
    th, tr = float(x[0]), x[1:3].copy()
    Tc = _small_motion(th, tr, c0)
    out.update(rotation_deg=float(np.degrees(th)), rotation_sigma_deg=float(np.degrees(sig_th)),
               translation_mm=tr, translation_sigma_mm=sig_t, chi2=chi2,
               bound_deg=float(np.degrees(abs(th) + 2 * sig_th)), bound_mm=float(np.linalg.norm(tr) + 2 * sig_t),
               T_correction=Tc, covariance=C, end_bias_mm=float(x[3]), class_scale=scale.copy(),
               rim_tau_mm=float(np.sqrt(tau2)))
    if labels is not None:
        w = np.where(use, 1.0 / (var * scale[cls]), 0.0)
        # (what _error_sources needs: pose_check computes them for its last step only)
        out["source_inputs"] = (w, A, U, grp, shared(), prior, src, scale, np.sqrt(tau2), labels)
        out["model_covariance"] = C_model
    return out


def _index_of(item: dict, items: list) -> int:
    """The place of ``item`` (that very object) in ``items``."""
    return next(i for i, it in enumerate(items) if it is item)


def _error_sources(w: np.ndarray, A: np.ndarray, U: np.ndarray, grp: np.ndarray, P: np.ndarray, prior: np.ndarray,
                   src: list, scale: np.ndarray, tau: float, labels: tuple) -> tuple[list, np.ndarray]:
    """The pair's correction (rotation rad, translation mm, end bias mm) as a linear function of
    unit error sources of :func:`_pose_step`'s model: (their names, (S, 4) responses). The
    estimate is ``x = F^-1 sum_g A_g^T Wt_g y_g`` (``Wt_g`` the inverse of the group's
    covariance ``diag(1 / w) + U_g P_g U_g^T``), so one source's response is ``F^-1 A_g^T Wt_g``
    times the observations' coefficients on it, summed over the groups it enters. The sources:

    * an end of one view (``("end", view, index, "s" | "x" | "y")``: along its stripe, sigma
      ``sigma_end``, and the floor across the plane), shared by every pair where that end lies
      on a rim of the other view;
    * a rim of one view (``("line", view, index, "o" | "s")``: its offset, with the feature's
      systematic ``tau`` of this pair, and its slope), shared by every pair that uses that rim;
    * a circle's or a crease's place (``("circle" | "crease", view, index, ...)``), likewise; the
      centres' and creases' ``tau`` is the pair's own (``("tau", labels, ...)``);
    * the ends' common outward bias (``("bias",)``, prior ``END_BIAS_PRIOR_MM``): the rig's, one
      for every pair.

    With the sources' variances those of the model, ``sum r r^T`` is the fit's covariance before its
    chi-square and jackknife scaling (tested, rims and circles; with creases within ~1e-3 of it: a
    crease's angle error moves its offset row too, a correlation the fit's diagonal weights leave
    out); :func:`pose_graph` takes the sources two pairs share as their errors' covariance."""
    n_g = len(P)
    Fg, _, _ = _group_info(w, A, np.zeros(len(w)), U, grp, P)
    Fi = np.linalg.inv(prior + Fg.sum(0))
    keys: list = []
    rows: list = []

    def add(key, r):
        keys.append(key)
        rows.append(np.atleast_2d(r))

    order = np.argsort(grp, kind="stable")
    starts = np.searchsorted(grp[order], np.arange(n_g + 1))
    for g, info in enumerate(src):
        o = order[starts[g]:starts[g + 1]]
        Wd = w[o]
        Ag, Ug = A[o], U[o]
        K = Ag.T * Wd  # A^T D^-1 (4, m)
        if np.all(P[g] > 0):
            M = (Ug.T * Wd) @ Ug + np.diag(1.0 / P[g])
            K = K - (K @ Ug) @ np.linalg.solve(M, Ug.T * Wd)
        K = Fi @ K  # (4, m): the correction's response to each observation
        kind = info[0]
        if kind == "rim":
            _, la, li, lb, idx, c_s, c_xy, c_line, k_cls = info
            sc = float(np.sqrt(scale[k_cls]))
            for ax, cf in (("s", c_s), ("x", c_xy[0]), ("y", c_xy[1])):
                keys.extend(("end", lb, e, ax) for e in idx.tolist())
                rows.append((K * (cf * sc)).T)
            add(("line", la, li, "o"), K @ (Ug[:, 0] * (c_line * np.sqrt(P[g, 0]))))
            add(("line", la, li, "s"), K @ (Ug[:, 1] * (c_line * np.sqrt(P[g, 1]))))
        elif kind == "circle":
            _, lab, ia, ic, va, vc = info
            s2 = np.sqrt(scale[2])
            for ax in range(2):
                add(("circle", lab[0], ia, ax), K[:, ax] * (s2 * np.sqrt(va)))
                add(("circle", lab[1], ic, ax), K[:, ax] * (-s2 * np.sqrt(vc)))
                add(("tau", lab, g, ax), K[:, ax] * tau)
        else:  # a crease pair: rows offset, angle
            _, lab, ia, ib, ta, a_off, a_ang, b_off, b_ang = info
            s2, s3 = np.sqrt(scale[2]), np.sqrt(scale[3])
            add(("crease", lab[0], ia, "o"), K[:, 0] * (s2 * np.sqrt(a_off)))
            add(("crease", lab[0], ia, "f"), K[:, 0] * (s2 * CREASE_FLOOR_MM))
            add(("crease", lab[0], ia, "a"), K[:, 0] * (s2 * ta * np.sqrt(a_ang)) + K[:, 1] * (s3 * np.sqrt(a_ang)))
            add(("crease", lab[1], ib, "o"), K[:, 0] * (-s2 * np.sqrt(b_off)))
            add(("crease", lab[1], ib, "f"), K[:, 0] * (s2 * CREASE_FLOOR_MM))
            add(("crease", lab[1], ib, "a"), K[:, 1] * (-s3 * np.sqrt(b_ang)))
            add(("tau", lab, g), K[:, 0] * tau)
    add(("bias",), -Fi[:, 3] * np.sqrt(prior[3, 3]))
    # one response per source (an end on two rims of the other view enters two groups: summed)
    names: dict = {}
    ix = np.fromiter((names.setdefault(k, len(names)) for k in keys), dtype=np.intp, count=len(keys))
    R = np.zeros((len(names), 4))
    np.add.at(R, ix, np.vstack(rows))
    return list(names), R


#: The chamfers' and ramps' creases (:func:`crease_line`) as features of the rim check: a crease
#: both views see gives its offset and its angle (the crease's place from the planes' fits, plus
#: ``CREASE_FLOOR_MM`` per view for what the fits do not see).
USE_CREASES = True
CREASE_FLOOR_MM = 0.015


def _matched_creases(F0: RimFeatures, G: RimFeatures) -> list:
    """Pairs (view 0's crease, view k's registered) on the same crease (:func:`_same_rim`, the same
    outward side), each of view k's used once (the closest)."""
    out = []
    for b in G.creases:
        cand = [a for a in _same_rim(b, F0.creases)
                if np.sign(a["outward_n"] * (np.array([-a["direction_xy"][1], a["direction_xy"][0]])
                                             @ np.array([-b["direction_xy"][1], b["direction_xy"][0]])))
                == np.sign(b["outward_n"])]
        if cand:
            n = lambda a: np.array([-a["direction_xy"][1], a["direction_xy"][0]])  # noqa: E731
            out.append((min(cand, key=lambda a: abs(float((b["point_xy_mm"] - a["point_xy_mm"]) @ n(a)))), b))
    return out


def _same_rim(ln: dict, lines: list) -> list:
    """The lines of ``lines`` on the same rim as ``ln`` (parallel within ``OTHER_RIM_SIN``, within
    1 mm across, overlapping)."""
    d, p = ln["direction_xy"], ln["point_xy_mm"]
    n = np.array([-d[1], d[0]])
    out = []
    for l0 in lines:
        if abs(float(l0["direction_xy"] @ n)) > OTHER_RIM_SIN or abs(float((l0["point_xy_mm"] - p) @ n)) > 1.0:
            continue
        t0 = (l0["ends_xy_mm"] - p) @ d
        te = (ln["ends_xy_mm"] - p) @ d
        if min(t0.max(), te.max()) > max(t0.min(), te.min()):
            out.append(l0)
    return out


def _physical_rim(ln: dict, lines0: list, seen: list) -> tuple:
    """A key naming the physical rim of line ``ln``: that of view 0's line on the same rim
    (:func:`_same_rim`) where ``lines0`` (view 0's lines, when ``ln`` is view k's) has one that a
    group already names (``seen``), else ``ln``'s own."""
    for l0 in _same_rim(ln, lines0):
        if ("line", id(l0)) in seen:
            return ("line", id(l0))
    return ("line", id(ln))


def _small_motion(rotation_rad: float, translation_mm, c0: np.ndarray) -> np.ndarray:
    """(4, 4) the planar motion: a turn by ``rotation_rad`` about ``c0``, then ``translation_mm``."""
    T = np.eye(4)
    c, s = np.cos(rotation_rad), np.sin(rotation_rad)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = c0 + np.asarray(translation_mm, dtype=np.float64) - T[:2, :2] @ c0
    return T


def pose_graph(feats: list, T: list, *, centre_xy=(0.0, 0.0), **check_kw) -> dict | None:
    """The corrections of views 1.. that every pair of views' rims ask for together (a pose graph).

    For every pair (i, j), :func:`pose_check` of view j's features registered by ``T[j]`` against
    view i's registered by ``T[i]`` gives the correction ``c_ij`` (rotation about ``centre_xy``,
    translation) that view j needs relative to view i, with its standard deviations; to first
    order ``c_ij = d_j - d_i`` with ``d_0 = 0``. The ``d_k`` are the generalised least-squares
    solution over the pairs that fix all three (each pair weighted by the inverse of its own
    covariance, ``pose_check``'s ``covariance``), their covariance scaled by the solve's reduced
    chi-square where above 1.  A view at 90 degrees from
    view 0 shares few rims with it but many with the view at 180 degrees from it (their stripes
    run the same way), so the chain through that view adds to the direct pair.

    Returns None where some view is in no pair that fixes it, else a dict: ``T_correction`` (list
    per view, (4, 4), identity for view 0) to apply after ``T[k]``, ``rotation_deg`` /
    ``translation_mm`` (the corrections), ``rotation_sigma_deg`` / ``translation_sigma_mm`` per view
    (0 for view 0), ``chi2``, ``n_pairs``."""
    n = len(feats)
    c0 = np.asarray(centre_xy, dtype=np.float64)[:2]
    if n < 2 or any(F is None for F in feats):
        return None
    A, b, Wb, src = [], [], [], []
    seen = np.zeros(n, dtype=bool)
    seen[0] = True
    n_pairs = 0
    for i in range(n):
        Fi = _moved(feats[i], T[i])
        for j in range(i + 1, n):
            c = pose_check(Fi, feats[j], T[j], centre_xy=c0, labels=(i, j), **check_kw)
            if c["bound_deg"] is None:
                continue
            n_pairs += 1
            seen[[i, j]] = True
            r = np.zeros((3, 3 * (n - 1)))
            if j > 0:
                r[:, 3 * (j - 1):3 * j] += np.eye(3)
            if i > 0:
                r[:, 3 * (i - 1):3 * i] -= np.eye(3)
            A.append(r)
            b.append(np.r_[np.radians(c["rotation_deg"]), np.asarray(c["translation_mm"], dtype=np.float64)])
            Wb.append(np.linalg.inv(c["covariance"]))  # the pair's (rotation rad, translation) weight
            src.append((c["sources"], c["covariance"]))
    if not seen.all():
        return None
    H = sum(r.T @ Wk @ r for r, Wk in zip(A, Wb))
    if np.linalg.cond(H) > 1e12:
        return None
    d = np.linalg.solve(H, sum(r.T @ Wk @ x for r, Wk, x in zip(A, Wb, b)))
    Hi = np.linalg.inv(H)
    chi2 = float(sum((x - r @ d) @ Wk @ (x - r @ d) for r, Wk, x in zip(A, Wb, b)) / max(1, 3 * len(A) - len(d)))
    S = Hi * max(1.0, chi2)
    # the pairs' errors are not independent: each view's ends and rims enter every pair it is in
    B = np.hstack([r.T @ Wk for r, Wk in zip(A, Wb)])
    Sc = Hi @ B @ _pairs_covariance(src) @ B.T @ Hi * max(1.0, chi2)
    if not np.all(np.isfinite(Sc)):
        # (never on the benchmark scans) the bound that holds whatever the pairs' correlations: each
        # standard deviation at most the sum of the pairs' contributions (Cauchy-Schwarz); a view's
        # two translation variances each raised to their sum (the largest axis at most that)
        var = sum(np.sqrt(np.einsum("ij,jk,ik->i", Hi @ r.T @ Wk, np.linalg.inv(Wk), Hi @ r.T @ Wk))
                  for r, Wk in zip(A, Wb)) ** 2 * max(1.0, chi2)
        for q in range(0, len(var), 3):
            var[q + 1:q + 3] = var[q + 1] + var[q + 2]
        Sc = np.diag(var)
    out = {"T_correction": [np.eye(4)], "rotation_deg": [0.0], "translation_mm": [np.zeros(2)],
           "rotation_sigma_deg": [0.0], "translation_sigma_mm": [0.0], "rotation_sigma_independent_deg": [0.0],
           "translation_sigma_independent_mm": [0.0], "chi2": chi2, "n_pairs": n_pairs}
    for k in range(1, n):
        q = slice(3 * (k - 1), 3 * k)
        th, tr = float(d[q][0]), d[q][1:]
        Sk = S[q, q]
        out["T_correction"].append(_small_motion(th, tr, c0))
        out["rotation_deg"].append(float(np.degrees(th)))
        out["translation_mm"].append(tr)
        out["rotation_sigma_deg"].append(float(np.degrees(np.sqrt(Sc[q, q][0, 0]))))
        out["translation_sigma_mm"].append(float(np.sqrt(np.max(np.linalg.eigvalsh(Sc[q, q][1:, 1:])))))
        out["rotation_sigma_independent_deg"].append(float(np.degrees(np.sqrt(Sk[0, 0]))))
        out["translation_sigma_independent_mm"].append(float(np.sqrt(np.max(np.linalg.eigvalsh(Sk[1:, 1:])))))
    return out


def _sqrtm(C: np.ndarray, inverse: bool = False) -> np.ndarray:
    """The symmetric square root of a symmetric positive (semi-)definite matrix, or with ``inverse``
    that of its inverse (eigenvalues floored at 1e-12 of the largest: a degenerate direction gets
    a large finite weight, not a failure)."""
    lam, V = np.linalg.eigh(C)
    lam = np.maximum(lam, 1e-12 * max(float(lam.max()), 1e-300)) if inverse else np.maximum(lam, 0.0)
    return (V * (1.0 / np.sqrt(lam) if inverse else np.sqrt(lam))) @ V.T


def _pairs_covariance(pairs: list) -> np.ndarray:
    """(3P, 3P) the joint covariance of P pairs' corrections (rotation rad, translation mm), each
    pair ``((names, responses), covariance)`` from :func:`pose_check` with ``labels``: the pairs' responses to
    the error sources they share (:func:`_error_sources`), each pair's rescaled so that its own
    block is its stated covariance (``C^1/2 Cs^-1/2`` on the responses, ``Cs`` their own sum: the
    chi-square and jackknife scaling that the stated one has, with the sources' correlations)."""
    names: dict = {}
    idx = [np.fromiter((names.setdefault(k, len(names)) for k in keys), dtype=np.intp, count=len(keys))
           for (keys, _), _ in pairs]
    # (einsum, not BLAS: a multi-threaded product of these thin matrices costs 0.1-0.2 s of thread
    # start-up and spinning on a loaded machine, against about 1 ms)
    L = np.zeros((3 * len(pairs), len(names)))
    for p, (((_, R), C), ix) in enumerate(zip(pairs, idx)):
        Rp = R[:, :3]
        G = _sqrtm(C) @ _sqrtm(np.einsum("si,sj->ij", Rp, Rp), inverse=True)
        L[3 * p:3 * p + 3, ix] = np.einsum("ij,sj->is", G, Rp)
    return np.einsum("ik,jk->ij", L, L)
