"""The public API: `import fusedge` is cheap, the doctests run, the API and the jobs give the same numbers."""

import doctest
import importlib
import json
import re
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


def _one_period(tmp_path, shape=(120, 160), period_px=16.0, n=4):
    """N frames of one fringe period over a dome (8-bit, 1 GL noise) written as f_K.png; the true phase."""
    import cv2

    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    phi = 2 * np.pi * xx / period_px + 6.0 * np.exp(-((xx - shape[1] / 2) ** 2 + (yy - shape[0] / 2) ** 2) / 1800.0)
    rng = np.random.default_rng(1)
    frames = np.stack([120 + 80 * np.cos(phi - 2 * np.pi * k / n) + rng.normal(0, 1, shape)
                       for k in range(n)]).round().clip(0, 255).astype(np.uint8)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"f_{k}.png"), f)
    return frames, phi


def test_api_relative_fringe_equals_the_command(tmp_path, cli):
    """fusedge.reconstruct_fringe_relative (arrays, or the files by pattern) gives what
    `fusedge reconstruct fringe DIR --frames PATTERN` writes, bit for bit."""
    import tifffile

    frames, phi = _one_period(tmp_path)
    code, out, err = cli("reconstruct", "fringe", tmp_path, "--frames", "f_*.png", "--out", tmp_path / "o", "--json")
    assert code == 0, err
    by_files = fusedge.reconstruct_fringe_relative(frames_dir=tmp_path, pattern="f_*.png")
    by_arrays = fusedge.reconstruct_fringe_relative(frames, saturation_level=255)
    for name, attr in (("phase_wrapped", "wrapped"), ("phase_unwrapped", "unwrapped"),
                       ("relative_height", "relative"), ("phase_sigma", "phase_sigma")):
        written = tifffile.imread(tmp_path / "o" / f"{name}.tiff")
        assert np.array_equal(getattr(by_files, attr), written, equal_nan=True), name
        assert np.array_equal(getattr(by_arrays, attr), written, equal_nan=True), name
    assert by_files.stats["n_pixels"] == json.loads(out)["stats"]["n_pixels"]
    # the phase itself: one region, the true phase minus a constant (one multiple of 2 pi)
    assert by_files.stats["n_regions"] == 1 and by_files.mask.mean() > 0.99
    d = (by_files.unwrapped - phi)[by_files.mask]
    assert np.abs(d - np.median(d)).max() < 0.1  # rad; the noise 0.009 rms
    with pytest.raises(InputError, match="frames_dir"):
        fusedge.reconstruct_fringe_relative()


def test_api_relative_fringe_16_bit_files_as_the_command(tmp_path, cli):
    """16-bit frames: the API reads them as the command does (saturation 65535, --min-modulation on the
    8-bit scale x 257), so both give the same phase, and the same as the 8-bit frames' (x 257 scales
    the sums alike)."""
    import cv2
    import tifffile

    frames, _ = _one_period(tmp_path)
    d16 = tmp_path / "d16"
    d16.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(d16 / f"f_{k}.png"), f.astype(np.uint16) * 257)
    code, out, err = cli("reconstruct", "fringe", d16, "--frames", "f_*.png", "--out", tmp_path / "o16")
    assert code == 0, err
    rel16 = fusedge.reconstruct_fringe_relative(frames_dir=d16, pattern="f_*.png")
    assert np.array_equal(rel16.unwrapped, tifffile.imread(tmp_path / "o16" / "phase_unwrapped.tiff"), equal_nan=True)
    rel8 = fusedge.reconstruct_fringe_relative(frames, saturation_level=255)
    assert np.array_equal(rel16.mask, rel8.mask)
    np.testing.assert_allclose(rel16.unwrapped[rel16.mask], rel8.unwrapped[rel8.mask], atol=1e-4)


def test_api_relative_fringe_on_the_real_lens_captures(shared_data):
    """The real 4-step JPEG captures of a lens (../shared/data/fpp_lens_4step): the dome the command
    gives (docs/reconstruct.md: relative height -29.53 .. 18.50 rad over one region, 92.3 % of the crop)."""
    rel = fusedge.reconstruct_fringe_relative(frames_dir=shared_data / "fpp_lens_4step", pattern="lens_crop_*.jpg")
    assert rel.stats["n_regions"] == 1 and 0.90 < rel.stats["valid_fraction"] < 0.95  # measured 0.923
    lo, hi = float(np.nanmin(rel.relative)), float(np.nanmax(rel.relative))
    assert abs(lo + 29.53) < 0.1 and abs(hi - 18.50) < 0.1, (lo, hi)


