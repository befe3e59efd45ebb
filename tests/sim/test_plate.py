"""Tests of the plate simulator (fusedge.sim.plate): truth, camera model, rendering, cloud, files, CLI.

Oracles: OpenCV's projectPoints for the camera model, SciPy's KD-tree for the cloud pitch, numpy
(SVD plane fit, cross products) for the geometry, trimesh for reading the PLY file back.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from fusedge.sim.plate import SIDE, TABLE, TOP, WALL, simulate_plate, write_plate_scene
from fusedge.sim.render import SimCamera

CLEAN = dict(blur_sigma_px=0.0, noise_sigma_gl=0.0, shot_gain_gl=0.0)


@pytest.fixture(scope="module")
def small():
    """A 400 x 300 fibre scene (about 0.3 s)."""
    return simulate_plate(5, image_size=(400, 300), mm_per_px=0.03, diameters_mm=[2.5])


@pytest.fixture(scope="module")
def clean_plain():
    """A noise-free, blur-free 640 x 480 plain scene whose camera does not see the side face (so the
    top edge of the plate separates the top from the table directly)."""
    for seed in range(20):
        sc = simulate_plate(seed, image_size=(640, 480), texture="plain", **CLEAN)
        g = sc.geometry
        if g.to_uv(sc.camera.centre_mm[None])[0] @ g.edge_normal_uv < g.edge_offset_mm:
            return sc
    raise AssertionError("no seed with a hidden side face")


def _cv_project(calib: dict, pts: np.ndarray) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(np.asarray(calib["R"], float))
    uv, _ = cv2.projectPoints(np.asarray(pts, float).reshape(-1, 1, 3), rvec, np.asarray(calib["t"], float),
                              np.asarray(calib["K"], float), np.asarray(calib["dist"], float))
    return uv.reshape(-1, 2)


# -- determinism and seeds ------------------------------------------------------------------------

def test_same_seed_same_bytes(small, tmp_path):
    again = simulate_plate(5, image_size=(400, 300), mm_per_px=0.03, diameters_mm=[2.5])
    a = write_plate_scene(small, tmp_path / "a")
    b = write_plate_scene(again, tmp_path / "b")
    assert sorted(a) == ["calib", "cloud", "image", "truth"]
    for key in a:
        assert a[key].read_bytes() == b[key].read_bytes(), key


def test_noise_seed_changes_noise_only(small):
    other = simulate_plate(5, image_size=(400, 300), mm_per_px=0.03, diameters_mm=[2.5], noise_seed=99)
    same = simulate_plate(5, image_size=(400, 300), mm_per_px=0.03, diameters_mm=[2.5], noise_seed=5)
    assert np.array_equal(same.image, small.image) and np.array_equal(same.cloud_mm, small.cloud_mm)
    ta, tb = dict(small.truth), dict(other.truth)
    assert ta.pop("capture")["noise_seed"] == 5 and tb.pop("capture")["noise_seed"] == 99
    assert json.dumps(ta, default=np.ndarray.tolist) == json.dumps(tb, default=np.ndarray.tolist)
    assert small.calib == other.calib
    assert np.array_equal(small.radiance, other.radiance)  # same scene, same rendering
    diff = small.image.astype(int) - other.image.astype(int)
    # fresh noise: the difference of two captures has std sqrt(2) * sigma_n at least
    sigma = small.truth["params"]["image"]["noise_sigma_gl"]
    assert np.std(diff) > 0.8 * np.sqrt(2) * sigma
    assert small.cloud_mm.shape != other.cloud_mm.shape or not np.array_equal(small.cloud_mm, other.cloud_mm)


# -- camera model ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def full_distortion_camera():
    rng = np.random.default_rng(3)
    R, _ = cv2.Rodrigues(rng.normal(0, 0.2, 3))
    K = np.array([[7000.0, 0.0, 812.3], [0.0, 7003.5, 590.8], [0.0, 0.0, 1.0]])
    dist = np.array([-0.14, 0.04, 2.5e-4, -1.5e-4, 0.02])  # all five OpenCV terms
    return SimCamera(K=K, dist=dist, R=R, t=np.array([1.0, -2.0, 30.0]), image_size=(1600, 1200))


def test_projection_equals_opencv(full_distortion_camera, small):
    cam = full_distortion_camera
    rng = np.random.default_rng(0)
    pts = cam.centre_mm + 200 * cam.pixel_rays(rng.uniform(-0.5, [1599.5, 1199.5], (2000, 2)))
    pts += rng.normal(0, 2, pts.shape)
    ours = cam.project(pts)
    theirs = _cv_project(cam.to_calib_dict(), pts)
    assert np.max(np.abs(ours - theirs)) < 1e-9  # same closed-form model in double precision
    # the scene's calib.json: the truth hole centres project where truth says
    t = small.truth
    centres = np.array([h["center_mm"] for h in t["holes"]])
    assert np.max(np.abs(_cv_project(small.calib, centres) - np.array(t["hole_centers_px"]))) < 1e-9


def test_undistortion_inverts_opencv(full_distortion_camera):
    cam = full_distortion_camera
    rng = np.random.default_rng(1)
    px = np.concatenate([rng.uniform(-0.5, [1599.5, 1199.5], (5000, 2)),
                         [[-0.5, -0.5], [1599.5, -0.5], [-0.5, 1199.5], [1599.5, 1199.5]]])
    pts = cam.centre_mm + 150.0 * cam.pixel_rays(px)
    # a ray through a pixel, projected back by OpenCV, lands on the pixel (spec: < 1e-6 px)
    assert np.max(np.abs(_cv_project(cam.to_calib_dict(), pts) - px)) < 1e-6


# -- rendering ------------------------------------------------------------------------------------

def test_boundary_edge_crosses_half_level_at_truth_line(clean_plain):
    """Blur-free, noise-free radiance: in each image row (or column) across the top edge, the
    integrated fraction of the top level puts the edge at the projected truth line.

    For a straight edge the sum over a row of the pixels' covered fractions is exactly the edge's
    position at the row centre; the 16 x 16 multi-jittered sub-pixel pattern estimates each
    pixel's fraction to 0.005 rms / 0.017 worst case (straight edges, measured over 3000 random
    lines), and a row has one or two partial pixels: so rows within 0.025 px, rms < 0.008 px and
    no bias (mean < 0.002 px, ~5 standard errors for > 200 rows).
    """
    sc = clean_plain
    g, cam = sc.geometry, sc.camera
    p, d = g.boundary_line()
    px = cam.project(p + np.linspace(-80, 80, 40001)[:, None] * d)
    w, h = cam.image_size
    px = px[(px[:, 0] > 0) & (px[:, 0] < w - 1) & (px[:, 1] > 0) & (px[:, 1] < h - 1)]
    steep = abs(px[-1, 1] - px[0, 1]) > abs(px[-1, 0] - px[0, 0])
    img = sc.radiance if steep else sc.radiance.T  # scan across the edge along image rows
    P = px if steep else px[:, ::-1]
    P = P[np.argsort(P[:, 1])]
    inside = cam.project(p - 0.5 * g.edge_normal_mm)[0]  # a point on the plate
    inside = inside if steep else inside[::-1]
    plate_left = inside[0] < np.interp(inside[1], P[:, 1], P[:, 0])
    errs = []
    for v in range(int(np.ceil(P[0, 1])) + 15, int(P[-1, 1]) - 15):
        x0 = np.interp(v, P[:, 1], P[:, 0])
        k = np.arange(int(round(x0)) - 14, int(round(x0)) + 15)
        if k[0] < 0 or k[-1] >= img.shape[1]:
            continue
        prof, off = img[v, k], k - x0
        near, far = (off < -4) & (off > -13), (off > 4) & (off < 13)
        top_sel, oth_sel = (near, far) if plate_left else (far, near)
        l_top = np.polyval(np.polyfit(off[top_sel], prof[top_sel], 1), off)  # local linear levels
        l_oth = np.polyval(np.polyfit(off[oth_sel], prof[oth_sel], 1), off)
        win = np.abs(off) <= 3.5
        frac = (prof[win] - l_oth[win]) / (l_top[win] - l_oth[win])
        est = k[win][0] - 0.5 + frac.sum() if plate_left else k[win][-1] + 0.5 - frac.sum()
        errs.append(est - x0)
    errs = np.array(errs)
    assert errs.size > 200
    assert np.max(np.abs(errs)) < 0.025
    assert np.sqrt(np.mean(errs ** 2)) < 0.008
    assert abs(np.mean(errs)) < 0.002
    # with no blur and no noise, the image is the rounded, clipped radiance
    assert np.array_equal(sc.image, np.clip(np.rint(sc.radiance), 0, 255).astype(np.uint8))


def test_rim_labels_match_truth_circle(clean_plain):
    """Rays aimed at points 5 um outside / inside the truth rim on the top plane hit the top there /
    go into the hole (wall or table); the wall is seen (the second, wrong circle)."""
    sc = clean_plain
    g, cam = sc.geometry, sc.camera
    ang = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    for c, r in zip(g.hole_centres_uv_mm, g.hole_radii_mm):
        for dr, want in ((0.005, {TOP}), (-0.005, {WALL, TABLE})):
            target = g.to_mm(c + (r + dr) * ring)
            dirs = target - cam.centre_mm
            dist = np.linalg.norm(dirs, axis=1)
            hit = g.intersect(cam.centre_mm, dirs / dist[:, None])
            assert set(np.unique(hit.label)) <= want
            if want == {TOP}:
                assert np.max(np.abs(hit.t_mm - dist)) < 1e-9  # lands exactly on the target
        rim_px = cam.project(g.to_mm(c + r * ring))
        inside = cv2.pointPolygonTest(rim_px.astype(np.float32).reshape(-1, 1, 2), (0.0, 0.0), False)
        assert inside < 0
        mask = np.zeros(sc.label.shape, np.uint8)
        cv2.fillPoly(mask, [np.round(rim_px).astype(np.int32)], 1)
        assert np.count_nonzero((mask > 0) & (sc.label == WALL)) > 20


def _region(calib, pts_mm):
    """Filled polygon of projected points (OpenCV's projection), (H, W) uint8."""
    w, h = calib["image_size"]
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round(_cv_project(calib, pts_mm) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    return mask


def _shrink(mask, px=2):
    return cv2.erode(mask, np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def test_surface_labels_match_projected_truth():
    """Independent of the ray caster: through a hole, pixels inside both projected rims (top and
    bottom) see the table, inside the top rim only the wall; between the projected top and bottom
    edges of the boundary the side face (when the camera is on the side of it). 2 px margins keep
    away from the anti-aliased edge pixels and the polygons' chord error."""
    for seed in range(8, 40):
        sc = simulate_plate(seed, image_size=(480, 360), mm_per_px=0.03, texture="plain", diameters_mm=[3.0], **CLEAN)
        g = sc.geometry
        if g.to_uv(sc.camera.centre_mm[None])[0] @ g.edge_normal_uv > g.edge_offset_mm:
            break
    else:
        raise AssertionError("no seed with a visible side face")
    lab, th = sc.label, g.thickness_mm
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    ring = g.hole_centres_uv_mm[0] + g.hole_radii_mm[0] * np.stack([np.cos(ang), np.sin(ang)], 1)
    top_rim, bottom_rim = _region(sc.calib, g.to_mm(ring)), _region(sc.calib, g.to_mm(ring, th))
    table_in = _shrink(top_rim & bottom_rim)
    wall_in = _shrink(top_rim & (1 - bottom_rim))
    assert table_in.sum() > 1000 and wall_in.sum() > 50
    assert np.all(lab[table_in] == TABLE) and np.all(lab[wall_in] == WALL)
    assert not np.any(lab[_shrink(1 - top_rim)] == WALL)
    p, d = g.boundary_line()
    s = np.linspace(-60, 60, 2001)[:, None]
    quad = np.concatenate([p + s * d, (p - th * g.normal + s * d)[::-1]])
    side = _region(sc.calib, quad)
    assert _shrink(side).sum() > 200
    assert np.all(lab[_shrink(side)] == SIDE)
    assert not np.any(lab[_shrink(1 - side)] == SIDE)


@pytest.mark.parametrize("texture", ["plain", "fibre", "shiny"])
def test_every_texture_renders(texture):
    sc = simulate_plate(11, texture=texture, image_size=(320, 240), mm_per_px=0.04, diameters_mm=[2.0],
                        blur_sigma_px=0.8, noise_sigma_gl=1.0)
    img = sc.image.astype(float)
    lab = sc.label
    top = lab == TOP
    hole = np.zeros(lab.shape, np.uint8)
    g = sc.geometry
    ang = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    ring = g.hole_centres_uv_mm[0] + g.hole_radii_mm[0] * np.stack([np.cos(ang), np.sin(ang)], 1)
    rim = sc.camera.project(g.to_mm(ring))
    cv2.fillPoly(hole, [np.round(rim).astype(np.int32)], 1)
    hole = cv2.erode(hole, np.ones((5, 5), np.uint8)) > 0  # well inside the hole
    top_in = cv2.erode(top.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    # healthy plate-top vs through-hole contrast (spec: >= 60 grey levels on average)
    assert img[top_in].mean() - img[hole].mean() >= 60
    assert set(np.unique(lab)) >= {TOP, WALL, TABLE}
    spread = np.percentile(img[top_in], 99) - np.percentile(img[top_in], 1)
    if texture == "plain":
        assert spread < 25  # faint low-frequency variation and noise only
    elif texture == "fibre":
        assert spread > 60  # tows, resin lines and loose fibres: strong texture
    else:
        assert np.mean(img[top_in] >= 255) > 0.001  # saturated specular lobes


# -- point cloud ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cloud_scene():
    return simulate_plate(7, image_size=(480, 360), mm_per_px=0.03, texture="plain", depth_noise_mm=0.01,
                          outlier_fraction=0.008, edge_dropout=1.0, edge_band_mm=0.2)


def _true_depth(g, xy):
    o = np.concatenate([xy, np.zeros((xy.shape[0], 1))], 1)
    hit = g.intersect(o, np.broadcast_to([0.0, 0.0, 1.0], o.shape))
    return hit.t_mm


def test_cloud_top_plane_fits_truth_within_noise(small):
    g = small.geometry
    sigma = small.truth["params"]["cloud"]["depth_noise_mm"]
    pts = small.cloud_mm
    uv = g.to_uv(pts)
    far = (g.edge_distance_uv_mm(uv) > 0.6) & (uv @ g.edge_normal_uv < g.edge_offset_mm)
    res = pts[far] @ g.normal - g.d_mm
    sel = pts[far][np.abs(res) < 0.15]  # drop the outliers (displaced by >= 0.2 mm)
    centroid = sel.mean(0)
    _, _, vt = np.linalg.svd(sel - centroid, full_matrices=False)  # least-squares plane (oracle)
    normal = vt[2] * np.sign(vt[2] @ g.normal)
    n_pts = sel.shape[0]
    spread = np.sqrt(np.linalg.eigvalsh(np.cov((sel - centroid).T))[1])  # smaller in-plane extent
    # normal within 5 sigma of the LS slope error, offset within 5 sigma of the mean, rms = noise
    assert np.degrees(np.arccos(min(1.0, normal @ g.normal))) < np.degrees(5 * sigma / (np.sqrt(n_pts) * spread))
    assert abs(centroid @ g.normal - g.d_mm) < 5 * sigma / np.sqrt(n_pts)
    rms = np.std((sel - centroid) @ normal)
    # rms = sigma to 5 standard errors (1 / sqrt(2 N)); + 0.01 for the few outliers displaced by
    # little more than 0.2 mm whose noise brings them inside the 0.15 mm cut
    assert abs(rms / sigma - 1) < 5 / np.sqrt(2 * n_pts) + 0.01


def test_cloud_outlier_fraction_and_pitch(cloud_scene):
    sc = cloud_scene
    g, prm, cap = sc.geometry, sc.truth["params"]["cloud"], sc.truth["capture"]
    pts = sc.cloud_mm
    assert pts.shape == (cap["n_points"], 3) and pts.dtype == np.float64
    dz = pts[:, 2] - _true_depth(g, pts[:, :2])
    n_out = int(np.sum(np.abs(dz) > 0.1))  # 10 sigma; with dropout 1 no mixed edge depths remain
    assert cap["n_outliers"] == round(prm["outlier_fraction"] * pts.shape[0])
    # every outlier is found except box outliers that land within 0.1 mm of a surface:
    # <= 0.2 / (box depth) of the 30 % that are box outliers, i.e. < 2 % of them
    assert 0.98 * cap["n_outliers"] <= n_out <= cap["n_outliers"]
    # lateral grid with the drawn pitch (KD-tree nearest neighbours, oracle)
    pitch = prm["cloud_pitch_mm"]
    on_grid = np.all(np.abs(pts[:, :2] / pitch - np.round(pts[:, :2] / pitch)) < 1e-6, axis=1)
    assert np.sum(~on_grid) <= cap["n_outliers_box"]
    nn, _ = cKDTree(pts[on_grid, :2]).query(pts[on_grid, :2], k=2)
    assert abs(np.median(nn[:, 1]) - pitch) < 1e-9
    # the order is shuffled (not row-major)
    assert np.mean(np.diff(pts[on_grid, 0]) > 0) < 0.6


def test_cloud_edge_band_diffraction(small):
    """Grid points within the edge band of a depth step go missing at the drawn rate."""
    sc = small
    g, prm, cap = sc.geometry, sc.truth["params"]["cloud"], sc.truth["capture"]
    pitch = prm["cloud_pitch_mm"]
    xy = sc.cloud_mm[:, :2]
    on_grid = np.all(np.abs(xy / pitch - np.round(xy / pitch)) < 1e-6, axis=1)
    keys = np.round(xy[on_grid] / pitch).astype(np.int64)
    box = cap["outlier_box_mm"]  # the cloud's lateral box: x0, y0, z0, x1, y1, z1
    gx, gy = np.meshgrid(np.arange(np.floor(box[0] / pitch), np.ceil(box[3] / pitch) + 1),
                         np.arange(np.floor(box[1] / pitch), np.ceil(box[4] / pitch) + 1))
    grid = np.stack([gx.ravel(), gy.ravel()], 1).astype(np.int64)
    z_top = g.top_depth_mm(grid * pitch)
    uv = g.to_uv(np.concatenate([grid * pitch, z_top[:, None]], 1))
    band = g.edge_distance_uv_mm(uv) < prm["edge_band_mm"]
    present = np.isin(grid[:, 0] * 10**6 + grid[:, 1], keys[:, 0] * 10**6 + keys[:, 1])
    n_band = int(band.sum())
    kept = present[band].mean()
    p = 1 - prm["edge_dropout"]
    assert n_band == cap["n_band"]
    assert abs(kept - p) < 5 * np.sqrt(p * (1 - p) / n_band) + 0.01  # binomial; 0.01: outliers moved off grid
    assert present[~band].mean() > 0.97  # away from edges only the box outliers leave the grid


def test_ply_file_reads_back(small, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    files = write_plate_scene(small, tmp_path)
    cloud = trimesh.load(files["cloud"], process=False)
    assert np.array_equal(np.asarray(cloud.vertices), small.cloud_mm)
    head = files["cloud"].read_bytes()[:200].decode("ascii", "replace")
    assert "format binary_little_endian 1.0" in head and "property double z" in head
    assert json.loads(files["calib"].read_text())["image_size"] == [400, 300]


# -- truth ------------------------------------------------------------------------------------------

def test_truth_geometry_is_consistent(small):
    t = small.truth
    n, d = np.array(t["top_plane"]["normal"]), t["top_plane"]["d_mm"]
    assert n[2] < 0 and abs(np.linalg.norm(n) - 1) < 1e-12  # toward the sensor
    p, u = np.array(t["lines"][0]["point_mm"]), np.array(t["lines"][0]["direction"])
    assert abs(p @ n - d) < 1e-9 and abs(u @ n) < 1e-12
    assert abs(t["mm_per_px"] - 0.03) < 1e-9  # the override is the scale at the image centre
    for h, cd in zip(t["holes"], t["critical_dimensions"]):
        c = np.array(h["center_mm"])
        assert abs(c @ n - d) < 1e-9  # centre on the top plane
        # independent point-line distance (cross product) equals the truth CD
        assert abs(np.linalg.norm(np.cross(c - p, u)) - cd["distance_mm"]) < 1e-9
        assert cd["distance_mm"] - h["diameter_mm"] / 2 >= 1.0 - 1e-9  # margin to the boundary
        # the hole is on the plate side
        assert (c - p) @ np.array(t["lines"][0]["outward_normal"]) < 0
        bottom = np.array(h["bottom_center_mm"])
        assert abs(np.linalg.norm(bottom - c) - t["thickness_mm"]) < 1e-9
    assert t["holes"][0]["diameter_mm"] == 2.5
    assert t["params"]["texture"] == "fibre" and t["schema_version"] == 1


def test_holes_inside_image_with_border():
    sc = simulate_plate(21, image_size=(640, 480), mm_per_px=0.02, n_holes=3)
    g, (w, h) = sc.geometry, sc.calib["image_size"]
    ang = np.linspace(0, 2 * np.pi, 256, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    assert len(sc.truth["holes"]) == 3
    for i, (c, r) in enumerate(zip(g.hole_centres_uv_mm, g.hole_radii_mm)):
        rim = _cv_project(sc.calib, g.to_mm(c + r * ring))
        assert rim[:, 0].min() >= 0.05 * w - 0.5 - 0.5 and rim[:, 0].max() <= 0.95 * w  # 48-gon checked: +0.5 px
        assert rim[:, 1].min() >= 0.05 * h - 0.5 - 0.5 and rim[:, 1].max() <= 0.95 * h
        for j in range(i):
            gap = np.linalg.norm(c - g.hole_centres_uv_mm[j]) - r - g.hole_radii_mm[j]
            assert gap >= 1.0 - 1e-9


def test_bad_parameters_raise_input_error():
    from fusedge.errors import InputError

    with pytest.raises(InputError, match="unknown texture"):
        simulate_plate(0, texture="wood", image_size=(320, 240))
    with pytest.raises(InputError, match="unknown parameter"):
        simulate_plate(0, image_size=(320, 240), colour="red")
    with pytest.raises(InputError, match="cannot place"):
        simulate_plate(0, image_size=(320, 240), mm_per_px=0.015, diameters_mm=[8.0])
    with pytest.raises(InputError, match="outside"):
        simulate_plate(0, image_size=(320, 240), outlier_fraction=0.5)


# -- CLI ------------------------------------------------------------------------------------------

def test_cli_writes_four_files(cli, tmp_path):
    code, out, err = cli("sim", "plate", "--seed", 3, "--texture", "plain", "--out", tmp_path / "s",
                         "--image-size", 480, 360, "--json")
    assert code == 0, err
    r = json.loads(out)
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == ["calib.json", "cloud.ply", "image.png", "truth.json"]
    truth = json.loads((tmp_path / "s" / "truth.json").read_text())
    assert r["critical_dimensions"] == truth["critical_dimensions"]
    img = cv2.imread(str(tmp_path / "s" / "image.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (360, 480) and img.dtype == np.uint8
    code, out, err = cli("sim", "plate", "--seed", 3, "--out", tmp_path / "h", "--image-size", 480, 360)
    assert code == 0 and "hole 0: diameter" in out and "wrote" in out


def test_cli_bad_texture_exits_2(cli, tmp_path):
    code, out, err = cli("sim", "plate", "--texture", "wood", "--out", tmp_path / "x")
    assert code == 2
    assert err.strip().count("\n") == 0 and err.startswith("fusedge: error: --texture: unknown texture 'wood'")
    assert not (tmp_path / "x").exists()


# -- set-ups: background, back-light, side face -----------------------------------------------------

@pytest.fixture(scope="module")
def void_scene():
    """A plain plate over a void, side face visible (600 x 450)."""
    return simulate_plate(4, texture="plain", image_size=(600, 450), background="void", side_face="visible", **CLEAN)


def test_void_has_no_points_off_the_part(void_scene):
    sc, g = void_scene, void_scene.geometry
    P = sc.cloud_mm
    # Ray-cast the probe's own rays again: every point that is no outlier lies on the plate
    # (within the noise and the edge band's mixing); none on the table plane, none in a hole.
    uv = g.to_uv(np.column_stack([P[:, :2], g.top_depth_mm(P[:, :2])]))
    on_plate = uv @ g.edge_normal_uv <= g.edge_offset_mm + 1e-9
    for c, r in zip(g.hole_centres_uv_mm, g.hole_radii_mm):
        on_plate &= np.hypot(*(uv - c).T) >= r
    n_out = sc.truth["capture"]["n_outliers"]
    assert (~on_plate).sum() <= n_out  # only outliers (which land anywhere in the box)
    # The image sees the background level through the holes and beyond the boundary.
    lv = sc.truth["params"]["image"]["background_level"] * sc.truth["params"]["image"]["exposure_gl"]
    assert np.median(sc.radiance[sc.label == TABLE]) == pytest.approx(lv, rel=1e-9)
    assert sc.truth["params"]["image"]["background"] == "void"


def test_side_face_visible_and_hidden_strip():
    vis = simulate_plate(4, texture="plain", image_size=(600, 450), side_face="visible", **CLEAN)
    hid = simulate_plate(4, texture="plain", image_size=(600, 450), side_face="hidden", **CLEAN)
    for sc, want in ((vis, True), (hid, False)):
        strip_px = sc.truth["params"]["image"]["side_face_strip_mm"] / sc.truth["mm_per_px"]
        n_side = int((sc.label == SIDE).sum())
        if want:
            assert strip_px >= 2.0
            # The labelled face pixels: about the strip width times the boundary's length in px.
            p, d = sc.geometry.boundary_line()
            px = sc.camera.project(p + np.linspace(-60, 60, 20001)[:, None] * d)
            w, h = sc.camera.image_size
            inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
            length_px = np.sum(np.linalg.norm(np.diff(px, axis=0), axis=1)[inside[1:] & inside[:-1]])
            assert n_side == pytest.approx(strip_px * length_px, rel=0.1)
        else:
            assert strip_px < 0 and n_side == 0


def test_backlight_makes_holes_brighter_than_the_top():
    sc = simulate_plate(4, texture="plain", image_size=(600, 450), backlight=True, **CLEAN)
    img = sc.image.astype(float)
    assert np.median(img[sc.label == TABLE]) > np.median(img[sc.label == TOP]) + 20
    lvl = sc.truth["params"]["image"]["background_level"]
    assert 1.1 <= lvl <= 1.25 and sc.truth["params"]["image"]["backlight"] is True
    # Table behind: the cloud still holds table points (the table returns light).
    g = sc.geometry
    below = sc.cloud_mm[:, 2] > g.top_depth_mm(sc.cloud_mm[:, :2]) + 0.5 * g.thickness_mm
    assert below.sum() > 1000


def test_default_scene_unchanged_by_new_options():
    a = simulate_plate(6, texture="fibre", image_size=(320, 240))
    b = simulate_plate(6, texture="fibre", image_size=(320, 240), background="table", backlight=False,
                       side_face="auto")
    assert np.array_equal(a.image, b.image) and np.array_equal(a.cloud_mm, b.cloud_mm)


def test_cli_setup_options(cli, tmp_path):
    code, out, err = cli("sim", "plate", "--seed", 3, "--out", tmp_path / "v", "--image-size", 480, 360,
                         "--background", "void", "--backlight", "--side-face", "visible")
    assert code == 0, err
    assert "background void (back-lit), side face seen as a" in out
    truth = json.loads((tmp_path / "v" / "truth.json").read_text())
    assert truth["params"]["image"]["background"] == "void" and truth["params"]["image"]["side_face"] == "visible"
    code, out, err = cli("sim", "plate", "--out", tmp_path / "x", "--background", "floor")
    assert code == 2 and err.startswith("fusedge: error: --background: unknown background 'floor'")
    assert not (tmp_path / "x").exists()
    code, out, err = cli("sim", "plate", "--out", tmp_path / "y", "--side-face", "maybe")
    assert code == 2 and "--side-face" in err and not (tmp_path / "y").exists()
