"""LASER.json validation, the platform frame, ray/laser-plane triangulation and the paper's eq. (2)."""

import json

import numpy as np
import pytest

from fusedge.errors import EstimationError, InputError
from fusedge.geometry.camera import Camera
from fusedge.geometry.transforms import apply_transform
from fusedge.reconstruct.laser.calib import platform_frame, read_laser_calibration
from fusedge.reconstruct.laser.triangulation import (
    fit_base_line,
    paper_height_mm,
    triangulate_paper,
    triangulate_sheet,
    triangulate_sheet_frames,
)
from fusedge.types import Plane

K = [[1200.0, 0, 319.5], [0, 1200.0, 239.5], [0, 0, 1]]


def _write(tmp_path, obj, frames=("f0.png", "f1.png")):
    (tmp_path / "view0").mkdir(exist_ok=True)
    for f in frames:
        (tmp_path / "view0" / f).write_bytes(b"x")
    p = tmp_path / "laser.json"
    p.write_text(json.dumps(obj))
    return p


def _good():
    return {"image_size": [640, 480], "K": K, "dist": [0, 0, 0, 0, 0],
            "platform_plane_cam": [0, -0.3746066, -0.9271839, -480.0],
            "views": [{"folder": "view0", "nominal_rotation_deg": 0,
                       "frames": [{"file": "f0.png", "laser_plane_cam": [0, 0.8, 0.6, 300.0]},
                                  {"file": "f1.png", "laser_plane_cam": [0, 0.8, 0.6, 301.0]}]}]}


def test_read_good_and_bad(tmp_path):
    cal = read_laser_calibration(_write(tmp_path, _good()))
    assert cal.kind == "sheet" and len(cal.views[0].frames) == 2
    bad_cases = [
        ("platform_plane_cam", [0, 0, 1.0, 480.0], "toward the camera"),
        ("platform_plane_cam", [0, 0, 2.0, -480.0], "unit"),
        ("views", [], "non-empty"),
        ("views", [{"folder": "view0", "frames": [{"file": "f0.png", "laser_plane_cam": [0, 0.8, 0.6, 300.0]}]}],
         "has 1 frame; a view needs at least 2 frames"),
        ("K", [[1, 0], [0, 1]], "shape"),
    ]
    for key, val, msg in bad_cases:
        obj = _good()
        obj[key] = val
        with pytest.raises(InputError, match=msg):
            read_laser_calibration(_write(tmp_path, obj))
    obj = _good()
    obj["views"][0]["frames"][0]["file"] = "missing.png"
    with pytest.raises(InputError, match="not found"):
        read_laser_calibration(_write(tmp_path, obj))
    obj = _good()
    del obj["views"][0]["frames"][0]["laser_plane_cam"]
    with pytest.raises(InputError, match="laser_plane_cam"):
        read_laser_calibration(_write(tmp_path, obj))
    (tmp_path / "bad.json").write_text("{nope")
    with pytest.raises(InputError, match="JSON"):
        read_laser_calibration(tmp_path / "bad.json")


def test_platform_frame_definition(rng):
    # A general camera pose above a platform: build the truth frame by hand.
    from scipy.spatial.transform import Rotation

    R_cw = Rotation.from_euler("xyz", [200, 8, 25], degrees=True).as_matrix()  # looks down
    C = np.array([30.0, -120.0, 450.0])
    t = -R_cw @ C
    n_c = R_cw @ np.array([0, 0, 1.0])
    plane = Plane(n_c, float(n_c @ t))
    T = platform_frame(plane)
    # The optical axis hits the platform at the origin.
    axis_hit = np.array([0, 0, plane.d_mm / plane.normal[2]])
    np.testing.assert_allclose(apply_transform(T, axis_hit[None])[0], 0, atol=1e-9)
    # z = height: the camera centre is at +|distance to the platform|.
    cam_p = apply_transform(T, np.zeros((1, 3)))[0]
    assert cam_p[2] == pytest.approx(450.0, abs=1e-9)
    # x is the camera x axis projected on the platform (no y component in the platform frame).
    ex = T[:3, :3] @ np.array([1.0, 0, 0])
    assert abs(ex[1]) < 1e-12 and ex[0] > 0
    # Right-handed rotation.
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_triangulate_sheet_against_known_points(rng):
    cam = Camera.create(K, [-0.08, 0.02, 0.001, -0.0005, 0.0], image_size=(640, 480))
    plane = Plane(np.array([0, 0.8, 0.6]), 300.0)
    # Points on the plane in front of the camera.
    xy = rng.uniform(-60, 60, size=(200, 2))
    z = (300.0 - 0.8 * xy[:, 1]) / 0.6
    X = np.column_stack([xy[:, 0], xy[:, 1], z])
    uv = cam.project(X)
    Xr = triangulate_sheet(uv, cam, plane)
    # Exact geometry, exact model: only the Newton undistortion's round-off remains (1e-9 mm).
    np.testing.assert_allclose(Xr, X, atol=1e-7)


