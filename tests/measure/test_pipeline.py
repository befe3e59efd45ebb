"""The 2018 pipeline against the plate simulator's truth, on small (800 x 600) scenes."""

import numpy as np
import pytest

from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part

# Three textures, one seed each (see benchmarks/measure.py for 30+ scenes).
CASES = [(3, "plain"), (5, "fibre"), (7, "shiny")]


@pytest.mark.parametrize("seed, texture", CASES)
def test_fused_mode_meets_accuracy_targets(seed, texture, scene_camera, plate, errors_vs_truth):
    s = plate(seed, texture)
    m = measure_part(s.image, s.cloud_mm, scene_camera(s))
    d_err, c_err, cd_err, found = errors_vs_truth(s, m)
    assert found == len(s.truth["holes"])  # every hole found (target: 100 %)
    assert len(m.lines) >= 1
    # The targets are median |dD| <= 2 um, 90th pct <= 6 um, median |dCD| <= 4 um over many
    # scenes; per scene we allow the 90th-percentile budget: 6 um (~0.3-0.5 px) and 6 um for CDs.
    assert np.all(np.abs(d_err) < 0.006), d_err
    assert np.all(np.abs(cd_err) < 0.006), cd_err
    assert np.all(c_err < 0.006)
    # Reported uncertainties are consistent with the fit residuals (KCR).
    for h in m.holes:
        assert 0 < h.sigma_diameter_mm < 0.002 and h.fit_rms_mm < 0.01


def test_fused_beats_3d_only(scene_camera, plate, errors_vs_truth):
    s = plate(3, "plain")
    cam = scene_camera(s)
    fused = errors_vs_truth(s, measure_part(s.image, s.cloud_mm, cam))[0]
    only3d = errors_vs_truth(s, measure_part(s.image, s.cloud_mm, cam, config=MeasureConfig(mode="3d")))[0]
    assert len(only3d) >= 1
    # 3-D edges are biased by the simulated diffraction band (edge_band_mm, 0.1-0.4 mm): the
    # 3-D-only diameter is off by tens of um, the fused one by about a micrometre.
    band = s.truth["params"]["cloud"]["edge_band_mm"]
    assert np.max(np.abs(only3d)) > 0.02
    assert np.max(np.abs(only3d)) < 2 * band + 0.1
    assert np.max(np.abs(fused)) < 0.1 * np.max(np.abs(only3d))


def test_laplacian_detector_also_guides(scene_camera, plate, errors_vs_truth):
    s = plate(3, "plain")
    m = measure_part(s.image, s.cloud_mm, scene_camera(s), config=MeasureConfig(edges3d="laplacian"))
    d_err, _, cd_err, found = errors_vs_truth(s, m)
    assert found == len(s.truth["holes"])
    assert np.all(np.abs(d_err) < 0.006) and np.all(np.abs(cd_err) < 0.006)


def test_2d_mode_runs_with_same_metric_conversion(scene_camera, plate, errors_vs_truth):
    s = plate(3, "plain")
    m = measure_part(s.image, s.cloud_mm, scene_camera(s), config=MeasureConfig(mode="2d"))
    d_err, _, _, found = errors_vs_truth(s, m)
    # On a plain plate the conventional method finds the hole too, and with the same sub-pixel
    # refinement it is as accurate; its failures are on fibre/shiny scenes (benchmark).
    assert found == 1 and abs(d_err[0]) < 0.006


def test_deterministic(scene_camera, plate, errors_vs_truth):
    s = plate(3, "plain")
    cam = scene_camera(s)
    a = measure_part(s.image, s.cloud_mm, cam).to_dict()
    b = measure_part(s.image, s.cloud_mm, cam).to_dict()
    assert a["holes"][0]["diameter_mm"] == b["holes"][0]["diameter_mm"]
    assert a["critical_dimensions"] == b["critical_dimensions"]


def test_feature_split_of_the_2d_stage(scene_camera, plate):
    # (bookkeeping, not speed) every hole and boundary has its share of edges2d_fit, and the shares
    # (with the seeds that gave nothing and the rest of the stage) add up to the stage
    s = plate(3, "plain")
    m = measure_part(s.image, s.cloud_mm, scene_camera(s))
    f = m.feature_ms
    want = [f"H{i}" for i in range(len(m.holes))] + [f"L{j}" for j in range(len(m.lines))]
    assert [k for k in f if k not in ("unconfirmed", "other")] == want and "other" in f
    assert all(v >= 0 for v in f.values())
    assert abs(sum(f.values()) - m.timing_ms["edges2d_fit"]) < 1e-6
    assert not measure_part(s.image, s.cloud_mm, scene_camera(s), config=MeasureConfig(mode="3d")).feature_ms


def test_data_gaps_are_not_holes(scene_camera, plate, errors_vs_truth, rng):
    """Specular drop-outs (elongated regions without points, one touching a rim, as in the fringe
    probe's shiny scenes) must neither become holes nor hide the real ones."""
    s = plate(3, "plain")
    P = s.cloud_mm.copy()
    h = s.truth["holes"][0]
    c = np.asarray(h["center_mm"], float)
    r = h["diameter_mm"] / 2
    keep = np.ones(len(P), bool)
    # Two 2.5 x 0.5 mm gaps on the top surface and one running from the rim outwards.
    for centre, ang in ((c[:2] + [-2.5, 1.8], 0.3), (c[:2] + [2.0, -2.2], 1.2), (c[:2] + [r + 1.0, 0.0], 0.0)):
        d = P[:, :2] - centre
        u = np.array([np.cos(ang), np.sin(ang)])
        along, across = d @ u, d @ np.array([-u[1], u[0]])
        keep &= ~((np.abs(along) < 1.25) & (np.abs(across) < 0.25))
    m = measure_part(s.image, P[keep], scene_camera(s))
    d_err, _, cd_err, found = errors_vs_truth(s, m)
    assert found == len(s.truth["holes"]) and len(m.holes) == len(s.truth["holes"])
    assert np.all(np.abs(d_err) < 0.006) and np.all(np.abs(cd_err) < 0.006)


def test_hole_without_floor_points_and_round_gap(scene_camera, plate, errors_vs_truth):
    """A hole whose floor the sensor did not see (no point inside) is still measured; a round gap in
    the cloud over plain plate top (no dark rim in the image) is not a hole."""
    s = plate(3, "plain")
    P = s.cloud_mm
    h = s.truth["holes"][0]
    c = np.asarray(h["center_mm"], float)
    r = h["diameter_mm"] / 2
    lat = np.hypot(P[:, 0] - c[0], P[:, 1] - c[1])
    # The gap: 0.9 mm radius, 2.5 mm from the rim, on the side away from the boundary.
    nrm = np.asarray(s.truth["lines"][0]["outward_normal"], float)[:2]
    g = c[:2] - (r + 2.5) * nrm / np.linalg.norm(nrm)
    keep = (lat > r) & (np.hypot(P[:, 0] - g[0], P[:, 1] - g[1]) > 0.9)
    m = measure_part(s.image, P[keep], scene_camera(s))
    d_err, _, cd_err, found = errors_vs_truth(s, m)
    assert found == 1 and len(m.holes) == 1
    assert abs(d_err[0]) < 0.006 and abs(cd_err[0]) < 0.006
