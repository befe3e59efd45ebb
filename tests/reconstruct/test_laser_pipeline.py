"""End to end on a small simulated scan: ``fusedge sim laser`` truth -> ``fusedge reconstruct laser``.

Small scene to stay fast: a 70 x 70 x 20 mm block (the paper's features, scaled), two views (0 and
90 deg, hand-placed within +-3 deg / +-5 mm), 80 frames of 320 x 240 px, i.e. a stripe every
1.33 mm and 0.36 mm per pixel.  The issue's targets (0.1 deg, 0.2 mm, 0.1 mm height RMS) are for
~250-frame scans and are measured by benchmarks/laser.py; here the bounds follow from the coarser
sampling and are stated at each assertion.
"""

import json

import numpy as np
import pytest
import tifffile
from scipy import ndimage

from fusedge.jobs.laser import reconstruct_laser_files as reconstruct_laser
from fusedge.sim.block import make_block
from fusedge.sim.laser import simulate_laser_scan

BLOCK = dict(length_mm=70, width_mm=70, height_mm=20, pocket_depth_mm=5, notch_width_mm=14, notch_depth_mm=10)


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    d = tmp_path_factory.mktemp("laser_scan")
    b = make_block(1, **BLOCK)
    truth = simulate_laser_scan(d, seed=1, n_views=2, n_frames=80, image_size=(320, 240),
                                y_range_mm=(-55, 50), block=b, field_mm=125)
    return d, b, truth


@pytest.fixture(scope="module")
def recon(scan):
    d, _, _ = scan
    return reconstruct_laser(d, d / "laser.json", d / "out", workers=2)


def _pose_error(T, T_true, at):
    E = np.linalg.inv(T_true) @ T
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    c = np.asarray(at, dtype=float)
    return ang, float(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))


def test_registration_against_true_pose(scan, recon):
    _, b, truth = scan
    for v, tv in zip(recon.result["views"][1:], truth["views"][1:]):
        ang, dist = _pose_error(np.asarray(v["T_view0_from_view"]), np.asarray(tv["T_view0_from_view"]),
                                at=(0, 0, b.height_mm / 2))
        coarse = _pose_error(np.asarray(v["T_coarse"]), np.asarray(tv["T_view0_from_view"]), at=(0, 0, 10))
        # The nominal rotation + corner leave degrees and millimetres; the height-image alignment
        # must take that to the sampling limit.  The outline across the stripes is only sampled
        # every stripe step, so the error scales with it: the 0.1 deg / 0.2 mm for 0.8 mm
        # steps become 0.17 deg / 0.33 mm for this scan's 1.33 mm steps.
        assert coarse[0] > 1.0 or coarse[1] > 1.0  # the coarse step did leave something to do
        assert ang < 0.17 and dist < 0.33, (ang, dist)
        # the view lies on view 0 to the triangulation noise (simulated: ~0.03-0.05 mm point to plane)
        assert v["registration_rms_mm"] < 0.1 and v["overlap_fraction"] > 0.8, v


def test_a_view_beyond_the_tolerance_is_not_ok(scan, recon):
    # The rim check must not call a view ok that the truth puts beyond the 0.05 deg /
    # 0.1 mm (this scan's coarse 1.33 mm steps leave view 1 0.13 deg / 0.13 mm off: measured); a view
    # within it may still be doubtful (the rims cannot always verify it), never refused here.
    _, b, truth = scan
    r = recon.result
    assert r["views"][0]["verdict"] == "ok"
    for v, tv in zip(r["views"][1:], truth["views"][1:]):
        ang, dist = _pose_error(np.asarray(v["T_view0_from_view"]), np.asarray(tv["T_view0_from_view"]),
                                at=(0, 0, b.height_mm / 2))
        c = v["registration_check"]
        if ang > 0.05 or dist > 0.1:
            assert v["verdict"] == "doubtful", (ang, dist, c)
        # the correction the rims ask for measures the error: its size within 3 sigma of the truth's
        if c["bound_mm"] is not None:
            assert c["rim_translation_mm"] <= dist + 3 * c["rim_translation_sigma_mm"] + 0.02, (dist, c)
            assert abs(c["rim_rotation_deg"]) <= ang + 3 * c["rim_rotation_sigma_deg"] + 0.01, (ang, c)
    assert r["verdict"] == ("ok" if all(v["verdict"] == "ok" for v in r["views"]) else "doubtful")
    assert len(r["doubtful"]) == sum(v["verdict"] != "ok" for v in r["views"])
    from fusedge.report.laser import laser_summary

    text = laser_summary(r)
    assert text.splitlines()[0].startswith("DOUBTFUL:") == (r["verdict"] == "doubtful")
    # a view moved onto its rims (the rims fix it within 0.05 deg / 0.1 mm and agree with the
    # height images to that) says so in the summary
    assert text.count("pose from the rims") == sum(bool(v["registration_check"].get("refined")) for v in r["views"])


