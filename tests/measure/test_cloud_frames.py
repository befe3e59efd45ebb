"""A cloud whose z axis points towards the camera (a profiler's height map, z up) is measured as the
same part: the calibration tells which side the camera is on (found by an independent renderer,
benchmarks/measure_independent.py: such clouds over a table were refused, 'no hole found')."""

import functools

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part

F = np.diag([1.0, -1.0, -1.0])  # the sensor frame turned 180 deg about x: z up, towards the camera


@functools.lru_cache(maxsize=None)
def _table_plate():
    from fusedge.sim.plate import simulate_plate

    return simulate_plate(3, texture="plain", image_size=(800, 600), background="table")


@pytest.fixture(scope="module")
def both():
    s = _table_plate()
    cam = camera_from_dict(s.calib)
    z_away = measure_part(s.image, s.cloud_mm, cam)
    # the same cloud and camera written in the turned frame: X' = F X, X_cam = (R F) X' + t
    z_up = measure_part(s.image, s.cloud_mm @ F, camera_from_dict(dict(s.calib, R=(np.asarray(s.calib["R"]) @ F).tolist())))
    return s, z_away, z_up


def test_z_up_cloud_over_a_table_measures_every_hole_against_truth(both, errors_vs_truth):
    s, _, m = both
    truth = dict(s.truth, holes=[dict(h, center_mm=(F @ np.asarray(h["center_mm"])).tolist()) for h in s.truth["holes"]])
    d_err, c_err, cd_err, found = errors_vs_truth(type("S", (), {"truth": truth})(), m)
    assert found == len(s.truth["holes"]) >= 1
    assert np.all(np.abs(d_err) < 0.006) and np.all(np.abs(cd_err) < 0.006), (d_err, cd_err)
    assert np.all(np.asarray(c_err) < 0.006)
    assert any("towards the camera" in n for n in m.notes)


def test_z_up_results_are_the_z_away_results_in_the_turned_frame(both):
    _, a, b = both
    # sign flips are exact: the same numbers, the 3-D ones turned
    assert [h.diameter_mm for h in b.holes] == [h.diameter_mm for h in a.holes]
    for ha, hb in zip(a.holes, b.holes):
        np.testing.assert_array_equal(hb.center_mm, F @ ha.center_mm)
    for la, lb in zip(a.lines, b.lines):
        np.testing.assert_array_equal(lb.point_mm, F @ la.point_mm)
        np.testing.assert_array_equal(lb.direction, F @ la.direction)
    np.testing.assert_array_equal(b.plane["normal"], F @ np.asarray(a.plane["normal"]))
    assert [c["distance_mm"] for c in b.critical_dimensions] == [c["distance_mm"] for c in a.critical_dimensions]
    assert not any("towards the camera" in n for n in a.notes)
