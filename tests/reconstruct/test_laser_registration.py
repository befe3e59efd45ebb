"""Registration: eq. (3), the corner rule, the height-image alignment and ICP (Horn / point-to-plane),
with small_gicp's ICP and an SVD (Kabsch) solution as oracles."""

import numpy as np
import pytest
import small_gicp

from fusedge.errors import EstimationError
from fusedge.geometry.transforms import apply_transform, fit_transform, horn_quaternion
from fusedge.reconstruct.laser.registration import (
    align_height_images,
    icp,
    left_bottom_corner,
    register_views,
    rotate_nominal,
    rotation_z,
)
from fusedge.sim.block import make_block


def _pose_error(T, T_true, at=(0.0, 0.0, 20.0)):
    E = np.linalg.inv(T_true) @ T
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    c = np.asarray(at)
    return ang, float(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))


def _rigid(deg, t, axis=(0.2, -0.1, 1.0)):
    from scipy.spatial.transform import Rotation

    a = np.asarray(axis) / np.linalg.norm(axis)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(deg) * a).as_matrix()
    T[:3, 3] = t
    return T


def _surface(rng, n, size=60.0):
    """Random samples of a smooth, asymmetric surface (three bumps and a tilt), mm."""
    xy = rng.uniform(-size / 2, size / 2, size=(n, 2))
    x, y = xy.T
    z = (8 * np.exp(-((x - 8) ** 2 + (y + 5) ** 2) / 60) + 5 * np.exp(-((x + 12) ** 2 + (y - 10) ** 2) / 30)
         + 3 * np.exp(-((x + 2) ** 2 + (y + 15) ** 2) / 15) + 2 * np.sin(x / 6.0) * np.cos(y / 9.0)
         + 0.05 * x)
    return np.column_stack([x, y, z])


def test_eq3_rotates_clockwise():
    P = np.array([[10.0, 0, 5]])
    R, T = rotate_nominal(P, 90.0)
    # Clockwise by 90 deg seen from +z: (10, 0) -> (0, -10); height unchanged; no translation.
    np.testing.assert_allclose(R, [[0, -10, 5]], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], 0)
    np.testing.assert_allclose(rotation_z(30) @ rotation_z(-30), np.eye(4), atol=1e-15)


def test_corner_rule(rng):
    # Top face of a 100 x 80 rectangle turned by 3 deg, sampled along "stripes" (scan order).
    ys = np.arange(0.4, 80, 0.8)
    xs = np.arange(0.05, 100, 0.1)
    g = np.array([(x, y) for y in ys for x in xs])
    R = rotation_z(3.0)
    P = apply_transform(R, np.column_stack([g, np.full(len(g), 35.0)]))
    true_corner = R[:3, :3] @ np.array([0.0, 0.0, 35.0])
    c = left_bottom_corner(P, z_threshold_mm=10.0)
    # Diagonal visiting order: the rule lands on the corner, within the stripe spacing (0.8 mm).
    assert np.linalg.norm(c[:2] - true_corner[:2]) < 0.8
    # The literal scan order may stop elsewhere on the lower-left boundary (documented); the point
    # it returns is still "left-bottom" by step 2: no later point is <= in both x and y.
    cs = left_bottom_corner(P, z_threshold_mm=10.0, order="scan")
    assert cs[2] == 35.0
    with pytest.raises(EstimationError):
        left_bottom_corner(P, z_threshold_mm=100.0)


