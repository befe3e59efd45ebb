"""Point-to-plane ICP on a chamfered block scanned by stripes: the pairs it keeps (inside the
faces, off creases and off the cloud's border) and the pose it finds when the stripes' points
near the chamfers' edges are off the faces the same way in every view (a thick sheet's band
wrapping round the edge), against the exact pose."""

import numpy as np
import pytest

from fusedge.geometry.transforms import apply_transform
from fusedge.reconstruct.laser.registration import icp, inner_surface, voxel_downsample

L_MM, W_MM, H_MM, CH_MM = 70.0, 56.0, 24.0, 4.0
RAMP_X0, RAMP_DEG = 48.0, 18.0
STEP_MM = 1.0


@pytest.fixture
def height(chamfered_block):
    return chamfered_block(L_MM, W_MM, H_MM, CH_MM, RAMP_X0, RAMP_DEG, outside_mm=0.0)


def _edge_distance(xy):
    """Horizontal distance to the nearest chamfer edge (top or foot) or to the ramp's edge."""
    x, y = xy[:, 0], xy[:, 1]
    e = np.minimum(np.minimum(x, L_MM - x), np.minimum(y, W_MM - y))
    return np.minimum(np.minimum(np.abs(e), np.abs(e - CH_MM)), np.abs(x - RAMP_X0))


def _view(T_view_from_part, rng, height, crease_bias_mm=0.0):
    """The view's object points in its own frame: stripes along x every STEP_MM along y; within
    0.8 mm of an edge the points moved by ``crease_bias_mm`` along the view's -y (the same on the
    rig whatever the part's placement)."""
    pts = []
    Tinv = np.linalg.inv(T_view_from_part)
    for y in np.arange(-60.0, 60.0, STEP_MM):
        x = np.arange(-60.0, 60.0, 0.2) + rng.uniform(0, 0.2)
        v = np.column_stack([x, np.full_like(x, y), np.zeros_like(x)])
        q = apply_transform(Tinv, v)
        z = height(q[:, :2])
        keep = z > 1.0
        p = np.column_stack([v[keep, :2], z[keep] + rng.normal(0, 0.01, keep.sum())])
        near = _edge_distance(q[keep, :2]) < 0.8
        p[near, 1] -= crease_bias_mm
        pts.append(p)
    return np.vstack(pts)


def _placed(deg, t):
    a = np.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:2, 3] = t
    return T


def test_inner_surface_leaves_out_creases_and_the_border(rng, height):
    T = _placed(0.0, [-35.0, -28.0])
    P = voxel_downsample(_view(T, rng, height), 0.5)
    inner = inner_surface(P)
    q = apply_transform(np.linalg.inv(T), P)[:, :2]
    d = _edge_distance(q)
    e = np.minimum(np.minimum(q[:, 0], L_MM - q[:, 0]), np.minimum(q[:, 1], W_MM - q[:, 1]))
    interior = (d > 1.5) & (e > 1.5)
    assert inner[interior].mean() > 0.97
    # within 0.3 mm of a crease or of the cloud's border (the chamfers' foot): mostly left out
    assert inner[d < 0.3].mean() < 1 / 3


def test_point_to_plane_icp_on_chamfers_with_a_crease_bias(rng, height):
    """View 1 turned 180 deg: a shift along -y shared by every view's crease points turns into
    twice that between the views if ICP pairs the creases."""
    T0, T1 = _placed(0.0, [-35.0, -28.0]), _placed(180.0, [33.0, 30.0])
    V0 = voxel_downsample(_view(T0, rng, height, crease_bias_mm=0.15), 0.5)
    V1 = voxel_downsample(_view(T1, rng, height, crease_bias_mm=0.15), 0.5)
    T_true = T0 @ np.linalg.inv(T1)  # view 1 -> view 0
    init = _placed(0.05, [0.12, -0.1]) @ T_true
    centre = apply_transform(T0, np.array([[L_MM / 2, W_MM / 2, H_MM / 2]]))[0]
    res = icp(V1, V0, init=init, method="point_to_plane", max_dist_mm=1.0, min_dist_mm=0.5, trim_fraction=1.0)
    E = np.linalg.inv(T_true) @ res.T_dst_src
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    dist = np.linalg.norm(E[:3, :3] @ centre + E[:3, 3] - centre)
    # with every pair, the creases' included (the ICP before inner_surface): 0.084-0.089 mm off
    # along y (measured, seeds 0 and 1); now 0.012-0.013 mm (0.025-0.029 deg: the biased points
    # 0.5-0.8 mm from an edge that are kept)
    assert ang < 0.05 and dist < 0.03, (ang, dist)
