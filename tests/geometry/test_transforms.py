import json

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from fusedge.errors import EstimationError
from fusedge.geometry.transforms import apply_transform, fit_transform, horn_quaternion

PAPER_EQ9 = np.array([[1.4152, -0.0363, 31.9664], [0.0046, 1.6523, -341.7584]])


def test_table1_gives_paper_eq9(shared_data):
    d = np.loadtxt(shared_data / "paper-table1.csv", delimiter=",", skiprows=1)
    fit = fit_transform(d[:, :2], d[:, 2:], model="affine")
    # The paper prints 4 decimals: the linear part agrees to rounding, the translation to 1e-3.
    np.testing.assert_allclose(fit.matrix[:2, :2], PAPER_EQ9[:, :2], atol=5e-5)
    np.testing.assert_allclose(fit.matrix[:2, 2], PAPER_EQ9[:, 2], atol=1e-3)


def test_fit_transform_cli_table1(cli, shared_data):
    code, out, _ = cli("fit-transform", shared_data / "paper-table1.csv", "--model", "affine")
    assert code == 0
    r = json.loads(out)
    assert r["schema_version"] == 1 and len(r["inliers"]) == 15
    m = np.array(r["matrix"])
    np.testing.assert_allclose(np.round(m[:2, :2], 4), PAPER_EQ9[:, :2], atol=1e-12)
    np.testing.assert_allclose(m[:2, 2], PAPER_EQ9[:, 2], atol=1e-3)
    code, out, _ = cli("fit-transform", shared_data / "paper-table1.csv", "--robust", "--method", "ransac",
                       "--threshold", "5")
    assert code == 0 and len(json.loads(out)["inliers"]) < 15


def test_fit_transform_cli_bad_inputs(cli, tmp_path):
    code, _, err = cli("fit-transform", tmp_path / "missing.csv")
    assert code == 2 and "missing.csv" in err and "Traceback" not in err
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c,d\n1,2,3,4\n")
    code, _, err = cli("fit-transform", bad)
    assert code == 2 and "header" in err
    nan = tmp_path / "nan.csv"
    nan.write_text("x,y,x_prime,y_prime\n1,2,3,nan\n")
    assert cli("fit-transform", nan)[0] == 2
    few = tmp_path / "few.csv"
    few.write_text("x,y,x_prime,y_prime\n1,2,3,4\n5,6,7,8\n")
    code, _, err = cli("fit-transform", few)
    assert code == 2 and "needs >= 3" in err


def _random_rigid3(rng):
    R = Rotation.random(random_state=rng).as_matrix()
    return R, rng.uniform(-50, 50, 3)


def test_horn_equals_svd_and_opencv(rng):
    R, t = _random_rigid3(rng)
    src = rng.uniform(-30, 30, (60, 3))
    dst = src @ R.T + t + rng.normal(0, 0.05, (60, 3))
    Rh, th = horn_quaternion(src, dst)
    svd = fit_transform(src, dst, model="rigid", rigid_method="svd").matrix
    # Both closed forms solve the same least-squares problem: identical to round-off.
    np.testing.assert_allclose(Rh, svd[:3, :3], atol=1e-10)
    np.testing.assert_allclose(th, svd[:3, 3], atol=1e-8)
    # Oracle: SciPy's Kabsch solver (align_vectors on the centred points).
    rot, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(rot.as_matrix(), Rh, atol=1e-9)


def test_similarity_affine_projective_recover_truth(rng):
    src = rng.uniform(0, 500, (40, 2))
    ang = 0.3
    S = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]]) * 1.7
    sim = np.eye(3); sim[:2, :2] = S; sim[:2, 2] = [12, -40]
    aff = np.array([[1.4, -0.1, 30], [0.05, 1.65, -300], [0, 0, 1.0]])
    hom = np.array([[1.1, 0.05, 10], [-0.02, 0.95, 5], [1e-4, -2e-4, 1.0]])
    for model, T in (("similarity", sim), ("affine", aff), ("projective", hom)):
        dst = apply_transform(T, src)
        fit = fit_transform(src, dst, model=model)
        np.testing.assert_allclose(fit.matrix / fit.matrix[2, 2], T, rtol=1e-8, atol=1e-9)
        assert fit.rms < 1e-8
    # Oracle for the homography: OpenCV.
    H_cv = cv2.findHomography(src, apply_transform(hom, src), 0)[0]
    np.testing.assert_allclose(fit.matrix, H_cv, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("robust", ["ransac", "lmeds"])
def test_robust_affine_rejects_mismatches(rng, robust):
    src = rng.uniform(0, 400, (30, 2))
    A = np.array([[1.5, 0.1, 20], [-0.05, 1.6, -100], [0, 0, 1]])
    dst = apply_transform(A, src) + rng.normal(0, 0.3, (30, 2))
    bad = [0, 5, 11, 17, 23, 29]
    dst[bad] += rng.uniform(20, 80, (6, 2))  # 20 % mismatched pairs
    fit = fit_transform(src, dst, model="affine", robust=robust, threshold=2.0)
    assert not fit.inliers[bad].any() and fit.n_inliers == 24
    # 24 inliers of 0.3 px noise: corner error well under 1 px.
    np.testing.assert_allclose(apply_transform(fit.matrix, src), apply_transform(A, src), atol=0.5)
    plain = fit_transform(src, dst, model="affine")
    assert plain.rms > 5 * fit.rms


def test_degenerate_inputs():
    with pytest.raises(EstimationError):
        fit_transform(np.zeros((2, 2)), np.zeros((2, 2)), model="affine")
    collinear = np.c_[np.arange(5.0), np.arange(5.0)]
    with pytest.raises(EstimationError):
        fit_transform(collinear, collinear, model="affine")


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_rigid_round_trip_property(seed):
    rng = np.random.default_rng(seed)
    R, t = _random_rigid3(rng)
    src = rng.uniform(-10, 10, (8, 3))
    dst = src @ R.T + t
    for method in ("horn", "svd"):
        T = fit_transform(src, dst, model="rigid", rigid_method=method).matrix
        ang = np.linalg.norm(Rotation.from_matrix(T[:3, :3] @ R.T).as_rotvec())
        assert ang < 1e-9 and np.linalg.norm(T[:3, 3] - t) < 1e-8
        # Inverse round trip.
        np.testing.assert_allclose(apply_transform(np.linalg.inv(T), dst), src, atol=1e-9)
