"""Sub-pixel Canny against exactly rendered edges (area-integrated, Gaussian-blurred)."""

import numpy as np
import pytest
from scipy.special import erf

from fusedge.edges2d.subpixel import canny_subpixel, gradients
from fusedge.geometry.fit2d import fit_circle


def _render_line(x0, angle_deg, sigma=1.0, lo=40.0, hi=200.0, size=(120, 160), noise=0.0, rng=None):
    h, w = size
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    a = np.radians(angle_deg)
    n = np.array([np.cos(a), np.sin(a)])
    # Signed distance to the line through (x0, h/2) with normal n; pixel box (1/12) + PSF blur.
    d = (xx - x0) * n[0] + (yy - h / 2) * n[1]
    s = np.hypot(sigma, np.sqrt(1 / 12))
    img = lo + (hi - lo) * 0.5 * (1 + erf(d / (np.sqrt(2) * s)))
    if noise:
        img = img + rng.normal(0, noise, img.shape)
    return img, n


def test_straight_edge_subpixel_accuracy(rng):
    for x0 in (70.0, 70.25, 70.5, 70.8):
        for ang in (0.0, 17.0, 40.0):
            img, n = _render_line(x0, ang)
            e = canny_subpixel(img, sigma_px=1.0)
            keep = (e.uv_px[:, 1] > 10) & (e.uv_px[:, 1] < 110)
            d = (e.uv_px[keep, 0] - x0) * n[0] + (e.uv_px[keep, 1] - 60) * n[1]
            # Noise-free: the log-parabola along the pixel axis is exact for a Gaussian-blurred step
            # up to the Sobel/pixel-box deviation from a Gaussian profile (measured 2e-4 px; a plain
            # parabola gives 0.019 px, interpolating along the gradient up to 0.1 px). Bound 2e-3 px.
            keep &= (e.uv_px[:, 0] > 10) & (e.uv_px[:, 0] < 150)
            d = (e.uv_px[keep, 0] - x0) * n[0] + (e.uv_px[keep, 1] - 60) * n[1]
            assert np.abs(d).max() < 2e-3, (x0, ang, np.abs(d).max())
            # Normals point to the bright side.
            assert np.all(e.normal[keep] @ n > 0.99)


def test_noisy_circle_diameter_near_crb(rng):
    h, w, r, c = 200, 200, 60.3, (100.4, 99.7)
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    dist = np.hypot(xx - c[0], yy - c[1]) - r
    s = np.hypot(1.0, np.sqrt(1 / 12))
    img = 50 + 150 * 0.5 * (1 + erf(dist / (np.sqrt(2) * s))) + rng.normal(0, 2.0, (h, w))
    e = canny_subpixel(img.astype(np.float32), sigma_px=1.0)
    f = fit_circle(e.uv_px, robust=True)
    # D.1 bound per sample: 1.88 * (2/150) * sqrt(1.04) ~ 0.026 px; D.2: sigma_R ~ 0.026/sqrt(380).
    # Curvature bias ~ -(sigma^2)/(2R) ~ -0.01 px; allow 0.03 px on R and 0.02 px on the centre.
    assert abs(f.radius - r) < 0.03
    assert np.hypot(*(f.center - c)) < 0.02
    # The same image as 8-bit gives the same answer within quantisation (dtype invariance).
    e8 = canny_subpixel(np.clip(np.round(img), 0, 255).astype(np.uint8), sigma_px=1.0)
    assert abs(fit_circle(e8.uv_px).radius - r) < 0.04


def test_roi_mask_limits_edges():
    img, _ = _render_line(70.0, 0.0)
    mask = np.zeros((40, 40), bool)
    mask[:, :] = True
    e = canny_subpixel(img, mask=mask, bbox=(50, 40, 90, 80))
    assert len(e) > 0 and np.all((e.uv_px[:, 0] >= 49.5) & (e.uv_px[:, 0] <= 90))
    assert np.all((e.uv_px[:, 1] >= 40) & (e.uv_px[:, 1] < 80))


