"""A through-hole's visible wall blurring into its top rim: the pull the sub-pixel detector gets from
the rim's radial profile (refine._peak_shift_px, against the detector itself on rendered edges), and
the fringe chain's dark-table plate whose diameter the merged wall pulled 5.1 um short (simulator truth)."""

from math import erf, sqrt

import json

import numpy as np
import pytest

from fusedge.edges2d.subpixel import canny_subpixel
from fusedge.measure.refine import _peak_shift_px

_Phi = np.vectorize(lambda z: 0.5 * (1 + erf(z / sqrt(2))))


def _detected_px(b, c, g, S, x0):
    """Mean sub-pixel Canny position (minus x0) of the top edge of a straight rendered profile
    ``10 + b Phi((x - x0 + g) / S) + c Phi((x - x0) / S)``."""
    x = np.arange(64.0)
    img = np.tile(10 + b * _Phi((x - x0 + g) / S) + c * _Phi((x - x0) / S), (32, 1))
    e = canny_subpixel(img, sigma_px=1.0, high_fraction_of_peak=0.25)
    u = e.uv_px[(np.abs(e.uv_px[:, 0] - x0) < 1.6) & (e.uv_px[:, 1] > 4) & (e.uv_px[:, 1] < 27)]
    return float(np.mean(u[:, 0]) - x0)


@pytest.mark.parametrize("b, c, g, S", [(20, 80, 1.5, 0.8), (20, 80, 2.6, 0.75), (10, 70, 0.8, 0.8),
                                        (40, 40, 1.0, 1.0), (-30, 100, 2.0, 0.8), (-40, 90, 2.5, 0.7)])
def test_peak_shift_matches_the_detector_on_rendered_two_step_edges(b, c, g, S):
    # a wall lighter than the hole (b > 0: pulled toward it) or darker than what lies behind (b < 0:
    # pushed away), over pixel phases away from the half pixel (where a symmetric step has two equal
    # pixels); the reference is the single step of the same height at the same place
    phases = 30 + np.linspace(0.05, 0.95, 10)
    det = np.mean([_detected_px(b, c, g, S, x0) - _detected_px(0, b + c, 0, S, x0) for x0 in phases])
    assert abs(_peak_shift_px(b, c, g, S, 1.0) - det) < 0.005
    assert abs(det) > 0.05  # the pull is there to correct


def test_fringe_dark_table_hole_wall_pull_corrected(tmp_path):
    """`sim fringe` seed 2 on a dark table (the decoder masks it: no table, no far wall rim) ->
    `reconstruct fringe` -> `measure`: the camera nearly square to the plate sees each hole's wall as a
    strip of up to 3 px merging with the rim; uncorrected the larger hole read 5.1 um short (the
    smaller 1.5 um). The rim's profiles give the wall's level, the blur and the strip (thickness within
    3 % of the truth); every diameter and CD within 1.5 um, and within 2 u."""
    from fusedge.cli.app import run

    s, r, m = tmp_path / "s", tmp_path / "r", tmp_path / "m"
    assert run(["sim", "fringe", "--seed", "2", "--out", str(s), "--table-albedo", "0.03",
                "--image-size", "1280", "960", "--mm-per-px", "0.025"]) == 0
    assert run(["reconstruct", "fringe", str(s), "--calib", str(s / "FRINGE.json"), "--out", str(r)]) == 0
    assert run(["measure", "--image", str(r / "texture.png"), "--cloud", str(r / "cloud.ply"),
                "--calib", str(r / "calib.json"), "--out", str(m)]) == 0
    truth = json.loads((s / "truth.json").read_text())
    res = json.loads((m / "result.json").read_text())
    assert res["cloud"]["plate_thickness_mm"] is None  # nothing behind the part in the cloud
    assert len(res["holes"]) == len(truth["holes"]) == 2
    for i, h in enumerate(truth["holes"]):
        k = int(np.argmin([np.linalg.norm(np.subtract(x["center_mm"], h["centre_mm"])) for x in res["holes"]]))
        hk = res["holes"][k]
        wp = hk["quality"]["wall_profile"]
        assert wp is not None and abs(wp["thickness_mm"] / truth["thickness_mm"] - 1) < 0.03
        assert hk["verdict"] == "ok"
        e_d = hk["diameter_mm"] - h["diameter_mm"]
        cd = [x for x in res["critical_dimensions"] if x["hole"] == k][0]
        e_cd = cd["distance_mm"] - truth["critical_dimensions"][i]["distance_mm"]
        assert abs(e_d) < 0.0015 and abs(e_d) <= 2 * hk["u_diameter_mm"]
        assert abs(e_cd) < 0.0015 and abs(e_cd) <= 2 * cd["u_mm"]


