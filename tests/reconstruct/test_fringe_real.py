"""Real 4-step fringe images (../shared/data/fpp_lens_4step: a lens in front of a flat board, 8-bit JPEG,
no calibration, one fringe frequency). Residuals stated are the ones measured on these files. The
``shared_data`` fixture is tests/conftest.py's (``$FUSEDGE_SHARED_DIR/data`` for a worktree elsewhere)."""

import cv2
import numpy as np
import pytest
from skimage.restoration import unwrap_phase

from fusedge.reconstruct.fringe.phase import wrap, wrapped_phase


def _load(shared_data, kind):
    d = shared_data / "fpp_lens_4step"
    if not d.is_dir():
        pytest.skip("fpp_lens_4step not present")
    frames = [cv2.imread(str(d / f"lens_{kind}_{a:03d}.jpg"), cv2.IMREAD_GRAYSCALE) for a in (0, 90, 180, 270)]
    return wrapped_phase(np.stack(frames))


def _crop(shared_data):
    return _load(shared_data, "crop")


def test_wrapped_phase_and_modulation_are_computed(shared_data):
    w = _crop(shared_data)
    assert w.phase.shape == w.modulation.shape == (512, 658)
    assert np.all(np.isfinite(w.phase)) and np.all(np.abs(w.phase) <= np.pi + 1e-6)
    # fringes on the board: modulation ~35 GL (measured median 34.5), the shadow beside the lens ~5
    assert 25 < np.median(w.modulation) < 45
    assert np.percentile(w.modulation, 1) < 10


def _fit_residual(u, deg):
    yy, xx = np.mgrid[: u.shape[0], : u.shape[1]]
    x, y = xx.ravel().astype(float), yy.ravel().astype(float)
    A = np.column_stack([x ** i * y ** j for i in range(deg + 1) for j in range(deg + 1 - i)])
    coef, *_ = np.linalg.lstsq(A, u.ravel(), rcond=None)
    return u.ravel() - A @ coef, coef


def test_board_phase_is_smooth_after_removing_a_plane(shared_data):
    w = _crop(shared_data)
    # board strips left and right of the lens (and of its shadow); the fringe period grows across
    # the board (projector perspective): measured 16.9 px on the left, 29.4 px on the right
    for cols, period in ((slice(0, 60), 16.9), (slice(570, 658), 29.4)):
        u = unwrap_phase(w.phase[:, cols].astype(np.float64))
        res, coef = _fit_residual(u, 1)
        # measured plane residual rms 0.074 / 0.069 rad (max 0.29 / 0.27): JPEG 8x8 blocks and noise;
        # the high-pass noise floor alone is 0.035 rad. A fringe-order error would be 2 pi.
        assert res.std() < 0.10 and np.abs(res).max() < 0.5
        assert 2 * np.pi / coef[2] == pytest.approx(period, rel=0.02)
    # the top strip spans the whole width: the fringe period changes across it (projector
    # perspective), so a plane leaves 4.3 rad; a cubic leaves 0.044 rad rms (measured)
    u = unwrap_phase(w.phase[:60].astype(np.float64))
    assert _fit_residual(u, 1)[0].std() > 1.0
    assert _fit_residual(u, 3)[0].std() < 0.06


def test_spatial_unwrap_matches_np_unwrap_on_board_rows(shared_data):
    # oracle for the 2-D unwrapper on a smooth region: np.unwrap along each row
    w = _crop(shared_data)
    u = unwrap_phase(w.phase[:60].astype(np.float64))
    for r in range(0, 60, 7):
        d = np.unwrap(w.phase[r].astype(np.float64)) - u[r]
        assert np.ptp(d) < 1e-9 and abs(d[0] / (2 * np.pi) - round(d[0] / (2 * np.pi))) < 1e-9


