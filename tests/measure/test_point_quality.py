"""The cloud's per-point quality in ``measure`` (issue 17): points whose PLY ``sigma_mm`` / ``residual_mm``
is far beyond the cloud's typical one are rejected before the fits, and the count is in the result."""

import json

import numpy as np
import pytest

from fusedge.measure.point_quality import point_quality_mask


def test_sigma_rule_rejects_beyond_k_times_the_median_and_keeps_nan():
    rng = np.random.default_rng(0)
    sig = 0.01 * (1 + 0.3 * rng.random(10_000))
    sig[:300] *= 20
    sig[300:310] = np.nan
    keep, block = point_quality_mask({"sigma_mm": sig}, sigma_ratio=3.0)
    med = np.median(sig[np.isfinite(sig)])
    assert block["median_mm"] == pytest.approx(med, rel=1e-12) and block["bound_mm"] == pytest.approx(3 * med)
    np.testing.assert_array_equal(keep, ~(sig > 3 * med))  # NaN compares False: kept
    assert block["n_rejected"] == 300 and block["n_unknown"] == 10 and keep[300:310].all()
    assert block["applied"] and block["property"] == "sigma_mm" and block["n_points"] == 10_000


def test_residual_rule_is_a_robust_sigma_bound():
    rng = np.random.default_rng(1)
    r = rng.normal(0.002, 0.01, 20_000)
    r[:50] = rng.choice([-1, 1], 50) * rng.uniform(0.1, 0.5, 50)  # a reflection's strays
    keep, block = point_quality_mask({"residual_mm": r}, residual_sigmas=4.0)
    med = np.median(r)
    mad = np.median(np.abs(r - med))
    np.testing.assert_array_equal(keep, np.abs(r - med) <= 4 * 1.4826 * mad)
    assert not keep[:50].any() and keep[50:].mean() > 0.999  # Gaussian noise: ~0.006 % beyond 4 sigma
    assert block["bound_mm"] == pytest.approx(4 * 0.01, rel=0.03)  # 1.4826 MAD: the noise's own sigma


def test_nothing_to_reject_and_off_and_no_quality():
    assert point_quality_mask(None) == (None, None)
    assert point_quality_mask({"intensity": np.ones(5)}) == (None, None)
    keep, block = point_quality_mask({"sigma_mm": np.full(100, 0.01)})
    assert keep is None and block["n_rejected"] == 0
    keep, block = point_quality_mask({"sigma_mm": np.r_[np.full(99, 0.01), 1.0]}, enabled=False)
    assert keep is None and block == {"property": "sigma_mm", "applied": False}


def _inject(seed, tmp_path, image_size=(800, 600), prop="sigma_mm"):
    """A simulated plate whose cloud has a ``sigma_mm`` per point, and a band of the part (30 % of its
    extent along x) whose depth is off by 0.3 +- 0.1 mm with a sigma 20 x the others': a region whose
    decoded depth is biased (low modulation), as a fringe cloud has them. ``prop="residual_mm"``: a
    laser cloud's quality instead, the points' height minus the height map's (the stripe noise on the
    part, ~N(0, depth noise); the band's points 0.25 - 0.45 mm above the map: a stray reflection's)."""
    from fusedge.io import read_cloud, write_cloud_ply
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    s = simulate_plate(seed, texture="plain", image_size=image_size)
    d = tmp_path / "cap"
    write_plate_scene(s, d)
    P = read_cloud(d / "cloud.ply").points_mm.copy()
    rng = np.random.default_rng(100 + seed)
    sig = s.truth["params"]["cloud"]["depth_noise_mm"] * (1 + 0.3 * rng.random(len(P)))
    u = P[:, 0] - np.median(P[:, 0])
    bad = u > np.quantile(u, 0.7)
    P[bad, 2] += 0.3 + rng.normal(0, 0.1, bad.sum())
    sig[bad] *= 20
    if prop == "residual_mm":
        noise = s.truth["params"]["cloud"]["depth_noise_mm"]
        q = np.where(bad, rng.uniform(0.25, 0.45, len(P)), rng.normal(0.0, noise, len(P)))
    else:
        q = sig
    write_cloud_ply(d / "cloud_q.ply", P, scalars={prop: q})
    return s, d, int(bad.sum())


