"""`fusedge calibrate extrinsics`: drilled plates seen by one simulated rig (`fusedge sim calibration
extrinsics`), the pose against the rig's truth and `measure` with the estimated calib.json; bad captures."""

import json

import cv2
import numpy as np
import pytest


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from fusedge.sim.calibration import sim_extrinsics_files

    d = tmp_path_factory.mktemp("rig")
    sim_extrinsics_files(d, seed=1, n_views=4, n_parts=1, image_size=(800, 600))
    return d


def test_features_against_truth(rig):
    """Hole centres: image ellipse centres within 0.2 px of the true projections (measured <= 0.02),
    cloud rim centres within 15 um of the truth (measured <= 6 um; a 30-80 um probe pitch with drop-outs
    and mixed depths over a 0.1-0.4 mm band at the rims), and no common shift of a view's holes above
    5 um (measured <= 1 um): the points below the top of a tilted plate (rim band, walls) are placed on
    the plane along the probe's rays, not along the plane's normal (tens of um sideways otherwise)."""
    from fusedge.calibrate.extrinsics import find_cloud_holes, find_image_holes
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    for v in sorted(rig.glob("view_*")):
        truth = json.loads((v / "truth.json").read_text())
        c_true = np.array([h["center_mm"] for h in truth["holes"]])
        p_true = np.array([h["center_px"] for h in truth["holes"]])
        ch = find_cloud_holes(read_cloud(v / "cloud.ply").points_mm)
        assert len(p_true) == len(ch.centres_mm), v.name
        d = np.array([c - c_true[np.argmin(np.linalg.norm(c_true - c, axis=1))] for c in ch.centres_mm])
        assert np.linalg.norm(d, axis=1).max() < 0.015, v.name
        assert np.linalg.norm(d.mean(0)) < 0.005, v.name
        if v.name == "view_00":
            ih = find_image_holes(read_image(v / "image.png"))
            assert len(ih.centres_px) == len(p_true)
            assert max(np.min(np.linalg.norm(p_true - c, axis=1)) for c in ih.centres_px) < 0.2


@pytest.fixture(scope="module")
def rig_calib(rig, tmp_path_factory):
    """`fusedge calibrate extrinsics` on the rig's four views (z away: the simulator's sensor frame)."""
    from fusedge.cli.app import run

    d = tmp_path_factory.mktemp("calib")
    out = d / "calib.json"
    code = run(["calibrate", "extrinsics", *map(str, sorted(rig.glob("view_*"))), "--camera", str(rig / "cam.json"),
                "--out", str(out), "--bootstrap", "20", "--json"])
    return code, out


def test_pose_and_measure(rig, rig_calib, tmp_path, cli):
    """Four views: the pose reprojects the true hole centres within 1 px where the data were
    (measured ~0.6 px = 8 um at 12.7 um/px), rotation within 0.3 deg (measured 0.1: the cloud's rim
    centres limit it, see the benchmark); the bootstrap std covers the error (3 sigma); `measure`
    on a part of the same rig: the same features, diameters within 5 um of those with the true
    calibration (measured 1-2 um)."""
    code, out = rig_calib
    assert code == 0
    est, true = json.loads(out.read_text()), json.loads((rig / "truth.json").read_text())["calibration"]
    R, Rt = np.array(est["R"]), np.array(true["R"])
    ang = np.degrees(np.linalg.norm(cv2.Rodrigues(R @ Rt.T)[0]))
    assert ang < 0.3
    rv = cv2.Rodrigues(R @ Rt.T)[0].ravel()
    s = est["std"]
    assert np.all(np.abs(np.degrees(rv)) <= 3 * np.array([s["rx_deg"], s["ry_deg"], s["rz_deg"]]) + 1e-4)
    from fusedge.io.calibration import read_calibration

    cam_e, cam_t = read_calibration(out), read_calibration(rig / "view_00" / "calib.json")
    X = np.array([h["center_mm"] for v in sorted(rig.glob("view_*"))
                  for h in json.loads((v / "truth.json").read_text())["holes"]])
    assert np.abs(cam_e.project(X) - cam_t.project(X)).max() < 1.0
    assert len(list((out.parent / "calib_views").glob("view_*.png"))) == 4
    part = rig / "part_00"
    res = {}
    for which, cal in (("true", part / "calib.json"), ("est", out)):
        code, _, err = cli("measure", "--image", part / "image.png", "--cloud", part / "cloud.ply", "--calib", cal,
                           "--out", tmp_path / which)
        assert code in (0, 1), err
        res[which] = json.loads((tmp_path / which / "result.json").read_text())
    d_t = sorted(h["diameter_mm"] for h in res["true"]["holes"])
    d_e = sorted(h["diameter_mm"] for h in res["est"]["holes"])
    assert len(d_t) == len(d_e) and np.abs(np.subtract(d_e, d_t)).max() < 0.005


