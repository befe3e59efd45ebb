"""The main top face by area (not the 99th height percentile), its band at chamfers, and the
"auto" ICP that runs only where sloped faces fix the in-plane pose (registration.py).

Synthetic stripe scans of an analytic part (a 100 x 80 x 30 mm block with 45 degree chamfers of
3 mm on its top edges, a 25 x 20 x 6 mm pocket and a cylinder boss 10 mm taller than the block,
radius 10 mm): each frame one stripe along the view's x every 0.25 mm, the frames 1 mm apart
along y, heights from the part with 0.02 mm noise. Truth: the poses the views were made with.
"""

from __future__ import annotations

import numpy as np
import pytest

from fusedge.reconstruct.laser.registration import (
    ICP_MIN_SLOPE_INFORMATION,
    estimate_normals,
    register_views,
    slope_information,
    top_face,
    top_face_mask,
    voxel_downsample,
)

L, W, H, CH = 100.0, 80.0, 30.0, 3.0
BOSS_C, BOSS_R, BOSS_H = np.array([30.0, 50.0]), 10.0, 10.0
CENTRE = np.array([L / 2, W / 2])
STEP = (np.array([0.0, 1.0]), 1.0)


def height(xy, chamfer=True, boss=True):
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= 0) & (x <= L) & (y >= 0) & (y <= W)
    e = np.minimum(np.minimum(x, L - x), np.minimum(y, W - y))
    h = H - (np.clip(CH - e, 0, None) if chamfer else 0.0)
    h = np.where((x > 60) & (x < 85) & (y > 15) & (y < 35), H - 6.0, h)
    if boss:
        h = np.where(np.hypot(x - BOSS_C[0], y - BOSS_C[1]) < BOSS_R, H + BOSS_H, h)
    return np.where(inside, h, 0.0)


def placed(deg, shift):
    """T_view_part: the part turned by ``deg`` about its centre and shifted."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = T[:2, :2] @ -CENTRE + np.asarray(shift, dtype=float)
    return T


def scan(T_view_part, rng, noise=0.02, **kw):
    """The object points (above 1 mm) of one view and each one's frame."""
    Ti = np.linalg.inv(T_view_part)
    ys, xs = np.arange(-75.0, 75.0, STEP[1]), np.arange(-75.0, 75.0, 0.25)
    gx, gy = np.meshgrid(xs, ys)
    fr = np.repeat(np.arange(len(ys)), len(xs))
    P = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    Q = P @ Ti[:3, :3].T + Ti[:3, 3]
    P[:, 2] = height(Q[:, :2], **kw) + rng.normal(0.0, noise, len(P))
    m = P[:, 2] > 1.0
    return P[m], fr[m]


def pose_error(T, T_true, at):
    E = np.linalg.inv(T_true) @ T
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return float(ang), float(np.linalg.norm(E[:3, :3] @ at + E[:3, 3] - at))


@pytest.fixture(scope="module")
def boss_views():
    rng = np.random.default_rng(3)
    T0, T1 = placed(4.0, [2.0, -3.0]), placed(97.0, [-5.0, 4.0])
    (P0, F0), (P1, F1) = scan(T0, rng), scan(T1, rng)
    return (P0, F0, T0), (P1, F1, T1)


def test_the_top_face_is_the_largest_high_plane_not_the_boss(boss_views):
    # the boss disk (~4 % of the part) is the 99th height percentile -- what the alignment took
    # for the top before (the independent renderer's boss part: views 28-55 deg off); by area the
    # block's top face at 30 mm is the main one, and its outline covers most of the part's
    (P0, _, _), _ = boss_views
    assert abs(np.percentile(P0[:, 2], 99) - (H + BOSS_H)) < 0.1  # the case the percentile got wrong
    tf = top_face(P0)
    assert abs(tf.level_mm - H) < 0.01, tf
    assert 0.015 < tf.noise_mm < 0.025  # the 0.02 mm noise put in
    # the top face and the boss inside the chamfers' crease over the footprint: (94 x 74) / (100 x 80)
    assert tf.verified and abs(tf.footprint_share - 94 * 74 / (100 * 80)) < 0.03, tf.footprint_share
    levels = [z for z, _ in tf.planes]
    assert any(abs(z - (H + BOSS_H)) < 0.05 for z in levels) and any(abs(z - (H - 6)) < 0.05 for z in levels)


def test_a_boss_alone_is_not_a_verified_top_face():
    # a disk (radius 10 mm, 20 mm high) on a cone that falls from 15 mm at its foot to 2 mm at a
    # radius of 50 mm: the disk is the only horizontal plane, hence the top face, but its outline
    # covers (10 / 50)^2 = 4 % of the part's and cannot fix a planar pose: not verified
    rng = np.random.default_rng(5)
    xy = rng.uniform(-50, 50, size=(80000, 2))
    r = np.hypot(*xy.T)
    z = np.where(r < 10, 20.0, 15.0 - 13.0 * (r - 10.0) / 40.0) + rng.normal(0, 0.02, len(xy))
    P = np.column_stack([xy, z])[r < 50]
    tf = top_face(P)
    assert abs(tf.level_mm - 20.0) < 0.01
    assert not tf.verified and abs(tf.footprint_share - 0.04) < 0.02, tf.footprint_share


