"""One projector coordinate per pixel fitted to the frames of all periods at once.

Every period's frames at a camera pixel see the same surface under the same projector
brightness: frame ``k`` of period ``p`` (``N_p`` steps) is

    I_k = O + G F_p(2 pi u / p - 2 pi k / N_p),

with one offset ``O`` (ambient light times albedo), one gain ``G`` (projector light times albedo
and incidence) and one projector coordinate ``u`` for all periods. ``F_p`` is the emitted fringe
``((1 + cos t) / 2) ** gamma`` whose harmonic ``h`` the camera PSF and the projector defocus
attenuate by ``exp(-kappa h^2 (p_f / p)^2)`` (a Gaussian blur of ``kappa`` at the finest period
``p_f``; it scales with ``1 / p^2``).

A pixel where some frames saturated has too few clean frames of one period for its own N-step
phase, but the clean frames of the other periods fix ``O`` and ``G``: the fit uses every
unsaturated frame (and requires the saturated ones to be predicted at or above the saturation
level), so one or two clean frames of the finest period give its phase. ``u`` is found on a grid
of the whole projector range (variable projection: ``O``, ``G`` are linear), its uniqueness is
tested against the best other minimum, and it is refined by Gauss-Newton with the pixel's own
attenuation; its standard deviation comes from the fit's covariance.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fusedge.reconstruct.fringe.phase import linear_or_rounded

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class PixelFit:
    """Result of :func:`fit_pixel_coordinates` for P pixels (all arrays (P,)).

    Attributes
    ----------
    coordinate_px : float64, projector coordinate ``u`` (px)
    sigma_px : float64, its standard deviation (px) for the given camera noise
    offset, gain : float64, ``O`` and ``G`` (grey levels)
    modulation : float64, the finest period's first-harmonic amplitude ``G c1 exp(-kappa)`` (GL)
    chi2 : float64, residual sum of squares over the camera noise variance (clean frames)
    separation : float64, chi2 of the best other minimum minus that of the solution (grid)
    n_fine : int, clean frames of the finest period
    ok : bool, unique (``separation`` > ``min_separation``), consistent (chi2 within its 99.99 %
        quantile; saturated frames predicted at or above the level), ``G`` > 0, inside the range
    """

    coordinate_px: np.ndarray
    sigma_px: np.ndarray
    offset: np.ndarray
    gain: np.ndarray
    modulation: np.ndarray
    chi2: np.ndarray
    separation: np.ndarray
    n_fine: np.ndarray
    ok: np.ndarray


@lru_cache(maxsize=16)
def profile_harmonics(gamma: float | None, n_harmonics: int = 8) -> np.ndarray:
    """Cosine coefficients ``c_0 .. c_H`` of ``((1 + cos t) / 2) ** gamma`` (gamma None: linear)."""
    g = 1.0 if gamma is None else float(gamma)
    t = TWO_PI * np.arange(4096) / 4096
    spec = np.fft.rfft(((1.0 + np.cos(t)) / 2.0) ** g) / 4096
    c = 2.0 * spec.real[: n_harmonics + 1]
    c[0] = spec.real[0]
    return c


def _profile(cos1, sin1, wts, derivative: bool = False):
    """``sum_h wts_h cos(h theta)`` (and its theta derivative) from ``cos theta``, ``sin theta``
    (..., M) by the angle-addition recurrence; ``wts`` (H+1, ..., M), harmonic first."""
    ch, sh = cos1, sin1
    f = wts[0] + wts[1] * ch
    df = -wts[1] * sh if derivative else None
    for h in range(2, wts.shape[0]):
        ch, sh = ch * cos1 - sh * sin1, sh * cos1 + ch * sin1
        f += wts[h] * ch
        if derivative:
            df -= (h * wts[h]) * sh
    return (f, df) if derivative else f


def _gauss_newton(I, w, u, per, shift, wts, iterations, single: bool = False):
    """(O, G, u) refined on the clean frames (0/1 weights ``w``) from the start ``u``; returns
    (O, G, u, prediction, d prediction / du, normal matrix (P, 3, 3)). ``single``: the profile and
    the per-frame arithmetic in float32, the unknowns and the normal matrices in float64. With one
    attenuation for all pixels (``wts`` (H+1, 1, M)) the arrays are frames-first (M, P), so that
    the sums over the frames add rows, and the profile comes per period
    (:func:`_shared_profile`: the phase in float64, to ~1e-6 px of the float64 fit)."""
    ft = np.float32 if single else np.float64
    if wts.shape[1] == 1:
        O, G, u, pred, dpred, jtj = _gn_loop(np.ascontiguousarray(I.T, dtype=ft), np.ascontiguousarray(w.T, dtype=ft),
                                             u, (TWO_PI / per).astype(ft), _shared_profile(per, shift, wts, ft),
                                             iterations, ft, axis=0)
        return O, G, u, np.ascontiguousarray(pred.T), np.ascontiguousarray(dpred.T), jtj
    wts = wts.astype(ft, copy=False)

    def profile(u, derivative):
        th = (TWO_PI * u[:, None] / per[None, :] - shift[None, :]).astype(ft, copy=False)
        return _profile(np.cos(th), np.sin(th), wts, derivative=True) if derivative \
            else (_profile(np.cos(th), np.sin(th), wts), None)

    return _gn_loop(I.astype(ft, copy=False), w.astype(ft, copy=False), u, (TWO_PI / per).astype(ft), profile,
                    iterations, ft, axis=1)


def _gn_loop(I, w, u, dtheta, profile, iterations, ft, axis: int):
    """The Gauss-Newton iterations of :func:`_gauss_newton` on (P, M) arrays (``axis`` 1, the
    frames) or (M, P) ones (``axis`` 0); ``profile(u, derivative)`` gives the fringe and its
    phase derivative in that layout. Returns (O, G, u, prediction, d prediction / du, (P, 3, 3))
    with the arrays in the input's layout."""
    def px(v):  # a per-pixel vector against the frames
        return v[:, None] if axis == 1 else v[None, :]

    dth = dtheta[None, :] if axis == 1 else dtheta[:, None]
    # every frame clean (the joint fit of unsaturated pixels): the 0/1 weights are ones, the
    # products with them left out (exact)
    unit = bool(np.all(w == 1))
    O = G = None
    for it in range(iterations + 2):
        f, df = profile(u, it > 0)
        wf = f if unit else w * f
        if it == 0:  # O, G at the start: linear least squares (2 x 2, closed form)
            Sw, Sf, Sff = w.sum(axis=axis), wf.sum(axis=axis), (wf * f).sum(axis=axis)
            SI, SfI = (I if unit else w * I).sum(axis=axis), (wf * I).sum(axis=axis)
            with np.errstate(divide="ignore", invalid="ignore"):
                G = ((Sw * SfI - Sf * SI) / (Sw * Sff - Sf * Sf)).astype(np.float64)
                O = ((SI - G * Sf) / Sw).astype(np.float64)
            continue
        Gf = px(G.astype(ft))
        dpred = Gf * df * dth
        j2 = dpred if unit else w * dpred
        jtj = np.empty((u.size, 3, 3))
        jtj[:, 0, 0] = Sw
        jtj[:, 0, 1] = jtj[:, 1, 0] = wf.sum(axis=axis)
        jtj[:, 0, 2] = jtj[:, 2, 0] = j2.sum(axis=axis)
        jtj[:, 1, 1] = (wf * f).sum(axis=axis)
        jtj[:, 1, 2] = jtj[:, 2, 1] = (wf * j2).sum(axis=axis)
        jtj[:, 2, 2] = (j2 * j2).sum(axis=axis)
        pred = px(O.astype(ft)) + Gf * f
        if it == iterations + 1:
            return O, G, u, pred, dpred, jtj
        r = I - pred if unit else w * (I - pred)
        rhs = np.stack([r.sum(axis=axis), (wf * r).sum(axis=axis), (j2 * r).sum(axis=axis)], axis=1).astype(np.float64)
        step = np.nan_to_num(_solve3(jtj, rhs))
        O = O + step[:, 0]
        G = G + step[:, 1]
        u = u + np.clip(step[:, 2], -2.0, 2.0)


