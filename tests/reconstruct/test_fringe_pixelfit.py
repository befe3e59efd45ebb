"""The joint per-pixel fit of partly saturated pixels against synthetic frames of known coordinate."""

import numpy as np
import pytest

from fusedge.reconstruct.fringe.pixelfit import fit_pixel_coordinates, profile_harmonics

PERIODS = (16.0, 128.0, 1200.0)


def _frames(u, O, G, gamma, kappa, noise, rng, n=4):
    """{period: (n, 1, P)} of O + G ((1 + cos)/2)^gamma, harmonics of the finest period attenuated by
    exp(-kappa h^2 (16 / p)^2) (built from the direct Fourier series of the profile, 4096 samples),
    clipped at 255 after the noise."""
    t = 2 * np.pi * np.arange(4096) / 4096
    spec = np.fft.rfft(((1 + np.cos(t)) / 2) ** gamma)
    out = {}
    for p in PERIODS:
        h = np.arange(spec.size)
        prof = np.fft.irfft(spec * np.exp(-kappa * h ** 2 * (16.0 / p) ** 2), 4096)
        st = []
        for k in range(n):
            th = np.mod(2 * np.pi * u / p - 2 * np.pi * k / n, 2 * np.pi)
            v = np.interp(th, np.r_[t, 2 * np.pi], np.r_[prof, prof[0]])
            st.append(np.clip(O + G * v + rng.normal(0, noise, u.shape), 0, 255))
        out[p] = np.stack(st)[:, None, :]
    return out


def test_profile_harmonics_rebuild_the_fringe():
    c = profile_harmonics(2.2)
    t = np.linspace(0, 2 * np.pi, 97)
    rebuilt = sum(ch * np.cos(h * t) for h, ch in enumerate(c))
    assert np.max(np.abs(rebuilt - ((1 + np.cos(t)) / 2) ** 2.2)) < 1e-4  # 8 harmonics
    assert np.allclose(profile_harmonics(None)[:2], [0.5, 0.5]) and np.allclose(profile_harmonics(None)[2:], 0)


def test_saturated_pixels_get_the_true_coordinate_with_their_stated_noise(rng):
    P, noise, kappa = 6000, 0.5, 0.05
    u = rng.uniform(0, 1023, P)
    O = rng.uniform(10, 60, P)
    G = rng.uniform(220, 1500, P)  # the fringe's peak saturates: 1 .. 3 clean frames of 4 per period
    fr = _frames(u, O, G, 2.2, kappa, noise, rng)
    fit = fit_pixel_coordinates(fr, np.arange(P), gamma=2.2, saturation_level=255.0, coordinate_range_px=1024,
                                kappa=np.full(P, kappa), noise_gl=np.full(P, noise))
    clean_fine = (fr[16.0][:, 0] < 255).sum(axis=0)
    assert np.array_equal(fit.n_fine, clean_fine)
    for q in (1, 2, 3):
        assert (clean_fine == q).sum() > 200  # every case is there
    z = (fit.coordinate_px - u) / fit.sigma_px
    # oracle: the drawn coordinate. Accepted pixels: none off by a fringe order or beyond 5 sigma,
    # and the stated sigma is the spread (rms of z within 10 % of 1)
    assert fit.ok.mean() > 0.8
    for q in (1, 2, 3):
        sel = fit.ok & (clean_fine == q)
        assert sel.sum() > 100
        assert np.max(np.abs(z[sel])) < 5
        assert abs(np.sqrt(np.mean(z[sel] ** 2)) - 1) < 0.1
    # the fit recovers the shared offset and gain, and the fine modulation G c1 exp(-kappa)
    assert np.median(np.abs(fit.gain[fit.ok] / G[fit.ok] - 1)) < 0.01
    assert np.allclose(fit.modulation, fit.gain * profile_harmonics(2.2)[1] * np.exp(-kappa))
    # one clean fine frame: its phase is two-fold ambiguous without the coarse frames; accepted only
    # when the other minimum is far in chi2 (the coarse periods tell them apart)
    assert np.all(fit.separation[fit.ok] > 25)


