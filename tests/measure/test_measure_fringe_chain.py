"""`fusedge measure` on the folder `fusedge reconstruct fringe` writes (issue 17: a quality map with every
reconstruction that `measure` uses): texture.png, cloud.ply with its `sigma_mm`, calib.json, as a user
runs it, against the simulator's truth."""

import json

import numpy as np


def test_measure_runs_on_a_fringe_reconstruction_and_applies_its_sigma(tmp_path, cli):
    from fusedge.io import read_cloud

    s, r, m = tmp_path / "s", tmp_path / "r", tmp_path / "m"
    code, out, err = cli("sim", "fringe", "--seed", "3", "--texture", "plain", "--image-size", "320", "240",
                         "--mm-per-px", "0.1", "--out", s)
    assert code == 0, err
    code, out, err = cli("reconstruct", "fringe", s, "--calib", s / "FRINGE.json", "--out", r, "--json")
    assert code == 0, err
    n_points = json.loads(out)["stats"]["n_points"]
    code, out, err = cli("measure", "--image", r / "texture.png", "--cloud", r / "cloud.ply", "--calib",
                         r / "calib.json", "--out", m, "--json")
    assert code == 0, err
    res = json.loads(out)
    pq = res["cloud"]["point_quality"]
    assert pq["property"] == "sigma_mm" and pq["applied"] and pq["n_points"] == n_points
    sig = read_cloud(r / "cloud.ply").quality["sigma_mm"]
    assert pq["median_mm"] == float(np.median(sig))
    assert pq["n_rejected"] == int(np.count_nonzero(sig > 3 * np.median(sig)))  # measured 183
    truth = json.loads((s / "truth.json").read_text())["holes"]
    assert len(res["holes"]) == len(truth) == 1
    (h,), (t,) = res["holes"], truth
    assert np.hypot(*(np.asarray(h["center_mm"][:2]) - t["centre_mm"][:2])) < 0.05
    # within what the result states (measured +21.1 um against U = 58 um at 0.1 mm/px), but 21 um off: the
    # hole's wall strip (~1 px) is too narrow for the rim's profiles to correct, and its pull, bounded by
    # the wall term (26.7 um), is beyond the 8 um an uncorrected wall may take: doubtful, naming it (it was
    # `ok`: silently wrong by the benchmarks' 10 um rule)
    dd_mm = h["diameter_mm"] - t["diameter_mm"]
    U = h["uncertainty"]["diameter"]
    assert abs(dd_mm) <= U["U_mm"] and U["dominant"] == "wall" and U["terms_mm"]["wall"] > 0.008
    assert h["verdict"] == "doubtful"
    assert any("wall blurs into its rim" in w and "26.7 um" in w for w in h["quality"]["doubtful_because"]), h["quality"]


def test_a_coarse_fringe_chain_hole_is_corrected_for_its_wall_and_ok(tmp_path, cli):
    """`sim fringe` at 0.05 mm/px (the simulator's default pixel), bright table, seed 2: the rims have ~2.6
    edge points a profile sector, the walls' strips 1.3 - 1.9 px. With thin sectors checked on their
    neighbours' points too, the rim's profiles correct the wall's pull: hole 0 was +13.05 um off with
    verdict ok (the pull not corrected), now within 1 um (measured +0.35 um; the profiles read the wall
    at -0.45 of the step, darker than the table seen through the hole, and correct the diameter by
    -12.8 um), ok."""
    s, r, m = tmp_path / "s", tmp_path / "r", tmp_path / "m"
    code, _, err = cli("sim", "fringe", "--seed", "2", "--table-albedo", "0.4", "--image-size", "640", "480",
                       "--mm-per-px", "0.05", "--out", s)
    assert code == 0, err
    code, _, err = cli("reconstruct", "fringe", s, "--calib", s / "FRINGE.json", "--out", r)
    assert code == 0, err
    code, out, err = cli("measure", "--image", r / "texture.png", "--cloud", r / "cloud.ply", "--calib",
                         r / "calib.json", "--out", m, "--json")
    assert code == 0, err
    res = json.loads(out)
    truth = json.loads((s / "truth.json").read_text())["holes"]
    assert len(res["holes"]) == len(truth) == 2
    for t in truth:
        h = min(res["holes"], key=lambda x: np.hypot(*(np.asarray(x["center_mm"][:2]) - t["centre_mm"][:2])))
        assert abs(h["diameter_mm"] - t["diameter_mm"]) < 0.001  # measured +0.35, -0.03 um
        assert h["verdict"] == "ok" and h["quality"]["wall_profile"] is not None


def test_an_uncorrected_wall_term_beyond_the_bound_is_doubtful_a_small_one_is_not():
    from fusedge.measure.config import MeasureConfig
    from fusedge.measure.pipeline import _wall_doubts

    cfg = MeasureConfig()  # max_ok_expanded_u_mm 10 um: an uncorrected wall term may take 8 um of it
    ub = {"wall": {"thickness_mm": 2.1}, "_wall_uncorrected_mm": 0.0267, "diameter": {}}
    (why,) = _wall_doubts(ub, cfg)
    assert "26.7 um" in why and "8.0 um" in why and "gave no correction" in why
    assert _wall_doubts({**ub, "_wall_uncorrected_mm": 0.0079}, cfg) == []
    # corrected from the profiles, a remainder left over the sectors they did not correct
    part = {"wall": {"profile_correction": True}, "_wall_uncorrected_mm": 0.0117}
    (why,) = _wall_doubts(part, cfg)
    assert "corrected part of the turn only" in why
    assert _wall_doubts({"wall": None, "_wall_uncorrected_mm": 0.0}, cfg) == []
    # right or refuse: a wall term that could not be computed is no bound (review16)
    (why,) = _wall_doubts({"wall": None, "_wall_uncorrected_mm": float("nan")}, cfg)
    assert "not finite" in why
    from fusedge.measure.pipeline import _u_doubts

    weak = {"expected_edge_noise_px": 0.5, "contrast_gl": 5.0, "noise_gl": 2.0}
    (why,) = _u_doubts({"U_mm": float("nan"), "dominant": "statistical"}, "diameter", cfg, weak)
    assert "not finite" in why
