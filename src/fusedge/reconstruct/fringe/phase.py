"""N-step phase shifting, gamma compensation and temporal (multi-frequency) phase unwrapping.

Frame ``k`` of an ``N``-step set shows ``I_k = A + B cos(phi - 2 pi k / N)``. The least-squares
(synchronous-detection) estimate is

    S = sum_k I_k sin(2 pi k / N),  C = sum_k I_k cos(2 pi k / N),
    phi = atan2(S, C),  B = (2 / N) sqrt(S^2 + C^2),  A = mean_k I_k,

which is exact for N >= 3 equally spaced shifts. Everything here is vectorised numpy on
(N, H, W) stacks; float32 is used for the bulk arithmetic (phase resolution ~1e-7 rad, far below
any camera noise) and float64 where phases are scaled by large periods.

Projector gamma: the projector displays ``v = (1 + cos(theta)) / 2`` and emits ``v ** gamma``.
Because the offset ``A`` and the scale ``B`` cancel in ``atan2``, the phase the N-step formula
returns is a fixed function ``g(phi)`` of the true phase that depends only on ``gamma`` and
``N``; :func:`gamma_phase_lut` tabulates it and :func:`compensate_gamma` inverts it by
interpolation (the look-up-table method of Zhang & Huang, Appl. Opt. 46(1), 2007).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fusedge.errors import InputError

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class WrappedPhase:
    """Result of N-step phase shifting.

    Attributes
    ----------
    phase : ndarray (H, W) float32
        Wrapped phase in (-pi, pi], rad.
    modulation : ndarray (H, W) float32
        Fringe amplitude ``B`` in the frames' grey levels.
    mean : ndarray (H, W) float32
        Mean intensity ``A`` (the texture image), grey levels.
    saturated : ndarray (H, W) bool
        Too many frames reached the saturation level here: fewer than 3 usable frames remain.
    recovered : ndarray (H, W) bool or None
        Some frames saturated but >= 3 did not: the phase is the least-squares fit to those.
    noise_gain : ndarray (H, W) float32 or None
        ``d phase / d measured``: the factor by which the gamma compensation scales the phase
        noise of each pixel (the slope of the inverse phase response; 1 +- 0.04 for N = 4 at
        gamma 2.2, 0.45 .. 3 for N = 3 or a 3-of-4-frame fit); None without compensation or
        when the modulation is not computed.
    """

    phase: np.ndarray
    modulation: np.ndarray
    mean: np.ndarray
    saturated: np.ndarray
    recovered: np.ndarray | None = None
    noise_gain: np.ndarray | None = None


def _stack(frames) -> np.ndarray:
    st = np.asarray(frames)
    if st.ndim != 3:
        raise InputError(f"phase shifting needs an (N, H, W) stack of frames, got shape {st.shape}")
    if st.shape[0] < 3:
        raise InputError(f"phase shifting needs N >= 3 frames, got {st.shape[0]}")
    return st


def wrapped_phase(frames, *, saturation_level: float | None = None, gamma: float | None = None,
                  modulation: bool = True, gamma_all_frames: bool = True) -> WrappedPhase:
    """N-step phase shifting of ``frames`` (N, H, W) with shifts ``2 pi k / N``, k = 0..N-1.

    Parameters
    ----------
    frames : array (N, H, W)
        The N phase-shifted frames in shift order (any numeric dtype).
    saturation_level : float, optional
        Frame values >= this are saturated (e.g. 255 for 8-bit). A pixel with saturated frames but
        at least 3 unsaturated ones gets the least-squares phase of those (``recovered``; the fit
        ``I = a + c cos d_k + s sin d_k`` over the kept shifts, gamma-compensated for that subset);
        with fewer it is flagged ``saturated``.
    gamma : float, optional
        Projector gamma; when given the phase is compensated with :func:`compensate_gamma`.
    modulation : bool
        Compute the modulation (False: ``modulation`` is None; saves time for coarse periods).
    gamma_all_frames : bool
        False: ``gamma`` compensates only the phases fitted to a subset of the frames (partly
        saturated pixels, where its error is large: 0.29 rad at gamma 2.2 from 3 of 4 frames),
        not the N-frame phase (0.01 rad with N = 4; a coarse period that only fixes fringe orders
        does not need it).
    """
    st = _stack(frames)
    n = st.shape[0]
    delta = TWO_PI * np.arange(n) / n
    shape = st.shape[1:]
    integer = np.issubdtype(st.dtype, np.integer) and st.dtype.itemsize <= 2
    if n == 4 and integer:
        # weights are 0 and +-1: exact integer arithmetic, S = I1 - I3, C = I0 - I2
        i16 = np.int32 if st.dtype.itemsize == 2 else np.int16
        s = np.subtract(st[1], st[3], dtype=i16).astype(np.float32)
        c = np.subtract(st[0], st[2], dtype=i16).astype(np.float32)
        total = (np.add(st[0], st[1], dtype=np.int32) + st[2] + st[3]).astype(np.float32)
    else:
        s = np.zeros(shape, np.float32)
        c = np.zeros(shape, np.float32)
        total = np.zeros(shape, np.float32)
        for k in range(n):  # loop over N (3..12), vectorised over pixels; avoids an (N, H, W) float copy
            fk = st[k].astype(np.float32, copy=False)
            ws, wc = np.sin(delta[k]), np.cos(delta[k])
            if abs(ws) > 1e-12:
                s += np.float32(ws) * fk
            if abs(wc) > 1e-12:
                c += np.float32(wc) * fk
            total += fk
    phase, mag = phase_and_magnitude(s, c)
    mod = np.multiply(mag, np.float32(2.0 / n), out=mag) if modulation else None
    gain = None
    if gamma is not None and gamma != 1.0 and gamma_all_frames:
        if modulation:
            phase, gain = compensate_gamma(phase, gamma=gamma, steps=n, with_gain=True)
        else:
            phase = compensate_gamma(phase, gamma=gamma, steps=n)
    saturated = np.zeros(shape, bool)
    recovered = np.zeros(shape, bool)
    if saturation_level is not None and st.max() >= saturation_level:
        phase = phase.astype(np.float32, copy=True)
        if modulation and gain is None and gamma is not None and gamma != 1.0:
            gain = np.ones(shape, np.float32)  # the recovered pixels' own gain goes in
        _recover_saturated(st, saturation_level, gamma, phase, mod, saturated, recovered, gain)
    return WrappedPhase(phase=phase.astype(np.float32, copy=False), modulation=mod,
                        mean=total * np.float32(1.0 / n), saturated=saturated, recovered=recovered,
                        noise_gain=gain)


def phase_and_magnitude(s: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(atan2(s, c), hypot(s, c))`` of float32 arrays, float32, the phase in (-pi, pi].

    OpenCV's ``cartToPolar`` gives both in one pass (about 50 x faster than ``np.arctan2``), its
    angle to ~2e-4 rad; one Newton step on the tangent, ``a += (s cos a - c sin a) / r``, brings
    that to float32 round-off (< 5e-7 rad, tested against the float64 ``np.arctan2``).
    """
    import cv2

    shape = np.shape(s)
    s = np.ascontiguousarray(s, np.float32).reshape(-1)  # OpenCV sees a column of any length
    c = np.ascontiguousarray(c, np.float32).reshape(-1)
    mag, a = (x.reshape(-1) for x in cv2.cartToPolar(c, s))  # angle in [0, 2 pi)
    ca, sa = cv2.polarToCart(None, a)  # cos a, sin a (to ~1e-7)
    num = s * ca.reshape(-1)
    num -= c * sa.reshape(-1)
    num /= cv2.max(mag, 1e-30)  # sin(true - a); 0 where s = c = 0 (atan2(0, 0) = 0)
    a += num
    # (-pi, pi]: arithmetic on the comparison, not np.where (its branches are slow on noisy phase)
    a -= (a > np.float32(np.pi)) * np.float32(TWO_PI)
    # OpenCV's angle is coarse where |s|, |c| are near its epsilon (~1e-7): one step does not
    # suffice there; those few pixels get NumPy's arctan2
    far = np.flatnonzero(np.abs(num) > np.float32(1e-3))
    if far.size:
        a[far] = np.arctan2(s[far], c[far])
    return a.reshape(shape), mag.reshape(shape)


