"""The narrow side-face strip's two-step profile fit (refine._two_step_fit): the least-squares minimum of
two blurred steps one strip apart, tested against SciPy's least_squares on the same problem (the oracle)
and against the synthetic profile's truth."""

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.special import ndtr

from fusedge.measure.refine import _two_step_fit, _two_step_fits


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

    ref = least_squares(lambda p: _profile(o, p[3], p[4], p[:3], strip) - prof, [*levels, x, S], xtol=1e-15,
                        ftol=1e-15, gtol=1e-15)
    assert xf == pytest.approx(ref.x[3], abs=1e-6)  # px
    assert sf == pytest.approx(ref.x[4], abs=1e-6)
    assert np.allclose(coef, ref.x[:3], atol=1e-3)
    assert sse == pytest.approx(2 * ref.cost, rel=1e-6)
    # and the truth within the noise (0.3 grey levels on ~100 samples of a 100-grey-level step)
    assert abs(xf - x) < 0.03 and abs(sf - S) < 0.05


def test_two_step_fits_of_several_profiles_at_once_are_each_ones_minimum():
    """refine._two_step_fits (a boundary's two halves in one Levenberg-Marquardt, each its own offsets, strip
    and position range; one of another length fitted on its own): every profile at SciPy's least-squares
    minimum of its own problem within 1e-6 px, as when fitted alone."""
    rng = np.random.default_rng(11)
    cases = [(2.1, 0.7, 0.8, (30.0, 110.0, 45.0)), (2.3, 0.9, 0.9, (28.0, 115.0, 40.0)),
             (4.6, 3.1, 1.2, (210.0, -140.0, 25.0))]
    os_ = [np.arange(-(w + 6), w + 6 + 1e-9, 0.25) for w, *_ in cases]
    os_[1] = os_[1][: len(os_[0])]  # the two halves: the same number of samples, different offsets
    profs = [_profile(o, x, S, lv, w) + rng.normal(0, 0.5, len(o)) for o, (w, x, S, lv) in zip(os_, cases)]
    fits = _two_step_fits(os_, profs, [c[0] for c in cases], [c[0] + 1.0 for c in cases], -1.0, 0.6, 3.0)
    for o, prof, (w, x, S, lv), (xf, sf, coef, sse) in zip(os_, profs, cases, fits):
        ref = least_squares(lambda p: _profile(o, p[3], p[4], p[:3], w) - prof, [*lv, x, S], xtol=1e-15,
                            ftol=1e-15, gtol=1e-15)
        assert abs(xf - ref.x[3]) < 1e-6 and abs(sf - ref.x[4]) < 1e-6
        assert sse == pytest.approx(2 * ref.cost, rel=1e-9)
        alone = _two_step_fit(o, prof, w, -1.0, w + 1.0, 0.6, 3.0)
        assert abs(alone[0] - xf) < 1e-6 and abs(alone[1] - sf) < 1e-6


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

    z = np.linspace(-9.0, 9.0, 200001).reshape(3, -1)
    assert _phi(z).shape == z.shape and np.abs(_phi(z) - ndtr(z)).max() < 3e-15  # cubic Hermite on 1e-3 steps
    assert abs(_phi(0.3) - ndtr(0.3)) < 3e-15 and _phi(-20.0) < 1e-15 and 1 - _phi(20.0) < 1e-15
    # its slope is the normal density (the profile fits' Jacobian): central differences within 1e-9
    h = 1e-5
    zz = np.linspace(-7.9, 7.9, 3001)
    dens = np.exp(-0.5 * zz * zz) / np.sqrt(2 * np.pi)
    assert np.abs((_phi(zz + h) - _phi(zz - h)) / (2 * h) - dens).max() < 1e-9


def test_lm_several_dampings_per_pass_same_steps_as_one_at_a_time(monkeypatch):
    """refine._two_step_lm tries the next few dampings of a row in one pass (a rejected step only raises the
    damping tenfold): the same steps and stops, bit for bit, as one damping per pass, in fewer passes. Rows
    that reject steps: minima beyond the position bound (pinned there), a narrow strip, a far start."""
    import fusedge.measure.refine as refine

    rng = np.random.default_rng(3)
    o = np.arange(-6.0, 6.0 + 1e-9, 0.25)
    cases = [(1.5, 2.4, 1.0), (1.3, -2.2, 0.7), (2.0, 0.3, 1.1), (1.6, 0.9, 2.3), (4.0, 0.0, 1.4), (3.0, 1.1, 0.5)]
    prof = np.array([_profile(o, x, S, (40.0, 90.0, 30.0), g) + rng.normal(0, 0.4, len(o)) for g, x, S in cases])
    start = np.array([[35.0, 80.0, 35.0, 1.5 * np.sign(x) if abs(x) > 1.5 else -x, 1.2] for _, x, _ in cases])
    sse0 = ((start[:, :1] + start[:, 1:2] * ndtr((o - start[:, 3:4] + np.array(cases)[:, :1]) / start[:, 4:5])
             + start[:, 2:3] * ndtr((o - start[:, 3:4]) / start[:, 4:5]) - prof) ** 2).sum(axis=1)
    args = (o, prof, start, sse0, np.array(cases)[:, 0], (-1.5, 1.5), (0.4, 2.4))
    runs = {}
    for trials in (1, refine._LM_TRIALS):
        n = [0]
        phi = refine._phi

        def counted(z, phi=phi, n=n):
            n[0] += 1
            return phi(z)
        monkeypatch.setattr(refine, "_LM_TRIALS", trials)
        monkeypatch.setattr(refine, "_phi", counted)
        runs[trials] = (*refine._two_step_lm(*args, tol=(1e-7, 1e-4), iters=15), n[0])
        monkeypatch.undo()
    (p1, s1, n1), (p4, s4, n4) = runs[1], runs[refine._LM_TRIALS]
    assert np.array_equal(p1, p4) and np.array_equal(s1, s4)
    assert n4 < n1  # rows did reject steps, and took them in fewer passes
    # the pinned rows end at the widened bound (x within 0.1 of [-1.5, 1.5]); the others at their minimum
    assert abs(p4[0, 3] - 1.6) < 1e-9 and abs(p4[1, 3] + 1.6) < 1e-9
