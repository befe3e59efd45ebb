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
    # right within what the result states: measured +21.1 um against U = 58 um at 0.1 mm/px, the
    # wall's pull the dominant term (26.7 um); a diameter beyond its U here would be silently wrong
    dd_mm = h["diameter_mm"] - t["diameter_mm"]
    assert h["verdict"] == "ok" and abs(dd_mm) <= h["uncertainty"]["diameter"]["U_mm"]
