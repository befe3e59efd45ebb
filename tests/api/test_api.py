"""The public API: `import fusedge` is cheap, the doctests run, the API and the jobs give the same numbers."""

import doctest
import importlib
import json
import subprocess
import sys

import numpy as np
import pytest

import fusedge
from fusedge.errors import InputError, NothingFoundError

DOCTEST_MODULES = ["fusedge.api", "fusedge.io.capture", "fusedge.jobs.measure"]


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_doctests(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert res.attempted > 0, f"{name} has no examples"
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples of {name} failed (run python -m doctest -v)"


def test_import_fusedge_is_cheap():
    code = ("import sys, fusedge; heavy = [m for m in ('numpy', 'cv2', 'scipy', 'typer', 'matplotlib', 'skimage', "
            "'trimesh') if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"import fusedge loaded {out}"


def test_measuring_path_keeps_plotting_and_meshing_libraries_out(tmp_path):
    """`fusedge measure` (the CLI's measure job, overlay and exports included, no recipe) imports no
    matplotlib, scikit-image, trimesh or SciPy (each costs more than the measurement)."""
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    write_plate_scene(simulate_plate(3, texture="plain", image_size=(400, 300)), tmp_path / "s")
    s = tmp_path / "s"
    code = ("import sys; from fusedge.cli.app import run; "
            f"rc = run(['measure', '--image', r'{s / 'image.png'}', '--cloud', r'{s / 'cloud.ply'}', "
            f"'--calib', r'{s / 'calib.json'}', '--out', r'{tmp_path / 'o'}']); "
            "print(rc, ','.join(m for m in ('matplotlib', 'skimage', 'trimesh', 'scipy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "0", out


def test_public_names_resolve():
    for name in fusedge.__all__:
        assert getattr(fusedge, name) is not None
    assert callable(fusedge.measure) and callable(fusedge.fuse) and callable(fusedge.sim.plate)
    # the callable packages are still the packages
    from fusedge.measure.pipeline import measure_part
    from fusedge.sim.plate import simulate_plate

    assert fusedge.measure.pipeline.measure_part is measure_part
    assert fusedge.sim.plate.simulate_plate is simulate_plate
    with pytest.raises(AttributeError):
        fusedge.no_such_thing  # noqa: B018


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("api")
    scene = fusedge.sim.plate(3, texture="plain", image_size=(800, 600))
    files = fusedge.sim.write_plate(scene, d)
    return scene, files


def test_api_equals_the_job(capture):
    """fusedge.measure on the arrays read_capture gives == the measure job on the files, to the bit."""
    scene, files = capture
    cap = fusedge.read_capture(files["image"].parent)
    m = fusedge.measure(cap.image, cap.cloud, cap.camera)
    r = fusedge.measure_files(files["image"], files["cloud"], files["calib"])
    a, b = m.to_dict(), r
    for key in ("holes", "lines", "critical_dimensions", "plane"):
        assert json.dumps(a[key], default=np.ndarray.tolist) == json.dumps(b[key], default=np.ndarray.tolist), key
    # and against the truth
    assert abs(m.holes[0].diameter_mm - scene.truth["holes"][0]["diameter_mm"]) < 0.002
    assert abs(m.critical_dimensions[0]["distance_mm"] - scene.truth["critical_dimensions"][0]["distance_mm"]) < 0.004


def test_api_measure_refuses_with_reasons(capture):
    scene, _ = capture
    with pytest.raises(InputError, match="camera: must be a Camera"):
        fusedge.measure(scene.image, scene.cloud_mm, 42)
    with pytest.raises(InputError, match="calibration is for a 800 x 600 image"):
        fusedge.measure(scene.image[:500], scene.cloud_mm, scene.calib)
    with pytest.raises(InputError, match=r"cloud: the cloud spans .*metres\? use `cloud_scale=1000`"):
        fusedge.measure(scene.image, scene.cloud_mm / 1000, scene.calib)
    with pytest.raises(InputError, match="unknown setting"):
        fusedge.measure(scene.image, scene.cloud_mm, scene.calib, no_such_setting=1)
    # a plane without holes over the cloud's extent (the top plane, as densely sampled): nothing to measure
    n, d = np.asarray(scene.truth["top_plane"]["normal"], float), float(scene.truth["top_plane"]["d_mm"])
    u = np.cross(n, [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    ab = scene.cloud_mm @ np.c_[u, v]
    rng = np.random.default_rng(0)
    ab = rng.uniform(ab.min(0), ab.max(0), (len(ab), 2))
    flat = ab[:, :1] * u + ab[:, 1:] * v + d * n
    with pytest.raises(NothingFoundError, match="no hole found"):
        fusedge.measure(scene.image, flat, scene.calib)


def test_api_fuse_cloud_and_camera(block_cloud):
    """fusedge.fuse with a cloud and a projection: the block's corners land within the issue's 1.5 px."""
    g, s, cloud, cam = block_cloud(7)
    res = fusedge.fuse(cloud, s.intensity, camera={"P": cam.P.tolist(), "image_size": [190, 190]})
    top = np.column_stack([s.corners_mm, np.full(len(s.corners_mm), g.height_mm)])
    p = np.c_[cam.project(top), np.ones(len(top))] @ np.asarray(res.affine).T
    e = np.linalg.norm(p[:, :2] - s.corners_intensity_px, axis=1)
    assert np.median(e) <= 0.5 and e.max() <= 1.5
    assert res.to_dict()["schema_version"] == 1
