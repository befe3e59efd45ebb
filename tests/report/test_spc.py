"""Gauge (Cg/Cgk) and capability (Cp/Cpk/Pp/Ppk) statistics against independent oracles.

Oracles: mfgqc (MIT; capability with within/overall sigma and Montgomery's intervals, bias t-test),
the standard library's `statistics` for mean/std, and a published type-1 study report (n = 50,
s = 0.00485, bias 0.0015 -> t = 2.185, p = 0.03).
"""

import statistics

import numpy as np
import pandas as pd
import pytest

from fusedge.errors import InputError
from fusedge.spc import process_capability, sigma_within, type1_gauge_study

mfgqc = pytest.importorskip("mfgqc")
from mfgqc import capability as mfg_capability, msa  # noqa: E402


def _with_moments(n, mean, std, seed=0):
    z = np.random.default_rng(seed).standard_normal(n)
    z = (z - z.mean()) / z.std(ddof=1)
    return mean + std * z


def test_gauge_matches_published_report_and_mfgqc_bias():
    # Published report: USL 12.335, LSL 12.285, reference 12.306, n = 50, s = 0.00485, bias 0.0015.
    v = _with_moments(50, 12.306 + 0.0015, 0.00485)
    g = type1_gauge_study(v, reference=12.306, tolerance=12.335 - 12.285)
    assert g.n == 50 and g.t_statistic == pytest.approx(2.185, abs=0.005) and g.p_value == pytest.approx(0.03, abs=0.005)
    assert g.bias_significant is True
    qc = mfgqc.load(pd.DataFrame({"y": v}), measure="y")
    b = msa.bias(qc, reference=12.306)
    assert g.t_statistic == pytest.approx(b.t_stat, rel=1e-12) and g.p_value == pytest.approx(b.p_value, rel=1e-12)
    assert g.bias == pytest.approx(b.bias, abs=1e-15) and g.std == pytest.approx(b.sigma_repeat, rel=1e-12)
    # Minitab's definitions with the oracle's mean and sigma: Cg = 0.2 T / 6 s, Cgk = (0.1 T - |bias|) / 3 s.
    T = 0.05
    assert g.cg == pytest.approx(0.2 * T / (6 * b.sigma_repeat), rel=1e-12)
    assert g.cgk == pytest.approx((0.1 * T - abs(b.bias)) / (3 * b.sigma_repeat), rel=1e-12)
    assert g.cg == pytest.approx(0.3436, abs=5e-4) and g.cgk == pytest.approx(0.2405, abs=5e-4)
    assert g.capable is False


def test_gauge_k_and_l_are_parameters_and_capable_gauge():
    v = _with_moments(30, 2.0001, 0.0002, seed=3)
    g = type1_gauge_study(v, reference=2.0, tolerance=0.02)
    s = statistics.stdev(v.tolist())
    assert g.cg == pytest.approx(0.004 / (6 * s), rel=1e-12)           # 3.33
    assert g.cgk == pytest.approx((0.002 - 0.0001) / (3 * s), rel=1e-9)
    assert g.capable is True and g.bias_significant is True             # t = 0.0001 / (0.0002 / sqrt 30) = 2.7
    g4 = type1_gauge_study(v, reference=2.0, tolerance=0.02, k_pct=15, l_sigma=4)
    assert g4.cg == pytest.approx(0.15 * 0.02 / (4 * s), rel=1e-12)
    assert g4.cgk == pytest.approx((0.075 * 0.02 - 0.0001) / (2 * s), rel=1e-9)


def test_gauge_refuses_with_reason():
    g = type1_gauge_study(np.full(30, 2.0), reference=2.0, tolerance=0.02)
    assert g.cg is None and "std 0" in g.refused
    g = type1_gauge_study(_with_moments(10, 2.0, 1e-4), reference=2.0, tolerance=0.02)
    assert g.cg is None and "10 repeats" in g.refused and ">= 25" in g.refused
    with pytest.raises(InputError, match="tolerance"):
        type1_gauge_study([1.0] * 30, reference=1.0, tolerance=0.0)


@pytest.mark.parametrize("sub", [1, 5])
def test_capability_matches_mfgqc(sub):
    rng = np.random.default_rng(7)
    v = rng.normal(10.02, 0.03, 100)
    c = process_capability(v, lsl=9.9, usl=10.1, subgroup_size=sub)
    df = pd.DataFrame({"y": v})
    df["g"] = np.repeat(np.arange(len(v) // sub), sub)   # subgroups of 1: the moving range
    qc = mfgqc.load(df, measure="y", subgroup="g").spec(lower=9.9, upper=10.1)
    o = mfg_capability.compute(qc)
    assert c.sigma_within == pytest.approx(o.sigma_within, rel=1e-3)   # d2 tables to 3-4 digits
    assert c.sigma_overall == pytest.approx(o.sigma_overall, rel=1e-12)
    for k in ("cp", "cpk"):
        assert getattr(c, k) == pytest.approx(getattr(o, k), rel=1e-3)
    for k in ("pp", "ppk"):
        assert getattr(c, k) == pytest.approx(getattr(o, k), rel=1e-12)
    assert np.allclose(c.cp_ci, o.cp_ci, rtol=1e-3) and np.allclose(c.cpk_ci, o.cpk_ci, rtol=1e-3)


def test_capability_one_sided_and_ci_coverage_form():
    v = _with_moments(50, 5.0, 0.1, seed=1)
    c = process_capability(v, usl=5.5)
    assert c.cp is None and c.pp is None and c.ppk == pytest.approx(0.5 / 0.3, rel=1e-12)
    # Montgomery eq. 8.19 for Pp, by hand with the chi-square quantiles.
    from scipy import stats

    c2 = process_capability(v, lsl=4.6, usl=5.5)
    lo = c2.pp * np.sqrt(stats.chi2.ppf(0.025, 49) / 49)
    assert c2.pp_ci[0] == pytest.approx(lo, rel=1e-12) and c2.pp_ci[0] < c2.pp < c2.pp_ci[1]
    # Moving range of individuals: |diff| mean / 1.128.
    assert sigma_within([1.0, 2.0, 1.0, 2.0]) == pytest.approx(1 / 1.128)
    with pytest.raises(InputError, match="lsl"):
        process_capability(v, lsl=5.5, usl=4.5)


def test_docstring_examples_run():
    import doctest

    from fusedge.spc import capability, gauge

    for mod in (gauge, capability):
        res = doctest.testmod(mod)
        assert res.attempted > 0 and res.failed == 0, mod.__name__