def _shared_profile(per, shift, wts, ft):
    """``profile(u, derivative)`` for :func:`_gn_loop` on frames-first arrays when the harmonic
    weights are the same for every pixel (``wts`` (H+1, 1, M); the frames of a period contiguous):
    a period's frames from its ``cos h phi``, ``sin h phi`` (``phi = 2 pi u / p`` in float64, one
    angle-addition recurrence per period, not per frame) by
    ``F_k = w_0 + sum_h w_h (cos h phi cos h d_k + sin h phi sin h d_k)``, its derivative by
    ``sum_h h w_h (cos h phi sin h d_k - sin h phi cos h d_k)`` (vanishing coefficients, e.g. at
    N = 4, skipped)."""
    M = per.size
    H = wts.shape[0] - 1
    hh = np.arange(H + 1)
    wk = wts[:, 0, :].astype(np.float64)  # (H+1, M)
    ca = wk * np.cos(hh[:, None] * shift[None, :])  # w_h cos h d_k
    sa = wk * np.sin(hh[:, None] * shift[None, :])
    eps = 1e-12 * np.max(np.abs(wk))
    groups = np.flatnonzero(np.r_[True, per[1:] != per[:-1]])
    groups = list(zip(groups, list(groups[1:]) + [M]))

    def profile(u, derivative):
        P = u.size
        f = np.empty((M, P), ft)
        df = np.empty((M, P), ft) if derivative else None
        for a, b in groups:
            phi = (TWO_PI / per[a]) * u
            c1, s1 = np.cos(phi).astype(ft), np.sin(phi).astype(ft)
            C, S = [None, c1], [None, s1]
            for h in range(2, H + 1):
                C.append(C[h - 1] * c1 - S[h - 1] * s1)
                S.append(S[h - 1] * c1 + C[h - 1] * s1)
            for k in range(a, b):
                acc = np.full(P, ft(ca[0, k]), ft)
                dacc = np.zeros(P, ft) if derivative else None
                for h in range(1, H + 1):
                    if abs(ca[h, k]) > eps:
                        acc += ft(ca[h, k]) * C[h]
                        if derivative:
                            dacc -= ft(h * ca[h, k]) * S[h]
                    if abs(sa[h, k]) > eps:
                        acc += ft(sa[h, k]) * S[h]
                        if derivative:
                            dacc += ft(h * sa[h, k]) * C[h]
                f[k] = acc
                if derivative:
                    df[k] = dacc
        return f, df

    return profile


