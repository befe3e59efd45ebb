"""The one ICP result type (fusedge.geometry.icp.ICPResult) of the 2-D fusion ICP (px, 3x3) and the
3-D laser registration (mm, 4x4): the dimension in the transform, the unit of the residual kept."""

import numpy as np
import pytest

from fusedge.geometry.icp import ICPResult


def _grid(n=12):
    g = np.arange(n, dtype=float)
    return np.array([(x, y) for x in g for y in g]) * 3.0


def test_the_2d_icp_returns_px_and_a_3x3_transform():
    from fusedge.fuse.icp2d import icp_2d

    src = _grid()
    T = np.array([[1.0, 0.0, 0.4], [0.0, 1.0, -0.3], [0.0, 0.0, 1.0]])  # a shift of (0.4, -0.3) px
    r = icp_2d(src, src + T[:2, 2], model="rigid", metric="point")
    assert isinstance(r, ICPResult) and r.dim == 2 and r.T_dst_src.shape == (3, 3) and r.unit == "px"
    np.testing.assert_allclose(r.T_dst_src, T, atol=1e-9)  # the truth of the simulated shift
    assert r.rms_px < 1e-9 and r.n_matched == len(src) and r.inlier_fraction == 1.0 and r.matched.all()
    with pytest.raises(AttributeError, match="in px, not mm"):
        r.rms_mm


def test_the_3d_registration_returns_mm_and_a_4x4_transform():
    from fusedge.reconstruct.laser.registration import icp

    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 40, (3000, 2))
    pts = np.c_[xy, 2 * np.sin(xy[:, 0] / 5) + np.cos(xy[:, 1] / 4)]  # a smooth non-planar surface
    t = np.array([0.3, -0.2, 0.1])
    r = icp(pts + t, pts, method="point_to_point", max_dist_mm=2.0, min_dist_mm=0.2, max_iter=100)
    assert isinstance(r, ICPResult) and r.dim == 3 and r.T_dst_src.shape == (4, 4) and r.unit == "mm"
    np.testing.assert_allclose(r.T_dst_src[:3, 3], -t, atol=0.02)  # it moves the source back onto the target
    assert r.rms_mm < 0.05 and r.inlier_fraction > 0.9
    with pytest.raises(AttributeError, match="in mm, not px"):
        r.rms_px


def test_a_transform_of_the_wrong_shape_or_unit_is_refused():
    with pytest.raises(ValueError, match="3x3"):
        ICPResult(np.eye(2), 0.0, "px", 1, True, 3, 1.0)
    with pytest.raises(ValueError, match="unit"):
        ICPResult(np.eye(3), 0.0, "inch", 1, True, 3, 1.0)
    r = ICPResult.not_run(np.eye(4), "mm")
    assert r.iterations == 0 and not r.converged and np.isnan(r.rms_mm)
