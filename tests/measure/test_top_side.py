"""The 3-D side of a boundary's edge choice (refine._top_side_scores): the top surface's point counts on
either side of each candidate position, against their definition evaluated point by point on a cloud
of a tilted plate with a straight boundary, points beyond it, off-plane clutter and points outside the
line's extent."""

import numpy as np

from fusedge.geometry.plane import PlaneFrame
import fusedge.measure.refine as refine
from fusedge.measure.refine import _top_side_scores
from fusedge.types import Plane


def test_top_side_counts_match_their_definition(monkeypatch):
    rng = np.random.default_rng(3)
    n = np.array([0.05, -0.08, 1.0])
    n /= np.linalg.norm(n)
    frame = PlaneFrame(Plane(normal=n, d_mm=2.0))
    p0, toward, d_ab = np.array([0.4, -0.2]), np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    # the top surface on the part side of the offset 0.1 mm (toward the part), a sparse rest beyond it,
    # clutter 0.5 mm below the plane, and points along the line beyond its extent
    along = rng.uniform(-12, 12, 60000)
    off = np.concatenate([rng.uniform(0.1, 1.5, 40000), rng.uniform(-1.5, 0.1, 20000)])
    keep = (off >= 0.1) | (rng.random(60000) < 0.05)
    ab = p0 + along[keep, None] * d_ab + off[keep, None] * toward
    X = frame.to_3d(ab) + rng.normal(0, 0.002, (int(keep.sum()), 1)) * n
    clutter = frame.to_3d(p0 + rng.uniform(-12, 12, (5000, 1)) * d_ab + rng.uniform(-1, 1, (5000, 1)) * toward) - 0.5 * n
    cloud = np.vstack([X, clutter])
    positions = np.array([-0.3, 0.0, 0.1, 0.1 + 1e-9, 0.25, 0.6])
    half, tol_h, t_range = 0.12, 0.01, (-10.0, 10.0)
    got = _top_side_scores(cloud, frame, p0, toward, d_ab, t_range, positions, halfwidth_mm=half,
                           height_tol_mm=tol_h)

    # the definition, point by point: plane coordinates of every point, the top surface's points in range
    rel = cloud - frame.to_3d(p0[None])[0]
    m3 = frame.direction_to_3d(toward[None])[0]
    d3 = frame.direction_to_3d(d_ab[None])[0]
    o_all, a_all = rel @ m3, rel @ d3
    top = (np.abs(cloud @ n - 2.0) < tol_h) & (a_all >= t_range[0]) & (a_all <= t_range[1])
    for x, (llr, n_in, n_out) in zip(positions, got):
        o = o_all[top]
        want_in = int(np.sum((o >= x) & (o < x + half)))
        want_out = int(np.sum((o >= x - half) & (o < x)))
        assert (n_in, n_out) == (want_in, want_out)
        N = want_in + want_out
        want = 0.0 if want_in <= want_out else want_in * np.log(2 * want_in / N) + (
            want_out * np.log(2 * want_out / N) if want_out else 0.0)
        assert llr == want
    # where the top surface ends (0.1 mm) the step is the strongest
    assert int(np.argmax([g[0] for g in got])) in (2, 3)
    # the band test in chunks of the cloud (refine.TOP_SIDE_CHUNK points; here 997, the last chunk partial):
    # the same counts and ratios as in one
    monkeypatch.setattr(refine, "TOP_SIDE_CHUNK", 997)
    assert _top_side_scores(cloud, frame, p0, toward, d_ab, t_range, positions, halfwidth_mm=half,
                            height_tol_mm=tol_h) == got
    assert len(cloud) % 997 and len(cloud) > 997