def test_horn_matches_kabsch(rng):
    src = rng.normal(size=(500, 3)) * 20
    T = _rigid(7.0, [3.0, -2.0, 1.0])
    dst = apply_transform(T, src) + rng.normal(0, 0.05, size=src.shape)
    R, t = horn_quaternion(src, dst)
    svd = fit_transform(src, dst, model="rigid", rigid_method="svd").matrix
    # Two closed forms of the same least-squares problem: equal to round-off.
    np.testing.assert_allclose(R, svd[:3, :3], atol=1e-10)
    np.testing.assert_allclose(t, svd[:3, 3], atol=1e-8)


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_icp_recovers_pose_and_agrees_with_small_gicp(rng, method):
    target = _surface(rng, 25000)
    T_true = _rigid(2.0, [1.5, -1.0, 0.3])
    src_body = _surface(rng, 12000, size=50.0)  # other samples, partial overlap
    source = apply_transform(np.linalg.inv(T_true), src_body) + rng.normal(0, 0.01, size=src_body.shape)
    res = icp(source, target, method=method, max_dist_mm=5.0, min_dist_mm=0.5, max_iter=200)
    ang, dist = _pose_error(res.T_dst_src, T_true, at=(0, 0, 0))
    # Samples every ~0.4 mm: nearest-neighbour quantisation limits point-to-point to a few
    # hundredths of a mm; point-to-plane is not limited by it.
    assert ang < 0.02 and dist < 0.03, (ang, dist)
    # Oracles: small_gicp's ICP for point-to-point; for point-to-plane its GICP (its PLANE_ICP stops
    # 0.13 deg off the truth on this surface, measured, while GICP lands within 0.002 deg).
    kind = "ICP" if method == "point_to_point" else "GICP"
    ref = small_gicp.align(target, source, registration_type=kind, downsampling_resolution=0.01,
                           max_correspondence_distance=2.0 if kind == "ICP" else 1.0, max_iterations=200,
                           rotation_epsilon=1e-6, translation_epsilon=1e-6)
    assert ref.converged
    a2, d2 = _pose_error(res.T_dst_src, ref.T_target_source, at=(0, 0, 0))
    assert a2 < 0.03 and d2 < 0.04, (a2, d2)


def test_icp_degenerate():
    with pytest.raises(EstimationError):
        icp(np.zeros((3, 3)), np.zeros((10, 3)))


def _block_points(block, T_world_from_block, rng, step=0.4):
    """Dense 2.5-D samples of the block's surface (top face, pocket floors) placed by ``T``."""
    g = np.column_stack([rng.uniform(0, block.length_mm, 60000), rng.uniform(0, block.width_mm, 60000)])
    h = block.height_at(g)
    P = np.column_stack([g[h > 0], h[h > 0]])
    return apply_transform(T_world_from_block, P)


def test_height_image_alignment_recovers_planar_pose(rng):
    b = make_block(1)
    c = np.array([b.length_mm / 2, b.width_mm / 2, 0])
    T0 = rotation_z(1.0)
    T0[:3, 3] = -T0[:3, :3] @ c
    T1 = rotation_z(93.0)
    T1[:3, 3] = np.array([4.0, -3.0, 0]) - T1[:3, :3] @ c
    v0 = _block_points(b, T0, rng)
    v1 = _block_points(b, T1, rng)
    T_true = T0 @ np.linalg.inv(T1)
    init = rotation_z(-90.0)  # the nominal angle only: 3 deg and 5 mm off
    A = align_height_images(v1, v0, init=init)
    ang, dist = _pose_error(A, T_true)
    # Complete, noise-free surfaces: the 0.25 mm grid's interpolation limits ECC to ~0.01 deg and
    # a few hundredths of a mm.
    assert ang < 0.03 and dist < 0.05, (ang, dist)


def _stripe_scan(b, T_platform_from_block, *, step=0.8, du=0.3, noise=0.0, rng=None):
    """The top face of block ``b`` placed by ``T_platform_from_block``, sampled as a laser scan does:
    stripes along x every ``du`` mm, one per frame every ``step`` mm in y.  Returns (points, frames)."""
    Tinv = np.linalg.inv(T_platform_from_block)
    ys = np.arange(-120.0, 120.0, step)
    xs = np.arange(-120.0, 120.0, du)
    X, Y = np.meshgrid(xs, ys)
    F = np.broadcast_to(np.arange(len(ys))[:, None], X.shape)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    hb = b.height_at(xy @ Tinv[:2, :2].T + Tinv[:2, 3])
    on = hb >= b.height_mm - 1e-9
    P = np.column_stack([xy[on], np.full(on.sum(), b.height_mm)])
    if noise:
        P[:, 2] += rng.normal(0, noise, len(P))
    return P, F.ravel()[on]


@pytest.mark.parametrize("deg0, deg1, spread_biased",
                         [(0.25, 90.3, False), (0.23, 89.25, True), (2.66, 270.26, True), (1.0, 181.0, False)])