def _truth_on_grid(hm, b, truth):
    """The height map's cell centres (gx, gy), the same in the block frame (H, W, 2) and the true
    height there."""
    gx, gy = hm.cell_centres_mm()
    Tb = np.asarray(truth["T_block_from_view0"])
    Xb = np.stack([gx, gy], -1) @ Tb[:2, :2].T + Tb[:2, 3]
    return gx, gy, Xb, b.height_at(Xb.reshape(-1, 2)).reshape(gx.shape)


def test_height_map_against_truth(scan, recon):
    d, b, truth = scan
    hm = recon.height_map
    gx, gy, Xb, ht = _truth_on_grid(hm, b, truth)
    # Away from steps (the grid interpolation and the 5 x 5 median smear every step over ~1.5 mm;
    # leave 2 mm out):
    k = int(round(2.0 / hm.pitch_mm)) * 2 + 1
    flat = (ndimage.maximum_filter(ht, size=k) == ndimage.minimum_filter(ht, size=k)) & (ht > 0)
    H = hm.height_mm
    top = ht == b.height_mm
    # Coverage: the union of two views covers the top face (shadows of one view seen by the other).
    assert np.isfinite(H[top]).mean() > 0.98
    e = (H - ht)[flat & np.isfinite(H)]
    # Per-point noise is ~0.04 mm (sub-pixel stripe centres, 0.36 mm px, triangulation angle ~50 deg);
    # the registration error above (<= 0.3 mm laterally) adds up to that near remaining slopes.
    assert np.sqrt(np.mean(e**2)) < 0.15
    assert np.median(np.abs(e)) < 0.05
    # The block's height from the map: median over the top face.
    assert np.nanmedian(H[flat & top]) == pytest.approx(b.height_mm, abs=0.05)
    # The platform around the part is in the map at 0 (its shadows included), so the outline is a
    # step; north-up: row 0 is the largest y, and px_to_mm maps (col, row) to the cell centres.
    plat = (ndimage.maximum_filter(ht, size=k) == 0)
    assert np.isfinite(H[plat]).mean() > 0.98 and np.nanmax(np.abs(H[plat])) < 0.2
    assert gy[0, 0] > gy[-1, 0] and gx[0, 0] < gx[0, -1]
    r, c = 7, 11
    np.testing.assert_allclose(hm.px_to_mm @ [c, r, 1.0], [gx[r, c], gy[r, c], 1.0], atol=1e-9)
    # The simulator's truth_height.tiff is on the same kind of grid (north-up, 0.5 mm): cell by cell
    # it agrees with the map away from steps.
    th = tifffile.imread(d / "truth_height.tiff")
    tx0, ty0 = truth["truth_height"]["origin_xy_mm"]
    tc = np.rint((gx - tx0) / hm.pitch_mm).astype(int)
    tr = np.rint((ty0 - gy) / hm.pitch_mm).astype(int)
    inside = (tc >= 0) & (tc < th.shape[1]) & (tr >= 0) & (tr < th.shape[0]) & flat & np.isfinite(H)
    np.testing.assert_allclose(th[tr[inside], tc[inside]], ht[inside], atol=1e-6)  # the same truth
    assert np.median(np.abs(H[inside] - th[tr[inside], tc[inside]])) < 0.05
    # The outline (cells above half the height) against the truth's, per side: on this coarse scan
    # (1.33 mm steps, 0.39 mm px) measured 0.36-0.58 mm outside -- the stripe ends' noise (~0.2 mm)
    # and half a cell; without the step rule of grid_height_map 0.64-0.93 mm (a ramp across the
    # strip hidden at the foot of each wall).  benchmarks/laser.py: <= 0.18 mm at 0.8 mm steps.
    on_r, on_t = np.nan_to_num(H) > b.height_mm / 2, ht > b.height_mm / 2
    for ax, val in ((0, 0.0), (0, b.length_mm), (1, 0.0), (1, b.width_mm)):
        lim = b.width_mm if ax == 0 else b.length_mm
        near = (np.abs(Xb[..., ax] - val) < 3.0) & (Xb[..., 1 - ax] > 5.0) & (Xb[..., 1 - ax] < lim - 5.0)
        out = ((on_r & near).sum() - (on_t & near).sum()) * hm.pitch_mm**2 / (lim - 10.0)
        assert -0.2 < out < 0.65, (ax, val, out)