def _errors_um(r, truth):
    """(|dD| per hole, |dCD| per critical dimension) against the simulator's truth, um."""
    th = truth["holes"]
    def match(h):
        return min(range(len(th)), key=lambda k: np.hypot(*(np.array(th[k]["center_mm"][:2]) - h["center_mm"][:2])))
    dd = [1e3 * abs(h["diameter_mm"] - th[match(h)]["diameter_mm"]) for h in r["holes"]]
    dcd = []
    for cd in r["critical_dimensions"]:
        k = match(r["holes"][cd["hole"]])
        t = next(c for c in truth["critical_dimensions"] if c["hole"] == k)
        dcd.append(1e3 * abs(cd["distance_mm"] - t["distance_mm"]))
    return dd, dcd


def test_bad_points_with_a_large_sigma_are_rejected_and_the_dimensions_are_right(tmp_path, cli):
    s, d, n_bad = _inject(1, tmp_path)
    files = ["--image", d / "image.png", "--cloud", d / "cloud_q.ply", "--calib", d / "calib.json"]
    code, out, err = cli("measure", *files, "--out", tmp_path / "with", "--json")
    assert code == 0, err
    r = json.loads(out)
    pq = r["cloud"]["point_quality"]
    assert pq["property"] == "sigma_mm" and pq["applied"] and pq["n_rejected"] == n_bad  # exactly the injected
    dd, dcd = _errors_um(r, s.truth)
    assert len(r["holes"]) == 2 and max(dd) < 0.5 and max(dcd) < 0.5  # the clean cloud's own accuracy
    # without: the biased band tilts the part's plane; both CDs 5 - 10 um off, verdict ok
    code, out, err = cli("measure", *files, "--out", tmp_path / "without", "--json", "--point-quality", "off")
    assert code == 0, err
    r0 = json.loads(out)
    assert r0["cloud"]["point_quality"] == {"property": "sigma_mm", "applied": False}
    dd0, dcd0 = _errors_um(r0, s.truth)
    assert max(dcd0) > 5.0 and max(dd0) > 1.0
    assert all(c["verdict"] == "ok" for c in r0["critical_dimensions"])


def test_a_laser_cloud_s_residual_rejects_the_stray_band_end_to_end(tmp_path, cli):
    # the same biased band, as `reconstruct laser` writes a cloud (PLY `float x y z residual_mm`):
    # the robust 4-sigma rule on the residual rejects the band (and at most 0.1 % of the noise's tails)
    s, d, n_bad = _inject(1, tmp_path, prop="residual_mm")
    files = ["--image", d / "image.png", "--cloud", d / "cloud_q.ply", "--calib", d / "calib.json"]
    code, out, err = cli("measure", *files, "--out", tmp_path / "with", "--json")
    assert code == 0, err
    r = json.loads(out)
    pq = r["cloud"]["point_quality"]
    assert pq["property"] == "residual_mm" and pq["applied"] and pq["rule"].startswith("|residual_mm")
    # the bound is the cloud's own: with 30 % of the points in the band their deviations widen the
    # MAD, 0.194 mm measured (7 x the noise's sigma); the band lies 0.25 - 0.45 mm above the map
    assert 0.1 < pq["bound_mm"] < 0.25
    assert n_bad <= pq["n_rejected"] <= n_bad + 1e-3 * pq["n_points"] and pq["n_unknown"] == 0
    dd, dcd = _errors_um(r, s.truth)
    assert len(r["holes"]) == 2 and max(dd) < 0.5 and max(dcd) < 0.5  # as with the sigma rule
    code, out, err = cli("measure", *files, "--out", tmp_path / "without", "--json", "--point-quality", "off")
    assert code == 0, err
    assert json.loads(out)["cloud"]["point_quality"] == {"property": "residual_mm", "applied": False}


def test_a_cloud_without_quality_has_no_block_and_a_bad_option_is_one_line(tmp_path, cli):
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    write_plate_scene(simulate_plate(3, texture="plain", image_size=(400, 300)), tmp_path / "cap")
    d = tmp_path / "cap"
    files = ["--image", d / "image.png", "--cloud", d / "cloud.ply", "--calib", d / "calib.json"]
    code, out, err = cli("measure", *files, "--out", tmp_path / "o", "--json")
    assert code == 0 and "point_quality" not in json.loads(out)["cloud"]
    code, out, err = cli("measure", *files, "--out", tmp_path / "o2", "--point-quality", "maybe")
    assert code == 2 and err.count("\n") == 1 and "--point-quality" in err and not (tmp_path / "o2").exists()
