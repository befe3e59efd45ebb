"""The fringe simulator: determinism, its projector against cv2.projectPoints, truth depth against the
plane equation with cv2's undistortion as the oracle, shadows, and the CLI."""

import json

import cv2
import numpy as np
import pytest

from fusedge.sim.fringe import simulate_fringe
from fusedge.sim.plate import TOP

SMALL = dict(image_size=(160, 120), mm_per_px=0.2)


@pytest.fixture(scope="module")
def sim():
    return simulate_fringe(4, noise_gl=0.0, blur_sigma_px=0.0, gamma=None, **SMALL)


def test_same_seed_same_bytes_noise_seed_changes_noise_only():
    a = simulate_fringe(2, **SMALL)
    b = simulate_fringe(2, **SMALL)
    c = simulate_fringe(2, noise_seed=99, **SMALL)
    assert all(np.array_equal(a.frames[k], b.frames[k]) for k in a.frames)
    assert any(not np.array_equal(a.frames[k], c.frames[k]) for k in a.frames)
    assert np.array_equal(a.depth_mm, c.depth_mm, equal_nan=True) and a.truth["holes"] == c.truth["holes"]


def test_projector_model_matches_cv2(sim, rng):
    pr = sim.calibration["projector"]
    K, dist, R, t = (np.asarray(pr[k], float) for k in ("K", "dist", "R", "t"))
    X = np.column_stack([rng.uniform(-10, 10, 200), rng.uniform(-8, 8, 200), rng.uniform(195, 205, 200)])
    from fusedge.sim.render import SimCamera

    mine = SimCamera(K=K, dist=dist, R=R, t=t, image_size=tuple(pr["resolution"])).project(X)
    ref = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K, dist)[0].reshape(-1, 2)
    assert np.max(np.abs(mine - ref)) < 1e-9  # same model, float64 round-off only


def test_truth_depth_lies_on_the_truth_plane(sim):
    cam = sim.calibration["camera"]
    K, dist = np.asarray(cam["K"]), np.asarray(cam["dist"])
    rr, cc = np.nonzero(sim.label == TOP)
    uv = np.column_stack([cc, rr]).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, None, None, None, crit).reshape(-1, 2)
    Z = sim.depth_mm[rr, cc].astype(np.float64)
    X = np.column_stack([xy * Z[:, None], Z])
    n, d = np.asarray(sim.truth["top_plane"]["normal"]), sim.truth["top_plane"]["d_mm"]
    # depth is stored as float32 (~1e-5 mm at 200 mm); cv2's iterative undistortion ~1e-9
    assert np.max(np.abs(X @ n - d)) < 5e-5


def test_shadows_have_no_fringes(sim):
    names = [f["file"] for f in sim.calibration["frames"] if f["period_px"] == 16]
    st = np.stack([sim.frames[n] for n in names]).astype(float)
    ptp = st.max(0) - st.min(0)
    hit = sim.label >= 0
    assert (hit & ~sim.lit).sum() > 0  # the step and the holes cast shadows
    # noise-free, blur-free: unlit pixel centres away from lit ones see no fringe at all
    inner = hit & ~sim.lit & (cv2.erode((~sim.lit).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    assert ptp[inner].max() <= 1.0  # 8-bit rounding only
    assert np.median(ptp[sim.lit]) > 30


def test_phase_noise_setting_reports_its_depth_equivalent():
    s = simulate_fringe(1, phase_noise_mm=0.005, **SMALL)
    # noise set from the requested depth, plus 8-bit quantisation in quadrature
    assert 0.005 <= s.truth["phase_noise_equiv_mm"] < 0.0055


def test_cli_writes_frames_calibration_and_truth(cli, tmp_path):
    code, out, err = cli("sim", "fringe", "--out", tmp_path, "--seed", 1, "--image-size", 160, 120,
                         "--mm-per-px", 0.2, "--json")
    assert code == 0, err
    r = json.loads(out)
    cal = json.loads((tmp_path / "FRINGE.json").read_text())
    assert len(cal["frames"]) == r["n_frames"] == 12
    assert all((tmp_path / f["file"]).exists() for f in cal["frames"])
    for name in ("truth.json", "truth_depth.tiff", "truth_label.png"):
        assert (tmp_path / name).exists()
    code, out, err = cli("sim", "fringe", "--out", tmp_path, "--texture", "wood")
    assert code == 2 and err.count("\n") == 1 and "wood" in err


def test_render_with_a_given_calibration(tmp_path, cli):
    base = simulate_fringe(0, **SMALL).calibration
    cal = json.loads(json.dumps(base))
    cal["pattern"]["gamma"] = 1.8
    cal["frames"] = ([{"file": f"fine_{k}.png", "period_px": 20, "steps": 5, "shift_index": k} for k in range(5)]
                     + [{"file": f"coarse_{k}.png", "period_px": 1300, "steps": 3, "shift_index": k} for k in range(3)]
                     + [{"file": f"mid_{k}.png", "period_px": 150, "steps": 4, "shift_index": k} for k in range(4)])
    s = simulate_fringe(5, calibration=cal, phase_noise_mm=0.005)
    assert sorted(s.frames) == sorted(f["file"] for f in cal["frames"])
    assert s.calibration["frames"] == cal["frames"] and s.calibration["camera"] == cal["camera"]
    assert s.calibration["pattern"]["gamma"] == 1.8
    # the frames decode with that calibration: depth error on the plate top at the noise level
    from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
    from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe

    c = fringe_calibration_from_dict(s.calibration)
    rec = reconstruct_fringe({p: np.stack([s.frames[f.file] for f in fs]) for p, fs in c.periods().items()}, c,
                             saturation_level=255)
    top = rec.mask & (s.label == TOP)
    assert np.sqrt(np.mean((rec.depth_mm - s.depth_mm)[top] ** 2)) < 2 * s.truth["phase_noise_equiv_mm"]
    path = tmp_path / "FRINGE.json"
    path.write_text(json.dumps(cal))
    code, out, err = cli("sim", "fringe", "--calib", path, "--out", tmp_path / "o", "--json")
    assert code == 0, err
    assert (tmp_path / "o" / "mid_3.png").exists()
    cal.pop("projector")
    path.write_text(json.dumps(cal))
    code, out, err = cli("sim", "fringe", "--calib", path, "--out", tmp_path / "o")
    assert code == 2 and str(path) in err and err.count("\n") == 1
