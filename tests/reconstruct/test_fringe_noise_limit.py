"""Fringe reconstruction to the phase-noise limit: gamma from the captures, per-pixel noise estimate,
PSF texture correction, one-period (spatial) unwrapping. Truth from the simulator; the noise bound
is sqrt(2/N) sigma_I / B per pixel (sigma_I the simulator's noise and 8-bit rounding) through the
finest period and the triangulation."""

import json

import numpy as np
import pytest

from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
from fusedge.reconstruct.fringe.phase import fringe_harmonics, gamma_from_harmonic_ratio, wrapped_phase
from fusedge.reconstruct.fringe.pipeline import check_gamma, decode_fringes, reconstruct_fringe, reconstruct_fringe_relative
from fusedge.reconstruct.fringe.triangulation import triangulate_fast
from fusedge.sim.fringe import simulate_fringe
from fusedge.sim.plate import TOP

SCENE = dict(image_size=(320, 240), mm_per_px=0.1, noise_gl=1.0)


def _stacks(sim, cal):
    return {p: np.stack([sim.frames[f.file] for f in fs]) for p, fs in cal.periods().items()}


def _calib(sim, gamma="keep"):
    c = json.loads(json.dumps(sim.calibration))
    if gamma != "keep":
        c["pattern"]["gamma"] = gamma
    return fringe_calibration_from_dict(c)


def _bound_mm(sim, rec, cal):
    """Per-pixel noise limit of the depth (mm) from the simulator's noise and the measured B."""
    n = sim.truth["params"]["steps"]
    p = min(sim.truth["params"]["periods_px"])
    sig_i = np.hypot(sim.truth["params"]["noise_gl"], 1 / np.sqrt(12))
    d2 = triangulate_fast(rec.rays[0], rec.rays[1], rec.decoded.coordinate_px + 0.5, projector=cal.projector,
                          axis=cal.axis)
    dzdu = np.abs(d2 - rec.depth_mm) / 0.5
    with np.errstate(divide="ignore", invalid="ignore"):  # B = 0 in shadows: no bound there
        return np.sqrt(2 / n) * sig_i / rec.decoded.modulation * p / (2 * np.pi) * dzdu


@pytest.mark.parametrize("n", [4, 6, 8])
@pytest.mark.parametrize("gamma", [1.0, 1.8, 2.2, 2.6])
def test_harmonic_ratio_gives_gamma_and_residual_gives_noise(n, gamma):
    rng = np.random.default_rng(n)
    h, w = 120, 240
    phi = np.broadcast_to(2 * np.pi * np.arange(w) / 37.0, (h, w))
    frames = np.stack([20 + 180 * ((1 + np.cos(phi - 2 * np.pi * k / n)) / 2) ** gamma + rng.normal(0, 1.5, (h, w))
                       for k in range(n)]).astype(np.float32)
    wp = wrapped_phase(frames, gamma=gamma)
    res = fringe_harmonics(frames, wp.phase, wp.modulation, np.ones((h, w), bool))
    # b2/b1 = (g - 1)/(g + 2) for ((1 + cos)/2)^g: measured within 0.002 of the true gamma
    assert gamma_from_harmonic_ratio(res.second_harmonic_ratio) == pytest.approx(gamma, abs=0.03)
    # noise 1.5 GL: measured 1.46-1.53
    # Nyquist bin is removed only on average)
    assert np.median(res.noise_gl) == pytest.approx(1.5, rel=0.05)


@pytest.mark.parametrize("n", [4, 6])
def test_shot_noise_is_estimated_from_the_residuals(n):
    # variance 0.5 + 0.08 I per frame (read + shot noise): under shot noise the pixel's own phase
    # and modulation correlate with its N = 4 residual (cov(R, phase) = b sin 2 phi / 4), which took
    # ~half the variance out of the estimate (0.69 x the noise); the regressors now come from the
    # neighbours. Truth: the mean variance of the pixel's frames
    rng = np.random.default_rng(n)
    h, w = 120, 240
    phi = np.broadcast_to(2 * np.pi * np.arange(w) / 37.0, (h, w))
    clean = np.stack([20 + 200 * ((1 + np.cos(phi - 2 * np.pi * k / n)) / 2) ** 2.2 for k in range(n)])
    var = 0.5 + 0.08 * clean
    frames = (clean + rng.normal(0, 1, clean.shape) * np.sqrt(var)).astype(np.float32)
    wp = wrapped_phase(frames, gamma=2.2)
    res = fringe_harmonics(frames, wp.phase, wp.modulation, np.ones((h, w), bool))
    ratio = np.median(res.noise_gl[8:-8, 8:-8] / np.sqrt(var.mean(axis=0))[8:-8, 8:-8])
    assert ratio == pytest.approx(1.0, abs=0.05)  # measured 0.99 (N = 4; before: 0.66), 1.00 (N = 6)


