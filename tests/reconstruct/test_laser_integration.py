"""The laser integration stage against independent oracles: the merge of overlapping views against a
brute-force nearest-neighbour search, the height map's Clough-Tocher surface fit against SciPy's
``griddata(method="cubic")`` and the true surface."""

import numpy as np
import pytest
from scipy.interpolate import griddata

from fusedge.reconstruct.laser.integration import barycentric_transforms, grid_height_map, merge_views


def _merge_oracle(views, radius):
    """merge_views by a full distance matrix and explicit loops (no KD-tree)."""
    acc = [np.array(p, float) for p in views[0]]
    cnt = [1] * len(acc)
    n_overlap = 0
    for V in views[1:]:
        A = np.array(acc)
        d = np.linalg.norm(V[:, None, :] - A[None, :, :], axis=2)
        nn = np.argmin(d, axis=1)
        hit = d[np.arange(len(V)), nn] < radius
        sums = {}
        for p, j, h in zip(V, nn, hit):
            if h:
                sums.setdefault(int(j), []).append(p)
        for j, ps in sums.items():
            acc[j] = (acc[j] * cnt[j] + np.sum(ps, axis=0)) / (cnt[j] + len(ps))
            cnt[j] += len(ps)
        n_overlap += int(hit.sum())
        acc += [p for p, h in zip(V, hit) if not h]
        cnt += [1] * int((~hit).sum())
    return np.array(acc), n_overlap


def test_merge_views_against_brute_force(rng):
    base = rng.uniform(0, 10, (300, 3))
    views = [base[:200], base[100:] + rng.normal(0, 0.05, (200, 3)), rng.uniform(0, 10, (150, 3))]
    got = merge_views(views, radius_mm=0.25)
    want, n_overlap = _merge_oracle(views, 0.25)
    assert got.n_overlap == n_overlap > 50  # the second view overlaps the first by 100 points
    np.testing.assert_allclose(got.points_mm, want, rtol=0, atol=1e-12)
    # the first view that saw each merged point: view 0's 200, then views 1 and 2's new points in order
    assert got.view_index[:200].tolist() == [0] * 200
    assert np.all(np.diff(got.view_index) >= 0) and set(got.view_index[200:].tolist()) == {1, 2}


def test_height_map_against_griddata_and_truth(rng):
    # a smooth surface sampled by one point per 0.5 mm cell (jittered), no steps and no platform
    def f(x, y):
        return 5.0 + 0.3 * np.sin(x / 6.0) + 0.2 * np.cos(y / 5.0)

    pitch = 0.5
    gx, gy = np.meshgrid(np.arange(0, 30, pitch), np.arange(0, 24, pitch))
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.2, 0.2, (gx.size, 2))
    P = np.column_stack([xy, f(xy[:, 0], xy[:, 1])])
    hm = grid_height_map(P, pitch_mm=pitch, median_size=1, margin_mm=0.0)
    cx, cy = hm.cell_centres_mm()
    inside = (cx > 2) & (cx < 27) & (cy > 2) & (cy < 21)  # away from the border of the samples
    H = hm.height_mm
    assert np.isfinite(H[inside]).all()
    oracle = griddata(P[:, :2], P[:, 2], (cx[inside], cy[inside]), method="cubic")
    # the gradient estimation is capped (100 iterations, 1e-4) where griddata's runs to 400 / 1e-6
    np.testing.assert_allclose(H[inside], oracle, rtol=0, atol=1e-4)
    np.testing.assert_allclose(H[inside], f(cx[inside], cy[inside]), rtol=0, atol=2e-3)


def test_barycentric_transforms_against_scipy(rng):
    # SciPy's own (LAPACK, triangle by triangle) as the oracle, on a jittered grid (the height
    # map's samples: slivers on the hull) and a random set; a degenerate (collinear) triangle is
    # NaN in both
    from scipy.spatial import Delaunay
    from scipy.spatial._qhull import _get_barycentric_transforms

    gx, gy = np.meshgrid(np.arange(0, 40, 0.5), np.arange(0, 30, 0.5))
    grid = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.2, 0.2, (gx.size, 2))
    for pts in (grid, rng.uniform(-50, 50, (3000, 2))):
        tri = Delaunay(pts)
        want = tri.transform
        got = barycentric_transforms(tri.points, tri.simplices)
        assert got.shape == want.shape and np.isfinite(got).all()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 1.0]])
    simplices = np.array([[0, 1, 2], [0, 1, 3]], dtype=np.intc)
    want = _get_barycentric_transforms(pts, simplices, np.finfo(float).eps)
    got = barycentric_transforms(pts, simplices)
    assert np.isnan(got[0]).all() and np.isnan(want[0]).all()
    np.testing.assert_allclose(got[1], want[1], rtol=1e-12)


@pytest.mark.parametrize("n", [3, 4])
def test_height_map_of_too_few_points(n):
    P = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)[:n]
    if n < 4:
        with pytest.raises(Exception, match="too few points"):
            grid_height_map(P)
    else:
        hm = grid_height_map(P, margin_mm=0.5)
        assert np.nanmax(hm.height_mm) == pytest.approx(1.0)
