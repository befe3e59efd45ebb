"""Fringe reconstruction end to end on simulated plates (truth depth from the simulator), and the CLI."""

import json

import cv2
import numpy as np
import pytest
import tifffile

from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe
from fusedge.sim.fringe import simulate_fringe
from fusedge.sim.plate import TOP

SCENE = dict(image_size=(320, 240), mm_per_px=0.1, phase_noise_mm=0.005)


def _run(seed=0, **kw):
    sim = simulate_fringe(seed, **{**SCENE, **kw})
    cal = fringe_calibration_from_dict(sim.calibration)

    def stacks(prefix=""):
        return {p: np.stack([sim.frames[prefix + f.file] for f in fs]) for p, fs in cal.periods().items()}

    ref = stacks("ref_") if cal.kind == "reference_plane" else None
    rec = reconstruct_fringe(stacks(), cal, reference_stacks=ref, saturation_level=255)
    return sim, rec, rec.depth_mm - sim.depth_mm


def _half_order_mm(sim):
    """Depth change that moves the finest fringe by half a period: an order error is >= 2x this."""
    return 0.5 * min(sim.truth["params"]["periods_px"]) / sim.truth["sensitivity_px_per_mm"]


@pytest.mark.parametrize("texture", ["plain", "fibre"])
def test_plate_top_depth_error_meets_target(texture):
    sim, rec, err = _run(0, texture=texture)
    top = (sim.label == TOP) & rec.mask
    rms = np.sqrt(np.mean(err[top] ** 2))
    equiv = sim.truth["phase_noise_equiv_mm"]  # 0.0051 mm: the requested 0.005 + 8-bit rounding
    # target of issue 6: <= 0.01 mm rms with 0.005 mm-equivalent phase noise. Measured 0.0059 (plain)
    # and 0.0087 (fibre: the PSF mixes phases across albedo edges; 2-D blur is physics, not a bug)
    assert rms <= 0.01
    assert rms >= 0.9 * equiv  # the error is the phase noise, not a smoothing that hides it
    # no systematic error: 60 000 pixels average the noise to ~3e-5 mm
    assert abs(np.mean(err[top])) < 2e-4
    # no unwrapping (fringe-order) errors anywhere in the mask
    assert np.max(np.abs(err[rec.mask])) < _half_order_mm(sim)


def test_noise_free_reconstruction_is_exact_to_quantisation():
    sim, rec, err = _run(1, phase_noise_mm=None, noise_gl=0.0, blur_sigma_px=0.0)
    top = (sim.label == TOP) & rec.mask
    # only 8-bit rounding remains: its phase-noise equivalent is 0.0009 mm
    assert np.sqrt(np.mean(err[top] ** 2)) < 1.2 * sim.truth["phase_noise_equiv_mm"]
    assert np.max(np.abs(err[rec.mask])) < 0.01


def test_shadows_and_saturation_are_masked_or_recovered():
    sim, rec, err = _run(2, texture="shiny")
    assert rec.stats["n_saturated"] > 0 and not np.any(rec.mask & rec.decoded.saturated)
    # partly saturated pixels (>= 3 of 4 frames below 255) are decoded from their clean frames
    assert rec.stats["n_recovered"] > 100
    hit = sim.label >= 0
    assert (hit & ~sim.lit).sum() > 100  # the scene has shadows
    assert (rec.mask & ~sim.lit).sum() <= 2  # ... and they are masked (pixel centre vs area: edge px)
    assert np.max(np.abs(err[rec.mask])) < _half_order_mm(sim)
    assert np.sqrt(np.mean(err[(sim.label == TOP) & rec.mask] ** 2)) <= 0.01


