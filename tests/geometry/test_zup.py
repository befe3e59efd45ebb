"""geometry.zup: the z-up turn and the camera's side of a cloud (shared by measure and calibrate)."""

import numpy as np

from fusedge.geometry.zup import Z_UP_TURN, camera_z_offset_mm


def _rot(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def test_turn_is_a_proper_rotation_and_its_own_inverse():
    assert np.array_equal(Z_UP_TURN @ Z_UP_TURN, np.eye(3))
    assert np.isclose(np.linalg.det(Z_UP_TURN), 1.0)


def test_offset_of_a_known_pose():
    # X_cam = X + (0, 0, 100): the camera's centre at z = -100; the points' finite z have median 2
    z = np.array([1.0, 3.0, np.nan, 2.0])
    assert camera_z_offset_mm(np.eye(3), np.array([0.0, 0.0, 100.0]), z) == -102.0
    assert np.isnan(camera_z_offset_mm(np.eye(3), np.zeros(3), np.array([np.nan, np.nan])))


def test_turned_cloud_and_camera_give_the_opposite_side():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = _rot(*rng.uniform(-0.4, 0.4, 3))
        t = np.array([*rng.uniform(-20, 20, 2), rng.uniform(150, 400)])
        P = np.column_stack([rng.uniform(-30, 30, (101, 2)), rng.normal(0, 2, 101)])
        C = -R.T @ t  # the camera's centre in the cloud frame (X_cam = R X + t)
        off = camera_z_offset_mm(R, t, P[:, 2])
        assert np.isclose(off, C[2] - np.median(P[:, 2]), rtol=0, atol=1e-9) and off < 0
        # the same scene with the cloud turned (z up) and the camera expressed for it: R F, t
        F = Z_UP_TURN
        assert camera_z_offset_mm(R @ F, t, (P @ F)[:, 2]) == -off
