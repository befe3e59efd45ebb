"""`fusedge measure` / `repeat` end to end: files, exit codes, clean errors, recipes."""

import json

import numpy as np
import pytest

from fusedge.io import read_cloud, write_cloud_ply

from pathlib import Path


@pytest.fixture
def scene_dir(tmp_path_factory, plate):
    from fusedge.sim.plate import write_plate_scene

    d = tmp_path_factory.mktemp("plate")
    s = plate(3, "plain")
    files = write_plate_scene(s, d)
    return d, files, s


def _measure(cli, f, out, *options):
    """``fusedge measure`` on the scene's files into ``out``: (exit code, stdout, stderr)."""
    return cli("measure", "--image", f["image"], "--cloud", f["cloud"], "--calib", f["calib"], "--out", out, *options)


def test_measure_writes_result_and_overlay(cli, scene_dir, tmp_path):
    d, f, s = scene_dir
    out = tmp_path / "out"
    code, stdout, err = _measure(cli, f, out, "--json")
    assert code == 0, err
    r = json.loads(stdout)
    assert r == json.loads((out / "result.json").read_text())
    assert (out / "overlay.png").stat().st_size > 10000
    assert r["schema_version"] == 1 and r["units"] == "mm"
    for key in ("holes", "lines", "critical_dimensions", "plane", "timing_ms"):
        assert key in r
    h = r["holes"][0]
    for key in ("center_mm", "diameter_mm", "center_px", "fit_rms_mm", "n_edge_points", "roundness_mm"):
        assert key in h
    # The measured diameter against the simulator's truth (2 um: the median target).
    assert abs(h["diameter_mm"] - s.truth["holes"][0]["diameter_mm"]) < 0.002
    assert abs(r["critical_dimensions"][0]["distance_mm"] - s.truth["critical_dimensions"][0]["distance_mm"]) < 0.004
    code, text, _ = _measure(cli, f, out)
    assert code == 0 and "H0  D =" in text and "CD0" in text
    # --no-overlay: the same measurement, no overlay.png, and the summary does not claim one.
    out2 = tmp_path / "out2"
    code, text, _ = _measure(cli, f, out2, "--no-overlay")
    r2 = json.loads((out2 / "result.json").read_text())
    assert code == 0 and not (out2 / "overlay.png").exists() and "overlay.png" not in text
    assert r2["holes"][0]["diameter_mm"] == r["holes"][0]["diameter_mm"] and "overlay" not in r2["timing_ms"]


def test_measure_summary_lists_every_file_written(cli, scene_dir, tmp_path):
    """The summary's "wrote" line names every file the run wrote into --out (report.html included)."""
    d, f, s = scene_dir
    out = tmp_path / "out"
    code, stdout, err = _measure(cli, f, out, "--report")
    assert code == 0, err
    wrote = [ln for ln in stdout.splitlines() if ln.startswith("wrote ")]
    assert len(wrote) == 1, stdout
    listed = {Path(p).name for p in wrote[0][len("wrote "):].split(", ")}
    on_disk = {p.name for p in out.iterdir()}
    assert listed == on_disk and {"result.json", "overlay.png", "results.csv", "report.html"} <= on_disk
    for p in wrote[0][len("wrote "):].split(", "):
        assert Path(p).parent == out


def _assert_clean_error(code, err, name, expect=2):
    assert code == expect, err
    assert name in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_bad_inputs_exit_2_without_output(cli, scene_dir, tmp_path):
    d, f, s = scene_dir
    out = tmp_path / "never"
    base = ["measure", "--image", f["image"], "--cloud", f["cloud"], "--calib", f["calib"], "--out", out]

    def run_with(**repl):
        args = list(base)
        for k, v in repl.items():
            args[args.index(f"--{k}") + 1] = v
        return cli(*args)

    code, _, err = run_with(image=tmp_path / "missing.png")
    _assert_clean_error(code, err, "missing.png")
    trunc = tmp_path / "trunc.ply"
    trunc.write_bytes(Path(f["cloud"]).read_bytes()[:5000])
    _assert_clean_error(*run_with(cloud=trunc)[::2], "trunc.ply")
    nan = tmp_path / "nan.ply"
    write_cloud_ply(nan, np.full((10, 3), np.nan)) if False else nan.write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        b"nan nan nan\nnan nan nan\n")
    _assert_clean_error(*run_with(cloud=nan)[::2], "nan.ply")
    calib = json.loads(Path(f["calib"]).read_text())
    far = dict(calib, t=[calib["t"][0] + 5000.0, calib["t"][1], calib["t"][2]])
    bad_cal = tmp_path / "far.json"
    bad_cal.write_text(json.dumps(far))
    code, _, err = run_with(calib=bad_cal)
    _assert_clean_error(code, err, "far.json")
    assert "does not fit" in err
    small = dict(calib, image_size=[640, 480])
    (tmp_path / "small.json").write_text(json.dumps(small))
    code, _, err = run_with(calib=tmp_path / "small.json")
    _assert_clean_error(code, err, "small.json")
    code, _, err = cli(*base, "--mode", "magic")
    assert code == 2 and "mode" in err
    assert not out.exists()


