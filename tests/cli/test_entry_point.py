"""The process entry point (``fusedge.cli.app.main``, also ``python -m fusedge``): the exit code and the
outputs of a whole process, which the in-process ``run()`` tests do not see (main freezes the
process's objects before it exits)."""

import json
import subprocess
import sys

import numpy as np


def _fusedge(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fusedge", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_measure_as_a_process_writes_its_outputs_and_exits_0(tmp_path):
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    s = simulate_plate(3, texture="plain", image_size=(400, 300))
    write_plate_scene(s, tmp_path / "cap")
    out = tmp_path / "out"
    p = _fusedge("measure", "--image", tmp_path / "cap" / "image.png", "--cloud", tmp_path / "cap" / "cloud.ply",
                 "--calib", tmp_path / "cap" / "calib.json", "--out", out, "--json")
    assert p.returncode == 0, p.stderr
    printed = json.loads(p.stdout)
    written = json.loads((out / "result.json").read_text())
    assert printed["holes"] == written["holes"] and (out / "overlay.png").stat().st_size > 0
    # the diameter against the simulator's truth (the 400 x 300 scene: within 5 um)
    d = [h["diameter_mm"] for h in written["holes"]]
    truth = [h["diameter_mm"] for h in s.truth["holes"]]
    assert min(abs(np.array(d) - truth[0])) < 0.005


def test_a_bad_input_exits_2_with_one_line(tmp_path):
    p = _fusedge("measure", "--image", tmp_path / "none.png", "--cloud", tmp_path / "none.ply", "--calib",
                 tmp_path / "none.json", "--out", tmp_path / "out")
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("fusedge: error:") and "none.png" in p.stderr
    assert not (tmp_path / "out").exists()


def test_measure_help_imports_no_numpy():
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "fusedge", "measure", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and "--point-quality" in p.stdout
    imported = {line.split("|")[-1].strip() for line in p.stderr.splitlines() if line.startswith("import time:")}
    assert "typer" in imported  # (the listing is read: an empty one would pass the next line)
    assert "numpy" not in imported and "cv2" not in imported