def test_recovered_saturated_pixels_are_accurate():
    # without a camera PSF the joint fit's model is exact: the partly saturated pixels (1-3 clean
    # frames of the finest period) get the truth within their own stated noise
    sim, rec, err = _run(2, texture="shiny", blur_sigma_px=0.0)
    ft = rec.decoded.fitted & (sim.label == TOP)
    assert ft.sum() > 500 and np.all(rec.decoded.recovered[ft])
    fine = min(sim.truth["params"]["periods_px"])
    names = [f["file"] for f in sim.calibration["frames"] if f["period_px"] == fine]
    clean_fine = (np.stack([sim.frames[n] for n in names]) < 255).sum(axis=0)
    assert (ft & (clean_fine <= 2)).sum() > 50  # pixels the N-step fit could not decode (measured 86)
    z = err[ft] / rec.depth_sigma_mm[ft]
    # measured rms z 0.99, max 3.3 over ~1500 px
    assert abs(np.sqrt(np.mean(z ** 2)) - 1) < 0.1 and np.max(np.abs(z)) < 5
    # with the PSF (6 camera px per fringe): the lit top is covered, and the fitted pixels' error
    # is close to their own estimate (measured rms 5.1 um vs 4.1 um: the PSF mixes the fringe
    # across a specular spot's edge, beyond the first-order texture correction)
    sim, rec, err = _run(2, texture="shiny")
    lit_top = (sim.label == TOP) & sim.lit
    assert (lit_top & rec.mask).sum() / lit_top.sum() > 0.98
    # recovered.png's codes: 2 exactly on the fitted pixels, and only where a frame saturated
    # (the oracle: the frames themselves); 0 where every frame of every period is clean
    from fusedge.reconstruct.fringe.pipeline import recovered_codes

    codes = recovered_codes(rec.decoded)
    any_sat = np.max(np.stack(list(sim.frames.values())), axis=0) >= 255
    assert np.array_equal(codes == 2, rec.decoded.fitted & rec.mask) and (codes == 2).sum() > 500
    assert not np.any((codes > 0) & ~any_sat) and not np.any(rec.mask & any_sat & (codes == 0))
    ft = rec.decoded.fitted & lit_top
    assert np.sqrt(np.mean(err[ft] ** 2)) < 1.5 * np.sqrt(np.mean(rec.depth_sigma_mm[ft] ** 2))
    assert np.sqrt(np.mean(err[lit_top & rec.mask] ** 2)) < 0.01


def test_reference_plane_model_on_a_parallel_axis_setup():
    sim, rec, err = _run(0, reference_plane=True)
    top = (sim.label == TOP) & rec.mask
    rms = np.sqrt(np.mean(err[top] ** 2))
    # the reference capture's own phase noise adds in quadrature: sqrt(2) x 0.0051 = 0.0072 expected,
    # 0.0082 measured (plus the blur/gamma residual as in the triangulation case)
    assert rms <= 0.01
    assert np.max(np.abs(err[rec.mask])) < _half_order_mm(sim)


def test_heterodyne_periods_and_y_axis():
    sim, rec, err = _run(0, periods_px=(16, 18, 21), projector_resolution=(1000, 750))
    assert rec.decoded.method == "heterodyne"
    assert np.max(np.abs(err[rec.mask])) < _half_order_mm(sim)
    assert np.sqrt(np.mean(err[(sim.label == TOP) & rec.mask] ** 2)) <= 0.01
    sim, rec, err = _run(0, axis="y", periods_px=(16, 128, 800))
    assert np.max(np.abs(err[rec.mask])) < _half_order_mm(sim)
    assert np.sqrt(np.mean(err[(sim.label == TOP) & rec.mask] ** 2)) <= 0.01


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    from fusedge.sim.fringe import write_fringe_simulation

    d = tmp_path_factory.mktemp("fringe")
    sim = simulate_fringe(3, **SCENE)
    write_fringe_simulation(sim, d / "sim")
    return d, sim


def test_cli_outputs_are_consistent_and_pixel_aligned(cli, scene_dir):
    from fusedge.io.calibration import read_calibration
    from fusedge.io.clouds import read_cloud

    d, sim = scene_dir
    code, out, err = cli("reconstruct", "fringe", d / "sim", "--calib", d / "sim" / "FRINGE.json",
                         "--out", d / "rec", "--json")
    assert code == 0, err
    r = json.loads(out)
    depth = tifffile.imread(d / "rec" / "depth.tiff")
    assert depth.dtype == np.float32 and depth.shape == (240, 320)
    cloud = read_cloud(d / "rec" / "cloud.ply").points_mm
    assert len(cloud) == np.isfinite(depth).sum() == r["stats"]["n_points"]
    cam = read_calibration(d / "rec" / "calib.json")
    np.testing.assert_allclose(cam.R, np.eye(3))
    np.testing.assert_allclose(cam.t, 0)
    # every point projects back onto the centre of its own pixel: the cloud is pixel-aligned with
    # texture.png (float32 depth and rays: ~1e-5 px)
    rr, cc = np.nonzero(np.isfinite(depth))
    uv = cam.project(cloud)
    assert np.max(np.abs(uv - np.column_stack([cc, rr]))) < 1e-3
    np.testing.assert_allclose(cloud[:, 2], depth[rr, cc], rtol=1e-6)
    tex = cv2.imread(str(d / "rec" / "texture.png"), cv2.IMREAD_UNCHANGED)
    q = cv2.imread(str(d / "rec" / "quality.png"), cv2.IMREAD_UNCHANGED)
    assert tex.shape == q.shape == (240, 320) and tex.dtype == np.uint8
    # the texture is the mean of the finest period's frames
    names = [f["file"] for f in sim.calibration["frames"] if f["period_px"] == 16]
    mean = np.mean([sim.frames[n].astype(float) for n in names], axis=0)
    assert np.max(np.abs(tex - mean)) <= 0.5 + 1e-6


