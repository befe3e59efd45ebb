"""`reconstruct fringe` refusals (exit 3) are one line that names the capture's folder, as every other
command's: `fusedge: nothing measurable: FOLDER: reason` (docs/troubleshooting-errors.md)."""

import json

import cv2
import numpy as np


def _one_line(err, folder, reason):
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"fusedge: nothing measurable: {folder}: {reason}"), err


def test_one_short_period_with_a_calibration_names_the_folder(cli, tmp_path):
    s = tmp_path / "one"
    code, out, err = cli("sim", "fringe", "--seed", "0", "--periods", "16", "--image-size", "160", "120",
                         "--mm-per-px", "0.2", "--out", s)
    assert code == 0, err
    code, out, err = cli("reconstruct", "fringe", s, "--calib", s / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 3 and not (tmp_path / "o").exists()
    _one_line(err, s, "one fringe period (16 px) shorter than the projector's")
    assert "--unwrap spatial" in err


def test_frames_without_fringes_name_the_folder(cli, tmp_path):
    s = tmp_path / "s"
    code, out, err = cli("sim", "fringe", "--seed", "0", "--image-size", "160", "120", "--mm-per-px", "0.2",
                         "--out", s)
    assert code == 0, err
    dark = tmp_path / "dark"
    dark.mkdir()
    for f in json.loads((s / "FRINGE.json").read_text())["frames"]:
        cv2.imwrite(str(dark / f["file"]), np.full((120, 160), 7, np.uint8))
    code, out, err = cli("reconstruct", "fringe", dark, "--calib", s / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 3 and not (tmp_path / "o").exists()
    _one_line(err, dark, "no pixel has usable fringes")
    # one uncalibrated period (--frames): the relative path's refusal, the same form
    code, out, err = cli("reconstruct", "fringe", dark, "--frames", "p0016_*.png", "--out", tmp_path / "r")
    assert code == 3 and not (tmp_path / "r").exists()
    _one_line(err, dark, "no region of the image has usable fringes")


def test_float_frames_with_nan_are_bad_input_naming_the_file(cli, tmp_path):
    # float32 TIFF frames of one period with NaN in every 7th column: before, exit 0 with a stated
    # phase noise of 0.0000 rad (the rounding floor's whole-grey-level test fails on NaN; the error
    # there is the rounding's, 0.0028 rad measured); now exit 2 as bad input, one line, no output
    import tifffile

    yy, xx = np.mgrid[0:60, 0:80]
    d = tmp_path / "nan"
    d.mkdir()
    for k in range(4):
        f = np.round(120 + 80 * np.cos(2 * np.pi * xx / 16 - 2 * np.pi * k / 4)).astype(np.float32)
        f[:, ::7] = np.nan
        tifffile.imwrite(d / f"f{k}.tif", f)
    code, out, err = cli("reconstruct", "fringe", d, "--frames", "f*.tif", "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"fusedge: error: {d / 'f0.tif'}: frame holds non-finite values (NaN or inf)"), err
    assert not (tmp_path / "o").exists()
