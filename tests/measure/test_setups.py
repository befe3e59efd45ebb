"""`measure` on the set-ups real lines use (issue 10): nothing behind the part, back-lit holes,
visible side faces. Right (against the simulator's truth) or doubtful, never silently wrong.
Small (800 x 600) scenes; benchmarks/measure.py runs 60 scenes at full size."""

import functools
import json

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part
from fusedge.sim.plate import simulate_plate


@functools.lru_cache(maxsize=None)
def scene(seed, texture, background="table", backlight=False, side_face="auto", **kw):
    return simulate_plate(seed, texture=texture, image_size=(800, 600), background=background, backlight=backlight,
                          side_face=side_face, **kw)


@functools.lru_cache(maxsize=None)
def measured(*args, **kw):
    s = scene(*args, **kw)
    return s, measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))


def _check_right(s, m, errors_vs_truth, tol_mm=0.003):
    d_err, _, cd_err, found = errors_vs_truth(s, m)
    assert found == len(s.truth["holes"]) and len(m.lines) == 1
    assert len(cd_err) == found
    assert np.all(np.abs(d_err) < tol_mm), d_err
    assert np.all(np.abs(cd_err) < tol_mm), cd_err
    return d_err, cd_err


@pytest.mark.parametrize("seed, texture, face", [(404, "fibre", "hidden"), (402, "shiny", "visible")])
def test_void_background_holes_without_floor_and_boundary_at_no_data(seed, texture, face, errors_vs_truth):
    s, m = measured(seed, texture, "void", False, face)
    g = s.geometry
    # No floor in the through-holes: beyond the diffraction band at the rim, the cloud holds no
    # point inside a hole but outliers.
    P = s.cloud_mm
    uv = g.to_uv(np.column_stack([P[:, :2], g.top_depth_mm(P[:, :2])]))
    band = s.truth["params"]["cloud"]["edge_band_mm"]
    for c, r in zip(g.hole_centres_uv_mm, g.hole_radii_mm):
        assert np.sum(np.hypot(*(uv - c).T) < r - band) <= s.truth["capture"]["n_outliers"] * 0.05
    _check_right(s, m, errors_vs_truth)
    assert all(h.verdict == "ok" for h in m.holes) and m.lines[0].verdict == "ok"
    # No table in the cloud: the thickness comes from the holes' visible wall rims (within 10 %).
    assert m.cloud["plate_thickness_source"].startswith("far rim")
    assert m.cloud["plate_thickness_mm"] == pytest.approx(g.thickness_mm, rel=0.1)


@pytest.mark.parametrize("seed", [403, 410])
def test_void_plate_thickness_from_the_wall_rims_within_2_percent(seed):
    """Nothing behind the part, the side face visible (3.3 px and 7.6 px strips): every hole's wall far
    rim gives the plate thickness within 2 % of the simulator's (the coverage search alone, 3 % steps
    and a 1 px band, read 4-6 % low on these plates), and so does the plate's (their median)."""
    s, m = measured(seed, "plain", "void", False, "visible")
    T = s.truth["params"]["thickness_mm"]
    rims = [h.quality["wall_rim"] for h in m.holes if h.quality.get("wall_rim")]
    assert rims and all(r["n_points"] >= 12 and r["rms_px"] < 0.2 for r in rims)
    assert [r["thickness_mm"] for r in rims] == pytest.approx([T] * len(rims), rel=0.02)
    assert m.cloud["plate_thickness_source"].startswith("far rim")
    assert m.cloud["plate_thickness_mm"] == pytest.approx(T, rel=0.02)


@pytest.mark.parametrize("seed, texture, background, face", [(503, "plain", "void", "hidden"),
                                                              (504, "fibre", "table", "hidden")])
def test_backlit_holes_are_bright_and_measured(seed, texture, background, face, errors_vs_truth):
    s, m = measured(seed, texture, background, True, face)
    _check_right(s, m, errors_vs_truth)
    for h in m.holes:
        # Polarity learnt: through-holes brighter than the plate (-1), or mixed where the lit wall
        # shows on the far side (0); never assumed dark.
        assert h.quality["edge_choice"]["polarity"] in (-1, 0)
        assert h.verdict == "ok"