def test_triangulate_sheet_frames_bit_for_bit_per_frame(rng):
    """The batched triangulation of a view's frames gives exactly the per-frame points (each frame's
    Newton undistortion stops where it would alone), empty frames and a missed ray included; and
    they are the true points (the known geometry, as in the test above)."""
    cam = Camera.create(K, [-0.08, 0.02, 0.001, -0.0005, 0.0], image_size=(640, 480))
    T = platform_frame(Plane(np.array([0, -0.3746066, -0.9271839]), -480.0))
    planes, uvs, truth = [], [], []
    for j in range(12):
        n = np.array([0.0, 0.8 + 0.01 * j, 0.6])
        plane = Plane(n / np.linalg.norm(n), 300.0 + 2.0 * j)
        m = 0 if j in (3, 7) else int(rng.integers(1, 400))
        xy = rng.uniform(-60 - 5 * j, 60 + 5 * j, size=(m, 2))  # frames of different widths: different
        z = (plane.d_mm - plane.normal[:2] @ xy.T) / plane.normal[2]  # numbers of Newton iterations
        X = np.column_stack([xy, z])
        planes.append(plane)
        uvs.append(cam.project(X))
        truth.append(apply_transform(T, X))
    uvs[5] = np.vstack([uvs[5], [[1e6, 1e6]]])  # a ray far outside the lens model: its own result
    got = triangulate_sheet_frames(uvs, cam, planes, T)
    assert len(got) == len(uvs)
    for uv, plane, X, tru in zip(uvs, planes, got, truth):
        ref = triangulate_sheet(uv, cam, plane, T)
        assert X.shape == ref.shape
        assert np.array_equal(X, ref, equal_nan=True)  # bit for bit
        np.testing.assert_allclose(X[:len(tru)], tru, atol=1e-7)
    assert [len(X) for X in triangulate_sheet_frames([np.zeros((0, 2))] * 2, cam, planes[:2])] == [0, 0]
    with pytest.raises(ValueError, match="laser planes"):
        triangulate_sheet_frames(uvs, cam, planes[:3])


def test_paper_eq2_against_geometry(rng):
    # Fig. 3 geometry: laser at elevation theta, camera at elevation beta on the other side; a point at
    # height h appears displaced on the platform by y = h (1/tan theta + 1/tan beta).
    th, be = 40.0, 65.0
    h = rng.uniform(0, 40, size=50)
    y = h * (1 / np.tan(np.radians(th)) + 1 / np.tan(np.radians(be)))
    np.testing.assert_allclose(paper_height_mm(y, th, be), h, rtol=1e-12)


def test_triangulate_paper_frame(rng):
    paper = {"theta_deg": 45.0, "beta_deg": 60.0, "xcoeff_mm_per_px": 0.25, "ycoeff_mm_per_px": 0.3,
             "scan_step_mm": 0.8, "height_sign": -1.0}
    cols = np.arange(0, 400, dtype=float)
    base = 200 + 0.02 * cols
    h_true = np.where((cols > 100) & (cols < 300), 12.0, 0.0)
    k = np.tan(np.radians(45)) * np.tan(np.radians(60)) / (np.tan(np.radians(45)) + np.tan(np.radians(60)))
    rows = base - h_true / k / 0.3  # raised points move to smaller rows (height_sign -1)
    X = triangulate_paper(np.column_stack([cols, rows]), 7, paper)
    np.testing.assert_allclose(X[:, 2], h_true, atol=1e-9)
    np.testing.assert_allclose(X[:, 0], cols * 0.25)
    np.testing.assert_allclose(X[:, 1], 7 * 0.8)
    with pytest.raises(EstimationError):
        fit_base_line(np.zeros((2, 2)))
