"""One capture read and cross-checked (image + cloud + calibration), the unit hint, manifests."""

import json

import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.io import write_cloud_ply
from fusedge.io.capture import check_cloud_units, read_capture, read_manifest


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    d = tmp_path_factory.mktemp("cap")
    s = simulate_plate(3, texture="plain", image_size=(400, 300))
    write_plate_scene(s, d)
    return d, s


def test_read_capture_folder_and_files(capture_dir):
    d, s = capture_dir
    a = read_capture(d)
    b = read_capture(image=d / "image.png", cloud=d / "cloud.ply", calib=d / "calib.json")
    assert a.image.shape == (300, 400) and np.array_equal(a.image, s.image)
    # the PLY holds float32 or float64 coordinates: what the simulator made, to float32 precision
    assert a.cloud.n_points == len(s.cloud_mm)
    assert np.allclose(a.cloud.points_mm, s.cloud_mm, atol=1e-4)
    assert np.array_equal(a.cloud.points_mm, b.cloud.points_mm)
    assert np.allclose(a.camera.K, np.asarray(s.calib["K"]))
    assert set(a.paths) == {"image", "cloud", "calib"}


@pytest.mark.parametrize("mm_per_unit, unit, hint", [(1000.0, "metres", "1000"), (25.4, "inches", "25.4"),
                                                       (0.001, "micrometres", "0.001")])
def test_cloud_in_another_unit_names_the_unit(capture_dir, tmp_path, mm_per_unit, unit, hint):
    d, s = capture_dir
    write_cloud_ply(tmp_path / "cloud.ply", s.cloud_mm / mm_per_unit)
    with pytest.raises(InputError, match=rf"{unit}\? use `cloud_scale={hint}`") as e:
        read_capture(image=d / "image.png", cloud=tmp_path / "cloud.ply", calib=d / "calib.json")
    assert e.value.path == str(tmp_path / "cloud.ply")
    # with the scale, the same cloud reads as the simulator's (float rounding of the division only)
    c = read_capture(image=d / "image.png", cloud=tmp_path / "cloud.ply", calib=d / "calib.json",
                     cloud_scale=mm_per_unit)
    assert np.allclose(c.cloud.points_mm, s.cloud_mm, rtol=1e-12, atol=1e-9)


def test_wrong_scale_given_for_a_mm_cloud_says_millimetres(capture_dir):
    d, _ = capture_dir
    with pytest.raises(InputError, match=r"millimetres\? use `cloud_scale=1`"):
        read_capture(d, cloud_scale=1000)


def test_unrelated_cloud_keeps_the_projection_message(capture_dir, tmp_path):
    d, s = capture_dir
    write_cloud_ply(tmp_path / "cloud.ply", s.cloud_mm + [0, 0, -5000.0])   # behind the camera
    with pytest.raises(InputError, match="calibration does not fit the cloud"):
        read_capture(image=d / "image.png", cloud=tmp_path / "cloud.ply", calib=d / "calib.json")


def test_plausible_cloud_passes_quietly(capture_dir):
    d, s = capture_dir
    cap = read_capture(d)
    check_cloud_units(cap.camera, cap.cloud.points_mm)   # no exception


def test_capture_folder_errors(tmp_path, capture_dir):
    d, _ = capture_dir
    with pytest.raises(InputError, match="capture folder not found"):
        read_capture(tmp_path / "none")
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "image.png").write_bytes((d / "image.png").read_bytes())
    with pytest.raises(InputError, match=r"no cloud in the capture folder \(looked for cloud.ply"):
        read_capture(tmp_path / "c")
    with pytest.raises(InputError, match="give a capture folder or all of"):
        read_capture(image=d / "image.png")


def test_manifest_folder_and_csv(tmp_path, capture_dir):
    d, _ = capture_dir
    for k in range(2):
        (tmp_path / "m" / f"c{k}").mkdir(parents=True)
        for n in ("image.png", "cloud.ply", "calib.json"):
            (tmp_path / "m" / f"c{k}" / n).write_bytes((d / n).read_bytes())
    (tmp_path / "m" / "junk").mkdir()          # not a capture: skipped
    caps = read_manifest(tmp_path / "m")
    assert [c[0].parent.name for c in caps] == ["c0", "c1"]
    (tmp_path / "list.csv").write_text("image,cloud,calib\nm/c1/image.png,m/c1/cloud.ply,m/c1/calib.json\n")
    assert read_manifest(tmp_path / "list.csv") == [(tmp_path / "m/c1/image.png", tmp_path / "m/c1/cloud.ply",
                                                     tmp_path / "m/c1/calib.json")]
    (tmp_path / "bad.csv").write_text("a,b\n")
    with pytest.raises(InputError, match="header image,cloud,calib"):
        read_manifest(tmp_path / "bad.csv")
    (tmp_path / "short.csv").write_text("image,cloud,calib\nx,y\n")
    with pytest.raises(InputError, match="line 2: expected 3 paths, got 2"):
        read_manifest(tmp_path / "short.csv")


def test_cli_cloud_scale_on_measure(cli, capture_dir, tmp_path):
    d, s = capture_dir
    write_cloud_ply(tmp_path / "cloud_m.ply", s.cloud_mm / 1000.0)
    args = ["measure", "--image", d / "image.png", "--cloud", tmp_path / "cloud_m.ply", "--calib", d / "calib.json"]
    code, out, err = cli(*args, "--out", tmp_path / "no")
    assert code == 2 and "metres? use --cloud-scale 1000" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "no").exists()
    code, out, err = cli(*args, "--out", tmp_path / "o", "--cloud-scale", 1000, "--json")
    assert code == 0, err
    r = json.loads(out)
    assert abs(r["holes"][0]["diameter_mm"] - s.truth["holes"][0]["diameter_mm"]) < 0.003
    code, out, err = cli(*args, "--out", tmp_path / "o", "--cloud-scale", -1)
    assert code == 2 and err.startswith("fusedge: error: --cloud-scale: must be finite and > 0")


def test_image_and_cloud_read_together_report_as_read_in_turn(tmp_path, capture_dir):
    """The cloud is read in a second thread while the image is decoded: a bad image is still the
    error named when the cloud is bad too, a bad cloud alone is named, and the arrays are those of
    reading each file on its own."""
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    d, _ = capture_dir
    bad_img, bad_cloud = tmp_path / "bad.png", tmp_path / "bad.ply"
    bad_img.write_bytes(b"not a png")
    bad_cloud.write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(InputError) as e:
        read_capture(image=bad_img, cloud=bad_cloud, calib=d / "calib.json")
    assert e.value.path is not None and str(e.value.path).endswith("bad.png")
    with pytest.raises(InputError) as e:
        read_capture(image=d / "image.png", cloud=bad_cloud, calib=d / "calib.json")
    assert str(e.value.path).endswith("bad.ply")
    cap = read_capture(d)
    assert np.array_equal(cap.image, read_image(d / "image.png"))
    assert np.array_equal(cap.cloud.points_mm, read_cloud(d / "cloud.ply").points_mm)
