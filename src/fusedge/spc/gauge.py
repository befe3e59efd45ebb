"""Type-1 gauge study (VDA 5 / Bosch booklet 10, Minitab's parameterisation).

One reference part measured ``n`` times. With the tolerance ``T = USL - LSL``, the reference value
``Xm``, the mean ``x̄`` and the sample standard deviation ``s`` (ddof = 1) of the repeats:

- ``Cg  = (K/100 · T) / (L · s)``                 (K = 20 %, L = 6: ``0.2 T / (6 s)``)
- ``Cgk = (K/200 · T - |x̄ - Xm|) / (L/2 · s)``    (``(0.1 T - |bias|) / (3 s)``)
- the bias ``x̄ - Xm`` tested with a two-sided one-sample t-test against ``Xm``.

Both >= 1.33 is the usual acceptance; 25 repeats are the minimum (50 usual). Older variants use
L = 4: K and L are parameters.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from fusedge.errors import InputError

CG_ACCEPT = 1.33
MIN_REPEATS = 25


@dataclass(frozen=True)
class GaugeStudy:
    """Result of :func:`type1_gauge_study` (values in the unit of the input, e.g. mm).

    ``cg``/``cgk`` are None when the study is refused; ``refused`` then says why.
    """

    n: int
    mean: float
    std: float
    reference: float
    tolerance: float
    bias: float
    k_pct: float
    l_sigma: float
    cg: float | None
    cgk: float | None
    t_statistic: float | None
    p_value: float | None
    bias_significant: bool | None
    capable: bool | None
    refused: str | None

    def to_dict(self) -> dict:
        return asdict(self)


def type1_gauge_study(values, *, reference: float, tolerance: float, k_pct: float = 20.0,
                      l_sigma: float = 6.0, alpha: float = 0.05, min_repeats: int = MIN_REPEATS) -> GaugeStudy:
    """Cg, Cgk and the bias t-test of ``values`` (repeats of one reference part).

    Parameters
    ----------
    values : array_like of shape (N,)
        The repeated measurements of one characteristic.
    reference : float
        The reference value ``Xm`` (calibrated value of the reference part), same unit.
    tolerance : float
        ``T = USL - LSL`` (> 0), same unit.
    k_pct, l_sigma : float
        The share of the tolerance (%) and the spread in sigmas of the study (20 and 6 by default).
    alpha : float
        Significance level of the bias t-test.
    min_repeats : int
        Fewer finite values than this refuse the study (``refused`` says why).

    Returns
    -------
    GaugeStudy
        ``capable`` is ``cg >= 1.33 and cgk >= 1.33``.

    Examples
    --------
    >>> g = type1_gauge_study([2.001, 1.999] * 13, reference=2.0, tolerance=0.02)
    >>> round(g.cg, 3), round(g.cgk, 3)
    (0.654, 0.654)
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if not np.isfinite(reference):
        raise InputError(f"`reference` must be finite, got {reference!r}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"`tolerance` must be > 0, got {tolerance!r}")
    if not (k_pct > 0 and l_sigma > 0):
        raise InputError(f"`k_pct` and `l_sigma` must be > 0, got {k_pct!r}, {l_sigma!r}")
    v = v[np.isfinite(v)]
    n = int(v.size)
    mean = float(v.mean()) if n else float("nan")
    std = float(v.std(ddof=1)) if n > 1 else float("nan")
    bias = mean - float(reference)
    base = dict(n=n, mean=mean, std=std, reference=float(reference), tolerance=float(tolerance), bias=bias,
                k_pct=float(k_pct), l_sigma=float(l_sigma))
    refused = None
    if n < min_repeats:
        refused = f"{n} repeats; a type-1 gauge study needs >= {min_repeats}"
    elif not std > 0:
        refused = "the repeats do not vary (std 0): the resolution is too coarse for a gauge study"
    if refused:
        return GaugeStudy(**base, cg=None, cgk=None, t_statistic=None, p_value=None, bias_significant=None,
                          capable=None, refused=refused)
    cg = (k_pct / 100.0 * tolerance) / (l_sigma * std)
    cgk = (k_pct / 200.0 * tolerance - abs(bias)) / (l_sigma / 2.0 * std)
    t = bias / (std / np.sqrt(n))
    p = float(2.0 * stats.t.sf(abs(t), df=n - 1))
    return GaugeStudy(**base, cg=float(cg), cgk=float(cgk), t_statistic=float(t), p_value=p,
                      bias_significant=bool(p < alpha), capable=bool(cg >= CG_ACCEPT and cgk >= CG_ACCEPT),
                      refused=None)
