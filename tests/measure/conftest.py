"""Cached small plate scenes for the measurement tests (the simulator is the ground truth)."""

import functools

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict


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
def scene_camera():
    def _f(scene):
        return camera_from_dict(scene.calib)
    return _f
