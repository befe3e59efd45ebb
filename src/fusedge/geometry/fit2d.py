"""Robust geometric fits of circles and lines to 2-D points (mm or px).

Geometric (orthogonal-distance) fits, which are unbiased on arcs unlike the algebraic Kasa fit
(see ../shared/notes/limits.md D.2), made robust by iteratively re-weighted least squares with
Tukey's biweight and a MAD scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusedge.errors import EstimationError
from fusedge.geometry.stats import count_rows, median, median_in_place


@dataclass(frozen=True)
class CircleFit:
    center: np.ndarray      # (2,)
    radius: float
    rms: float              # RMS residual of the inliers
    n_points: int           # inliers
    inliers: np.ndarray     # (N,) bool over the input points
    residuals: np.ndarray   # (N,) signed radial residuals
    sigma_center: float     # 1-sigma centre uncertainty per axis (KCR, full circle 2 s^2/N)
    sigma_radius: float
    coverage_deg: float     # angular span covered by the inliers


@dataclass(frozen=True)
class LineFit:
    point: np.ndarray       # (2,) centroid of the inliers
    direction: np.ndarray   # (2,) unit
    rms: float
    n_points: int
    inliers: np.ndarray
    residuals: np.ndarray   # (N,) signed distances along the normal (-dir_y, dir_x)
    sigma_offset: float
    sigma_angle_rad: float
    length: float           # extent of the inliers along the line

    @property
    def normal(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def distance(self, p) -> float:
        return float(abs((np.asarray(p, float) - self.point) @ self.normal))


def circle_kasa(points) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) circle fit; a starting point for the geometric fit."""
    P = np.asarray(points, float)
    if len(P) < 3:
        raise EstimationError(f"circle fit needs >= 3 points, got {len(P)}")
    c0 = P.mean(0)
    Q = P - c0
    A = np.c_[2 * Q, np.ones(len(Q))]
    b = (Q**2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:2]
    r2 = sol[2] + c @ c
    if not np.isfinite(r2) or r2 <= 0:
        raise EstimationError("circle fit: degenerate (collinear) points")
    return c + c0, float(np.sqrt(r2))


def _median(a: np.ndarray) -> float:
    """``np.median`` of a 1-D array (same value), without its overhead (called per IRLS iteration)."""
    return float(median(a))


def _median_own(a: np.ndarray) -> float:
    """:func:`_median` of a fresh array whose order is not needed again (partitioned in place, no copy)."""
    return float(median_in_place(a))


def _tukey_own(r, c):
    """Tukey's biweight ``(1 - (r / c)^2)^2``, 0 where ``|r| >= c``, of a fresh array ``r``: computed in its
    buffer (``r`` is overwritten by the weights)."""
    r /= c
    np.multiply(r, r, out=r)  # (1 - u**2) ** 2 in place: the same values, no temporaries
    np.subtract(1, r, out=r)
    # 0 where |u| >= 1: there 1 - u^2 <= 0 (and only there: below 1, u^2 rounds below 1), so clipping it
    # at 0 before squaring gives the values of ``w[np.abs(u) >= 1] = 0`` after it (NaN stays NaN), in
    # one pass instead of three (the mask assignment is the slowest of them)
    np.maximum(r, 0.0, out=r)
    r *= r
    return r