def test_outputs_written(scan, recon):
    d, _, _ = scan
    out = d / "out"
    for name in ("cloud.ply", "height.tiff", "mesh.ply", "mesh.stl", "edges.png", "result.json",
                 "views/view0.ply", "views/view1.ply"):
        assert (out / name).is_file(), name
    r = json.loads((out / "result.json").read_text())
    assert r["schema_version"] == 1 and len(r["views"]) == 2
    hmap = tifffile.imread(out / "height.tiff")
    assert hmap.dtype == np.float32 and list(hmap.shape) == r["height_map"]["shape"]
    # The merged cloud has no duplicated surface: fewer points than the views together.
    assert r["cloud"]["n_points"] + r["cloud"]["n_overlap_merged"] == sum(v["n_object_points"] for v in r["views"])
    import trimesh

    m = trimesh.load(out / "mesh.stl")
    assert len(m.faces) == r["mesh"]["n_faces"]


def test_edges_follow_the_outline(scan, recon):
    _, b, truth = scan
    hm = recon.height_map
    _, _, _, ht = _truth_on_grid(hm, b, truth)
    step = ndimage.maximum_filter(ht, size=3) != ndimage.minimum_filter(ht, size=3)
    near_step = ndimage.distance_transform_edt(~step) * hm.pitch_mm <= 1.5
    e = recon.edges
    assert e.sum() > 100
    # LoG zero crossings of the model lie on the true steps (outline, pockets, notch) within 1.5 mm.
    assert near_step[e].mean() > 0.9


def test_cli_round_trip(tmp_path, cli):
    code, out, err = cli("sim", "laser", "--out", tmp_path / "s", "--views", 1, "--frames", 3,
                         "--width", 160, "--height", 120, "--json")
    assert code == 0, err
    t = json.loads(out)
    assert len(t["views"]) == 1 and (tmp_path / "s" / "view0" / "frame_002.png").is_file()
    # Bad input: clean one-line error, exit 2.
    code, out, err = cli("reconstruct", "laser", tmp_path / "s", "--calib", tmp_path / "nope.json",
                         "--out", tmp_path / "o")
    assert code == 2 and err.startswith("fusedge: error:") and "Traceback" not in err
    code, out, err = cli("reconstruct", "laser", tmp_path / "s", "--calib", tmp_path / "s" / "laser.json",
                         "--out", tmp_path / "o", "--icp", "bogus")
    assert code == 2 and "--icp" in err


def test_paper2009_calibration_kind(scan, tmp_path):
    """The same frames with the paper's simplified calibration (eq. (2)): angles, Xcoeff/Ycoeff and the
    scan step derived from the simulated rig.  The paper's model is orthographic, the rig's camera
    is not (520 mm away, +-60 mm field): heights come out within a few per cent."""
    d, b, truth = scan
    laser = json.loads((d / "laser.json").read_text())
    cam = truth["camera"]
    f = cam["K"][0][0]
    dist_mm = float(np.linalg.norm(cam["t"]))
    tilt = np.degrees(np.arccos(-np.asarray(cam["R"])[2][2]))  # camera axis from the vertical
    n = truth["n_frames"]
    paper = {"kind": "paper2009", "theta_deg": truth["laser_elev_deg"], "beta_deg": 90.0 - tilt,
             "xcoeff_mm_per_px": dist_mm / f, "ycoeff_mm_per_px": dist_mm / (f * np.cos(np.radians(tilt))),
             "scan_step_mm": 105.0 / (n - 1), "height_sign": -1,
             "views": [{"folder": v["folder"], "nominal_rotation_deg": v["nominal_rotation_deg"],
                        "frames": [{"file": fr["file"]} for fr in v["frames"]]} for v in laser["views"]]}
    (d / "paper.json").write_text(json.dumps(paper))
    # the orthographic model cannot register perspective views (below): the views then do not lie
    # on view 0 (measured 0.29 mm point-to-plane RMS) and the scan is refused by default
    from fusedge.errors import NothingFoundError

    with pytest.raises(NothingFoundError, match="do not lie on view 0"):
        reconstruct_laser(d, d / "paper.json", tmp_path / "p0", workers=2)
    # with the residual check off, the rims the stripes end on still show the registration off
    # (measured: view 1's circular rim 1.76 mm off view 0's) and refuse it
    with pytest.raises(NothingFoundError, match="by the rims the stripes end on: view1: its (circular rim is|rims are)"):
        reconstruct_laser(d, d / "paper.json", tmp_path / "p1", workers=2, max_registration_rms_mm=0)
    assert not (tmp_path / "p1").exists()
    rec = reconstruct_laser(d, d / "paper.json", tmp_path / "p", workers=2, max_registration_rms_mm=0,
                            max_rotation_error_deg=0, max_translation_error_mm=0)
    # the checks off, the rims still say so: the view is doubtful, not ok
    assert rec.result["verdict"] == "doubtful" and rec.result["views"][1]["verdict"] == "doubtful"
    assert rec.result["kind"] == "paper2009"
    H = rec.height_map.height_mm
    # Height of the top face: the mode of the height map (the top is its largest flat part).
    top = np.nanmedian(H[H > 0.75 * b.height_mm])
    assert top == pytest.approx(b.height_mm, rel=0.04)
    # (Registration is not asserted here: the paper's orthographic X = col * xcoeff stretches the top
    # face by D / (D - h) = 4 % against the platform-scaled Y = frame * step, so the views differ by
    # more than a rigid motion -- measured 3.2 deg off after alignment.  Use the sheet kind for a
    # perspective camera.)