@pytest.mark.parametrize("graded", [False, True])
@pytest.mark.parametrize("seed", [1, 2])
def test_shot_gain_is_fitted_consistently(graded, seed):
    # frames of variance 1 + 0.03 I per frame (the simulator's read + shot noise model), gamma 2.2,
    # 8-bit, a uniform or a graded (0.4-1.0) albedo: the fitted shot-noise gain against the true
    # 0.030 and the noise map against the truth (the mean variance of the pixel's frames and the
    # rounding's 1/12). Before (one cut at 20 x the image's median residual, which truncates the bright
    # pixels' chi-square tails more; no gamma slope in the neighbours' phase noise, no 3rd-order shot
    # terms): b_s 0.0218-0.0229, noise 0.966-0.973 x; now 0.0297-0.0310, 0.991-0.997 x
    rng = np.random.default_rng(seed)
    h, w = 480, 640
    phi = np.broadcast_to(2 * np.pi * np.arange(w) / 37.0, (h, w))
    albedo = np.linspace(0.4, 1.0, h)[:, None] if graded else 1.0
    clean = np.stack([albedo * (20 + 200 * ((1 + np.cos(phi - 2 * np.pi * k / 4)) / 2) ** 2.2) for k in range(4)])
    var = 1.0 + 0.03 * clean
    frames = np.clip(np.rint(clean + rng.standard_normal(clean.shape) * np.sqrt(var)), 0, 255).astype(np.uint8)
    wp = wrapped_phase(frames, gamma=2.2)
    res = fringe_harmonics(frames, wp.phase, wp.modulation, np.ones((h, w), bool), gain=wp.noise_gain)
    assert res.shot_gain == pytest.approx(0.030, rel=0.05)
    truth = np.sqrt(var.mean(axis=0) + 1 / 12)
    assert np.median(res.noise_gl[8:-8, 8:-8] / truth[8:-8, 8:-8]) == pytest.approx(1.0, abs=0.015)


def test_gamma_is_estimated_when_the_calibration_gives_none():
    sim = simulate_fringe(0, **SCENE)  # projector gamma 2.2
    known = reconstruct_fringe(_stacks(sim, _calib(sim)), _calib(sim), saturation_level=255)
    est = reconstruct_fringe(_stacks(sim, _calib(sim)), _calib(sim, None), saturation_level=255)
    assert not known.stats["gamma_estimated"] and est.stats["gamma_estimated"]
    # from the 1200 px period's 2nd harmonic: measured 2.174 (the 0.6 px PSF and the 8-bit rounding)
    assert est.stats["gamma"] == pytest.approx(2.2, abs=0.06)
    top = (sim.label == TOP) & known.mask & est.mask
    rms = [np.sqrt(np.mean((r.depth_mm - sim.depth_mm)[top] ** 2)) for r in (known, est)]
    assert rms[1] < 1.05 * rms[0]
    # a linear projector is found linear
    lin = simulate_fringe(0, **{**SCENE, "gamma": None})
    r = reconstruct_fringe(_stacks(lin, _calib(lin)), _calib(lin, None), saturation_level=255)
    assert r.stats["gamma"] is None or abs(r.stats["gamma"] - 1) < 0.03


@pytest.mark.parametrize("texture", ["plain", "fibre"])
def test_depth_sigma_map_predicts_the_error_and_the_error_is_at_the_limit(texture):
    sim = simulate_fringe(1, **{**SCENE, "texture": texture})
    cal = _calib(sim, None)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    top = (sim.label == TOP) & sim.lit & rec.mask
    err = (rec.depth_mm - sim.depth_mm)[top]
    rms = np.sqrt(np.mean(err ** 2))
    bound = np.sqrt(np.nanmean(_bound_mm(sim, rec, cal)[top] ** 2))
    est = np.sqrt(np.nanmean(rec.depth_sigma_mm[top] ** 2))
    # the captures' own noise estimate is within 10 % of the truth bound (measured +4 %)
    assert est == pytest.approx(bound, rel=0.10)
    # issue 17: within 1.3 x the phase-noise limit (measured 0.93 plain, 0.95 fibre: the joint fit
    # takes the phase information of the gamma fringe's harmonics too), never below the limit with
    # the gamma profile (the Cramer-Rao bound of these frames: 0.92 x it here, benchmarks/fringe.py)
    assert 0.85 * bound < rms < 1.3 * bound
    # normalised errors are unit normal; beyond 5 sigma remain mixed pixels at a hole's rim or the
    # boundary step (the blur takes in a sliver of wall: 0.02-0.06 mm) and, on fibre, a few
    # pixels where the first-order texture correction is not enough (measured 6 of 57 000)
    z = (rec.depth_mm - sim.depth_mm) / rec.depth_sigma_mm
    assert np.std(z[top]) == pytest.approx(1.0, abs=0.15)
    out = top & (np.abs(np.nan_to_num(z)) > 5)
    assert out.sum() < 5e-4 * top.sum()
    import cv2

    near_edge = cv2.dilate((~rec.mask).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    if texture == "plain":
        assert np.all(near_edge[out])


def test_texture_correction_removes_the_psf_albedo_error():
    sim = simulate_fringe(0, **{**SCENE, "texture": "fibre"})
    cal = _calib(sim)
    top = (sim.label == TOP) & sim.lit
    off = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255, texture_correction=False)
    on = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    m = top & off.mask & on.mask
    rms_off, rms_on = (np.sqrt(np.mean((r.depth_mm - sim.depth_mm)[m] ** 2)) for r in (off, on))
    bound = np.sqrt(np.nanmean(_bound_mm(sim, on, cal)[m] ** 2))
    # the fitted PSF variance: the simulator's (0.6 px)^2 = 0.36 px^2, plus the texture's own 4x4 texel
    # filtering (measured 0.40-0.43)
    assert on.stats["psf_variance_px2"] == pytest.approx(0.40, abs=0.08)
    assert rms_on < 0.9 * rms_off and rms_on < 1.15 * bound
    # a plain plate has no albedo gradients, but at 6 px per fringe the PSF attenuates the gamma
    # fringe's harmonics, so the exact-gamma look-up table (N = 5, and N = 4 by default)
    # over-corrects (periodic in N phi): the fitted periodic term takes that out (measured 0.002 px
    # at N = 5, the error falls). With N = 4 and joint_fit=True the fit of all periods' frames
    # models the attenuation: no periodic term is left
    for steps, joint, periodic in ((5, False, True), (4, False, True), (4, True, False)):
        p = simulate_fringe(0, **{**SCENE, "steps": steps})
        a = reconstruct_fringe(_stacks(p, _calib(p)), _calib(p), saturation_level=255, texture_correction=False,
                               joint_fit=joint)
        b = reconstruct_fringe(_stacks(p, _calib(p)), _calib(p), saturation_level=255, joint_fit=joint)
        t = (p.label == TOP) & p.lit & a.mask & b.mask
        ra, rb = (np.sqrt(np.mean((r.depth_mm - p.depth_mm)[t] ** 2)) for r in (a, b))
        if periodic:
            assert b.stats["profile_error_px"] > 0 and rb < ra
        else:
            assert b.stats["profile_error_px"] == 0
        assert rb < 1.1 * np.sqrt(np.nanmean(_bound_mm(p, b, _calib(p))[t] ** 2))