def test_cli_bad_inputs_exit_2_with_one_line(cli, scene_dir, tmp_path):
    d, sim = scene_dir
    cal = json.loads((d / "sim" / "FRINGE.json").read_text())
    cal["frames"][0]["file"] = "nope.png"
    (tmp_path / "FRINGE.json").write_text(json.dumps(cal))
    code, out, err = cli("reconstruct", "fringe", d / "sim", "--calib", tmp_path / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "nope.png" in err
    cal = json.loads((d / "sim" / "FRINGE.json").read_text())
    cal["camera"]["image_size"] = [640, 480]
    (tmp_path / "FRINGE.json").write_text(json.dumps(cal))
    code, out, err = cli("reconstruct", "fringe", d / "sim", "--calib", tmp_path / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 2 and "640 x 480" in err
    code, out, err = cli("reconstruct", "fringe", tmp_path / "missing", "--calib", d / "sim" / "FRINGE.json",
                         "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1


def test_cli_all_dark_frames_exit_3(cli, scene_dir, tmp_path):
    d, sim = scene_dir
    for f in sim.calibration["frames"]:
        cv2.imwrite(str(tmp_path / f["file"]), np.full((240, 320), 7, np.uint8))
    code, out, err = cli("reconstruct", "fringe", tmp_path, "--calib", d / "sim" / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 3 and "fringes" in err


def test_cli_16_bit_frames_give_the_same_depth(cli, scene_dir, tmp_path):
    d, sim = scene_dir
    for f in sim.calibration["frames"]:
        cv2.imwrite(str(tmp_path / f["file"]), sim.frames[f["file"]].astype(np.uint16) * 257)
    code, out, err = cli("reconstruct", "fringe", tmp_path, "--calib", d / "sim" / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 0, err
    code, out, err = cli("reconstruct", "fringe", d / "sim", "--calib", d / "sim" / "FRINGE.json", "--out", tmp_path / "o8")
    assert code == 0, err
    z16 = tifffile.imread(tmp_path / "o" / "depth.tiff")
    z8 = tifffile.imread(tmp_path / "o8" / "depth.tiff")
    # x257 scales S and C alike: same phase, same mask (thresholds scale with the bit depth)
    assert np.array_equal(np.isfinite(z16), np.isfinite(z8))
    assert np.nanmax(np.abs(z16 - z8)) < 1e-4
    assert cv2.imread(str(tmp_path / "o" / "texture.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16



def test_api_on_a_16_bit_folder_equals_the_command(cli, scene_dir, tmp_path):
    """fusedge.reconstruct_fringe(frames_dir=...) reads min_modulation on the 8-bit scale, as the
    command does (x 257 for 16-bit files): the same folder gives the command's mask and depth bit for
    bit (before, the API kept 6 grey levels of 65535 and took in shadowed pixels the command masks)."""
    import fusedge

    d, sim = scene_dir
    for f in sim.calibration["frames"]:
        cv2.imwrite(str(tmp_path / f["file"]), sim.frames[f["file"]].astype(np.uint16) * 257)
    code, out, err = cli("reconstruct", "fringe", tmp_path, "--calib", d / "sim" / "FRINGE.json", "--out", tmp_path / "o")
    assert code == 0, err
    z_cli = tifffile.imread(tmp_path / "o" / "depth.tiff")
    rec = fusedge.reconstruct_fringe(None, d / "sim" / "FRINGE.json", frames_dir=tmp_path)
    assert np.array_equal(rec.mask, np.isfinite(z_cli))
    assert np.array_equal(rec.depth_mm, z_cli, equal_nan=True)
    low = rec.decoded.modulation < 257.0 * 6.0  # the pixels a 6 of 65535 would have kept in
    assert (low & (rec.decoded.modulation >= 6.0)).any() and not (rec.mask & low).any()

def test_reference_plane_takes_the_objects_linear_gamma():
    """A linear projector, 3 steps, no gamma in the calibration: the object's frames give it linear
    (DecodedFringes.gamma None), and the reference plane is decoded with that, not with a gamma of its
    own. Main passed the None on, so the reference estimated its own by the joint fit, which refused a
    reference lit in a 12 x 12 px window (64 clean pixels, 200 needed). The window's depth against
    the simulator's truth within 0.012 mm rms (measured 8.4 um; the whole reference: 9.2 um, the
    reference-plane test's 0.01 mm bound with its quadrature noise)."""
    sim = simulate_fringe(0, **{**SCENE, "reference_plane": True, "steps": 3, "gamma": None})
    cal = fringe_calibration_from_dict(sim.calibration)
    assert cal.gamma is None
    ref = {p: np.stack([sim.frames["ref_" + f.file] for f in fs]) for p, fs in cal.periods().items()}
    win = np.zeros(sim.depth_mm.shape, bool)
    win[100:112, 150:162] = True
    ref = {p: np.where(win, s, s.min()).astype(s.dtype) for p, s in ref.items()}
    stacks = {p: np.stack([sim.frames[f.file] for f in fs]) for p, fs in cal.periods().items()}
    rec = reconstruct_fringe(stacks, cal, reference_stacks=ref, saturation_level=255)
    assert rec.decoded.gamma is None and rec.decoded.gamma_estimated
    m = rec.mask & win
    assert m.sum() >= 140 and not (rec.mask & ~win).any()
    assert np.sqrt(np.mean((rec.depth_mm - sim.depth_mm)[m] ** 2)) < 0.012


def test_three_step_gamma_check_quick_fit_and_its_fallback():
    """A given gamma on 3-step captures (simulated 2.2): the check's quick joint fit (2000 px, two
    rounds) decides agreement where it is within half the tolerance, within 0.005 of the full fit
    (measured 0.0005 here, <= 0.005 on six captures); a gamma between half and the whole tolerance
    away (2.225) and a wrong one (2.3) go to the full fit, whose estimate is the gamma
    estimate's (_estimate_gamma_joint, 4000 px, three rounds), and the wrong one is replaced by it."""
    from fusedge.reconstruct.fringe.pipeline import _estimate_gamma_joint, check_gamma

    sim = simulate_fringe(5, **{**SCENE, "steps": 3})
    cal = fringe_calibration_from_dict(sim.calibration)
    st = {p: np.stack([sim.frames[f.file] for f in fs]) for p, fs in cal.periods().items()}
    kw = dict(saturation_level=255, min_modulation=6.0, coordinate_range_px=cal.coordinate_range_px, method="auto",
              max_order_residual=0.25)
    full = _estimate_gamma_joint(st, **kw)
    assert abs(full.value - 2.2) < 0.01
    ok = check_gamma(st, 2.2, **kw)
    assert ok.used == "given" and "quick" in ok.source and abs(ok.estimate - full.value) < 0.005
    near = check_gamma(st, 2.225, **kw)
    assert near.used == "given" and "quick" not in near.source and near.estimate == full.value
    wrong = check_gamma(st, 2.3, **kw)
    assert wrong.used == "captures" and wrong.gamma == round(full.value, 4) and wrong.fit == full



def test_noise_map_is_made_again_where_the_correction_moves_the_mask(monkeypatch):
    """The noise map starts beside the texture correction with the mask before it; where the
    corrected coordinate leaves the projector's range on some pixels (here a correction of the
    whole range on a 20 x 20 block), it is made again with the final mask, and only that one is
    used (a first map poisoned x 2 changes nothing)."""
    import fusedge.reconstruct.fringe.pipeline as P

    sim = simulate_fringe(0, **SCENE)
    cal = fringe_calibration_from_dict(sim.calibration)
    st = {p: np.stack([sim.frames[f.file] for f in fs]) for p, fs in cal.periods().items()}
    orig_sigma, orig_quality = P._phase_sigma, P.quality_mask
    block = (slice(100, 120), slice(150, 170))

    def correction(phase, mean, coordinate_px, mask, **k):
        err = np.zeros(phase.shape, np.float32)
        err[block] = -np.float32(cal.coordinate_range_px)  # beyond the range once subtracted
        return err, {"psf_variance_px2": 0.0, "profile_error_px": 0.0}

    def decode(poison):
        masks, quality = [], []

        def spy_sigma(stack, phase, modulation, mask, *a, **k):
            masks.append(mask.copy())
            sigma, *rest = orig_sigma(stack, phase, modulation, mask, *a, **k)
            return (sigma * np.float32(2.0) if poison and len(masks) == 1 else sigma, *rest)

        def spy_quality(*a, **k):
            out = orig_quality(*a, **k)
            quality.append(out.copy())  # (the decoder narrows its mask in place later)
            return out

        monkeypatch.setattr(P, "_phase_sigma", spy_sigma)
        monkeypatch.setattr(P, "quality_mask", spy_quality)
        dec = P.decode_fringes(st, coordinate_range_px=cal.coordinate_range_px, gamma=cal.gamma,
                               saturation_level=255)
        return dec, masks, quality

    monkeypatch.setattr(P, "systematic_coordinate_error", correction)
    dec, masks, quality = decode(False)
    assert len(masks) == 2 and len(quality) == 2
    moved = quality[0] & ~quality[1]
    assert moved[block].all() and int(moved.sum()) == 400  # (the block is lit and valid before)
    assert np.array_equal(masks[1], masks[0] & quality[1])  # the final mask's map
    assert not dec.mask[block].any()
    poisoned = decode(True)[0]
    assert np.array_equal(poisoned.phase_sigma, dec.phase_sigma, equal_nan=True)
    assert poisoned.noise_gl == dec.noise_gl