def test_registration_at_the_far_end_of_hand_placement(tmp_path):
    # The issue: +-3 deg / +-5 mm per view, up to ~6 deg between two views.  Seed 126 of this small
    # scan turns view 1 5.84 deg away from its nominal angle relative to view 0 (the largest of
    # 200 seeds); the registration must still reach the sampling-limited bounds above.
    b = make_block(126, **BLOCK)
    truth = simulate_laser_scan(tmp_path, seed=126, n_views=2, n_frames=80, image_size=(320, 240),
                                y_range_mm=(-55, 50), block=b, field_mm=125)
    T_true = np.asarray(truth["views"][1]["T_view0_from_view"])
    off = abs(np.degrees(np.arctan2(T_true[1, 0], T_true[0, 0])) + 90.0)
    assert off > 5.5
    rec = reconstruct_laser(tmp_path, tmp_path / "laser.json", None, workers=2)
    ang, dist = _pose_error(np.asarray(rec.result["views"][1]["T_view0_from_view"]), T_true,
                            at=(0, 0, b.height_mm / 2))
    assert ang < 0.17 and dist < 0.33, (ang, dist)  # measured 0.051 deg / 0.034 mm


def test_model_height_map_fuses_with_a_photo(scan, recon, tmp_path, cli):
    # Step 5 of the issue: the model's depth edges ready for `fusedge fuse`.  A top-down photo of
    # the same block (the block simulator's intensity image: its own affine, grain, paint, shadows)
    # against the reconstruction's height.tiff (`--height`: 0 is the platform): the fused affine must
    # map the block's 15 true corners from the height map onto the photo.  Truth: height-map px ->
    # view-0 mm (px_to_mm) -> block mm (the laser truth) -> the photo (the block truth).
    import cv2

    from fusedge.sim.block import render_block_scene

    d, b, truth = scan
    photo = render_block_scene(geometry=b, seed=1)
    cv2.imwrite(str(tmp_path / "photo.png"), photo.intensity)
    code, out, err = cli("fuse", "--range", d / "out" / "height.tiff", "--height", "--intensity",
                         tmp_path / "photo.png", "--out", tmp_path / "f", "--json")
    assert code == 0, err
    A = np.asarray(json.loads((tmp_path / "f" / "result.json").read_text())["affine_range_to_intensity"])
    Tb = np.asarray(truth["T_block_from_view0"])
    B = np.array([[Tb[0, 0], Tb[0, 1], Tb[0, 3]], [Tb[1, 0], Tb[1, 1], Tb[1, 3]], [0, 0, 1.0]])
    hm = recon.height_map
    A_true = photo.affine_range_to_intensity @ np.linalg.inv(photo.range_px_to_mm) @ B @ hm.px_to_mm
    ci = photo.corners_intensity_px
    c_hm = np.linalg.inv(A_true) @ np.c_[ci, np.ones(len(ci))].T
    err_px = np.linalg.norm((A @ c_hm)[:2].T - ci, axis=1)
    # The outline lies 0.36-0.58 mm outside on this coarse scan (above), ~1.5 photo px per mm:
    # measured median 0.56 / max 1.01 px.  (The 250-frame benchmark scan: 0.07 / 0.11 px.)
    assert np.median(err_px) < 1.0 and err_px.max() < 1.5, err_px


