"""Camera-projector triangulation and the reference-plane model against cv2.projectPoints and each other;
FRINGE.json validation."""

import json

import cv2
import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera
from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict, read_fringe_calibration
from fusedge.reconstruct.fringe.triangulation import depth_from_reference, triangulate


def _rodrigues(v):
    return cv2.Rodrigues(np.asarray(v, float))[0]


def _setup(cam_dist, proj_dist, skew=0.0, baseline="x"):
    K = np.array([[4000.0, 0, 330.0], [0, 4000.0, 238.0], [0, 0, 1]])
    Kp = np.array([[2600.0, skew, 512.0], [0, 2610.0, 384.0], [0, 0, 1]])
    # projector centre in the camera frame (mm), displaced along x (or y), turned toward the scene
    R = _rodrigues([0.01, -0.35, 0.02] if baseline == "x" else [0.35, 0.01, 0.02])
    C = np.array([70.0, -5.0, 2.0] if baseline == "x" else [-5.0, 70.0, 2.0])
    t = -R @ C
    cam = Camera.create(K, cam_dist, image_size=(660, 480))
    proj = Camera.create(Kp, proj_dist, R, t, image_size=(1024, 768))
    return cam, proj


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.12, 0.05, 0.001, -0.0008, 0.01)])
def test_triangulation_inverts_cv2_projection(rng, axis, dist):
    cam, proj = _setup(dist, tuple(0.5 * np.asarray(dist)))
    X = np.column_stack([rng.uniform(-8, 8, 500), rng.uniform(-6, 6, 500), rng.uniform(190, 215, 500)])
    # oracle forward model: cv2.projectPoints for both devices (distortion included)
    uv = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist)[0].reshape(-1, 2)
    up = cv2.projectPoints(X, cv2.Rodrigues(proj.R)[0], proj.t, proj.K, proj.dist)[0].reshape(-1, 2)
    P = triangulate(uv, up[:, 0 if axis == "x" else 1], camera=cam, projector=proj, axis=axis)
    # exact geometry: only float64 round-off (and Newton's 1e-9 px stop) remain, ~1e-9 mm
    assert np.max(np.abs(P - X)) < 1e-6


def test_triangulation_with_projector_skew(rng):
    # cv2.projectPoints ignores K[0, 1]; the forward model here is fusedge's Camera.project
    cam, proj = _setup((-0.1, 0.02, 0, 0, 0), (0.05, 0, 0, 0, 0), skew=0.8)
    X = np.column_stack([rng.uniform(-8, 8, 300), rng.uniform(-6, 6, 300), rng.uniform(190, 215, 300)])
    P = triangulate(cam.project(X), proj.project(X)[:, 0], camera=cam, projector=proj)
    assert np.max(np.abs(P - X)) < 1e-6


def test_reference_plane_model_equals_triangulation_for_parallel_axes(rng):
    L, D = 203.0, 74.0
    K = np.array([[4000.0, 0, 320.0], [0, 4000.0, 240.0], [0, 0, 1]])
    fp = 2500.0
    Kp = np.array([[fp, 0, 512 + fp * D / L], [0, fp, 384.0], [0, 0, 1]])
    cam = Camera.create(K, image_size=(640, 480))
    proj = Camera.create(Kp, (), np.eye(3), [-D, 0, 0], image_size=(1024, 768))
    uv = np.column_stack([rng.uniform(0, 639, 300), rng.uniform(0, 479, 300)])
    Z = rng.uniform(195, 203, 300)
    xy = cam.undistort_normalized(cam.pixels_to_normalized(uv))
    X = np.column_stack([xy * Z[:, None], Z])
    Xr = np.column_stack([xy * L, np.full(300, L)])  # same pixel on the reference plane
    u_obj = proj.project(X)[:, 0]
    u_ref = proj.project(Xr)[:, 0]
    z_ref = depth_from_reference(u_obj, u_ref, distance_mm=L, baseline_mm=D, projector_px_per_mm=fp / L)
    z_tri = triangulate(uv, u_obj, camera=cam, projector=proj)[:, 2]
    # Takeda's model is exact for this geometry: both agree with the truth to round-off
    assert np.max(np.abs(z_ref - Z)) < 1e-9
    assert np.max(np.abs(z_tri - Z)) < 1e-9


def _calib():
    return {"camera": {"image_size": [64, 48], "K": [[100, 0, 32], [0, 100, 24], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]},
            "projector": {"resolution": [128, 96], "K": [[90, 0, 64], [0, 90, 48], [0, 0, 1]],
                          "R": np.eye(3).tolist(), "t": [-50, 0, 0]},
            "pattern": {"axis": "x", "gamma": None},
            "frames": [{"file": f"p{p}_s{k}.png", "period_px": p, "steps": 3, "shift_index": k}
                       for p in (8, 160) for k in range(3)]}


