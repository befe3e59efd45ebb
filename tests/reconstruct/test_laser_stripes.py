"""Stripe extraction: synthetic stripes with a known centre, saturation, a second reflection, and the
real LaserMat frames (../shared/data/lasermat_laser_triangulation)."""

import cv2
import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.reconstruct.laser.stripes import _continuing, extract_stripe, skeleton_stripe, stripe_continuity


def _stripe_image(rng, *, w=200, h=120, sigma=1.4, amp=180.0, noise=1.5, sat=None, ghost=0.0, ghost_dy=15):
    """A tilted/curved Gaussian stripe row(c) = 50 + 0.07 c + 6 sin(c / 25); exact centres returned."""
    cols = np.arange(w)
    centre = 50.0 + 0.07 * cols + 6 * np.sin(cols / 25.0)
    rows = np.arange(h)[:, None]
    img = amp * np.exp(-((rows - centre[None, :]) ** 2) / (2 * sigma**2))
    if ghost:
        img += ghost * amp * np.exp(-((rows - centre[None, :] - ghost_dy) ** 2) / (2 * sigma**2))
    img = img + 10 + rng.normal(0, noise, size=img.shape)
    if sat is not None:
        img = np.minimum(img, sat)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), centre


@pytest.mark.parametrize("method, tol", [("gaussian", 0.05), ("centroid", 0.08)])
def test_subpixel_centre_against_truth(rng, method, tol):
    img, centre = _stripe_image(rng)
    st = extract_stripe(img, method=method)
    assert st.n_points == img.shape[1]  # one centre in every column
    err = st.uv_px[:, 1] - centre[st.uv_px[:, 0].astype(int)]
    # Noise 1.5 GL on a 180 GL Gaussian of sigma 1.4 px: the CRB (limits.md D.1 style) is ~0.01 px;
    # 8-bit rounding and the window truncation add a few hundredths; the centroid is biased by the
    # threshold cut, hence its looser tolerance.
    assert np.sqrt(np.mean(err**2)) < tol
    assert stripe_continuity(st.uv_px)["n_runs"] == 1


def test_saturated_stripe_centre(rng):
    # A stripe at 3x the sensor range: 5-7 px wide flat top at 255.
    img, centre = _stripe_image(rng, amp=700.0, sat=255.0)
    st = extract_stripe(img)
    assert st.saturated.mean() > 0.9
    err = st.uv_px[:, 1] - centre[st.uv_px[:, 0].astype(int)]
    # The unsaturated flanks fix the Gaussian: errors stay well below a pixel (0.1 px), whereas
    # argmax on the plateau would be off by up to ~3 px.
    assert np.sqrt(np.mean(err**2)) < 0.1


def test_second_reflection_rejected(rng):
    img, centre = _stripe_image(rng, ghost=0.4, ghost_dy=12)
    st = extract_stripe(img)
    err = st.uv_px[:, 1] - centre[st.uv_px[:, 0].astype(int)]
    assert st.n_points == img.shape[1]
    assert np.abs(err).max() < 0.3  # never the reflection, 12 px away
    # An equally bright reflection is ambiguous: those columns are dropped, not guessed.
    img2, _ = _stripe_image(rng, ghost=1.0, ghost_dy=12)
    st2 = extract_stripe(img2)
    assert st2.n_rejected_ambiguous > 0.5 * img2.shape[1]


@pytest.mark.parametrize("ghost_dy", [14, -14])
def test_saturated_stripe_told_from_its_saturated_reflection(rng, ghost_dy):
    # A stripe at 1.8x the sensor's range (sigma 1.8 px) and its reflection at 0.6 of it, 14 rows
    # below or above: both clip at 255, so their peaks are equal (ambiguous by the peak ratio), but
    # the stripe's plateau is wider: its summed brightness decides.  Every column keeps the stripe
    # (above: the reflection holds the first brightest row), never the reflection.
    img, centre = _stripe_image(rng, amp=460.0, sigma=1.8, sat=255.0, ghost=0.6, ghost_dy=ghost_dy)
    st = extract_stripe(img)
    assert st.n_rejected_ambiguous == 0 and st.n_points == img.shape[1]
    err = st.uv_px[:, 1] - centre[st.uv_px[:, 0].astype(int)]
    # as a saturated stripe alone (test_saturated_stripe_centre): the flanks fix the centre
    assert np.sqrt(np.mean(err**2)) < 0.1 and np.abs(err).max() < 0.3
    # a saturated reflection as bright as the stripe has as wide a plateau: still ambiguous, dropped
    img2, _ = _stripe_image(rng, amp=460.0, sigma=1.8, sat=255.0, ghost=1.0, ghost_dy=ghost_dy)
    assert extract_stripe(img2).n_rejected_ambiguous > 0.9 * img2.shape[1]


