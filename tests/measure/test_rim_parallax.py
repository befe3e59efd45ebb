"""A back-lit through-hole seen nearly along its axis: the bright aperture is bounded by the bottom rim
(``s (R + (c - F) . u)`` inside the top rim) and must not be reported as the top rim (rim_parallax)."""

import functools

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part
from fusedge.measure import rim_parallax
from fusedge.measure.config import MeasureConfig
from fusedge.measure.rim_parallax import bottom_rim_offset, parallax_doubts, top_rim_outside
from fusedge.sim.plate import simulate_plate

H_MM, T_MM, R_MM, SCALE = 135.0, 2.0, 3.735, 0.02  # camera height, plate, hole radius, mm per px


def _rims(foot, n=1440):
    """Edge points (plane mm) of a back-lit hole centred at 0 seen from the camera foot ``foot``: the
    bright aperture's boundary (the inner of the two rims in each direction: brighter inside) and the
    top rim where it stands 2 px or more outside the bottom rim (the top against a dark wall: brighter
    outside). Returns the points, their sign (+1 brighter outside) and the bottom rim's circle."""
    s = T_MM / (H_MM + T_MM)
    cB, RB = s * np.asarray(foot, float), R_MM * (1 - s)
    th = np.linspace(-np.pi, np.pi, n, endpoint=False)
    u = np.column_stack([np.cos(th), np.sin(th)])
    g = s * (R_MM - u @ np.asarray(foot, float))  # the bottom rim's offset inside the top rim along u
    # (to first order in s: the bottom rim's radial distance from the top rim's centre is R - g)
    aperture = (R_MM - np.maximum(g, 0.0))[:, None] * u
    top = R_MM * u[g >= 2 * SCALE]
    return np.vstack([aperture, top]), np.r_[-np.ones(n), np.ones(len(top))], (cB, RB)


@pytest.mark.parametrize("foot", [(1.0, 0.5), (5.0, -2.0)])
def test_top_rim_outside_finds_the_top_rim_of_a_bottom_rim(foot):
    # The camera's foot inside the hole (the whole aperture is the bottom rim) and outside it (a part).
    ab, sign, (cB, RB) = _rims(foot)
    for t in (None, T_MM):
        got = top_rim_outside(ab, np.ones(len(ab), bool), sign, cB, RB, np.asarray(foot), H_MM, SCALE, t)
        assert got is not None
        # a seed for the rim's refit: within the 1 px band its edge points are counted in
        assert np.hypot(*got["center_ab_mm"]) < SCALE
        assert abs(got["radius_mm"] - R_MM) < SCALE
        assert abs(got["thickness_mm"] / T_MM - 1) < 0.1
        assert got["positive_fraction"] == 1.0


def test_top_rim_outside_needs_the_top_rim_and_one_polarity():
    foot = np.array([1.0, 0.5])
    ab, sign, (cB, RB) = _rims(foot)
    keep = np.ones(len(ab), bool)
    ap = sign < 0
    # the aperture alone (a wall as bright as the top: no top rim outside it)
    assert top_rim_outside(ab[ap], keep[ap], sign[ap], cB, RB, foot, H_MM, SCALE, None) is None
    # the outer edge's signs mixed (texture), not a rim against a wall
    mixed = sign.copy()
    mixed[np.flatnonzero(~ap)[::2]] = -1
    assert top_rim_outside(ab, keep, mixed, cB, RB, foot, H_MM, SCALE, None) is None