def test_single_period_spatial_unwrap_matches_temporal_unwrapping():
    sim = simulate_fringe(2, **SCENE)
    cal = _calib(sim)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    p = min(cal.periods())
    rel = reconstruct_fringe_relative(_stacks(sim, cal)[p], gamma=cal.gamma, saturation_level=255)
    # oracle: the temporally unwrapped (absolute) phase of the same period, 2 pi u_p / p
    absolute = 2 * np.pi * rec.decoded.coordinate_px / p
    top = (sim.label == TOP) & rec.mask & (rel.labels == 1)
    assert top.sum() > 0.8 * ((sim.label == TOP) & rec.mask).sum()
    d = (rel.unwrapped - absolute)[top].astype(np.float64)
    k = (d - np.median(d)) / (2 * np.pi)
    # one constant order offset over the whole plate top: no unwrapping error
    assert np.max(np.abs(k)) < 0.1
    assert rel.stats["unwrap_jumps"] == 0


def test_single_three_step_period_warns_that_a_linear_projector_is_assumed(cli, tmp_path):
    # one period of three frames: no residual shows the gamma; the relative result assumes a linear
    # projector and says so (stats warnings and the summary), with the error a gamma of 2.2 causes
    from fusedge.sim.fringe import write_fringe_simulation

    sim = simulate_fringe(0, **{**SCENE, "steps": 3, "periods_px": (16,)})  # projector gamma 2.2
    st = _stacks(sim, _calib(sim))[16.0]
    rel = reconstruct_fringe_relative(st, saturation_level=255)
    (w,) = rel.stats["warnings"]
    assert "linear projector" in w and "--gamma" in w and rel.stats["gamma"] is None
    # the stated bend: the linear phase against the phase with the simulator's gamma compensated
    known = reconstruct_fringe_relative(st, gamma=2.2, saturation_level=255)
    assert "warnings" not in known.stats
    m = rel.mask & known.mask
    d = np.angle(np.exp(1j * (rel.wrapped - known.wrapped)[m].astype(np.float64)))
    stated = float(w.split("up to ")[1].split(" rad")[0])
    assert np.percentile(np.abs(d), 99.9) == pytest.approx(stated, rel=0.15)
    write_fringe_simulation(sim, tmp_path / "sim")
    code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--frames", "p0016_*.png", "--out", tmp_path / "o")
    assert code == 0, err
    assert "warning: the projector gamma is not given" in out


