"""The height map on sloped faces (45 deg chamfers, a ramp) and at vertical steps: a synthetic block
scanned by stripes, against its exact surface."""

import numpy as np

from fusedge.reconstruct.laser.integration import grid_height_map, triangle_slopes
from fusedge.reconstruct.laser.outline import spread_over_scan_step

L_MM, W_MM, H_MM, CH_MM = 60.0, 44.0, 20.0, 4.0       # block, 45 deg chamfers on its top edges
POCKET = (14.0, 30.0, 14.0, 30.0, 6.0)                # x0, x1, y0, y1, depth (vertical walls)
RAMP_X0, RAMP_DEG = 44.0, 18.0                        # a slanted face at the +x end
STEP_MM = 0.8                                         # scan step (stripes along x, advancing in y)


def _height(xy):
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= 0) & (x <= L_MM) & (y >= 0) & (y <= W_MM)
    e = np.minimum(np.minimum(x, L_MM - x), np.minimum(y, W_MM - y))
    h = H_MM - np.clip(CH_MM - e, 0.0, None)
    h = np.minimum(h, H_MM - np.clip(x - RAMP_X0, 0.0, None) * np.tan(np.radians(RAMP_DEG)))
    x0, x1, y0, y1, d = POCKET
    h = np.where((x > x0) & (x < x1) & (y > y0) & (y < y1), H_MM - d, h)
    return np.where(inside, h, 0.0)


def _scan(rng, hidden_mm=1.5, noise_mm=0.01):
    """Stripes every STEP_MM along y, samples every 0.1 mm along x; the pocket floor hidden within
    ``hidden_mm`` of its +y wall (the wall's shadow)."""
    pts, frames = [], []
    for k, y in enumerate(np.arange(-6.0, W_MM + 6.0, STEP_MM)):
        x = np.arange(-6.0, L_MM + 6.0, 0.1) + rng.uniform(0, 0.1)
        xy = np.column_stack([x, np.full_like(x, y)])
        z = _height(xy)
        x0, x1, y0, y1, d = POCKET
        keep = ~((x > x0) & (x < x1) & (y > y1 - hidden_mm) & (y < y1))
        pts.append(np.column_stack([xy[keep], z[keep] + rng.normal(0, noise_mm, keep.sum())]))
        frames.append(np.full(keep.sum(), k))
    return np.vstack(pts), np.concatenate(frames)


def _map(rng):
    P, _ = _scan(rng)
    obj, plat = P[P[:, 2] > 1.0], P[P[:, 2] <= 1.0]
    faces = spread_over_scan_step(obj, (np.array([0.0, 1.0]), STEP_MM), 0.25)
    hm = grid_height_map(obj, pitch_mm=0.5, platform_mm=plat, face_mm=faces)
    gx, gy = hm.cell_centres_mm()
    return hm.height_mm, gx, gy


def test_a_chamfer_integrates_to_its_surface_and_steps_stay_sharp(rng):
    H, gx, gy = _map(rng)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    truth = _height(xy).reshape(H.shape)
    x, y = gx, gy
    e = np.minimum(np.minimum(x, L_MM - x), np.minimum(y, W_MM - y))
    chamfer = (e > 0.5) & (e < CH_MM - 0.5) & (x < RAMP_X0 - 1.0)
    err = (H - truth)[chamfer]
    assert np.isfinite(err).all()
    # before the slope rule: the outer half of each chamfer set to its lowest samples (~1 mm low)
    assert np.sqrt(np.mean(err ** 2)) < 0.1, np.sqrt(np.mean(err ** 2))
    ramp = (x > RAMP_X0 + 1.5) & (x < L_MM - CH_MM - 1.5) & (y > CH_MM + 1.5) & (y < W_MM - CH_MM - 1.5)
    assert np.sqrt(np.mean((H - truth)[ramp] ** 2)) < 0.05
    # the pocket's floor, the hidden strip by its +y wall included, at the floor's height; its rim sharp
    x0, x1, y0, y1, d = POCKET
    floor = (x > x0 + 1.0) & (x < x1 - 1.0) & (y > y0 + 1.0) & (y < y1 - 0.5)
    assert np.max(np.abs(H[floor] - (H_MM - d))) < 0.1
    top = (x > x0 + 1.0) & (x < x1 - 1.0) & (y > y1 + 0.5) & (y < y1 + 3.0)
    assert np.max(np.abs(H[top] - H_MM)) < 0.1
    # the block's outline a step: the platform 0.5 mm beyond the chamfers' foot
    out = (e < -0.5) & (e > -3.0)
    assert np.max(np.abs(H[out])) < 0.1


def test_triangle_slopes_against_a_plane_fit(rng):
    xy = rng.uniform(0, 10, size=(3 * 50, 2)).reshape(50, 3, 2)
    g = rng.normal(0, 1.5, size=(50, 2))
    z = np.einsum("tvi,ti->tv", xy, g) + 3.0
    from scipy.spatial import Delaunay

    want, T = [], []
    for tri_xy in xy:
        tri = Delaunay(tri_xy)
        T.append(tri.transform[0])
        want.append(tri.simplices[0])
    T = np.asarray(T)
    zz = np.take_along_axis(z, np.asarray(want), axis=1)
    np.testing.assert_allclose(triangle_slopes(T, zz), np.hypot(g[:, 0], g[:, 1]), rtol=1e-9)
