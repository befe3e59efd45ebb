"""Holes without floor points whose rim the ROI's Canny holds only in part (refine._rim_band_edges): the
band search about the partial rim completes it where the image shows it, and the refusal names the
cause where it does not (a hole as bright as the top: only the wall's crescent has an edge). Small
scenes of `fusedge sim plate` (benchmarks/measure_variety.py seeds 724 and 738)."""

import numpy as np

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part
from fusedge.measure.refine import _gradient_noise_gain
from fusedge.sim.plate import simulate_plate


def test_gradient_noise_gain_against_white_noise():
    """The gain against the sample standard deviation of one gradient component of white noise (4 %:
    the sample's own scatter over 300 x 300 px is under 1 %)."""
    from fusedge.edges2d.subpixel import gradients

    n = np.random.default_rng(3).normal(0.0, 1.0, (300, 300)).astype(np.float32)
    for s in (1.0, 1.5):
        gx, _ = gradients(n, sigma_px=s)
        assert abs(float(gx[20:-20, 20:-20].std()) / _gradient_noise_gain(s) - 1) < 0.04


def test_bright_disc_on_fibre_texture_under_blur_is_measured(errors_vs_truth):
    """Seed 724 of the variety benchmark: a void as bright as the exposure behind a fibre plate, blur
    2.5 px: the discs are clearly visible, but where bright fibres and tiles touch them the ROI's Canny
    (thresholds set by the dark wall crescent and the texture) holds only 55-65 % of the rim, short of
    the 70 % a seed without floor points needs. Both holes are found through the band search and are
    right within 15 um (the 2.5 px blur's bias on a 22 um/px image), and any one off by more than the
    benchmark's 10 um is doubtful."""
    s = simulate_plate(724, image_size=(800, 600), texture="fibre", background="void", side_face="hidden",
                       blur_sigma_px=2.5, camera_tilt_deg=5.0, background_level=1.0, dist=(-0.25, 0.0, 0.0, 0.0, 0.0))
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    d_err, _, _, found = errors_vs_truth(s, m)
    assert found == len(s.truth["holes"]) == 2
    assert np.all(np.abs(d_err) < 0.015), d_err
    assert all("band_search" in h.quality["edge_choice"] for h in m.holes)
    for t in s.truth["holes"]:  # each measured hole against its own truth: ok means within 10 um
        h = min(m.holes, key=lambda x: np.linalg.norm(x.center_mm - np.asarray(t["center_mm"])))
        e = h.diameter_mm - t["diameter_mm"]
        assert abs(e) <= 0.010 or h.verdict == "doubtful", (e, h.verdict)


def test_hole_as_bright_as_the_top_is_refused_with_its_cause():
    """Seed 738: a plain plate over a void of the top's own grey level; only the wall's crescent shows
    (57 % of the turn). Refused, and the note says why: the inside and the top within 3 noise sigmas."""
    s = simulate_plate(738, image_size=(640, 480), texture="plain", background="void", side_face="visible",
                       mm_per_px=0.012, camera_tilt_deg=1.5, background_level=1.0, dist=(0.25, 0.0, 0.0, 0.0, 0.0))
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    assert not m.holes
    notes = [n for n in m.notes if "hole seed" in n]
    assert len(notes) == 1 and "as bright as the top" in notes[0] and "wall's crescent" in notes[0], notes


def test_wide_blur_with_scattered_rim_points_is_doubtful(errors_vs_truth):
    """Seed 713 of the variety benchmark at 800 x 600: blur 2.5 px, noise 3 gl, 0.03 mm/px, a dark hole
    in a plain plate. The rims' points scatter by 0.5-0.7 px and the diameters come out 6-19 um large
    (6608d07: verdict ok, two silently wrong); each is doubtful, naming the blur, and still within its
    own 2 u."""
    s = simulate_plate(713, image_size=(800, 600), texture="plain", background="table", backlight=True,
                       side_face="hidden", mm_per_px=0.03, blur_sigma_px=2.5, noise_sigma_gl=3.0, cloud_pitch_mm=0.07,
                       background_level=0.8, dist=(0.25, 0.0, 0.0, 0.0, 0.0))
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    d_err, _, _, found = errors_vs_truth(s, m)
    assert found == len(s.truth["holes"]) == 3
    for t in s.truth["holes"]:
        h = min(m.holes, key=lambda x: np.linalg.norm(x.center_mm - np.asarray(t["center_mm"])))
        e = h.diameter_mm - t["diameter_mm"]
        assert abs(e) <= 2 * h.u_diameter_mm, (e, h.u_diameter_mm)
        assert h.verdict == "doubtful" and any("blurred over" in w for w in h.quality["doubtful_because"])
    assert np.any(np.abs(d_err) > 0.010)  # the case the rule is for: off by more than the benchmark's 10 um
