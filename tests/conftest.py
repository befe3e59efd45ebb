"""Shared fixtures."""

import functools
import os

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
#: The real captured data: ../shared/data beside the repository, or $FUSEDGE_SHARED_DIR/data (a git
#: worktree elsewhere). Tests that need it take the ``shared_data`` fixture and skip, saying so, without it.
SHARED_DATA = (Path(os.environ["FUSEDGE_SHARED_DIR"]) / "data" if os.environ.get("FUSEDGE_SHARED_DIR")
               else REPO / ".." / "shared" / "data").resolve()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (../shared/data beside the repository; "
                    "or set FUSEDGE_SHARED_DIR to the folder holding data/)")
    return SHARED_DATA


@pytest.fixture
def cli(capsys):
    """Run the CLI in-process: returns (exit_code, stdout, stderr)."""
    from fusedge.cli.app import run

    def _run(*args):
        code = run([str(a) for a in args])
        out = capsys.readouterr()
        return code, out.out, out.err

    return _run


# --- plate scenes (the simulator is the ground truth of the measurement tests) -----------------------
@functools.lru_cache(maxsize=None)
def plate_scene(seed: int, texture: str, size=(800, 600), noise_seed=None):
    from fusedge.sim.plate import simulate_plate

    return simulate_plate(seed, texture=texture, image_size=size, noise_seed=noise_seed)


def truth_errors(scene, m):
    """(diameter errors mm, centre errors mm, CD errors mm, n truth holes found)."""
    tr = scene.truth
    d_err, c_err, cd_err, found = [], [], [], 0
    for i, h in enumerate(tr["holes"]):
        c = np.asarray(h["center_mm"], float)
        dist = [np.linalg.norm(x.center_mm - c) for x in m.holes]
        if not dist or min(dist) > 0.3:
            continue
        k = int(np.argmin(dist))
        found += 1
        d_err.append(m.holes[k].diameter_mm - h["diameter_mm"])
        c_err.append(min(dist))
        for cd in tr["critical_dimensions"]:
            if cd["hole"] == i:
                mc = [x for x in m.critical_dimensions if x["hole"] == k and x["line"] == 0]
                if mc:
                    cd_err.append(mc[0]["distance_mm"] - cd["distance_mm"])
    return np.array(d_err), np.array(c_err), np.array(cd_err), found



@pytest.fixture
def plate(request):
    """``plate(seed, texture, size=(800, 600), noise_seed=None)`` -> cached PlateScene."""
    return plate_scene


@pytest.fixture
def errors_vs_truth():
    return truth_errors


def block_cloud_scene(seed: int = 7):
    """The block as a height-map cloud (0.5 mm grid) seen by a camera 10 m above it (1 px ~ 1 mm on the
    top face), and the block scene's intensity image: (geometry, scene, cloud (N, 3) mm, Camera)."""
    from fusedge.geometry.camera import Camera
    from fusedge.sim.block import make_block, render_block_scene

    g = make_block(seed)
    s = render_block_scene(g, seed=seed)
    X, Y = np.meshgrid(np.arange(-20, 145, 0.5), np.arange(-20, 148, 0.5))
    xy = np.column_stack([X.ravel(), Y.ravel()])
    f = 10000.0 - g.height_mm
    R = np.diag([1.0, -1.0, -1.0])
    cam = Camera.create(np.array([[f, 0, 90.0], [0, f, 90.0], [0, 0, 1]]), [], R,
                        -R @ np.array([61.0, 62.0, 10000.0]), (190, 190))
    return g, s, np.column_stack([xy, g.height_at(xy)]), cam


@pytest.fixture(scope="session")
def block_cloud():
    """``block_cloud(seed=7)`` -> :func:`block_cloud_scene`."""
    return block_cloud_scene


@pytest.fixture
def scene_camera():
    from fusedge.io.calibration import camera_from_dict

    return lambda scene: camera_from_dict(scene.calib)