def test_single_period_with_a_calibration_is_refused_with_what_a_metric_result_needs(cli, tmp_path):
    from fusedge.errors import NothingFoundError
    from fusedge.sim.fringe import write_fringe_simulation

    sim = simulate_fringe(0, **{**SCENE, "periods_px": (16,)})
    cal = _calib(sim)
    with pytest.raises(NothingFoundError, match="absolute phase.*period >= 1024 px.*second period"):
        reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    write_fringe_simulation(sim, tmp_path / "sim")
    code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--calib", tmp_path / "sim" / "FRINGE.json",
                         "--out", tmp_path / "o")
    assert code == 3 and err.count("\n") == 1 and "--unwrap spatial" in err and not (tmp_path / "o").exists()
    # the two temporal methods say what they need without sending the user to each other
    for method, need in (("heterodyne", "at least two periods"), ("hierarchical", "add frames of such a period")):
        code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--calib", tmp_path / "sim" / "FRINGE.json",
                             "--out", tmp_path / "o", "--unwrap", method)
        assert code == 2 and need in err and "heterodyne" not in err.replace("heterodyne unwrapping", "")
    # --unwrap spatial: the relative result, with the calibration's frames
    code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--calib", tmp_path / "sim" / "FRINGE.json",
                         "--out", tmp_path / "o", "--unwrap", "spatial", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["kind"] == "relative" and r["stats"]["unwrap_jumps"] == 0 and (tmp_path / "o" / "phase_unwrapped.tiff").exists()


def test_cloud_ply_carries_the_depth_noise_of_each_point(cli, tmp_path):
    import tifffile

    from fusedge.io.clouds import read_cloud
    from fusedge.sim.fringe import write_fringe_simulation

    sim = simulate_fringe(3, **SCENE)
    write_fringe_simulation(sim, tmp_path / "sim")
    code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--calib", tmp_path / "sim" / "FRINGE.json",
                         "--out", tmp_path / "o")
    assert code == 0, err
    raw = (tmp_path / "o" / "cloud.ply").read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    assert b"property float sigma_mm" in head
    P = np.frombuffer(body, dtype=[("xyz", "<f8", 3), ("s", "<f4")])
    depth = tifffile.imread(tmp_path / "o" / "depth.tiff")
    sigma = tifffile.imread(tmp_path / "o" / "depth_sigma.tiff")
    ok = np.isfinite(depth)
    # row-major valid pixels: the same order as depth.tiff, sigma_mm equal to depth_sigma.tiff there
    np.testing.assert_array_equal(P["xyz"][:, 2], depth[ok].astype(np.float64))
    np.testing.assert_array_equal(P["s"], sigma[ok])
    assert np.all(np.isfinite(P["s"])) and np.all(P["s"] > 0)
    # the project's cloud reader still reads the points (extra vertex properties are ignored)
    np.testing.assert_allclose(read_cloud(tmp_path / "o" / "cloud.ply").points_mm, P["xyz"])


@pytest.mark.parametrize("seed, extra", [(1, {}), (2, {"texture": "fibre"}), (3, {"projector_defocus_px": 2.0})])
def test_three_steps_with_gamma_reach_the_limit_by_the_joint_fit(seed, extra):
    # N = 3 under gamma 2.2: the gamma table alone gave 1.37 x the limit (its inverse amplifies the
    # noise with the phase); the coordinate fitted to all periods' frames with their shared offset
    # and gain, the attenuation fitted from the frames, gets near the profile's own bound
    sim = simulate_fringe(seed, **{**SCENE, "steps": 3, **extra})
    cal = _calib(sim)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    lit = (sim.label == TOP) & sim.lit
    top = lit & rec.mask
    rms = np.sqrt(np.mean((rec.depth_mm - sim.depth_mm)[top] ** 2))
    bound = np.sqrt(np.nanmean(_bound_mm(sim, rec, cal)[top] ** 2))
    est = np.sqrt(np.nanmean(rec.depth_sigma_mm[top] ** 2))
    # measured 1.18 plain, 1.23 fibre, 1.01 defocus (its harmonics are gone: a sinusoid)
    assert rms < 1.3 * bound
    # the own estimate (the fit's covariance): measured 0.98, 1.20, 1.01 x the rms
    assert 0.8 * rms < est < 1.25 * rms
    assert top.sum() >= 0.97 * lit.sum()  # measured 98.2 - 99.2 %


@pytest.mark.parametrize("seed, gamma, extra", [(0, 2.2, {}), (4, None, {"texture": "fibre"})])
def test_three_steps_without_a_gamma_estimate_it_from_the_joint_fit(seed, gamma, extra):
    # N = 3 everywhere and no pattern.gamma: no period alone shows the gamma (its 2nd harmonic
    # aliases onto the fringe), the joint fit of all periods' frames does. Oracle: the simulator's
    # gamma, within 3 of the stated standard errors (measured 0.3 - 1.5 on 13 scenes); the depth as
    # with the gamma given
    sim = simulate_fringe(seed, **{**SCENE, "steps": 3, "gamma": gamma, **extra})
    cal = _calib(sim, None)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    s = rec.stats
    assert s["gamma_estimated"] and 0 < s["gamma_std"] < 0.01
    assert abs(s["gamma_fitted"] - (gamma or 1.0)) < 3 * s["gamma_std"]
    if gamma is None:  # found linear (within 0.02 of 1)
        assert s["gamma"] is None
    else:
        assert s["gamma"] == pytest.approx(s["gamma_fitted"], abs=5e-5)  # (rounded to 4 decimals)
    known = reconstruct_fringe(_stacks(sim, _calib(sim)), _calib(sim), saturation_level=255)
    top = (sim.label == TOP) & sim.lit & known.mask & rec.mask
    rms = [np.sqrt(np.mean((r.depth_mm - sim.depth_mm)[top] ** 2)) for r in (known, rec)]
    assert rms[1] < 1.02 * rms[0]
    assert rec.mask[(sim.label == TOP) & sim.lit].mean() >= 0.97