def test_pixels_without_a_clean_fine_frame_are_refused(rng):
    P = 500
    u = rng.uniform(0, 1023, P)
    fr = _frames(u, np.full(P, 250.0), np.full(P, 400.0), 2.2, 0.05, 0.5, rng)
    clean_fine = (fr[16.0][:, 0] < 255).sum(axis=0)
    fit = fit_pixel_coordinates(fr, np.arange(P), gamma=2.2, saturation_level=255.0, coordinate_range_px=1024,
                                kappa=np.full(P, 0.05), noise_gl=np.full(P, 0.5))
    assert (clean_fine == 0).sum() > 50
    assert not np.any(fit.ok & (clean_fine == 0))


def _lut_three_step_u(fr, u_true, gamma):
    """The N = 3 gamma-table estimate of the finest coordinate (its fringe order from the truth)."""
    from fusedge.reconstruct.fringe.phase import wrapped_phase

    ph = wrapped_phase(fr[16.0], gamma=gamma).phase[0].astype(np.float64)
    frac = ph * 16.0 / (2 * np.pi)
    return frac + np.round((u_true - frac) / 16.0) * 16.0


def test_three_step_fit_with_the_shared_offset_and_gain_beats_the_gamma_table(rng):
    # N = 3 at gamma 2.2: the three frames of one period fix O, G and the phase exactly, and the
    # gamma table's inverse amplifies the noise by 0.45 .. 2.2 with the phase. With O, G shared by
    # the coarse periods' frames the coordinate's noise is the profile's own (oracle: the drawn u)
    P, noise, kappa = 20000, 1.0, 0.03
    u = rng.uniform(0, 1023, P)
    O, G = rng.uniform(15, 40, P), rng.uniform(120, 200, P)  # nothing saturates
    fr = _frames(u, O, G, 2.2, kappa, noise, rng, n=3)
    lut = _lut_three_step_u(fr, u, 2.2)
    fit = fit_pixel_coordinates(fr, np.arange(P), gamma=2.2, saturation_level=255.0, coordinate_range_px=1024,
                                kappa=np.full(P, kappa), noise_gl=np.full(P, noise), start_px=lut, single=True)
    assert fit.ok.mean() > 0.999
    err = fit.coordinate_px - u
    # the table's noise alone: its error less its mean in 64 phase bins (the table ignores kappa)
    bins = np.digitize(np.mod(u, 16.0), np.linspace(0, 16.0, 65))
    err_lut = lut - u
    for b in range(1, 65):
        err_lut[bins == b] -= err_lut[bins == b].mean()
    # Cramer-Rao bound with O, G known: sigma_u = noise / (G 2 pi / 16 sqrt(sum_k F'(theta_k)^2)),
    # F the attenuated profile (its derivative by the Fourier series of the emitted fringe)
    t = 2 * np.pi * np.arange(4096) / 4096
    spec = np.fft.rfft(((1 + np.cos(t)) / 2) ** 2.2) / 4096
    h = np.arange(spec.size)
    amp = 2 * spec.real * np.exp(-kappa * h ** 2)
    info = 0
    for k in range(3):
        th = 2 * np.pi * u / 16.0 - 2 * np.pi * k / 3
        info = info + (np.sin(np.outer(th, h[1:40])) @ (h[1:40] * amp[1:40])) ** 2
    crb = noise / (G * 2 * np.pi / 16.0 * np.sqrt(info))
    rms, rms_lut, rms_crb = (np.sqrt(np.mean(x ** 2)) for x in (err, err_lut, crb))
    # measured: the fit 1.03 x the bound with O, G known (they are fitted too), the table's noise 1.24 x
    assert rms_crb <= rms < 1.05 * rms_crb
    assert rms < 0.9 * rms_lut
    # unbiased in every phase bin
    bins = np.digitize(np.mod(u, 16.0), np.linspace(0, 16.0, 9))
    se = np.sqrt(np.mean(err ** 2) / (P / 8))
    assert max(abs(np.mean(err[bins == b])) for b in range(1, 9)) < 4 * se
    # the stated sigma is the spread
    assert abs(np.sqrt(np.mean((err / fit.sigma_px) ** 2)) - 1) < 0.05
    # the chi2 of 9 frames - 3 unknowns: mean 6
    assert np.mean(fit.chi2) == pytest.approx(6.0, rel=0.05)
    # float32 arithmetic: the same coordinate to 1e-3 px
    f64 = fit_pixel_coordinates(fr, np.arange(2000), gamma=2.2, saturation_level=255.0, coordinate_range_px=1024,
                                kappa=np.full(2000, kappa), noise_gl=np.full(2000, noise), start_px=lut[:2000])
    assert np.max(np.abs(f64.coordinate_px - fit.coordinate_px[:2000])) < 1e-3


