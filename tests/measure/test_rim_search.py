"""The hole rim's RANSAC search (refine._ransac_rim): scoring stops early only where the result cannot change."""

import numpy as np
import pytest

from fusedge.geometry.fit2d import circumcircles
from fusedge.measure.refine import RIM_RESCORE, _ransac_rim, _rim_coverage


def _rim(rng, n, r=1.5, arc_deg=360.0, noise=0.002, clutter=0):
    t = rng.uniform(0, np.radians(arc_deg), n)
    pts = np.column_stack([0.03 + r * np.cos(t), -0.02 + r * np.sin(t)]) + rng.normal(0, noise, (n, 2))
    if clutter:
        pts = np.vstack([pts, rng.uniform(-2 * r, 2 * r, (clutter, 2))])
    return pts


def _hypotheses(rng, pts, n_hyp=600):
    idx = rng.integers(0, len(pts), size=(n_hyp, 3))
    cen, rad, ok = circumcircles(pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]])
    ok &= (rad > 0.5) & (rad < 3.0)
    return cen[ok], rad[ok]


@pytest.mark.parametrize("arc_deg, clutter", [(360.0, 0), (360.0, 300), (250.0, 0), (359.0, 100)])
@pytest.mark.parametrize("n", [150, 800, 3000])
def test_early_stop_picks_what_full_scoring_picks(n, arc_deg, clutter):
    """Every circle scored (the reference) against scoring that stops once ``enough`` circles cover all
    sectors: the same argmax and the same first RIM_RESCORE by a stable sort, on full rims (where
    the stop acts), partial ones (where it cannot) and cluttered ones."""
    rng = np.random.default_rng(n + int(arc_deg) + clutter)
    pts = _rim(rng, n, arc_deg=arc_deg, clutter=clutter)
    cen, rad = _hypotheses(rng, pts)
    px, py = (np.ascontiguousarray(pts[:, k], dtype=np.float32) for k in range(2))
    tol, n_sec = 0.0185, 90
    full = _rim_coverage(px, py, cen, rad, tol, n_sec)
    assert full.min() >= 0 and full.max() <= n_sec
    one = _rim_coverage(px, py, cen, rad, tol, n_sec, enough=1)
    assert int(np.argmax(one)) == int(np.argmax(full)) and one.max() == full.max()
    some = _rim_coverage(px, py, cen, rad, tol, n_sec, enough=RIM_RESCORE)
    np.testing.assert_array_equal(np.argsort(-some, kind="stable")[:RIM_RESCORE],
                                  np.argsort(-full, kind="stable")[:RIM_RESCORE])
    scored = one >= 0
    np.testing.assert_array_equal(one[scored], full[scored])  # what is scored is scored the same
    if arc_deg == 360.0 and clutter == 0 and n >= 800:
        assert not scored.all()  # a clean full rim: the stop acted


@pytest.mark.parametrize("n, arc_deg, clutter, cov_min, tol_mm", [(2500, 360.0, 400, 90, 0.01), (700, 356.0, 150, 88, 0.01),
                                                                 (900, 250.0, 200, 60, 0.0185)])
def test_ransac_rim_finds_the_circle(n, arc_deg, clutter, cov_min, tol_mm):
    """The search's circle against the simulated one (a 1 px band at 0.0185 mm/px): a full rim with clutter
    (its sparse first pass), a nearly full one (no circle covers every sector: the search stops at the first
    covering all but two) and a partial one (every hypothesis scored; its centre within the 1 px band)."""
    rng = np.random.default_rng(7 + n)
    pts = _rim(rng, n, r=1.5, arc_deg=arc_deg, clutter=clutter)
    cov, c, r = _ransac_rim(pts, np.array([0.0, 0.0]), 1.0, 2.0, 0.35, 0.0185, 90)
    assert cov >= cov_min
    assert np.hypot(c[0] - 0.03, c[1] + 0.02) < tol_mm and abs(r - 1.5) < 0.01


@pytest.mark.parametrize("n, clutter", [(700, 0), (700, 300), (1500, 100)])
def test_near_full_stop_scores_what_full_scoring_scores(n, clutter):
    """With ``full`` below the sector count (the search's sparse first pass), scoring stops once
    ``enough`` circles cover that many sectors: the circles scored score as with every circle scored,
    at least ``enough`` of them reach ``full``, and the last chunk scored is the one where the count
    was reached (test_ransac_rim_finds_the_circle runs the search itself through this first pass)."""
    rng = np.random.default_rng(n + clutter)
    pts = _rim(rng, n, clutter=clutter)
    cen, rad = _hypotheses(rng, pts)
    px, py = (np.ascontiguousarray(pts[::2, k], dtype=np.float32) for k in range(2))  # the sparse sample
    tol, n_sec = 0.0185, 90
    ref = _rim_coverage(px, py, cen, rad, tol, n_sec)
    got = _rim_coverage(px, py, cen, rad, tol, n_sec, enough=RIM_RESCORE, full=n_sec - 2)
    scored = got >= 0
    np.testing.assert_array_equal(got[scored], ref[scored])
    reached = np.cumsum(ref >= n_sec - 2)
    if reached[-1] >= RIM_RESCORE:
        k = int(np.searchsorted(reached, RIM_RESCORE))  # the circle that reaches the count
        assert not scored.all() or k >= len(ref) - 50
        assert scored[: k + 1].all() and np.count_nonzero(got >= n_sec - 2) >= RIM_RESCORE
        assert np.count_nonzero(scored) - (k + 1) < 50  # at most the rest of its chunk


@pytest.mark.parametrize("clutter", [0, 150])
def test_rim_window_fit_against_truth(clutter):
    """The rim's circle from its window (refine._fit_rim_window: one robust fit, then two refits on the inliers'
    window) against the simulated circle: centre and radius within 4 standard errors of the point noise
    (sigma / sqrt(n) per coordinate), with texture clutter in and around the window."""
    from fusedge.measure.refine import _fit_rim_window

    rng = np.random.default_rng(11 + clutter)
    n, noise, scale = 600, 0.002, 0.0185
    pts = _rim(rng, n, r=1.5, noise=noise)
    if clutter:  # clutter within the 3 px window about the seed radius and beyond it
        t = rng.uniform(0, 2 * np.pi, clutter)
        rr = 1.5 + rng.uniform(-4 * scale, 4 * scale, clutter)
        pts = np.vstack([pts, np.column_stack([0.03 + rr * np.cos(t), -0.02 + rr * np.sin(t)])])
    c0 = np.array([0.031, -0.018])  # a seed near the centre, as the vote leaves it
    dist = np.hypot(pts[:, 0] - c0[0], pts[:, 1] - c0[1])
    fit, sel = _fit_rim_window(pts, np.ones(len(pts), bool), dist, c0, 1.501, 3 * scale, scale)
    se = noise / np.sqrt(n)
    assert abs(fit.radius - 1.5) < 4 * se * np.sqrt(2)
    assert np.hypot(fit.center[0] - 0.03, fit.center[1] + 0.02) < 4 * se * np.sqrt(2) * 2
    assert fit.inliers[:n].mean() > 0.97  # the rim's own points kept
    assert np.isfinite(fit.coverage_deg) and fit.coverage_deg > 350
