"""Process capability (Montgomery, *Introduction to Statistical Quality Control*, ch. 8).

- ``Cp = (USL - LSL) / (6 σw)``, ``Cpu = (USL - μ) / (3 σw)``, ``Cpl = (μ - LSL) / (3 σw)``,
  ``Cpk = min(Cpu, Cpl)`` with the within-subgroup sigma ``σw``;
- ``Pp``, ``Ppk``: the same with the overall sample standard deviation (ddof = 1);
- ``σw = R̄ / d2(n)`` for subgroups of size n, ``MR̄ / d2(2)`` (moving range of 2) for individuals;
- confidence intervals: Cp (and Pp) from the chi-square distribution (eq. 8.19), Cpk (and Ppk) by the
  normal approximation ``Ĉpk [1 ± z sqrt(1 / (9 n Ĉpk²) + 1 / (2 (n - 1)))]`` (eq. 8.21).

A one-sided specification (only ``lsl`` or only ``usl``) has no Cp/Pp; Cpk/Ppk are then Cpl/Ppl or
Cpu/Ppu.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from fusedge.errors import InputError

# d2(n): mean of the range of n standard normal values (ASTM / Montgomery Appendix VI).
_D2 = {2: 1.128, 3: 1.693, 4: 2.059, 5: 2.326, 6: 2.534, 7: 2.704, 8: 2.847, 9: 2.970, 10: 3.078}


@dataclass(frozen=True)
class Capability:
    """Result of :func:`process_capability`; an index is None where the specification has no such side.

    ``*_ci`` are (low, high) two-sided confidence intervals at ``confidence``.
    """

    n: int
    mean: float
    sigma_within: float
    sigma_overall: float
    lsl: float | None
    usl: float | None
    cp: float | None
    cpk: float | None
    pp: float | None
    ppk: float | None
    cp_ci: tuple | None
    cpk_ci: tuple | None
    pp_ci: tuple | None
    ppk_ci: tuple | None
    confidence: float

    def to_dict(self) -> dict:
        return asdict(self)


def sigma_within(values, *, subgroup_size: int = 1) -> float:
    """Within-subgroup sigma: ``MR̄ / 1.128`` (individuals) or ``R̄ / d2(n)`` (consecutive subgroups of n).

    Values that do not fill a last subgroup are ignored.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if subgroup_size == 1:
        if v.size < 2:
            raise InputError(f"`values` needs >= 2 values for a moving range, got {v.size}")
        return float(np.mean(np.abs(np.diff(v))) / _D2[2])
    if subgroup_size not in _D2:
        raise InputError(f"`subgroup_size` must be 1..10, got {subgroup_size}")
    k = v.size // subgroup_size
    if k < 1:
        raise InputError(f"`values` holds no full subgroup of {subgroup_size}")
    g = v[: k * subgroup_size].reshape(k, subgroup_size)
    return float(np.mean(np.ptp(g, axis=1)) / _D2[subgroup_size])


def _cp_ci(cp, n, alpha):
    lo = cp * np.sqrt(stats.chi2.ppf(alpha / 2, n - 1) / (n - 1))
    hi = cp * np.sqrt(stats.chi2.ppf(1 - alpha / 2, n - 1) / (n - 1))
    return (float(lo), float(hi))


def _cpk_ci(cpk, n, alpha):
    z = stats.norm.ppf(1 - alpha / 2)
    h = z * np.sqrt(1.0 / (9.0 * n * cpk**2) + 1.0 / (2.0 * (n - 1)))
    return (float(cpk * (1 - h)), float(cpk * (1 + h)))


def _indices(mean, sigma, lsl, usl):
    cp = (usl - lsl) / (6 * sigma) if lsl is not None and usl is not None else None
    sides = []
    if usl is not None:
        sides.append((usl - mean) / (3 * sigma))
    if lsl is not None:
        sides.append((mean - lsl) / (3 * sigma))
    return cp, min(sides)


def process_capability(values, *, lsl: float | None = None, usl: float | None = None, subgroup_size: int = 1,
                       confidence: float = 0.95) -> Capability:
    """Cp, Cpk, Pp, Ppk (and their confidence intervals) of ``values`` against ``[lsl, usl]``.

    Parameters
    ----------
    values : array_like of shape (N,)
        Measurements in production order (the order matters for the moving range / subgroups).
    lsl, usl : float, optional
        Lower / upper specification limits; at least one.
    subgroup_size : int
        1 for individuals (moving range), else the size of consecutive rational subgroups (2..10).
    confidence : float
        Two-sided confidence level of the intervals.

    Examples
    --------
    >>> c = process_capability([9.9, 10.1, 10.0, 9.8, 10.2, 10.0, 9.9, 10.1], lsl=9.0, usl=11.0)
    >>> round(c.pp, 3), round(c.ppk, 3)
    (2.546, 2.546)
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size < 2 or not np.all(np.isfinite(v)):
        raise InputError(f"`values` must hold >= 2 finite values, got {v.size} ({int((~np.isfinite(v)).sum())} not finite)")
    if lsl is None and usl is None:
        raise InputError("give `lsl`, `usl` or both")
    if lsl is not None and usl is not None and not lsl < usl:
        raise InputError(f"`lsl` must be < `usl`, got {lsl} and {usl}")
    if not 0 < confidence < 1:
        raise InputError(f"`confidence` must be in (0, 1), got {confidence}")
    alpha = 1 - confidence
    n = int(v.size)
    mean = float(v.mean())
    s_all = float(v.std(ddof=1))
    s_w = sigma_within(v, subgroup_size=subgroup_size)
    if not (s_all > 0 and s_w > 0):
        raise InputError("`values` do not vary: capability indices are undefined")
    cp, cpk = _indices(mean, s_w, lsl, usl)
    pp, ppk = _indices(mean, s_all, lsl, usl)
    return Capability(n=n, mean=mean, sigma_within=s_w, sigma_overall=s_all, lsl=lsl, usl=usl,
                      cp=None if cp is None else float(cp), cpk=float(cpk),
                      pp=None if pp is None else float(pp), ppk=float(ppk),
                      cp_ci=None if cp is None else _cp_ci(cp, n, alpha), cpk_ci=_cpk_ci(cpk, n, alpha),
                      pp_ci=None if pp is None else _cp_ci(pp, n, alpha), ppk_ci=_cpk_ci(ppk, n, alpha),
                      confidence=float(confidence))
