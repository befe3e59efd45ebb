"""A weak edge (contrast a few times the image noise: expected edge noise above
`max_expected_edge_noise_px`, 0.3 px) is doubtful when its own expanded uncertainty U = 2 u exceeds
`max_ok_expanded_u_mm` (10 um), naming the weak edge.  On an independent renderer's scene
(benchmarks/measure_independent.py scene 15, a table as bright as the top) such a boundary was 10-12 um
off with verdict ok; it states U = 30 um (texture pulls the weak edge: fit rms 1.24 px) and is doubtful.
The same set-up on our simulator is right to 0.3 um and states U ~ 1 um: ok (the bound alone called it
doubtful before).  `expanded_u_rule = "all"` holds every feature to the U bound."""

import functools

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part


@functools.lru_cache(maxsize=None)
def _scene(level: float, texture: str):
    from fusedge.sim.plate import simulate_plate

    return simulate_plate(3, texture=texture, image_size=(800, 600), background="table", background_level=level,
                          side_face="hidden")


@functools.lru_cache(maxsize=None)
def _measured(level: float, texture: str, **settings):
    s = _scene(level, texture)
    return s, measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib), config=MeasureConfig(**settings))


def _cd_errors(s, m):
    return [c["distance_mm"] - t["distance_mm"] for c, t in zip(m.critical_dimensions, s.truth["critical_dimensions"])]


def _u_reasons(feature_quality):
    return [r for r in feature_quality["doubtful_because"] if "expanded uncertainty" in r]


@pytest.mark.parametrize("level", [0.95, 1.0])
def test_weak_boundary_whose_uncertainty_covers_it_is_ok(level):
    """A table at 0.95-1.0 of the top's level: a weak edge (expected noise 0.39-0.59 px), right to 6 um
    (measured 0.2-0.3), its U within the 10 um bound (measured 0.8-1.2 um): verdict ok."""
    s, m = _measured(level, "plain")
    (ln,) = m.lines
    assert ln.quality["expected_edge_noise_px"] > MeasureConfig().max_expected_edge_noise_px
    assert ln.uncertainty["offset"]["U_mm"] <= MeasureConfig().max_ok_expanded_u_mm
    assert ln.verdict == "ok", ln.quality["doubtful_because"]
    assert np.all(np.abs(_cd_errors(s, m)) < 0.006)


def test_weak_boundary_beyond_the_bound_is_doubtful_naming_the_weak_edge():
    """The same boundary held to a bound below its U (0.5 um): doubtful, the reason naming the weak edge's
    contrast, U, the bound and the budget's largest term; its CDs too."""
    s, m = _measured(0.95, "plain", max_ok_expanded_u_mm=0.0005)
    (ln,) = m.lines
    (r,) = _u_reasons(ln.quality)
    U = ln.uncertainty["offset"]["U_mm"]
    assert r.startswith("weak edge: its contrast is") and f"U = {1e3 * U:.1f} um (k = 2) exceeds 0.5 um" in r
    assert ln.verdict == "doubtful"
    assert all(c["verdict"] == "doubtful" for c in m.critical_dimensions)
    # an edge is weak above max_expected_edge_noise_px: raised above this one's, it is held to nothing
    m2 = _measured(0.95, "plain", max_ok_expanded_u_mm=0.0005, max_expected_edge_noise_px=1.0)[1]
    assert not _u_reasons(m2.lines[0].quality)


def test_a_strong_boundary_is_held_to_the_bound_only_under_rule_all():
    s, m = _measured(0.9, "fibre", max_ok_expanded_u_mm=1e-5)
    (ln,) = m.lines
    assert ln.quality["expected_edge_noise_px"] < 0.15
    assert not _u_reasons(ln.quality) and not any("weak edge" in r for r in ln.quality["doubtful_because"])
    assert np.all(np.abs(_cd_errors(s, m)) < 0.006)
    m_all = _measured(0.9, "fibre", max_ok_expanded_u_mm=1e-5, expanded_u_rule="all")[1]
    (r,) = _u_reasons(m_all.lines[0].quality)
    assert r.startswith("the boundary's offset's expanded uncertainty U = ")
    assert all(h.verdict == "doubtful" and _u_reasons(h.quality) for h in m_all.holes)
    assert all(any("CD's expanded uncertainty" in r for r in c["doubtful_because"]) for c in m_all.critical_dimensions)
