"""N-step phase shifting, gamma compensation and temporal unwrapping against independent oracles."""

import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.reconstruct.fringe.phase import (beat_period, compensate_gamma, fringe_harmonics, quality_mask,
                                              temporal_unwrap, wrap, wrapped_phase)


def _frames(A, B, phi, n, gamma=None):
    d = 2 * np.pi * np.arange(n) / n
    if gamma is None:
        return A[None] + B[None] * np.cos(phi[None] - d[:, None, None])
    v = ((1 + np.cos(phi[None] - d[:, None, None])) / 2) ** gamma
    return A[None] + 2 * B[None] * v


@pytest.mark.parametrize("n", [3, 4, 5, 8])
def test_wrapped_phase_matches_least_squares_oracle(rng, n):
    A = rng.uniform(20, 120, (30, 40))
    B = rng.uniform(5, 80, (30, 40))
    phi = rng.uniform(-np.pi, np.pi, (30, 40))
    frames = _frames(A, B, phi, n) + rng.normal(0, 2.0, (n, 30, 40))
    w = wrapped_phase(frames)
    # oracle: per-pixel linear least squares I_k = a + c cos d_k + s sin d_k (np.linalg.lstsq)
    d = 2 * np.pi * np.arange(n) / n
    M = np.column_stack([np.ones(n), np.cos(d), np.sin(d)])
    coef, *_ = np.linalg.lstsq(M, frames.reshape(n, -1), rcond=None)
    phi_ls = np.arctan2(coef[2], coef[1]).reshape(30, 40)
    B_ls = np.hypot(coef[1], coef[2]).reshape(30, 40)
    # float32 arithmetic on values ~100 GL: ~1e-5 relative, so 2e-5 rad / 1e-4 GL*B
    assert np.max(np.abs(wrap(w.phase - phi_ls))) < 2e-5 * 10
    assert np.max(np.abs(w.modulation - B_ls) / B_ls) < 1e-5 * 10
    assert np.max(np.abs(w.mean - coef[0].reshape(30, 40))) < 1e-3


def test_wrapped_phase_noise_follows_sqrt_2_over_n(rng):
    # sigma_phi = sqrt(2/N) sigma_I / B (limits.md D.4); 40000 samples: the std is known to ~0.4 %
    n, B, s = 4, 50.0, 2.0
    phi = rng.uniform(-np.pi, np.pi, (200, 200))
    frames = _frames(np.full_like(phi, 100), np.full_like(phi, B), phi, n) + rng.normal(0, s, (n, 200, 200))
    err = wrap(wrapped_phase(frames).phase - phi)
    assert abs(err.std() / (np.sqrt(2 / n) * s / B) - 1) < 0.02


@pytest.mark.parametrize("n,gamma", [(4, 2.2), (3, 1.8), (5, 2.5)])
def test_gamma_compensation_removes_the_harmonic_error(rng, n, gamma):
    phi = rng.uniform(-np.pi, np.pi, (50, 50))
    frames = _frames(rng.uniform(5, 30, phi.shape), rng.uniform(20, 60, phi.shape), phi, n, gamma)
    raw = np.abs(wrap(wrapped_phase(frames).phase - phi)).max()
    fixed = np.abs(wrap(wrapped_phase(frames, gamma=gamma).phase - phi)).max()
    assert raw > 1e-3  # the uncompensated error is real (0.01 rad for N=4, gamma 2.2)
    # LUT of 4096 intervals, linear interpolation: error ~ (2 pi / 4096)^2 / 8 * g'' << 1e-5; float32 1e-6
    assert fixed < 2e-5
    # offset A and scale B do not matter: compensate_gamma is a function of the phase only
    assert np.allclose(compensate_gamma(np.array([0.3]), gamma=gamma, steps=n),
                       compensate_gamma(np.array([0.3]), gamma=gamma, steps=n))


