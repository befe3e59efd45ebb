"""``np.median`` and ``np.quantile`` of a 1-D array, the same values bit for bit, by one partition.

NumPy partitions about two indices at once for an even-length median or an interpolated quantile,
and that two-index partition costs about as much as sorting the array (8x a one-index partition
on 100 k values). Here: one partition about the upper index; the lower order statistic is then the
maximum of the part below it. The interpolation is NumPy's own (``_lerp``), so the values and their
dtype are those of ``np.median`` / ``np.quantile`` (default linear method).
"""

from __future__ import annotations

import math

import numpy as np


def _pair(a: np.ndarray, lo: int, hi: int, *, in_place: bool = False):
    """Order statistics ``lo`` and ``hi = lo`` or ``lo + 1`` of a 1-D array (by one partition; with
    ``in_place``, of ``a`` itself, which is left reordered)."""
    # (np.partition's copy and partition, and ``max``'s reduction, without their wrappers: the same values)
    p = a if in_place else a.copy()
    p.partition(hi)
    return (p[hi], p[hi]) if hi == lo else (np.maximum.reduce(p[:hi]), p[hi])


def _median_of(p: np.ndarray, in_place: bool):
    """The median of a 1-D array (partitioned in place with ``in_place``)."""
    n = p.size
    if n == 0:
        raise ValueError("median of an empty array")
    k = n // 2
    lo, hi = _pair(p, k - 1 + n % 2, k, in_place=in_place)
    return hi if n % 2 else (lo + hi) / 2


def median(a: np.ndarray):
    """``np.median(a)`` of a non-empty 1-D array without NaN: the same value and scalar type."""
    return _median_of(np.asarray(a).ravel(), False)


def median_in_place(a: np.ndarray):
    """:func:`median` of a non-empty 1-D array that the caller no longer needs in its order: partitioned in
    place (no copy), the same value and scalar type (a median does not depend on the order)."""
    return _median_of(a, True)


def quantile(a: np.ndarray, q: float):
    """``np.quantile(a, q)`` of a non-empty 1-D array without NaN for a Python float ``q`` in
    [0, 1]: the same value and scalar type."""
    a = np.asarray(a)
    n = a.size
    if n == 0:
        raise ValueError("quantile of an empty array")
    vi = (n - 1) * float(q)
    lo = min(math.floor(vi), n - 1)
    hi = n - 1 if vi >= n - 1 else lo + 1
    x0, x1 = _pair(a.ravel(), lo if hi > lo else hi, hi)
    t = float(vi - math.floor(vi))
    d = x1 - x0
    # NumPy's _lerp: from the upper neighbour for t >= 0.5; t a Python float (float32 data stay float32).
    return (x1 - d * (1 - t)) if t >= 0.5 else (x0 + d * t)


def median_and_quantile(a: np.ndarray, q: float):
    """``(median(a), quantile(a, q))`` of a non-empty 1-D array without NaN, for ``q`` in [0.5, 1]: the same
    values as the two calls, by one partition of a copy about the median and one of its upper part (the
    order statistics above the median are those of the part above it)."""
    a = np.asarray(a).ravel()
    n = a.size
    if n == 0:
        raise ValueError("median of an empty array")
    k = n // 2
    vi = (n - 1) * float(q)
    lo = min(math.floor(vi), n - 1)
    if lo < k:  # (the quantile's lower neighbour below the median's upper one: two calls)
        return median(a), quantile(a, q)
    p = a.copy()
    med = _median_of(p, True)  # (p partitioned about its median's upper index k)
    hi = n - 1 if vi >= n - 1 else lo + 1
    x0, x1 = _pair(p[k:], (lo if hi > lo else hi) - k, hi - k, in_place=True)
    t = float(vi - math.floor(vi))
    d = x1 - x0
    return med, ((x1 - d * (1 - t)) if t >= 0.5 else (x0 + d * t))


def median_rows(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=0)`` of a 2-D array without NaN (at least one row): the same values, by one
    partition along the rows (``np.median`` imports ``numpy.ma`` on its first call, ~40 ms of a cold start)."""
    a = np.asarray(a)
    n = a.shape[0]
    if n == 0:
        raise ValueError("median of an empty array")
    k = n // 2
    if n % 2:
        return np.partition(a, k, axis=0)[k]
    p = np.partition(a, k, axis=0)
    return (p[:k].max(axis=0) + p[k]) / 2


def nanmedian_columns(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=0)`` of a 2-D float array: each column's median over its non-NaN
    values (NaN for a column of NaN only)."""
    a = np.asarray(a)
    out = np.full(a.shape[1], np.nan, dtype=a.dtype if a.dtype.kind == "f" else np.float64)
    for j in range(a.shape[1]):
        c = a[:, j]
        c = c[~np.isnan(c)]
        if c.size:
            out[j] = median(c)
    return out


def count_rows(flags: np.ndarray) -> np.ndarray:
    """``np.count_nonzero(flags, axis=1)`` of a 2-D bool array (the same counts, as int32): an int32
    sum of the flags' bytes, which costs about half of count_nonzero's cast-and-sum along an axis."""
    flags = np.ascontiguousarray(flags, dtype=bool)
    return np.add.reduce(flags.view(np.uint8), axis=1, dtype=np.int32)


#: A normal distribution's standard deviation over its median absolute deviation (1 / Phi^-1(3/4),
#: to the four places the code has always used).
MAD_TO_SIGMA = 1.4826


def robust_scale(deviations: np.ndarray) -> float:
    """``1.4826 x median(|deviations|)`` as a Python float: a normal sample's standard deviation from
    its median absolute deviation about a centre the caller has subtracted (its median, a fitted
    level or line). Any shape, non-empty, without NaN; the same value as ``1.4826 *
    float(np.median(np.abs(deviations)))`` (and ``float(1.4826 * np.median(...))`` of float64 data),
    by one partition of the absolute values' own copy."""
    return MAD_TO_SIGMA * float(median_in_place(np.abs(deviations).ravel()))
