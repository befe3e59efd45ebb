"""refine._roi_noise_gl against the statistic it computes, written out with NumPy (float32 differences and
their 5 x 5 mean, np.quantile, np.mean): the same value bit for bit on 8- and 16-bit images (the integer
path: box sums and counts instead of float activities and a float quantile), on float images, with ties
(quantised low noise) and with a mask."""

import cv2
import numpy as np
import pytest

from fusedge.measure.refine import _roi_mask, _roi_noise_gl


def _reference_noise_gl(image, mask, bbox) -> float:
    x0, y0, x1, y1 = bbox
    f = image[y0:y1, x0:x1].astype(np.float32)
    d = np.abs(f[:, 1:] - f[:, :-1])
    act = cv2.blur(d, (5, 5), borderType=cv2.BORDER_REFLECT)
    ok = mask[:, 1:] & mask[:, :-1]
    d, act = d[ok], act[ok]
    v = d[act <= np.quantile(act, 1 / 3)].astype(np.float64)
    s0 = np.sqrt(np.mean(v * v))
    v = v[v <= 4 * max(s0, 0.5)]
    return float(np.sqrt(np.mean(v * v) / 2))


def _image(dtype, sigma_gl, seed, shape=(300, 420)):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    top = 4095 if dtype == np.uint16 else 255
    scale = top / 255
    img = scale * (90 + 40 * (np.sin(xx / 7.0) > 0.6) + 60 * (np.hypot(xx - 210, yy - 150) < 80)) \
        + rng.normal(0, sigma_gl * scale, shape)
    return img.astype(np.float32) if dtype == np.float32 else np.clip(np.rint(img), 0, top).astype(dtype)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("sigma_gl, seed", [(2.0, 1), (0.3, 2), (0.0, 3), (6.0, 4)])
def test_roi_noise_is_the_statistic(dtype, sigma_gl, seed):
    img = _image(dtype, sigma_gl, seed)
    th = np.linspace(0, 2 * np.pi, 721)
    circ = np.column_stack([np.cos(th), np.sin(th)])
    for polys_in, polys_out in (([np.array([210.3, 150.7]) + 120 * circ], [np.array([210.3, 150.7]) + 70 * circ]),
                                ([np.array([[20.0, 30.0], [400.0, 40.0], [390.0, 280.0], [25.0, 260.0]])], [])):
        mask, bbox = _roi_mask(polys_in, polys_out, img.shape)
        mask = mask.copy()  # (a view of the thread's work buffer)
        got = _roi_noise_gl(img, mask, bbox)
        want = _reference_noise_gl(img, mask, bbox)
        assert got == want or (np.isnan(got) and np.isnan(want)), (got, want)
