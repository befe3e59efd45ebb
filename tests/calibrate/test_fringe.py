"""`fusedge calibrate fringe`: a board under one simulated camera-projector head (`fusedge sim calibration
fringe`, small images), the calibration against the head's truth, `reconstruct fringe` on a plate of the same
head with the estimated FRINGE.json, and bad captures."""

import json
import shutil

import numpy as np
import pytest

SIZE = ("--image-size", 320, 240, "--mm-per-px", 0.1)


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    from fusedge.sim.calibration import sim_fringe_calibration_files

    d = tmp_path_factory.mktemp("fringe_head")
    sim_fringe_calibration_files(d, seed=3, n_views=6, n_parts=1, image_size=(320, 240), mm_per_px=0.1, ramp_levels=5)
    return d


@pytest.fixture(scope="module")
def estimated(head, tmp_path_factory):
    """Calibrated from views 0-4 (view 5 is held out), gamma from the fringes themselves."""
    from fusedge.cli.app import run

    out = tmp_path_factory.mktemp("fringe_cal") / "FRINGE.json"
    views = [str(head / f"view_{i:02d}") for i in range(5)]
    code = run(["calibrate", "fringe", *views, "--board", str(head / "board.toml"), "--out", str(out),
                "--gamma", "auto", "--bootstrap", "20"])
    assert code == 0
    return out


def _capture_without_ramp(head, tmp_path):
    d = tmp_path / "noramp"
    for i in range(5):
        src = head / f"view_{i:02d}"
        shutil.copytree(src, d / src.name, ignore=shutil.ignore_patterns("ramp_*"))
        cap = json.loads((src / "capture.json").read_text())
        cap.pop("ramp")
        (d / src.name / "capture.json").write_text(json.dumps(cap))
    return d


def test_gamma_from_fringes_and_ramp(head, tmp_path):
    """gamma from the ramp and from the coarse fringe frames alone: within 0.005 of the projector's
    (measured 0.0006 and 0.001 on 640 x 480 views)."""
    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import calibrate_fringe_files

    true_g = json.loads((head / "truth.json").read_text())["rig"]["gamma"]
    board = read_board(head / "board.toml")
    ramp = calibrate_fringe_files([head / f"view_{i:02d}" for i in range(5)], board, n_bootstrap=0)
    assert ramp["calibration"]["gamma"]["source"] == "ramp"
    assert abs(ramp["pattern"]["gamma"] - true_g) < 0.005
    d = _capture_without_ramp(head, tmp_path)
    fr = calibrate_fringe_files(sorted(d.glob("view_*")), board, n_bootstrap=0)
    assert fr["calibration"]["gamma"]["source"] == "fringes"
    assert abs(fr["pattern"]["gamma"] - true_g) < 0.005


def test_head_against_truth(head, estimated):
    """Five views, 320 x 240 px: focal lengths within 0.5 % (measured -0.03 % camera, -0.15 % projector)
    and within 3 bootstrap sigma plus 0.1 %, the projector centre within 0.5 mm (measured 0.2 mm),
    the triangulation angle within 0.1 deg; the file is what `reconstruct fringe` reads.  The camera's
    focal error lies within 3 reported sigma with no allowance (the reported std is the larger of the
    bootstrap's and the camera-only calibration's, which the bootstrap over a few views falls below)."""
    from fusedge.reconstruct.fringe.calib import read_fringe_calibration

    est = read_fringe_calibration(estimated)
    t = json.loads((head / "truth.json").read_text())["calibration"]
    cal = json.loads(estimated.read_text())["calibration"]
    s = cal["std"]
    for K, Kt, sd in ((est.camera.K, t["camera"]["K"], s["camera_f_px"]),
                      (est.projector.K, t["projector"]["K"], s["projector_f_px"])):
        err = K[0, 0] - Kt[0][0]
        assert abs(err) < 5e-3 * Kt[0][0] and abs(err) < 3 * sd + 1e-3 * Kt[0][0]
    assert abs(est.camera.K[0, 0] - t["camera"]["K"][0][0]) < 3 * s["camera_f_px"]
    assert s["camera_f_px"] == max(s["camera_f_px_bootstrap"], s["camera_f_px_camera_only"])
    assert s["depth_at_working_distance_um"] == pytest.approx(1e3 * s["working_distance_mm"] * s["camera_f_px"]
                                                              / est.camera.K[0, 0], rel=1e-9)
    Rt, tt = np.array(t["projector"]["R"]), np.array(t["projector"]["t"])
    assert np.linalg.norm(est.projector.center_mm - (-Rt.T @ tt)) < 0.5
    ang_t = np.degrees(np.arccos(Rt[2, 2]))
    assert abs(cal["triangulation_deg"] - ang_t) < 0.1
    assert est.axis == "x" and len(est.frames) == 12 and est.frames[0].file == "x_p0016_s0.png"
    assert (estimated.parent / "FRINGE_views" / "projector_coverage.png").is_file()


