"""The calibration's stated uncertainty (optional keys of calib.json) in the measurement's budget, and the
wall term of a through-hole."""

from __future__ import annotations

import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera
from fusedge.io.calibration import camera_from_dict
from fusedge.measure import uncertainty as unc
from fusedge.measure.pipeline import measure_part
from fusedge.sim.plate import simulate_plate

BASE = {"image_size": [640, 480], "K": [[2000.0, 0, 320], [0, 2000.0, 240], [0, 0, 1]]}
STD = {"rx_deg": 0.01, "ry_deg": 0.02, "rz_deg": 0.03, "tx_mm": 0.001, "ty_mm": 0.002, "tz_mm": 0.004}


def test_files_without_the_optional_keys_are_read_as_unknown():
    c = camera_from_dict(BASE)
    assert c.lens_residual_px is None and c.pose_cov is None
    assert unc._calibration_status(None, None) == unc.CALIBRATION_UNKNOWN


def test_camera_file_lens_residual_and_extrinsics_file_pose():
    c = camera_from_dict({**BASE, "rms_px": 0.05, "corner_noise_px": 0.03})
    assert c.lens_residual_px == pytest.approx(0.04)  # the rms the corner noise does not explain
    assert c.pose_cov is None
    # an extrinsics file: rms_px is the hole centres'; the lens's figures come from its intrinsics block
    e = camera_from_dict({**BASE, "rms_px": 0.7, "pose_std": STD, "intrinsics": {"rms_px": 0.05}})
    assert e.lens_residual_px == pytest.approx(0.05)
    sd = np.sqrt(np.diag(e.pose_cov))
    assert sd[:3] == pytest.approx(np.radians([0.01, 0.02, 0.03]))
    assert sd[3:] == pytest.approx([0.001, 0.002, 0.004])
    # files written before `pose_std` carry the same figures as `std`; NaN (a failed bootstrap): unknown
    assert camera_from_dict({**BASE, "std": STD}).pose_cov == pytest.approx(e.pose_cov)
    assert camera_from_dict({**BASE, "pose_std": {**STD, "tz_mm": float("nan")}}).pose_cov is None
    cov = np.diag([1e-8, 1e-8, 1e-8, 1e-6, 1e-6, 1e-6])
    assert camera_from_dict({**BASE, "pose_cov": cov.tolist()}).pose_cov == pytest.approx(cov)


@pytest.mark.parametrize("bad, word", [
    ({"rms_px": "big"}, "rms_px"), ({"rms_px": -1.0}, "rms_px"),
    ({"pose_std": {"rx_deg": 0.1}}, "pose_std"), ({"pose_std": {**STD, "tx_mm": -1}}, "pose_std"),
    ({"pose_cov": [[1, 2], [3, 4]]}, "pose_cov"), ({"pose_cov": (np.eye(6) - 2 * np.eye(6)).tolist()}, "pose_cov"),
])
def test_malformed_optional_keys_are_refused_by_name(bad, word):
    with pytest.raises(InputError, match=word):
        camera_from_dict({**BASE, **bad})


