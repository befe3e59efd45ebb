"""`fusedge calibrate camera`: synthetic checkerboards with a known camera, and the LaserMat photos
of the 9 mm and 29 mm boards (../shared/data/lasermat_laser_triangulation)."""

import functools
import json

import cv2
import numpy as np
import pytest

from fusedge.errors import NothingFoundError
from fusedge.reconstruct.calibrate_camera import calibrate_camera, find_board_corners

LASERMAT = "lasermat_laser_triangulation"
K_TRUE = np.array([[900.0, 0, 327.0], [0, 900.0, 236.0], [0, 0, 1]])
D_TRUE = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])


@functools.lru_cache(maxsize=2)
def _rays(w, h, ss):
    """Undistorted normalised coordinates of every (sub)pixel: the slow part, shared by the views."""
    from fusedge.geometry.camera import Camera

    u, v = np.meshgrid((np.arange(w * ss) + 0.5) / ss - 0.5, (np.arange(h * ss) + 0.5) / ss - 0.5)
    pts = np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)
    cam = Camera.create(K_TRUE, D_TRUE)
    return cam.undistort_normalized(cam.pixels_to_normalized(pts))


def _render_board(rvec, tvec, *, size=(640, 480), cols=9, rows=7, square=20.0, ss=2):
    """Ray-cast a (cols+1) x (rows+1)-square checkerboard seen by K_TRUE/D_TRUE (supersampled)."""
    w, h = size
    xy = _rays(w, h, ss)
    R, _ = cv2.Rodrigues(rvec)
    d = np.column_stack([xy, np.ones(len(xy))]) @ R  # rays in the board frame
    o = -R.T @ tvec
    s = -o[2] / d[:, 2]
    X = o + s[:, None] * d
    i = np.floor(X[:, 0] / square + 1).astype(int)
    j = np.floor(X[:, 1] / square + 1).astype(int)
    inside = (i >= 0) & (i <= cols) & (j >= 0) & (j <= rows) & (s > 0)
    val = np.where(inside, np.where((i + j) % 2 == 0, 30.0, 220.0), 180.0)
    img = val.reshape(h, ss, w, ss).mean(axis=(1, 3))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_synthetic_multi_view_recovers_camera(rng):
    poses = [([0.3, -0.2, 0.05], [-80, -60, 450]), ([-0.35, 0.1, 0.1], [-90, -50, 480]),
             ([0.1, 0.4, -0.1], [-70, -75, 420]), ([-0.2, -0.35, 0.0], [-85, -55, 500]),
             ([0.4, 0.3, 0.2], [-60, -80, 470])]
    boards = []
    for rv, tv in poses:
        img = _render_board(np.array(rv, float), np.array(tv, float))
        img = np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)
        boards.append(find_board_corners(img, (9, 7), square_mm=20.0))
    assert all(len(b.uv_px) == 63 for b in boards)  # all 9 x 7 inner corners
    cal = calibrate_camera(boards, (640, 480))
    # Five well-spread views, 63 corners each, 1 GL noise: OpenCV's covariance gives ~0.5 px for f
    # and ~1 px for the principal point; the bounds allow 3 sigma.
    assert cal.rms_px < 0.2
    assert cal.camera.K[0, 0] == pytest.approx(900.0, abs=3.0)
    assert cal.camera.K[1, 1] == pytest.approx(900.0, abs=3.0)
    assert cal.camera.K[0, 2] == pytest.approx(327.0, abs=3.0)
    assert cal.camera.K[1, 2] == pytest.approx(236.0, abs=3.0)
    # k1, k2, k3 trade off against each other; what must match is the distortion itself: the
    # pixel displacement it causes where the boards were seen (extrapolated beyond them, the three
    # radial terms diverge).
    from fusedge.geometry.camera import Camera

    g = np.vstack([b.uv_px for b in boards])
    true_cam = Camera.create(K_TRUE, D_TRUE)
    diff = cal.camera.undistort_pixels(g) - true_cam.undistort_pixels(g)
    assert np.abs(diff).max() < 0.3
    # The metric scale comes from the square size: the camera's distance to the first board's plane
    # (whichever corner the detector took as the board origin).
    R0, _ = cv2.Rodrigues(np.array(poses[0][0], float))
    true_dist = abs((-R0.T @ np.array(poses[0][1], float))[2])
    assert abs(cal.camera.center_mm[2]) == pytest.approx(true_dist, rel=0.005)