def _chi2_extent(I, clean, satf, level, u, sigma, chi2, sig, per, shift, wts, chunk: int = 1024):
    """Largest |du| (px) on a local grid (+-6 sigma and +-3 px) where the profile chi2 stays below
    ``chi2 + 9`` (``satf``: the saturated frames, predicted at or above ``level``)."""
    P = u.size
    t = np.linspace(-6.0, 6.0, 13)
    d_abs = np.linspace(-3.0, 3.0, 25)
    out = np.zeros(P)
    w = clean.astype(np.float64)
    for a in range(0, P, chunk):
        b = min(a + chunk, P)
        s_ = np.where(np.isfinite(sigma[a:b]), sigma[a:b], 0.0)
        du = np.concatenate([s_[:, None] * t[None, :], np.broadcast_to(d_abs, (b - a, d_abs.size))], axis=1)  # (p, D)
        th = TWO_PI * (u[a:b, None, None] + du[:, :, None]) / per[None, None, :] - shift[None, None, :]  # (p, D, M)
        f = _profile(np.cos(th), np.sin(th), wts[:, a:b, None, :])
        wi = w[a:b, None, :]
        Ii = I[a:b, None, :]
        Sw, Sf, Sff = wi.sum(-1), (wi * f).sum(-1), (wi * f * f).sum(-1)
        SI, SfI = (wi * Ii).sum(-1), (wi * f * Ii).sum(-1)
        det = Sw * Sff - Sf * Sf
        with np.errstate(divide="ignore", invalid="ignore"):
            G = (Sw * SfI - Sf * SI) / det
            O = (SI - G * Sf) / Sw
        pred = O[..., None] + G[..., None] * f
        r = np.where(clean[a:b, None, :], I[a:b, None, :] - pred, 0.0)
        short = np.where(satf[a:b, None, :], np.maximum(level - pred, 0.0), 0.0)
        c2 = (np.sum(r * r, -1) + np.sum(short * short, -1)) / sig[a:b, None] ** 2
        inside = np.isfinite(c2) & (c2 < chi2[a:b, None] + 9.0)
        out[a:b] = np.max(np.where(inside, np.abs(du), 0.0), axis=1)
    return out


def fit_pixel_coordinates(stacks: dict, pixels: np.ndarray, *, kappa: np.ndarray, noise_gl: np.ndarray,
                          **kw) -> PixelFit:
    """Fit ``(O, G, u)`` to the unsaturated frames of all periods at the flat ``pixels`` (see
    :func:`_fit_pixels` for the parameters). Not-a-number input is handled explicitly: a NaN
    frame value is a missing frame (neither clean nor saturated), and a pixel whose ``kappa`` or
    ``noise_gl`` is not a positive finite number is fitted with 0 and 1 and returned ``ok`` False."""
    P = np.asarray(pixels).size
    kap = np.asarray(kappa, np.float64).reshape(-1) * np.ones(P)
    sig = np.asarray(noise_gl, np.float64).reshape(-1) * np.ones(P)
    bad = ~(np.isfinite(kap) & np.isfinite(sig) & (sig > 0))
    if bad.any():
        kap, sig = np.where(bad, 0.0, kap), np.where(bad, 1.0, sig)
    fit = _fit_pixels(stacks, pixels, kappa=kap, noise_gl=sig, **kw)
    return dataclasses.replace(fit, ok=fit.ok & ~bad) if bad.any() else fit


