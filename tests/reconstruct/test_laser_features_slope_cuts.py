"""A chamfer's cut is no rim: the top face's stripe ends where the stripe runs on down a sloped face
(a 45 deg chamfer, an 18 deg ramp) are told from those at a wall (a pocket's rim, the stripe on the
wall and on the floor included), on synthetic stripes of a known block."""

import numpy as np

from fusedge.reconstruct.laser.features import rim_features, slope_cuts, stripe_ends

L_MM, W_MM, H_MM, CH_MM = 70.0, 56.0, 24.0, 4.0
POCKET = (20.0, 40.0, 14.0, 42.0, 6.0)  # x0, x1, y0, y1, depth: vertical walls
RAMP_X0, RAMP_DEG = 50.0, 18.0


def _height(xy):
    x, y = xy[:, 0], xy[:, 1]
    e = np.minimum(np.minimum(x, L_MM - x), np.minimum(y, W_MM - y))
    h = H_MM - np.clip(CH_MM - e, 0.0, None)
    h = np.minimum(h, H_MM - np.clip(x - RAMP_X0, 0.0, None) * np.tan(np.radians(RAMP_DEG)))
    x0, x1, y0, y1, d = POCKET
    h = np.where((x > x0) & (x < x1) & (y > y0) & (y < y1), H_MM - d, h)
    return np.where(e >= 0, h, 0.0)


def _scan(rng, step_mm=1.0, along_mm=0.15, shift_mm=1.2):
    """Stripes along x every ``step_mm`` along y; on the pocket floor a frame's stripe lies
    ``shift_mm`` per mm of depth along -y of its top-face line (an inclined sheet), and where it
    meets the pocket's -x and +x walls it lights them top to floor (points on the wall)."""
    pts, fr = [], []
    x0, x1, y0, y1, d = POCKET
    for k, y in enumerate(np.arange(-5.0, W_MM + 5.0, step_mm)):
        x = np.arange(-5.0, L_MM + 5.0, along_mm) + rng.uniform(0, along_mm)
        xy = np.column_stack([x, np.full_like(x, y)])
        z = _height(xy)
        inpk = (x > x0) & (x < x1) & (y > y0) & (y < y1)
        keep = (z > 1.0) & ~inpk  # the floor is lit elsewhere along y (below)
        P = [np.column_stack([xy[keep], z[keep]])]
        yf = y - shift_mm * d
        if y0 < yf < y1:
            xf = x[(x > x0) & (x < x1)]
            P.append(np.column_stack([xf, np.full_like(xf, yf), np.full_like(xf, H_MM - d)]))
            for xw in (x0, x1):  # the walls along y, lit from the floor's line up to the top's
                t = np.linspace(0, 1, 12)
                P.append(np.column_stack([np.full_like(t, xw), yf + t * (y - yf), H_MM - d + t * d]))
        Q = np.vstack(P)
        pts.append(Q + rng.normal(0, 0.01, Q.shape))
        fr.append(np.full(len(Q), k))
    return np.vstack(pts), np.concatenate(fr)


def test_chamfer_and_ramp_ends_are_cuts_pocket_rim_ends_are_not(rng):
    P, f = _scan(rng)
    top = P[:, 2] > H_MM - 0.15
    ends, out, ef = stripe_ends(P[top], f[top], (0.0, 1.0), with_frames=True)
    assert len(ef) == len(ends)
    cut = slope_cuts(ends, out, ef, H_MM, P[~top], f[~top])
    x0, x1, y0, y1, _ = POCKET
    on_rim = ((np.abs(ends[:, 0] - x0) < 0.5) | (np.abs(ends[:, 0] - x1) < 0.5)) \
        & (ends[:, 1] > y0 + 1) & (ends[:, 1] < y1 - 1)
    at_chamfer = (ends[:, 0] < CH_MM + 0.5) & (ends[:, 1] > CH_MM + 1) & (ends[:, 1] < W_MM - CH_MM - 1)
    at_ramp = np.abs(ends[:, 0] - RAMP_X0) < 0.5
    assert on_rim.sum() > 20 and at_chamfer.sum() > 20 and at_ramp.sum() > 20
    assert not cut[on_rim].any()
    assert cut[at_chamfer].all() and cut[at_ramp].all()


def test_rim_features_leave_the_chamfer_cuts_out(rng):
    P, f = _scan(rng)
    top = P[:, 2] > H_MM - 0.15
    plain = rim_features(P[top], f[top], (0.0, 1.0))
    F = rim_features(P[top], f[top], (0.0, 1.0), rest_mm=P[~top], rest_frames=f[~top])
    x0, x1, _, _, _ = POCKET

    def rims(feats):
        return sorted(round(float(ln["point_xy_mm"][0])) for ln in feats.lines if abs(ln["direction_xy"][1]) > 0.9)

    # without the rest of the view: the chamfer's cut (x = 4) and the ramp's (x = 50) taken for rims
    assert any(abs(x - CH_MM) <= 1 for x in rims(plain)) and any(abs(x - RAMP_X0) <= 1 for x in rims(plain))
    assert rims(F) == [round(x0), round(x1)]
    assert F.n_slope_cuts > 40