def test_outline_model_removes_the_stripe_parallel_bias(deg0, deg1, spread_biased):
    # Views whose outline edges run within a few tenths of a degree of the stripes (the case that
    # left two simulated views 0.13-0.14 deg off): with the frames known, the outline model
    # (fusedge.reconstruct.laser.outline) registers noise-free scans within 0.05 deg (measured
    # 0.003-0.038 deg); spreading each stripe over one step alone leaves 0.087-0.092 deg in two of
    # these cases.  Where an edge meets no stripe end at all its place across the stripes is known
    # only to the gap: the translation is then good to half a scan step (0.4 mm; measured up to
    # 0.21 mm in the first two cases, where both views have such edges), else to 0.1 mm.
    b = make_block(4)
    c = np.array([b.length_mm / 2, b.width_mm / 2, 0])
    poses = []
    for deg, t in ((deg0, (0.0, 0.0)), (deg1, (3.0, -2.0))):
        T = rotation_z(deg)
        T[:3, 3] = np.r_[t, 0.0] - T[:3, :3] @ c
        poses.append(T)
    (P0, f0), (P1, f1) = (_stripe_scan(b, T) for T in poses)
    T_true = poses[0] @ np.linalg.inv(poses[1])
    init = rotation_z(-round(deg1 / 90) * 90.0)
    step = (np.array([0.0, 1.0]), 0.8)
    A = align_height_images(P1, P0, init=init, source_scan_step=step, target_scan_step=step,
                            source_frames=f1, target_frames=f0)
    B = align_height_images(P1, P0, init=init, source_scan_step=step, target_scan_step=step)
    ang_model, dist_model = _pose_error(A, T_true, at=(0, 0, 0))
    ang_spread, _ = _pose_error(B, T_true, at=(0, 0, 0))
    both_parallel = abs(deg0 - round(deg0 / 90) * 90) < 0.4 and abs(deg1 - round(deg1 / 90) * 90) < 0.8
    assert ang_model < 0.05 and dist_model < (0.4 if both_parallel else 0.1), (ang_model, dist_model, ang_spread)
    if spread_biased:
        assert ang_spread > 0.08, ang_spread


def test_registration_rms_measures_the_misfit_not_the_sampling(rng):
    # Two independent samplings of one surface, noise 0.02 mm each: point-to-plane RMS ~ sqrt(2) *
    # 0.02 mm whatever the sampling; lifted by 0.2 mm it must read ~ sqrt(0.2^2 + 2 * 0.02^2).
    from fusedge.reconstruct.laser.registration import registration_rms

    A, B = _surface(rng, 40000), _surface(rng, 40000)
    A[:, 2] += rng.normal(0, 0.02, len(A))
    B[:, 2] += rng.normal(0, 0.02, len(B))
    rms0, ov0 = registration_rms(A, B)
    rms1, ov1 = registration_rms(A + [0, 0, 0.2], B)
    # the 0.5 mm voxel averaging lowers the noise (several samples per voxel), the PCA normals of
    # the curved surface add a little: 0.01-0.04 mm
    assert 0.005 < rms0 < 0.04 and ov0 > 0.9, (rms0, ov0)
    assert abs(rms1 - np.hypot(0.2, rms0)) < 0.02, rms1


@pytest.mark.parametrize("one_height", [True, False])
@pytest.mark.parametrize("pitch", [2.0, 0.25])
def test_height_image_matches_scipy_morphology(pitch, one_height):
    # The height image (OpenCV closing and flood fill) against scipy.ndimage's binary_closing
    # (border 0), binary_fill_holes and the nearest measured height (distance_transform_edt) as the
    # oracle, on stripes every 0.7 mm over a face with a round hole: identical images and masks.
    from scipy import ndimage

    from fusedge.reconstruct.laser.registration import _height_image

    rng = np.random.default_rng(3)
    pts = []
    for y in np.arange(-30, 30, 0.7):
        x = np.arange(-30, 30, 0.1)
        keep = np.hypot(x - 8, y - 5) > 9
        z = np.ones(keep.sum()) if one_height else rng.uniform(0, 3, keep.sum())
        pts.append(np.column_stack([x[keep], np.full(keep.sum(), y), z]))
    P = np.vstack(pts)
    lo, shape = np.array([-50.0, -50.0]), (int(100 / pitch) + 1, int(100 / pitch) + 3)
    img, mask = _height_image(P, lo, pitch, shape)

    h, w = shape
    ij = np.rint((P[:, :2] - lo) / pitch).astype(np.int64)
    ref = np.full(h * w, -np.inf)
    np.maximum.at(ref, ij[:, 1] * w + ij[:, 0], P[:, 2])
    ref = ref.reshape(h, w)
    occ = np.isfinite(ref)
    r = max(1, int(np.ceil(3.0 / pitch / 2)))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    closed = ndimage.binary_closing(occ, structure=xx * xx + yy * yy <= r * r, border_value=0)
    holes = ndimage.binary_fill_holes(closed) & ~closed
    _, idx = ndimage.distance_transform_edt(~occ, return_indices=True)
    assert holes.sum() > 0.5 * np.pi * 9 ** 2 / pitch ** 2  # the hole is there to be found
    np.testing.assert_array_equal(mask, (~holes).astype(np.uint8))
    np.testing.assert_array_equal(img, np.where(closed, ref[tuple(idx)], 0.0).astype(np.float32))