def test_bad_captures(rig, tmp_path, cli):
    out = tmp_path / "calib.json"
    code, _, err = cli("calibrate", "extrinsics", rig / "view_00", "--camera", rig / "cam.json", "--out", out)
    assert code == 2 and ">= 2 views" in err
    blank = tmp_path / "blank"
    blank.mkdir()
    img = cv2.imread(str(rig / "view_00" / "image.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(blank / "image.png"), np.full_like(img, 160))
    (blank / "cloud.ply").write_bytes((rig / "view_00" / "cloud.ply").read_bytes())
    code, _, err = cli("calibrate", "extrinsics", rig / "view_00", blank, "--camera", rig / "cam.json", "--out", out)
    assert code == 3 and "blank" in err and "no hole" in err
    code, _, err = cli("calibrate", "extrinsics", rig / "view_00", tmp_path / "missing", "--camera", rig / "cam.json",
                       "--out", out)
    assert code == 2 and "missing" in err
    code, _, err = cli("calibrate", "extrinsics", rig / "view_00", rig / "view_01", "--camera", rig / "cam.json",
                       "--out", out, "--cloud-z", "down")
    assert code == 2 and "--cloud-z" in err and "auto, away, up" in err
    assert not out.exists() and not (tmp_path / "calib_views").exists()


def test_hole_pairing_against_exhaustive_search():
    """The candidate pairings of `match_view` give the pairing that an exhaustive search over all
    injective assignments gives (the same cost), and it is the true one: synthetic layouts (5-6 cloud
    holes, 5-6 image holes: a spurious one or a cloud hole unseen), a tilted plate, 0.05 px noise."""
    import itertools

    from fusedge.calibrate.extrinsics import CloudHoles, ImageHoles, _pairing_cost, match_view
    from fusedge.geometry.camera import Camera
    from fusedge.types import Plane

    cam = Camera.create([[2500.0, 0, 600], [0, 2500.0, 450], [0, 0, 1]], [0.02, 0, 0, 0, 0], image_size=(1200, 900))
    for seed in range(4):
        rng = np.random.default_rng(seed)
        k = 5 + seed % 2
        C = np.column_stack([rng.uniform(-18, 18, (k, 2)), np.zeros(k)])
        r_mm = rng.uniform(1.0, 2.5, k)
        R = cv2.Rodrigues(np.radians([1.5, -1.0, rng.uniform(-180, 180)]))[0]
        t = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 200.0])
        uv = cam.project(C @ R.T + t) + rng.normal(0, 0.05, (k, 2))
        axes = np.column_stack([r_mm, r_mm]) * 2500.0 / 200.0
        order = rng.permutation(k)
        uv, axes = uv[order], axes[order]
        if seed % 2:  # one cloud hole unseen in the image
            uv, axes, order = uv[1:], axes[1:], order[1:]
        else:  # a spurious dark blob in the image
            uv, axes = np.vstack([uv, [[100.0, 80.0]]]), np.vstack([axes, [[20.0, 20.0]]])
        m = len(uv)
        cloud = CloudHoles(Plane(np.array([0, 0, 1.0]), 0.0), C, r_mm, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        img = ImageHoles(uv, axes, np.zeros(m), np.zeros(m), np.full(m, 100))
        got = match_view(cloud, img, cam)
        xy = cam.undistort_normalized(cam.pixels_to_normalized(uv))
        radii_n = axes[:, 0] / 2500.0
        n = min(k, m)
        best = min(_pairing_cost(C[:, :2], xy, r_mm, radii_n, list(ci), list(p))[0]
                   for ci in itertools.combinations(range(k), n) for p in itertools.permutations(range(m), n))
        ci = [int(np.nonzero(np.all(C == c, axis=1))[0][0]) for c in got.centres_mm]
        pi = [int(np.nonzero(np.all(uv == u, axis=1))[0][0]) for u in got.uv_px]
        assert _pairing_cost(C[:, :2], xy, r_mm, radii_n, ci, pi)[0] == pytest.approx(best, abs=1e-12)
        truth = {int(o): j for j, o in enumerate(order)}  # cloud hole -> image index
        assert all(truth.get(c) == p for c, p in zip(ci, pi)) and len(ci) == min(k, len(order))


def _synthetic_views(tilts_deg, depths_mm, seed=0):
    """Matched hole centres of planar plates (3 x 3 holes, 30 mm) under a camera 200 mm above, tilted and
    raised as given, with their exact projections."""
    from fusedge.calibrate.extrinsics import ViewPairs
    from fusedge.geometry.camera import Camera
    from fusedge.types import Plane

    rng = np.random.default_rng(seed)
    cam = Camera.create([[9000.0, 0, 600], [0, 9000.0, 450], [0, 0, 1]], (), cv2.Rodrigues(np.radians([4.0, -3.0, 20.0]))[0],
                        [1.0, -2.0, 200.0], (1200, 900))
    g = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], float) * 15.0
    views = []
    for k, (tilt, dz) in enumerate(zip(tilts_deg, depths_mm)):
        az = rng.uniform(0, 2 * np.pi)
        Rp = cv2.Rodrigues(np.radians(tilt) * np.array([np.cos(az), np.sin(az), 0.0]))[0]
        X = np.column_stack([g, np.zeros(len(g))]) @ Rp.T + [rng.uniform(-2, 2), rng.uniform(-2, 2), dz]
        views.append(ViewPairs(f"v{k}", X, np.full(len(X), 1.0), cam.project(X), Plane(Rp[:, 2], float(Rp[:, 2] @ X[0])),
                               len(X), len(X)))
    return cam, views