def test_three_steps_without_a_gamma_are_refused_when_it_is_not_identifiable(cli, tmp_path):
    # one 3-step period (>= the projector, so absolute): its three frames fix offset, modulation
    # and phase exactly, nothing shows the gamma; a linear assumption on a gamma-2.2 projector gave
    # 18 um rms on 3 % of the lit top with an own estimate of 4.5 um (silently wrong): exit 2
    from fusedge.errors import InputError
    from fusedge.sim.fringe import write_fringe_simulation

    sim = simulate_fringe(0, **{**SCENE, "steps": 3, "periods_px": (1200,)})
    cal = _calib(sim, None)
    with pytest.raises(InputError, match="pattern.gamma.*3-step.*one fringe period.*N >= 4"):
        reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    write_fringe_simulation(sim, tmp_path / "sim")
    c = json.loads((tmp_path / "sim" / "FRINGE.json").read_text())
    c["pattern"].pop("gamma")
    (tmp_path / "sim" / "FRINGE.json").write_text(json.dumps(c))
    code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--calib", tmp_path / "sim" / "FRINGE.json",
                         "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "FRINGE.json" in err and "pattern.gamma" in err
    assert not (tmp_path / "o").exists()
    # a declared linear projector ("gamma": 1) is decoded (no estimate needed)
    c["pattern"]["gamma"] = 1
    (tmp_path / "sim" / "FRINGE.json").write_text(json.dumps(c))
    code, out, err = cli("reconstruct", "fringe", tmp_path / "sim", "--calib", tmp_path / "sim" / "FRINGE.json",
                         "--out", tmp_path / "o")
    assert code == 0, err


@pytest.mark.parametrize("texture", ["plain", "fibre"])
def test_four_steps_joint_fit_beats_the_gamma_table(texture):
    # N = 4 under gamma 2.2: the gamma table leaves out the phase information of the fringe's
    # harmonics; the coordinate fitted to all periods' frames takes it (oracle: the simulator's
    # depth); joint_fit=True (--joint-fit) asks for it, the default keeps the table (line speed)
    sim = simulate_fringe(3, **{**SCENE, "texture": texture})
    cal = _calib(sim)
    joint = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255, joint_fit=True)
    table = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    top = (sim.label == TOP) & sim.lit & joint.mask & table.mask
    rms = [np.sqrt(np.mean((r.depth_mm - sim.depth_mm)[top] ** 2)) for r in (joint, table)]
    est = [np.sqrt(np.nanmean(r.depth_sigma_mm[top] ** 2)) for r in (joint, table)]
    bound = np.sqrt(np.nanmean(_bound_mm(sim, joint, cal)[top] ** 2))
    assert rms[0] < 0.95 * rms[1]  # measured 0.91 plain, 0.92 fibre
    assert rms[0] < 1.3 * bound and rms[1] < 1.3 * bound
    for r, e in zip(rms, est):  # each states its own noise
        assert 0.8 * r < e < 1.25 * r


# a projector gamma given in the calibration is checked against the captures' own (issue 17): before,
# a calibration saying 1.0 for a gamma-2.2 projector left 3-step captures with 46 um rms on 0.5 % of
# the lit top (the rest inconsistent), and 4-step ones with a 4 phi ripple

def _top_rms(sim, rec, cal):
    lit = (sim.label == TOP) & sim.lit
    top = lit & rec.mask
    rms = np.sqrt(np.mean((rec.depth_mm - sim.depth_mm)[top] ** 2))
    bound = np.sqrt(np.nanmean(_bound_mm(sim, rec, cal)[top] ** 2))
    return rms, bound, top.sum() / lit.sum()


@pytest.mark.parametrize("steps", [4, 3])
@pytest.mark.parametrize("truth, said", [(2.2, 1.0), (None, 2.2)])
def test_a_wrong_given_gamma_is_replaced_by_the_captures_with_a_warning(steps, truth, said):
    sim = simulate_fringe(0, **{**SCENE, "steps": steps, "gamma": truth})
    cal = _calib(sim, said)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    chk = rec.stats["gamma_check"]
    # the captures' estimate: within 0.02 of the simulator's gamma (measured 2.1990 / 1.0001 from
    # the 1200 px period's 2nd harmonic, 2.1999 / 0.9995 from the 3-step joint fit), with a
    # standard error below 0.01 and the truth inside 3 of them + the 0.03 floor
    assert chk["captures"] == pytest.approx(truth or 1.0, abs=0.02)
    assert 0 < chk["captures_std"] < 0.01
    assert abs(chk["captures"] - (truth or 1.0)) <= chk["tolerance"]
    assert chk["used"] == "captures" and chk["given"] == said
    assert rec.stats["gamma"] == (None if truth is None else pytest.approx(truth, abs=0.02))
    assert any("disagrees with the captures" in w and "pattern.gamma" in w for w in rec.stats["warnings"])
    rms, bound, cov = _top_rms(sim, rec, cal)
    # measured 1.00-1.03 (4 steps), 1.26 (3 steps under gamma 2.2: the sinusoid's bound misses
    # the aliased harmonics, see benchmarks/fringe_independent.py), 1.00 (3 steps, linear)
    assert rms < 1.3 * bound
    assert cov >= 0.97
    # the same as with the right gamma given (to 2 %)
    right = reconstruct_fringe(_stacks(sim, cal), _calib(sim, truth or 1.0), saturation_level=255)
    assert "warnings" not in right.stats and right.stats["gamma_check"]["used"] == "given"
    assert rms <= 1.02 * _top_rms(sim, right, cal)[0]


