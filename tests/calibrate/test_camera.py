"""`fusedge calibrate camera`: simulated boards of a known camera (`fusedge.sim.calibration`), the
self-checks, and the LaserMat photos of the 9 mm and 29 mm boards (../shared/data/lasermat_laser_triangulation)."""

import functools
import json

import cv2
import numpy as np
import pytest

from fusedge.calibrate.boards import Board, board_from_dict, detect_board, find_board_corners, read_board
from fusedge.calibrate.camera import calibrate_camera
from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.sim.calibration import BoardSpec, simulate_camera_views

LASERMAT = "lasermat_laser_triangulation"


def _board(spec: BoardSpec) -> Board:
    return board_from_dict({"board": __import__("tomllib").loads(spec.toml())["board"]})


@functools.lru_cache(maxsize=4)
def _capture(seed, kind="checkerboard", n_views=25, parallel=False):
    spec = {"checkerboard": BoardSpec(),
            "charuco": BoardSpec("charuco", (9, 7), 10.0, 7.5),
            "circles": BoardSpec("circles", (7, 6), 10.0, diameter_mm=5.0),
            "acircles": BoardSpec("circles", (4, 11), 8.0, diameter_mm=5.0, asymmetric=True)}[kind]
    return simulate_camera_views(seed, board=spec, n_views=n_views, parallel=parallel)


def _errors(cal, cap):
    K, Kt = cal.camera.K, cap.camera.K
    rel_f = np.array([K[0, 0] / Kt[0, 0] - 1, K[1, 1] / Kt[1, 1] - 1])
    d_pp = np.array([K[0, 2] - Kt[0, 2], K[1, 2] - Kt[1, 2]])
    z = np.array([(K[0, 0] - Kt[0, 0]) / cal.std["fx"], (K[1, 1] - Kt[1, 1]) / cal.std["fy"],
                  d_pp[0] / cal.std["cx"], d_pp[1] / cal.std["cy"]])
    return rel_f, d_pp, z


def test_simulated_checkerboard_recovers_camera():
    """25 views of a 15 x 11 checkerboard, 960 x 720 px: the issue's bounds (f 0.05 %, principal
    point 0.3 px) and the reported std honest to 3 sigma; the distortion within 0.1 px where seen."""
    cap = _capture(1)
    board = _board(cap.board)
    views = [detect_board(im, board, view=f"v{i}") for i, im in enumerate(cap.images)]
    assert all(len(v.uv_px) >= 165 for v in views)
    cal = calibrate_camera(views, cap.camera.image_size, board=board)
    rel_f, d_pp, z = _errors(cal, cap)
    assert np.abs(rel_f).max() < 5e-4
    assert np.abs(d_pp).max() < 0.3
    assert np.abs(z).max() < 3
    assert cal.rms_px < 0.1 and cal.warnings == []
    assert cal.noise_px == pytest.approx(cal.rms_px, rel=0.6)  # the grids' own noise explains the rms
    from fusedge.geometry.camera import Camera

    g = np.vstack([v.uv_px for v in views])
    true_cam = Camera.create(cap.camera.K, cap.camera.dist)
    diff = cal.camera.undistort_normalized(cal.camera.pixels_to_normalized(g)) - \
        true_cam.undistort_normalized(true_cam.pixels_to_normalized(g))
    assert np.abs(diff).max() * cap.camera.K[0, 0] < 0.1


@pytest.mark.parametrize("kind", ["charuco", "circles", "acircles"])
def test_simulated_other_boards(kind):
    """ChArUco and circle grids (with the ellipse-centre correction), 12 views: f within 0.05 %, the
    principal point within 1 px (fewer features than the checkerboard, 40-50 per view: its std is
    0.1-0.6 px), and inside 3 sigma."""
    cap = _capture(0, kind, n_views=12)
    board = _board(cap.board)
    views = [detect_board(im, board, view=f"v{i}") for i, im in enumerate(cap.images)]
    cal = calibrate_camera(views, cap.camera.image_size, board=board)
    rel_f, d_pp, z = _errors(cal, cap)
    assert np.abs(rel_f).max() < 5e-4
    assert np.abs(d_pp).max() < 1.0
    assert np.abs(z).max() < 3
    if kind != "charuco":
        assert cal.ellipse_bias_px > 0.05  # perspective moves the ellipse centroids by a tenth of a pixel