def test_bottom_rim_offset_against_the_parallax():
    # the camera's foot at the centre: s R / scale px all round
    o = bottom_rim_offset(np.zeros(2), R_MM, np.zeros(2), H_MM, SCALE, T_MM)
    s = T_MM / (H_MM + T_MM)
    assert o["mean_px"] == pytest.approx(s * R_MM / SCALE, rel=1e-12)
    assert o["max_px"] == pytest.approx(s * R_MM / SCALE, rel=1e-12)
    assert o["px_per_mm"] == pytest.approx(R_MM / (H_MM * SCALE), rel=1e-12)
    # far outside the hole: the mean of the positive part of s (R + D cos) / scale
    D = 20.0
    o = bottom_rim_offset(np.zeros(2), R_MM, np.array([D, 0.0]), H_MM, SCALE, T_MM, n_sec=3600)
    a = np.arccos(R_MM / D)  # the directions where R - D cos > 0 ... their mean: (R (pi - a) + D sin a) / pi
    assert o["mean_px"] == pytest.approx(s * (R_MM * (np.pi - a) + D * np.sin(a)) / np.pi / SCALE, rel=1e-3)


def test_parallax_doubts_name_the_cause():
    par = {"bright_aperture": True, "top_rim_outside": None, "px_per_mm": 1.4, "mean_px": None, "max_px": None,
           "thickness_mm": None}
    (why,) = parallax_doubts(par, None, None)
    assert "bottom rim" in why and "1.4 px per mm" in why and "thickness is unknown" in why
    assert parallax_doubts(dict(par, mean_px=2.6, max_px=2.8, thickness_mm=2.0), None, None)[0].count("2.6 px") == 1
    assert parallax_doubts(dict(par, mean_px=0.1, max_px=0.2, thickness_mm=0.1), None, None) == []
    assert parallax_doubts(par, {"thickness_mm": 2.0}, None) == []  # the wall's far rim shows inside: the top rim
    assert parallax_doubts(dict(par, bright_aperture=False), None, None) == []
    # the threshold is MeasureConfig's parallax_doubt_px (default 0.3 px): a user's 3 px lets 2.6 px pass
    assert MeasureConfig().parallax_doubt_px == rim_parallax.PARALLAX_DOUBT_PX
    assert parallax_doubts(dict(par, mean_px=2.6, max_px=2.8, thickness_mm=2.0), None, None, 3.0) == []


def test_dark_wall_doubts_threshold_is_the_setting():
    par = {"max_px": 3.0, "thickness_mm": 2.0,
           "dark_wall_pull": {"mean_pull_px": 0.2, "max_pull_px": 0.5, "wall_level": "black (no strip wide enough)"}}
    assert MeasureConfig().pull_doubt_px == rim_parallax.PULL_DOUBT_PX == 0.15
    (why,) = rim_parallax.dark_wall_doubts(par, MeasureConfig().pull_doubt_px)
    assert "0.20 px outward" in why and "up to 0.5 px" in why
    assert rim_parallax.dark_wall_doubts(par, 0.25) == []


@functools.lru_cache(maxsize=None)
def _measured(seed, background, tilt):
    s = simulate_plate(seed, texture="plain", image_size=(640, 480), background=background, backlight=True,
                       camera_tilt_deg=tilt)
    return s, measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))


@pytest.mark.parametrize("seed, background, tilt", [(700, "table", 0.0), (701, "void", 2.0), (706, "void", 0.0)])
def test_back_lit_low_tilt_holes_right_or_doubtful(seed, background, tilt):
    # Before rim_parallax: 700 table 0 deg, -30 / -54 um with verdict ok (the apertures taken for the top
    # rims); 701 void 2 deg, +20.7 um ok (a dark wall strip pushing the rim outward); 706 void 0 deg, +10.8 ok.
    s, m = _measured(seed, background, tilt)
    assert len(m.holes) == len(s.truth["holes"])
    for th in s.truth["holes"]:
        c = np.asarray(th["center_mm"], float)
        h = min(m.holes, key=lambda x: np.linalg.norm(np.asarray(x.center_mm) - c))
        err = h.diameter_mm - th["diameter_mm"]
        if h.verdict == "ok":
            assert abs(err) < 0.005, (seed, err)
        elif abs(err) >= 0.005:
            assert any(w.startswith("back-lit through-hole") for w in h.quality["doubtful_because"]), \
                h.quality["doubtful_because"]
