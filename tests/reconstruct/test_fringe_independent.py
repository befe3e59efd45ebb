"""Fringe reconstruction on captures of the independent renderer (benchmarks/fringe_independent.py:
its own ray-cast scene, projector with a non-power gamma curve and a pillbox defocus, camera with
Poisson shot noise, a PSF and saturation; it shares no code with fusedge.sim or the decoder).

The truth is the renderer's: camera-frame depth at pixel centres, surface labels, and each pixel's
phase-noise limit from its own noise model. Two blind spots that benchmark found, small scenes:

* a pixel beside a saturated one whose brightness no fit models: the camera PSF mixes that unknown
  light in (specular patches: 23-26 um rms against 5 um stated at 640 x 480) -- masked now;
* albedo texture finer than a pixel under a fine fringe moves every pixel's phase by what its
  footprint integrates, which the N-step residuals cannot see (rms 1.31 x the stated noise at 6.5
  camera px a period) -- the stated noise now includes the coordinate's measured pixel-to-pixel
  scatter.
"""

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import fringe_independent as ind  # noqa: E402

from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict  # noqa: E402
from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe  # noqa: E402


def _run(sc, ss):
    r = ind.render(sc, ss=ss)
    cal = fringe_calibration_from_dict(r["calib"])
    st = {p: np.stack([r["frames"][f.file] for f in fs]) for p, fs in cal.periods().items()}
    rec = reconstruct_fringe(st, cal, saturation_level=255.0)
    return r, rec, ind.evaluate(r, rec.depth_mm.astype(np.float64), rec.depth_sigma_mm.astype(np.float64))


def test_saturated_specular_patches_neighbours_masked():
    # a linear projector (the calibration says the nominal 2.2) on polished patches that saturate:
    # before, 89 accepted pixels beside a clipped one read 11 x their stated sigma (rms of the
    # ratio), 23 of them beyond 5 x, and 0.10 % of all accepted pixels lay beyond 5 x
    sc = ind.Scene("specular", 9, image_size=(240, 180), mm_per_px=0.13, curve="linear", specular=2.5,
                   texture="plain", dome=False, holes=1)
    r, rec, e = _run(sc, ss=1)
    assert r["sat_frac"] > 0.01  # the scene does saturate
    fine = [n for n in r["frames"] if n.startswith("fr_0016")]
    clipped = np.any([r["frames"][n] >= 255 for n in fine], axis=0)
    ring = (cv2.dilate(clipped.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0) & ~clipped
    z = (rec.depth_mm - r["depth"]) / rec.depth_sigma_mm
    m = ring & np.isfinite(z) & r["uniform"] & r["lit"]
    assert m.sum() == 0 or np.sqrt(np.mean(z[m] ** 2)) <= 2.0
    assert rec.decoded.near_saturated.sum() > 0
    assert e["beyond5_frac"] <= 0.0005
    assert e["unwrap_errors"] == 0
    assert e["coverage_good"] >= 0.97  # where the fringes are good and unsaturated
    assert e["ratio"] <= 1.3


@pytest.mark.parametrize("texture", ["speckle", "plain"])
def test_stated_noise_includes_subpixel_texture_scatter(texture):
    # 6.5 camera px a fine period: a speckle albedo finer than the pixel adds a phase error each
    # pixel's frames share: before, the stated noise was 0.73 x the rms (8.41 against 11.48 um)
    # and 0.13 % of the accepted pixels lay beyond 5 x it; the plain plate shows no excess
    # (the calibration says the projector is linear, as it is: no gamma warning either)
    sc = ind.Scene("texture", 9, image_size=(240, 180), mm_per_px=0.1, projector_size=(768, 576), curve="linear",
                   gamma_in_calib=1.0, texture=texture, specular=0.0, dome=False, holes=1)
    r, rec, e = _run(sc, ss=3)
    assert 0.8 <= e["est_um"] / e["rms_um"] <= 1.25
    assert e["beyond5_frac"] <= 0.001
    assert e["unwrap_errors"] == 0
    if texture == "plain":
        assert e["ratio"] <= 1.3
        assert rec.decoded.noise_excess < 1.15 and "warnings" not in rec.stats
    else:
        # the texture correction's two-distance derivative of the mean image takes more of the
        # speckle's phase error out: rms 11.48 -> 10.18 um, 1.38 -> 1.23 x the limit (so no
        # warning: the median scatter factor 1.13 is below 1.15); what is left still widens the
        # stated noise where it is significant (est / rms 0.92)
        assert e["ratio"] <= 1.3
        assert rec.decoded.noise_excess > 1.05


def test_cramer_rao_bound_of_the_frames_against_numpy_and_the_exact_decoder():
    # the benchmark's per-pixel bound (_crb: the six Fisher sums, the 3 x 3 inverse in closed form)
    # against numpy.linalg.inv of J^T W J, and, three frames of a pure gamma-2.2 fringe being an
    # exactly determined system, against the Monte-Carlo scatter of the gamma table's decoder (its
    # exact inverse): measured 1.000 and 0.999; the bound is 1.43 x the sinusoid formula's there
    from fusedge.reconstruct.fringe.phase import compensate_gamma

    g, n, off, gain, sig = 2.2, 3, 20.0, 200.0, 1.0
    phi = np.linspace(-np.pi, np.pi, 721)[:-1]
    d = 2 * np.pi * np.arange(n) / n

    def fringe(t):
        return off + gain * ((1 + np.cos(t)) / 2) ** g

    I = fringe(phi[:, None] - d)
    D = (fringe(phi[:, None] + 1e-5 - d) - fringe(phi[:, None] - 1e-5 - d)) / 2e-5  # dI / dphi
    w = np.full(I.shape, 1 / sig ** 2)
    f = np.stack([w.sum(1), (w * I).sum(1), (w * I * I).sum(1), (w * D).sum(1), (w * I * D).sum(1), (w * D * D).sum(1),
                  np.full(phi.size, n)])
    J = np.stack([np.ones_like(I), I, D], axis=2)
    oracle = np.linalg.inv(np.einsum("pmi,pmj->pij", J, J) / sig ** 2)[:, 2, 2]
    np.testing.assert_allclose(ind._crb(f) ** 2, oracle, rtol=1e-6)
    rng = np.random.default_rng(0)
    noisy = I[None] + rng.normal(0, sig, (400,) + I.shape)
    s, c = (noisy * np.sin(d)).sum(-1), (noisy * np.cos(d)).sum(-1)
    err = np.angle(np.exp(1j * (compensate_gamma(np.arctan2(s, c).astype(np.float32), gamma=g, steps=n) - phi)))
    assert np.sqrt(np.mean(err ** 2) / np.mean(oracle)) == pytest.approx(1.0, abs=0.02)
    # a saturated frame (weight 0, count 2) leaves the finest period's 3-frame bound undefined
    f2 = f.copy()
    f2[6] = 2
    assert np.all(np.isnan(ind._crb(f2)))