def test_pose_scale_against_monte_carlo_back_projection():
    """Oracle: perturb the pose by draws of the covariance, back-project two image points of a length on
    the plane with the perturbed camera, and take the spread of the relative length error."""
    rng = np.random.default_rng(3)
    ang = np.radians(8.0)
    R = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    t = np.array([1.0, -2.0, 200.0])
    cam = Camera.create(BASE["K"], (), R, t, (640, 480))
    cov = np.diag(np.r_[np.radians([0.02, 0.03, 0.05]), 0.002, 0.003, 0.01] ** 2)
    cam_u = camera_from_dict({**cam.to_dict(), "pose_cov": cov.tolist()})
    from fusedge.types import Plane

    n = np.array([0.05, -0.02, 1.0])
    n /= np.linalg.norm(n)
    plane = Plane(normal=n, d_mm=float(n @ [4.0, 3.0, 0.5]))
    X0 = np.array([4.0, 3.0, 0.5])
    X1 = X0 + np.cross(n, [1.0, 0, 0]) * 0.5 / np.linalg.norm(np.cross(n, [1.0, 0, 0]))
    uv = cam.project(np.array([X0, X1]))
    L = np.linalg.norm(X1 - X0)
    rel = []
    for d in rng.multivariate_normal(np.zeros(6), cov, 4000):
        W = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
        Rp, tp = (np.eye(3) + W) @ R, (np.eye(3) + W) @ t + d[3:]
        cp = Camera.create(cam.K, (), Rp, tp, (640, 480))
        P = cp.intersect_plane(uv, plane)
        rel.append(np.linalg.norm(P[1] - P[0]) / L - 1)
    pred = unc.pose_scale_rel(cam_u, X0, n, X1 - X0)
    assert np.std(rel) == pytest.approx(pred, rel=0.08)
    # a circle's diameter: the mean over directions in the plane
    e1 = (X1 - X0) / L
    e2 = np.cross(n, e1)
    phis = np.linspace(0, np.pi, 64, endpoint=False)
    gs = [unc.pose_scale_rel(cam_u, X0, n, np.cos(p) * e1 + np.sin(p) * e2) for p in phis]
    assert min(gs) <= unc.pose_scale_rel(cam_u, X0, n) <= max(gs)
    assert unc.pose_scale_rel(cam, X0, n) is None  # no pose_cov stated


def test_wall_pull_right_below_the_camera_is_a_ring():
    # foot at the centre: the wall shows all round as a ring g = s R / mm_per_px; no centre shift
    R, mmpx, h, T, S = 1.0, 0.02, 200.0, 2.0, 1.2
    d, c = unc.wall_pull_px([0.0, 0.0], R, mmpx, S, [0.0, 0.0], h, T)
    g = T / (h + T) * R / mmpx
    assert d == pytest.approx(2 * unc.WALL_WEIGHT * g * np.exp(-g * g / (2 * S * S)))
    assert c == pytest.approx(0.0, abs=1e-12)
    # a wide wall (many blurs) is a separate edge: no pull; thickness unknown: the worst over T
    assert unc.wall_pull_px([0.0, 0.0], R, mmpx, S, [0.0, 0.0], h, 40.0)[0] < 1e-6
    worst = unc.wall_pull_px([3.0, 0.0], R, mmpx, S, [0.0, 0.0], h, None)[0]
    assert worst >= max(unc.wall_pull_px([3.0, 0.0], R, mmpx, S, [0.0, 0.0], h, T)[0] for T in (0.5, 1.0, 3.0))


def test_measure_with_a_stated_calibration_uncertainty():
    s = simulate_plate(2, texture="plain", image_size=(320, 240))
    m0 = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    assert m0.holes[0].quality["calibration"] == unc.CALIBRATION_UNKNOWN
    stated = camera_from_dict({**s.calib, "pose_std": STD, "intrinsics": {"rms_px": 0.1}})
    m1 = measure_part(s.image, s.cloud_mm, stated)
    h0, h1 = m0.holes[0], m1.holes[0]
    assert h1.diameter_mm == h0.diameter_mm  # the value is the same; only its uncertainty grows
    assert h1.quality["calibration"].startswith("included: lens model residual 0.100 px")
    b = h1.uncertainty["diameter"]
    cal = b["terms_mm"]["calibration"]
    expect = np.hypot(2 * 0.1 * h1.uncertainty["mm_per_px"], h1.diameter_mm * h1.uncertainty["calibration_rel"])
    assert cal == pytest.approx(expect) and cal > 0
    assert h1.u_diameter_mm > h0.u_diameter_mm
    assert m1.critical_dimensions[0]["u_mm"] > m0.critical_dimensions[0]["u_mm"]