def _solve_spd3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a symmetric 3 x 3 system (a Gauss-Newton step): by cofactors when well conditioned (a
    numpy.linalg call costs more than the rest of an IRLS iteration), else the least-norm solution."""
    (a11, a12, a13), (_, a22, a23), (_, _, a33) = A.tolist()
    c11, c12, c13 = a22 * a33 - a23 * a23, a13 * a23 - a12 * a33, a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    scale = max(abs(a11), abs(a22), abs(a33))
    if not (abs(det) > 1e-10 * scale**3):
        return np.linalg.lstsq(A, b, rcond=None)[0]
    c22, c23, c33 = a11 * a33 - a13 * a13, a12 * a13 - a11 * a23, a11 * a22 - a12 * a12
    b1, b2, b3 = b.tolist()
    return np.array([(c11 * b1 + c12 * b2 + c13 * b3) / det, (c12 * b1 + c22 * b2 + c23 * b3) / det,
                     (c13 * b1 + c23 * b2 + c33 * b3) / det])  # (each / det: the values of the array's division)


def _coverage_deg(P, c) -> float:
    ang = np.sort(np.arctan2(P[:, 1] - c[1], P[:, 0] - c[0]))
    if len(ang) < 2:
        return 0.0
    gaps = np.diff(np.concatenate((ang, [ang[0] + 2 * np.pi])))  # (np.r_'s values; its parsing costs ~20x more)
    return float(np.degrees(2 * np.pi - gaps.max()))


def fit_circle(points, *, init=None, robust: bool = True, tukey_c: float = 4.685, scale_floor: float = 0.0,
               max_iterations: int = 30, tol: float = 1e-12, coverage: bool = True) -> CircleFit:
    """Geometric circle fit, optionally robust (Tukey IRLS).

    Parameters
    ----------
    points : (N, 2)
    init : (center (2,), radius) or None (Kasa)
    scale_floor : float
        Lower bound of the robust residual scale (same units as the points), so that nearly
        noise-free data does not reject good points.
    tol : float
        Stop when a step moves the centre and radius by less than ``tol * max(1, r)`` (after at least
        three iterations).
    coverage : bool
        False: ``coverage_deg`` is NaN (not computed: an angle per inlier and a sort, for a fit whose
        coverage is never read, e.g. one that only places the next fit's selection).
    """
    P = np.asarray(points, float)
    if len(P) < 3:
        raise EstimationError(f"circle fit needs >= 3 points, got {len(P)}")
    c, r = (np.asarray(init[0], float), float(init[1])) if init is not None else circle_kasa(P)
    x, y = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    n_pts = len(P)
    w = np.ones(n_pts)
    U = np.empty((3, n_pts))  # rows: the unit radial vector (x, y) and 1 (minus the Jacobian)
    U[2] = 1.0
    for it in range(max_iterations):
        dx, dy = x - c[0], y - c[1]
        # (sqrt(dx^2 + dy^2), in place: np.hypot, which guards against overflow, costs 5-8x more; within 1 ulp of it)
        dist = dx * dx
        dist += dy * dy
        np.sqrt(dist, out=dist)
        res = dist - r
        if robust and it > 0:
            ia = (w > 0).ravel().nonzero()[0]  # (the active residuals by take: res[w > 0]'s values, faster)
            n_act = len(ia)
            ra = res.take(ia)
            # (both medians on arrays of their own, partitioned in place: the residuals' deviations from
            # their median have the same median in any order)
            med = _median_own(ra) if n_act > 3 else 0.0
            if n_act > 3:
                dev = ra - med
                s = 1.4826 * _median_own(np.abs(dev, out=dev))
            else:
                s = 0.0
            s = max(s, scale_floor, 1e-12)
            # Centred residuals: a biased start (radius off) must not reject every point.
            w = _tukey_own(res - med, tukey_c * s)
        if np.count_nonzero(w) < 3:
            raise EstimationError("robust circle fit: fewer than 3 points kept")
        # Gauss-Newton step on (cx, cy, r): residual_i = |p_i - c| - r, Jacobian -U^T; the weighted
        # normal equations (U W U^T) step = U W res.
        if np.minimum.reduce(dist) > 0:  # (dist.min(); the usual case: plain divisions, the values of the masked ones; NaN: not taken)
            np.divide(dx, dist, out=U[0])
            np.divide(dy, dist, out=U[1])
        else:
            ok = dist > 0  # (a point at the centre has no radial direction)
            U[:2] = 0.0
            np.divide(dx, dist, out=U[0], where=ok)
            np.divide(dy, dist, out=U[1], where=ok)
        Uw = U * w
        step = _solve_spd3(Uw @ U.T, Uw @ res)
        c = c + step[:2]
        r = r + step[2]
        # (every |step| below: np.abs(step).max()'s decision, NaN included, without two NumPy calls on 3 numbers)
        thr = tol * max(1.0, abs(r))
        if it > 2 and all(abs(v) < thr for v in step.tolist()):
            break
    dx, dy = x - c[0], y - c[1]
    res = np.sqrt(dx * dx + dy * dy) - r
    inl = w > 0 if robust else np.ones(len(P), bool)
    n = int(inl.sum())
    rms = float(np.sqrt(np.mean(res[inl] ** 2)))
    sig = rms / np.sqrt(max(n, 1))
    return CircleFit(center=c, radius=float(r), rms=rms, n_points=n, inliers=inl, residuals=res,
                     sigma_center=float(np.sqrt(2) * sig), sigma_radius=float(sig),
                     coverage_deg=_coverage_deg(P.take(inl.ravel().nonzero()[0], axis=0), c) if coverage else float("nan"))


def _principal_direction(sxx: float, sxy: float, syy: float) -> np.ndarray:
    """Unit eigenvector of the largest eigenvalue of [[sxx, sxy], [sxy, syy]] (the TLS direction),
    in closed form: at angle atan2(2 sxy, sxx - syy) / 2 (a numpy.linalg call costs more than the
    rest of an IRLS iteration; tested against numpy.linalg.eigh)."""
    th = 0.5 * math.atan2(2.0 * float(sxy), float(sxx) - float(syy))
    return np.array([math.cos(th), math.sin(th)])


def fit_line(points, *, init=None, robust: bool = True, tukey_c: float = 4.685, scale_floor: float = 0.0,
             max_iterations: int = 30, tol: float = 1e-5) -> LineFit:
    """Total-least-squares line, optionally robust (Tukey IRLS, until no weight changes by more than
    ``tol`` of itself, plus 1e-10)."""
    P = np.asarray(points, float)
    if len(P) < 2:
        raise EstimationError(f"line fit needs >= 2 points, got {len(P)}")
    x, y = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    w = np.ones(len(P))
    if init is not None:
        p0, d0 = np.asarray(init[0], float), np.asarray(init[1], float)
        nrm = np.array([-d0[1], d0[0]]) / np.linalg.norm(d0)
        res = (x - p0[0]) * nrm[0] + (y - p0[1]) * nrm[1]
        med = _median(res)
        s = max(1.4826 * _median_own(np.abs(res - med)), scale_floor, 1e-12)
        w = _tukey_own(res - med, tukey_c * s) if robust else w
    # (the convergence test on two reused buffers; the weights are >= 0, so |w| is w: the values and
    # decisions of ``np.allclose(w_new, w, rtol=tol, atol=1e-10)``)
    dw, thr, conv = np.empty(len(P)), np.empty(len(P)), np.empty(len(P), bool)
    for it in range(max_iterations):
        act = w > 0
        n_act = np.count_nonzero(act)
        if n_act < 2:
            raise EstimationError("robust line fit: fewer than 2 points kept")
        ww = w / w.sum()
        # (the centre and the normal as plain floats: the values of the (2,) arrays' elements)
        cx, cy = float(ww @ x), float(ww @ y)
        qx, qy = x - cx, y - cy
        wqx, wqy = ww * qx, ww * qy
        d = _principal_direction(wqx @ qx, wqx @ qy, wqy @ qy)
        res = qx * -float(d[1]) + qy * float(d[0])
        if not robust:
            break
        ares = np.abs(res)  # (|res| of the points kept: every point while all weights are > 0, no gather)
        s = max(1.4826 * _median_own(ares if n_act == len(ares) else ares[act]), scale_floor, 1e-12)
        w_new = _tukey_own(res, tukey_c * s)  # (res is not needed again)
        np.abs(np.subtract(w_new, w, out=dw), out=dw)
        np.multiply(w, tol, out=thr)
        thr += 1e-10
        if np.less_equal(dw, thr, out=conv).all():
            break
        w = w_new
    inl = w > 0 if robust else np.ones(len(P), bool)
    n = int(inl.sum())
    if d[0] < 0 or (d[0] == 0 and d[1] < 0):
        d = -d
    nrm = np.array([-d[1], d[0]])
    Pi = P.take(inl.ravel().nonzero()[0], axis=0)  # (P[inl]'s rows by take: faster on (N, 2), the same values)
    c = Pi.mean(0)
    res = (P - c) @ nrm
    rms = float(np.sqrt(np.mean(res[inl] ** 2)))
    t = (Pi - c) @ d
    length = float(t.max() - t.min()) if n else 0.0
    sig_off = rms / np.sqrt(max(n, 1))
    sig_ang = float(np.sqrt(12.0) * rms / (np.sqrt(max(n, 1)) * max(length, 1e-12)))
    return LineFit(point=c, direction=d, rms=rms, n_points=n, inliers=inl, residuals=res,
                   sigma_offset=float(sig_off), sigma_angle_rad=sig_ang, length=length)


def ransac_line(points, *, threshold: float, iterations: int = 300, rng=0) -> np.ndarray:
    """Inlier mask of the best 2-point line hypothesis (for grouping coarse 3-D edges)."""
    P = np.asarray(points, float)
    if len(P) < 2:
        return np.zeros(len(P), bool)
    rng = np.random.default_rng(rng)
    i = rng.integers(0, len(P), iterations)
    j = rng.integers(0, len(P), iterations)
    d = P[j] - P[i]
    L = np.linalg.norm(d, axis=1)
    ok = L > 1e-9
    if not ok.any():
        return np.zeros(len(P), bool)
    nrm = np.column_stack([-d[ok, 1], d[ok, 0]]) / L[ok, None]
    off = np.einsum("ij,ij->i", nrm, P[i[ok]])
    sub = P if len(P) <= 5000 else P[rng.choice(len(P), 5000, replace=False)]
    # Column by column (a (K, 2) x (2, M) product goes to a threaded BLAS kernel, slow on a loaded machine).
    sx, sy = np.ascontiguousarray(sub[:, 0]), np.ascontiguousarray(sub[:, 1])
    # In blocks of hypotheses on reused buffers (a block's distances stay in cache; a (K, M) array of
    # 300 x 5000 float64 does not): the same operations on every element.
    counts = np.empty(len(nrm), np.int32)
    blk = max(1, 32768 // len(sx))
    buf, tmp = np.empty((min(blk, len(nrm)), len(sx))), np.empty((min(blk, len(nrm)), len(sx)))
    flags = np.empty(buf.shape, bool)
    for k in range(0, len(nrm), blk):
        nb = nrm[k : k + blk]
        dist, t = buf[: len(nb)], tmp[: len(nb)]
        np.multiply(nb[:, :1], sx, out=dist)
        dist += np.multiply(nb[:, 1:], sy, out=t)
        dist -= off[k : k + blk, None]
        counts[k : k + blk] = count_rows(np.less(np.abs(dist, out=dist), threshold, out=flags[: len(nb)]))
    b = int(np.argmax(counts))
    return np.abs(P @ nrm[b] - off[b]) < threshold


def circumcircles(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circles through point triples, vectorised: ``a, b, c`` (N, 2) -> (centres (N, 2), radii (N,),
    ok (N,) bool); ``ok`` is False for (nearly) collinear triples, whose centre is not finite."""
    d = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    # (x^2 + y^2 column by column: the values of (a**2).sum(1), whose reduction across two columns is NumPy's slow path)
    a2, b2, c2 = (p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1] for p in (a, b, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (a2 * (b[:, 1] - c[:, 1]) + b2 * (c[:, 1] - a[:, 1]) + c2 * (a[:, 1] - b[:, 1])) / d
        uy = (a2 * (c[:, 0] - b[:, 0]) + b2 * (a[:, 0] - c[:, 0]) + c2 * (b[:, 0] - a[:, 0])) / d
    cen = np.column_stack([ux, uy])
    rad = np.hypot(*(a - cen).T)
    return cen, rad, np.isfinite(rad) & (np.abs(d) > 1e-12)


def ransac_circle(points, *, threshold: float, iterations: int = 400, r_min: float = 0.0,
                  r_max: float = np.inf, rng=0) -> np.ndarray:
    """Inlier mask of the 3-point circle hypothesis with most points within ``threshold``."""
    P = np.asarray(points, float)
    n = len(P)
    if n < 3:
        return np.zeros(n, bool)
    rng = np.random.default_rng(rng)
    idx = rng.integers(0, n, size=(iterations, 3))
    cen, rad, ok = circumcircles(P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]])
    ok &= (rad >= r_min) & (rad <= r_max)
    cen, rad = cen[ok], rad[ok]
    if len(cen) == 0:
        return np.zeros(n, bool)
    best, best_n = None, -1
    # |distance - radius| < threshold on squared distances: no square root per point and hypothesis.
    x, y = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    lo2 = np.where(rad > threshold, (rad - threshold) ** 2, -1.0)
    hi2 = (rad + threshold) ** 2
    ch = max(8, 32768 // n)  # hypotheses per block: its (block, n) arrays stay in cache (the best is the
    # first of the most inliers whatever the blocks); the blocks' arrays are reused buffers
    m = min(ch, len(cen))
    bx, by, bf, bg = np.empty((m, n)), np.empty((m, n)), np.empty((m, n), bool), np.empty((m, n), bool)
    for k in range(0, len(cen), ch):
        cb = cen[k : k + ch]
        nb = len(cb)
        d2, dy = bx[:nb], by[:nb]
        np.subtract(x[None, :], cb[:, :1], out=d2)
        np.subtract(y[None, :], cb[:, 1:], out=dy)
        d2 *= d2
        dy *= dy
        d2 += dy  # (dx * dx + dy * dy, as before)
        inl = np.greater(d2, lo2[k : k + ch, None], out=bf[:nb])
        inl &= np.less(d2, hi2[k : k + ch, None], out=bg[:nb])
        cnt = count_rows(inl)
        j = int(np.argmax(cnt))
        if cnt[j] > best_n:
            best_n, best = int(cnt[j]), (cen[k + j], rad[k + j])
    return np.abs(np.hypot(*(P - best[0]).T) - best[1]) < threshold
