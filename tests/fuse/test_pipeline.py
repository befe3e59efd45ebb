"""The whole chain on small simulated block scenes: the known affine is recovered automatically."""

import json

import numpy as np
import pytest

from fusedge.fuse.affine import map_points
from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps, result_dict
from fusedge.sim.block import make_block, render_block_scene


def _errors(res, scene):
    fine = np.linalg.norm(map_points(res.affine, scene.corners_range_px) - scene.corners_intensity_px, axis=1)
    coarse = np.linalg.norm(map_points(res.affine_coarse, scene.corners_range_px) - scene.corners_intensity_px, axis=1)
    return fine, coarse


@pytest.fixture(scope="module")
def scenes():
    return {s: render_block_scene(seed=s) for s in (21, 22)}


@pytest.mark.parametrize("seed", [21, 22])
def test_chain_recovers_known_affine(scenes, seed):
    s = scenes[seed]
    res = fuse_edge_maps(s.range_mm, s.intensity)
    fine, coarse = _errors(res, s)
    assert res.path == "corners"
    # the targets: mapped-corner error median <= 0.5 px, max <= 1.5 px; coarse median <= 3 px
    assert np.median(fine) <= 0.5 and fine.max() <= 1.5
    assert np.median(coarse) <= 3.0
    assert len(res.control_range_px) >= 4
    c = res.counts()
    # shadows (incl. the notch's) are intensity-only edges; depth edges are seen by both maps
    assert c["intensity_only"] > 100 and c["both"] > 0.9 * res.range_edges.n_points


def test_shadow_edges_are_intensity_only(scenes):
    s = scenes[21]
    res = fuse_edge_maps(s.range_mm, s.intensity)
    g = s.geometry
    # truth: the shadow's outer boundary = the outline shifted by the shadow vector; intensity-only
    # points must lie off the block (in block mm, outside the footprint)
    M = s.range_px_to_mm @ np.linalg.inv(s.affine_range_to_intensity)
    io = res.fused_points_px[res.fused_labels == 1]
    mm = io @ M[:2, :2].T + M[:2, 2]
    assert np.mean(g.height_at(mm) == 0) > 0.9


def test_paper_correspondence_on_small_rotation():
    # the paper's own steps compare lengths and angles directly, so they assume maps of nearly the
    # same scale and orientation (its range map is first projected by P): 3 % scale, 2 deg rotation
    t = np.radians(2.0)
    A = np.array([[1.03 * np.cos(t), -1.03 * np.sin(t), 20.0], [1.03 * np.sin(t), 1.03 * np.cos(t), 15.0], [0, 0, 1.0]])
    s = render_block_scene(make_block(5), seed=5, affine=A)
    res = fuse_edge_maps(s.range_mm, s.intensity, options=FusionOptions(correspondence="paper"))
    fine, coarse = _errors(res, s)
    assert res.verdict == "ok" and np.median(fine) <= 0.5 and fine.max() <= 1.5
    # the paper's pairing alone is poor here (the shadow regions, pocket-floor shadows included,
    # add corners that move the corners' centroid, so angles and lengths about it disagree): its
    # hypothesis was tried, scored below the ok threshold and lost to the edge-based fallback
    corner = [h for h in res.hypotheses if h.name == "corners"]
    assert len(corner) == 1 and corner[0].score < 0.7 < res.quality.within_1px
    assert res.path == "fallback"


def test_forced_fallback_and_rigid_icp(scenes):
    s = scenes[22]
    res = fuse_edge_maps(s.range_mm, s.intensity, options=FusionOptions(force_fallback=True))
    assert res.path == "fallback"
    fine, _ = _errors(res, s)
    # the fallback searches +-10 deg, +-10 % scale around the frame-to-frame map, which covers this
    # scene's affine: solved to the corner path's targets
    assert np.median(fine) <= 0.5 and fine.max() <= 1.5
    d = result_dict(res)
    assert d["path"] == "fallback" and d["control_points"] == []
    json.dumps(d)


def test_similarity_icp_option(scenes):
    s = scenes[21]
    res = fuse_edge_maps(s.range_mm, s.intensity, options=FusionOptions(icp_model="similarity"))
    # anisotropic truth: a similarity cannot fit it, the coarse affine's anisotropy is kept only
    # if ICP composes onto it -> the result must still be within the coarse error budget
    fine, coarse = _errors(res, s)
    assert np.median(fine) <= 3.0