def test_wall_profile_fits_skipped_only_where_the_answer_is_none(monkeypatch):
    """A plain plate on a table (seed 100, 1600 x 1200: the profiles correct the wall's pull) against the
    same rim with its edge points left in two sectors only: a sector's check needs 3 of its points, so
    no profile can pass and the answer is None, given without a profile fit (none made); with all the
    points the fits are made and the correction is the one the measurement reports."""
    from fusedge.io.calibration import camera_from_dict
    from fusedge.measure import refine
    from fusedge.measure.pipeline import measure_part
    from fusedge.sim.plate import simulate_plate

    s = simulate_plate(100, texture="plain", background="table", side_face="visible")
    calls, real = [], refine._rim_wall_profile
    monkeypatch.setattr(refine, "_rim_wall_profile", lambda *a, **k: calls.append((a, k)) or real(*a, **k))
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    fitted = [h.quality["wall_profile"] for h in m.holes if h.quality.get("wall_profile")]
    assert fitted, "the scene no longer exercises the wall-profile correction"
    lm, real_lm = [], refine._two_step_lm
    monkeypatch.setattr(refine, "_two_step_lm", lambda *a, **k: lm.append(1) or real_lm(*a, **k))
    a, k = next((a, k) for a, k in calls if real(*a, **k) is not None)
    assert lm  # the full rim: fitted
    fit, ab = a[3], a[4]
    ang = np.arctan2(ab[:, 1] - fit.center[1], ab[:, 0] - fit.center[0])
    sec = np.floor((ang + np.pi) / (2 * np.pi) * refine.WALL_PROFILE_SECTORS).astype(int) % refine.WALL_PROFILE_SECTORS
    two = np.isin(sec, np.unique(sec)[:2])
    lm.clear()
    assert real(*a[:4], ab[two], *a[5:], **k) is None and not lm


def _peak_shift_reference(b, c, g, S, sigma_px):
    """_peak_shift_px as first written (take_along_axis, both estimates in full): the oracle of the faster one."""
    from fusedge.measure.refine import _phi

    b, c, g, S = np.broadcast_arrays(*(np.asarray(v, float) for v in (b, c, g, S)))
    shape = b.shape
    b, c, g, S = (v.reshape(-1, 1, 1) for v in (b, c, g, S))
    St = np.hypot(S, sigma_px)
    k = np.arange(-6.0, 7.0)[None, None, :] + np.linspace(0.0, 1.0, 10, endpoint=False)[None, :, None]

    def est(bb, cc, gg):
        D = np.abs(bb * (_phi((k + 1 + gg) / St) - _phi((k - 1 + gg) / St))
                   + cc * (_phi((k + 1) / St) - _phi((k - 1) / St)))
        peak = np.zeros_like(D, bool)
        peak[..., 1:-1] = (D[..., 1:-1] >= D[..., :-2]) & (D[..., 1:-1] > D[..., 2:])
        j = np.argmin(np.where(peak, np.abs(k), np.inf), axis=-1)[..., None]
        lm, l0, lp = (np.log(np.maximum(np.take_along_axis(D, j + d, axis=-1), 1e-300))[..., 0] for d in (-1, 0, 1))
        den = lm - 2 * l0 + lp
        kj = np.take_along_axis(np.broadcast_to(k, D.shape), j, axis=-1)[..., 0]
        return np.mean(kj + 0.5 * (lm - lp) / np.where(den < 0, den, -1e-300), axis=-1)

    out = est(b, c, g) - est(0.0 * b, b + c, 0.0 * g)
    return float(out[0]) if shape == () else out.reshape(shape)


def test_peak_shift_bit_for_bit_against_its_reference():
    # random walls (lighter and darker, strips past the sample window: rows without a local maximum),
    # one height and blur for every row (a back-lit hole's dark_wall_pull: one row of the single step
    # serves all), scalars and 2-D shapes
    rng = np.random.default_rng(5)
    n = 400
    cases = [(rng.uniform(-200, 200, n), rng.uniform(-200, 200, n), rng.uniform(-9, 9, n), rng.uniform(0.2, 3, n), s)
             for s in (1.0, 0.0)]
    cases += [(np.full(12, -80.0), np.full(12, 150.0), rng.uniform(0.3, 4, 12), np.full(12, 1.0), 1.0),
              (100.0, 0.0, 9.0, 0.4, 0.0), (20, 80, 1.5, 0.8, 1.0),
              (np.array([[20, 50.0], [-30, 5]]), 80.0, np.array([1.5, 0.5]), 0.8, 1.0)]
    for b, c, g, S, s in cases:
        got, ref = _peak_shift_px(b, c, g, S, s), _peak_shift_reference(b, c, g, S, s)
        assert np.shape(got) == np.shape(ref) and np.array_equal(got, ref)
