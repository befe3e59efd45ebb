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
        Some frame reached the saturation level at this pixel.
    """

    phase: np.ndarray
    modulation: np.ndarray
    mean: np.ndarray
    saturated: np.ndarray


def _stack(frames) -> np.ndarray:
    st = np.asarray(frames)
    if st.ndim != 3:
        raise InputError(f"phase shifting needs an (N, H, W) stack of frames, got shape {st.shape}")
    if st.shape[0] < 3:
        raise InputError(f"phase shifting needs N >= 3 frames, got {st.shape[0]}")
    return st


def wrapped_phase(frames, *, saturation_level: float | None = None, gamma: float | None = None) -> WrappedPhase:
    """N-step phase shifting of ``frames`` (N, H, W) with shifts ``2 pi k / N``, k = 0..N-1.

    Parameters
    ----------
    frames : array (N, H, W)
        The N phase-shifted frames in shift order (any numeric dtype).
    saturation_level : float, optional
        Pixels where any frame is >= this value are flagged in ``saturated`` (e.g. 255 for 8-bit).
    gamma : float, optional
        Projector gamma; when given the phase is compensated with :func:`compensate_gamma`.
    """
    st = _stack(frames)
    n = st.shape[0]
    delta = TWO_PI * np.arange(n) / n
    s = np.zeros(st.shape[1:], np.float32)
    c = np.zeros(st.shape[1:], np.float32)
    total = np.zeros(st.shape[1:], np.float32)
    for k in range(n):  # loop over N (3..12), vectorised over pixels; avoids an (N, H, W) float copy
        fk = st[k].astype(np.float32, copy=False)
        s += np.float32(np.sin(delta[k])) * fk
        c += np.float32(np.cos(delta[k])) * fk
        total += fk
    phase = np.arctan2(s, c)
    modulation = np.float32(2.0 / n) * np.hypot(s, c)
    if gamma is not None and gamma != 1.0:
        phase = compensate_gamma(phase, gamma=gamma, steps=n)
    if saturation_level is None:
        saturated = np.zeros(st.shape[1:], bool)
    else:
        saturated = np.any(st >= saturation_level, axis=0)
    return WrappedPhase(phase=phase.astype(np.float32, copy=False), modulation=modulation,
                        mean=total / np.float32(n), saturated=saturated)


@lru_cache(maxsize=32)
def gamma_phase_lut(gamma: float, steps: int, n: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Tabulate the N-step phase estimate ``g(phi)`` of a gamma-distorted fringe.

    Returns ``(measured, true)``: (n + 1,) float64 arrays, ``measured`` increasing from
    ``g(-pi)`` to ``g(-pi) + 2 pi`` (unwrapped), ``true`` from -pi to pi.
    """
    if not (gamma > 0 and np.isfinite(gamma)):
        raise InputError(f"gamma must be a positive number, got {gamma!r}")
    true = np.linspace(-np.pi, np.pi, n + 1)
    delta = TWO_PI * np.arange(steps) / steps
    v = ((1.0 + np.cos(true[:, None] - delta[None, :])) / 2.0) ** gamma
    meas = np.arctan2(v @ np.sin(delta), v @ np.cos(delta))
    meas = true + np.angle(np.exp(1j * (meas - true)))  # continuous around the true phase
    if np.any(np.diff(meas) <= 0):
        raise InputError(f"gamma {gamma} with {steps} steps gives a non-invertible phase response")
    return meas, true


def compensate_gamma(phase, *, gamma: float, steps: int) -> np.ndarray:
    """Undo the phase error of a projector gamma: ``true = g^{-1}(measured)`` (same shape)."""
    meas, true = gamma_phase_lut(float(gamma), int(steps))
    p = np.asarray(phase, dtype=np.float64)
    # bring the wrapped phase into the LUT's domain [meas[0], meas[0] + 2 pi)
    x = meas[0] + np.mod(p - meas[0], TWO_PI)
    return np.interp(x, meas, true).astype(np.float32)


def wrap(phase) -> np.ndarray:
    """Wrap to (-pi, pi]."""
    p = np.asarray(phase)
    return p - TWO_PI * np.round(p / TWO_PI)


@dataclass(frozen=True)
class UnwrapResult:
    """Temporal unwrapping result.

    Attributes
    ----------
    coordinate_px : ndarray (H, W) float64
        Absolute projector coordinate ``u_p`` (px, pixel centres at integers) from the finest period.
    order_residual : ndarray (H, W) float64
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
    arr = {float(p): np.asarray(v, dtype=np.float64) for p, v in phases.items()}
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

    p0, f0 = chain[0]
    margin = (p0 - coordinate_range_px) / 2.0 + 0.5
    u = np.mod(f0 * (p0 / TWO_PI) + margin, p0) - margin  # absolute coordinate of the coarsest period
    resid = np.zeros_like(u)
    for p, f in chain[1:]:
        frac = f * (p / TWO_PI)  # coordinate modulo p, in (-p/2, p/2]
        kf = (u - frac) / p
        k = np.round(kf)
        resid = np.maximum(resid, np.abs(kf - k))
        u = frac + k * p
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
