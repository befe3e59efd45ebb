"""`fusedge calibrate laser`: a flat board under the scanner of `fusedge sim laser` at three poses, against the
simulator's true sheet planes; degenerate captures refused."""

import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from fusedge.sim.calibration import sim_laser_calibration_files

    d = tmp_path_factory.mktemp("laser_cal")
    sim_laser_calibration_files(d, seed=0)
    return d


def _planes_vs_truth(laser_json, truth):
    worst_deg, worst_mm = 0.0, 0.0
    for k, f in enumerate(laser_json["views"][0]["frames"]):
        a, b = np.array(truth["laser_plane_cam"][k]), np.array(f["laser_plane_cam"])
        b = b if a[:3] @ b[:3] > 0 else -b
        worst_deg = max(worst_deg, np.degrees(np.arccos(min(1.0, a[:3] @ b[:3]))))
        worst_mm = max(worst_mm, abs(a[3] - b[3]))
    return worst_deg, worst_mm


def test_sheet_against_truth(capture, tmp_path, cli):
    """Every frame's plane of the 250-frame scan: normal within 0.02 deg and offset within 0.05 mm
    (measured 0.004 deg and 0.010 mm; the board poses span frames 95-140 only, the step carries
    the plane to frames 0 and 249); the platform plane within 0.02 deg / 0.05 mm."""
    out = tmp_path / "LASER.json"
    code, stdout, err = cli("calibrate", "laser", *sorted(capture.glob("pose_*")), "--camera", capture / "cam.json",
                            "--board", capture / "board.toml", "--frames", 250, "--out", out, "--json")
    assert code == 0, err
    est, truth = json.loads(out.read_text()), json.loads((capture / "truth.json").read_text())
    deg, mm = _planes_vs_truth(est, truth)
    assert deg < 0.02 and mm < 0.05
    a, b = np.array(truth["platform_plane_cam"]), np.array(est["platform_plane_cam"])
    assert np.degrees(np.arccos(min(1.0, a[:3] @ b[:3]))) < 0.02 and abs(a[3] - b[3]) < 0.05
    r = json.loads(stdout)
    assert r["std"]["normal_deg"] < 0.02 and len(r["per_frame"]) == 12
    # the file is the reader's: the project's LASER.json parser takes it
    from fusedge.reconstruct.laser.calib import read_laser_calibration

    cal = read_laser_calibration(out, check_files=False)
    assert cal.kind == "sheet" and len(cal.views[0].frames) == 250
    assert (tmp_path / "LASER_views").is_dir()


def test_degenerate_captures(capture, tmp_path, cli):
    out = tmp_path / "LASER.json"
    args = ("--camera", capture / "cam.json", "--board", capture / "board.toml", "--frames", 250, "--out", out)
    code, _, err = cli("calibrate", "laser", capture / "pose_00", *args)
    assert code == 2 and "2 board poses" in err
    # the same pose captured twice: each frame's stripe points lie on one line
    import shutil

    shutil.copytree(capture / "pose_00", tmp_path / "pose_again")
    code, _, err = cli("calibrate", "laser", capture / "pose_00", tmp_path / "pose_again", *args)
    assert code == 3 and "one line" in err and len(err.strip().splitlines()) == 1
    code, _, err = cli("calibrate", "laser", capture / "pose_00", tmp_path / "nowhere", *args)
    assert code == 2 and "nowhere" in err
    assert not out.exists() and not (tmp_path / "LASER_views").exists()