def _fit_pixels(stacks: dict, pixels: np.ndarray, *, gamma: float | None, saturation_level: float | None,
                          coordinate_range_px: float, kappa: np.ndarray, noise_gl: np.ndarray,
                          grid_step_px: float = 2.0, min_separation: float = 25.0, chunk: int = 4096,
                          iterations: int = 6, start_px: np.ndarray | None = None, single: bool = False) -> PixelFit:
    """Fit ``(O, G, u)`` to the unsaturated frames of all periods at the flat ``pixels``.

    Parameters
    ----------
    stacks : dict {period_px: (N, H, W)}
        The frames in shift order.
    pixels : (P,) int
        Flat indices of the pixels to fit.
    gamma : float or None
        Projector gamma of the emitted fringe (None: linear).
    saturation_level : float or None
        Frames at or above it are left out of the fit (and must be predicted at or above it).
    coordinate_range_px : float
        Projector extent along the coded axis: ``u`` is searched in [-0.5, range - 0.5].
    kappa : (P,) float
        Harmonic attenuation exponent of the finest period at each pixel (``B_fine / B_coarse =
        exp(-kappa)``).
    noise_gl : (P,) float
        Camera noise of one frame (grey levels) at each pixel.
    grid_step_px : float
        Step of the search grid; the best grid point and the best one more than 3 px from it are
        both refined (Gauss-Newton) and the lower chi2 wins.
    min_separation : float
        Required chi2 gap between the solution and the other refined minimum.
    start_px : (P,) float, optional
        Where finite: a coordinate already known to a fraction of the finest period (a pixel with
        at least 3 clean frames in every period, temporally unwrapped): Gauss-Newton from it alone
        (3 iterations), no grid search, separation and chi2-extent tests (``separation`` inf).
    single : bool
        With ``start_px``: the Gauss-Newton's per-frame arithmetic in float32 and 2 iterations
        instead of 3 (about 2 x faster; the coordinate to ~1e-4 px of the float64 fit's).
    """
    pf = min(stacks)
    pix = np.asarray(pixels, np.int64)
    P = pix.size
    I, per, shift, scale = _frame_columns(stacks, pix)  # I (P, M)
    M = I.shape[1]
    level = np.inf if saturation_level is None else float(saturation_level)
    finite = np.isfinite(I)
    if not finite.all():
        I = np.where(finite, I, 0.0)
    clean = finite & (I < level)
    satf = finite & (I >= level)  # saturated frames: the fit must predict them at or above the level
    w = clean.astype(np.float64)
    n_fine = clean[:, per == pf].sum(axis=1)
    c = profile_harmonics(gamma)
    h2 = np.arange(c.size) ** 2
    kap = np.asarray(kappa, np.float64).reshape(-1) * np.ones(P)
    sig = np.asarray(noise_gl, np.float64).reshape(-1) * np.ones(P)

    def weights(idx=None):
        """(H+1, P or 1, M) harmonic weights ``c_h exp(-kappa h^2 (p_f / p)^2)`` of the pixels ``idx``
        (one row when their attenuation is one number)."""
        k = kap if idx is None else kap[idx]
        if k.size and np.all(k == k[0]):
            k = k[:1]
        wt = c[:, None, None] * np.exp(-h2[:, None, None] * k[None, :, None] * scale[None, None, :])
        if single:  # float32 arithmetic: the harmonics below 3e-4 of the first (< 0.1 GL) left out
            big = np.flatnonzero(np.max(np.abs(wt), axis=(1, 2)) >= 3e-4 * abs(c[1]))
            wt = wt[: max(int(big[-1]) + 1, 2)]
        return wt

    if start_px is not None and np.any(np.isfinite(start_px)):
        # the pixels with a start: Gauss-Newton only; the others by the grid below. In blocks of
        # pixels on two threads (the (P, M) temporaries stay in cache; NumPy releases the GIL)
        has = np.isfinite(np.asarray(start_px, np.float64))
        hs = np.flatnonzero(has)
        # the pixels of one attenuation together, blocks that do not straddle a change (one profile
        # per block: _gauss_newton_shared)
        hs = hs[np.argsort(kap[hs], kind="stable")]
        cuts = np.flatnonzero(np.diff(kap[hs]) != 0) + 1
        edges = sorted(set(range(0, hs.size, 16384)) | set(cuts.tolist()) | {hs.size})
        u_start = np.asarray(start_px, np.float64)

        def block(ab):
            ix = hs[ab[0]: ab[1]]
            O1, G1, u1, pred1, _, jtj1 = _gauss_newton(I[ix], w[ix], u_start[ix], per, shift, weights(ix), 2 if single else 3,
                                                       single=single)
            chi1 = np.sum((w[ix] * (I[ix] - pred1)) ** 2, axis=1, dtype=np.float64) / sig[ix] ** 2
            return _finish(O1, G1, u1, chi1, jtj1, np.full(ix.size, np.inf), np.zeros(ix.size), sig[ix], clean[ix],
                           n_fine[ix], kap[ix], c, coordinate_range_px, min_separation)

        spans = list(zip(edges[:-1], edges[1:]))
        if len(spans) > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=2) as ex:
                parts = list(ex.map(block, spans))
        else:
            parts = [block(spans[0])]
        rest = np.flatnonzero(~has)
        if rest.size:
            parts.append(_fit_pixels(stacks, pix[rest], gamma=gamma, saturation_level=saturation_level,
                                     coordinate_range_px=coordinate_range_px, kappa=kap[rest], noise_gl=sig[rest],
                                     grid_step_px=grid_step_px, min_separation=min_separation, chunk=chunk,
                                     iterations=iterations))
        order = np.concatenate([hs, rest])  # the pixels of the parts, in their order
        merged = {}
        for f in dataclasses.fields(PixelFit):
            vals = np.concatenate([getattr(q, f.name) for q in parts])
            m = np.empty(P, dtype=vals.dtype)
            m[order] = vals
            merged[f.name] = m
        return PixelFit(**merged)
    wts_p = weights()
    if wts_p.shape[1] != P:
        wts_p = np.broadcast_to(wts_p, (wts_p.shape[0], P, M))
    # grid search with the median attenuation (variable projection: O, G linear at every u), float32
    grid = np.arange(-0.5, coordinate_range_px - 0.5 + 1e-9, grid_step_px)
    theta = TWO_PI * grid[:, None] / per[None, :] - shift[None, :]  # (U, M)
    wts = c[:, None] * np.exp(-np.median(kap) * h2[:, None] * scale[None, :])  # (H+1, M)
    F = _profile(np.cos(theta), np.sin(theta), wts[:, None, :]).T.astype(np.float32)  # (M, U)
    F2 = F * F
    starts = np.empty((2, P))
    excl = max(3.0, 1.5 * grid_step_px)
    lv = np.float32(level)
    for a in range(0, P, chunk):
        b = min(a + chunk, P)
        wi, Ii = w[a:b].astype(np.float32), I[a:b].astype(np.float32)
        wI = wi * Ii
        Sw = wi.sum(axis=1)[:, None]
        SI = wI.sum(axis=1)[:, None]
        SII = (wI * Ii).sum(axis=1)[:, None]
        Sf, Sff, SfI = wi @ F, wi @ F2, wI @ F
        det = Sw * Sff - Sf * Sf
        with np.errstate(divide="ignore", invalid="ignore"):
            G = (Sw * SfI - Sf * SI) / det
            O = (SI - G * Sf) / Sw
            cost = SII - O * SI - G * SfI
        for k in range(M):  # saturated frames must be predicted at or above the level
            sel = np.flatnonzero(satf[a:b, k])
            if sel.size:
                with np.errstate(invalid="ignore", over="ignore"):  # (degenerate u: inf, dropped below)
                    short = np.maximum(lv - (O[sel] + G[sel] * F[k][None, :]), 0)
                    cost[sel] += short * short
        bad = ~((det > 1e-6) & (G > 0) & np.isfinite(cost))
        cost[bad] = np.inf
        j = np.argmin(cost, axis=1)
        cost[np.abs(grid[None, :] - grid[j][:, None]) <= excl] = np.inf
        starts[0, a:b] = grid[j]
        starts[1, a:b] = grid[np.argmin(cost, axis=1)]

    # Gauss-Newton on (O, G, u) from both starts with each pixel's own attenuation, clean frames only
    O, G, u, pred, dpred, jtj = _gauss_newton(np.concatenate([I, I]), np.concatenate([w, w]), starts.reshape(-1),
                                              per, shift, np.concatenate([wts_p, wts_p], axis=1), iterations)
    sig2 = np.concatenate([sig, sig])
    II = np.concatenate([I, I])
    cl2 = np.concatenate([clean, clean])
    r = np.where(cl2, II - pred, 0.0)
    short = np.where(np.concatenate([satf, satf]), np.maximum(level - pred, 0.0), 0.0)
    chi2 = (np.sum(r * r, axis=1) + np.sum(short * short, axis=1)) / sig2 ** 2
    chi2 = np.where((G > 0) & np.isfinite(chi2), chi2, np.inf).reshape(2, P)
    pick = np.argmin(chi2, axis=0)
    sel = pick * P + np.arange(P)
    with np.errstate(invalid="ignore"):
        separation = np.nan_to_num(np.abs(chi2[1] - chi2[0]), nan=0.0)
    # the two refined starts may have met in one minimum: then they are not rivals
    same = np.abs(u.reshape(2, P)[0] - u.reshape(2, P)[1]) < 0.5
    separation[same] = np.inf
    O, G, u, pred, jtj, chi2 = O[sel], G[sel], u[sel], pred[sel], jtj[sel], chi2[pick, np.arange(P)]
    sigma0 = _sigma_u(jtj, sig)
    # the linearised sigma holds only where chi2 is quadratic in u: with clean frames only near
    # the fringe's flat trough (a bright pixel) two minima can lie within a pixel. The profile chi2
    # (O, G re-solved, saturated frames included) on a local grid gives the extent of chi2 < best
    # + 9; beyond 4 sigma the sigma becomes a third of that extent
    extent = _chi2_extent(I, clean, satf, level, u, sigma0, chi2, sig, per, shift, wts_p)
    return _finish(O, G, u, chi2, jtj, separation, extent, sig, clean, n_fine, kap, c, coordinate_range_px,
                   min_separation)


