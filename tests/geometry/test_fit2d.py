"""Geometric circle/line fits: truth, KCR, robustness; scipy.optimize.least_squares as the oracle."""

import numpy as np
from scipy.optimize import least_squares

from fusedge.geometry.fit2d import fit_circle, fit_line


def test_circle_fit_matches_scipy_oracle_on_an_arc(rng):
    th = rng.uniform(0, np.radians(120), 200)
    P = np.column_stack([3 + 10 * np.cos(th), -2 + 10 * np.sin(th)]) + rng.normal(0, 0.05, (200, 2))
    f = fit_circle(P, robust=False)
    ref = least_squares(lambda p: np.hypot(P[:, 0] - p[0], P[:, 1] - p[1]) - p[2], x0=[0, 0, 5]).x
    np.testing.assert_allclose([*f.center, f.radius], ref, atol=1e-8)


def test_circle_fit_kcr_and_outliers(rng):
    errs = []
    for _ in range(200):
        th = rng.uniform(0, 2 * np.pi, 200)
        P = np.column_stack([10 * np.cos(th), 10 * np.sin(th)]) + rng.normal(0, 0.5, (200, 2))
        errs.append(fit_circle(P, robust=False).radius - 10)
    # Full circle: std(R) = sigma / sqrt(N) = 0.0354 (limits.md D.2); 200 trials -> +-10 %.
    assert 0.9 * 0.0354 < np.std(errs) < 1.1 * 0.0354
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    P = np.column_stack([10 * np.cos(th), 10 * np.sin(th)]) + rng.normal(0, 0.01, (400, 2))
    bad = rng.choice(400, 80, replace=False)
    P[bad] *= rng.uniform(0.7, 0.9, (80, 1))  # 20 % points on an inner "wall" edge
    f = fit_circle(P, robust=True)
    assert abs(f.radius - 10) < 0.003 and np.hypot(*f.center) < 0.003
    assert not f.inliers[bad].any()
    assert abs(fit_circle(P, robust=False).radius - 10) > 0.1


def test_line_fit(rng):
    t = rng.uniform(-20, 20, 300)
    d = np.array([np.cos(0.4), np.sin(0.4)])
    P = np.outer(t, d) + [1, 2] + rng.normal(0, 0.02, (300, 1)) * [-d[1], d[0]]
    P[:30] += [3, -3]  # fibres
    f = fit_line(P, robust=True)
    assert abs(abs(f.direction @ d) - 1) < 1e-6
    assert f.distance([1, 2]) < 0.005 and f.n_points >= 268
    # Oracle for the clean part: principal axis of the inliers.
    Q = P[30:] - P[30:].mean(0)
    axis = np.linalg.svd(Q, full_matrices=False)[2][0]
    assert abs(abs(axis @ f.direction) - 1) < 1e-9


def test_principal_direction_matches_eigh():
    """The closed-form TLS direction against numpy.linalg.eigh (the oracle), up to sign."""
    from fusedge.geometry.fit2d import _principal_direction

    rng = np.random.default_rng(7)
    for _ in range(500):
        A = rng.normal(size=(2, 2)) * rng.choice([1e-6, 1.0, 1e3])
        S = A @ A.T
        S[0, 1] = S[1, 0] = S[0, 1] * rng.choice([0.0, 1.0])  # diagonal matrices included
        w, v = np.linalg.eigh(S)
        if w[1] - w[0] < 1e-9 * max(abs(w[1]), 1e-300):
            continue  # a repeated eigenvalue: any direction
        d = _principal_direction(S[0, 0], S[0, 1], S[1, 1])
        assert abs(np.linalg.norm(d) - 1) < 1e-12
        assert abs(abs(d @ v[:, 1]) - 1) < 1e-9


def test_circle_fit_without_coverage_is_the_same_fit(rng):
    # coverage=False leaves out only the coverage (NaN); the fit itself bit for bit, on an arc with outliers
    t = rng.uniform(0.3, 4.5, 400)
    P = np.column_stack([3 + 7 * np.cos(t), -2 + 7 * np.sin(t)]) + rng.normal(0, 0.01, (400, 2))
    P[::25] += rng.normal(0, 0.5, (16, 2))
    a = fit_circle(P, init=((3.1, -2.1), 6.9), robust=True, scale_floor=0.001, tol=1e-9)
    b = fit_circle(P, init=((3.1, -2.1), 6.9), robust=True, scale_floor=0.001, tol=1e-9, coverage=False)
    assert np.array_equal(a.center, b.center) and a.radius == b.radius and a.rms == b.rms
    assert np.array_equal(a.inliers, b.inliers) and np.array_equal(a.residuals, b.residuals)
    assert np.isnan(b.coverage_deg) and 230 < a.coverage_deg < 245  # the arc's 240 deg, less its end gaps
