import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fusedge.errors import ShapeError
from fusedge.geometry.camera import Camera
from fusedge.types import Plane


def _camera(rng, dist=(-0.12, 0.05, 0.001, -0.0015, 0.01)):
    K = np.array([[2400.0, 0.0, 812.0], [0, 2380.0, 598.0], [0, 0, 1]])
    rvec = rng.normal(size=3) * 0.15
    R = cv2.Rodrigues(rvec)[0]
    t = np.array([3.0, -2.0, 180.0])
    return Camera.create(K, dist, R, t, (1600, 1200)), rvec


def _points(rng, n=500):
    return np.column_stack([rng.uniform(-20, 20, n), rng.uniform(-15, 15, n), rng.uniform(-5, 5, n)])


def test_project_matches_opencv(rng):
    cam, rvec = _camera(rng)
    X = _points(rng)
    ours = cam.project(X)
    ref = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2)
    # Same closed-form model evaluated in double precision: agreement to round-off.
    np.testing.assert_allclose(ours, ref, atol=1e-8)


def test_undistort_matches_opencv_and_inverts_projection(rng):
    cam, rvec = _camera(rng)
    X = _points(rng)
    uv = cam.project(X)
    ideal = cam.undistort_pixels(uv)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, None, cam.K, criteria=crit).reshape(-1, 2)
    # OpenCV's fixed-point iteration converges to ~1e-6 px; ours is Newton to round-off.
    np.testing.assert_allclose(ideal, ref, atol=1e-5)
    # Exact inverse: ideal pixels = pinhole projection without distortion.
    Xc = cam.to_camera(X)
    pin = cam.normalized_to_pixels(Xc[:, :2] / Xc[:, 2:])
    np.testing.assert_allclose(ideal, pin, atol=1e-9)


def test_rays_hit_the_points_and_plane_intersection(rng):
    cam, _ = _camera(rng)
    n = np.array([0.01, -0.02, -1.0])
    n /= np.linalg.norm(n)
    X = _points(rng)
    X -= np.outer(X @ n - 4.0, n)  # put the points on the plane n.X = 4
    uv = cam.project(X)
    back = cam.intersect_plane(uv, Plane(normal=n, d_mm=4.0))
    # Round trip through distortion, undistortion and the plane: 1e-9 mm.
    np.testing.assert_allclose(back, X, atol=1e-9)
    o, d = cam.pixel_rays(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(o, -cam.R.T @ cam.t)


def test_behind_camera_is_nan(rng):
    cam, _ = _camera(rng, dist=())
    X = np.array([[0.0, 0.0, -1000.0]])
    assert np.all(np.isnan(cam.project(X)))


def test_from_projection_matrix_round_trip(rng):
    cam, _ = _camera(rng, dist=())
    P = cam.P * -3.7  # arbitrary scale and sign
    cam2 = Camera.from_projection_matrix(P)
    X = _points(rng)
    np.testing.assert_allclose(cam2.project(X), cam.project(X), atol=1e-7)
    np.testing.assert_allclose(cam2.K, cam.K, atol=1e-6)


def test_shape_errors():
    with pytest.raises(ShapeError, match="K"):
        Camera.create(np.eye(2))
    with pytest.raises(ShapeError, match="dist"):
        Camera.create(np.eye(3), dist=np.zeros(6))
    cam = Camera.create(np.eye(3))
    with pytest.raises(ShapeError, match="points_mm"):
        cam.project(np.zeros((4, 2)))


@settings(max_examples=40, deadline=None)
@given(k1=st.floats(-0.3, 0.3), k2=st.floats(-0.1, 0.1), p1=st.floats(-0.003, 0.003),
       p2=st.floats(-0.003, 0.003), x=st.floats(-0.35, 0.35), y=st.floats(-0.3, 0.3))
def test_distortion_round_trip_property(k1, k2, p1, p2, x, y):
    cam = Camera.create(np.eye(3), (k1, k2, p1, p2, 0.0))
    xy = np.array([[x, y]])
    back = cam.undistort_normalized(cam.distort_normalized(xy))
    # Within the monotonic range of the model Newton inverts it to round-off.
    np.testing.assert_allclose(back, xy, atol=1e-10)