def _frame_columns(stacks: dict, pix: np.ndarray):
    """The frames of all periods at the flat ``pix``: (I (P, M) float64, and per frame its period,
    shift ``2 pi k / N`` and harmonic scale ``(p_f / p)^2``), periods finest first, each period's
    frames in shift order."""
    periods = sorted(stacks)
    cols, per, shift, scale = [], [], [], []
    for p in periods:
        st = np.asarray(stacks[p])
        n = st.shape[0]
        cols.append(st.reshape(n, -1)[:, pix].astype(np.float64).T)
        per += [p] * n
        shift += list(TWO_PI * np.arange(n) / n)
        scale += [(periods[0] / p) ** 2] * n
    return np.concatenate(cols, axis=1), np.asarray(per, float), np.asarray(shift), np.asarray(scale)


def _sample_chi2(stacks: dict, pixels: np.ndarray, saturation_level: float | None):
    """``chi2(gamma, kappa, start)``: the residual sum of squares (GL^2, NaN as inf) of each of the
    ``pixels`` after the float32 Gauss-Newton from ``start`` with one ``kappa`` -- what
    :func:`fit_pixel_coordinates` (``single``, unit noise) gives as ``chi2``, without its tests and
    with the frames taken out of the stacks once (the searches of :func:`fit_attenuation` and
    :func:`fit_gamma` evaluate it tens of times)."""
    I, per, shift, scale = _frame_columns(stacks, np.asarray(pixels, np.int64))
    finite = np.isfinite(I)
    I = np.where(finite, I, 0.0)
    level = np.inf if saturation_level is None else float(saturation_level)
    w = (finite & (I < level)).astype(np.float64)

    def chi2(gamma, kappa, start):
        c = profile_harmonics(gamma)
        wt = c[:, None, None] * np.exp(-(np.arange(c.size) ** 2)[:, None, None] * float(kappa) * scale[None, None, :])
        big = np.flatnonzero(np.max(np.abs(wt), axis=(1, 2)) >= 3e-4 * abs(c[1]))  # as ``single``
        wt = wt[: max(int(big[-1]) + 1, 2)]
        _, _, _, pred, _, _ = _gauss_newton(I, w, np.asarray(start, np.float64), per, shift, wt, 2, single=True)
        r = np.sum((w * (I - pred)) ** 2, axis=1, dtype=np.float64)
        return np.nan_to_num(r, nan=np.inf)

    return chi2