@pytest.mark.parametrize("kappa", [0.0, 0.03, 0.3])
def test_attenuation_is_fitted_from_the_frames(rng, kappa):
    from fusedge.reconstruct.fringe.pixelfit import fit_attenuation

    P = 4000
    u = rng.uniform(0, 1023, P)
    fr = _frames(u, rng.uniform(15, 40, P), rng.uniform(120, 200, P), 2.2, kappa, 1.0, rng, n=3)
    start = _lut_three_step_u(fr, u, 2.2)
    k = fit_attenuation(fr, np.arange(P), start, gamma=2.2, saturation_level=255.0, coordinate_range_px=1024)
    # measured 0.0003 off at 0.03, 0.001 at 0.3 (0.002 biases the 3-step coordinate by ~0.1 of its noise)
    assert k == pytest.approx(kappa, abs=0.002)


def test_nan_inputs_are_missing_frames_or_refused_pixels_without_warnings(rng):
    import warnings

    P = 400
    u = rng.uniform(0, 1023, P)
    fr = {p: st.astype(np.float32) for p, st in _frames(u, np.full(P, 30.0), np.full(P, 180.0), 2.2, 0.03, 0.5,
                                                         rng).items()}
    fr[128.0][1, 0, :100] = np.nan  # one frame of a coarse period missing: still 11 clean frames
    noise = np.full(P, 0.5)
    noise[100:110] = np.nan
    kappa = np.full(P, 0.03)
    kappa[110:120] = np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from the NaN
        fit = fit_pixel_coordinates(fr, np.arange(P), gamma=2.2, saturation_level=255.0, coordinate_range_px=1024,
                                    kappa=kappa, noise_gl=noise)
    assert not fit.ok[100:120].any()
    good = np.r_[0:100, 120:P]
    assert fit.ok[good].mean() > 0.99
    # the missing frame is neither a clean one nor a saturated one: the coordinate stays within
    # 5 sigma of the truth (a frame taken as saturated would have pulled it off)
    z = (fit.coordinate_px[:100] - u[:100]) / fit.sigma_px[:100]
    assert np.max(np.abs(z)) < 5


@pytest.mark.parametrize("gamma", [1.0, 1.8, 2.6])
def test_gamma_is_fitted_from_three_step_frames_with_an_honest_standard_error(rng, gamma):
    from fusedge.reconstruct.fringe.pixelfit import fit_gamma

    P, kappa = 4000, 0.03
    u = rng.uniform(0, 1023, P)
    fr = _frames(u, rng.uniform(15, 40, P), rng.uniform(120, 200, P), gamma, kappa, 1.0, rng, n=3)
    blocks = np.arange(P) % 8
    fit = fit_gamma(fr, np.arange(P), lambda g: _lut_three_step_u(fr, u, g), saturation_level=255.0,
                    coordinate_range_px=1024, blocks=blocks)
    assert fit.reason is None and 0 < fit.std < 0.005
    # oracle: the drawn gamma, within 3 stated standard errors (measured 0.1 - 1.4)
    assert abs(fit.value - gamma) < 3 * fit.std
    assert fit.gamma is None if gamma == 1.0 else fit.gamma == pytest.approx(fit.value, abs=5e-5)
    assert fit.kappa == pytest.approx(kappa, abs=0.003)
    # one period: not identifiable (its three frames fix offset, modulation and phase exactly)
    one = fit_gamma({16.0: fr[16.0]}, np.arange(P), lambda g: _lut_three_step_u(fr, u, g), saturation_level=255.0,
                    coordinate_range_px=1024)
    assert one.gamma is None and one.reason is not None and "one fringe period" in one.reason