def test_lens_rim_phase_break_coincides_with_mean_image_edge(shared_data):
    w = _crop(shared_data)
    mean = cv2.GaussianBlur(w.mean, (0, 0), 1.0)
    mod = cv2.GaussianBlur(w.modulation, (0, 0), 1.0)
    z = np.exp(1j * w.phase.astype(np.float64))
    freq = cv2.GaussianBlur(np.angle(z[:, 1:] * np.conj(z[:, :-1])).astype(np.float32), (0, 0), 1.0)
    d_mean, d_phase = [], []
    for r in range(120, 301, 5):  # the lens' left rim, where it is a bright-to-dark edge in the mean image
        lo, hi = 30, 260
        c_mod = lo + np.argmin(mod[r, lo:hi])  # modulation break
        c_mean = lo + np.argmin(np.diff(mean[r, lo:hi])) + 0.5  # steepest drop of the mean image
        c_phase = lo + np.argmax(np.abs(np.diff(freq[r, lo:hi]))) + 1  # jump of the local fringe frequency
        d_mean.append(c_mean - c_mod)
        d_phase.append(c_phase - c_mod)
    d_mean, d_phase = np.abs(d_mean), np.abs(d_phase)
    # measured over 37 rows: mean-image edge 0.5-4.5 px from the modulation minimum (the rim is a
    # ~3 px wide dark band) except one row where the steepest drop is a dark speck 111 px away;
    # phase break 0-3 px from it
    assert np.median(d_mean) <= 3 and np.percentile(d_mean, 90) <= 5
    assert np.median(d_phase) <= 2 and d_phase.max() <= 4


def test_crop_and_full_frame_agree_where_they_overlap(shared_data):
    c = _crop(shared_data)
    o = _load(shared_data, "orig")
    res = cv2.matchTemplate(o.mean, c.mean, cv2.TM_CCOEFF_NORMED)
    _, score, _, (x, y) = cv2.minMaxLoc(res)
    assert score > 0.99 and (x, y) == (75, 200)  # the crop's offset in the full frame
    h, w = c.phase.shape
    dp = wrap(c.phase - o.phase[y:y + h, x:x + w])
    ok = (c.modulation > 10) & (o.modulation[y:y + h, x:x + w] > 10)
    # same capture, JPEG-encoded twice: measured median 0, rms 0.038 rad, 99th percentile 0.11 rad
    assert abs(np.median(dp[ok])) < 0.005
    assert np.sqrt(np.mean(dp[ok] ** 2)) < 0.06
    assert np.percentile(np.abs(dp[ok]), 99) < 0.2
    assert np.allclose(np.median(c.modulation), np.median(o.modulation[y:y + h, x:x + w]), rtol=0.02)


# ---- one period, no calibration: spatial unwrapping and the relative height map ----

def _relative(shared_data, kind):
    from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe_relative

    d = shared_data / "fpp_lens_4step"
    if not d.is_dir():
        pytest.skip("fpp_lens_4step not present")
    frames = np.stack([cv2.imread(str(d / f"lens_{kind}_{a:03d}.jpg"), cv2.IMREAD_GRAYSCALE) for a in (0, 90, 180, 270)])
    return reconstruct_fringe_relative(frames, saturation_level=255)


def _lens_interior(rel, erode_px=11):
    """The lens: the raised part of the relative height (Otsu over the largest region), eroded."""
    from skimage.filters import threshold_otsu

    ok = rel.labels == 1
    raised = ok & (rel.relative > threshold_otsu(rel.relative[ok]))
    n, lab = cv2.connectedComponents(raised.astype(np.uint8), connectivity=4)
    big = 1 + np.argmax(np.bincount(lab.ravel())[1:])
    return cv2.erode((lab == big).astype(np.uint8), np.ones((erode_px, erode_px), np.uint8)) > 0