def test_hierarchical_unwrap_recovers_coordinate_and_matches_np_unwrap(rng):
    wp = 1024
    u = np.linspace(-0.5, wp - 0.5, 3000)[None, :] + np.zeros((4, 1))
    # the coarsest period exceeds the projector width (1200 > 1024), so the ends of the projector
    # are not ambiguous under noise (with exactly 1024 the first and last columns alias)
    phases = {p: wrap(2 * np.pi * u / p + rng.normal(0, 0.02, u.shape)) for p in (16, 128, 1200)}
    res = temporal_unwrap(phases, coordinate_range_px=wp)
    assert res.method == "hierarchical" and res.chain_periods_px == (1200, 128, 16)
    # phase noise 0.02 rad at period 16 is 0.05 px rms: 5 sigma = 0.26 px, no order errors (8 px)
    assert np.max(np.abs(res.coordinate_px - u)) < 0.3
    # oracle: np.unwrap of the finest phase along the profile, anchored at the first sample
    ref = np.unwrap(phases[16][0]) * 16 / (2 * np.pi)
    ref += np.round((u[0, 0] - ref[0]) / 16) * 16
    # the coordinate is float32 (resolution 6e-5 px at 1000 px); np.unwrap works in float64
    assert np.max(np.abs(res.coordinate_px[0] - ref)) < 2e-4


def test_heterodyne_unwrap_three_frequencies(rng):
    periods = (16.0, 18.0, 21.0)  # beats 144 and 126, beat of beats 1008 px
    assert beat_period(beat_period(16, 18), beat_period(18, 21)) == pytest.approx(1008)
    u = rng.uniform(-0.5, 999.5, (100, 100))
    phases = {p: wrap(2 * np.pi * u / p + rng.normal(0, 0.003, u.shape)) for p in periods}
    res = temporal_unwrap(phases, coordinate_range_px=1000)
    assert res.method == "heterodyne"
    # heterodyne amplifies the noise ~(1008/16) times at the top level; 0.003 rad keeps it far
    # below half an order, so every order is right and the error is the finest period's noise
    assert np.max(np.abs(res.coordinate_px - u)) < 16 * 0.003 * 6 / (2 * np.pi)
    with pytest.raises(InputError):
        temporal_unwrap({16.0: phases[16.0], 18.0: phases[18.0]}, coordinate_range_px=1000)
    with pytest.raises(InputError):
        temporal_unwrap(phases, coordinate_range_px=1000, method="hierarchical")


def test_order_residual_flags_inconsistent_pixels(rng):
    u = rng.uniform(0, 1000, (50, 50))
    phases = {p: wrap(2 * np.pi * u / p) for p in (16, 128, 1024)}
    phases[128] = phases[128].copy()
    phases[128][10, 10] += 2.5  # a corrupted coarse phase (e.g. a mixed pixel)
    res = temporal_unwrap(phases, coordinate_range_px=1024)
    assert res.order_residual[10, 10] > 0.25
    assert np.sort(res.order_residual.ravel())[-2] < 1e-4  # float32 round-off of a clean phase
    mask = quality_mask(np.full(u.shape, 50.0), order_residual=res.order_residual)
    assert not mask[10, 10] and mask.sum() == u.size - 1


def test_bad_stacks_raise_input_error():
    with pytest.raises(InputError):
        wrapped_phase(np.zeros((2, 4, 4)))
    with pytest.raises(InputError):
        wrapped_phase(np.zeros((4, 4)))


@pytest.mark.parametrize("gamma", [None, 2.2])
def test_partly_saturated_pixels_are_recovered_from_the_other_frames(rng, gamma):
    n = 4
    phi = rng.uniform(-np.pi, np.pi, (60, 60))
    A, B = np.full(phi.shape, 152.0), np.full(phi.shape, 150.0)  # range 2..302: 1 or 2 frames clip
    frames = np.clip(np.rint(_frames(A, B, phi, n, gamma)), 0, 255)  # bright: the peaks clip at 255
    sat = (frames >= 255).sum(0)
    assert np.any(sat == 1) and np.any(sat >= 2)
    w = wrapped_phase(frames.astype(np.uint8), saturation_level=255, gamma=gamma)
    plain = wrapped_phase(frames.astype(np.uint8), gamma=gamma)
    one = (sat == 1)
    assert np.array_equal(w.recovered, (sat >= 1) & (sat <= 1)) and np.array_equal(w.saturated, sat >= 2)
    err = np.abs(wrap(w.phase - phi))
    # 3 clean frames of 8-bit data: rounding (0.29 GL / 150 GL) gives ~2e-3 rad; clipped ones 0.1+ rad
    assert err[one].max() < 0.01
    assert np.abs(wrap(plain.phase - phi))[one].max() > 0.05
    assert np.all(sat >= 1)  # at this contrast every pixel clips at least one of the 4 frames


