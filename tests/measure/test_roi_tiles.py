"""A hole's annular ROI cut into squares (refine._grid_tiles): the pieces are disjoint, together the
whole ROI, and the ROI's image noise computed on them is the value computed on the whole box."""

import numpy as np
import pytest

from fusedge.measure.refine import _grid_tiles, _roi_mask, _roi_noise_gl


def _annulus(cx, cy, r_in, r_out, shape):
    th = np.linspace(0, 2 * np.pi, 721)
    circ = np.column_stack([np.cos(th), np.sin(th)])
    return _roi_mask([np.array([cx, cy]) + r_out * circ], [np.array([cx, cy]) + r_in * circ], shape)


@pytest.mark.parametrize("cx, cy, r_in, r_out", [(400.3, 380.7, 250.0, 318.0), (150.0, 620.0, 180.0, 260.0),
                                                 (300.0, 300.0, 40.0, 60.0)])
def test_grid_tiles_cover_the_roi_and_give_its_noise(cx, cy, r_in, r_out):
    shape = (700, 900)
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    # Texture (stripes, a bright disc) and noise of 2 grey levels: the flattest third is not everywhere.
    img = 90 + 40 * (np.sin(xx / 7.0) > 0.6) + 60 * (np.hypot(xx - cx, yy - cy) < r_in) + rng.normal(0, 2, shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    mask, bbox = _annulus(cx, cy, r_in, r_out, shape)
    tiles = _grid_tiles(mask, bbox)
    x0, y0 = bbox[:2]
    cover = np.zeros(mask.shape, np.int32)
    for m, (tx0, ty0, tx1, ty1) in tiles:
        assert m.shape == (ty1 - ty0, tx1 - tx0) and m.any()
        cover[ty0 - y0 : ty1 - y0, tx0 - x0 : tx1 - x0] += m
    np.testing.assert_array_equal(cover, mask.astype(np.int32))  # disjoint, the whole ROI
    if mask.size > 9 * 128 * 128:
        assert len(tiles) > 1 and sum(m.size for m, _ in tiles) < 0.8 * mask.size
    noise = _roi_noise_gl(img, mask, bbox, tiles)
    assert noise == _roi_noise_gl(img, mask, bbox)
    # Not nan, and of the simulated noise's size (2 grey levels; the flattest third, picked by low
    # activity, also holds the smaller differences: the estimate runs ~15 % low on pure Gaussian noise).
    assert 1.5 < noise < 2.1