def test_held_out_corner_distances(head, estimated):
    """The held-out view's 88 corners triangulated as `reconstruct fringe` does: the distance errors with
    the estimated head within 1.3x (+1 um) of those with the true head (measured 5.8 vs 5.8 um rms:
    the corner localisation at 0.1 mm/px sets that floor) and below 10 um rms."""
    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import fringe_corner_check

    board = read_board(head / "board.toml")
    truth = json.loads((head / "truth.json").read_text())["calibration"]
    rms = {}
    for name, c in (("est", json.loads(estimated.read_text())), ("true", truth)):
        r = fringe_corner_check([head / "view_05"], board, c)[0]
        assert r["corners"] == 88
        rms[name] = 1e3 * np.sqrt(np.mean(r["distance_err_mm"] ** 2))
    assert rms["est"] < 1.3 * rms["true"] + 1.0 and rms["est"] < 10.0


def test_reconstruct_plate_with_estimate(head, estimated, tmp_path, cli):
    """`reconstruct fringe` on a plate of the same head: the top's depth error about its mean within 3.5x
    of the true head's (measured 2.7x with these five 320 x 240 views; 1.2-1.4x with eight 640 x 480
    views), and its mean offset explained by the focal length: Z scales with f, the offset is within
    20 um of Z (f_est / f_true - 1) (measured -56 um offset)."""
    import cv2
    import tifffile

    from fusedge.sim.plate import TOP

    part = head / "part_00"
    depth_t = tifffile.imread(part / "truth_depth.tiff").astype(float)
    lab = cv2.imread(str(part / "truth_label.png"), cv2.IMREAD_UNCHANGED).astype(int) - 1
    f_true = json.loads((head / "truth.json").read_text())["calibration"]["camera"]["K"][0][0]
    f_est = json.loads(estimated.read_text())["camera"]["K"][0][0]
    res = {}
    for name, cal in (("true", part / "FRINGE.json"), ("est", estimated)):
        code, _, err = cli("reconstruct", "fringe", part, "--calib", cal, "--out", tmp_path / name)
        assert code == 0, err
        d = tifffile.imread(tmp_path / name / "depth.tiff").astype(float)
        e = (d - depth_t)[np.isfinite(d) & (lab == TOP)]
        res[name] = (np.std(e), np.mean(e))
    assert res["est"][0] < 3.5 * res["true"][0]
    z = np.median(depth_t[lab == TOP])
    assert abs(res["est"][1] - z * (f_est / f_true - 1)) < 0.02


def _head_and_estimate(root, seed):
    """A further simulated head (same size as ``head``) calibrated from its five views."""
    from fusedge.cli.app import run
    from fusedge.sim.calibration import sim_fringe_calibration_files

    d = root / f"head{seed}"
    sim_fringe_calibration_files(d, seed=seed, n_views=5, n_parts=1, image_size=(320, 240), mm_per_px=0.1,
                                 ramp_levels=5)
    out = d / "FRINGE.json"
    assert run(["calibrate", "fringe", *[str(d / f"view_{i:02d}") for i in range(5)], "--board",
                str(d / "board.toml"), "--out", str(out), "--bootstrap", "20"]) == 0
    return d, out


