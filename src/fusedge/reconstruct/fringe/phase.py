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
    """

    phase: np.ndarray
    modulation: np.ndarray
    mean: np.ndarray
    saturated: np.ndarray
    recovered: np.ndarray | None = None


def _stack(frames) -> np.ndarray:
    st = np.asarray(frames)
    if st.ndim != 3:
        raise InputError(f"phase shifting needs an (N, H, W) stack of frames, got shape {st.shape}")
    if st.shape[0] < 3:
        raise InputError(f"phase shifting needs N >= 3 frames, got {st.shape[0]}")
    return st


def wrapped_phase(frames, *, saturation_level: float | None = None, gamma: float | None = None,
                  modulation: bool = True) -> WrappedPhase:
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
    phase = np.arctan2(s, c)
    mod = np.float32(2.0 / n) * np.hypot(s, c) if modulation else None
    if gamma is not None and gamma != 1.0:
        phase = compensate_gamma(phase, gamma=gamma, steps=n)
    saturated = np.zeros(shape, bool)
    recovered = np.zeros(shape, bool)
    if saturation_level is not None and st.max() >= saturation_level:
        phase = phase.astype(np.float32, copy=True)
        _recover_saturated(st, saturation_level, gamma, phase, mod, saturated, recovered)
    return WrappedPhase(phase=phase.astype(np.float32, copy=False), modulation=mod,
                        mean=total * np.float32(1.0 / n), saturated=saturated, recovered=recovered)


@lru_cache(maxsize=256)
def _ls_pinv(steps: int, keep: tuple) -> np.ndarray:
    """(3, m) pseudo-inverse of the design ``[1, cos d_k, sin d_k]`` over the kept shifts."""
    d = TWO_PI * np.asarray(keep, float) / steps
    return np.linalg.pinv(np.column_stack([np.ones(len(keep)), np.cos(d), np.sin(d)]))


def _recover_saturated(st, level, gamma, phase, mod, saturated, recovered) -> None:
    """In place: least-squares phase from the unsaturated frames of partly saturated pixels."""
    n = st.shape[0]
    code = np.zeros(st.shape[1:], np.uint32)
    for k in range(n):
        code |= (st[k] >= level).astype(np.uint32) << np.uint32(k)
    flat = code.ravel()
    nz = np.flatnonzero(flat)
    order = nz[np.argsort(flat[nz], kind="stable")]
    codes = flat[order]
    starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
    ends = np.r_[starts[1:], len(order)]
    ph, md, sa, rc = phase.reshape(-1), None if mod is None else mod.reshape(-1), saturated.reshape(-1), recovered.reshape(-1)
    frames = st.reshape(n, -1)
    for a, b in zip(starts, ends):
        c = int(codes[a])
        pix = order[a:b]
        keep = tuple(k for k in range(n) if not (c >> k) & 1)
        if len(keep) < 3:
            sa[pix] = True
            continue
        coef = _ls_pinv(n, keep) @ frames[list(keep)][:, pix].astype(np.float64)
        p = np.arctan2(coef[2], coef[1])
        if gamma is not None and gamma != 1.0:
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


def compensate_gamma(phase, *, gamma: float, steps: int, keep: tuple | None = None) -> np.ndarray:
    """Undo the phase error of a projector gamma: ``true = g^{-1}(measured)`` (same shape, float32).

    ``g^{-1}`` is tabulated once per (gamma, N) on 2^14 uniform cells of the measured phase and
    interpolated linearly (node value + slope): error < 1e-6 rad even for N = 3 (tested against
    the exact inverse), float32 and two table look-ups per pixel.
    """
    start, corr, slope = _inverse_lut(float(gamma), int(steps), None if keep is None else tuple(keep))
    n = corr.size
    p = np.asarray(phase, dtype=np.float32)
    x = (p - np.float32(start)) * np.float32(n / TWO_PI)
    fl = np.floor(x)
    frac = x - fl
    idx = fl.astype(np.int32)
    np.bitwise_and(idx, n - 1, out=idx)  # periodic: n is a power of two
    out = p + corr[idx] + frac * slope[idx]
    out = np.where(out > np.pi, out - np.float32(TWO_PI), out)
    return np.where(out <= -np.pi, out + np.float32(TWO_PI), out).astype(np.float32, copy=False)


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
                f"the largest is {periods[-1]:g} px (use heterodyne or add a coarse period)")
        chain = [(p, arr[p]) for p in reversed(periods)]
    elif method == "heterodyne":
        if len(periods) < 2:
            raise InputError("heterodyne unwrapping needs at least two periods")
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
    u = np.mod(f0 * f32(p0 / TWO_PI) + margin, f32(p0)) - margin  # absolute coordinate, coarsest period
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