def fit_attenuation(stacks: dict, pixels: np.ndarray, start_px: np.ndarray, *, gamma: float | None,
                    saturation_level: float | None, coordinate_range_px: float, max_kappa: float = 2.0) -> float:
    """One harmonic attenuation ``kappa`` of the finest period for the ``pixels`` (flat indices,
    a subsample of clean ones), by the least total chi2 of their fits from ``start_px``.

    The offset ``O`` and gain ``G`` shared by the periods make ``kappa`` observable at every pixel:
    the fringe profile's harmonics, attenuated by ``exp(-kappa h^2)``, change the frames' shape.
    ``B_fine / B_coarse`` cannot give it with N = 3 (the 2nd harmonic aliases onto the measured
    modulation by up to ``c2 / c1``, 29 % at gamma 2.2). A coarse grid (0, then doubling from
    0.005 to ``max_kappa``), then a parabola through the best point and its neighbours; the chi2
    of each pixel is capped at 50 / 5.35 x the median at ``kappa`` 0 (50 GL^2 at 1 GL of noise: the
    cap scales with the frames' noise and bit depth; a pixel at a step or a shadow does not steer
    it).
    """
    pix = np.asarray(pixels, np.int64)
    start = np.asarray(start_px, np.float64)
    cap = [None]
    chi2 = _sample_chi2(stacks, pix, saturation_level)

    def cost(k):
        c = chi2(gamma, k, start)
        if cap[0] is None:  # 50 (GL^2) at 1 GL of noise and 8 bits: in the frames' own scale
            fin = c[np.isfinite(c)]
            cap[0] = 50.0 * max(float(np.median(fin)) / 5.35, 1e-12) if fin.size else 50.0
        return float(np.mean(np.minimum(c, cap[0])))

    grid = [0.0]
    while grid[-1] < max_kappa:
        grid.append(0.005 if grid[-1] == 0 else 2 * grid[-1])
    costs = [cost(k) for k in grid]
    j = int(np.argmin(costs))
    # refine between the neighbours: 6 more points, then the parabola through the best three
    lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    fine = list(np.linspace(lo, hi, 8)[1:-1])
    ks = np.array(grid + fine)
    cs = np.array(costs + [cost(k) for k in fine])
    order = np.argsort(ks)
    ks, cs = ks[order], cs[order]
    j = int(np.argmin(cs))
    if 0 < j < ks.size - 1:
        x, y = ks[j - 1: j + 2], cs[j - 1: j + 2]
        a, b, _ = np.polyfit(x, y, 2)
        if a > 0:
            return float(np.clip(-b / (2 * a), x[0], x[2]))
    return float(ks[j])


