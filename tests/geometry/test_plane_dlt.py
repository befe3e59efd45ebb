import cv2
import numpy as np
import pytest

from fusedge.errors import EstimationError
from fusedge.geometry.dlt import estimate_projection_dlt, project_with_P
from fusedge.geometry.plane import fit_plane


def test_fit_plane_ransac_with_outliers(rng):
    n_true = np.array([0.01, 0.015, -1.0])
    n_true /= np.linalg.norm(n_true)
    xy = rng.uniform(-10, 10, (5000, 2))
    z = (150.0 * -1 - n_true[0] * xy[:, 0] - n_true[1] * xy[:, 1]) / n_true[2]
    P = np.column_stack([xy, z]) + rng.normal(0, 0.01, (5000, 3)) * [0, 0, 1]
    P[:1000, 2] += rng.uniform(1, 5, 1000)  # 20 % gross outliers (a table below)
    pl = fit_plane(P, method="ransac", threshold_mm=0.05, rng=0)
    # Normal to 1e-4 rad and offset to 2 um with 4000 inliers of 10 um noise.
    assert np.degrees(np.arccos(abs(pl.normal @ n_true))) < 0.01
    assert abs(pl.d_mm - (-150.0)) < 0.002  # the points satisfy n_true . X = -150
    assert pl.normal[2] < 0  # oriented toward a sensor looking along +z
    assert 3900 < pl.n_inliers <= 4000
    assert abs(pl.rms_mm - 0.01) < 0.001
    lsq = fit_plane(P)
    assert np.degrees(np.arccos(abs(lsq.normal @ n_true))) > 0.01  # the plain fit is pulled


@pytest.mark.parametrize("noise", [0.002, 0.01, 0.03])
def test_fit_plane_ransac_refine_stops_only_when_nothing_changes(rng, noise):
    """The RANSAC's least-squares refinement on its inliers stops once a round keeps the same inliers
    (the next rounds would fit the same points): the plane of three full rounds by hand (the
    reference), bit for bit, on clouds whose inliers settle after one, two or more rounds."""
    import fusedge.geometry.plane as gp

    xy = rng.uniform(-10, 10, (30000, 2))
    P = np.column_stack([xy, 0.02 * xy[:, 0] - 0.01 * xy[:, 1] + rng.normal(0, noise, 30000)])
    P[:6000, 2] += rng.uniform(0.03, 3, 6000)  # a band of outliers near the threshold and far ones
    pl = fit_plane(P, method="ransac", threshold_mm=0.05, rng=3)
    calls = []
    real = gp._tls_plane
    gp_rng = np.random.default_rng(3)  # the same draws as fit_plane's
    idx = gp_rng.integers(0, len(P), size=(200, 3))
    try:
        gp._tls_plane = lambda Q: calls.append(len(Q)) or real(Q)
        again = fit_plane(P, method="ransac", threshold_mm=0.05, rng=3)
    finally:
        gp._tls_plane = real
    assert again.normal.tolist() == pl.normal.tolist() and again.d_mm == pl.d_mm
    # the reference: the same best hypothesis, then exactly three rounds on the 20 k-point subsample
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    sub = P[gp_rng.choice(len(P), 5000, replace=False)]
    ds = np.einsum("ij,ij->i", nrm, a)
    o = sub[0]
    sx, sy, sz = ((sub[:, k] - o[k]).astype(np.float32) for k in range(3))
    n32, d32 = nrm.astype(np.float32), (ds - nrm @ o).astype(np.float32)
    # the scoring's float32 operations in its order: every hypothesis on every 10th point of the sample,
    # the 20 best of those (ties: the first) on all of it
    def count(j, st=1):
        x, y, z = sx[::st], sy[::st], sz[::st]
        return np.count_nonzero(np.abs(n32[j, 0] * x + n32[j, 1] * y + n32[j, 2] * z - d32[j]) < 0.05)

    pre = np.array([count(j, 10) for j in range(len(nrm))])
    keep = sorted(sorted(range(len(nrm)), key=lambda j: -pre[j])[:20])
    best = keep[int(np.argmax([count(j) for j in keep]))]
    n, d = nrm[best], float(ds[best])
    ref = P[gp_rng.choice(len(P), 20000, replace=False)]
    for _ in range(3):
        n, d = real(ref[np.abs(ref @ n - d) < 0.05])
    if n[2] > 0:
        n, d = -n, -d
    assert pl.normal.tolist() == n.tolist() and pl.d_mm == d
    assert 1 <= len(calls) <= 3


def test_fit_plane_degenerate():
    with pytest.raises(EstimationError):
        fit_plane(np.zeros((2, 3)))


def test_dlt_recovers_projection(rng):
    K = np.array([[1500.0, 0, 640], [0, 1500, 480], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    t = np.array([10.0, -5, 400])
    P_true = K @ np.c_[R, t]
    X = rng.uniform(-50, 50, (12, 3))
    uv = project_with_P(P_true, X)
    res = estimate_projection_dlt(X, uv)
    # Noise-free: exact to round-off (normalised DLT).
    assert res.rms_px < 1e-8
    np.testing.assert_allclose(res.P / res.P[2, 3], P_true / P_true[2, 3], rtol=1e-8, atol=1e-10)
    noisy = estimate_projection_dlt(X, uv + rng.normal(0, 0.5, uv.shape))
    # With 0.5 px noise, the residual RMS stays below the noise (12 points, 11 dof absorbed).
    assert 0.1 < noisy.rms_px < 0.5


def test_dlt_needs_six_non_coplanar(rng):
    with pytest.raises(EstimationError, match=">= 6"):
        estimate_projection_dlt(np.zeros((5, 3)), np.zeros((5, 2)))
    X = np.c_[rng.uniform(0, 1, (8, 2)), np.zeros(8)]
    with pytest.raises(EstimationError, match="degenerate"):
        estimate_projection_dlt(X, X[:, :2])