@pytest.fixture(scope="module")
def bright_reflection(tmp_path_factory):
    # every column holds the stripe and a reflection 14 rows below at 0.9 of its brightness
    d = tmp_path_factory.mktemp("laser_reflection")
    b = make_block(1, **BLOCK)
    truth = simulate_laser_scan(d / "s", seed=1, n_views=2, n_frames=40, image_size=(320, 240),
                                y_range_mm=(-55, 50), block=b, field_mm=125, ghost=0.9)
    return d / "s", b, truth


def test_reflection_as_bright_as_the_stripe_is_told_by_its_offset(bright_reflection):
    # the reflection model learnt where the stripe lies on the platform (its offset, 14 rows in the
    # simulator) tells the stripe from its reflection in most columns, and the points are the
    # surface's, not the reflection's (a reflection's point lies ~5 mm off): truth heights from the
    # simulator's block and poses; measured 1.0-1.1 % of the points beyond 0.5 mm (walls, rims; the
    # same scan without the reflection 1.4 %)
    from fusedge.reconstruct.laser.integration import remove_platform
    from fusedge.reconstruct.laser.pipeline import triangulate_views

    d, b, truth = bright_reflection
    cal, frames = _scan_frames(d)
    stats = []
    views = triangulate_views(cal, frames, workers=2, stripe_stats=stats)
    Tb = np.asarray(truth["T_block_from_view0"])
    for k, ((P, _, _), st) in enumerate(zip(views, stats)):
        assert st["n_reflection"] > 0.8 * st["n_columns"] and st["n_ambiguous"] < 0.1 * st["n_columns"], st
        P = P[remove_platform(P, threshold_mm=1.0)]
        T = np.asarray(truth["views"][k]["T_view0_from_view"])
        Q = (P @ T[:3, :3].T + T[:3, 3]) @ Tb[:3, :3].T + Tb[:3, 3]
        e = np.abs(P[:, 2] - b.height_at(Q[:, :2]))
        assert len(P) > 2000 and np.mean(e > 0.5) < 0.02 and np.median(e) < 0.1, (len(P), np.mean(e > 0.5))


def test_the_reflection_models_column_counts_are_in_the_result_and_the_summary(bright_reflection, tmp_path, cli):
    # result.json's per-view evidence carries the stripe columns: lit, ambiguous and dropped, told
    # from the reflection by its model -- the same counts as triangulate_views' stripe_stats (the
    # test above: > 80 % of the lit columns told, < 10 % dropped); the summary names the model
    import json

    d, _, _ = bright_reflection
    code, out, err = cli("reconstruct", "laser", d, "--calib", d / "laser.json", "--out", tmp_path / "o",
                         "--max-registration-rms", 0, "--max-rotation-error", 0, "--max-translation-error", 0)
    assert code == 0, err
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    for v in r["views"]:
        sc = v["stripe_columns"]
        assert sc["reflection_model"] and sc["n_told_by_reflection"] > 0.8 * sc["n_lit"], sc
        assert sc["n_ambiguous_dropped"] < 0.1 * sc["n_lit"], sc
    assert out.count("reflection model: ") == 2 and "lit columns told from a reflection" in out


def test_a_reflection_with_no_model_is_refused_naming_it(bright_reflection, tmp_path, cli, monkeypatch):
    # where no reflection model can be learnt (no consistent offset), no column can be told: the
    # reflection continues no stripe, so no false surface is built -- exit 3, one line naming the
    # scan and the cause (how many of each view's stripe columns were ambiguous), no traceback, no
    # output folder
    from fusedge.reconstruct.laser import pipeline

    monkeypatch.setattr(pipeline, "FORK_WORKERS", False)  # (the patch below reaches the workers)
    monkeypatch.setattr(pipeline, "_reflection_model", lambda *a, **k: None)
    d, _, _ = bright_reflection
    code, out, err = cli("reconstruct", "laser", d, "--calib", d / "laser.json", "--out", tmp_path / "o")
    assert code == 3, err
    assert err.count("\n") == 1 and "Traceback" not in err and str(d) in err
    assert "a reflection as bright as the stripe" in err and "view0: " in err and "view1: " in err
    assert not (tmp_path / "o").exists()