def test_circle_bias_correction_matters():
    """Without diameter_mm the ellipse-centre bias stays in the data: the focal length is off by
    10 sigma on these views (measured), with the correction inside 3 sigma."""
    cap = _capture(1, "circles", n_views=12)
    with_d = _board(cap.board)
    without = Board("circles", with_d.size, with_d.square_mm)
    views = [detect_board(im, with_d) for im in cap.images]
    c1 = calibrate_camera(views, cap.camera.image_size, board=with_d)
    c0 = calibrate_camera(views, cap.camera.image_size, board=without)
    assert any("not corrected" in w for w in c0.warnings)
    assert np.abs(_errors(c0, cap)[2][:2]).min() > 5
    assert np.abs(_errors(c1, cap)[2]).max() < 3


def test_charuco_partial_view_ids_match_truth():
    """ChArUco corners keep their identity when half the board is hidden: each detected corner lies
    within 0.15 px of the true projection of the board corner its id names."""
    cap = _capture(0, "charuco", n_views=12)
    board = _board(cap.board)
    img = cap.images[0].copy()
    img[:, : img.shape[1] // 2] = 90
    v = detect_board(img, board)
    assert 6 <= len(v.ids) < (board.size[0] - 1) * (board.size[1] - 1)
    from fusedge.sim.render import SimCamera

    R, t = cap.poses[0]
    c = cap.camera
    truth = SimCamera(c.K, c.dist, R, t, c.image_size).project(v.board_mm)
    assert np.abs(truth - v.uv_px).max() < 0.15


def test_parallel_views_refused():
    cap = _capture(3, n_views=6, parallel=True)
    board = _board(cap.board)
    views = [detect_board(im, board) for im in cap.images]
    with pytest.raises(EstimationError, match="parallel planes"):
        calibrate_camera(views, cap.camera.image_size)


def test_no_board():
    with pytest.raises(NothingFoundError, match="blank.png"):
        detect_board(np.full((240, 320), 128, np.uint8), Board.checkerboard((5, 4), 10.0), view="blank.png")


def test_board_toml(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text('[board]\nkind = "charuco"\nsquares = [8, 6]\nsquare_mm = 15\nmarker_mm = 11\n'
                 'dictionary = "DICT_5X5_100"\n')
    b = read_board(p)
    assert b.kind == "charuco" and b.object_points_mm().shape == (35, 3)
    for text, msg in (('[board]\nkind = "hexagons"\n', "kind"),
                      ('[board]\nkind = "checkerboard"\ninner_corners = [9]\nsquare_mm = 5\n', "inner_corners"),
                      ('[board]\nkind = "charuco"\nsquares = [8, 6]\nsquare_mm = 15\nmarker_mm = 16\n'
                       'dictionary = "DICT_5X5_100"\n', "marker_mm"),
                      ('[board]\nkind = "checkerboard"\ninner_corners = [9, 6]\nsquare_mm = 5\ncolour = 1\n', "unknown"),
                      ("[board\n", "TOML")):
        p.write_text(text)
        with pytest.raises(InputError, match=msg):
            read_board(p)


def test_real_29mm_board(shared_data):
    """checker29.jpg: 5 x 6 inner corners (30); one photo fixes the focal length with the principal
    point at the centre: measured 3236 +- 7 px, 3.6 % above the nominal 25 mm / 8 um = 3125 px (the
    figure is 1696 x 1709, the sensor 1710 x 1690: resampling or cropping is unknown)."""
    img = cv2.imread(str(shared_data / LASERMAT / "checker29.jpg"), cv2.IMREAD_GRAYSCALE)
    b = find_board_corners(img, (5, 6), square_mm=29.0)
    assert len(b.uv_px) == 30
    cal = calibrate_camera([b], (img.shape[1], img.shape[0]))
    assert cal.rms_px < 1.0
    assert cal.camera.K[0, 0] == pytest.approx(3125.0, rel=0.10)
    # Scale: the same photo with the square stated twice as large puts the board twice as far.
    b2 = find_board_corners(img, (5, 6), square_mm=58.0)
    cal2 = calibrate_camera([b2], (img.shape[1], img.shape[0]))
    assert cal2.board_distance_mm[0] == pytest.approx(2 * cal.board_distance_mm[0], rel=1e-6)
    assert cal2.camera.K[0, 0] == pytest.approx(cal.camera.K[0, 0], rel=1e-6)


def test_real_9mm_board_finds_the_right_grid(shared_data):
    """checker09.jpg: at full resolution the sector detector returns a 21 x 18 lattice along the
    squares' diagonals (cells all mid-grey): rejected by the topology check; the search keeps the
    34 x 15 grid found at half resolution (measured), whose focal length agrees with the 29 mm
    board's photo within their combined 3 sigma (measured 3225 +- 5 vs 3236 +- 7 px)."""
    img = cv2.imread(str(shared_data / LASERMAT / "checker09.jpg"), cv2.IMREAD_GRAYSCALE)
    with pytest.raises(NothingFoundError, match="diagonals"):
        find_board_corners(img, (10, 20), square_mm=9.0, scale=1.0)
    b = find_board_corners(img, (10, 20), square_mm=9.0)
    assert b.grid_shape == (34, 15) and b.scale == 0.5
    np.testing.assert_allclose(np.diff(b.board_mm[: b.grid_shape[0], 0]), 9.0)
    cal9 = calibrate_camera([b], (img.shape[1], img.shape[0]))
    img29 = cv2.imread(str(shared_data / LASERMAT / "checker29.jpg"), cv2.IMREAD_GRAYSCALE)
    cal29 = calibrate_camera([find_board_corners(img29, (5, 6), square_mm=29.0)], (img.shape[1], img.shape[0]))
    diff = cal9.camera.K[0, 0] - cal29.camera.K[0, 0]
    assert abs(diff) < 3 * np.hypot(cal9.std_fx_px, cal29.std_fx_px)
    # the single-photo model does not reach the grid's own corner noise: said, not hidden
    assert cal9.rms_px > 3 * cal9.noise_px and any("does not fit" in w for w in cal9.warnings)


def test_cli(shared_data, tmp_path, cli):
    out = tmp_path / "cam.json"
    code, stdout, err = cli("calibrate", "camera", shared_data / LASERMAT / "checker29.jpg", "--square-mm", 29,
                            "--pattern", "5x6", "--out", out, "--json")
    assert code == 0, err
    r = json.loads(out.read_text())
    assert r["n_corners"] == [30] and r["image_size"] == [1696, 1709]
    assert sorted(p.name for p in (tmp_path / "cam_views").iterdir()) == ["coverage.png", "view_00_checker29.png"]
    from fusedge.io.calibration import read_calibration

    cam = read_calibration(out)  # the shared calibration format
    assert cam.K[0, 0] == pytest.approx(r["K"][0][0])
    code, _, err = cli("calibrate", "camera", tmp_path / "missing.jpg", "--square-mm", 9, "--pattern", "5x6")
    assert code == 2 and err.startswith("fusedge: error:") and "missing.jpg" in err
    code, _, err = cli("calibrate", "camera", shared_data / LASERMAT / "checker29.jpg", "--square-mm", 9,
                       "--pattern", "five")
    assert code == 2
    # the sheared grid of the 9 mm board at a forced full-resolution scale: refused, nothing written
    out9 = tmp_path / "c9" / "cam.json"
    code, _, err = cli("calibrate", "camera", shared_data / LASERMAT / "checker09.jpg", "--square-mm", 9,
                       "--pattern", "10x20", "--detect-scale", 1, "--out", out9)
    assert code == 3 and "checker09.jpg" in err and "diagonals" in err and len(err.strip().splitlines()) == 1
    assert not out9.parent.exists() or not any(out9.parent.iterdir())


def test_cli_simulated(tmp_path, cli):
    """`fusedge sim calibration camera` then `fusedge calibrate camera --board`: the truth is recovered."""
    d = tmp_path / "cap"
    code, _, err = cli("sim", "calibration", "camera", "--seed", 2, "--views", 8, "--out", d)
    assert code == 0, err
    truth = json.loads((d / "truth.json").read_text())
    code, stdout, err = cli("calibrate", "camera", *sorted(d.glob("view_*.png")), "--board", d / "board.toml",
                            "--out", tmp_path / "cam.json", "--json")
    assert code == 0, err
    r = json.loads(stdout)
    K, Kt = np.array(r["K"]), np.array(truth["camera"]["K"])
    assert abs(K[0, 0] / Kt[0, 0] - 1) < 3 * r["std"]["fx"] / Kt[0, 0] + 1e-9
    assert len(list((tmp_path / "cam_views").glob("view_*.png"))) == 8