def test_a_right_given_gamma_is_kept_and_the_check_is_reported():
    sim = simulate_fringe(1, **{**SCENE, "texture": "fibre"})  # gamma 2.2, said 2.2
    cal = _calib(sim)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    chk = rec.stats["gamma_check"]
    assert chk["used"] == "given" and rec.stats["gamma"] == 2.2 and "warnings" not in rec.stats
    assert abs(chk["captures"] - 2.2) <= chk["tolerance"] and chk["tolerance"] < 0.06


def test_an_undetermined_estimate_keeps_the_given_gamma_with_the_reason():
    # one 3-step period: its frames fix offset, modulation and phase exactly, nothing shows the gamma
    sim = simulate_fringe(0, **{**SCENE, "steps": 3, "periods_px": (1200,)})
    st = _stacks(sim, _calib(sim))
    chk = check_gamma(st, 1.0, saturation_level=255, min_modulation=6.0, coordinate_range_px=1024,
                      method="auto", max_order_residual=0.25)
    assert chk.used == "given" and chk.gamma == 1.0 and "one fringe period" in chk.reason
    # kept, but the result says it is unverified (a wrong one would bend the phase unseen)
    assert "could not be checked" in chk.warning and "one fringe period" in chk.warning


def test_a_lit_window_checks_the_gamma_on_strips_of_it():
    # the patterns lit only on a window of ~3 % of the image, inside one of the 4 x 2 blocks whose
    # spread gives the estimate's standard error: before, "too few well-modulated parts of the
    # image (1 of 8)" and the calibration's wrong 1.0 was kept; now strips of the lit pixels give
    # the spread, and the captures' gamma (the simulator's 2.2) replaces it
    sim = simulate_fringe(1, **SCENE)
    st = _stacks(sim, _calib(sim))
    h, w = next(iter(st.values())).shape[1:]
    win = np.zeros((h, w), bool)
    win[int(0.1 * h):int(0.4 * h), int(0.28 * w):int(0.47 * w)] = True  # rows in block 0, columns in block 1
    st = {p: np.where(win, s, np.round(s.mean(axis=0)).astype(s.dtype)) for p, s in st.items()}
    chk = check_gamma(st, 1.0, saturation_level=255, min_modulation=6.0, coordinate_range_px=1024,
                      method="auto", max_order_residual=0.25)
    assert chk.reason is None and chk.used == "captures"
    assert abs(chk.estimate - 2.2) <= chk.tolerance < 0.15
    assert "disagrees with the captures" in chk.warning
    # an unlit image: nothing to check the gamma on; kept, and said
    flat = {p: np.round(s.mean(axis=0, keepdims=True)).repeat(s.shape[0], 0).astype(s.dtype) for p, s in st.items()}
    chk = check_gamma(flat, 1.0, saturation_level=255, min_modulation=6.0, coordinate_range_px=1024,
                      method="auto", max_order_residual=0.25)
    assert chk.used == "given" and "could not be checked" in chk.warning


@pytest.mark.parametrize("seed, extra", [(1, {}), (2, {"texture": "fibre"})])
def test_stated_noise_against_the_limit_is_reported_and_warned_above_1_3(seed, extra):
    # 3 steps under gamma 2.2 (the joint fit): the frames' own noise is the fit's residual, not the
    # spatial estimate N = 3 falls back to (a fibre's albedo read as noise). Oracle: the stated
    # depth noise over the simulator's limit (truth noise and B) on the lit top; measured 1.15 /
    # 1.14 (plain) and 1.48 / 1.47 (fibre)
    sim = simulate_fringe(seed, **{**SCENE, "steps": 3, **extra})
    cal = _calib(sim)
    rec = reconstruct_fringe(_stacks(sim, cal), cal, saturation_level=255)
    top = (sim.label == TOP) & sim.lit & rec.mask
    truth = np.sqrt(np.nanmean(rec.depth_sigma_mm[top] ** 2) / np.nanmean(_bound_mm(sim, rec, cal)[top] ** 2))
    got = rec.stats["phase_noise_vs_limit"]
    assert got == pytest.approx(truth, rel=0.08)
    warned = any("phase-noise limit" in w for w in rec.stats.get("warnings", []))
    assert warned == (got > 1.3)
    assert warned == (seed == 2)


