import json

import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.io.calibration import (
    camera_from_dict, check_cloud_projects, check_image_fits, read_calibration, write_calibration,
)

GOOD = {"image_size": [640, 480], "K": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
        "dist": [-0.1, 0.01, 0, 0, 0], "R": np.eye(3).tolist(), "t": [0, 0, 0]}


def test_round_trip(tmp_path):
    p = tmp_path / "calib.json"
    p.write_text(json.dumps(GOOD))
    cam = read_calibration(p)
    assert cam.image_size == (640, 480) and cam.dist[0] == -0.1
    write_calibration(tmp_path / "again.json", cam)
    cam2 = read_calibration(tmp_path / "again.json")
    np.testing.assert_array_equal(cam2.K, cam.K)


def test_short_dist_and_P_form():
    cam = camera_from_dict({**GOOD, "dist": [-0.2]})
    assert cam.dist.tolist() == [-0.2, 0, 0, 0, 0]
    P = np.array(GOOD["K"]) @ np.c_[np.eye(3), [1.0, 2.0, 100.0]]
    cam = camera_from_dict({"P": P.tolist()})
    X = np.array([[3.0, -4.0, 50.0]])
    h = P @ np.r_[X[0], 1]
    np.testing.assert_allclose(cam.project(X)[0], h[:2] / h[2], atol=1e-9)


@pytest.mark.parametrize("patch, match", [
    ({"K": [[1, 0], [0, 1]]}, "K"),
    ({"K": [[800, 0, 320], [0, 800, float("nan")], [0, 0, 1]]}, "NaN"),
    ({"dist": [0, 0, 0, 0, 0, 0]}, "dist"),
    ({"R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "rotation"),
    ({"t": [0, 0]}, "t"),
    ({"image_size": [640]}, "image_size"),
    ({"image_size": [640, -1]}, "image_size"),
    ({"P": [[1, 2, 3]]}, "P"),
])
def test_invalid(tmp_path, patch, match):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({**GOOD, **patch}))
    with pytest.raises(InputError, match=match) as e:
        read_calibration(p)
    assert "bad.json" in str(e.value) and "\n" not in str(e.value)


def test_missing_and_malformed(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_calibration(tmp_path / "nope.json")
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="invalid JSON"):
        read_calibration(p)
    p.write_text(json.dumps({"K": GOOD["K"]}))
    with pytest.raises(InputError, match="image_size"):
        read_calibration(p)


def test_cloud_and_image_checks():
    cam = camera_from_dict(GOOD)
    in_view = np.column_stack([np.linspace(-20, 20, 50), np.zeros(50), np.full(50, 100.0)])
    assert check_cloud_projects(cam, in_view) == 1.0
    with pytest.raises(InputError, match="does not fit"):
        check_cloud_projects(cam, in_view + [0, 0, -200.0], "calib.json")  # behind the camera
    with pytest.raises(InputError, match="does not fit"):
        check_cloud_projects(cam, in_view + [500.0, 0, 0])  # beside the image
    check_image_fits(cam, (480, 640))
    with pytest.raises(InputError, match="640 x 480"):
        check_image_fits(cam, (600, 800), "img.png")