def test_continuing_nearest_or_any_kept_column():
    # kept: columns 0-9 on row 10, column 10 on row 50 (the other face of a step); candidates in
    # column 12 on row 10.2 / on row 30, in column 19 on row 10 (10 columns from the first stripe)
    # and in column 11 on row 50.5.  The nearest kept column on the left of column 12 is column 10
    # (row 50): only with nearest=False does the first candidate continue the stripe of columns 0-9.
    cols = np.arange(11)
    rows = np.r_[np.full(10, 10.0), 50.0]
    cand = np.array([[12, 10.2], [12, 30.0], [19, 10.0], [11, 50.5]])
    assert _continuing(cand, cols, rows).tolist() == [False, False, False, True]
    assert _continuing(cand, cols, rows, nearest=False).tolist() == [True, False, False, True]


@pytest.mark.parametrize("end_model", [True, False])
def test_blurred_tails_of_two_stripes_in_one_column_are_not_kept(end_model):
    # a face's stripe (row 40) begins at column 100.5 where another one (row 90, the platform
    # below the face's edge) ends at 99.5, both blurred along and across (sigma 1.3 px): the
    # columns between hold the two stripes' tails about equally bright (ambiguous). Neither tail
    # continues its stripe past the end (the trimming drops such a column where it is alone): no
    # point of either stripe lies more than 0.3 px beyond its true end
    from scipy.special import ndtr

    sig, cols, rows = 1.3, np.arange(200.0), np.arange(130.0)[:, None]
    img = 12.0 + sum(200.0 * np.exp(-0.5 * ((rows - r) / sig) ** 2) * ndtr(s * (cols - c) / sig)[None, :]
                     for r, c, s in ((40.0, 100.5, 1.0), (90.0, 99.5, -1.0)))
    st = extract_stripe(np.rint(img).astype(np.uint8), end_model=end_model)
    uv = st.all_uv_px
    face, below = uv[np.abs(uv[:, 1] - 40) < 2], uv[np.abs(uv[:, 1] - 90) < 2]
    assert st.n_rejected_ambiguous >= 1 and len(face) > 90 and len(below) > 90
    assert face[:, 0].min() > 100.5 - 0.3 and below[:, 0].max() < 99.5 + 0.3


def test_no_stripe_no_points(rng):
    img = np.clip(rng.normal(20, 2, size=(80, 100)), 0, 255).astype(np.uint8)
    img[:, 40:60] = 0  # nothing bright anywhere
    st = extract_stripe(img, min_peak=30)
    assert st.n_points == 0


def test_skeleton_is_the_papers_thin_line(rng):
    img, centre = _stripe_image(rng, sigma=2.0)
    sk = skeleton_stripe(img)
    # Skeleton pixels lie on the stripe (integer positions: within 1 px of the true centre).
    d = np.abs(sk[:, 1] - centre[sk[:, 0].astype(int)])
    assert np.median(d) <= 0.5 and d.max() <= 1.5
    st = extract_stripe(img, method="skeleton")
    assert st.n_points > 0.9 * img.shape[1]


def test_bad_method():
    with pytest.raises(InputError):
        extract_stripe(np.zeros((10, 10), np.uint8), method="nope")


LASERMAT = "lasermat_laser_triangulation"


def test_real_railway_wheel_profile(shared_data):
    """The 4096 x 3072 wheel frame: one continuous stripe (measured: columns 798-3611, 2814 centres,
    2 runs -- a single jump > 2 px where the profile is steep -- and no centre elsewhere)."""
    img = cv2.imread(str(shared_data / LASERMAT / "C0_p240_SD.png"), cv2.IMREAD_GRAYSCALE)
    st = extract_stripe(img)
    c = st.uv_px[:, 0]
    info = stripe_continuity(st.uv_px)
    span = c.max() - c.min() + 1
    assert st.n_points == span  # every column of the stripe's extent has exactly one centre
    assert 2700 <= st.n_points <= 2900
    assert info["n_runs"] <= 3
    assert c.min() > 700 and c.max() < 3700  # nothing in the dark margins
    # Sub-pixel: the fractional parts of the centres are spread evenly (integer positions would
    # pile up in one bin); each quarter holds 25 % +- 10 %.
    frac = np.mod(st.uv_px[:, 1], 1.0)
    share = np.histogram(frac, bins=4, range=(0, 1))[0] / len(frac)
    assert np.all(np.abs(share - 0.25) < 0.10)
    # Smooth: the per-centre noise from second differences (median |d2| = 0.674 * sqrt(6) sigma for
    # white noise) is measured at 0.12 px (speckle); a pixel-locked or jumping extractor gives > 0.3.
    sigma = np.median(np.abs(np.diff(st.uv_px[:, 1], 2))) / (0.674 * np.sqrt(6))
    assert sigma < 0.2


