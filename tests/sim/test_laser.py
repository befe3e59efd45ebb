"""The laser-scan simulator: its truth is self-consistent, occlusion and the stripe profile behave,
and the same seed gives the same frames."""

import json

import cv2
import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.sim.block import make_block
from fusedge.sim.laser import _Scene, make_rig, render_frame, simulate_laser_scan, view_poses


def test_rig_projection_matches_opencv(rng):
    rig = make_rig()
    X = np.column_stack([rng.uniform(-80, 80, 50), rng.uniform(-80, 80, 50), rng.uniform(0, 40, 50)])
    rvec, _ = cv2.Rodrigues(rig.R_cam_from_world)
    ref, _ = cv2.projectPoints(X, rvec, rig.t_cam_from_world, rig.K, rig.dist)
    # The simulator's own projection must be OpenCV's model: equal to float round-off.
    np.testing.assert_allclose(rig.project(X), ref.reshape(-1, 2), atol=1e-6)
    # The platform origin is on the optical axis (W is the platform frame of the issue).
    Xc = rig.R_cam_from_world @ np.zeros(3) + rig.t_cam_from_world
    np.testing.assert_allclose(Xc[:2], 0, atol=1e-9)


def test_frame_stripe_is_on_the_surface(rng):
    b = make_block(2)
    rig = make_rig(image_size=(320, 240), field_mm=230)
    T = view_poses(b, (0,), rng=np.random.default_rng(0))[0]
    sc = _Scene(b, T)
    img, n = render_frame(sc, rig, 0.0, rng, speckle=0.0, ghost=0.0, noise=0.0, ambient=0.0)
    assert n > 100 and img.max() == 255  # saturated on bare wood (peak 300 GL)
    # The brightest row of each lit column is where the true surface point projects.
    from fusedge.sim.laser import _hits, _visible

    xs = np.arange(-120, 120, 0.1)
    P = _hits(sc, rig, 0.0, xs)
    vis = _visible(sc, rig, P)
    uv = rig.project(P[vis])
    ok = (uv[:, 0] > 2) & (uv[:, 0] < 317) & (uv[:, 1] > 2) & (uv[:, 1] < 237)
    cols = np.rint(uv[ok, 0]).astype(int)
    rows = img[:, cols].astype(float)
    # centre of the saturated run of each column vs the projected truth: within a pixel
    r_lo = np.argmax(rows >= 250, axis=0)
    r_hi = rows.shape[0] - 1 - np.argmax(rows[::-1] >= 250, axis=0)
    has = rows.max(axis=0) >= 250
    err = 0.5 * (r_lo + r_hi)[has] - uv[ok, 1][has]
    assert np.median(np.abs(err)) < 0.5
    # Hit points lie on the laser sheet and on the surface (height field) to < 1 um.
    n_w, d_w = rig.laser_plane_world(0.0)
    assert np.abs(P @ n_w - d_w).max() < 1e-9
    on = P[:, 2] > 0.5
    h = sc.height(P[on, :2] + np.array([0, 1e-4]))  # just past the hit, inside the face
    assert np.median(np.abs(P[on, 2] - h)) < 1e-3


def test_occlusion_leaves_shadows(rng):
    b = make_block(2)
    rig = make_rig()
    sc = _Scene(b, view_poses(b, (0,), rng=np.random.default_rng(0))[0])
    from fusedge.sim.laser import _hits, _visible

    xs = np.arange(-100, 100, 0.2)
    # A sheet that meets the platform just behind the block (seen from the laser): its
    # platform points in the block's shadow are never lit -- the sheet hits the block first.
    P = _hits(sc, rig, -70.0, xs)
    on_block_x = (xs > sc.bbox[0][0] + 5) & (xs < sc.bbox[1][0] - 5)
    assert (P[on_block_x, 2] > 0).mean() > 0.9
    # Camera-side occlusion: the camera looks from -y and 68 deg up, so platform points 3 mm behind
    # the block (+y side) are hidden by its 35 mm height; points in front are seen.
    y_behind = sc.bbox[1][1] + 3.0
    Q = np.column_stack([np.linspace(-20, 20, 21), np.full(21, y_behind), np.zeros(21)])
    assert not _visible(sc, rig, Q).any()
    y_front = sc.bbox[0][1] - 3.0
    Q2 = np.column_stack([np.linspace(-20, 20, 21), np.full(21, y_front), np.zeros(21)])
    assert _visible(sc, rig, Q2).all()
    Q3 = np.column_stack([np.linspace(-20, 20, 21), np.full(21, sc.bbox[1][1] - 0.5), np.zeros(21)])
    # inside the footprint at z = 0 is under the block: hidden
    assert not _visible(sc, rig, Q3).any()