def test_depth_std_in_reconstruction(head, estimated, tmp_path, cli):
    """`reconstruct fringe` states the depth uncertainty the calibration leaves (FRINGE.json's focal
    std x Z, one scale common to every point) in result.json and its summary.  On three heads (seeds 3,
    4, 5; five 320 x 240 views) the plate top's true depth offset (median of the estimated head's depth
    minus the simulator's) lies within 3 of the reported sigma at the median depth (measured 0.06, 0.25,
    0.11 sigma; sigma 480-625 um at 205 mm with so few, small views), and sigma is the file's std / f x
    the median depth.  A FRINGE.json without a calibration block (the simulator's true head) states
    none, with the reason."""
    import cv2
    import tifffile

    from fusedge.sim.plate import TOP

    heads = [(head, estimated)] + [_head_and_estimate(tmp_path, s) for s in (4, 5)]
    for d, cal in heads:
        part = d / "part_00"
        code, out, err = cli("reconstruct", "fringe", part, "--calib", cal, "--out", tmp_path / f"r_{d.name}")
        assert code == 0, err
        r = json.loads((tmp_path / f"r_{d.name}" / "result.json").read_text())
        dc = r["depth_calibration"]
        assert dc["stated"] is True
        f = json.loads(cal.read_text())
        rel = f["calibration"]["std"]["camera_f_px"] / f["camera"]["K"][0][0]
        assert dc["scale_rel_std"] == pytest.approx(rel, rel=1e-12) and 0 < rel < 0.005
        depth = tifffile.imread(tmp_path / f"r_{d.name}" / "depth.tiff").astype(float)
        truth = tifffile.imread(part / "truth_depth.tiff").astype(float)
        lab = cv2.imread(str(part / "truth_label.png"), cv2.IMREAD_UNCHANGED).astype(int) - 1
        assert dc["depth_median_mm"] == pytest.approx(np.median(depth[np.isfinite(depth)]), abs=1e-3)
        assert dc["std_at_median_depth_um"] == pytest.approx(1e3 * rel * dc["depth_median_mm"], rel=1e-9)
        assert dc["std_at_min_depth_um"] <= dc["std_at_median_depth_um"] <= dc["std_at_max_depth_um"]
        top = np.isfinite(depth) & (lab == TOP)
        offset_um = 1e3 * np.median((depth - truth)[top])
        assert abs(offset_um) < 3 * dc["std_at_median_depth_um"], (d.name, offset_um, dc)
        assert f"{dc['std_at_median_depth_um']:.1f} um at the median depth" in out
    code, out, err = cli("reconstruct", "fringe", head / "part_00", "--calib", head / "part_00" / "FRINGE.json",
                         "--out", tmp_path / "r_true", "--json")
    assert code == 0, err
    dc = json.loads(out)["depth_calibration"]
    assert dc["stated"] is False and "no calibration block" in dc["reason"]


def test_thickness_against_truth_planes(head, estimated):
    """Top and table planes fitted to the reconstruction with the estimated head: their distance within
    3 um of the true thickness (measured 1.0 um)."""
    import cv2

    from fusedge.reconstruct.fringe.calib import read_fringe_calibration
    from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe
    from fusedge.sim.plate import LABELS, TOP

    part = head / "part_00"
    cal = read_fringe_calibration(estimated)
    st, sat = load_stacks(part, cal.frames)
    rec = reconstruct_fringe(st, cal, saturation_level=sat)
    lab = cv2.imread(str(part / "truth_label.png"), cv2.IMREAD_UNCHANGED).astype(int) - 1
    P = rec.points_mm
    top, tab = rec.mask & (lab == TOP), rec.mask & (lab == LABELS.index("table"))
    c = P[top].mean(0)
    n = np.linalg.svd(P[top] - c, full_matrices=False)[2][2]
    thick = abs(np.median((P[tab] - c) @ n))
    assert abs(thick - json.loads((part / "truth.json").read_text())["thickness_mm"]) < 0.003


