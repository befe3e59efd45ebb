"""Sub-pixel stripe ends (reconstruct.laser.stripe_ends) against the laser simulator's truth."""

import numpy as np
import pytest

from fusedge.reconstruct.laser.stripes import extract_stripe
from fusedge.sim.block import make_block
from fusedge.sim.laser import _Scene, make_rig, render_frame, view_poses


def _true_ends_px(block, T, rig, y0):
    """The top face's ends on the sheet at ``y0``: (K, 2) px and the outward sign along +x (K,)."""
    H = block.height_mm
    y = y0 + H * np.cos(np.radians(rig.laser_elev_deg)) / np.sin(np.radians(rig.laser_elev_deg))
    xs = np.arange(-90.0, 90.0, 0.002)
    Tbw = np.linalg.inv(T)
    xy = np.column_stack([xs, np.full_like(xs, y)])
    top = np.abs(block.height_at(xy @ Tbw[:2, :2].T + Tbw[:2, 3]) - H) < 1e-9
    i = np.flatnonzero(top[1:] != top[:-1])
    xe = 0.5 * (xs[i] + xs[i + 1])
    uv = rig.project(np.column_stack([xe, np.full_like(xe, y), np.full_like(xe, H)]))
    return uv, np.where(top[i], 1.0, -1.0)


def _end_errors(sigma, peak, speckle, n_frames=16, seed=3):
    """Outward error (px along the stripe) of every matched top-face end, and its outward sign."""
    block = make_block(seed)
    rig = make_rig(image_size=(640, 480))
    T = view_poses(block, [0], place_deg=3.0, rng=np.random.default_rng(seed))[0]
    scene = _Scene(block, T)
    rng = np.random.default_rng(seed)
    errs, sides = [], []
    for y0 in np.linspace(-80.0, 40.0, n_frames):
        img, _ = render_frame(scene, rig, float(y0), rng, stripe_sigma_px=sigma, peak=peak, speckle=speckle)
        ends = extract_stripe(img, end_model=True).end_uv_px
        uv, out = _true_ends_px(block, T, rig, float(y0))
        for (u, v), s in zip(uv, out):
            d = np.hypot(ends[:, 0] - u, ends[:, 1] - v) if len(ends) else np.array([np.inf])
            j = int(np.argmin(d))
            if d[j] < 3.0:
                errs.append((ends[j, 0] - u) * s)
                sides.append(s)
    return np.asarray(errs), np.asarray(sides)


@pytest.mark.parametrize("sigma, peak", [(1.0, 300.0), (2.2, 300.0), (1.3, 600.0)])
def test_stripe_ends_unbiased_against_the_simulator(sigma, peak):
    # The simulator's stripe ends where the sheet leaves the top face (outline, pocket rims); the
    # sub-pixel end is where the brightness along the stripe falls to half, for a sharp stripe
    # (sigma 1.0 px), a defocused one (2.2 px: the last-lit-column ends were 0.25 px outward) and
    # saturated cores (peak 600 on a 255 sensor), speckle 5 %.  Measured (16 frames, 49-56 ends):
    # mean outward error per side -0.02..+0.05 px, standard deviation 0.16-0.26 px (the
    # simulator's 0.1 mm sampling of the line alone scatters its end by 0.08 px).  Bounds: every
    # side's mean within 0.15 px (0.05 mm; ~3 standard errors), both sides' mean within 0.1 px
    # (a common shift), and the scatter below 0.4 px.
    errs, sides = _end_errors(sigma, peak, 0.05)
    assert len(errs) >= 45
    for s in (-1, 1):
        assert abs(np.mean(errs[sides == s])) < 0.15, (s, errs[sides == s])
    assert abs(np.mean(errs)) < 0.1
    assert np.std(errs) < 0.4


def test_nanmedian_matches_numpy():
    import warnings

    from fusedge.reconstruct.laser.stripe_ends import nanmedian

    a = np.random.default_rng(0).normal(size=(40, 9))
    a[a > 0.8] = np.nan
    a[5] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanmedian(a, axis=1)
    np.testing.assert_allclose(nanmedian(a, axis=1), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nanmedian(a.T, axis=0), want, rtol=0, atol=1e-12)


def test_frames_fitted_together_give_each_frames_own_ends():
    # extract_stripes fits the stripe-end model of all its frames at once (the pipeline's chunks):
    # every frame's ends must be exactly those of extract_stripe on that frame alone -- sharp,
    # defocused and saturated stripes (an end whose columns give no width takes its own frame's
    # median width), a frame without a stripe and a frame of noise among them.
    from fusedge.reconstruct.laser.stripes import extract_stripes

    block = make_block(5)
    rig = make_rig(image_size=(640, 480))
    T = view_poses(block, [0], place_deg=3.0, rng=np.random.default_rng(5))[0]
    scene = _Scene(block, T)
    rng = np.random.default_rng(5)
    frames = []
    for k, y0 in enumerate(np.linspace(-80.0, 40.0, 16)):
        # (sigma 0.6 px, peak 2000: ends whose columns give no width, some frames with no end that does)
        sigma, peak = [(1.0, 300.0), (2.2, 300.0), (1.3, 900.0), (0.6, 2000.0)][k % 4]
        frames.append(render_frame(scene, rig, float(y0), rng, stripe_sigma_px=sigma, peak=peak, speckle=0.1)[0])
    frames.insert(3, np.zeros((480, 640), np.uint8))
    frames.insert(7, rng.integers(0, 40, (480, 640)).astype(np.uint8))
    alone = [extract_stripe(f, end_model=True) for f in frames]
    together = extract_stripes(iter(frames), end_model=True)
    assert sum(len(s.end_uv_px) for s in alone) >= 30
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.end_uv_px, b.end_uv_px)
        np.testing.assert_array_equal(a.uv_px, b.uv_px)
    # without the model: the interpolated ends, frame by frame as extract_stripe's
    for a, b in zip((extract_stripe(f) for f in frames), extract_stripes(frames), strict=True):
        np.testing.assert_array_equal(a.end_uv_px, b.end_uv_px)
