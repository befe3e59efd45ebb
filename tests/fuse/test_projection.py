"""Cloud -> range map projection: a cloud sparser than the pixels, isolated outliers, depth steps."""

import numpy as np

from fusedge.fuse.projection import project_cloud_to_range, projected_spacing_px
from fusedge.geometry.camera import Camera

W, H = 200, 150
SPACING_PX = 3  # probe pitch 0.3 mm at 0.1 mm/px


def _scene(outlier_fraction=0.0, seed=0):
    """A plate 100 mm from a pinhole camera (0.1 mm/px), a 2 mm step down at x = 0; points on a 3 px grid."""
    K = np.array([[1000.0, 0, (W - 1) / 2], [0, 1000.0, (H - 1) / 2], [0, 0, 1]])
    cam = Camera.create(K, [], np.eye(3), np.zeros(3), (W, H))
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(-9.9, 9.9, 0.1 * SPACING_PX), np.arange(-7.4, 7.4, 0.1 * SPACING_PX))
    x, y = x.ravel(), y.ravel()
    z = np.where(x < 0, 100.0, 102.0) + rng.normal(0, 0.005, x.shape)
    pts = np.column_stack([x * z / 100.0, y * z / 100.0, z])  # on the rays of the plate's grid
    n_out = int(outlier_fraction * len(pts))
    idx = rng.choice(len(pts), n_out, replace=False)
    pts[idx, 2] += rng.choice([-1, 1], n_out) * rng.uniform(0.5, 3.0, n_out)
    return cam, pts, idx


def test_spacing_of_a_sparse_cloud_is_its_pitch_in_pixels():
    cam, pts, _ = _scene()
    rng_mm, valid = project_cloud_to_range(pts, cam, spike_mads=None)
    hit = np.zeros((H, W), bool)
    uv = np.rint(cam.project(pts)).astype(int)
    hit[uv[:, 1], uv[:, 0]] = True
    assert abs(projected_spacing_px(hit) - SPACING_PX) <= 0.5
    # no false no-data between the points: every pixel inside the footprint is valid
    assert valid[5:-5, 5:-5].all()


def test_isolated_outliers_are_dropped_and_the_step_is_kept():
    cam, pts, idx = _scene(outlier_fraction=0.01)
    rng_mm, valid = project_cloud_to_range(pts, cam)
    truth = np.where(np.arange(W)[None, :] < (W - 1) / 2, 100.0, 102.0)
    # away from the step (+-3 px), the depth is the plate's within 6 sigma of the 5 um noise
    band = np.abs(np.arange(W) - (W - 1) / 2) > 3
    err = np.abs(rng_mm - truth)[5:-5, 5:-5][:, band[5:-5]]
    assert np.nanmax(err) < 0.03
    # the same cloud without the spike filter keeps the outliers (the test can fail)
    raw, _ = project_cloud_to_range(pts, cam, spike_mads=None)
    assert np.nanmax(np.abs(raw - truth)[5:-5, 5:-5][:, band[5:-5]]) > 0.4
    # the step stays where it is: the column of the largest jump in every row
    cols = 5 + np.argmax(np.abs(np.diff(rng_mm[5:-5, 5:-5], axis=1)), axis=1)
    assert np.abs(cols + 0.5 - (W - 1) / 2).max() <= SPACING_PX / 2 + 0.5