def test_real_exp3_lines(shared_data):
    """Set-up 3 frames: a horizontal line broken into 9 dashes by the target (measured: 346, 396,
    396 centres once the blurred segment ends are trimmed), all within a few rows of one straight line."""
    for name in ("exp3_250.jpg", "exp3_380.jpg", "exp3_510.jpg"):
        img = cv2.imread(str(shared_data / LASERMAT / name), cv2.IMREAD_GRAYSCALE)
        st = extract_stripe(img)
        assert 300 <= st.n_points <= 480, name
        ab = np.polyfit(st.uv_px[:, 0], st.uv_px[:, 1], 1)
        res = st.uv_px[:, 1] - np.polyval(ab, st.uv_px[:, 0])
        assert np.median(np.abs(res)) < 2.0, name


def test_real_gage_profile_transposed(shared_data):
    """laser_profile_over-gage.jpg: a vertical zig-zag stripe (13 teeth of the sawtooth gage) inside
    a 5-row white figure border.  Cropped and transposed (the extractor wants stripes across the
    columns) -- measured: 555 of 796 rows with a centre, in 45 runs (teeth and gaps), 5 ambiguous."""
    img = cv2.imread(str(shared_data / LASERMAT / "laser_profile_over-gage.jpg"), cv2.IMREAD_GRAYSCALE)
    crop = img[6:802, 6:786]
    st = extract_stripe(crop.T)
    assert 500 <= st.n_points <= 620
    # Every centre is on the stripe: the bright pixels of its row, within the teeth's span.
    x = st.uv_px[:, 1]  # column in the crop
    assert x.min() > 140 and x.max() < 290
    rows = st.uv_px[:, 0].astype(int)
    from scipy import ndimage

    near = ndimage.maximum_filter(crop, size=3)  # within a pixel of a bright stripe pixel
    # Measured: 540 of 555; the other 15 are on faint glow beside the teeth (peaks 26-60 GL, just
    # above the default 10 %-of-maximum threshold) and one off-centre fit in a saturated column.
    assert np.mean(near[rows, np.rint(x).astype(int)] > 100) > 0.95