@dataclass(frozen=True)
class GammaFit:
    """Result of :func:`fit_gamma`.

    Attributes
    ----------
    gamma : float or None, the projector gamma (None: linear, within 0.02 of 1; also None when
        not identifiable)
    value : float, the estimate itself (NaN when not identifiable)
    std : float, its standard error: the larger of the fit's (the curvature of the total chi2 with
        the attenuation profiled out) and the spread of the estimates of spatial blocks of the
        sample
    kappa : float, the finest period's harmonic attenuation fitted with it
    n_pixels : int, sample pixels whose fit was not capped (used)
    reason : str or None, why the gamma is not identifiable from these captures
    """

    gamma: float | None
    value: float
    std: float
    kappa: float
    n_pixels: int
    reason: str | None = None


def fit_gamma(stacks: dict, pixels: np.ndarray, start, *, saturation_level: float | None, coordinate_range_px: float,
              blocks: np.ndarray | None = None, grid=(0.8, 1.2, 1.6, 2.0, 2.4, 2.8, 3.2, 3.6),
              max_std: float = 0.05, rounds: int = 3) -> GammaFit:
    """The projector gamma of a capture from the joint fit of its frames (for N = 3, where the
    fringe's 2nd harmonic aliases onto the 1st and no period alone shows it).

    Every period's frames at a pixel share the offset ``O``, the gain ``G`` and the projector
    coordinate ``u`` (:func:`fit_pixel_coordinates`): with two or more periods a pixel gives more
    frames than unknowns (9 frames, 3 unknowns for three 3-step periods), and the fringe profile
    ``((1 + cos) / 2) ** gamma`` shows in how the periods' frames agree on one ``u``: the coarse
    periods (hardly blurred) fix the gamma, the finest one the attenuation ``kappa``. The gamma and
    ``kappa`` minimise the total chi2 of the ``pixels`` (flat indices of clean, well-modulated
    pixels away from edges; each pixel's squared residual capped at 8 x the sample's median so
    that a pixel at a step or with a wrong fringe order does not steer it): a grid over ``grid``,
    ``kappa`` by :func:`fit_attenuation`, then a quadratic in (gamma, kappa) through 3 x 3 points
    around the best, three rounds with the steps shrinking 4 x (0.2, 0.05, 0.0125 in gamma: wider
    steps bias the vertex by the chi2's asymmetry, +0.002 .. 0.005). ``start(gamma)`` returns the
    sample's temporally unwrapped coordinate decoded with that gamma (its fringe orders depend on
    it). ``blocks`` (labels of the sample's
    spatial blocks): the estimate per block, whose spread bounds the standard error from below
    (texture, blur and noise vary over the image). Not identifiable (``reason`` set): one period,
    fewer than 200 pixels, a minimum at the grid's edge, a chi2 not curved in the gamma, or a
    standard error above ``max_std``.
    """
    pix = np.asarray(pixels, np.int64)
    if len(stacks) < 2:
        return GammaFit(None, float("nan"), float("inf"), 0.0, 0,
                        "one fringe period: its frames fix the offset, modulation and phase of each pixel exactly, "
                        "nothing is left over to show the fringe's profile")
    if pix.size < 200:
        return GammaFit(None, float("nan"), float("inf"), 0.0, int(pix.size),
                        f"only {pix.size} clean, well-modulated pixels away from edges (200 needed)")
    kw = dict(saturation_level=saturation_level, coordinate_range_px=coordinate_range_px)
    chi2 = _sample_chi2(stacks, pix, saturation_level)  # per pixel, the residual sum of squares (GL^2)

    # 1. the grid, kappa fixed (it hardly changes the coarse periods' frames)
    k0 = 0.05
    starts = {g: np.nan_to_num(np.asarray(start(g), np.float64), nan=0.0) for g in grid}
    first = [chi2(g, k0, starts[g]) for g in grid]
    cap = 8.0 * float(min(np.median(c) for c in first))
    costs = [float(np.mean(np.minimum(c, cap))) for c in first]
    j = int(np.argmin(costs))
    if j in (0, len(grid) - 1):
        return GammaFit(None, float("nan"), float("inf"), k0, 0,
                        f"the frames fit best at the edge of the searched gamma range {grid[0]:g} .. {grid[-1]:g}")
    g, u0 = float(grid[j]), starts[grid[j]]
    hg = 0.5 * (grid[1] - grid[0])
    k = fit_attenuation(stacks, pix, u0, gamma=g, **kw)
    # 2. a quadratic in (gamma, kappa) through 3 x 3 points around the best, three rounds (step / 4 each)
    for rnd in range(rounds):
        u0 = np.nan_to_num(np.asarray(start(g), np.float64), nan=0.0)
        hk = max(0.3 * k, 0.01) * 0.25 ** rnd
        pts, per_px = [], []
        for dg in (-hg, 0.0, hg):
            for dk in (-hk, 0.0, hk):
                pts.append((dg, dk))
                per_px.append(np.minimum(chi2(g + dg, max(k + dk, 0.0), u0), cap))
        pts = np.asarray(pts)
        per_px = np.asarray(per_px)  # (9, P)
        X = np.column_stack([np.ones(9), pts[:, 0], pts[:, 1], pts[:, 0] ** 2, pts[:, 0] * pts[:, 1], pts[:, 1] ** 2])

        def vertex(y):
            c = np.linalg.lstsq(X, y, rcond=None)[0]
            Hs = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
            if not (Hs[0, 0] > 0 and np.linalg.det(Hs) > 0):
                return None, Hs
            return np.linalg.solve(Hs, -c[1:3]), Hs

        used = per_px[4] < cap
        v, Hs = vertex(per_px.mean(axis=1))
        if v is None:
            return GammaFit(None, float("nan"), float("inf"), k, int(used.sum()),
                            "the frames' chi2 is not curved in the gamma (the fringe's harmonics do not show)")
        v = np.clip(v, [-2 * hg, -2 * hk], [2 * hg, 2 * hk])
        g, k = g + float(v[0]), max(k + float(v[1]), 0.0)
        hg *= 0.25
    # the standard error: S = n * mean chi2 (noise 1 GL), sigma^2 = the residual variance per frame,
    # cov = 2 sigma^2 H_S^-1 with H_S = n H_mean
    n = int(used.sum())
    dof = max(sum(np.asarray(st).shape[0] for st in stacks.values()) - 3, 1)
    s2 = float(np.mean(per_px[4][used])) / dof
    std_fit = float(np.sqrt(max(2.0 * s2 * np.linalg.inv(Hs)[0, 0] / max(n, 1), 0.0)))
    std_blk = 0.0
    if blocks is not None:
        vals = []
        for b in np.unique(blocks):
            m = blocks == b
            if m.sum() >= 100:
                vb, _ = vertex(per_px[:, m].mean(axis=1))
                if vb is not None:
                    vals.append(g - float(v[0]) + float(vb[0]))  # (relative to the last round's centre)
        if len(vals) >= 3:
            std_blk = float(np.std(vals, ddof=1) / np.sqrt(len(vals)))
    std = max(std_fit, std_blk)
    if not np.isfinite(std) or std > max_std:
        return GammaFit(None, g, std, k, n, f"the gamma is not determined by these captures (estimate {g:.3f} +- "
                                             f"{std:.3f}, more than {max_std:g})")
    return GammaFit(linear_or_rounded(g, 4), g, std, k, n)