def test_no_board():
    with pytest.raises(NothingFoundError):
        find_board_corners(np.full((120, 160), 128, np.uint8), (5, 4), square_mm=10.0)


def test_real_29mm_board(shared_data):
    """checker29.jpg: 5 x 6 inner corners found (measured: 30); one photo fixes the focal length with the
    principal point at the centre: measured 3238 px, 3.6 % above the nominal 25 mm / 8 um = 3125 px
    (the figure is 1696 x 1709, the sensor 1710 x 1690: resampling or cropping is unknown)."""
    img = cv2.imread(str(shared_data / LASERMAT / "checker29.jpg"), cv2.IMREAD_GRAYSCALE)
    b = find_board_corners(img, (5, 6), square_mm=29.0, scale=0.5)
    assert len(b.uv_px) == 30
    cal = calibrate_camera([b], (img.shape[1], img.shape[0]))
    assert cal.rms_px < 1.0
    assert cal.camera.K[0, 0] == pytest.approx(3125.0, rel=0.10)
    # Scale: the same photo with the square stated twice as large puts the board twice as far.
    b2 = find_board_corners(img, (5, 6), square_mm=58.0, scale=0.5)
    cal2 = calibrate_camera([b2], (img.shape[1], img.shape[0]))
    assert cal2.board_distance_mm[0] == pytest.approx(2 * cal.board_distance_mm[0], rel=1e-6)
    assert cal2.camera.K[0, 0] == pytest.approx(cal.camera.K[0, 0], rel=1e-6)


def test_real_9mm_board_corners(shared_data):
    """checker09.jpg: the sector detector finds a 21 x 18 grid (measured: 378 corners) of the larger,
    partly cut board; the corners fit one plane's homography to 1.44 px RMS (measured; board
    bending and lens distortion over a strongly tilted board).  A pinhole with the principal point
    at the image centre does not fit this photo (19 px), so it cannot fix a focal length alone:
    the figure is probably cropped off-centre."""
    img = cv2.imread(str(shared_data / LASERMAT / "checker09.jpg"), cv2.IMREAD_GRAYSCALE)
    b = find_board_corners(img, (10, 20), square_mm=9.0)
    assert len(b.uv_px) >= 300
    H, _ = cv2.findHomography(b.board_mm[:, :2], b.uv_px, 0)
    pr = cv2.perspectiveTransform(b.board_mm[:, None, :2], H).reshape(-1, 2)
    assert np.sqrt(np.mean(np.sum((pr - b.uv_px) ** 2, axis=1))) < 2.0
    # Adjacent corners are one square apart on the board: 9 mm.
    d = np.diff(b.board_mm[: b.grid_shape[0], 0])
    np.testing.assert_allclose(d, 9.0)


def test_cli(shared_data, tmp_path, cli):
    out = tmp_path / "cam.json"
    code, stdout, err = cli("calibrate", "camera", shared_data / LASERMAT / "checker29.jpg", "--square-mm", 29,
                            "--pattern", "5x6", "--detect-scale", 0.5, "--out", out, "--json")
    assert code == 0, err
    r = json.loads(out.read_text())
    assert r["n_corners"] == [30] and r["image_size"] == [1696, 1709]
    from fusedge.io.calibration import read_calibration

    cam = read_calibration(out)  # the shared calibration format
    assert cam.K[0, 0] == pytest.approx(r["K"][0][0])
    code, _, err = cli("calibrate", "camera", tmp_path / "missing.jpg", "--square-mm", 9, "--pattern", "5x6")
    assert code == 2 and err.startswith("fusedge: error:")
    code, _, err = cli("calibrate", "camera", shared_data / LASERMAT / "checker29.jpg", "--square-mm", 9,
                       "--pattern", "five")
    assert code == 2