def test_a_view_of_one_frame_is_a_one_line_input_error(scan, tmp_path, cli):
    d, _, _ = scan
    c = json.loads((d / "laser.json").read_text())
    c["views"][1]["frames"] = c["views"][1]["frames"][40:41]
    (tmp_path / "one.json").write_text(json.dumps(c))
    code, out, err = cli("reconstruct", "laser", d, "--calib", tmp_path / "one.json", "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "views[1]" in err and "1 frame" in err and not (tmp_path / "o").exists()


def test_cloud_carries_a_per_point_residual(scan, recon):
    from scipy.interpolate import RegularGridInterpolator

    d, b, _ = scan
    raw = (d / "out" / "cloud.ply").read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    assert b"property float residual_mm" in head
    P = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("residual_mm", "<f4")])
    assert len(P) == len(recon.cloud_mm)
    # oracle: SciPy's linear grid interpolation of the height map at the points
    hm = recon.height_map
    h, w = hm.height_mm.shape
    rows = hm.origin_xy_mm[1] - hm.pitch_mm * np.arange(h)  # decreasing y
    cols = hm.origin_xy_mm[0] + hm.pitch_mm * np.arange(w)
    f = RegularGridInterpolator((rows[::-1], cols), hm.height_mm[::-1], bounds_error=False, fill_value=np.nan)
    ref = P["z"] - f(np.column_stack([P["y"], P["x"]]))
    both = np.isfinite(ref) & np.isfinite(P["residual_mm"])
    assert both.mean() > 0.9
    np.testing.assert_allclose(P["residual_mm"][both], ref[both], atol=1e-4)
    # on the top face the residual is the stripe noise (measured median |r| 0.01 mm); larger values
    # sit on walls' edges, where the height map's cell mixes two heights
    top = both & (P["z"] > b.height_mm - 1)
    assert np.median(np.abs(P["residual_mm"][top])) < 0.03
    r = recon.result["cloud"]["residual_mm"]
    assert r["median_abs"] < 0.05 and r["n_unknown"] == int(np.isnan(P["residual_mm"]).sum())


def test_views_that_do_not_agree_are_refused(scan, tmp_path):
    from fusedge.errors import NothingFoundError

    d, _, _ = scan
    # the well-registered views of this scan leave 0.03-0.05 mm; a limit below that refuses them,
    # naming the view and its residual
    with pytest.raises(NothingFoundError, match=r"view1 0\.0\d\d mm > 0\.01 mm"):
        reconstruct_laser(d, d / "laser.json", tmp_path / "o", workers=2, max_registration_rms_mm=0.01)
    assert not (tmp_path / "o").exists()


def test_too_coarse_a_scan_is_refused_not_silently_wrong(tmp_path, cli):
    # a stripe every 5 mm: the top-face alignment cannot reach the truth (measured 0.8-1.7 deg and
    # 0.6-2.1 mm off on the benchmark's block with 40 frames); the views then leave 0.4-0.5 mm of
    # residual against view 0, so the scan is refused with that reason instead of a wrong model
    b = make_block(1, **BLOCK)
    truth = simulate_laser_scan(tmp_path / "s", seed=1, n_views=2, n_frames=21, image_size=(320, 240),
                                y_range_mm=(-55, 50), block=b, field_mm=125)
    code, out, err = cli("reconstruct", "laser", tmp_path / "s", "--calib", tmp_path / "s" / "laser.json",
                         "--out", tmp_path / "o", "--json")
    if code == 0:  # if it is accepted, it must be right to the coarse sampling's bound
        v = json.loads(out)["views"][1]
        ang, dist = _pose_error(np.asarray(v["T_view0_from_view"]), np.asarray(truth["views"][1]["T_view0_from_view"]),
                                at=(0, 0, b.height_mm / 2))
        assert ang < 0.5 and dist < 1.0 and v["registration_rms_mm"] <= 0.15
    else:
        assert code == 3 and "do not lie on view 0" in err and err.count("\n") == 1
        assert not (tmp_path / "o").exists()


def test_the_refusal_of_a_coarse_scan_names_the_scan_step(tmp_path, cli):
    # the contract battery's coarse scan: 12 frames of 160 x 120 px over the sheet's 200 mm travel,
    # a stripe every 200 / 11 = 18.18 mm on the platform (the simulator's sheet positions): no
    # height map can follow the cloud; the one-line refusal says how far apart the stripes lie
    truth = simulate_laser_scan(tmp_path / "s", seed=0, n_views=1, n_frames=12, image_size=(160, 120))
    code, out, err = cli("reconstruct", "laser", tmp_path / "s", "--calib", tmp_path / "s" / "laser.json",
                         "--out", tmp_path / "o")
    assert code == 3 and err.count("\n") == 1 and "Traceback" not in err
    step = 200.0 / (truth["n_frames"] - 1)
    assert f"the stripes lie {step:.2f} mm apart" in err and "12 frames per view" in err
    assert not (tmp_path / "o").exists()