def _solve3(a, b):
    """Solve the symmetric (P, 3, 3) systems ``a x = b`` (b (P, 3)) by the adjugate (closed form;
    ``np.linalg.solve`` costs ~10 x more on many tiny systems); NaN where singular."""
    a00, a01, a02, a11, a12, a22 = a[:, 0, 0] + 1e-9, a[:, 0, 1], a[:, 0, 2], a[:, 1, 1] + 1e-9, a[:, 1, 2], a[:, 2, 2] + 1e-9
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 1.0 / det
        b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
        return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * r, (c01 * b0 + c11 * b1 + c12 * b2) * r,
                         (c02 * b0 + c12 * b1 + c22 * b2) * r], axis=1)


def _sigma_u(jtj, sig):
    """``sig sqrt((jtj^-1)_uu)`` (the coordinate is the third unknown); inf where singular."""
    a00, a01, a02 = jtj[:, 0, 0], jtj[:, 0, 1], jtj[:, 0, 2]
    a11, a12, a22 = jtj[:, 1, 1], jtj[:, 1, 2], jtj[:, 2, 2]
    c22 = a00 * a11 - a01 * a01
    det = a00 * (a11 * a22 - a12 * a12) + a01 * (a02 * a12 - a01 * a22) + a02 * (a01 * a12 - a02 * a11)
    with np.errstate(divide="ignore", invalid="ignore"):
        good = np.isfinite(det) & (np.abs(det) > 1e-9)
        cov_uu = np.where(good, c22 / np.where(good, det, 1.0), np.inf)
    return sig * np.sqrt(np.maximum(cov_uu, 0.0))


def _finish(O, G, u, chi2, jtj, separation, extent, sig, clean, n_fine, kap, c, coordinate_range_px,
            min_separation) -> PixelFit:
    from scipy.special import chdtri  # the chi2 quantile (scipy.stats costs ~1 s to import)

    sigma = np.maximum(_sigma_u(jtj, sig), extent / 3.0)
    dof = clean.sum(axis=1) - 3
    dofs, inv = np.unique(np.maximum(dof, 1), return_inverse=True)  # a few distinct values
    limit = np.where(dof > 0, chdtri(dofs, 1e-4)[inv.reshape(-1)], 20.0)
    ok = (np.isfinite(sigma) & (G > 0) & (chi2 <= limit) & (separation > min_separation)
          & (n_fine >= 1) & (u >= -0.5) & (u <= coordinate_range_px - 0.5))
    mod = G * c[1] * np.exp(-kap)
    return PixelFit(coordinate_px=u, sigma_px=sigma, offset=O, gain=G, modulation=mod, chi2=chi2,
                    separation=separation, n_fine=n_fine, ok=ok)
