"""Range (LoG) and intensity (Canny) edge maps: sub-pixel positions against analytic truth."""

import cv2
import numpy as np
import pytest

from fusedge.edges2d.edge_maps import fill_depth_holes, intensity_edges, range_edges
from fusedge.errors import InputError


def _disk(shape, c, r, inside, outside, ss=8):
    """Area-averaged disk image (supersampled ss x ss) — exact truth: the circle (c, r)."""
    h, w = shape
    off = (np.arange(ss) + 0.5) / ss - 0.5
    yy, xx = np.mgrid[0:h, 0:w]
    acc = np.zeros(shape)
    for dy in off:
        for dx in off:
            acc += np.hypot(xx + dx - c[0], yy + dy - c[1]) < r
    f = acc / ss ** 2
    return outside + (inside - outside) * f


def test_range_edges_on_depth_step_disk():
    c, r = (40.3, 37.6), 21.4
    d = _disk((80, 84), c, r, 480.0, 500.0) + np.random.default_rng(1).normal(0, 0.03, (80, 84))
    em = range_edges(d, sigma_px=1.5)
    rad = np.hypot(*(em.points_px - c).T)
    # every edge point is on the 20 mm step; sub-pixel: median 0.1 px, all within 0.5 px
    # (LoG on a curved edge shifts the zero crossing by ~sigma^2 / (2 r) = 0.05 px)
    assert em.n_points > 100
    assert np.median(np.abs(rad - r)) < 0.1 and np.abs(rad - r).max() < 0.5
    # normals are radial (|cos| with the radius direction)
    u = (em.points_px - c) / rad[:, None]
    assert np.median(np.abs(np.sum(u * em.normals, axis=1))) > 0.98


def test_range_edges_ignore_noise_and_small_steps():
    rng = np.random.default_rng(2)
    flat = 500 + rng.normal(0, 0.05, (60, 60))
    assert range_edges(flat).n_points == 0           # 10 sigma default threshold: no edge in noise
    small = _disk((60, 60), (30, 30), 15, 499.7, 500.0) + rng.normal(0, 0.01, (60, 60))
    assert range_edges(small, min_step_mm=1.0).n_points == 0   # a 0.3 mm step is below 1 mm


def test_fill_depth_holes_and_invalid():
    d = np.full((10, 10), 500.0)
    d[3:5, 3:5] = np.nan
    d[7, 7] = 0
    f = fill_depth_holes(d)
    assert np.all(np.isfinite(f)) and np.allclose(f, 500.0)
    with pytest.raises(InputError):
        fill_depth_holes(np.zeros((5, 5)))


def test_intensity_edges_subpixel_vs_truth_and_canny():
    c, r = (50.7, 45.2), 25.3
    img = np.clip(_disk((96, 100), c, r, 40.0, 200.0), 0, 255).astype(np.uint8)
    em = intensity_edges(img, sigma_px=1.0)
    rad = np.hypot(*(em.points_px - c).T)
    # 8-bit quantised, blurred edge: sub-pixel median 0.1 px, max 0.35 px
    assert np.median(np.abs(rad - r)) < 0.1 and np.abs(rad - r).max() < 0.35
    # pixel mask is OpenCV's Canny on the same gradients: compare with cv2.Canny on the blurred image
    blur = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    ref = cv2.Canny(np.clip(blur, 0, 255).astype(np.uint8), 50, 150, L2gradient=True) > 0
    dist = cv2.distanceTransform((~ref).astype(np.uint8), cv2.DIST_L2, 3)
    assert np.mean(dist[em.mask] <= 1.0) > 0.95       # same edges to within a pixel


def test_intensity_edges_bad_input():
    with pytest.raises(InputError):
        intensity_edges(np.full((20, 20), 7, np.uint8))
    with pytest.raises(InputError):
        intensity_edges(np.zeros((4, 4, 2)))

def test_range_edges_of_a_height_map():
    # A height map (reconstruct laser's height.tiff): a 10 mm block on the platform at 0.  As a
    # height map the platform is valid and the outline is a step, located at the true step (the
    # pixel boundary 19.5 / 60.5) to the sub-pixel; as a depth map 0 means no return and the
    # block alone has no edge.
    H = np.zeros((60, 80))
    H[15:45, 20:61] = 10.0
    e = range_edges(H, sigma_px=1.5, height=True)
    p = e.points_px
    mid = (p[:, 1] > 20) & (p[:, 1] < 40)
    left, right = p[mid & (np.abs(p[:, 0] - 19.5) < 2), 0], p[mid & (np.abs(p[:, 0] - 60.5) < 2), 0]
    assert len(left) >= 19 and len(right) >= 19
    assert np.max(np.abs(left - 19.5)) < 0.05 and np.max(np.abs(right - 60.5)) < 0.05
    assert range_edges(H, sigma_px=1.5).n_points == 0
