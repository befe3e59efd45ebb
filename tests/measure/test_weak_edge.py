"""A boundary whose contrast is a few times the image noise is doubtful, naming the cause: on an
independent renderer's scene (benchmarks/measure_independent.py scene 15, a table as bright as the top)
such an edge was 10-12 um off with verdict ok."""

import functools

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part


@functools.lru_cache(maxsize=None)
def _measured(level: float, texture: str):
    from fusedge.sim.plate import simulate_plate

    s = simulate_plate(3, texture=texture, image_size=(800, 600), background="table", background_level=level,
                       side_face="hidden")
    return s, measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))


def _cd_errors(s, m):
    return [c["distance_mm"] - t["distance_mm"] for c, t in zip(m.critical_dimensions, s.truth["critical_dimensions"])]


def test_boundary_against_a_table_as_bright_as_the_top_is_doubtful():
    s, m = _measured(0.95, "plain")
    (ln,) = m.lines
    q = ln.quality
    assert q["expected_edge_noise_px"] > MeasureConfig().max_expected_edge_noise_px
    assert ln.verdict == "doubtful"
    assert any(r.startswith("weak edge: its contrast is") for r in q["doubtful_because"])
    assert all(c["verdict"] == "doubtful" for c in m.critical_dimensions)
    assert np.all(np.abs(_cd_errors(s, m)) < 0.006)  # (still measured: the doubt is about trust, not the number)


def test_a_strong_boundary_is_not_called_weak():
    s, m = _measured(0.9, "fibre")
    (ln,) = m.lines
    assert ln.quality["expected_edge_noise_px"] < 0.15
    assert not any(r.startswith("weak edge") for r in ln.quality["doubtful_because"])
    assert np.all(np.abs(_cd_errors(s, m)) < 0.006)


@pytest.mark.parametrize("bound, doubtful", [(0.3, True), (1.0, False)])
def test_the_bound_is_a_setting(bound, doubtful):
    s = _measured(0.95, "plain")[0]
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib), config=MeasureConfig(max_expected_edge_noise_px=bound))
    assert any(r.startswith("weak edge") for r in m.lines[0].quality["doubtful_because"]) is doubtful