def test_parallel_views_are_refused_with_what_to_capture():
    from fusedge.calibrate.extrinsics import calibrate_extrinsics
    from fusedge.errors import EstimationError

    cam, views = _synthetic_views([0.0] * 4, [0.0] * 4)
    intr = type(cam).create(cam.K, cam.dist, image_size=cam.image_size)
    with pytest.raises(EstimationError, match=r"parallel.*raise or lower the plate by >= 5 mm between views"):
        calibrate_extrinsics(views, intr, n_bootstrap=5)


def test_predicted_rotation_std_against_monte_carlo():
    """The Gauss-Newton rotation std of `view_geometry` against the spread of `solve_pose` over noise
    draws (0.1 px on every centre): nearly flat views constrain the rotation far less than views with two
    plates tilted 12 deg (measured 0.58x), and the prediction follows the solver (within 30 %, 60 draws), as
    does the predicted scale std (the camera's distance to the data's centre, relative)."""
    from fusedge.calibrate.extrinsics import _rvec, solve_pose, view_geometry

    out = {}
    for name, tilts in (("flat", [0.5, 1.0, 1.5, 0.8]), ("tilted", [0.5, 12.0, 1.0, 12.0])):
        cam, views = _synthetic_views(tilts, [0.0, 0.5, 0.0, -0.5])
        intr = type(cam).create(cam.K, cam.dist, image_size=cam.image_size)
        rng = np.random.default_rng(1)
        errs, dist = [], []
        Xm = np.vstack([v.centres_mm for v in views]).mean(0)  # sensor frame
        for _ in range(60):
            noisy = [v.__class__(v.name, v.centres_mm, v.radii_mm, v.uv_px + rng.normal(0, 0.1, v.uv_px.shape), v.plane,
                                 v.n_cloud, v.n_image) for v in views]
            n_pts = sum(len(v.uv_px) for v in views)
            R, t, _, _ = solve_pose(noisy, intr, init=(cam.R, cam.t), bias=np.zeros((n_pts, 2)))
            errs.append(np.degrees(_rvec(R @ cam.R.T)))
            dist.append((R @ Xm + t)[2])  # the camera's distance to the data's centre
        mc = float(np.max(np.std(errs, axis=0)))
        g = view_geometry(views, cam, np.full((n_pts, 2), 0.1))
        out[name] = g
        assert g["predicted_rotation_std_deg"] == pytest.approx(mc, rel=0.3)
        # the scale of lengths at the data (the distance's relative std) follows the solver too
        assert g["predicted_scale_std_ppm"] == pytest.approx(1e6 * np.std(dist) / np.mean(dist), rel=0.3)
    assert out["tilted"]["tilt_spread_deg"] > 10 and out["flat"]["tilt_spread_deg"] < 3
    assert out["tilted"]["predicted_rotation_std_deg"] < 0.7 * out["flat"]["predicted_rotation_std_deg"]


