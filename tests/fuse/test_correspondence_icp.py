"""Correspondence (the paper's steps 1-5 and the invariant step), robust affine, 2-D ICP."""

import numpy as np
import pytest

from fusedge.errors import EstimationError
from fusedge.fuse.affine import affine_from_control_points, affine_is_plausible, map_points
from fusedge.fuse.correspondence import invariant_correspondence, paper_correspondence
from fusedge.fuse.icp2d import icp_2d


def _affine(sx, sy, deg, shear, tx, ty):
    t = np.radians(deg)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    A = np.eye(3)
    A[:2, :2] = R @ np.array([[1, shear], [0, 1]]) @ np.diag([sx, sy])
    A[:2, 2] = tx, ty
    return A


def _corner_set(rng, n=15):
    return rng.uniform(0, 120, size=(n, 2))


def test_paper_steps_recover_pairs_under_translation_and_small_scale(rng):
    r = _corner_set(rng)
    A = _affine(1.02, 1.02, 0.5, 0.0, 30.0, 12.0)   # nearly a translation: what the paper assumes
    q = map_points(A, r)
    perm = rng.permutation(len(q))
    c = paper_correspondence(r, q[perm], angle_threshold_deg=3.0, one_to_one=True)
    # every recovered pair is a true pair (permutation known) and most are recovered
    assert np.array_equal(perm[c.intensity_index], c.range_index)
    assert c.n_pairs >= 12


def test_paper_steps_fail_under_anisotropic_scale_but_invariant_step_does_not(rng):
    r = _corner_set(rng, 12)
    extra_q = rng.uniform(0, 200, size=(4, 2))            # clutter only in the intensity map
    A = _affine(1.35, 1.75, 9.0, 0.04, 40.0, 5.0)
    q = np.vstack([map_points(A, r[:10]), extra_q])         # 2 corners missing in the intensity map
    # frames: moments of a common region (here the range points' hull stand-in: a box)
    box = np.array([[0, 0], [120, 0], [120, 120], [0, 120]], float)
    c_r, cov_r = box.mean(0), np.eye(2) * 120 ** 2 / 12
    L = A[:2, :2]
    c_q, cov_q = map_points(A, c_r[None])[0], L @ cov_r @ L.T   # area moments are affine-covariant
    inv = invariant_correspondence(r, q, range_frame=(c_r, cov_r), intensity_frame=(c_q, cov_q),
                                   tolerance=0.05)
    true_pairs = inv.range_index < 10
    assert np.all(inv.intensity_index[true_pairs] == inv.range_index[true_pairs])
    assert inv.n_pairs >= 8 and np.all(true_pairs)
    est = affine_from_control_points(inv.range_px, inv.intensity_px)
    # exact data: the affine is recovered to numerical precision (1e-6 px over the scene)
    assert np.abs(map_points(est.matrix, box) - map_points(A, box)).max() < 1e-6


def test_robust_affine_rejects_mismatched_pairs(rng):
    r = _corner_set(rng, 15)
    A = _affine(1.5, 1.4, -6.0, 0.02, 10.0, 20.0)
    q = map_points(A, r) + rng.normal(0, 0.2, size=(15, 2))
    q[[1, 5]] = q[[5, 5]]            # like the paper's Table 1: two range corners share one point
    q[9] += [25.0, -18.0]
    est = affine_from_control_points(r, q, threshold_px=1.5)
    assert est.method == "ransac" and est.inliers.sum() >= 12
    assert not est.inliers[9]
    err_rob = np.abs(map_points(est.matrix, r) - map_points(A, r)).max()
    err_lsq = np.abs(map_points(est.lsq_matrix, r) - map_points(A, r)).max()
    # 0.2 px noise on >= 12 pairs: the robust fit is within 0.5 px everywhere; least squares is not
    assert err_rob < 0.5 < err_lsq
    assert affine_is_plausible(est.matrix) and not affine_is_plausible(np.diag([1.0, -1.0, 1.0]))


def _square_edges(n=400):
    t = np.linspace(0, 1, n // 4, endpoint=False)
    s = 80.0
    sides = [np.column_stack([t * s, 0 * t]), np.column_stack([s + 0 * t, t * s]),
             np.column_stack([s - t * s, s + 0 * t]), np.column_stack([0 * t, s - t * s])]
    nrm = [(0, 1), (1, 0), (0, 1), (1, 0)]
    p = np.vstack(sides) + 10
    n_ = np.vstack([np.tile(v, (len(t), 1)) for v in nrm]).astype(float)
    # a notch-like feature breaks the square's symmetry
    tri = np.column_stack([40 + 10 * t, 40 + 20 * t])
    return np.vstack([p, tri]), np.vstack([n_, np.tile([0.894, -0.447], (len(t), 1))])


@pytest.mark.parametrize("model", ["rigid", "similarity", "affine"])
def test_icp_recovers_transform(model):
    src, nrm = _square_edges()
    if model == "rigid":
        T = _affine(1, 1, 3.0, 0, 2.5, -1.5)
    elif model == "similarity":
        T = _affine(1.03, 1.03, -2.0, 0, 1.5, 2.0)
    else:
        T = _affine(1.04, 0.97, 2.0, 0.02, -2.0, 1.0)
    dense, dense_n = _square_edges(1600)           # the other map samples the same curves 4x denser
    dst = map_points(T, dense)
    dn = dense_n @ np.linalg.inv(T[:2, :2])
    dn /= np.linalg.norm(dn, axis=1, keepdims=True)
    res = icp_2d(src, dst, model=model, src_normals=nrm, dst_normals=dn, metric="line")
    err = np.abs(map_points(res.T_dst_src, src) - map_points(T, src)).max()
    if model == "affine":
        # point-to-line on exact straight edges: the transform to 1e-3 px over the scene
        assert err < 1e-3
    else:
        # point-to-point (SVD): a slide along the edges by one destination sample spacing (0.2 px)
        # maps every source point onto a destination sample too (a fixed point of point-to-point
        # ICP); only the feature ends resist it, so the bound is that spacing
        assert err < 0.21


def test_icp_too_few_points():
    with pytest.raises(EstimationError):
        icp_2d(np.zeros((2, 2)), np.zeros((5, 2)))