@pytest.mark.parametrize("bad, why", [
    (lambda f: f[0], "got shape (120, 160)"),                       # one frame, no stack
    (lambda f: f[:2], "N >= 3"),                                    # two frames
    (lambda f: f[:, :0], "got shape (4, 0, 160)"),                  # an empty image
    (lambda f: [[1, 2], [3]], "ragged"),
    (lambda f: f.astype(complex), "real grey levels"),
    (lambda f: f > 100, "real grey levels"),                        # boolean
    (lambda f: np.where(np.arange(160) % 7 == 0, np.nan, f.astype(np.float32)), "not finite"),
])
def test_api_relative_fringe_refuses_bad_frames_naming_them(tmp_path, bad, why):
    """Bad `frames` are an InputError naming the argument (no traceback from deep inside, no result):
    frames with NaN among them would state a phase noise of 0 (the rounding floor unseen) where
    their error is the rounding's 0.003 rad."""
    frames, _ = _one_period(tmp_path)
    with pytest.raises(InputError, match=re.escape(why)) as e:
        fusedge.reconstruct_fringe_relative(bad(frames), saturation_level=255)
    assert str(e.value).startswith("frames: ")


@pytest.mark.parametrize("option, value, why", [
    ("edge_px", 1.5, "`edge_px` must be an integer >= 0 and <= 100 px"),     # was a TypeError from np.ones
    ("edge_px", -1, "`edge_px` must be an integer"),                          # was taken as 0
    ("min_modulation", float("nan"), "`min_modulation` must be a number >= 0"),  # was 'below nan GL', exit 3
    ("gamma", 0.0, "`gamma` must be a number > 0 and <= 10"),
    ("saturation_level", -5, "`saturation_level` must be a number > 0"),
    ("max_curvature_rad", 0, "`max_curvature_rad` must be a number > 0"),
    ("min_region_px", 0, "`min_region_px` must be an integer >= 1"),
    ("min_modulaton", 6.0, "unknown option `min_modulaton`"),                # was Python's TypeError
])
def test_api_relative_fringe_checks_its_options_as_the_command(tmp_path, option, value, why):
    """The API's options are checked as the command's flags are (fusedge.validate.number's bounds):
    an InputError naming the option, not a traceback or a result read from a bad setting."""
    frames, _ = _one_period(tmp_path)
    with pytest.raises(InputError, match=re.escape(why)):
        fusedge.reconstruct_fringe_relative(frames, **{option: value})


@pytest.mark.parametrize("option, value, why", [
    ("max_order_residual", 0.6, "`max_order_residual` must be a number > 0 and <= 0.5 fringe orders"),
    ("edge_px", "1", "`edge_px` must be an integer"),
    ("joint_fit", "yes", "`joint_fit` must be True or False"),
    ("gamma", 2.2, "unknown option `gamma`"),                                 # (FRINGE.json gives the gamma)
])
def test_api_fringe_checks_its_options_as_the_command(option, value, why):
    from fusedge.sim.fringe import simulate_fringe

    sim = simulate_fringe(2, image_size=(160, 120), mm_per_px=0.2)
    stacks = {}
    for f in sim.calibration["frames"]:
        stacks.setdefault(f["period_px"], []).append(sim.frames[f["file"]])
    with pytest.raises(InputError, match=re.escape(why)):
        fusedge.reconstruct_fringe({p: np.stack(v) for p, v in stacks.items()}, sim.calibration, **{option: value})


def test_api_fringe_refuses_stacks_that_are_no_dict_of_frames():
    # (were tracebacks: ValueError 'truth value of an array ... ambiguous', and numpy's inhomogeneous shape)
    from fusedge.sim.fringe import simulate_fringe

    sim = simulate_fringe(2, image_size=(160, 120), mm_per_px=0.2)
    stacks = {}
    for f in sim.calibration["frames"]:
        stacks.setdefault(f["period_px"], []).append(sim.frames[f["file"]])
    with pytest.raises(InputError, match=re.escape("stacks: must be a dict {period_px: (N, H, W) frames}, got list")):
        fusedge.reconstruct_fringe([np.stack(v) for v in stacks.values()], sim.calibration)
    p = sorted(stacks)[0]
    with pytest.raises(InputError, match=re.escape(f"stacks[{p!r}]: must be an (N, H, W) array of frames")):
        fusedge.reconstruct_fringe({**stacks, p: [[1, 2], [3]]}, sim.calibration)