@pytest.fixture(scope="module")
def stepped_rig(tmp_path_factory):
    from fusedge.sim.calibration import sim_extrinsics_files

    d = tmp_path_factory.mktemp("stepped")
    sim_extrinsics_files(d, seed=3, n_views=4, n_parts=0, image_size=(800, 600), relief="step")
    return d


def test_stepped_plate_holes_on_both_levels(stepped_rig):
    """A stepped calibration plate (`--relief step`): every hole found in the cloud on its own level (the
    top-most first: the simulator's upper level 1 is the cloud's level 0) within 25 um of the truth
    (measured <= 18 um at this rig's 41-64 um probe pitch and 1.1-1.5 mm holes; the flat plates of the same
    rig: up to 54 um), in the image within 0.2 px of its true projection, and paired with the right image
    hole on both levels."""
    from fusedge.calibrate.extrinsics import find_cloud_holes, find_image_holes, match_view
    from fusedge.jobs.calibrate import _camera_intrinsics
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    intr = _camera_intrinsics(stepped_rig / "cam.json")
    for v in sorted(stepped_rig.glob("view_*")):
        truth = json.loads((v / "truth.json").read_text())
        c_true = np.array([h["center_mm"] for h in truth["holes"]])
        p_true = np.array([h["center_px"] for h in truth["holes"]])
        up_true = np.array([h["level"] for h in truth["holes"]])
        assert truth["relief"]["kind"] == "step" and 0 < up_true.sum() < len(up_true)
        ch = find_cloud_holes(read_cloud(v / "cloud.ply").points_mm)
        assert len(ch.centres_mm) == len(c_true), v.name
        j = [int(np.argmin(np.linalg.norm(c_true - c, axis=1))) for c in ch.centres_mm]
        assert sorted(j) == list(range(len(c_true)))
        assert np.linalg.norm(ch.centres_mm - c_true[j], axis=1).max() < 0.025, v.name
        assert np.array_equal(ch.level, 1 - up_true[j]), v.name
        p = match_view(ch, find_image_holes(read_image(v / "image.png")), intr, v.name)
        assert len(p.centres_mm) == len(c_true)
        jj = [int(np.argmin(np.linalg.norm(c_true - c, axis=1))) for c in p.centres_mm]
        assert np.linalg.norm(p.uv_px - p_true[jj], axis=1).max() < 0.2, v.name


def test_stepped_plate_levels_constrain_the_rotation(stepped_rig):
    """Four stepped views (4 + 4 holes each): the second level's holes (4-7 mm below the first) help tell
    the camera's rotation from a shift across its axis; the Gauss-Newton rotation std with both levels is
    below 0.8x the top-level-only one (measured 0.69x: 0.0107 vs 0.0155 deg) and the rotation error
    within 3x the larger of the bootstrap and predicted std with both (measured 0.040 deg, std 0.016;
    the top level alone: 0.052 deg)."""
    from fusedge.calibrate.extrinsics import calibrate_extrinsics, find_cloud_holes, find_image_holes, match_view
    from fusedge.jobs.calibrate import _camera_intrinsics
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    intr = _camera_intrinsics(stepped_rig / "cam.json")
    Rt = np.array(json.loads((stepped_rig / "truth.json").read_text())["calibration"]["R"])
    pairs = [match_view(find_cloud_holes(read_cloud(v / "cloud.ply").points_mm), find_image_holes(read_image(v / "image.png")),
                        intr, v.name) for v in sorted(stepped_rig.glob("view_*"))]
    out = {}
    for name, ps in (("top", [p.levels((0,)) for p in pairs]), ("both", pairs)):
        cal = calibrate_extrinsics(ps, intr, n_bootstrap=30)
        g = cal.geometry
        err = float(np.degrees(np.linalg.norm(cv2.Rodrigues(cal.camera.R @ Rt.T)[0])))
        out[name] = (err, g["predicted_rotation_std_deg"], max(g["predicted_rotation_std_deg"], g["bootstrap_rotation_std_deg"]))
    assert out["both"][1] < 0.8 * out["top"][1]
    assert out["both"][0] < 3 * out["both"][2]


