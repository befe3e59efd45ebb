"""Reading a capture ahead (``fusedge.io._prefetch``, started by ``fusedge measure``'s entry point while it
imports the CLI): what the job takes is what the ordinary readers return, a changed or corrupt file is
read (and reported) as usual, and the reading thread imports nothing."""

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from fusedge.io import _prefetch


@pytest.fixture
def capture(tmp_path):
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    write_plate_scene(simulate_plate(3, texture="plain", image_size=(400, 300)), tmp_path / "cap")
    return tmp_path / "cap"


@pytest.fixture(autouse=True)
def _fresh_prefetch(monkeypatch):
    monkeypatch.setattr(_prefetch, "_THREAD", None)
    monkeypatch.setattr(_prefetch, "_READ", {})


def test_what_is_taken_equals_the_ordinary_readers(capture):
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    _prefetch.start(capture / "image.png", capture / "cloud.ply", 1000.0)
    img = _prefetch.take("image", capture / "image.png")
    pc = _prefetch.take("cloud", capture / "cloud.ply", 1000)
    assert img is not None and pc is not None
    assert img.dtype == read_image(capture / "image.png").dtype
    np.testing.assert_array_equal(img, read_image(capture / "image.png"))
    np.testing.assert_array_equal(pc.points_mm, read_cloud(capture / "cloud.ply", scale_to_mm=1000).points_mm)
    # once only; another scale is another reading
    assert _prefetch.take("image", capture / "image.png") is None


def test_the_calibration_is_read_and_checked_against_the_arrays_taken(capture):
    from fusedge.io.calibration import read_calibration

    _prefetch.start(capture / "image.png", capture / "cloud.ply", 1.0, capture / "calib.json")
    img = _prefetch.take("image", capture / "image.png")
    pc = _prefetch.take("cloud", capture / "cloud.ply", 1.0)
    assert _prefetch.take_camera(capture / "calib.json", img.copy(), pc) is None  # other arrays: not these checks
    _prefetch._THREAD, _prefetch._READ = None, {}
    _prefetch.start(capture / "image.png", capture / "cloud.ply", 1.0, capture / "calib.json")
    img = _prefetch.take("image", capture / "image.png")
    pc = _prefetch.take("cloud", capture / "cloud.ply", 1.0)
    cam = _prefetch.take_camera(capture / "calib.json", img, pc)
    want = read_calibration(capture / "calib.json")
    np.testing.assert_array_equal(cam.K, want.K)
    np.testing.assert_array_equal(cam.project(pc.points_mm[:100]), want.project(pc.points_mm[:100]))


def test_a_capture_that_fails_its_checks_is_not_taken_and_fails_as_usual(capture, tmp_path):
    from fusedge.errors import InputError
    from fusedge.io.capture import read_capture

    cal = json.loads((capture / "calib.json").read_text())
    cal["image_size"] = [cal["image_size"][0] + 8, cal["image_size"][1]]
    (tmp_path / "wrong.json").write_text(json.dumps(cal))
    _prefetch.start(capture / "image.png", capture / "cloud.ply", 1.0, tmp_path / "wrong.json")
    with pytest.raises(InputError) as e:
        read_capture(image=capture / "image.png", cloud=capture / "cloud.ply", calib=tmp_path / "wrong.json")
    assert "wrong.json" in str(e.value)


def test_another_scale_or_a_changed_file_is_not_taken(capture):
    _prefetch.start(capture / "image.png", capture / "cloud.ply", 1.0)
    assert _prefetch.take("cloud", capture / "cloud.ply", 1000.0) is None
    data = (capture / "image.png").read_bytes()
    (capture / "image.png").write_bytes(data + b"")  # rewritten: new mtime
    os.utime(capture / "image.png", ns=(1, 1))
    assert _prefetch.take("image", capture / "image.png") is None