def test_cloud_with_projection_matrix(tmp_path, cli):
    from fusedge.geometry.camera import Camera

    g = make_block(7)
    s = render_block_scene(g, seed=7)
    # cloud: the visible surfaces on a 0.5 mm grid in the block frame (height map)
    xs = np.arange(-20, 145, 0.5)
    ys = np.arange(-20, 148, 0.5)
    X, Y = np.meshgrid(xs, ys)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    pts = np.column_stack([xy, g.height_at(xy)])
    # a camera 10 m above the block looking down, 1 px ~ 1 mm on the top face: the walls project
    # to < 0.25 px, so the depth edges sit at the top-face rim
    f = 10000.0 - g.height_mm
    K = np.array([[f, 0, 90.0], [0, f, 90.0], [0, 0, 1]])
    R = np.diag([1.0, -1.0, -1.0])
    t = -R @ np.array([61.0, 62.0, 10000.0])
    cam = Camera.create(K, [], R, t, (190, 190))
    P = cam.P
    np.save(tmp_path / "cloud.npy", pts)
    (tmp_path / "P.json").write_text(json.dumps({"P": P.tolist(), "image_size": [190, 190]}))
    from fusedge.io import write_image

    write_image(tmp_path / "int.png", s.intensity)
    code, out, err = cli("fuse", "--cloud", tmp_path / "cloud.npy", "--calib", tmp_path / "P.json",
                         "--intensity", tmp_path / "int.png", "--out", tmp_path / "o", "--json")
    assert code == 0, err
    r = json.loads(out)
    A = np.array(r["affine_range_to_intensity"])
    top = np.column_stack([s.corners_mm, np.full(len(s.corners_mm), g.height_mm)])
    p_px = cam.project(top)
    e = np.linalg.norm(map_points(A, p_px) - s.corners_intensity_px, axis=1)
    # same targets as the range-image path (median 0.5 px, max 1.5 px)
    assert np.median(e) <= 0.5 and e.max() <= 1.5


# --- trust score, verdicts and the alternatives (issue 11) ------------------------------------------
def _variety(seed, fmt):
    from fusedge.sim.block import block_variety

    g, kw = block_variety(seed)
    return render_block_scene(g, seed=seed, range_format=fmt, **kw)


def test_height_map_read_as_depth_is_solved_by_the_no_data_reading():
    # a height map whose platform is exactly 0, read as a user who forgets --height does: 0 = no
    # data. The block's outline is then a data/no-data border; the reading "no data as background"
    # (height: the platform at 0) makes it a depth edge again.
    s = _variety(1003, "height")
    z = np.where(s.range_mm > 0, s.range_mm, np.nan)
    res = fuse_edge_maps(z, s.intensity)
    fine, _ = _errors(res, s)
    assert res.verdict == "ok" and fine.max() <= 1.5 and np.median(fine) <= 0.3
    assert res.range_reading == "height, no data as background"


def test_height_map_with_flag_and_result_quality_block():
    s = _variety(1001, "height")
    res = fuse_edge_maps(s.range_mm, s.intensity, options=FusionOptions(range_is_height=True))
    fine, _ = _errors(res, s)
    assert res.verdict == "ok" and fine.max() <= 1.5
    q = result_dict(res)["quality"]
    assert q["verdict"] == "ok" and q["within_1px"] >= 0.7 and q["within_3px"] >= q["within_1px"]
    assert q["null_hypothesis"]["within_1px"] < q["within_1px"] / 2
    assert q["hypotheses"][0]["hypothesis"] == f"{res.range_reading}/{res.path}"
    # the runner-up is a different map (the 180-degree turn at least), clearly worse
    assert q["runner_up"] is not None and q["runner_up"]["max_distance_px"] > 3
    assert q["runner_up"]["within_1px"] < q["within_1px"]
    json.dumps(result_dict(res))


def test_rigid_icp_is_rigid_and_fails_an_anisotropic_scene(scenes):
    s = scenes[21]
    res = fuse_edge_maps(s.range_mm, s.intensity, options=FusionOptions(icp_model="rigid"))
    for h in res.hypotheses:
        assert np.allclose(np.linalg.svd(h.affine[:2, :2], compute_uv=False), 1.0, atol=1e-9)
    # the truth has per-axis scales 1.3-1.8: no rigid map explains it, and the verdict says so
    assert res.verdict == "failed"


def test_texture_is_not_an_alignment(scenes):
    import cv2

    s = scenes[21]
    h, w = s.intensity.shape
    tex = cv2.GaussianBlur(np.random.default_rng(0).uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2.0)
    res = fuse_edge_maps(s.range_mm, tex)
    # dense texture puts half the range edges near some intensity edge by chance; the null
    # hypothesis (the same map against the rotated / shifted texture) does almost as well
    assert res.verdict == "failed" and "null" in res.verdict_reason


def test_part_outside_the_image_is_doubtful(scenes):
    s = scenes[22]
    img = s.intensity.copy()
    img[:, int(img.shape[1] * 0.55):] = 120          # 45 % of the view blank
    res = fuse_edge_maps(s.range_mm, img)
    assert res.verdict == "doubtful" and "ok needs" in res.verdict_reason


def test_identity_near_prior_on_a_registered_pair():
    # a registered pair: the intensity image on the range grid itself (identity + 1.5 px shift)
    A = np.array([[1.0, 0.0, 1.5], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]])
    s = render_block_scene(make_block(9), seed=9, affine=A)
    z = s.range_mm[: s.intensity.shape[0], : s.intensity.shape[1]]
    h, w = z.shape
    img = s.intensity[:h, :w]
    for model in ("identity-near", "affine"):
        res = fuse_edge_maps(z, img, options=FusionOptions(model=model))
        fine, _ = _errors(res, s)
        assert res.verdict == "ok" and fine.max() <= 0.5, model
        assert res.path == "identity"     # the same-size pair starts (and, being ok, ends) at the identity
