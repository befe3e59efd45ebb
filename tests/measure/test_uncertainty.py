"""The per-feature uncertainty budget (measure/uncertainty.py) and the ISO 14253-1 decisions made with it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fusedge.edges2d.subpixel import canny_subpixel
from fusedge.errors import InputError
from fusedge.io.calibration import camera_from_dict
from fusedge.measure import uncertainty as unc
from fusedge.measure.pipeline import measure_part
from fusedge.measure.recipe import evaluate_recipe, judge, parse_recipe
from fusedge.report.exports import recipe_lines
from fusedge.sim.plate import simulate_plate

RECIPE = '[[holes]]\nid = "H1"\ndiameter_mm = 2.0\ntolerance_mm = 0.02\n'


def _char():
    return parse_recipe(RECIPE).holes[0]


@pytest.mark.parametrize("measured, status", [
    (2.0150, "pass"),            # 2.0150 + 2 * 0.002 = 2.019 <= USL 2.02
    (2.0170, "indeterminate"),   # inside the limits but within U = 4 um of the upper one
    (2.0230, "indeterminate"),   # outside, but within U
    (2.0250, "fail"),            # beyond USL + U = 2.024
    (1.9750, "fail"),            # below LSL - U = 1.976
    (1.9850, "pass"),
])
def test_guard_band_decisions(measured, status):
    row = judge(_char(), measured, uncertainty_mm=0.002, quality="ok")
    assert row["status"] == status
    assert row["pass"] is (status == "pass")
    assert row["expanded_uncertainty_mm"] == pytest.approx(0.004)
    assert row["acceptance_mm"] == pytest.approx([1.984, 2.016])
    if status == "indeterminate":
        assert "not passed" in row["reason"] and "upper limit" in row["reason"]


def test_no_uncertainty_is_a_plain_comparison_and_large_u_is_doubtful():
    ch = _char()
    assert judge(ch, 2.0199)["status"] == "pass" and judge(ch, 2.0201)["status"] == "fail"
    # T = 40 um; u = 6 um > T / 8 = 5 um: the measurement cannot decide at this tolerance
    row = judge(ch, 2.0, uncertainty_mm=0.006, quality="ok")
    assert row["status"] == "doubtful" and "15 % of the tolerance zone" in row["reason"]
    assert judge(ch, 2.0, uncertainty_mm=0.0049, quality="ok")["status"] == "pass"
    # a doubtful quality verdict wins over a value inside the acceptance zone
    assert judge(ch, 2.0, uncertainty_mm=0.001, quality="doubtful")["status"] == "doubtful"


def test_decision_table_of_the_recipe():
    r = parse_recipe(RECIPE + "[decision]\nk = 3\nmax_u_fraction = 0.5\n")
    assert r.decision == {"k": 3.0, "max_u_fraction": 0.5}
    res = {"holes": [{"diameter_mm": 2.0145, "u_diameter_mm": 0.002, "sigma_diameter_mm": 1e-5, "verdict": "ok"}],
           "lines": [], "critical_dimensions": []}
    row = evaluate_recipe(r, res)["holes"][0]
    # k = 3: U = 6 um; 2.0145 + 0.006 > 2.02 -> indeterminate (with k = 2 it would pass)
    assert row["status"] == "indeterminate" and row["uncertainty_mm"] == 0.002
    assert evaluate_recipe(parse_recipe(RECIPE), res)["holes"][0]["status"] == "pass"
    text = "\n".join(recipe_lines(evaluate_recipe(r, res)))
    assert "INDETERMINATE (not passed)" in text and "U = 6.00 um" in text and "1 indeterminate" in text
    for bad, key in (("[decision]\nk = -1\n", "`k`"), ("[decision]\nmax_u_fraction = 0\n", "`max_u_fraction`"),
                     ("[decision]\nkk = 2\n", "unknown key `kk`")):
        with pytest.raises(InputError, match=key):
            parse_recipe(RECIPE + bad)


@pytest.mark.parametrize("blur", [0.8, 1.5])
def test_edge_blur_from_the_profile(blur):
    # A vertical step 60 -> 180 grey levels, supersampled then blurred: the total blur the detector's
    # gradient sees is sqrt(blur^2 + 1/12 (pixel) + smoothing^2).
    ss = 8
    x = (np.arange(64 * ss) + 0.5) / ss
    row = np.where(x < 31.3, 60.0, 180.0)
    big = np.tile(row, (48 * ss, 1))
    big = cv2.GaussianBlur(big, (0, 0), blur * ss)
    img = big.reshape(48, ss, 64, ss).mean(axis=(1, 3))
    e = canny_subpixel(img.astype(np.float32), sigma_px=1.0)
    S = unc.edge_blur_px(img, e.uv_px, e.normal, e.magnitude, 1.0)
    assert S == pytest.approx(np.sqrt(blur**2 + 1 / 12 + 1.0), rel=0.08)


def test_sector_sigma_sees_correlated_residuals():
    rng = np.random.default_rng(0)
    n, K = 720, 16
    sec = np.arange(n) * K // n
    iid = rng.normal(0, 1.0, n)
    s_iid, k_iid = unc._sector_sigma(iid, sec, K)
    assert k_iid == K and s_iid == pytest.approx(1 / np.sqrt(n), rel=0.5)  # independent: the KCR value
    # the same spread, but moving together over each sector (texture along the rim)
    corr = np.repeat(rng.normal(0, 1.0, K), n // K)
    s_corr, _ = unc._sector_sigma(corr, sec, K)
    assert s_corr > 3 / np.sqrt(n)
    assert s_corr == pytest.approx(np.std(corr[:: n // K], ddof=1) / np.sqrt(K), rel=1e-9)


def test_competing_edge_pull():
    # an edge 3 px away, full coverage, total blur 1.5 px: g exp(-g^2 / 2 S^2) = 3 exp(-2)
    assert unc._competing_px([{"offset_px": -3.0, "coverage": 1.0}], 1.5) == pytest.approx(3 * np.exp(-2))
    assert unc._competing_px([{"offset_px": 20.0, "coverage": 1.0}], 1.5) == 0.0


def test_budget_covers_the_error_on_a_small_capture():
    s = simulate_plate(2, texture="plain", image_size=(320, 240))
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    h, th = m.holes[0], s.truth["holes"][0]
    b = h.uncertainty["diameter"]
    assert h.u_diameter_mm >= h.sigma_diameter_mm
    assert b["u_mm"] == pytest.approx(np.sqrt(sum(v * v for v in b["terms_mm"].values())))
    assert set(b["terms_mm"]) == {"statistical", "texture", "edge_location", "curvature", "competing_edge", "wall", "plane",
                                  "calibration"}
    assert abs(h.diameter_mm - th["diameter_mm"]) <= 2 * h.u_diameter_mm
    cd, tcd = m.critical_dimensions[0], s.truth["critical_dimensions"][0]
    assert cd["u_mm"] >= cd["sigma_mm"]
    assert abs(cd["distance_mm"] - tcd["distance_mm"]) <= 2 * cd["u_mm"]
    d = m.to_dict()
    assert d["holes"][0]["u_diameter_mm"] == h.u_diameter_mm and d["critical_dimensions"][0]["uncertainty"]


@pytest.mark.parametrize("blur", [0.6, 1.5])
@pytest.mark.parametrize("radius", [8.0, 30.0])
def test_curvature_correction_on_blurred_discs(blur, radius):
    """A dark disc on a bright ground, supersampled then blurred: the circle through the sub-pixel edges
    reads short by (S^2 + 1/3) / (2 R) px (measured 0.03 - 0.23 px); the budget's correction, from the
    blur read off the profile (to about 3 %: S^2 / 2R to 6 %, 0.013 px at R = 8, blur 1.5), leaves under
    0.015 px and a quarter of the bias (measured <= 0.006 px)."""
    from fusedge.geometry.fit2d import fit_circle

    ss, N = 8, int(2 * radius + 24)
    c = np.array([N / 2 + 0.37, N / 2 - 0.21])
    yy, xx = (np.mgrid[0:N * ss, 0:N * ss] + 0.5) / ss - 0.5
    big = cv2.GaussianBlur(np.where(np.hypot(xx - c[0], yy - c[1]) < radius, 40.0, 200.0), (0, 0), blur * ss)
    img = big.reshape(N, ss, N, ss).mean(axis=(1, 3)).astype(np.float32)
    e = canny_subpixel(img, sigma_px=1.0)
    e = e.select(np.abs(np.hypot(*(e.uv_px - c).T) - radius) < 3)
    fit = fit_circle(e.uv_px)
    b = unc.hole_budget(img, fit, e, 1.0, [], smoothing_px=1.0, ab_mm=e.uv_px)
    assert b["blur_source"] == "edge profile"
    assert radius - fit.radius > 0.02  # the bias is there
    left = abs(fit.radius + b["curvature_correction_mm"] / 2 - radius)
    assert left < 0.015 and left < 0.25 * (radius - fit.radius)
