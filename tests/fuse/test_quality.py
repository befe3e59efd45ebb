"""Trust score and verdict (fusedge.fuse.quality): exact fractions on constructed edge sets, the
point-to-line distance against a brute-force oracle, the null edges, the verdict thresholds."""

import numpy as np
import pytest

from fusedge.fuse.affine import map_points
from fusedge.fuse.quality import (FAILED_NULL_RATIO, FAILED_WITHIN_1PX, OK_NULL_RATIO, OK_WITHIN_1PX,
                                  edge_agreement, null_edges, oriented_distance, verdict)


def _A(sx=1.4, sy=1.7, deg=8.0, tx=30.0, ty=12.0):
    t = np.radians(deg)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    A = np.eye(3)
    A[:2, :2] = R @ np.diag([sx, sy])
    A[:2, 2] = [tx, ty]
    return A


def _line_set(n=200):
    """Range edge points on 4 straight lines (a square of side 100 px) and their normals."""
    t = np.linspace(0, 100, n // 4, endpoint=False)
    z = np.zeros_like(t)
    p = np.vstack([np.column_stack([t, z]), np.column_stack([100 + z, t]),
                   np.column_stack([100 - t, 100 + z]), np.column_stack([z, 100 - t])]) + 20
    nrm = np.vstack([np.tile(v, (len(t), 1)) for v in ([0, 1], [1, 0], [0, 1], [1, 0])]).astype(float)
    return p, nrm


def _mapped(A, p, nrm):
    q = map_points(A, p)
    m = nrm @ np.linalg.inv(A[:2, :2])
    return q, m / np.linalg.norm(m, axis=1, keepdims=True)


def test_fractions_are_exact_on_a_constructed_set():
    A = _A()
    p, nrm = _line_set(400)
    q, qn = _mapped(A, p, nrm)
    n, side = len(p), len(p) // 4
    # sides 0 and 1 exactly on; side 2 moved 2.5 px along its normal (within 3 px, not 1); side 3 absent
    # (whole sides: a point-to-line distance would let a moved point next to an unmoved one count)
    q2 = q.copy()
    q2[2 * side:3 * side] += 2.5 * qn[2 * side:3 * side]
    dst, dn = q2[:3 * side], qn[:3 * side]
    a = edge_agreement(A, p, nrm, dst, dn)
    assert a.within_1px == pytest.approx(0.5, abs=1e-12)
    assert a.within_3px == pytest.approx(0.75, abs=1e-12)
    # residual: 0 for half, 2.5 px for a quarter, the 3 px cap for the unmatched quarter
    assert a.residual_rms_px == pytest.approx(np.sqrt(0.25 * 2.5 ** 2 + 0.25 * 9.0), abs=1e-9)
    assert a.residual_median_px == pytest.approx(1.25, abs=1e-9)   # between the 0 and 2.5 px halves
    # the moved side is beyond the 2 px label tolerance: 2 of the 3 intensity sides are explained
    assert a.intensity_explained == pytest.approx(2 / 3)
    assert a.n_range == n and a.n_intensity == 3 * side


def test_wrong_orientation_does_not_count():
    A = _A()
    p, nrm = _line_set(400)
    p, nrm = p[:100], nrm[:100]                           # one straight side
    q, qn = _mapped(A, p, nrm)
    rot = qn @ np.array([[0.0, -1.0], [1.0, 0.0]]).T      # the same points, normals turned 90 deg
    assert edge_agreement(A, p, nrm, q, rot).within_1px == 0.0
    assert edge_agreement(A, p, nrm, q, -qn).within_1px == 1.0   # polarity (sign) is ignored


def test_point_to_line_distance_matches_brute_force(rng):
    A = _A(1.3, 1.5, -4.0, 5.0, 9.0)
    rp = rng.uniform(0, 80, size=(300, 2))
    rn = rng.normal(size=(300, 2))
    rn /= np.linalg.norm(rn, axis=1, keepdims=True)
    ip = rng.uniform(0, 130, size=(3000, 2))
    inn = rng.normal(size=(3000, 2))
    inn /= np.linalg.norm(inn, axis=1, keepdims=True)
    d = oriented_distance(A, rp, rn, ip, inn, cap_px=3.0, min_cos=0.8, k=3000)
    # oracle: every pair, by plain NumPy broadcasting
    q = map_points(A, rp)
    m = rn @ np.linalg.inv(A[:2, :2])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    diff = q[:, None, :] - ip[None]
    near = np.linalg.norm(diff, axis=2) <= 3.0
    same = np.abs(m @ inn.T) >= 0.8
    line = np.abs(np.sum(diff * inn[None], axis=2))
    want = np.where(near & same, line, np.inf).min(axis=1)
    want[want > 3.0] = np.inf
    assert np.array_equal(np.isfinite(d), np.isfinite(want))
    assert np.allclose(d[np.isfinite(d)], want[np.isfinite(want)], atol=1e-12)


def test_null_edges():
    p = np.array([[0.0, 0.0], [10.0, 5.0], [99.0, 49.0]])
    n = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    r, rn = null_edges(p, n, (50, 100), "rotated")
    assert np.allclose(r, [[99, 49], [89, 44], [0, 0]]) and np.allclose(rn, -n)
    s, sn = null_edges(p, n, (50, 100), "shifted")
    assert np.allclose(s, [[50, 25], [60, 30], [49, 24]]) and np.allclose(sn, n)
    with pytest.raises(ValueError):
        null_edges(p, n, (50, 100), "mirrored")


@pytest.mark.parametrize("score, null, want", [
    (0.95, 0.05, "ok"),
    (OK_WITHIN_1PX, OK_WITHIN_1PX / OK_NULL_RATIO, "ok"),
    (OK_WITHIN_1PX - 0.01, 0.01, "doubtful"),
    (0.95, 0.95 / OK_NULL_RATIO + 0.01, "doubtful"),
    (FAILED_WITHIN_1PX - 0.01, 0.0, "failed"),
    (0.5, 0.5 / FAILED_NULL_RATIO + 0.01, "failed"),
])
def test_verdict_thresholds(score, null, want):
    v, why = verdict(score, null)
    assert v == want and why


def test_support_extent_flags_a_map_resting_on_one_corner():
    A = _A()
    p, nrm = _line_set(400)
    q, qn = _mapped(A, p, nrm)
    keep = (p[:, 0] <= 60) & (p[:, 1] <= 60)                   # the intensity edges of one corner only
    a = edge_agreement(A, p, nrm, q[keep], qn[keep], data_bbox=(20.0, 20.0, 120.0, 120.0))
    # the matched points (oriented_distance is checked against brute force above): the kept corner
    # and the points within 3 px beyond it on the same lines (point-to-line distance 0)
    on = p[oriented_distance(A, p, nrm, q[keep], qn[keep]) <= 1.0]
    assert len(on) >= keep.sum()
    lo, hi = np.percentile(on, [2, 98], axis=0)
    assert a.support_extent == pytest.approx(min((hi - lo) / 100.0), abs=1e-12)
    assert a.support_extent < 0.45
    v, why = verdict(0.95, 0.01, a.support_extent)
    assert v == "doubtful" and "extrapolation" in why
    assert verdict(0.95, 0.01, 0.9)[0] == "ok"