def test_bad_captures(head, tmp_path, cli):
    out = tmp_path / "FRINGE.json"
    views = [head / f"view_{i:02d}" for i in range(5)]
    args = ("--board", head / "board.toml", "--out", out)
    code, _, err = cli("calibrate", "fringe", *views[:2], *args)
    assert code == 2 and ">= 3 board poses" in err
    # a view without the board in its white image
    import cv2

    blank = tmp_path / "blank"
    shutil.copytree(views[1], blank)
    img = cv2.imread(str(blank / "board.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(blank / "board.png"), np.full_like(img, 120))
    code, _, err = cli("calibrate", "fringe", views[0], blank, *views[2:], *args)
    assert code == 3 and "blank" in err and len(err.strip().splitlines()) == 1
    # a view whose fringe frames are another pose's
    mixed = tmp_path / "mixed"
    shutil.copytree(views[1], mixed)
    for f in views[2].glob("[xy]_p*.png"):
        shutil.copy(f, mixed / f.name)
    code, _, err = cli("calibrate", "fringe", views[0], mixed, *views[2:], *args)
    assert code == 3 and "mixed" in err and "do not belong" in err
    # a view where the projector showed no fringes (every frame flat)
    dark = tmp_path / "dark"
    shutil.copytree(views[1], dark)
    for f in dark.glob("[xy]_p*.png"):
        cv2.imwrite(str(f), np.full_like(img, 40))
    code, _, err = cli("calibrate", "fringe", views[0], dark, *views[2:], *args, "--gamma", "2")
    assert code == 3 and "dark" in err and "decoded fringes" in err
    # a missing frame
    gone = tmp_path / "gone"
    shutil.copytree(views[1], gone)
    (gone / "y_p0128_s2.png").unlink()
    code, _, err = cli("calibrate", "fringe", views[0], gone, *views[2:], *args)
    assert code == 2 and "y_p0128_s2.png" in err
    assert not out.exists() and not (tmp_path / "FRINGE_views").exists()


def test_parallel_boards_refused(tmp_path, cli):
    from fusedge.sim.calibration import sim_fringe_calibration_files

    sim_fringe_calibration_files(tmp_path / "par", seed=1, n_views=3, image_size=(320, 240), mm_per_px=0.1,
                                 parallel=True)
    out = tmp_path / "FRINGE.json"
    code, _, err = cli("calibrate", "fringe", *sorted((tmp_path / "par").glob("view_*")), "--board",
                       tmp_path / "par" / "board.toml", "--out", out, "--gamma", "2.2")
    assert code == 3 and "parallel" in err
    assert not out.exists()


def test_calibration_depth_std_from_the_block():
    """The depth std the calibration leaves: std(f) / f x Z at the median, nearest and farthest valid
    depth (NaN depths ignored); a block without a usable focal std states none, with the reason."""
    from fusedge.report.fringe import calibration_depth_std

    z = np.array([190.0, 200.0, np.nan, 210.0, 205.0])
    r = calibration_depth_std({"std": {"camera_f_px": 2.0}}, 4000.0, z)
    assert r["stated"] and r["scale_rel_std"] == pytest.approx(5e-4)
    assert r["depth_median_mm"] == pytest.approx(202.5)
    assert (r["std_at_min_depth_um"], r["std_at_median_depth_um"], r["std_at_max_depth_um"]) == pytest.approx((95.0, 101.25, 105.0))
    for block, why in ((None, "no calibration block"), ({"std": {"camera_f_px": float("nan")}}, "states no focal-length std"),
                       ({"std": {"camera_f_px": "2"}}, "states no focal-length std"), ({"rms_px": 0.1}, "states no focal-length std")):
        r = calibration_depth_std(block, 4000.0, z)
        assert r["stated"] is False and why in r["reason"]


@pytest.mark.parametrize("given", [1.6, None])
def test_given_gamma_that_the_board_contradicts(head, given):
    """A `--gamma` (1.6, or none: linear) that the board's fringes contradict (the head's projector is
    1.907): the board is decoded with one gamma of the captures (the ramp's, as `--gamma auto`) and
    FRINGE.json records that same gamma, not the given one; the calibration block keeps the given one
    beside it and warns.  Main decoded each view with its own captures' gamma and recorded the given
    one, silently (a plate then decoded with 1.6 unless its own check caught it).  The geometry
    against the simulator's truth as with `--gamma auto` (test_head_against_truth): focal lengths
    within 0.5 %, the held-out view's corner distances below 10 um rms (measured 5.8 um)."""
    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import calibrate_fringe_files, fringe_corner_check
    from fusedge.reconstruct.fringe import pipeline as pl

    truth = json.loads((head / "truth.json").read_text())
    true_g = truth["rig"]["gamma"]
    board = read_board(head / "board.toml")
    seen = []
    real = pl.decode_fringes

    def spy(*a, **k):  # the gamma every board decode ended with
        dec = real(*a, **k)
        seen.append(dec.gamma)
        return dec

    pl.decode_fringes = spy
    try:
        r = calibrate_fringe_files([head / f"view_{i:02d}" for i in range(5)], board, gamma=given, n_bootstrap=0)
    finally:
        pl.decode_fringes = real
    g = r["pattern"]["gamma"]
    assert abs(g - true_g) < 0.005
    # every view decoded with its captures' own gamma first (1.905-1.906), then again with the one recorded
    assert seen[-10:] == [g] * 10
    cg = r["calibration"]["gamma"]
    assert cg["source"] == "ramp" and cg["given"] == (1.0 if given is None else given)
    w = [x for x in r["calibration"]["warnings"] if "disagrees" in x]
    assert len(w) == 1 and f"{cg['given']:g}" in w[0] and "5 of 5 views" in w[0]
    for K, Kt in ((r["camera"]["K"], truth["calibration"]["camera"]["K"]),
                  (r["projector"]["K"], truth["calibration"]["projector"]["K"])):
        assert abs(K[0][0] / Kt[0][0] - 1) < 5e-3
    e = 1e3 * fringe_corner_check([head / "view_05"], board, r)[0]["distance_err_mm"]
    assert np.sqrt(np.mean(e ** 2)) < 10.0


def test_given_gamma_that_the_board_confirms(head):
    """A `--gamma` within the board's tolerance of its fringes' (1.9 for the head's 1.907): recorded as
    given, every view decoded with it, no gamma warning."""
    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import calibrate_fringe_files

    r = calibrate_fringe_files([head / f"view_{i:02d}" for i in range(5)], read_board(head / "board.toml"),
                               gamma=1.9, n_bootstrap=0)
    assert r["pattern"]["gamma"] == 1.9 and r["calibration"]["gamma"] is None
    assert not [x for x in r["calibration"]["warnings"] if "gamma" in x]