def _column_error_frames(error_px: float, seed: int = 3, noise_gl: float = 1.0):
    """4-step frames of periods 16, 128 and 1200 px (linear projector, A = 100, B = 80 GL) of a
    coordinate ``u = 100 + 2.5 x + 0.3 y``, plus ``e(x)``: one projector-coordinate error per
    camera column (normal, rms ``error_px``), the same in every frame and period -- an error the
    frames share, constant along y (a projector-column error, an albedo stripe): no residual shows
    it and the decoded coordinate carries it. Returns the stacks and the true coordinate."""
    rng = np.random.default_rng(seed)
    h, w = 200, 320
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    u = 100 + 2.5 * x + 0.3 * y
    shown = u + rng.normal(0, error_px, w)[None, :] if error_px else u
    stacks = {p: np.stack([np.clip(np.round(100 + 80 * np.cos(2 * np.pi * shown / p - 2 * np.pi * k / 4)
                                            + rng.normal(0, noise_gl, (h, w))), 0, 255)
                           for k in range(4)]).astype(np.float32) for p in (16, 128, 1200)}
    return stacks, u


@pytest.mark.parametrize("error_rel, most", [(0.0, 1.03), (0.6, 1.12)])
def test_stated_noise_covers_an_error_constant_along_one_image_axis(error_rel, most):
    """Immerkaer's kernel (the product of the second differences along x and y) annihilates every
    f(x) + g(y): the scatter factor was blind to an error constant along one image axis (before:
    stated 0.876 x the measured rms at e = 0.6 sigma_u). The 1-D second differences see it: the
    stated coordinate noise covers the measured rms (at least 0.97 x; measured 1.08-1.10 x: the
    windows' mean of z^2 over a stated noise that is itself estimated, and the largest of six
    kernels' factors, read a few % high), and without such an error it stays within 3 % of it
    (measured 1.023-1.025 x, 1.003-1.010 before)."""
    sigma_u = np.sqrt(2 / 4) * np.hypot(1.0, 1 / np.sqrt(12)) / 80 * 16 / (2 * np.pi)  # 0.0234 projector px
    stacks, u = _column_error_frames(error_rel * sigma_u)
    dec = decode_fringes(stacks, coordinate_range_px=1024, gamma=1.0, saturation_level=255.0)
    m = dec.mask.copy()
    m[:, :8] = m[:, -8:] = False
    err = (dec.coordinate_px - u)[m]
    measured = float(np.sqrt(np.mean(err ** 2)))
    stated = float(np.sqrt(np.mean(dec.phase_sigma[m] ** 2))) * 16 / (2 * np.pi)
    # the measured rms: sqrt(1 + 0.36) = 1.166 x the noise with the column error
    assert measured == pytest.approx(sigma_u * np.sqrt(1 + error_rel ** 2), rel=0.05)
    assert stated / measured >= 0.97
    assert stated / measured <= most


def test_noise_free_uniform_frames_state_their_rounding_and_raise_nothing():
    """audit15's capture: four noise-free 8-bit frames of one period (uniform albedo, 120 +- 80 GL)
    over a dome. Before: numpy.linalg.LinAlgError (the shot-noise fit's two regressors are
    collinear where every pixel has one brightness), and past that the stated noise was 0 (the
    N = 4 residual, I0 - I1 + I2 - I3, cancels a noise-free fringe's rounding exactly). Now b_s is
    0 (not identifiable) and integer frames state at least their rounding, 1/sqrt(6) GL with an
    even N (frames k and k + N/2 rounded by opposite amounts): measured 0.00365 rad rms, stated
    0.00361."""
    yy, xx = np.mgrid[0:120, 0:160]
    phi = 2 * np.pi * xx / 16 + 6.0 * np.exp(-((xx - 80) ** 2 + (yy - 60) ** 2) / (2 * 30.0 ** 2))
    frames = np.stack([np.round(120 + 80 * np.cos(phi + 2 * np.pi * k / 4)) for k in range(4)]).astype(np.float32)
    for gamma in (None, 1.0):
        rel = reconstruct_fringe_relative(frames, gamma=gamma, saturation_level=255.0)
        m = rel.mask
        assert m.mean() > 0.95
        err = (rel.unwrapped + phi)[m]  # (the frames shift by +2 pi k / 4: the decoded phase is -phi)
        measured = float(np.sqrt(np.mean((err - np.median(err)) ** 2)))
        stated = float(np.median(rel.phase_sigma[m]))
        assert stated == pytest.approx(np.sqrt(2 / 4) / np.sqrt(6) / 80, rel=0.02)
        assert 0.9 <= stated / measured <= 1.1


def test_shot_gain_is_zero_where_its_regressors_are_collinear():
    from fusedge.reconstruct.fringe.phase import _shot_gain

    rng = np.random.default_rng(0)
    n = 5000
    raw = rng.chisquare(1, n) * 0.5
    # one brightness everywhere: the shot term's column is a multiple of the constant one
    assert _shot_gain(raw, np.ones(n), np.full(n, 120.0), np.full(n, 3.0)) == 0.0
    # a varying brightness with a real shot noise is still fitted (b_s 0.03: within 20 %)
    mean = rng.uniform(40, 220, n)
    raw = rng.chisquare(1, n) * (1.0 + 0.03 * mean)
    assert _shot_gain(raw, np.ones(n), mean, np.zeros(n)) == pytest.approx(0.03, rel=0.2)