def test_visible_side_face_strip_takes_the_top_edge(errors_vs_truth):
    """A 5 px side-face strip beyond the boundary: two long parallel edges; the top edge is taken
    (the far edge of the strip would make every CD one strip width too long)."""
    s, m = measured(300, "plain", "table", False, "visible")
    strip_px = s.truth["params"]["image"]["side_face_strip_mm"] / s.truth["mm_per_px"]
    assert 4 < strip_px < 7
    _, cd_err = _check_right(s, m, errors_vs_truth)
    assert np.all(np.abs(cd_err) < 0.1 * strip_px * s.truth["mm_per_px"])
    ln = m.lines[0]
    ch = ln.quality["edge_choice"]
    assert ch["side_face_visible"] and ch["side_face_strip_px"] == pytest.approx(strip_px, rel=0.05)
    far = [c for c in ch["competing_edges"] if c["long"]]
    assert len(far) == 1 and far[0]["role"] == "far edge of the side face"
    assert far[0]["offset_px"] == pytest.approx(-strip_px, abs=1.0)
    assert ln.verdict == "ok" and ln.quality["competing_edges"] >= 1


def test_hidden_top_edge_is_doubtful_not_silently_wrong(errors_vs_truth):
    """A face as bright as the top (albedo drawn so) over a void: the top edge does not show in the
    image, only the face's far edge does. The CDs are wrong by the strip width, and say so."""
    s, m = measured(400, "plain", "void", False, "visible")
    _, _, cd_err, found = errors_vs_truth(s, m)
    assert found == 2
    strip = s.truth["params"]["image"]["side_face_strip_mm"]
    assert np.all(np.abs(np.abs(cd_err) - strip) < 0.01)  # the far edge was all there was
    assert m.lines[0].verdict == "doubtful"
    assert all(cd["verdict"] == "doubtful" for cd in m.critical_dimensions)
    assert "only one long edge" in m.lines[0].quality["doubtful_because"][0]
    # The 3-D side tells why: the cloud's top surface does not reach that edge (no plate thickness, so
    # the top edge cannot be placed from it).
    assert "the cloud's top surface ends inside it" in m.lines[0].quality["doubtful_because"][0]
    assert m.cloud["plate_thickness_mm"] is None


def test_face_as_bright_as_the_top_is_placed_one_strip_inside_the_far_edge(errors_vs_truth):
    """A face as bright as the top over a table: the image shows the face's far edge only. The cloud's
    top surface ends one predicted strip inside it (plate thickness from the table plane), so the top
    edge is placed there: every CD right (the far edge would make them one strip, ~7 px, too long)."""
    s, m = measured(100, "plain", "table", False, "visible")
    strip_px = s.truth["params"]["image"]["side_face_strip_mm"] / s.truth["mm_per_px"]
    assert 5 < strip_px < 10
    _, cd_err = _check_right(s, m, errors_vs_truth, tol_mm=0.001)
    ln = m.lines[0]
    ch = ln.quality["edge_choice"]
    assert not any(c["long"] for c in ch["competing_edges"])  # no 2-D edge at the top edge
    pr = ch["top_edge_predicted"]
    assert pr["strip_px"] == pytest.approx(strip_px, rel=0.02)
    assert pr["thickness_mm"] == pytest.approx(s.geometry.thickness_mm, rel=0.01)
    assert ch["top_side_3d"]["decisive"] and "one predicted strip" in ch["why"]
    assert ln.verdict == "ok" and all(cd["verdict"] == "ok" for cd in m.critical_dimensions)
    assert "strip_prediction" in m.critical_dimensions[0]["uncertainty"]["terms_mm"]
    assert np.all(np.abs(cd_err) <= 2 * np.array([cd["u_mm"] for cd in m.critical_dimensions]))