def test_voxel_downsample_is_the_centroid_per_voxel(rng):
    # against the plain definition: group the points by their voxel (np.unique over the rows of
    # voxel indices) and average; negative coordinates included; the same voxels in the same order
    from fusedge.reconstruct.laser.registration import voxel_downsample

    P = rng.normal(0.0, 20.0, size=(5000, 3))
    key = np.floor(P / 0.7).astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    ref = np.zeros((len(cnt), 3))
    np.add.at(ref, inv.ravel(), P)
    np.testing.assert_array_equal(voxel_downsample(P, 0.7), ref / cnt[:, None])


def test_height_image_cell_maximum_whatever_the_order():
    # the cell maximum against np.maximum.at (the oracle) with the points shuffled, many in one
    # cell, some off the grid on every side (negative indices included) and varied heights: the
    # measured cells off the border row (which the closing's border 0 erodes) hold their maximum
    # (the rest is the closing and nearest fill tested above)
    from fusedge.reconstruct.laser.registration import _height_image

    rng = np.random.default_rng(8)
    P = np.column_stack([rng.uniform(-60, 60, 40000), rng.uniform(-60, 60, 40000), rng.uniform(0, 5, 40000)])
    lo, pitch, (h, w) = np.array([-50.0, -45.0]), 2.0, (40, 47)
    ij = np.rint((P[:, :2] - lo) / pitch).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    assert 0.2 < ok.mean() < 0.9
    ref = np.full(h * w, -np.inf)
    np.maximum.at(ref, ij[ok, 1] * w + ij[ok, 0], P[ok, 2])
    ref = ref.reshape(h, w)
    occ = np.isfinite(ref)
    occ[[0, -1]] = False
    occ[:, [0, -1]] = False
    assert occ.sum() > 1000
    for Q in (P, P[rng.permutation(len(P))], P[np.argsort(ij[:, 1] * w + ij[:, 0])]):
        img, _ = _height_image(Q, lo, pitch, (h, w))
        np.testing.assert_array_equal(img[occ], ref[occ].astype(np.float32))
    img, mask = _height_image(P[~ok], lo, pitch, (h, w))  # nothing on the grid
    assert not img.any() and mask.all()