@pytest.mark.parametrize("method, rot_deg, trans_mm", [("none", 0.05, 0.1), ("auto", 0.01, 0.01)])
def test_a_part_with_a_boss_taller_than_the_rest_registers_against_truth(boss_views, method, rot_deg, trans_mm):
    # view 1 turned 93 deg (90 nominal) and shifted 10 mm: by the top face the height-image
    # alignment puts it within 0.05 deg / 0.1 mm (measured 0.018 deg / 0.047 mm; with the boss as
    # the top face, as before, 2.8 deg / 0.96 mm); the chamfers fix the in-plane pose, so "auto"
    # ICP runs point-to-plane and takes it to 0.001 deg / 0.002 mm
    (P0, F0, T0), (P1, F1, T1) = boss_views
    regs = register_views([P0, P1], [0.0, 90.0], method=method, scan_steps=[STEP, STEP], frame_ids=[F0, F1])
    at = (T0 @ np.r_[CENTRE, H / 2, 1.0])[:3]
    ang, tr = pose_error(regs[1].T_view0_from_view, T0 @ np.linalg.inv(T1), at)
    assert ang < rot_deg and tr < trans_mm, (ang, tr)
    assert regs[1].refined_by == ("point_to_plane" if method == "auto" else "none")
    assert abs(regs[1].top_face.level_mm - H) < 0.01


def test_auto_icp_runs_only_where_sloped_faces_fix_the_in_plane_pose():
    # chamfers on all four sides: the weakest in-plane direction's information is about the number
    # of chamfer points (voxels of 0.5 mm; normals at 45 deg: n_xy^2 = 0.5 per point), far above
    # the threshold; the same block with vertical walls (which a stripe scan does not sample) has
    # only noise normals (none steeper than 15 deg): 0 -- and "auto" leaves its pose to the
    # height-image alignment
    rng = np.random.default_rng(7)
    for chamfer, expect_icp in ((True, True), (False, False)):
        P, _ = scan(placed(0.0, [0.0, 0.0]), rng, chamfer=chamfer, boss=False)
        D = voxel_downsample(P, 0.5)
        info = slope_information(estimate_normals(D))
        if expect_icp:
            # per direction, the two chamfers facing it: 2 x 3 stripes x 188 voxels along them
            # (y-facing) or 2 x 94 stripes x 6 voxels across them (x-facing), n_xy^2 = 0.5 each:
            # 564 either way, plus the crease's and the pocket rim's neighbourhoods (PCA normals
            # leaning there): measured 679
            assert info > ICP_MIN_SLOPE_INFORMATION and 500 < info < 900, info
        else:
            assert info < 1.0, info


def test_the_top_face_band_stops_at_a_chamfer_but_keeps_a_rim_stripes_last_points():
    # one stripe (frame 0) crossing the top face, then running on down a 45 deg chamfer; another
    # (frame 1) ending at a rim with its last 3 points 0.4 mm low (partly over the edge): the first
    # leaves the top face at the band (0.15 mm below the level: 0.15 mm beyond the crease), the
    # second keeps its last points (the rim's)
    u = np.arange(0.0, 20.0, 0.25)
    z0 = np.where(u < 10.0, 30.0, 30.0 - (u - 10.0))  # crease at u = 10 mm
    z1 = np.where(u < 10.0, 30.0, np.nan)
    z1[(u >= 9.25) & (u < 10.0)] = 29.6
    P = np.vstack([np.column_stack([u, np.zeros_like(u), z0]),
                   np.column_stack([u, np.ones_like(u), z1])])
    fr = np.r_[np.zeros(len(u), int), np.ones(len(u), int)]
    ok = np.isfinite(P[:, 2])
    P, fr = P[ok], fr[ok]
    rng = np.random.default_rng(1)
    tf = top_face(np.vstack([P, np.column_stack([rng.uniform(0, 9, (400, 2)), np.full(400, 30.0)])]))
    m = top_face_mask(P, tf, fr, np.array([0.0, 1.0]))
    kept0 = P[m & (fr == 0), 0]
    assert abs(kept0.max() - 10.0) <= tf.band_mm + 0.25  # the crease, to the band and one sample
    assert P[m & (fr == 1), 0].max() == pytest.approx(9.75)  # every point of the rim stripe kept
    # without frames: the band alone (the rim stripe's low points dropped)
    m2 = top_face_mask(P, tf)
    assert P[m2 & (fr == 1), 0].max() < 9.25