def test_one_view_coarse_scan_keeps_the_top_face(tmp_path):
    # 40 frames over 200 mm: a stripe every 5 mm, farther apart than the 3 mm a shadow may span;
    # the interpolation must bridge one scan step (else the gaps between the stripes, which touch
    # the platform, became platform: a height map at 0 mm under a cloud at 35 mm, exit 0)
    truth = simulate_laser_scan(tmp_path / "s", seed=1, n_views=1, n_frames=40, image_size=(320, 240))
    rec = reconstruct_laser(tmp_path / "s", tmp_path / "s" / "laser.json", tmp_path / "o", workers=2)
    height = tifffile.imread(tmp_path / "o" / "height.tiff")
    top = height[height > 30.0]
    # the top face is 122 x 127 mm, 0.5 mm cells: ~62 000 cells (the stripes' ends and the rim's
    # interpolation take some); its height within 0.05 mm of the truth's 35 mm
    assert top.size > 40000 and abs(np.median(top) - truth["block_mm"]["height_mm"]) < 0.05
    assert rec.result["cloud"]["residual_mm"]["median_abs"] < 0.1


def test_a_height_map_that_does_not_follow_the_cloud_is_refused(tmp_path, monkeypatch):
    from fusedge.errors import NothingFoundError
    from fusedge.reconstruct.laser import pipeline

    simulate_laser_scan(tmp_path / "s", seed=1, n_views=1, n_frames=40, image_size=(320, 240))
    real = pipeline.grid_height_map

    def flat(*a, **kw):  # a height map that lost the top face (the defect the check is for)
        hm = real(*a, **kw)
        return type(hm)(np.where(np.isfinite(hm.height_mm), 0.0, np.nan), hm.origin_xy_mm, hm.pitch_mm)

    monkeypatch.setattr(pipeline, "grid_height_map", flat)
    with pytest.raises(NothingFoundError, match=r"the height map does not follow the cloud \(median \|height - map\| 3\d\.\d+ mm"):
        reconstruct_laser(tmp_path / "s", tmp_path / "s" / "laser.json", tmp_path / "o", workers=2)
    assert not (tmp_path / "o").exists()


def test_mesh_files_match_trimesh(tmp_path, rng):
    """mesh.ply / mesh.stl are written with NumPy; trimesh (the oracle) reads back the same
    vertices, faces and face normals, and trimesh's own PLY export of the mesh has the same body."""
    import trimesh

    from fusedge.io.mesh import face_normals, write_mesh
    from fusedge.reconstruct.laser.integration import HeightMap, mesh_from_height_map

    H = rng.uniform(0.0, 5.0, size=(7, 9))
    H[2, 3] = H[5, 0] = np.nan  # cells without a height: their quads give no face
    m = mesh_from_height_map(HeightMap(H, np.array([10.0, 20.0]), 0.5))
    assert len(m.vertices) == 61 and len(m.faces) == 2 * (6 * 8 - 4 - 2)  # an inner cell: 4 quads, an edge cell: 2
    oracle = trimesh.Trimesh(vertices=m.vertices, faces=m.faces, process=False)
    for ext in ("ply", "stl"):
        write_mesh(tmp_path / f"m.{ext}", m.vertices, m.faces)
        back = trimesh.load(tmp_path / f"m.{ext}", process=False)
        np.testing.assert_allclose(back.vertices[back.faces], m.vertices[m.faces], rtol=0, atol=1e-5)  # float32
    np.testing.assert_allclose(face_normals(m.vertices, m.faces), oracle.face_normals, atol=1e-12)
    stl = trimesh.load(tmp_path / "m.stl", process=False)
    np.testing.assert_allclose(stl.face_normals, oracle.face_normals, atol=1e-6)
    ours = (tmp_path / "m.ply").read_bytes()
    theirs = oracle.export(file_type="ply")
    assert ours.split(b"end_header\n", 1)[1] == theirs.split(b"end_header\n", 1)[1]
    with pytest.raises(ValueError, match="ply or stl"):
        write_mesh(tmp_path / "m.obj", m.vertices, m.faces)


def _scan_frames(d):
    from fusedge.io.frames import FrameFiles
    from fusedge.reconstruct.laser.calib import read_laser_calibration

    cal = read_laser_calibration(d / "laser.json", d)
    return cal, [FrameFiles([f.path for f in v.frames], image_size=cal.camera.image_size) for v in cal.views]