def test_weaker_parallel_edge_found_with_threshold_from_peak():
    """A side-face strip: a strong step and, 8 px beyond, a weak one (a third of its height). The
    default threshold (the 90th percentile of the ROI's gradient) rises above the weak edge's peak;
    ``high_fraction_of_peak`` keeps it. Both are located to 0.01 px (they are 8 px apart: > 5 sigma)."""
    h, w = 80, 120
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    s = np.hypot(1.0, np.sqrt(1 / 12))
    step = lambda x0: 0.5 * (1 + erf((xx - x0) / (np.sqrt(2) * s)))  # noqa: E731
    img = 40 + 40 * step(50.3) + 125 * step(58.3)  # weak step at 50.3, strong at 58.3
    mask = np.zeros((h, w), bool)
    mask[:, 40:70] = True
    default = canny_subpixel(img, mask=mask, sigma_px=1.0)
    peak = canny_subpixel(img, mask=mask, sigma_px=1.0, high_fraction_of_peak=0.25)
    rows = lambda e: (e.uv_px[:, 1] > 5) & (e.uv_px[:, 1] < 75)  # noqa: E731
    xd = default.uv_px[rows(default), 0]
    xp = peak.uv_px[rows(peak), 0]
    assert np.all(np.abs(xd - 58.3) < 0.01)  # the weak edge is lost
    weak, strong = xp[xp < 54], xp[xp >= 54]
    assert len(weak) > 60 and len(strong) > 60
    assert np.abs(weak - 50.3).max() < 0.01 and np.abs(strong - 58.3).max() < 0.01


@pytest.mark.parametrize("auto", [False, True])
def test_tiled_band_is_its_pieces_in_raster_order(rng, auto):
    """A band given as pieces (``tiles``): the sub-pixel step runs once on every piece's Canny pixels;
    the result must be each piece measured alone (same thresholds), merged in raster order. With the
    thresholds left to the function (``auto``): those of the whole band, from its pixels' gradient
    magnitudes (the whole image's gradients as the oracle: a piece's padded crop sees the same pixels)."""
    img, _ = _render_line(80.3, 25.0, size=(120, 200), noise=2.0, rng=rng)
    band = np.zeros(img.shape, bool)
    yy, xx = np.mgrid[0:120, 0:200]
    band[np.abs((xx - 80.3) * np.cos(np.radians(25)) + (yy - 60) * np.sin(np.radians(25))) < 12] = True
    tiles = []
    for a in range(0, 200, 48):
        piece = band[:, a:a + 48]
        rows = np.flatnonzero(piece.any(axis=1))
        if len(rows):
            tiles.append((piece[rows[0]:rows[-1] + 1], (a, rows[0], a + piece.shape[1], rows[-1] + 1)))
    assert len(tiles) >= 3
    kw = dict(sigma_px=1.0, high=30.0, low=12.0)
    if auto:
        gx, gy = gradients(img, sigma_px=1.0)
        vals = np.hypot(gx, gy)[band].astype(np.float64)
        high = max(0.25 * np.quantile(vals, 0.995), 4 * np.median(vals))
        kw = dict(sigma_px=1.0, high=float(high), low=float(high) / 2.5)
        whole = canny_subpixel(img, tiles=tiles, sigma_px=1.0, high_fraction_of_peak=0.25)
    else:
        whole = canny_subpixel(img, tiles=tiles, **kw)
    alone = [canny_subpixel(img, mask=m, bbox=b, **kw) for m, b in tiles]
    uv = np.concatenate([e.uv_px for e in alone])
    nrm = np.concatenate([e.normal for e in alone])
    mag = np.concatenate([e.magnitude for e in alone])
    # raster order of the edge pixels: the pixel is the rounded point along the axis it was not moved on
    pix = np.rint(uv).astype(int)
    order = np.lexsort((pix[:, 0], pix[:, 1]))
    assert len(whole) == len(uv) > 50
    assert np.array_equal(whole.uv_px, uv[order]) and np.array_equal(whole.normal, nrm[order])
    assert np.array_equal(whole.magnitude, mag[order])