def test_weak_top_edge_taken_where_the_cloud_top_surface_ends(errors_vs_truth):
    """A fibre plate over a void, its face about as bright as the top: the far edge of a 12 px strip is the
    long edge, the top edge only shows where the texture is darker than the face. No plate thickness (no
    table, no wall rim): the cloud's top surface ending there names the weak edge the top edge."""
    s, m = measured(301, "fibre", "void", False, "visible")
    strip_px = s.truth["params"]["image"]["side_face_strip_mm"] / s.truth["mm_per_px"]
    assert 10 < strip_px < 14 and m.cloud["plate_thickness_mm"] is None
    _check_right(s, m, errors_vs_truth)
    ch = m.lines[0].quality["edge_choice"]
    assert ch["top_side_3d"]["decisive"]
    far = [c for c in ch["competing_edges"] if c["long"]]
    assert len(far) == 1 and far[0]["offset_px"] == pytest.approx(-strip_px, abs=1.0)


def test_quality_block_in_result_json(errors_vs_truth):
    s, m = measured(300, "plain", "table", False, "visible")
    r = m.to_dict()
    h = r["holes"][0]
    assert h["verdict"] == "ok"
    q = h["quality"]
    for key in ("coverage_deg", "fit_rms_px", "expected_edge_noise_px", "fit_rms_over_expected", "competing_edges",
                "seed_center_offset_mm", "seed_radius_offset_mm", "edge_choice", "doubtful_because"):
        assert key in q
    assert q["coverage_deg"] > 300 and q["fit_rms_over_expected"] < 8
    # Expected edge noise from D.1 with the simulator's own noise and contrast (within a factor 2).
    img = s.truth["params"]["image"]
    sb = np.hypot(img["blur_sigma_px"], 1 / np.sqrt(12))
    crb = 1.88 * img["noise_sigma_gl"] / q["edge_contrast_gl"] * np.sqrt(sb)
    assert 0.5 * crb < q["expected_edge_noise_px"] < 2 * crb
    # The 3-D seed agrees with the 2-D rim within the 3-D stage's pitch-level accuracy.
    assert q["seed_center_offset_mm"] < 3 * m.cloud["pitch_mm"]
    assert json.loads(json.dumps(r, default=lambda o: o.tolist()))["lines"][0]["quality"]["edge_choice"]["edge"] == "top edge"


def test_specular_gap_in_a_void_scene_is_not_a_hole(errors_vs_truth):
    """Over a void, a round gap in the top surface's data (a specular spot) has no rim in the image:
    not a hole; the real hole (no floor either) is."""
    s = scene(404, "fibre", "void", False, "hidden")
    P = s.cloud_mm
    h = s.truth["holes"][0]
    c = np.asarray(h["center_mm"], float)
    r = h["diameter_mm"] / 2
    nrm = np.asarray(s.truth["lines"][0]["outward_normal"], float)[:2]
    g = c[:2] - (r + 2.0) * nrm / np.linalg.norm(nrm)
    keep = np.hypot(P[:, 0] - g[0], P[:, 1] - g[1]) > 0.8
    m = measure_part(s.image, P[keep], camera_from_dict(s.calib))
    d_err, _, cd_err, found = errors_vs_truth(s, m)
    assert found == 1 and len(m.holes) == 1
    assert abs(d_err[0]) < 0.003 and abs(cd_err[0]) < 0.003