def test_clean_png_accepts_opencv_pngs_and_refuses_what_libpng_would_print_about(tmp_path):
    ok, buf = cv2.imencode(".png", np.arange(120, dtype=np.uint8).reshape(10, 12))
    data = buf.tobytes()
    assert _prefetch.clean_png(data)
    bad = bytearray(data)
    bad[len(bad) // 2] ^= 0xFF  # a flipped byte inside IDAT: its CRC no longer matches
    assert not _prefetch.clean_png(bytes(bad))
    assert not _prefetch.clean_png(data[:-5])  # truncated
    assert not _prefetch.clean_png(data + b"junk")  # bytes after IEND
    import zlib

    iccp = b"x\x00\x00" + zlib.compress(b"profile")
    chunk = len(iccp).to_bytes(4, "big") + b"iCCP" + iccp + zlib.crc32(iccp, zlib.crc32(b"iCCP")).to_bytes(4, "big")
    assert not _prefetch.clean_png(data[:33] + chunk + data[33:])  # a colour profile: libpng may warn
    assert not _prefetch.clean_png(b"GIF89a" + data[6:])


def test_a_corrupt_png_is_not_decoded_ahead(tmp_path, capture):
    bad = bytearray((capture / "image.png").read_bytes())
    bad[len(bad) // 2] ^= 0xFF
    (tmp_path / "bad.png").write_bytes(bytes(bad))
    _prefetch.start(tmp_path / "bad.png", None)
    assert _prefetch.take("image", tmp_path / "bad.png") is None


def test_from_argv_reads_only_what_a_measure_command_names(capture, monkeypatch):
    started = []
    monkeypatch.setattr(_prefetch, "start", lambda *a: started.append(a))
    _prefetch.from_argv(["fuse", "--image", "x.png"])
    _prefetch.from_argv(["measure", "--help"])
    _prefetch.from_argv(["measure", "--image", "a.png", "--cloud-scale", "oops", "--cloud", "b.ply"])
    assert started == []
    _prefetch.from_argv(["measure", "--image=a.png", "--cloud", "b.ply", "--cloud-scale", "1000", "--calib", "c.json"])
    assert started == [("a.png", "b.ply", 1000.0, "c.json")]


def test_the_reading_thread_imports_nothing(capture):
    code = ("import sys; from fusedge.io import _prefetch; "
            f"_prefetch.start(r'{capture / 'image.png'}', r'{capture / 'cloud.ply'}', 1.0, r'{capture / 'calib.json'}'); "
            "before = set(sys.modules); _prefetch._THREAD.join(); print(sorted(set(sys.modules) - before)); "
            f"print(_prefetch.take('image', r'{capture / 'image.png'}') is not None and "
            f"_prefetch.take('calib', r'{capture / 'calib.json'}') is not None)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[:2] == ["[]", "True"]


def _fusedge(*args):
    return subprocess.run([sys.executable, "-m", "fusedge", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_a_measure_process_reads_ahead_and_measures_the_same(capture, tmp_path):
    from fusedge.jobs.measure import measure_files

    files = ("--image", capture / "image.png", "--cloud", capture / "cloud.ply", "--calib", capture / "calib.json")
    p = _fusedge("measure", *files, "--out", tmp_path / "out", "--json")
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    want = measure_files(capture / "image.png", capture / "cloud.ply", capture / "calib.json")
    assert [h["diameter_mm"] for h in got["holes"]] == [h["diameter_mm"] for h in want["holes"]]
    assert [c["distance_mm"] for c in got["critical_dimensions"]] == [c["distance_mm"] for c in want["critical_dimensions"]]


def test_a_corrupt_png_still_ends_in_one_line_from_a_process(capture, tmp_path):
    bad = bytearray((capture / "image.png").read_bytes())
    bad[len(bad) // 2] ^= 0xFF
    (tmp_path / "bad.png").write_bytes(bytes(bad))
    p = _fusedge("measure", "--image", tmp_path / "bad.png", "--cloud", capture / "cloud.ply", "--calib",
                 capture / "calib.json", "--out", tmp_path / "out")
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("fusedge: error:") and "bad.png" in p.stderr
    assert not (tmp_path / "out").exists()


def test_measure_help_reads_nothing_ahead_and_imports_no_numpy():
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "fusedge", "measure", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and "--point-quality" in p.stdout
    imported = {line.split("|")[-1].strip() for line in p.stderr.splitlines() if line.startswith("import time:")}
    assert "numpy" not in imported and "cv2" not in imported and "fusedge.io._prefetch" not in imported
