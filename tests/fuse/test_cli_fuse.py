"""`fusedge fuse` / `fusedge sim block` command lines: files, result.json schema, clean errors."""

import json

import numpy as np
import pytest

from fusedge.fuse.affine import map_points


@pytest.fixture(scope="module")
def block_dir(tmp_path_factory):
    from fusedge.sim.block import render_block_scene, write_block_scene

    d = tmp_path_factory.mktemp("block")
    write_block_scene(render_block_scene(seed=31), d)
    return d


def test_fuse_writes_result_as_the_issue_says(cli, block_dir, tmp_path):
    out = tmp_path / "o"
    code, stdout, err = cli("fuse", "--range", block_dir / "range.tiff", "--intensity",
                            block_dir / "intensity.png", "--out", out, "--plots", "--json")
    assert code == 0, err
    r = json.loads((out / "result.json").read_text())
    for key in ("schema_version", "affine_range_to_intensity", "affine_coarse", "control_points", "icp", "edges", "path"):
        assert key in r
    assert r["schema_version"] == 1 and r["path"] == "corners"
    assert set(r["icp"]) >= {"iterations", "rms_px"} and set(r["edges"]) == {"range_only", "intensity_only", "both"}
    assert all(set(c) == {"range_px", "intensity_px"} for c in r["control_points"])
    truth = json.loads((block_dir / "truth.json").read_text())
    rp = np.array([c["range_px"] for c in truth["corners"]])
    ip = np.array([c["intensity_px"] for c in truth["corners"]])
    e = np.linalg.norm(map_points(np.array(r["affine_range_to_intensity"]), rp) - ip, axis=1)
    assert np.median(e) <= 0.5 and e.max() <= 1.5     # the issue's targets
    z = np.load(out / "fused_edges.npz")
    assert z["points_px"].shape[0] == z["labels"].shape[0] == sum(r["edges"].values())
    assert list(z["label_names"]) == ["range_only", "intensity_only", "both"]
    import cv2

    img = cv2.imread(str(out / "fused.png"))
    assert img.shape[:2] == cv2.imread(str(block_dir / "intensity.png"), 0).shape
    assert len(list((out / "plots").glob("signature_*.png"))) >= 4


def test_fuse_human_output_and_depth_scale(cli, block_dir, tmp_path):
    import tifffile

    from fusedge.io import write_image

    depth = tifffile.imread(block_dir / "range.tiff")
    write_image(tmp_path / "r16.png", np.rint(depth * 10).astype(np.uint16))   # 0.1 mm / count
    code, out, err = cli("fuse", "--range", tmp_path / "r16.png", "--depth-scale", "0.1",
                         "--intensity", block_dir / "intensity.png", "--out", tmp_path / "o")
    assert code == 0, err
    assert "fusion path: corners" in out and "alignment (ok)" in out and "rms" not in out.split("\n")[0]


@pytest.mark.parametrize("args, msg", [
    (["--intensity", "X.png"], "exactly one of --range or --cloud"),
    (["--range", "R", "--cloud", "C", "--intensity", "X.png"], "exactly one"),
    (["--cloud", "C.ply", "--intensity", "X.png"], "--calib"),
])
def test_fuse_usage_errors(cli, tmp_path, args, msg):
    code, out, err = cli("fuse", *args, "--out", tmp_path)
    assert code == 2 and msg in err and "Traceback" not in err


def test_fuse_bad_files(cli, block_dir, tmp_path):
    code, out, err = cli("fuse", "--range", tmp_path / "missing.tiff", "--intensity",
                         block_dir / "intensity.png", "--out", tmp_path / "o")
    assert code == 2 and "missing.tiff" in err
    from fusedge.io import write_image

    write_image(tmp_path / "r16.png", np.full((50, 50), 1000, np.uint16))
    code, out, err = cli("fuse", "--range", tmp_path / "r16.png", "--intensity",
                         block_dir / "intensity.png", "--out", tmp_path / "o")
    assert code == 2 and "--depth-scale" in err
    code, out, err = cli("fuse", "--range", block_dir / "range.tiff", "--intensity",
                         block_dir / "intensity.png", "--out", tmp_path / "o", "--icp-model", "bogus")
    assert code == 2 and "--icp-model" in err  # the option as the user typed it


def test_fuse_flat_scene_is_nothing_found(cli, block_dir, tmp_path):
    np.save(tmp_path / "flat.npy", np.full((60, 60), 500.0))
    code, out, err = cli("fuse", "--range", tmp_path / "flat.npy", "--intensity",
                         block_dir / "intensity.png", "--out", tmp_path / "o")
    assert code == 3 and "no alignment" in err


def test_fuse_out_is_a_file(cli, block_dir, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    code, out, err = cli("fuse", "--range", block_dir / "range.tiff", "--intensity",
                         block_dir / "intensity.png", "--out", f)
    assert code == 2 and "folder" in err


def test_fuse_failed_exits_3_and_still_writes_the_picture(cli, block_dir, tmp_path):
    # a rigid map cannot explain the scene's anisotropic scale: verdict failed, exit 3, one line
    out = tmp_path / "o"
    code, stdout, err = cli("fuse", "--range", block_dir / "range.tiff", "--intensity",
                            block_dir / "intensity.png", "--out", out, "--icp-model", "rigid")
    assert code == 3 and "alignment failed" in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    assert stdout.splitlines()[0].startswith("FAILED: ")
    r = json.loads((out / "result.json").read_text())
    assert r["verdict"] == r["quality"]["verdict"] == "failed"
    assert (out / "fused.png").is_file() and (out / "fused_edges.npz").is_file()


def test_fuse_doubtful_says_so_on_the_first_line(cli, block_dir, tmp_path):
    from fusedge.io import read_image, write_image

    img = read_image(block_dir / "intensity.png").copy()
    img[:, int(img.shape[1] * 0.55):] = 120          # 45 % of the view blank
    write_image(tmp_path / "half.png", img)
    code, stdout, err = cli("fuse", "--range", block_dir / "range.tiff", "--intensity", tmp_path / "half.png",
                            "--out", tmp_path / "o")
    assert code == 0, err
    first = stdout.splitlines()[0]
    assert first.startswith("DOUBTFUL: ") and "ok needs" in first


def test_fuse_model_option(cli, block_dir, tmp_path):
    code, out, err = cli("fuse", "--range", block_dir / "range.tiff", "--intensity", block_dir / "intensity.png",
                         "--out", tmp_path / "o", "--model", "bogus")
    assert code == 2 and "model must be one of" in err


def test_sim_block_png_height_round_trip_through_fuse(cli, tmp_path):
    code, out, err = cli("sim", "block", "--seed", "1003", "--variety", "--range-format", "height",
                         "--range-file", "png", "--out", tmp_path / "s", "--json")
    assert code == 0, err
    t = json.loads((tmp_path / "s" / "truth.json").read_text())
    assert t["range_file"] == {"name": "range.png", "format": "height", "scale_mm_per_count": 0.01}
    # read as a naive user would (no --height: 0 = no data)
    code, out, err = cli("fuse", "--range", tmp_path / "s" / "range.png", "--depth-scale", "0.01",
                         "--intensity", tmp_path / "s" / "intensity.png", "--out", tmp_path / "o", "--json")
    assert code == 0, err
    r = json.loads(out)
    rp = np.array([c["range_px"] for c in t["corners"]])
    ip = np.array([c["intensity_px"] for c in t["corners"]])
    e = np.linalg.norm(map_points(np.array(r["affine_range_to_intensity"]), rp) - ip, axis=1)
    assert r["verdict"] == "ok" and e.max() <= 1.5