def test_cli_reports_doubtful_and_a_recipe_fails_it(cli, tmp_path):
    """`fusedge measure` on the hidden-top-edge scene: exit 0 without a recipe but every doubtful
    feature named in the summary; under a recipe whose tolerances the (wrong) values would meet, the
    doubtful CD fails and the command exits 1."""
    from fusedge.sim.plate import write_plate_scene

    s = scene(400, "plain", "void", False, "visible")
    f = write_plate_scene(s, tmp_path / "scene")
    args = ["measure", "--image", f["image"], "--cloud", f["cloud"], "--calib", f["calib"], "--out", tmp_path / "o"]
    code, out, err = cli(*args)
    assert code == 0, err
    assert "L0  boundary" in out and "DOUBTFUL: the camera sees the side face" in out
    assert "CD0" in out and "DOUBTFUL: L0 doubtful" in out and "feature(s) DOUBTFUL" in out
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    cd = r["critical_dimensions"][0]
    recipe = tmp_path / "r.toml"
    recipe.write_text(f'[[critical_dimensions]]\nname = "CD1"\nhole = 0\ndistance_mm = {cd["distance_mm"]:.6f}\n'
                      'tolerance_mm = 0.5\n')
    code, out, err = cli(*args, "--recipe", recipe)
    assert code == 1, err
    assert "recipe CD1:" in out and "FAIL (doubtful)" in out


@pytest.mark.parametrize("texture, backlight, old_error_um", [("plain", False, 79.0), ("shiny", True, -8.0)])
def test_narrow_strip_top_edge_from_the_two_step_profile(texture, backlight, old_error_um, errors_vs_truth):
    """A 3.9 px side-face strip: its far edge's blur reaches the top edge, and the one long edge the image
    shows is the merged pair (plain: the face as bright as the top, the far edge alone; back-lit shiny:
    the dark face pulls the top edge). The top edge from the mean profile modelled as two blurred steps one
    predicted strip apart: every CD within 2 um (the gradient peak alone: ~79 um and ~8 um off)."""
    s, m = measured(626, texture, "table", backlight, "visible")
    strip_px = s.truth["params"]["image"]["side_face_strip_mm"] / s.truth["mm_per_px"]
    assert 3 < strip_px < 4.5
    _, cd_err = _check_right(s, m, errors_vs_truth, tol_mm=0.002)
    assert np.all(np.abs(cd_err) < 0.1 * abs(old_error_um) * 1e-3)
    nar = m.lines[0].quality["edge_choice"]["narrow_strip_profile"]
    assert nar is not None and nar["strip_px"] == pytest.approx(strip_px, rel=0.02)
    assert 0.5 < nar["blur_px"] < 3.0
    if texture == "plain":
        assert m.lines[0].verdict == "ok"
        assert np.all(np.abs(cd_err) <= 2 * np.array([cd["u_mm"] for cd in m.critical_dimensions]))


def test_fibre_along_the_edge_a_strip_inside_is_not_the_top_edge(tmp_path):
    """Rig 2001's part 0 (`sim calibration extrinsics --seed 2001`, fibre, 1200 x 900, a saturating bright
    top): a bright fibre runs along the boundary 11.5 px inside the top edge, one predicted side-face
    strip (11.7 px), so it and the top edge look like the top edge and the face's far edge. The cloud's
    top surface goes on beyond the fibre (a quarter as many points beyond as inside: the top surface, not
    its end); the top edge is where it ends. It was taken 226 um inside (doubtful); now the CD and the
    diameter within 1 um of the truth, verdict ok."""
    from fusedge.cli.app import run
    from fusedge.sim.calibration import sim_extrinsics_files

    sim_extrinsics_files(tmp_path / "rig", seed=2001, n_views=1, n_parts=1)
    p = tmp_path / "rig" / "part_00"
    assert run(["measure", "--image", str(p / "image.png"), "--cloud", str(p / "cloud.ply"),
                "--calib", str(p / "calib.json"), "--out", str(tmp_path / "m")]) == 0
    truth = json.loads((p / "truth.json").read_text())
    res = json.loads((tmp_path / "m" / "result.json").read_text())
    (cd,), (h,) = res["critical_dimensions"], res["holes"]
    assert abs(cd["distance_mm"] - truth["critical_dimensions"][0]["distance_mm"]) < 0.001
    assert abs(h["diameter_mm"] - truth["holes"][0]["diameter_mm"]) < 0.001
    assert cd["verdict"] == "ok"
    ends = res["lines"][0]["quality"]["edge_choice"]["top_side_3d"]
    assert ends["decisive"]