def _segment_image(rng, c0, c1, *, w=160, h=60, row=30.3, slope=0.02, sigma=1.3, amp=150.0, noise=1.5):
    """A Gaussian line from column c0 to column c1 (fractional), blurred along it as across it (the
    sum of a dense row of isotropic Gaussian dots, as a lens images a line that stops at an edge)."""
    from scipy.special import erf

    cols = np.arange(w)[None, :]
    rows = np.arange(h)[:, None]
    centre = row + slope * (cols - c0)
    along = 0.5 * (erf((cols - c0) / (np.sqrt(2) * sigma)) - erf((cols - c1) / (np.sqrt(2) * sigma)))
    img = amp * along * np.exp(-((rows - centre) ** 2) / (2 * sigma**2)) + 10
    img = img + rng.normal(0, noise, size=img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_subpixel_segment_ends(rng):
    # Where a stripe stops at the edge of a face the kept columns end at a whole column, up to one
    # column inside the true end whatever the edge's position in the pixel grid; the sub-pixel ends
    # (where the brightness falls to half) follow it.  Truth: the segment's ends c0, c1.
    errs, whole = [], []
    for k in range(20):
        c0, c1 = 30.0 + k * 0.05 + 0.013, 120.0 + k * 0.07 + 0.031
        st = extract_stripe(_segment_image(rng, c0, c1))
        ends = st.end_uv_px
        assert ends.shape == (2, 2)
        e = np.sort(ends[:, 0])
        errs += [e[0] - c0, e[1] - c1]
        whole += [st.uv_px[0, 0] - c0, st.uv_px[-1, 0] - c1]
        # the end's row lies on the line (slope 0.02 px per column)
        row_true = 30.3 + 0.02 * (ends[:, 0] - c0)
        assert np.max(np.abs(ends[:, 1] - row_true)) < 0.1
    errs, whole = np.asarray(errs), np.asarray(whole)
    # Linear interpolation of the erf between two columns (sigma 1.3 px) and the 1.5 GL noise: a
    # few hundredths of a column; the whole-column ends scatter over [-0.5, +0.5) plus that bias.
    assert np.max(np.abs(errs)) < 0.1, errs
    assert np.ptp(whole) > 0.5
    assert np.all(np.isfinite(st.all_uv_px)) and len(st.all_uv_px) == st.n_points + 2


def test_ambiguous_columns_keep_both_stripes(rng):
    # Where a step's upper face and the surface below it are seen in the same columns, each column
    # holds two equally bright stripes: no per-column centre (ambiguous), but both centres are kept
    # apart (``ambiguous_uv_px``) for triangulation -- each where it continues the stripe of a nearby
    # unambiguous column.  Truth: rows 30.4 (columns >= 60) and 80.7 (columns < 66).  A reflection
    # as bright as the stripe (columns 100-139, 14 rows below it) continues nothing there: dropped.
    h, w = 120, 160
    rows = np.arange(h)[:, None]
    cols = np.arange(w)[None, :]
    img = 150 * np.exp(-((rows - 30.4) ** 2) / (2 * 1.3**2)) * (cols >= 60)
    img = img + 150 * np.exp(-((rows - 80.7) ** 2) / (2 * 1.3**2)) * (cols < 66)
    img = img + 140 * np.exp(-((rows - 44.4) ** 2) / (2 * 1.3**2)) * (cols >= 100) * (cols < 140)
    img = np.clip(np.rint(img + 10 + rng.normal(0, 1.5, img.shape)), 0, 255).astype(np.uint8)
    st = extract_stripe(img)
    assert st.n_rejected_ambiguous == 6 + 40
    assert not np.any((st.uv_px[:, 0] >= 60) & (st.uv_px[:, 0] < 66))
    amb = st.ambiguous_uv_px
    step = amb[amb[:, 0] < 70]
    assert len(step) == 12 and set(np.unique(step[:, 0]).astype(int)) == set(range(60, 66))
    upper, lower = step[step[:, 1] < 55, 1], step[step[:, 1] >= 55, 1]
    # intensity-weighted centroids of a symmetric profile: unbiased, noise ~0.02 px
    assert np.max(np.abs(upper - 30.4)) < 0.1 and np.max(np.abs(lower - 80.7)) < 0.1
    # in the reflection's columns only the stripe itself, next to where it is unambiguous (8 columns)
    refl = amb[amb[:, 0] >= 100]
    assert np.max(np.abs(refl[:, 1] - 30.4)) < 0.1
    assert set(refl[:, 0].astype(int)) == set(range(100, 108)) | set(range(132, 140))


def test_integer_and_float_frames_give_the_same_stripe(rng):
    # 8/16-bit frames take the integer path (thresholds as exact integer bounds, the background
    # subtracted only on the samples used); float frames take the float32 path: the same stripe
    img, _ = _stripe_image(rng, sat=200, ghost=0.6)
    img[:, 150:] = 0  # a segment end
    a = extract_stripe(img, saturation=200)
    b = extract_stripe(img.astype(np.float32), saturation=200)
    c = extract_stripe(img.astype(np.uint16) * 257, saturation=200 * 257)
    assert a.n_points > 100 and a.n_rejected_ambiguous == b.n_rejected_ambiguous == c.n_rejected_ambiguous
    for other in (b, c):
        np.testing.assert_allclose(other.uv_px, a.uv_px, rtol=0, atol=1e-9)
        np.testing.assert_allclose(other.end_uv_px, a.end_uv_px, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(other.saturated, a.saturated)


def test_saturated_stripe_and_reflection_on_the_simulated_block(tmp_path):
    # The benchmark's seed-14 set-up on a small scan: stripe at 450 GL (clipped at 255), defocus
    # 1.8 px, speckle 20 %, a reflection at half the stripe 14 rows below (clipped too where the
    # speckle is bright), 12 frames of one view across a 70 x 70 x 20 mm block with 5 mm pockets.
    # Most columns on the part hold two clipped runs; the stripe's is the wider.  Against the
    # simulator's truth: few columns left ambiguous (measured 3 %; 32 % by the peak ratio alone),
    # and the points on the top face away from its rims at the true height -- no reflection among
    # them (a reflection's point lies ~5 mm off; measured p99 0.18 mm, 98 % within 0.2 mm: the
    # defocused, speckled stripe's noise).
    from fusedge.reconstruct.laser.calib import read_laser_calibration
    from fusedge.reconstruct.laser.pipeline import triangulate_view
    from fusedge.sim.block import make_block
    from fusedge.sim.laser import simulate_laser_scan

    b = make_block(1, length_mm=70, width_mm=70, height_mm=20, pocket_depth_mm=5, notch_width_mm=14,
                   notch_depth_mm=10)
    d = tmp_path / "s"
    truth = simulate_laser_scan(d, seed=1, n_views=1, n_frames=12, image_size=(320, 240), y_range_mm=(-30, 30),
                                block=b, field_mm=125, peak=450.0, ghost=0.5, stripe_sigma_px=1.8, speckle=0.2)
    cal = read_laser_calibration(d / "laser.json", d)
    imgs = [cv2.imread(str(f.path), cv2.IMREAD_UNCHANGED) for f in cal.views[0].frames]
    sts = [extract_stripe(im, end_model=True) for im in imgs]
    amb = sum(s.n_rejected_ambiguous for s in sts)
    assert amb < 0.10 * sum(s.n_points + s.n_rejected_ambiguous for s in sts)
    P, _, _ = triangulate_view(cal, 0, imgs)
    Tb = np.asarray(truth["T_block_from_view0"])
    xy = P[:, :2] @ Tb[:2, :2].T + Tb[:2, 3]
    inner = np.ones(len(P), dtype=bool)  # on the top face, 1 mm and more from any rim
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            inner &= b.height_at(xy + np.array([dx, dy])) == b.height_mm
    err = np.abs(P[inner, 2] - b.height_mm)
    assert inner.sum() > 1000
    assert np.percentile(err, 99) < 0.3 and np.mean(err < 0.2) > 0.97


@pytest.mark.parametrize("ghost_dy", [12, -12])
def test_a_reflection_as_bright_as_the_stripe_told_by_its_offset(rng, ghost_dy):
    # the reflection model: a second line as bright as the stripe ``ghost_dy`` rows from it in every
    # column; told by its offset (reflection row - stripe row), every column keeps the stripe
    # (truth: the centres of _stripe_image), none the reflection; the wrong sign keeps none of them
    img, centre = _stripe_image(rng, ghost=1.0, ghost_dy=ghost_dy)
    st = extract_stripe(img, reflection_offset_px=float(ghost_dy))
    err = st.uv_px[:, 1] - centre[st.uv_px[:, 0].astype(int)]
    assert st.n_points >= img.shape[1] - 2 and st.n_reflection >= img.shape[1] - 2
    assert np.abs(err).max() < 0.3
    wrong = extract_stripe(img, reflection_offset_px=float(-ghost_dy))
    err_w = wrong.uv_px[:, 1] - centre[wrong.uv_px[:, 0].astype(int)]
    assert np.all(np.abs(err_w - ghost_dy) < 0.3)  # (the model is what decides: checked with its sign flipped)
    # without a model the columns stay ambiguous, and their two runs are handed out as pairs
    plain = extract_stripe(img)
    assert plain.n_rejected_ambiguous > 0.9 * img.shape[1] and len(plain.ambiguous_pairs_px) > 0.9 * img.shape[1]


def test_reflection_offset_is_learnt_where_the_stripe_lies_on_the_platform(rng):
    # pairs (col, row a, row b): the stripe on the platform (height 0) with its reflection 14 rows
    # below (height 6 mm: off the platform), in either order, plus columns on the part (both runs
    # off the platform: no sample); the offset is the reflection's, +14 (truth)
    from fusedge.reconstruct.laser.stripes import reflection_offset

    n = 120
    rows = 100 + rng.normal(0, 0.1, n)
    refl = rows + 14 + rng.normal(0, 0.1, n)
    swap = rng.random(n) < 0.5
    a, b = np.where(swap, refl, rows), np.where(swap, rows, refl)
    za, zb = np.where(swap, 6.0, 0.02), np.where(swap, 0.02, 6.0)
    pairs = np.column_stack([np.arange(n), a, b])
    part = np.column_stack([np.arange(40), rows[:40] - 30, rows[:40] - 16])
    got = reflection_offset(np.vstack([pairs, part]), np.r_[za, np.full(40, 20.0)], np.r_[zb, np.full(40, 26.0)])
    assert got == pytest.approx(14.0, abs=0.05)
    # too few platform columns, or offsets that do not agree (no consistent geometry): no model
    assert reflection_offset(pairs[:30], za[:30], zb[:30]) is None
    scattered = np.column_stack([np.arange(n), a, b + np.where(swap, 0, rng.normal(0, 3, n))])
    scattered[swap, 1] += rng.normal(0, 3, swap.sum())
    assert reflection_offset(scattered, za, zb) is None