@lru_cache(maxsize=256)
def _ls_pinv(steps: int, keep: tuple) -> np.ndarray:
    """(3, m) pseudo-inverse of the design ``[1, cos d_k, sin d_k]`` over the kept shifts."""
    d = TWO_PI * np.asarray(keep, float) / steps
    return np.linalg.pinv(np.column_stack([np.ones(len(keep)), np.cos(d), np.sin(d)]))


def _recover_saturated(st, level, gamma, phase, mod, saturated, recovered, gain=None) -> None:
    """In place: least-squares phase from the unsaturated frames of partly saturated pixels (and
    their noise gain into ``gain`` when given)."""
    n = st.shape[0]
    frames = st.reshape(n, -1)
    # the pixels with a saturated frame (one pass: the frames' maximum), then their saturation
    # pattern (bit k: frame k saturated) on those pixels only
    nz = np.flatnonzero(np.max(frames, axis=0) >= level)
    hit = frames[:, nz] >= level
    flat_codes = (hit.astype(np.uint64) << np.arange(n, dtype=np.uint64)[:, None]).sum(axis=0)
    srt = np.argsort(flat_codes, kind="stable")
    order = nz[srt]
    codes = flat_codes[srt]
    starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
    ends = np.r_[starts[1:], len(order)]
    ph, md, sa, rc = phase.reshape(-1), None if mod is None else mod.reshape(-1), saturated.reshape(-1), recovered.reshape(-1)
    for a, b in zip(starts, ends):
        c = int(codes[a])
        pix = order[a:b]
        keep = tuple(k for k in range(n) if not (c >> k) & 1)
        if len(keep) < 3:
            sa[pix] = True
            continue
        coef = _ls_pinv(n, keep) @ frames[:, pix][list(keep)].astype(np.float64)  # these pixels only
        p = np.arctan2(coef[2], coef[1])
        if gamma is not None and gamma != 1.0:
            if gain is not None:
                p, gain.reshape(-1)[pix] = compensate_gamma(p, gamma=gamma, steps=n, keep=keep, with_gain=True)
            else:
                p = compensate_gamma(p, gamma=gamma, steps=n, keep=keep)
        ph[pix] = p
        if md is not None:
            md[pix] = np.hypot(coef[1], coef[2])
        rc[pix] = True