def test_outline_aranges_are_numpys():
    # top_face_samples' fills: every (start, stop, step) run as np.arange makes it, the same count
    # of values and the values to rounding (integer and float starts, either direction, empty and
    # one-value runs)
    from fusedge.reconstruct.laser.outline import _aranges

    rng = np.random.default_rng(4)
    n = 3000
    start = np.where(rng.random(n) < 0.3, rng.integers(-40, 40, n).astype(float), rng.uniform(-40, 40, n))
    step = rng.choice([-1.0, 1.0], n) * rng.uniform(1e-3, 2.0, n)
    stop = start + step * rng.uniform(-3, 30, n)
    x = rng.normal(size=n)
    xs, ws = _aranges([x[:1000], x[1000:]], [(start[:1000], stop[:1000], step[:1000]),
                                             (start[1000:], stop[1000:], step[1000:])])
    want = [np.arange(a, b, s) for a, b, s in zip(start, stop, step)]
    assert sum(len(v) == 0 for v in want) > 100 and sum(len(v) == 1 for v in want) > 10
    np.testing.assert_allclose(ws[0], np.concatenate(want), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(xs[0], np.repeat(x, [len(v) for v in want]))
    assert _aranges([], []) == ([], [])


def test_views_registered_in_threads_as_one_by_one():
    # register_views aligns views 1.. onto view 0 in two threads (sharing view 0's modelled top
    # face, its own task): each view's pose is the one it gets registered alone with view 0 (the
    # two-view call: no other view's tasks beside it), bit for bit; and each converged onto the truth (within 0.1 deg /
    # 0.4 mm on these noise-free scans, measured 0.07 deg at most: views at 0.6-1.4 deg from the
    # stripes, see the test above for the 0.05 deg cases)
    b = make_block(4)
    c = np.array([b.length_mm / 2, b.width_mm / 2, 0])
    poses, scans = [], []
    for deg, t in ((0.6, (0.0, 0.0)), (91.2, (3.0, -2.0)), (178.9, (-2.0, 1.5)), (271.4, (1.0, 2.5))):
        T = rotation_z(deg)
        T[:3, 3] = np.r_[t, 0.0] - T[:3, :3] @ c
        poses.append(T)
        scans.append(_stripe_scan(b, T))
    step = (np.array([0.0, 1.0]), 0.8)
    nominal = [0.0, 90.0, 180.0, 270.0]
    kw = dict(scan_steps=[step] * 4)
    regs = register_views([P for P, _ in scans], nominal, frame_ids=[f for _, f in scans], **kw)
    for k in range(1, 4):
        alone = register_views([scans[0][0], scans[k][0]], [nominal[0], nominal[k]],
                               frame_ids=[scans[0][1], scans[k][1]], scan_steps=[step] * 2)[1]
        assert np.array_equal(regs[k].T_view0_from_view, alone.T_view0_from_view)
        ang, dist = _pose_error(regs[k].T_view0_from_view, poses[0] @ np.linalg.inv(poses[k]), at=(0, 0, 0))
        assert ang < 0.1 and dist < 0.4, (k, ang, dist)


def _same(a, b) -> bool:
    """Equal bit for bit: dicts, lists and tuples element by element, arrays exactly, NaN as NaN."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return a == b


def test_registration_hands_on_what_its_callers_would_find_again():
    # register_views hands on what its callers need of the same points: each view's top-face mask
    # and what the caller's on_top_mask found on it in the registration's threads (the rim check's
    # features), and view 0's ICP-target normals (the registration residual's, fit_to): the rim
    # check and the residuals from them equal those computed afresh, bit for bit.  A flat top face
    # has no slope information: below the bound every view reports view 0's (its own is not
    # estimated) and none is refined.
    from fusedge.reconstruct.laser import pipeline
    from fusedge.reconstruct.laser.registration import (
        estimate_normals,
        fit_to,
        slope_information,
        top_face_mask,
        voxel_downsample,
    )

    b = make_block(4)
    c = np.array([b.length_mm / 2, b.width_mm / 2, 0])
    Ps, Fs = [], []
    for deg, t in ((0.6, (0.0, 0.0)), (91.2, (3.0, -2.0)), (178.9, (-2.0, 1.5))):
        T = rotation_z(deg)
        T[:3, 3] = np.r_[t, 0.0] - T[:3, :3] @ c
        P, F = _stripe_scan(b, T, noise=0.01, rng=np.random.default_rng(int(deg)))
        Ps.append(P)
        Fs.append(F)
    steps = [(np.array([0.0, 1.0]), 0.8)] * 3
    regs = register_views(Ps, [0.0, 90.0, 180.0], method="auto", scan_steps=steps, frame_ids=Fs,
                          on_top_mask=lambda k, m: pipeline._view_rim_features(Ps[k], Fs[k], steps[k], m))
    top0 = regs[0].top_face
    for k, r in enumerate(regs):
        assert np.array_equal(r.top_mask, top_face_mask(Ps[k], top0, Fs[k], steps[k][0]))
        assert r.top_result is not None
    T = [r.T_view0_from_view for r in regs]
    fresh = pipeline.check_registration(Ps, Fs, steps, T, top=top0)
    handed = pipeline.check_registration(Ps, Fs, steps, T, top=top0, top_masks=[r.top_mask for r in regs],
                                         features=[r.top_result for r in regs])
    assert _same(fresh, handed)
    voxel, normals = regs[0].target_normals
    D = voxel_downsample(Ps[0], voxel)
    assert np.array_equal(normals, estimate_normals(D))
    for P in Ps[1:]:
        assert fit_to(Ps[0], voxel_mm=voxel, normals=normals)(P) == fit_to(Ps[0], voxel_mm=voxel)(P)
    info0 = slope_information(normals)
    assert info0 < 100.0
    assert all(r.slope_information == info0 and r.refined_by == "none" for r in regs[1:])