def test_float_frames_holding_nan_are_refused_naming_the_file(cli, tmp_path):
    """review15 N1: float32 TIFF frames with a NaN were decoded with exit 0 and a stated phase
    noise of 0 (the rounding floor's integer test is False on NaN). A non-finite frame value has
    no phase: exit 2, one line naming the file, no output."""
    import tifffile

    yy, xx = np.mgrid[0:120, 0:160]
    phi = 2 * np.pi * xx / 16 + 0.002 * (xx - 80) ** 2 / 16
    d = tmp_path / "frames"
    d.mkdir()
    for k in range(4):
        f = (120 + 80 * np.cos(phi + 2 * np.pi * k / 4)).astype(np.float32)
        if k == 2:
            f[60, 70] = np.nan
        tifffile.imwrite(d / f"f{k}.tif", f)
    code, out, err = cli("reconstruct", "fringe", d, "--frames", "f*.tif", "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "f2.tif" in err and "non-finite" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("levels, scale", [(80, 257), (1280, 16)])
def test_noise_free_frames_in_a_wider_container_state_their_own_quantisation(levels, scale):
    """review15 N3: the rounding floor assumed a grey-level step of 1, so noise-free 8-bit data in
    a uint16 container (x 257) stated 1.4e-5 rad against 0.00365 measured, 12-bit data shifted left
    by 4 1.4e-5 against 0.00023. The step is the frames' own (the greatest common divisor of their
    grey-level differences): stated ``sqrt(2/4) q / sqrt(6) / B`` with ``q / B = 1 / levels``."""
    yy, xx = np.mgrid[0:120, 0:160]
    phi = 2 * np.pi * xx / 16 + 6.0 * np.exp(-((xx - 80) ** 2 + (yy - 60) ** 2) / (2 * 30.0 ** 2))
    frames = np.stack([np.round(1.5 * levels + levels * np.cos(phi + 2 * np.pi * k / 4)) * scale
                       for k in range(4)]).astype(np.uint16)
    rel = reconstruct_fringe_relative(frames, gamma=1.0, saturation_level=65535.0)
    m = rel.mask
    assert m.mean() > 0.95
    err = (rel.unwrapped + phi)[m]
    measured = float(np.sqrt(np.mean((err - np.median(err)) ** 2)))
    stated = float(np.median(rel.phase_sigma[m]))
    assert stated == pytest.approx(np.sqrt(2 / 4) / np.sqrt(6) / levels, rel=0.02)
    assert 0.9 <= stated / measured <= 1.1


def test_edge_ring_sigma_states_a_psf_centroid_error_on_the_first_ring():
    """A lit square on a dark table (mean image blurred by a 1 px PSF), a linear projector coordinate
    with 0.01 px of noise, and on the first ring of valid pixels the PSF's centroid error
    ``s2 grad u . grad A / A`` (s2 = 0.8 px^2, the model): the ring's stated noise comes out as
    ``sqrt(0.01^2 + (s2 R)^2)`` (rms within 10 %), every other pixel keeps its own; without the
    error (noise alone) nothing is stated."""
    import cv2

    from fusedge.reconstruct.fringe import pipeline as P

    rng = np.random.default_rng(3)
    h = w = 240
    valid = np.zeros((h, w), bool)
    valid[30:210, 30:210] = True
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    lit = np.where(valid, np.float32(120), np.float32(8))
    mean = cv2.GaussianBlur(lit, (0, 0), 1.0)
    u = np.float32(0.4) * xx + np.float32(0.15) * yy  # projector px: grad u = (0.4, 0.15)
    sig = np.full((h, w), 0.01, np.float32)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0) > 0
    ring = valid & ~inner
    gx = np.zeros_like(mean)
    gy = np.zeros_like(mean)
    gx[:, 1:-1] = 0.5 * (mean[:, 2:] - mean[:, :-2])
    gy[1:-1] = 0.5 * (mean[2:] - mean[:-2])
    big_r = (0.4 * gx + 0.15 * gy) / np.maximum(mean, 1.0)
    bias = np.where(ring, np.float32(0.8) * big_r, 0).astype(np.float32)
    noise = rng.normal(0, 0.01, (h, w)).astype(np.float32)
    for with_bias in (True, False):
        coord = np.where(valid, u + noise + (bias if with_bias else 0), np.float32(np.nan)).astype(np.float32)
        got_ring, out = P._edge_ring_sigma(coord, valid, sig, mean)
        assert np.array_equal(got_ring, ring)
        if not with_bias:
            assert out is None
            continue
        expect = np.sqrt(0.01 ** 2 + bias[ring].astype(np.float64) ** 2)
        rms = lambda a: float(np.sqrt(np.mean(np.asarray(a, np.float64) ** 2)))  # noqa: E731
        assert rms(out[ring]) == pytest.approx(rms(expect), rel=0.10)
        assert rms(bias[ring]) > 5 * 0.01  # (the error is well above the noise here)
        assert np.array_equal(out[~ring], sig[~ring])