#: Stage 1 of the module's scan in a fresh process, as an application's script with no
#: ``if __name__ == "__main__":`` guard (a runner's threads, pytest-xdist's, would decide the start
#: method in the test's own process): argv scan folder, output .npz, "thread" to keep a second
#: thread alive during the call (workers are then threads); it asserts the start method it was
#: meant to take.
_STAGE_ONE_ALONE = """
import sys, threading
import numpy as np
from fusedge.io.frames import FrameFiles
from fusedge.reconstruct.laser import pipeline
from fusedge.reconstruct.laser.calib import read_laser_calibration
d, out, host = sys.argv[1], sys.argv[2], sys.argv[3] == "thread"
cal = read_laser_calibration(d + "/laser.json", d)
frames = [FrameFiles([f.path for f in v.frames], image_size=cal.camera.image_size) for v in cal.views]
stop = threading.Event()
th = threading.Thread(target=stop.wait)
if host:
    th.start()
assert pipeline._process_start_method() == (None if host else "fork")
stats = []
views = pipeline.triangulate_views(cal, frames, workers=2, stripe_stats=stats)
stop.set()
np.savez(out, *[a for P, n, fr in views for a in (P, np.array([n]), fr)],
         stats=np.array([list(s.values()) for s in stats]), stat_keys=np.array(list(stats[0])))
"""


def _stage_one_alone(d, tmp_path, mode):
    import subprocess
    import sys

    script = tmp_path / f"stage_one_{mode}.py"  # (a file: a script multiprocessing would import again)
    script.write_text(_STAGE_ONE_ALONE)
    out = tmp_path / f"{mode}.npz"
    subprocess.run([sys.executable, str(script), str(d), str(out), mode], check=True, timeout=600)
    z = np.load(out)
    n_views = (len(z.files) - 2) // 3
    keys = [str(k) for k in z["stat_keys"]]
    return ([(z[f"arr_{3 * k}"], int(z[f"arr_{3 * k + 1}"][0]), z[f"arr_{3 * k + 2}"]) for k in range(n_views)],
            [dict(zip(keys, map(int, row))) for row in z["stats"]])


def test_stage_one_in_worker_processes_is_the_same_as_in_threads_and_in_one(scan, monkeypatch, tmp_path):
    # worker processes forked from the process itself (a process without other threads: run in a
    # fresh one), worker threads (a process with other live threads, where a fork could copy a lock
    # another thread holds; or FORK_WORKERS off) and one worker compute the same, bit for bit: the
    # points of every view, their frames and the stripe column counts; in-memory frames too
    import threading

    from fusedge.reconstruct.laser import pipeline

    d, _, _ = scan
    cal, frames = _scan_frames(d)
    runs = {"fork": _stage_one_alone(d, tmp_path, "fork"), "script with a thread": _stage_one_alone(d, tmp_path, "thread")}
    stop = threading.Event()
    host = threading.Thread(target=stop.wait)  # an API user's thread, alive during the calls
    host.start()
    try:
        assert pipeline._process_start_method() is None
        in_memory = [[img for img in v] for v in frames]
        for name, fork_workers, workers, fr in (("host thread", True, 2, frames), ("host thread arrays", True, 2, in_memory),
                                                ("threads", False, 2, frames), ("one", True, 1, frames)):
            monkeypatch.setattr(pipeline, "FORK_WORKERS", fork_workers)
            stats: list = []
            runs[name] = (pipeline.triangulate_views(cal, fr, workers=workers, stripe_stats=stats), stats)
    finally:
        stop.set()
        host.join()
    ref, ref_stats = runs["one"]
    assert sum(len(P) for P, _, _ in ref) > 5000 and all(s["n_columns"] > 0 for s in ref_stats)
    for name in ("fork", "script with a thread", "host thread", "host thread arrays", "threads"):
        views, stats = runs[name]
        assert stats == ref_stats, name
        for (P, n, fr), (P0, n0, fr0) in zip(views, ref):
            assert n == n0 and np.array_equal(P, P0) and np.array_equal(fr, fr0), name


def test_a_bad_frame_read_by_a_forked_worker_is_a_one_line_input_error(scan, tmp_path, cli):
    # the error raised in the worker process reaches the CLI as in one process: exit 2, one line
    # naming the file, nothing written
    import shutil

    d, _, _ = scan
    s = tmp_path / "s"
    shutil.copytree(d, s, ignore=shutil.ignore_patterns("out"))
    bad = s / "view1" / "frame_050.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    code, out, err = cli("reconstruct", "laser", s, "--calib", s / "laser.json", "--out", tmp_path / "o",
                         "--workers", 2)
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert str(bad) in err and not (tmp_path / "o").exists()
    # the API's InputError as raised in one process: the file as its ``path``
    from fusedge.errors import InputError

    with pytest.raises(InputError) as e:
        reconstruct_laser(s, s / "laser.json", None, workers=2)
    assert e.value.path == str(bad) and str(bad) not in e.value.problem