def test_scene_without_hole_exits_3(cli, scene_dir, tmp_path):
    d, f, s = scene_dir
    import cv2

    # The same plate with its hole filled: in the cloud, the points around the hole are replaced by
    # top-surface points on the probe's grid (with the probe's depth noise); in the image, the hole is
    # inpainted from the surrounding plate top.
    P = read_cloud(f["cloud"]).points_mm
    n = np.asarray(s.truth["top_plane"]["normal"], float)
    dd = float(s.truth["top_plane"]["d_mm"])
    c = np.asarray(s.truth["holes"][0]["center_mm"], float)
    r = s.truth["holes"][0]["diameter_mm"] / 2 + 0.6
    pitch = s.truth["params"]["cloud"]["cloud_pitch_mm"]
    noise = s.truth["params"]["cloud"]["depth_noise_mm"]
    P = P[((P[:, :2] - c[:2]) ** 2).sum(1) >= r**2]
    lo = P[:, :2].min(0)
    gx, gy = np.meshgrid(np.arange(c[0] - r, c[0] + r, pitch), np.arange(c[1] - r, c[1] + r, pitch))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    xy = lo + np.round((xy - lo) / pitch) * pitch
    xy = xy[((xy - c[:2]) ** 2).sum(1) < r**2]
    z = (dd - xy @ n[:2]) / n[2] + np.random.default_rng(0).normal(0, noise, len(xy))
    write_cloud_ply(tmp_path / "flat.ply", np.vstack([P, np.column_stack([xy, z])]))
    img = cv2.imread(str(f["image"]), cv2.IMREAD_GRAYSCALE)
    cx, cy = s.truth["holes"][0]["center_px"]
    rp = (s.truth["holes"][0]["diameter_mm"] / 2) / s.truth["mm_per_px"] + 25
    mask = np.zeros(img.shape, np.uint8)
    cv2.circle(mask, (int(round(cx)), int(round(cy))), int(rp), 255, -1)
    cv2.imwrite(str(tmp_path / "flat.png"), cv2.inpaint(img, mask, 5, cv2.INPAINT_TELEA))
    code, _, err = cli("measure", "--image", tmp_path / "flat.png", "--cloud", tmp_path / "flat.ply",
                       "--calib", f["calib"], "--out", tmp_path / "o")
    _assert_clean_error(code, err, "flat.png", expect=3)
    assert "no hole" in err and not (tmp_path / "o" / "result.json").exists()


def test_recipe_pass_and_fail(cli, scene_dir, tmp_path):
    d, f, s = scene_dir
    D = s.truth["holes"][0]["diameter_mm"]
    CD = s.truth["critical_dimensions"][0]["distance_mm"]
    ok = tmp_path / "ok.toml"
    ok.write_text(f'[[holes]]\nname = "H1"\ndiameter_mm = {D:.4f}\ntolerance_mm = 0.01\n'
                  f'[[critical_dimensions]]\nname = "CD1"\nhole = "H1"\ndistance_mm = {CD:.4f}\ntolerance_mm = 0.01\n')
    args = ["measure", "--image", f["image"], "--cloud", f["cloud"], "--calib", f["calib"], "--out", tmp_path / "o"]
    code, out, _ = cli(*args, "--recipe", ok, "--json")
    r = json.loads(out)
    assert code == 0 and r["recipe"]["pass"] and r["recipe"]["holes"][0]["pass"]
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[[holes]]\nname = "H1"\ndiameter_mm = {D + 0.05:.4f}\ntolerance_mm = 0.01\n')
    code, out, _ = cli(*args, "--recipe", bad)
    assert code == 1 and "FAIL" in out
    broken = tmp_path / "broken.toml"
    broken.write_text("[[holes]\n")
    code, _, err = cli(*args, "--recipe", broken)
    _assert_clean_error(code, err, "broken.toml")


def test_repeat_manifest_and_sim(cli, scene_dir, tmp_path):
    d, f, s = scene_dir
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    man = tmp_path / "caps"
    for k in range(3):
        write_plate_scene(simulate_plate(3, texture="plain", image_size=(800, 600), noise_seed=50 + k), man / f"c{k}")
    code, out, err = cli("repeat", "--manifest", man, "--out", tmp_path / "rep", "--json")
    assert code == 0, err
    st = json.loads(out)
    assert st["n_runs"] == 3 and (tmp_path / "rep" / "repeat.png").exists()
    dia = [x for x in st["features"] if x["name"] == "H0 diameter"][0]
    # Three captures of one geometry with fresh noise: std well under a micrometre.
    assert dia["std_mm"] < 0.001 and abs(dia["mean_mm"] - s.truth["holes"][0]["diameter_mm"]) < 0.002
    code, _, err = cli("repeat", "--out", tmp_path / "x")
    assert code == 2 and "--sim" in err