@pytest.mark.parametrize("kind", ["crop", "orig"])
def test_lens_unwraps_to_a_smooth_dome(shared_data, kind):
    rel = _relative(shared_data, kind)
    lens = _lens_interior(rel)
    assert lens.sum() > 100_000  # measured 117 359 (crop) / 140 723 (orig) px
    u = rel.unwrapped.astype(np.float64)
    for axis in (0, 1):
        d2 = np.abs(np.diff(u, 2, axis=axis))
        inside = (np.take(lens, range(0, lens.shape[axis] - 2), axis=axis)
                  & np.take(lens, range(1, lens.shape[axis] - 1), axis=axis)
                  & np.take(lens, range(2, lens.shape[axis]), axis=axis))
        # an unwrapping error leaves a 2 pi step (second difference >= pi); measured max 0.55 rad
        assert np.all(d2[inside] < 1.0)
    # a dome: the relative height rises ~19 rad from rim to top (measured 18.5 / 19.3 rad), and a
    # 4th-degree surface leaves 0.24 / 0.25 rad rms (the JPEG noise floor is ~0.04 rad)
    yy, xx = np.nonzero(lens)
    v = rel.relative[lens]
    assert 15 < np.ptp(v) < 25
    A = np.column_stack([(xx / 100.0) ** i * (yy / 100.0) ** j for i in range(5) for j in range(5 - i)])
    c, *_ = np.linalg.lstsq(A, v, rcond=None)
    assert np.std(v - A @ c) < 0.35
    # jumps left inside the region are on the lens' left rim (a depth step in front of the board),
    # none inside the lens: measured 2 (crop) / 0 (orig)
    assert rel.stats["unwrap_jumps"] <= 4


def test_crop_and_full_frame_unwrap_to_the_same_phase(shared_data):
    c, o = _relative(shared_data, "crop"), _relative(shared_data, "orig")
    x, y = 75, 200  # the crop's offset in the full frame (test above)
    h, w = c.unwrapped.shape
    lens = _lens_interior(c) & (o.labels[y:y + h, x:x + w] > 0)
    d = (c.unwrapped - o.unwrapped[y:y + h, x:x + w])[lens].astype(np.float64)
    k = np.median(d) / (2 * np.pi)
    # the same fringe orders everywhere: one constant multiple of 2 pi, plus the JPEG difference
    # of the two files (measured rms 0.038 rad on the wrapped phase)
    assert abs(k - round(k)) < 0.01
    assert np.sqrt(np.mean((d - np.median(d)) ** 2)) < 0.06


def test_cli_relative_result_and_what_a_metric_one_needs(shared_data, cli, tmp_path):
    d = shared_data / "fpp_lens_4step"
    if not d.is_dir():
        pytest.skip("fpp_lens_4step not present")
    code, out, err = cli("reconstruct", "fringe", d, "--frames", "lens_crop_*.jpg", "--out", tmp_path / "r")
    assert code == 0, err
    assert "relative result only: a metric cloud needs a FRINGE.json" in out
    import tifffile

    for name in ("phase_wrapped", "phase_unwrapped", "relative_height", "phase_sigma"):
        a = tifffile.imread(tmp_path / "r" / f"{name}.tiff")
        assert a.shape == (512, 658) and a.dtype == np.float32
    wr = tifffile.imread(tmp_path / "r" / "phase_wrapped.tiff")
    assert np.nanmax(np.abs(wr)) <= np.pi + 1e-6
    sig = tifffile.imread(tmp_path / "r" / "phase_sigma.tiff")
    # sqrt(2/4) sigma_I / B: measured median 0.023 rad (sigma_I ~1.1 GL from the fit residual, B ~35 GL)
    assert 0.01 < np.nanmedian(sig) < 0.04
    # neither --calib nor --frames: one line, exit 2, no traceback
    code, out, err = cli("reconstruct", "fringe", d, "--out", tmp_path / "r2")
    assert code == 2 and "--calib FRINGE.json" in err and "--frames" in err and "Traceback" not in err
    assert not (tmp_path / "r2").exists()