@lru_cache(maxsize=64)
def gamma_phase_lut(gamma: float, steps: int, n: int = 4096, keep: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tabulate the N-step phase estimate ``g(phi)`` of a gamma-distorted fringe.

    ``keep``: the shift indices used (least-squares estimate over a subset, for partly saturated
    pixels); default all. Returns ``(measured, true)``: (n + 1,) float64 arrays, ``measured``
    increasing from ``g(-pi)`` to ``g(-pi) + 2 pi`` (unwrapped), ``true`` from -pi to pi.
    """
    if not (gamma > 0 and np.isfinite(gamma)):
        raise InputError(f"gamma must be a positive number, got {gamma!r}")
    true = np.linspace(-np.pi, np.pi, n + 1)
    keep = tuple(range(steps)) if keep is None else tuple(keep)
    delta = TWO_PI * np.asarray(keep, float) / steps
    v = ((1.0 + np.cos(true[:, None] - delta[None, :])) / 2.0) ** gamma
    coef = v @ _ls_pinv(steps, keep).T
    meas = np.arctan2(coef[:, 2], coef[:, 1])
    meas = true + np.angle(np.exp(1j * (meas - true)))  # continuous around the true phase
    if np.any(np.diff(meas) <= 0):
        raise InputError(f"gamma {gamma} with {steps} steps gives a non-invertible phase response")
    return meas, true


_LUT_BITS = 14


@lru_cache(maxsize=64)
def _inverse_lut(gamma: float, steps: int, keep: tuple | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """``g^{-1} - id`` at the 2^14 uniform nodes of the measured phase, and its per-cell slope."""
    n = 1 << _LUT_BITS
    meas, true = gamma_phase_lut(gamma, steps, keep=keep)
    grid = meas[0] + TWO_PI * np.arange(n + 1) / n
    corr = np.interp(grid, meas, true) - grid  # true - measured, periodic, |.| < ~0.4 rad
    corr[-1] = corr[0]
    return float(meas[0]), corr[:-1].astype(np.float32), np.diff(corr).astype(np.float32)


def gamma_phase_error(gamma: float, steps: int) -> float:
    """Largest phase error (rad) that an uncompensated projector gamma causes with N steps."""
    if gamma is None or gamma == 1.0:
        return 0.0
    meas, true = gamma_phase_lut(float(gamma), int(steps))
    return float(np.max(np.abs(meas - true)))


def compensate_gamma(phase, *, gamma: float, steps: int, keep: tuple | None = None, with_gain: bool = False):
    """Undo the phase error of a projector gamma: ``true = g^{-1}(measured)`` (same shape, float32).

    ``g^{-1}`` is tabulated once per (gamma, N) on 2^14 uniform cells of the measured phase and
    interpolated linearly (node value + slope): error < 1e-6 rad even for N = 3 (tested against
    the exact inverse), float32 and two table look-ups per pixel. ``with_gain``: also returns the
    slope ``d g^{-1} / d measured`` per pixel (float32): the factor by which the compensation
    scales the phase noise.
    """
    start, corr, slope = _inverse_lut(float(gamma), int(steps), None if keep is None else tuple(keep))
    n = corr.size
    p = np.asarray(phase, dtype=np.float32)
    x = (p - np.float32(start)) * np.float32(n / TWO_PI)
    fl = np.floor(x)
    frac = x - fl
    idx = fl.astype(np.int32)
    np.bitwise_and(idx, n - 1, out=idx)  # periodic: n is a power of two
    out = p + corr[idx]
    out += frac * slope[idx]
    out -= (out > np.float32(np.pi)) * np.float32(TWO_PI)
    out += (out <= np.float32(-np.pi)) * np.float32(TWO_PI)
    if with_gain:
        gain = slope[idx]
        gain *= np.float32(n / TWO_PI)
        gain += np.float32(1.0)
        return out, gain
    return out


def wrap(phase) -> np.ndarray:
    """Wrap to (-pi, pi]."""
    p = np.asarray(phase)
    return p - TWO_PI * np.round(p / TWO_PI)


@dataclass(frozen=True)
class UnwrapResult:
    """Temporal unwrapping result.

    Attributes
    ----------
    coordinate_px : ndarray (H, W) float32
        Absolute projector coordinate ``u_p`` (px, pixel centres at integers) from the finest period.
    order_residual : ndarray (H, W) float32
        Worst ``|k_float - round(k_float)|`` over the hierarchy levels (fringe orders): the phase
        consistency measure; ~0 for clean data, > ~0.3 means the order is doubtful.
    method : str
        ``"hierarchical"`` or ``"heterodyne"``.
    chain_periods_px : tuple of float
        The periods used, coarse to fine (beat periods for heterodyne).
    """

    coordinate_px: np.ndarray
    order_residual: np.ndarray
    method: str
    chain_periods_px: tuple


def beat_period(p1: float, p2: float) -> float:
    """Period of the heterodyne beat of periods ``p1`` and ``p2`` (px): ``p1 p2 / |p1 - p2|``."""
    if p1 == p2:
        raise InputError(f"heterodyne needs distinct periods, got {p1} twice")
    return p1 * p2 / abs(p1 - p2)


def temporal_unwrap(phases: dict, *, coordinate_range_px: float, method: str = "auto") -> UnwrapResult:
    """Absolute projector coordinate from wrapped phases at several periods.

    Parameters
    ----------
    phases : dict {period_px: ndarray (H, W)}
        Wrapped phase (rad) of each period, ``phi = 2 pi u_p / period``.
    coordinate_range_px : float
        Projector extent along the coded axis (its resolution, px): ``u_p`` lies in
        [-0.5, range - 0.5].
    method : {"auto", "hierarchical", "heterodyne"}
        ``hierarchical``: the largest period must be >= the range (it is absolute), each finer
        period is unwrapped with the next coarser one. ``heterodyne``: beats of adjacent periods
        (sorted) are formed recursively until one beat covers the range, then unwrapped down the
        chain beat -> ... -> finest period. ``auto`` picks hierarchical when possible.
    """
    if len(phases) < 1:
        raise InputError("temporal unwrapping needs at least one period")
    periods = sorted(float(p) for p in phases)
    # float32 throughout: a coordinate of ~1000 px keeps a resolution of ~1e-4 px
    arr = {float(p): np.asarray(v, dtype=np.float32) for p, v in phases.items()}
    if method == "auto":
        method = "hierarchical" if periods[-1] >= coordinate_range_px else "heterodyne"
    if method == "hierarchical":
        if periods[-1] < coordinate_range_px:
            raise InputError(
                f"hierarchical unwrapping needs a period >= the projector range {coordinate_range_px:g} px; "
                f"the largest is {periods[-1]:g} px: add frames of such a period"
                + (" or unwrap by heterodyne" if len(periods) > 1 else ""))
        chain = [(p, arr[p]) for p in reversed(periods)]
    elif method == "heterodyne":
        if len(periods) < 2:
            raise InputError(f"heterodyne unwrapping needs at least two periods, the capture has one "
                             f"({periods[0]:g} px)")
        levels = [[(p, arr[p]) for p in periods]]
        while levels[-1][-1][0] < coordinate_range_px and len(levels[-1]) > 1:
            prev = levels[-1]
            nxt = []
            for (pa, fa), (pb, fb) in zip(prev[:-1], prev[1:]):
                # beat of the finer (pa) minus the coarser (pb): frequency 1/pa - 1/pb > 0
                nxt.append((beat_period(pa, pb), wrap(fa - fb)))
            nxt.sort(key=lambda e: e[0])
            levels.append(nxt)
        top = max(levels[-1], key=lambda e: e[0])
        if top[0] < coordinate_range_px:
            raise InputError(
                f"the periods {', '.join(f'{p:g}' for p in periods)} px give a largest beat of {top[0]:g} px, "
                f"less than the projector range {coordinate_range_px:g} px: the phase is ambiguous")
        # chain: top beat, then the finest element of each lower level
        chain = [top] + [lvl[0] for lvl in reversed(levels[:-1])]
    else:
        raise InputError(f"unknown unwrapping method {method!r} (auto, hierarchical, heterodyne)")

    f32 = np.float32
    p0, f0 = chain[0]
    margin = f32((p0 - coordinate_range_px) / 2.0 + 0.5)
    # absolute coordinate, coarsest period: x mod p0 for x in (-p0, p0) (np.mod's result, without its
    # per-element floor division)
    u = f0 * f32(p0 / TWO_PI) + margin
    u += (u < 0) * f32(p0)
    u -= margin
    resid = np.zeros_like(u)
    for p, f in chain[1:]:
        frac = f * f32(p / TWO_PI)  # coordinate modulo p, in (-p/2, p/2]
        kf = (u - frac) * f32(1.0 / p)
        k = np.round(kf)
        np.maximum(resid, np.abs(kf - k), out=resid)
        u = frac + k * f32(p)
    return UnwrapResult(coordinate_px=u, order_residual=resid, method=method,
                        chain_periods_px=tuple(float(c[0]) for c in chain))


def quality_mask(modulation, *, order_residual=None, saturated=None, min_modulation: float = 5.0,
                 max_order_residual: float = 0.25, coordinate_px=None,
                 coordinate_range_px: float | None = None) -> np.ndarray:
    """(H, W) bool mask of trustworthy pixels.

    A pixel is kept when its modulation is >= ``min_modulation`` (grey levels; shadows and dark
    surfaces fail), no frame saturated, the temporal unwrapping was consistent
    (``order_residual <= max_order_residual`` fringe orders) and the coordinate lies inside the
    projector.
    """
    m = np.asarray(modulation) >= min_modulation
    if saturated is not None:
        m &= ~np.asarray(saturated, bool)
    if order_residual is not None:
        m &= np.asarray(order_residual) <= max_order_residual
    if coordinate_px is not None and coordinate_range_px is not None:
        c = np.asarray(coordinate_px)
        m &= (c >= -0.5) & (c <= coordinate_range_px - 0.5)
    return m


def phase_curvature(phase) -> np.ndarray:
    """(H, W) float32: the larger of the wrapped second differences of ``phase`` along x and y (rad).

    This is the reliability measure of quality-guided unwrapping (Herraez et al., Appl. Opt. 41(35),
    2002; inverse reliability): ~noise on a smooth phase, ~pi where the phase breaks (a depth step,
    a shadow's noise, a mixed pixel). Border pixels take the value of their inner neighbour.
    """
    p = np.asarray(phase, dtype=np.float32)
    out = np.zeros(p.shape, np.float32)
    for axis in (0, 1):
        d = wrap(np.diff(p, axis=axis))
        d2 = np.abs(wrap(np.diff(d, axis=axis)))
        if axis == 0:
            np.maximum(out[1:-1], d2, out=out[1:-1])
        else:
            np.maximum(out[:, 1:-1], d2, out=out[:, 1:-1])
    out[0], out[-1] = out[1], out[-2]
    out[:, 0], out[:, -1] = out[:, 1], out[:, -2]
    return out


@dataclass(frozen=True)
class SpatialUnwrap:
    """Result of :func:`spatial_unwrap`.

    Attributes
    ----------
    phase : ndarray (H, W) float32
        Unwrapped phase (rad), NaN outside the regions; each region has its own unknown offset of
        a multiple of 2 pi (a spatial unwrapper cannot know the fringe order across a break).
    labels : ndarray (H, W) int32
        Region of each pixel (1..n, 0 = not unwrapped), largest region first.
    jumps : int
        Pixels whose unwrapped second difference along x or y exceeds pi inside a region (an
        unwrapping error leaves a 2 pi step: it shows here); 0 on a smooth unwrap.
    """

    phase: np.ndarray
    labels: np.ndarray
    jumps: int


def unwrap_jumps(unwrapped, labels) -> int:
    """Pixels with |second difference| > pi along x or y between three pixels of one region."""
    u = np.asarray(unwrapped, dtype=np.float64)
    lab = np.asarray(labels)
    n = 0
    for axis in (0, 1):
        d2 = np.nan_to_num(np.abs(np.diff(u, 2, axis=axis)))
        a, b, c = (np.take(lab, range(k, lab.shape[axis] - 2 + k), axis=axis) for k in range(3))
        same = (a > 0) & (a == b) & (b == c)
        n += int(np.sum(same & (d2 > np.pi)))
    return n


def spatial_unwrap(phase, mask, *, min_region_px: int = 64) -> SpatialUnwrap:
    """Quality-guided spatial unwrapping of one wrapped phase map over ``mask``.

    Uses ``skimage.restoration.unwrap_phase`` (Herraez et al. 2002: edges between pixels are
    unwrapped in order of reliability, the inverse of the sum of the two pixels' second
    differences), separately on every 4-connected region of ``mask`` with at least
    ``min_region_px`` pixels (smaller islands are left out). Pixels whose phase breaks should be
    removed from ``mask`` beforehand (see :func:`phase_curvature`).
    """
    import cv2
    from skimage.restoration import unwrap_phase

    p = np.asarray(phase, dtype=np.float64)
    m = np.asarray(mask, bool)
    n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=4)
    sizes = np.bincount(lab.ravel(), minlength=n)
    sizes[0] = 0
    order = [i for i in np.argsort(-sizes) if sizes[i] >= min_region_px]
    labels = np.zeros(p.shape, np.int32)
    out = np.full(p.shape, np.nan, np.float32)
    for new, old in enumerate(order, start=1):
        region = lab == old
        rows, cols = np.nonzero(region)
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        sub = region[r0:r1, c0:c1]
        u = unwrap_phase(np.ma.masked_array(p[r0:r1, c0:c1], ~sub))
        u = np.ma.filled(u, np.nan)
        # the unwrapper's offset is arbitrary: put the region's median phase into (-pi, pi]
        u -= TWO_PI * np.round(np.median(u[sub]) / TWO_PI)
        out[r0:r1, c0:c1][sub] = u[sub]
        labels[r0:r1, c0:c1][sub] = new
    return SpatialUnwrap(phase=out, labels=labels, jumps=unwrap_jumps(out, labels))


@dataclass(frozen=True)
class FringeHarmonics:
    """What the N frames of one period say beyond the phase: see :func:`fringe_harmonics`.

    Attributes
    ----------
    second_harmonic_ratio : float or None
        ``b2 / b1`` of the fringe profile the camera saw (a projector gamma gives
        ``(gamma - 1) / (gamma + 2)``); None with N = 3 (the 2nd harmonic aliases onto the fringe).
    noise_gl : ndarray (H, W) float32 or None
        Camera noise per frame (grey levels) from the residual of the N-step fit, averaged over a
        window of good pixels; None when N leaves no residual (N = 3, 5), or not asked for.
    block_ratios : tuple of float
        ``second_harmonic_ratio`` of each labelled block (``labels``, label order; NaN where a
        block has fewer than 16 pixels).
    shot_gain : float
        N = 4 with the noise map: the shot-noise gain ``b_s`` of the frames' variance ``a + b_s I``
        fitted from the residuals (0 where not significant, and for other N).
    """

    second_harmonic_ratio: float | None
    noise_gl: np.ndarray | None
    block_ratios: tuple = ()
    shot_gain: float = 0.0


# a gamma estimate within this of 1 is taken as a linear projector (decoded without compensation)
LINEAR_GAMMA_WITHIN = 0.02


def linear_or_rounded(gamma: float, digits: int) -> float | None:
    """An estimated gamma as decoded: None (linear) within :data:`LINEAR_GAMMA_WITHIN` of 1, else
    rounded to ``digits``."""
    return None if abs(gamma - 1.0) < LINEAR_GAMMA_WITHIN else round(gamma, digits)


def gamma_from_harmonic_ratio(ratio: float) -> float:
    """Projector gamma whose fringe ``((1 + cos) / 2) ** gamma`` has ``b2 / b1 = ratio``."""
    if not -0.5 < ratio < 1.0:
        raise InputError(f"a second-harmonic ratio of {ratio:.3f} belongs to no projector gamma")
    return (1.0 + 2.0 * ratio) / (1.0 - ratio)


def fringe_harmonics(frames, phase, modulation, mask, *, window_px: int = 9, step: int = 1, noise: bool = True,
                     labels: np.ndarray | None = None, harmonic_window_px: int = 0,
                     gain: np.ndarray | None = None, legacy: bool = False) -> FringeHarmonics:
    """Second harmonic and camera noise of an N-step set (shifts ``2 pi k / N``).

    For N = 4 the residual of the fit is the Nyquist bin ``R = (1/4) sum (-1)^k I_k``, which holds
    the fringe's 2nd harmonic ``b2 cos 2 phi`` plus noise of variance ``sigma^2 / 4``: ``b2 / b1`` is
    fitted over ``mask`` by least squares and removed, and ``sigma^2 = 4 R^2`` is averaged over a
    ``window_px`` box of mask pixels. For N >= 6 the bins 0, 1, 2 are removed per pixel and the
    residual has N - 5 degrees of freedom per pixel; bin 2 gives ``b2 / b1`` (N >= 5).
    ``step`` > 1 works on every step-th pixel of every step-th row (the window then spans
    ``window_px`` of those) and resizes the noise map back (the noise varies slowly).
    ``noise`` False: the ratio alone (no noise map). ``labels`` (H, W) int, 0 .. L-1 (N >= 4, with
    ``step`` 1): the ratio of each block too, fitted with the same regressors. ``gain`` (H, W): the
    gamma compensation's ``d phase / d measured`` of ``phase``
    (:attr:`WrappedPhase.noise_gain`; None: 1), which scales the neighbours' phase noise (N = 4).
    ``legacy``: the noise model before session 14 (N = 4: the shot gain fitted under one cut at 20 x
    the median residual, no ``gain``, no 3rd-order shot terms), which reads a shot noise 5-25 % low:
    kept for the weights of the pixel fits and their selection, so that their depths do not move.
    """
    import cv2

    if step > 1:
        full = np.asarray(phase).shape
        sl = (slice(None, None, step), slice(None, None, step))
        sub = fringe_harmonics(np.asarray(frames)[(slice(None),) + sl], np.asarray(phase)[sl],
                               np.asarray(modulation)[sl], np.asarray(mask)[sl], window_px=window_px,
                               noise=noise, harmonic_window_px=harmonic_window_px,
                               gain=None if gain is None else np.asarray(gain)[sl], legacy=legacy)
        noise = sub.noise_gl
        if noise is not None:
            noise = cv2.resize(noise, (full[1], full[0]), interpolation=cv2.INTER_LINEAR)
        return FringeHarmonics(sub.second_harmonic_ratio, noise, shot_gain=sub.shot_gain)
    st = _stack(frames)
    n = st.shape[0]
    ph = np.asarray(phase, np.float32)
    b = np.asarray(modulation, np.float32)
    m = np.asarray(mask, bool) & np.isfinite(ph) & (b > 0)
    if m.sum() < 16:
        return FringeHarmonics(None, None)
    ratio, energy, dof, blocks, b_s = None, None, 0, (), 0.0
    if n == 4:
        f = st.astype(np.float32)
        r = 0.25 * (f[0] - f[1] + f[2] - f[3])
        # the 3rd harmonic aliases onto the fringe and modulates the measured B by ~cos 4 phi: the
        # second regressor takes it out (R = ratio b1 cos 2 phi with b1 ~ B (1 - rho3 cos 4 phi))
        # the regressors' phase from two opposite neighbours, not the pixel's own: under shot noise
        # (variance a + b_s I_k) the pixel's own phase error correlates with its R (cov = b_s sin 2 phi
        # / 4) and the fit took ~half the noise with it. The own B keeps the albedo of a fibre; its
        # correlation, cov(R, B) = b_s B cos 2 phi / 4, lowers E[4 Rc^2] by 2 ratio b_s B cos^2 2 phi:
        # b_s is fitted with the read noise (variance a + b_s (A - 2 ratio B cos^2 2 phi) against the
        # residuals: the a + b I model of the noise) and that term added back
        a_own = 0.25 * (f[0] + f[1] + f[2] + f[3])
        ph_n = _neighbour_phase(ph, m)
        # a pair across a depth step, or with a mixed pixel, predicts the pixel badly: left out
        # beyond 8 x the median difference (about 6 sigma of the noise: the choice hardly depends
        # on the pixel's own noise)
        with np.errstate(invalid="ignore"):
            dev = np.abs(wrap(ph - ph_n))
            ok = m & np.isfinite(dev)
            if ok.sum() < 16:
                return FringeHarmonics(None, None)
            m = ok & (dev < 8.0 * np.median(dev[ok]) + 1e-6)
        c2 = np.cos(2.0 * ph_n)
        x = b * c2
        x2 = x * np.cos(4.0 * ph_n)
        X = np.column_stack([x[m], x2[m]]).astype(np.float64)
        coef, *_ = np.linalg.lstsq(X, r[m].astype(np.float64), rcond=None)
        ratio = float(coef[0])
        if labels is not None:
            lab, rm = np.asarray(labels)[m], r[m].astype(np.float64)
            blocks = tuple(float(np.linalg.lstsq(X[lab == b], rm[lab == b], rcond=None)[0][0])
                           if np.sum(lab == b) >= 16 else float("nan") for b in range(int(lab.max()) + 1))
        if not noise:
            return FringeHarmonics(ratio, None, blocks)
        # the neighbours' phase noise (half a pixel's variance) and the own B's noise enter through
        # the regressor: E[4 Rc^2] = sigma^2 (1 + 4 ratio^2 sin^2 2 phi + 2 ratio^2 cos^2 2 phi)
        # the harmonic removed with the coefficients of a local fit (a box of ``harmonic_window_px``
        # around each pixel), not the image's: a projector defocus that grows with the distance from
        # its focus plane (a pillbox's transfer at the 2nd harmonic changes sign between 2 and 3 px)
        # varies b2 / b1 over the image, and the global ratio's leftover b2 cos 2 phi read as noise
        # (1.7 x the measured depth noise on benchmarks/fringe_independent.py's 2 px + 0.3 px/mm)
        c0l, c1l = _local_coefficients(x, x2, r, m, coef, harmonic_window_px)
        ratio_l = c0l
        raw = (r - c0l * x - c1l * x2) ** 2 * np.float32(4.0)
        # the neighbours' phase noise passes the gamma compensation's slope ``gain`` (squared)
        g2 = np.float32(1.0) if gain is None or legacy else np.asarray(gain, np.float32) ** 2
        cc, ss = c2 * c2, np.sin(2.0 * ph_n) ** 2
        r2 = ratio_l ** 2
        # the B correlation's term per unit b_s, with the 3rd-order terms of shot noise in the own B's
        # variance (+ b_s ratio B cos^2 2 phi / 2) and the neighbours' phase variance (- b_s ratio B
        # cos^2 2 phi / (4 B^2), each times gain^2): frames of variance a + b_s I_k with I_k's 2nd
        # harmonic ratio B (without them b_s read 0.0276-0.0284 for 0.030 at gamma 2.2, with 0.0297-0.0305)
        if legacy:
            infl = 1.0 + r2 * (2.0 + 2.0 * ss)
            shot = np.float32(2.0) * ratio_l * b * c2 * c2
        else:
            infl = 1.0 + r2 * (2.0 * cc + 4.0 * ss * g2)
            shot = np.float32(2.0) * ratio_l * b * cc * (1.0 - r2 * cc + 2.0 * r2 * ss * g2)
        b_s = _shot_gain(raw[m], infl[m], a_own[m], shot[m], rounds=0 if legacy else 2)
        energy, dof = (raw + np.float32(b_s) * shot) / infl, 1
    elif n >= 5:
        k = np.arange(n)
        f = st.astype(np.float32)

        def dft(m):  # (re, im) of sum_k I_k exp(2 pi i m k / N), real arithmetic
            w = TWO_PI * m * k / n
            return (np.tensordot(np.cos(w).astype(np.float32), f, axes=1),
                    np.tensordot(np.sin(w).astype(np.float32), f, axes=1))

        c2r, c2i = dft(2)
        c2r *= np.float32(2.0 / n)
        c2i *= np.float32(2.0 / n)
        # the 2nd-harmonic bin projected on the fringe's own 2 phi: Re(c2 exp(-2 i phi))
        proj = c2r * np.cos(2.0 * ph) + c2i * np.sin(2.0 * ph)
        ratio = float(np.sum(proj[m] * b[m]) / np.sum(b[m] ** 2))
        if labels is not None:
            lab, pb, bb = np.asarray(labels)[m], (proj[m] * b[m]).astype(np.float64), (b[m] ** 2).astype(np.float64)
            num, den = np.bincount(lab, pb), np.bincount(lab, bb)
            cnt = np.bincount(lab)
            blocks = tuple(float(nu / de) if c >= 16 else float("nan") for nu, de, c in zip(num, den, cnt))
        if not noise:
            return FringeHarmonics(ratio, None, blocks)
        if n >= 6:
            # the fit's residual (bins 0, +-1, +-2 removed): by Parseval (1/N) times the energy of
            # the bins 3 .. N-3 (for N = 6 the Nyquist bin alone, sum (-1)^k I_k)
            energy = np.zeros(ph.shape, np.float32)
            for mm in range(3, n // 2 + 1):
                re, im = dft(mm)
                e = re * re + im * im
                energy += e * np.float32((1.0 if 2 * mm == n else 2.0) / n)
            dof = n - 5
            # the 3rd harmonic of a gamma fringe stays in the residual: remove its expected energy
            if -0.5 < ratio < 1.0:
                g = gamma_from_harmonic_ratio(ratio)
                rho3 = (g - 1.0) * (g - 2.0) / ((g + 2.0) * (g + 3.0))
                e3 = (b * np.float32(rho3)) ** 2
                # (per pixel this can go negative; only the window average below is clipped)
                energy -= e3 * (np.float32(n) * np.cos(3.0 * ph) ** 2 if n == 6 else np.float32(n / 2.0))
    noise = None
    if energy is not None:
        # a pixel with a residual beyond 25 sigma^2 per degree of freedom (a step, a mixed pixel;
        # noise alone: 6e-7 for one degree of freedom) does not set its neighbours' noise (the
        # median of chi2 with k degrees of freedom is about k - 2/3, 0.455 for k = 1)
        # (|energy|: with N = 6 the 3rd harmonic's expected energy is subtracted per pixel)
        # (on a large image the median of every 7th mask pixel: to < 1 %)
        idx = np.flatnonzero(m)
        med = np.median(np.abs(energy.ravel()[idx[:: 7 if idx.size > 70000 else 1]]))
        m = m & (energy < np.float32(25.0 * dof / max(dof - 2.0 / 3.0, 0.455) * med + 1e-12))
        w = m.astype(np.float32)
        num = cv2.boxFilter(np.where(m, energy, 0).astype(np.float32), -1, (window_px, window_px), normalize=False)
        den = cv2.boxFilter(w, -1, (window_px, window_px), normalize=False)
        with np.errstate(invalid="ignore", divide="ignore"):
            var = np.maximum(num / (den * dof), 0)
        # pixels with no good neighbour take the median noise of the image
        var = np.where(den >= 3, var, np.float32(np.median(var[den >= 3])) if np.any(den >= 3) else np.nan)
        noise = np.sqrt(var).astype(np.float32)
    return FringeHarmonics(ratio, noise, blocks, b_s)


def _local_coefficients(x, x2, r, m, coef, window_px: int):
    """Per pixel, the least-squares coefficients of ``r ~ c0 x + c1 x2`` over the ``m`` pixels of a
    ``window_px`` box (box-filtered normal equations, 2 x 2 solved in closed form); the global
    ``coef`` where the box has fewer than 50 of them or its system is ill-conditioned, and
    everywhere when ``window_px`` is 0."""
    import cv2

    g0, g1 = np.float32(coef[0]), np.float32(coef[1])
    if window_px <= 0:
        return g0, g1
    k = (window_px, window_px)
    z = np.float32(0)

    def box(v):
        return cv2.boxFilter(np.where(m, v, z).astype(np.float32), -1, k, normalize=False)

    n = box(np.ones_like(x))
    sxx, sxy, syy = box(x * x), box(x * x2), box(x2 * x2)
    sxr, syr = box(x * r), box(x2 * r)
    det = sxx * syy - sxy * sxy
    ok = (n >= 50) & (det > np.float32(1e-3) * sxx * syy)
    with np.errstate(invalid="ignore", divide="ignore"):
        c0 = np.where(ok, (syy * sxr - sxy * syr) / det, g0).astype(np.float32)
        c1 = np.where(ok, (sxx * syr - sxy * sxr) / det, g1).astype(np.float32)
    return c0, c1


def _shot_gain(raw, infl, mean, shot, min_t: float = 3.0, cut: float = 25.0, rounds: int = 2) -> float:
    """Shot-noise gain ``b_s`` of ``E[raw] = (a + b_s mean) infl - b_s shot`` (least squares over
    the given pixels); 0 unless positive and significant (t > ``min_t``; 0 too where the two
    regressors are collinear, e.g. one brightness everywhere: ``b_s`` is not identifiable there).

    ``raw`` is chi-square with one degree of freedom around its expectation ``mu``, whose scale grows
    with the brightness: a cut at one multiple of the image's median truncates the bright pixels'
    tails more than the dark ones' and flattens the slope (0.0205-0.025 for a true 0.030 with 20 x
    the median). So the cut (a step, a mixed pixel) is each pixel's own ``cut`` x ``mu`` from the
    previous round's fit (the first from 20 x the median), ``rounds`` times: at 25 x the truncation
    leaves ``P(chi2_3 > 25) / P(chi2_1 < 25)`` = 1.6e-5 of the mean out, so the fit is consistent.
    """
    X = np.column_stack([infl, mean * infl - shot]).astype(np.float64)
    keep = raw < 20 * np.median(raw) + 1e-12
    y = np.asarray(raw, np.float64)
    if rounds > 0:  # the rounds on the normal equations (2 x 2: the products summed over the kept pixels)
        x1, x2 = X[:, 0].copy(), X[:, 1].copy()
        prods = np.stack([x1 * x1, x1 * x2, x2 * x2, x1 * y, x2 * y, y * y])
        for it in range(rounds + 1):
            w = keep.astype(np.float64)
            nk = float(w.sum())
            if nk < 100:
                return 0.0
            s11, s12, s22, s1y, s2y, syy = prods @ w
            if not (s11 > 0 and s22 > 0 and s11 * s22 - s12 * s12 > 1e-12 * s11 * s22):
                # the two regressors (numerically) collinear: one brightness over the kept pixels (a
                # uniform albedo and modulation, e.g. noise-free synthetic frames) does not tell a
                # shot noise from a constant one; b_s's variance is unbounded, so it is not
                # significant: 0, as below (the noise then is the constant the residuals give)
                return 0.0
            g = np.array([[s11, s12], [s12, s22]])
            coef = np.linalg.solve(g, np.array([s1y, s2y]))
            if it < rounds:
                keep = y < cut * np.maximum(coef[0] * x1 + coef[1] * x2, 0.0) + 1e-12
        rss = max(syy - coef @ np.array([s1y, s2y]), 0.0)
        cov = np.linalg.pinv(g) * rss / max(nk - 2, 1)
        b_s = float(coef[1])
        return b_s if b_s > 0 and b_s / np.sqrt(max(cov[1, 1], 1e-300)) > min_t else 0.0
    if keep.sum() < 100:
        return 0.0
    Xk, yk = X[keep], y[keep]
    d = np.sqrt(np.maximum((Xk * Xk).sum(axis=0), 1e-300))  # equilibrated columns
    coef, *_ = np.linalg.lstsq(Xk / d, yk, rcond=None)
    coef = coef / d
    res = yk - Xk @ coef
    cov = np.linalg.pinv(Xk.T @ Xk) * float(res @ res) / max(yk.size - 2, 1)
    b_s = float(coef[1])
    return b_s if b_s > 0 and b_s / np.sqrt(max(cov[1, 1], 1e-300)) > min_t else 0.0


def _neighbour_phase(phase, valid):
    """Each pixel's phase from its two opposite neighbours (above and below, or left and right: the
    pair whose phases differ less, i.e. the one along the fringe): ``a + wrap(b - a) / 2`` is exact
    for a locally linear phase and shares no noise with the pixel. NaN where that pair is not both
    ``valid`` (or on the image border)."""
    h, w = phase.shape
    best = np.full((h, w), np.inf, np.float32)
    ph_n = np.full((h, w), np.nan, np.float32)
    for axis in (0, 1):
        if phase.shape[axis] < 3:
            continue
        lo = (slice(None, -2), slice(None)) if axis == 0 else (slice(None), slice(None, -2))
        hi = (slice(2, None), slice(None)) if axis == 0 else (slice(None), slice(2, None))
        mid = (slice(1, -1), slice(None)) if axis == 0 else (slice(None), slice(1, -1))
        d = wrap(phase[hi] - phase[lo]).astype(np.float32)
        ad = np.where(valid[hi] & valid[lo], np.abs(d), np.float32(np.inf))
        take = ad < best[mid]
        best[mid] = np.where(take, ad, best[mid])
        ph_n[mid] = np.where(take, wrap(phase[lo] + 0.5 * d), ph_n[mid])
    return ph_n


def systematic_coordinate_error(phase, mean, coordinate_px, mask, *, period_px: float, steps: int,
                                sigma_px: float = 3.0, min_t: float = 5.0, max_s_px2: float = 4.0,
                                max_fit_px: int = 100_000, no_profile=None) -> tuple[np.ndarray | None, dict]:
    """The systematic errors of the unwrapped projector coordinate that the capture itself reveals.

    Two effects, fitted together by least squares on the high-pass part of ``coordinate_px`` (its
    difference from a masked Gaussian smoothing over ``sigma_px``; every regressor is high-passed
    by the same filter, so the fit is not biased by the smoothing):

    * **texture**: a pixel integrates its neighbours through the PSF; with a locally linear phase
      of gradient ``k`` (rad/px) and albedo ``a``, ``sum g(s) a(x+s) exp(i k.s)`` has the phase
      ``phi + s2 k . grad(a) / a`` to first order, ``s2`` the PSF's variance (px^2): a fibre or a
      print moves the phase where its contrast changes. ``grad(a)/a`` comes from the mean image
      ``A`` (the same PSF blurs it), ``k`` from the wrapped ``phase``; regressors
      ``k . grad(A) / A * period / 2 pi`` with ``grad(A)`` from the two neighbours and from the
      two pixels 2 px away, two coefficients: the central difference alone underestimates the
      gradient of an albedo that the PSF and the pixel resolve only in part (speckle), and the two
      make the derivative filter that fits (on the independent renderer's speckle, noise-free
      frames: 3.9 -> 2.9 um rms left; their sum is ``s2`` for a smooth albedo); kept when the
      second is significantly negative (a sharper derivative) and the sum in ``(0, max_s_px2]``,
      else the first alone.
    * **fringe-profile residual**: a non-sinusoidal fringe (a gamma the look-up table does not
      match exactly because the camera PSF or projector defocus attenuated its harmonics, or none
      given) leaves an N-step phase error periodic in ``N phi``; regressors ``cos / sin`` of
      ``N phi`` and ``2 N phi``.

    Each effect is kept only when significant (t > ``min_t``; jointly for the periodic term's four
    coefficients; the texture also needs ``0 < s2 <= max_s_px2``); the fit uses
    at most ``max_fit_px`` pixels (a regular subsample).
    ``no_profile`` (bool (H, W)): pixels whose coordinate does not come from the N-step phase (the
    joint fit of partly saturated pixels models the fringe profile itself): the periodic term is
    0 there, in the fit and in the map. Returns (the error map in projector px to subtract, or None when
    neither is kept; {"psf_variance_px2": s2 or 0, "profile_error_px": rms of the periodic term or
    0}). The map is 0 where the 3 x 3 neighbourhood leaves ``mask``.
    """
    import cv2

    ph = np.asarray(phase, np.float32)
    a = np.asarray(mean, np.float32)
    u = np.asarray(coordinate_px, np.float32)
    m = np.asarray(mask, bool) & np.isfinite(ph) & np.isfinite(u)
    info = {"psf_variance_px2": 0.0, "profile_error_px": 0.0}
    if m.sum() < 1000:
        return None, info
    scale = np.float32(period_px / TWO_PI)
    h = ph.shape[0]

    def regressors(r0: int, r1: int, texture: bool = True, periodic: bool = True, second: bool = True) -> list:
        """The six regressors on rows r0..r1 (computed there only: the fit needs bands of rows);
        ``texture`` / ``periodic`` / ``second`` (the 2-px derivative) False: None in their places."""
        phi = ph[r0:r1]
        trig = []
        on = scale if no_profile is None else np.where(no_profile[r0:r1], np.float32(0), scale)
        if periodic:  # N phi, and 2 N phi by the double angle (two trigonometric calls, not four)
            cn, sn = np.cos(steps * phi), np.sin(steps * phi)
            trig = [cn * on, sn * on, (np.float32(2) * cn * cn - np.float32(1)) * on, np.float32(2) * sn * cn * on]
        else:
            trig = [None] * 4
        if not texture:
            return [None, None] + trig
        # k = grad(phi) without unwrapping: the wrapped difference of the two neighbours (exact
        # for k < pi/2); grad(A) twice: from the two neighbours and from the two pixels 2 px away
        # (their two coefficients make the derivative filter that the albedo's centroid under the
        # PSF and the pixel needs; 0 on the border rows and columns they do not reach)
        p0, p1 = max(r0 - 2, 0), min(r1 + 2, h)
        php, ap = ph[p0:p1], a[p0:p1]
        kx = np.zeros((p1 - p0, ph.shape[1]), np.float32)
        ky = np.zeros_like(kx)
        kx[:, 1:-1] = 0.5 * wrap(php[:, 2:] - php[:, :-2])
        ky[1:-1] = 0.5 * wrap(php[2:] - php[:-2])
        gx = np.zeros_like(kx)
        gy = np.zeros_like(kx)
        gx[:, 1:-1] = 0.5 * (ap[:, 2:] - ap[:, :-2])
        gy[1:-1] = 0.5 * (ap[2:] - ap[:-2])
        if p0 == 0:  # the first image rows have no upper neighbours
            ky[0] = gy[0] = 0
        if p1 == h:
            ky[-1] = gy[-1] = 0
        inner = slice(r0 - p0, r0 - p0 + (r1 - r0))
        inv_a = scale / np.maximum(ap, np.float32(1.0))
        out = [((kx * gx + ky * gy) * inv_a)[inner], None]
        if second:
            gx2 = np.zeros_like(kx)
            gy2 = np.zeros_like(kx)
            gx2[:, 2:-2] = 0.25 * (ap[:, 4:] - ap[:, :-4])
            gy2[2:-2] = 0.25 * (ap[4:] - ap[:-4])
            if p0 == 0:
                gy2[:2] = 0
            if p1 == h:
                gy2[-2:] = 0
            out[1] = ((kx * gx2 + ky * gy2) * inv_a)[inner]
        return out + trig

    ok = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    # the derivative from 2 px away needs the 5 x 5 neighbourhood: the fit takes those pixels only,
    # and where it leaves the mask the map uses the neighbours' difference with the two
    # coefficients' sum (the same for a smooth albedo)
    ok5 = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    # the fit needs far fewer pixels than an image has: bands of rows (each high-passed on its own,
    # with a margin of 4 sigma) until max_fit_px pixels are reached
    margin = int(np.ceil(4 * sigma_px))
    band = 48
    n_bands = max(1, min(int(np.ceil(max_fit_px / (band * ph.shape[1]))), h // (band + 2 * margin)))
    starts = np.linspace(margin, max(h - band - margin, margin), n_bands).astype(int) if h > band + 2 * margin else [0]
    ys, Xs = [], []
    for r0 in starts:
        a0, a1 = max(r0 - margin, 0), min(r0 + band + margin, h)
        sl = slice(a0, a1)
        mb = m[sl]
        wb = mb.astype(np.float32)
        den = cv2.GaussianBlur(wb, (0, 0), sigma_px)
        inv = np.where(den > 1e-3, 1.0 / np.maximum(den, 1e-3), 0).astype(np.float32)

        def highpass(x):
            return x - cv2.GaussianBlur(np.where(mb, x, 0).astype(np.float32), (0, 0), sigma_px) * inv

        r = highpass(u[sl])
        use = ok5[sl] & (den > 0.5) & np.isfinite(r)
        use[: r0 - a0] = False
        use[r0 - a0 + band:] = False
        ys.append(r[use])
        Xs.append(np.column_stack([highpass(g)[use] for g in regressors(a0, a1)]))
    y = np.concatenate(ys).astype(np.float64)
    X = np.concatenate(Xs).astype(np.float64)
    # robust to the few pixels at depth steps that the mask kept: drop |r| beyond 5 MAD
    med = np.median(y)
    keep = np.abs(y - med) < 5 * 1.4826 * (np.median(np.abs(y - med)) + 1e-12)
    X, y = X[keep], y[keep]
    if len(y) < 100:
        return None, info
    # normal equations, equilibrated (6 unknowns, ~1e5 rows: X^T X is what the covariance needs anyway)
    xtx, xty = X.T @ X, X.T @ y

    def solve(cols):
        """Least squares on the regressors ``cols``: (coefficients, covariance), zero elsewhere."""
        a = xtx[np.ix_(cols, cols)]
        d = np.sqrt(np.maximum(np.diag(a), 1e-300))
        inv = np.linalg.inv(a / np.outer(d, d)) / np.outer(d, d)
        cf = np.zeros(X.shape[1])
        cf[cols] = inv @ xty[cols]
        res = y - X @ cf
        cv = np.zeros((X.shape[1], X.shape[1]))
        cv[np.ix_(cols, cols)] = inv * (float(res @ res) / max(len(y) - len(cols), 1))
        return cf, cv

    try:
        coef, cov = solve([0, 1, 2, 3, 4, 5])
        # the texture: the two derivative filters (their sum is the PSF and pixel's variance for a
        # smooth albedo), kept when they make a sharper derivative than the neighbours' difference
        # (the 2-px one significantly negative: an albedo the PSF and the pixel resolve only in
        # part, speckle: 0.85 and -0.44 on the independent renderer) and the sum is plausible;
        # otherwise the neighbours' difference alone: printed marks with sharp edges fit a positive
        # 2-px coefficient that made the depth worse (7.24 -> 7.39 um rms with the joint fit), and
        # an albedo periodic at 2-3 px (turned grooves) leaves the pair's sum undetermined
        se = np.sqrt(np.maximum(np.diag(cov), 1e-30))
        s2 = float(coef[0] + coef[1])
        if not (0.0 < s2 <= max_s_px2 and coef[1] / se[1] < -min_t):
            coef, cov = solve([0, 2, 3, 4, 5])
            se = np.sqrt(np.maximum(np.diag(cov), 1e-30))
            s2 = float(coef[0])
    except np.linalg.LinAlgError:
        return None, info
    use_tex = bool(0.0 < s2 <= max_s_px2 and coef[0] / se[0] > min_t)
    if use_tex:
        info["psf_variance_px2"] = s2
    c = coef[2:]
    # joint significance of the periodic term (Wald statistic, 4 d.o.f.), as a t-like number
    wald = float(c @ np.linalg.solve(cov[2:, 2:], c))
    use_per = bool(np.sqrt(max(wald / 4.0, 0.0)) > min_t)
    if use_per:
        info["profile_error_px"] = float(np.sqrt(0.5 * np.sum(c ** 2)) * period_px / TWO_PI)
    if not (use_tex or use_per):
        return None, info
    two = bool(use_tex and coef[1] != 0)  # the 2-px derivative kept
    out = np.zeros(ph.shape, np.float32)
    blocks = [(r, min(r + 64, h)) for r in range(0, h, 64)]  # cache-sized bands of rows

    def fill(rows):
        r0, r1 = rows
        regs = regressors(r0, r1, texture=use_tex, periodic=use_per, second=two)
        o = out[r0:r1]
        if use_tex and two:
            o += np.where(ok5[r0:r1], np.float32(coef[0]) * regs[0] + np.float32(coef[1]) * regs[1],
                          np.float32(coef[0] + coef[1]) * regs[0])
        elif use_tex:
            o += np.float32(coef[0]) * regs[0]
        if use_per:
            o += sum(np.float32(ci) * g for ci, g in zip(c, regs[2:]))
        o *= ok[r0:r1]  # 0 where the 3 x 3 neighbourhood leaves the mask

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as ex:
        list(ex.map(fill, blocks))
    return out, info
