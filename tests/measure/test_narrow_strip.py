"""The narrow side-face strip's two-step profile fit (refine._two_step_fit): the least-squares minimum of
two blurred steps one strip apart, tested against SciPy's least_squares on the same problem (the oracle)
and against the synthetic profile's truth."""

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.special import ndtr

from fusedge.measure.refine import _two_step_fit


def _profile(o, x, S, levels, strip):
    a, b, c = levels
    return a + b * ndtr((o - x + strip) / S) + c * ndtr((o - x) / S)


@pytest.mark.parametrize("strip, x, S, levels", [
    (2.0, 0.8, 1.3, (20.0, 130.0, 40.0)),    # merged (under 3 px): one gradient peak
    (3.9, 2.7, 0.9, (25.0, 120.0, 50.0)),    # the 800 x 600 test scene's strip
    (5.2, 4.4, 1.6, (200.0, -150.0, 30.0)),  # back-lit: a bright background, a dark face
])
def test_two_step_fit_is_the_least_squares_minimum(strip, x, S, levels):
    rng = np.random.default_rng(5)
    o = np.arange(-(strip + 6), strip + 6 + 1e-9, 0.25)
    prof = _profile(o, x, S, levels, strip) + rng.normal(0, 0.3, len(o))
    xf, sf, coef, sse = _two_step_fit(o, prof, strip, -1.0, strip + 1.0, 0.6, 3.0)

    ref = least_squares(lambda p: _profile(o, p[3], p[4], p[:3], strip) - prof, [*levels, x, S], xtol=1e-14,
                        ftol=1e-14, gtol=1e-14)
    assert xf == pytest.approx(ref.x[3], abs=1e-5)  # px
    assert sf == pytest.approx(ref.x[4], abs=1e-5)
    assert np.allclose(coef, ref.x[:3], atol=1e-3)
    assert sse == pytest.approx(2 * ref.cost, rel=1e-6)
    # and the truth within the noise (0.3 grey levels on ~100 samples of a 100-grey-level step)
    assert abs(xf - x) < 0.03 and abs(sf - S) < 0.05


def test_two_step_fit_top_edge_near_the_end_of_the_range():
    """A top edge 0.4 px beyond the call's point (near the start of the position range, between two grid
    nodes): the noise-free profile is fitted exactly."""
    strip, x, S = 3.0, -0.4, 1.0
    o = np.arange(-(strip + 6), strip + 6 + 1e-9, 0.25)
    prof = _profile(o, x, S, (30.0, 100.0, 60.0), strip)
    xf, sf, _, sse = _two_step_fit(o, prof, strip, -1.0, strip + 1.0, 0.6, 3.0)
    assert xf == pytest.approx(x, abs=1e-4) and sf == pytest.approx(S, abs=1e-4) and sse < 1e-6


def test_normal_cdf_table_against_scipy():
    """refine._phi (the table both profile fits evaluate) against SciPy's ndtr: arrays of any shape,
    numbers, and beyond the table's +-8 (clipped to 0 and 1)."""
    from fusedge.measure.refine import _phi

    z = np.linspace(-9.0, 9.0, 20001).reshape(3, -1)
    assert _phi(z).shape == z.shape and np.abs(_phi(z) - ndtr(z)).max() < 5e-8  # linear on 1e-3 steps
    assert abs(_phi(0.3) - ndtr(0.3)) < 5e-8 and _phi(-20.0) < 1e-15 and 1 - _phi(20.0) < 1e-15