def test_scan_files_and_determinism(tmp_path):
    kw = dict(seed=5, n_views=2, n_frames=3, image_size=(160, 120))
    t1 = simulate_laser_scan(tmp_path / "a", **kw)
    simulate_laser_scan(tmp_path / "b", **kw)
    for v in ("view0", "view1"):
        for f in ("frame_000.png", "frame_002.png"):
            a = cv2.imread(str(tmp_path / "a" / v / f), cv2.IMREAD_UNCHANGED)
            bb = cv2.imread(str(tmp_path / "b" / v / f), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(a, bb)
    assert t1["views"] == json.loads((tmp_path / "a" / "truth.json").read_text())["views"]
    laser = json.loads((tmp_path / "a" / "laser.json").read_text())
    assert [v["nominal_rotation_deg"] for v in laser["views"]] == [0.0, 90.0]
    # True placement within the hand-placement bounds (+-3 deg about the nominal).
    for v in t1["views"]:
        d = (v["rotation_deg"] - v["nominal_rotation_deg"] + 180) % 360 - 180
        assert abs(d) <= 3.0
    # T_view0_from_view maps view 1's block onto view 0's.
    T0, T1 = (np.asarray(v["T_world_from_block"]) for v in t1["views"])
    np.testing.assert_allclose(np.asarray(t1["views"][1]["T_view0_from_view"]) @ T1, T0, atol=1e-12)
    with pytest.raises(InputError):
        simulate_laser_scan(tmp_path / "c", n_views=5, n_frames=3)


def test_stripe_segment_ends_are_half_bright_at_the_true_end(rng):
    # A lit line that stops at the edge of a face must look like a line seen through the lens: its
    # brightness along the line falls to half at the true end, with no bright dot before it (the
    # one-sided sample length used to make the last sample before a jump up to 2.5x too bright,
    # which moved the ends of every segment by ~0.15 mm), wherever the end lies between the
    # sheet's samples (the last sample standing for a whole one put it anywhere within half a
    # sample, 0.14 px, the same in every frame where a rim moves by whole samples).  Truth: the
    # projected ends of the top face along the sheet's line on it, from the block's geometry
    # every 1e-4 mm; several sheets, so that the ends fall at several places between samples.
    b = make_block(2)
    rig = make_rig(image_size=(640, 480), field_mm=230)
    T = view_poses(b, (0,), rng=np.random.default_rng(0))[0]
    sc = _Scene(b, T)
    for y0 in (-60.0, -59.97, -59.93, -59.9):  # the sheet crosses the top face away from the pockets and the notch
        _check_ends_half_bright(b, rig, sc, y0, rng)


def _check_ends_half_bright(b, rig, sc, y0, rng):
    img, _ = render_frame(sc, rig, y0, rng, peak=150.0, speckle=0.0, ghost=0.0, noise=0.0, ambient=0.0)
    y_top = y0 + b.height_mm / np.tan(np.radians(rig.laser_elev_deg))
    xs = np.arange(-120, 120, 1e-4)
    on = sc.height(np.column_stack([xs, np.full_like(xs, y_top)])) >= b.height_mm - 1e-9
    P = np.column_stack([xs[on], np.full(on.sum(), y_top), np.full(on.sum(), b.height_mm)])
    uv = rig.project(P)
    # the longest run of top-face hits (the face between its two outer sides)
    brk = np.flatnonzero(np.diff(uv[:, 0]) > 1.0) + 1
    run = max(np.split(np.arange(len(uv)), brk), key=len)
    u_a, u_b = uv[run[0], 0], uv[run[-1], 0]
    row = int(round(np.median(uv[run, 1])))
    prof = img[row - 4:row + 5].astype(float).max(axis=0)  # peak per column near the stripe's row
    mid = prof[int(u_a) + 10:int(u_b) - 10]
    ref = np.median(mid)
    assert prof[int(u_a):int(u_b) + 1].max() <= 1.1 * ref  # no bright dot at either end
    for u_end, out in ((u_a, -1), (u_b, 1)):
        c = int(round(u_end))
        cols = np.arange(c - 4, c + 5)
        vals = prof[cols]
        # where the profile crosses half of the interior brightness, moving outward
        seq = cols if out > 0 else cols[::-1]
        v = vals if out > 0 else vals[::-1]
        k = int(np.flatnonzero(v < 0.5 * ref)[0])
        x = seq[k - 1] + (v[k - 1] - 0.5 * ref) / (v[k - 1] - v[k]) * (seq[k] - seq[k - 1])
        # 8-bit rounding, the last piece splatted at its middle and the peak-of-rows profile: 0.1 px
        assert abs(x - u_end) < 0.1, (x, u_end)