def test_pose_cov_no_smaller_than_the_gauss_newton_prediction():
    """`pose_cov` (what `measure` propagates) is the bootstrap's, scaled up as a whole until neither its
    rotation std nor its scale std at the data falls below the Gauss-Newton prediction; a larger bootstrap
    is kept as it is."""
    from fusedge.calibrate.extrinsics import _no_smaller_than, scale_std_ppm

    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    boot = 1e-8 * (A @ A.T + 6 * np.eye(6))
    X = np.array([1.0, -2.0, 200.0])
    for gn_scale, want in ((0.25, 1.0), (16.0, None)):
        gn = gn_scale * boot[::-1, ::-1].copy()  # another shape
        cov, k = _no_smaller_than(boot, gn, X)
        if want == 1.0:
            assert k == 1.0 and np.array_equal(cov, boot)
            continue
        rot = lambda c: np.sqrt(np.max(np.diag(c)[:3]))  # noqa: E731
        assert rot(cov) >= rot(gn) * (1 - 1e-9) and scale_std_ppm(cov, X) >= scale_std_ppm(gn, X) * (1 - 1e-9)
        # the binding one of the two equals its prediction
        assert min(rot(cov) / rot(gn), scale_std_ppm(cov, X) / scale_std_ppm(gn, X)) == pytest.approx(1.0)
        assert np.allclose(cov / k ** 2, boot)
    assert _no_smaller_than(boot, None, X) == (boot, 1.0)


def test_z_up_clouds_give_the_same_pose(rig, rig_calib, tmp_path, cli):
    """The rig's clouds written as a profiler would: z up, towards the camera (the sensor frame turned
    180 deg about x), 50 mm higher, in metres; calibrated with the default `--cloud-z auto` and
    `--cloud-scale 1000`: told from the pose (read as given they find no hole or do not pair with the images), the holes
    found in the turned frame, the pose given in the clouds' own frame.  The z-away pose carried into
    that frame (R F, t - R F s): rotation to 1e-9, t to 1e-6 mm (measured 0 and 2e-9: the turn is exact,
    the metres' rounding ~1e-13 mm); against the truth as the z-away test (rotation within 0.3 deg, the
    true hole centres reprojected within 1 px)."""
    from fusedge.io.calibration import read_calibration
    from fusedge.io.clouds import read_cloud
    from fusedge.io.ply import write_cloud_ply

    F, s = np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 50.0])
    views = []
    for v in sorted(rig.glob("view_*")):
        w = tmp_path / "up" / v.name
        w.mkdir(parents=True)
        (w / "image.png").write_bytes((v / "image.png").read_bytes())
        write_cloud_ply(w / "cloud.ply", (read_cloud(v / "cloud.ply").points_mm @ F + s) / 1000.0)
        views.append(w)
    out = tmp_path / "up.json"
    code, _, err = cli("calibrate", "extrinsics", *views, "--camera", rig / "cam.json", "--out", out,
                       "--bootstrap", 20, "--json", "--cloud-scale", 1000)
    assert code == 0, err
    up, away = json.loads(out.read_text()), json.loads(rig_calib[1].read_text())
    assert up["cloud_z_axis"] == "up" and away["cloud_z_axis"] == "away"
    assert any("towards the camera" in w for w in up["warnings"])
    Ra = np.array(away["R"])
    np.testing.assert_allclose(np.array(up["R"]), Ra @ F, rtol=0, atol=1e-9)
    np.testing.assert_allclose(up["t"], np.array(away["t"]) - Ra @ F @ s, rtol=0, atol=1e-6)
    assert up["rms_px"] == pytest.approx(away["rms_px"], abs=1e-6)
    true = json.loads((rig / "truth.json").read_text())["calibration"]
    ang = np.degrees(np.linalg.norm(cv2.Rodrigues(np.array(up["R"]) @ (np.array(true["R"]) @ F).T)[0]))
    assert ang < 0.3
    X = np.array([h["center_mm"] for v in sorted(rig.glob("view_*"))
                  for h in json.loads((v / "truth.json").read_text())["holes"]])
    cam_up, cam_t = read_calibration(out), read_calibration(rig / "view_00" / "calib.json")
    assert np.abs(cam_up.project(X @ F + s) - cam_t.project(X)).max() < 1.0