def test_calibration_parses_and_groups_frames(tmp_path):
    path = tmp_path / "FRINGE.json"
    path.write_text(json.dumps(_calib()))
    cal = read_fringe_calibration(path)
    assert cal.kind == "triangulation" and cal.coordinate_range_px == 128
    assert sorted(cal.periods()) == [8.0, 160.0] and [f.shift_index for f in cal.periods()[8.0]] == [0, 1, 2]
    np.testing.assert_allclose(cal.projector.t, [-50, 0, 0])


@pytest.mark.parametrize("mutate, word", [
    (lambda c: c.pop("projector"), "projector"),
    (lambda c: c["frames"].pop(0), "shift_index"),
    (lambda c: c["frames"][0].update(steps=2), "steps"),
    (lambda c: c["pattern"].update(axis="z"), "axis"),
    (lambda c: c["pattern"].update(gamma=-1), "gamma"),
    (lambda c: c["projector"].update(t=[0, 0, 0]), "t"),
    (lambda c: c["projector"].update(R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "R"),
    (lambda c: c["camera"].update(K=[[1, 0], [0, 1]]), "K"),
    (lambda c: c.update(kind="reference_plane"), "reference"),
])
def test_bad_calibration_is_a_clean_input_error(tmp_path, mutate, word):
    c = _calib()
    mutate(c)
    path = tmp_path / "FRINGE.json"
    path.write_text(json.dumps(c))
    with pytest.raises(InputError) as e:
        read_fringe_calibration(path)
    assert word in str(e.value) and str(path) in str(e.value)


def test_calibration_file_errors(tmp_path):
    with pytest.raises(InputError):
        read_fringe_calibration(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError):
        read_fringe_calibration(tmp_path / "bad.json")
    with pytest.raises(InputError):
        fringe_calibration_from_dict([1, 2])


@pytest.mark.parametrize("axis", ["x", "y"])
def test_fast_float32_path_matches_float64_triangulation(rng, axis):
    from fusedge.reconstruct.fringe.triangulation import camera_ray_grid, triangulate_fast

    cam, proj = _setup((-0.15, 0.08, 0.001, -0.0008, 0.01), (0.06, -0.02, 0.0005, 0.0003, 0), skew=0.5,
                       baseline=axis)  # the baseline along the coded axis (else float32 is ill-conditioned)
    grid = camera_ray_grid(cam)
    rr, cc = rng.integers(0, 480, 2000), rng.integers(0, 660, 2000)
    uv = np.column_stack([cc, rr]).astype(float)
    exact = cam.undistort_normalized(cam.pixels_to_normalized(uv))
    # bicubic (OpenCV, second-order kernel) interpolation of the undistortion from an 8-px grid on a
    # strong lens: measured 0.0019 px at the corners; 0.003 px is < 0.1 um on the part
    assert np.max(np.abs(grid[:, rr, cc].T - exact)) * 4000 < 3e-3
    X = np.column_stack([exact * rng.uniform(190, 215, 2000)[:, None], np.zeros(2000)])
    X[:, 2] = X[:, 0] / exact[:, 0]
    up = proj.project(X)[:, 0 if axis == "x" else 1]
    z64 = triangulate(uv, up, camera=cam, projector=proj, axis=axis)[:, 2]
    z32 = triangulate_fast(exact[:, 0], exact[:, 1], up, projector=proj, axis=axis)
    # float32: ~6e-8 relative per operation on Z ~ 200 mm and u_p ~ 1000 px -> ~1e-4 mm worst case
    assert np.max(np.abs(z32 - z64)) < 3e-4
    assert np.max(np.abs(z64 - X[:, 2])) < 1e-6


def test_fast_triangulation_blocks_give_the_whole_image_result(rng, monkeypatch):
    from fusedge.reconstruct.fringe import triangulation as tri

    cam, proj = _setup((-0.15, 0.08, 0.001, -0.0008, 0.01), (0.06, -0.02, 0.0005, 0.0003, 0), skew=0.5,
                       baseline="x")
    grid = tri.camera_ray_grid(cam)
    u = (rng.uniform(0, 1000, grid.shape[1:])).astype(np.float32)
    u[::7, ::5] = np.nan
    monkeypatch.setattr(tri, "_BLOCK", grid[0].size + 1)  # one block, no threads
    whole = tri.triangulate_fast(grid[0], grid[1], u, projector=proj, axis="x")
    monkeypatch.setattr(tri, "_BLOCK", 4099)  # many blocks of an odd size on two threads
    blocks = tri.triangulate_fast(grid[0], grid[1], u, projector=proj, axis="x")
    assert blocks.shape == u.shape and np.isnan(blocks[::7, ::5]).all()
    # each block runs its own Newton steps to the same convergence test: the same depths to 1e-5 mm
    np.testing.assert_allclose(blocks, whole, rtol=0, atol=1e-5, equal_nan=True)