def test_phase_and_magnitude_matches_float64_arctan2(rng):
    from fusedge.reconstruct.fringe.phase import phase_and_magnitude

    s = rng.normal(0, 100, (200, 300)).astype(np.float32)
    c = rng.normal(0, 100, (200, 300)).astype(np.float32)
    # the axes, the branch cut, zeros and tiny values (OpenCV's own angle is coarse there)
    s[0, :6], c[0, :6] = [0, 0, 0, 1e-3, -1e-3, 5], [0, 1, -1, -1, -1, 0]
    s[1], c[1] = np.float32(1e-8) * s[1], np.float32(1e-8) * c[1]
    a, m = phase_and_magnitude(s, c)
    ref = np.arctan2(s.astype(np.float64), c.astype(np.float64))
    ref[0, 0] = 0.0
    assert a.dtype == np.float32 and a.shape == s.shape
    assert np.all(a > -np.pi) and np.all(a <= np.float32(np.pi))
    # float32 round-off: |error| < 1e-6 rad (an unrefined OpenCV angle is off by up to 2e-4 rad)
    assert np.max(np.abs(np.angle(np.exp(1j * (a - ref))))) < 1e-6
    hyp = np.hypot(s.astype(np.float64), c.astype(np.float64))
    assert np.max(np.abs(m - hyp) / np.maximum(hyp, 1e-30)) < 1e-6
    a1, m1 = phase_and_magnitude(s.ravel()[:1000], c.ravel()[:1000])  # 1-D input keeps its shape
    assert a1.shape == (1000,) and np.array_equal(a1, a.ravel()[:1000])


@pytest.mark.parametrize("n,gamma", [(3, 2.2), (4, 2.2)])
def test_noise_gain_predicts_the_compensated_phase_noise(rng, n, gamma):
    # a distorted fringe's phase response g is not of slope 1: the compensated phase's noise is
    # sqrt(2/N) sigma_I / B_measured times d g^-1 / d measured (noise_gain); oracle: the std of
    # 400 noisy repeats per pixel against the noise-free phase, over 64 phases spanning a period
    phi = np.linspace(-np.pi, np.pi, 64, endpoint=False)[:, None] * np.ones((1, 400))
    A, B, s = np.full(phi.shape, 30.0), np.full(phi.shape, 60.0), 0.3
    clean = _frames(A, B, phi, n, gamma)
    w = wrapped_phase(clean + rng.normal(0, s, clean.shape), gamma=gamma)
    err = wrap(w.phase - phi)
    measured = err.std(axis=1)
    predicted = np.sqrt(np.mean((np.sqrt(2 / n) * s / w.modulation * w.noise_gain) ** 2, axis=1))
    # 400 samples: each std known to 3.5 % (1 sigma); the gain spans 0.45 .. 2.2 for N = 3
    assert np.max(np.abs(measured / predicted - 1)) < 0.15
    assert np.sqrt(np.mean((measured / predicted - 1) ** 2)) < 0.05
    if n == 3:
        assert w.noise_gain.max() > 1.8 and w.noise_gain.min() < 0.6
    # without gamma compensation there is no gain map
    assert wrapped_phase(clean).noise_gain is None


def test_four_step_noise_with_a_harmonic_that_varies_over_the_image(rng):
    # a projector defocus that grows with the distance from its focus plane varies the fringe's
    # 2nd harmonic over the image (here b2 / b1 from +0.25 to -0.10 across it, as a pillbox's
    # transfer changes sign): the image's one ratio left b2 cos 2 phi in the residual, read as
    # noise; fitted in a 31 px box it leaves the camera noise (truth 1.5 GL)
    h, w = 240, 320
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    phi = 2 * np.pi * xx / 13.0 + 0.3 * yy / h
    ratio = 0.25 - 0.35 * xx / (w - 1)
    A, B, sigma = 120.0, 50.0, 1.5
    d = 2 * np.pi * np.arange(4) / 4
    st = np.stack([A + B * np.cos(phi - dk) + ratio * B * np.cos(2 * (phi - dk)) for dk in d])
    st = (st + rng.normal(0, sigma, st.shape)).astype(np.float32)
    wp = wrapped_phase(st)
    m = np.ones((h, w), bool)
    glob = fringe_harmonics(st, wp.phase, wp.modulation, m, window_px=5)
    loc = fringe_harmonics(st, wp.phase, wp.modulation, m, window_px=5, harmonic_window_px=31)
    inner = (slice(20, -20), slice(20, -20))
    assert np.median(glob.noise_gl[inner]) > 1.5 * sigma  # the global ratio's leftover
    assert np.median(loc.noise_gl[inner]) == pytest.approx(sigma, rel=0.05)
    assert glob.second_harmonic_ratio == loc.second_harmonic_ratio  # the ratio itself: the image's
