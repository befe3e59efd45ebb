"""`fusedge batch` runs the reconstruct kinds: folders of frames as inputs, fingerprinted as a whole."""

import csv
import json

import numpy as np
import pytest
import tifffile

from fusedge.batch import read_batch_manifest, run
from fusedge.errors import InputError


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation
    from fusedge.sim.laser import simulate_laser_scan

    d = tmp_path_factory.mktemp("scans")
    for seed in (0, 1):
        write_fringe_simulation(simulate_fringe(seed, image_size=(320, 240), mm_per_px=0.1), d / f"fr{seed}")
    # one view at a 2 mm scan step (100 frames over 200 mm)
    laser_truth = simulate_laser_scan(d / "la", seed=1, n_views=1, n_frames=100, image_size=(320, 240))
    (d / "m.csv").write_text("part_id,image,cloud,calib,kind\n"
                             "F1,fr0,,fr0/FRINGE.json,reconstruct-fringe\n"
                             "L1,la,,la/laser.json,reconstruct-laser\n")
    (d / "f.csv").write_text("part_id,image,cloud,calib,kind\n"
                             "F1,fr0,,fr0/FRINGE.json,reconstruct-fringe\n"
                             "F2,fr1,,fr1/FRINGE.json,reconstruct-fringe\n")
    return d, laser_truth


def test_reconstruct_kinds_give_their_results_and_rows(scans, tmp_path, thread_client):
    d, laser_truth = scans
    out = tmp_path / "out"
    s = run(d / "m.csv", None, out, client=thread_client)
    assert s["exit_code"] == 0 and s["run"]["computed"] == 2
    # the fringe part: the job's depth map against the simulator's truth (plate top and table)
    depth = tifffile.imread(out / "parts" / "F1" / "depth.tiff")
    truth = tifffile.imread(d / "fr0" / "truth_depth.tiff")
    ok = np.isfinite(depth) & np.isfinite(truth)
    assert ok.mean() > 0.9 and np.median(np.abs(depth[ok] - truth[ok])) < 0.01
    # the laser part: the block's top face (cells above 30 mm) at its true height (35 mm), within 0.05 mm
    rec = json.loads((out / "parts" / "L1" / "result.json").read_text())
    assert rec["batch"]["status"] == "measured" and rec["batch"]["inputs"]["image"]["n_files"] == 103
    height = tifffile.imread(out / "parts" / "L1" / "height.tiff")
    top = height[height > 30.0]
    assert top.size > 1000 and abs(np.median(top) - laser_truth["block_mm"]["height_mm"]) < 0.05
    rows = {(r["part_id"], r["char_id"]): r for r in csv.DictReader(open(out / "results.csv"))}
    fr = json.loads((out / "parts" / "F1" / "result.json").read_text())
    assert float(rows["F1", "valid_fraction"]["measured"]) == pytest.approx(fr["stats"]["valid_fraction"])
    assert float(rows["L1", "max_height"]["measured"]) == pytest.approx(rec["height_map"]["max_height_mm"])
    assert {r["status"] for r in rows.values()} == {"measured"}


def test_a_changed_frame_recomputes_only_its_part(scans, tmp_path, thread_client):
    import shutil

    d, _ = scans
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy2(d / "f.csv", src)
    for name in ("fr0", "fr1"):
        shutil.copytree(d / name, src / name)
    out = tmp_path / "out"
    assert run(src / "f.csv", None, out, client=thread_client)["run"]["computed"] == 2
    again = run(src / "f.csv", None, out, client=thread_client)
    assert (again["run"]["computed"], again["run"]["skipped"]) == (0, 2)
    frame = src / "fr1" / "p0016_s0.png"
    shutil.copy2(src / "fr1" / "p0016_s1.png", frame)  # another frame's content under this name
    s = run(src / "f.csv", None, out, client=thread_client)
    assert (s["run"]["computed"], s["run"]["skipped"]) == (1, 1)


def test_a_reconstruct_kind_with_a_cloud_is_refused_naming_the_line(tmp_path):
    (tmp_path / "m.csv").write_text("part_id,image,cloud,calib,kind\nF1,fr,c.ply,fr/FRINGE.json,reconstruct-fringe\n")
    with pytest.raises(InputError, match="line 2: kind reconstruct-fringe reads no cloud"):
        read_batch_manifest(tmp_path / "m.csv")
