"""A chamfer's crease as a rim-check feature: ``crease_line`` places the crease where the top face
meets a 45 deg chamfer or an 18 deg ramp from the planes of the points either side (the stripe ends
there lie a band beyond it), and ``pose_check`` recovers a known registration error from creases
alone; a stripe end that runs on down a slope (a cut) is matched to no rim. Synthetic stripes of a
known chamfered block (no pockets, no walls on the top face: only creases)."""

import numpy as np
import pytest

from fusedge.reconstruct.laser.features import crease_line, pose_check, rim_features

L_MM, W_MM, H_MM, CH_MM = 80.0, 60.0, 20.0, 4.0
RAMP_X0, RAMP_DEG = 60.0, 18.0
BAND_MM = 0.15


@pytest.fixture
def height(chamfered_block):
    return chamfered_block(L_MM, W_MM, H_MM, CH_MM, RAMP_X0, RAMP_DEG, outside_mm=-1.0)


def _scan(rng, height, angle_deg=30.0, step_mm=0.5, along_mm=0.3, noise_mm=0.02, T=None):
    """Stripes across the scan direction (``angle_deg`` from x) every ``step_mm``, a point every
    ``along_mm``; each point in the view's own frame (``T``: part -> view, 3x3 planar)."""
    a = np.radians(angle_deg)
    v = np.array([np.cos(a), np.sin(a)])  # scan direction
    u = np.array([-v[1], v[0]])  # along the stripe
    c = np.array([L_MM / 2, W_MM / 2])
    pts, fr = [], []
    s = np.arange(-70.0, 70.0, along_mm)
    for k, t in enumerate(np.arange(-60.0, 60.0, step_mm)):
        q = c + t * v + s[:, None] * u
        z = height(q)
        keep = z > 0.5
        p = np.column_stack([q[keep], z[keep] + rng.normal(0, noise_mm, keep.sum())])
        pts.append(p)
        fr.append(np.full(len(p), k))
    P, f = np.vstack(pts), np.concatenate(fr)
    if T is not None:
        P = np.column_stack([P[:, :2] @ T[:2, :2].T + T[:2, 2], P[:, 2]])
        v = T[:2, :2] @ v
    top = P[:, 2] > H_MM - BAND_MM
    return rim_features(P[top], f[top], v, rest_mm=P[~top], rest_frames=f[~top]), P, f, top


def _planar(deg, tx, ty):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, tx], [s, c, ty], [0.0, 0.0, 1.0]])


def test_crease_line_places_the_chamfer_and_the_ramp_crease_from_the_faces(rng, height):
    F, P, f, top = _scan(rng, height)
    assert F.n_slope_cuts > 50 and not F.lines  # every edge of the top face is a chamfer's or the ramp's
    # the four creases the stripes cross (x = 4 chamfer, x = 60 ramp, y = 4 and y = 56 chamfers)
    want = {("x", CH_MM): 45.0, ("x", RAMP_X0): RAMP_DEG, ("y", CH_MM): 45.0, ("y", W_MM - CH_MM): 45.0}
    got = {}
    for cr in F.creases:
        d = cr["direction_xy"]
        axis = "x" if abs(d[1]) > abs(d[0]) else "y"  # a crease along y lies at an x
        got[(axis, round(float(cr["point_xy_mm"][0 if axis == "x" else 1]), 1))] = cr
    for (axis, at), slope in want.items():
        cr = min((c for (ax, _), c in got.items() if ax == axis),
                 key=lambda c: abs(c["point_xy_mm"][0 if axis == "x" else 1] - at))
        place = cr["point_xy_mm"][0 if axis == "x" else 1]
        # the stripe ends lie about BAND / tan(slope) beyond the crease; the planes place it to the noise
        assert abs(place - at) < 0.02, (axis, at, place)
        assert abs(cr["slope_deg"] - slope) < 1.0
        assert 0.0 < np.sqrt(cr["offset_var_mm2"]) < 0.02


def test_crease_line_refuses_a_wall_and_a_flat_beyond():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 30, 4000)
    y = rng.uniform(0, 30, 4000)
    top = np.column_stack([x[x < 15], y[x < 15], np.full((x < 15).sum(), 10.0)])
    flat = np.column_stack([x[x >= 15], y[x >= 15], np.full((x >= 15).sum(), 9.0)])  # a step, no slope
    edge = {"point_xy_mm": np.array([15.0, 15.0]), "direction_xy": np.array([0.0, 1.0]), "outward_n": -1.0,
            "ends_xy_mm": np.array([[15.0, 2.0], [15.0, 28.0]])}  # normal (-1, 0) x -1: outward +x
    assert crease_line(top, flat, edge) is None


def test_pose_check_recovers_a_registration_error_from_creases(rng, height):
    F0, *_ = _scan(rng, height)
    M = _planar(90.0, 100.0, -20.0)  # view k: the part turned 90 deg and moved on the platform
    Fk, *_ = _scan(rng, height, angle_deg=30.0, T=M)
    assert len(F0.creases) >= 3 and len(Fk.creases) >= 3
    Minv = np.linalg.inv(M)
    E = _planar(0.04, 0.03, -0.05)  # the registration's error (view k -> view 0 frame)
    Tk = np.eye(4)
    Tk[:2, :2], Tk[:2, 3] = (E @ Minv)[:2, :2], (E @ Minv)[:2, 2]
    c = pose_check(F0, Fk, Tk, centre_xy=(L_MM / 2, W_MM / 2))
    assert c["bound_deg"] is not None and c["n_features"] >= 3
    # the correction undoes E about the centre: rotation -0.04 deg, and the translation at the centre
    Einv = np.linalg.inv(E)
    cen = np.array([L_MM / 2, W_MM / 2])
    want_t = Einv[:2, :2] @ cen + Einv[:2, 2] - cen
    assert abs(c["rotation_deg"] + 0.04) < 0.005
    assert np.allclose(c["translation_mm"], want_t, atol=0.01)
    assert c["rotation_sigma_deg"] < 0.02 and c["translation_sigma_mm"] < 0.03


def test_a_cut_end_is_matched_to_no_rim(rng, height):
    """View 0's ends on a chamfer's edge are cuts; a line of view k at the same edge (as where its
    stripes leave toward a face its camera does not see) gets none of them."""
    F0, *_ = _scan(rng, height)
    cut = F0.ends_cut
    assert cut is not None and cut.mean() > 0.3
    e = F0.ends_xy_mm[cut & (np.abs(F0.ends_xy_mm[:, 0] - CH_MM) < 1.0)]
    assert len(e) > 10
    fake = {"point_xy_mm": e.mean(0), "direction_xy": np.array([0.0, 1.0]), "length_mm": 40.0, "rms_mm": 0.05,
            "n": 40, "outward_n": float(np.mean(F0.ends_out_xy[cut & (np.abs(F0.ends_xy_mm[:, 0] - CH_MM) < 1.0)]
                                                @ np.array([-1.0, 0.0]))),
            "ends_xy_mm": np.array([e.mean(0) - [0, 20], e.mean(0) + [0, 20]]), "pocket": False, "scatter_mm": 0.05}
    from dataclasses import replace

    G = replace(F0, lines=[fake], creases=[])
    c = pose_check(replace(F0, creases=[]), G, np.eye(4))
    assert c["n_points"] == 0
