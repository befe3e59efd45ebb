"""Rim features from stripe ends and the registration check they give, on synthetic stripes whose
ends are known from the geometry (a rectangular top face with a round pocket)."""

import numpy as np
import pytest

from fusedge.reconstruct.laser.features import rim_features, stripe_ends

L_MM, W_MM = 70.0, 50.0          # top face, corner at the origin
CENTRE, RADIUS = np.array([45.0, 22.0]), 8.0  # round pocket


def _on_top(xy):
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= 0) & (x <= L_MM) & (y >= 0) & (y <= W_MM)
    return inside & (np.hypot(x - CENTRE[0], y - CENTRE[1]) > RADIUS)


def _scan(T_view_from_part, step_mm=0.8, along_mm=0.15, seed=0, end_sigma_mm=0.0, end_bias_mm=0.0):
    """Stripes along the view's x, one every ``step_mm`` along its y (the scan direction): the
    top-face points of the part moved by ``T_view_from_part`` (3x3 planar), in the view's frame,
    with their frame ids; each sample jittered along the stripe (sub-sample end positions). With
    ``end_sigma_mm``, each segment's two ends moved along its stripe by their own N(0, end_sigma_mm)
    (the scatter of the stripe ends under speckle), and by ``end_bias_mm`` outward (a bias all the
    ends share)."""
    rng = np.random.default_rng(seed)
    Tinv = np.linalg.inv(T_view_from_part)
    pts, fr = [], []
    for k, y in enumerate(np.arange(-60.0, 60.0, step_mm)):
        x = np.arange(-60.0, 80.0, along_mm) + rng.uniform(0, along_mm)
        v = np.column_stack([x, np.full_like(x, y), np.ones_like(x)])
        part = v @ Tinv.T
        m = _on_top(part[:, :2])
        if end_sigma_mm > 0 or end_bias_mm != 0:
            idx = np.flatnonzero(m)
            m = np.zeros(len(x), dtype=bool)
            for r in (np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if len(idx) else []):
                m |= ((x >= x[r[0]] - end_bias_mm + rng.normal(0, end_sigma_mm))
                      & (x <= x[r[-1]] + end_bias_mm + rng.normal(0, end_sigma_mm)))
        pts.append(np.column_stack([v[m, :2], np.full(m.sum(), 20.0)]))
        fr.append(np.full(m.sum(), k))
    return np.vstack(pts), np.concatenate(fr)


def _planar(deg, t):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), t[0]], [np.sin(a), np.cos(a), t[1]], [0, 0, 1.0]])


def _as4(T3):
    T = np.eye(4)
    T[:2, :2], T[:2, 3] = T3[:2, :2], T3[:2, 2]
    return T


#: four views turned 0 / 90 / 180 / 270 deg (+ a few degrees), placed apart
TURNS, OFFS = (6.0, 92.0, 183.0, 269.0), ((-25.0, -20.0), (30.0, -35.0), (40.0, 30.0), (-30.0, 35.0))


def _four_scans(errs, seed=20):
    """The four views' scans (ends scattered by 0.05 mm, sampled every 0.05 mm) registered with
    the known errors ``errs`` (3x3 planar, one per view): (true poses, points, frame ids,
    registrations, scan steps)."""
    Ts = [_planar(a, t) for a, t in zip(TURNS, OFFS)]
    scans = [_scan(T, seed=seed + k, end_sigma_mm=0.05, along_mm=0.05) for k, T in enumerate(Ts)]
    reg = [_as4(E @ Ts[0] @ np.linalg.inv(T)) for E, T in zip(errs, Ts)]
    return Ts, [P for P, _ in scans], [f for _, f in scans], reg, [((0.0, 1.0, 0.0), 0.8)] * 4


def test_stripe_ends_are_the_segments_outermost_points():
    # two frames: one segment [0, 10] mm, one split by a 3 mm gap into [0, 4] and [7, 10]
    x1 = np.arange(0.0, 10.01, 0.5)
    x2 = np.r_[np.arange(0.0, 4.01, 0.5), np.arange(7.0, 10.01, 0.5)]
    P = np.vstack([np.column_stack([x1, np.zeros_like(x1), np.ones_like(x1)]),
                   np.column_stack([x2, np.ones_like(x2), np.ones_like(x2)])])
    f = np.r_[np.zeros(len(x1), int), np.ones(len(x2), int)]
    ends, out = stripe_ends(P, f, (0.0, 1.0))
    got = sorted(zip(ends[:, 1], ends[:, 0], out[:, 0]))
    assert got == [(0.0, 0.0, -1.0), (0.0, 10.0, 1.0), (1.0, 0.0, -1.0), (1.0, 4.0, 1.0),
                   (1.0, 7.0, -1.0), (1.0, 10.0, 1.0)]


def test_rim_features_recover_the_pocket_and_the_outline():
    T = _planar(31.0, (-20.0, -15.0))
    P, f = _scan(T)
    F = rim_features(P, f, (0.0, 1.0))
    assert len(F.circles) == 1
    c = F.circles[0]
    # the pocket's centre in the view's frame; ends are sampled every 0.15 mm along the stripe,
    # so the fit is exact to a few hundredths
    assert np.linalg.norm(c["centre_xy_mm"] - (T[:2, :2] @ CENTRE + T[:2, 2])) < 0.03
    # the ends are the face's last samples: outside the pocket by up to one sample spacing (0.15 mm)
    assert RADIUS < c["radius_mm"] < RADIUS + 0.15
    # the four sides (turned 31 deg from the stripes: every stripe crosses them)
    dirs = sorted({round(float(np.degrees(np.arctan2(ln["direction_xy"][1], ln["direction_xy"][0]))) % 180)
                   for ln in F.lines if ln["length_mm"] > 40})
    assert dirs == [31, 121]


def test_too_few_rims_are_not_verified():
    # view 1 sees only a sliver of the face with no pocket: no circle, one rim or none
    from fusedge.reconstruct.laser.features import pose_check

    T0 = _planar(28.0, (-25.0, -20.0))
    F0 = rim_features(*_scan(T0), (0.0, 1.0))
    P, f = _scan(_planar(28.0, (-25.0, -20.0)))
    keep = P[:, 1] < P[:, 1].min() + 6.0
    F1 = rim_features(P[keep], f[keep], (0.0, 1.0))
    c = pose_check(F0, F1, np.eye(4))
    assert c["circle_offset_mm"] is None and c["bound_mm"] is None and c["bound_deg"] is None


@pytest.mark.parametrize("deg_err, t_err, verified", [(0.0, (0.0, 0.0), True), (0.047, (0.05, -0.03), False),
                                                      (0.3, (0.4, -0.2), False)])
@pytest.mark.parametrize("turn_deg", [90.0, 180.0])
def test_pose_check_measures_a_known_error(deg_err, t_err, verified, turn_deg):
    # views turned 90 deg cross different rims steeply: the check uses every end of one view near a
    # rim of the other (sharp across its stripe), and the circles; the correction it asks for must
    # be the inverse of the known error E (truth) within its stated sigma
    from fusedge.reconstruct.laser.features import pose_check

    T0 = _planar(6.0, (-25.0, -20.0))
    T1 = _planar(6.0 + turn_deg - 4.0, (30.0, -35.0) if turn_deg == 90.0 else (40.0, 30.0))
    F0 = rim_features(*_scan(T0, seed=1, along_mm=0.05), (0.0, 1.0))
    F1 = rim_features(*_scan(T1, seed=2, along_mm=0.05), (0.0, 1.0))
    E = _planar(deg_err, t_err)
    T = E @ T0 @ np.linalg.inv(T1)
    centre = T0[:2, :2] @ np.array([L_MM / 2, W_MM / 2]) + T0[:2, 2]
    c = pose_check(F0, F1, _as4(T), centre_xy=centre)
    assert c["n_features"] >= 3
    assert c["rotation_deg"] == pytest.approx(-deg_err, abs=max(3 * c["rotation_sigma_deg"], 0.005))
    moved = E[:2, :2] @ centre + E[:2, 2] - centre  # the error's displacement at the centre
    assert np.linalg.norm(c["translation_mm"] + moved) < max(3 * c["translation_sigma_mm"], 0.01)
    # ends sampled every 0.05 mm along the stripes (0.014 mm rms) on 50-70 mm rims: the rotation's
    # sigma ~0.014 * sqrt(12 / 60) / 50 rad per rim, a few thousandths of a degree in all; the
    # jackknife over the physical rims (a side's line in both views left out together: four sides
    # and the pocket) leaves the rotation to one long side at a time: up to about twice that
    assert c["rotation_sigma_deg"] < 0.015 and c["translation_sigma_mm"] < 0.02
    assert (c["bound_deg"] <= 0.05 and c["bound_mm"] <= 0.1) == verified
    # the correction applied: the features agree (a second check finds nothing left)
    c2 = pose_check(F0, F1, c["T_correction"] @ _as4(T), centre_xy=centre)
    assert abs(c2["rotation_deg"]) < 0.005 and np.linalg.norm(c2["translation_mm"]) < 0.005


def test_pose_graph_undoes_known_errors_of_four_views():
    # four views turned 0 / 90 / 180 / 270 deg (+ a few degrees), their stripe ends scattered along
    # the stripes by 0.05 mm, registered with known errors E_k (up to 0.08 deg, 0.16 mm): the
    # corrections all six pairs ask for together bring every view within half the reconstruction's
    # tolerance of the truth (0.025 deg, 0.05 mm; measured 0.001 / 0.037), and a view at 90 deg to
    # view 0 -- few rims shared with it, all of them with the view at 180 deg to it -- is fixed
    # more firmly than by its direct pair alone (measured 0.007 vs 0.013 deg)
    from fusedge.reconstruct.laser.features import pose_check, pose_graph

    Ts = [_planar(a, t) for a, t in zip(TURNS, OFFS)]
    feats = [rim_features(*_scan(T, seed=10 + k, end_sigma_mm=0.05, along_mm=0.05), (0.0, 1.0))
             for k, T in enumerate(Ts)]
    errs = [_planar(0.0, (0.0, 0.0)), _planar(0.06, (0.08, -0.05)), _planar(-0.04, (-0.1, 0.12)),
            _planar(0.08, (0.15, 0.06))]
    reg = [_as4(E @ Ts[0] @ np.linalg.inv(T)) for E, T in zip(errs, Ts)]
    centre = Ts[0][:2, :2] @ np.array([L_MM / 2, W_MM / 2]) + Ts[0][:2, 2]
    g = pose_graph(feats, reg, centre_xy=centre)
    assert g is not None and g["n_pairs"] == 6
    for k in range(1, 4):
        D = np.linalg.inv(_as4(Ts[0] @ np.linalg.inv(Ts[k]))) @ g["T_correction"][k] @ reg[k]
        assert abs(np.degrees(np.arctan2(D[1, 0], D[0, 0]))) < 0.025
        assert np.linalg.norm(D[:2, :2] @ centre + D[:2, 3] - centre) < 0.05
        assert g["rotation_sigma_deg"][k] < 0.025 and g["translation_sigma_mm"][k] < 0.025
    for k in (1, 3):
        assert g["rotation_sigma_deg"][k] < pose_check(feats[0], feats[k], reg[k], centre_xy=centre)["rotation_sigma_deg"]
    # a view that no pair fixes (a sliver of the face, no pocket): no graph
    P, f = _scan(Ts[3], seed=3)
    keep = P[:, 1] < P[:, 1].min() + 6.0
    assert pose_graph(feats[:3] + [rim_features(P[keep], f[keep], (0.0, 1.0))], reg, centre_xy=centre) is None


def test_pose_graph_sigma_counts_the_errors_its_pairs_share():
    # each pair's correction is a linear function of the rim fit's error sources (every end along its
    # stripe and across, every rim's offset and slope, the circles', the ends' common bias): with the
    # model's variances their responses' sum of squares is the fit's covariance before its chi-square
    # and jackknife scaling (to rounding). A view's ends and rims enter every pair it is in, so the
    # graph's standard deviation with those shared sources is at least the independent pairs' one
    from fusedge.reconstruct.laser.features import _moved, pose_check, pose_graph

    Ts = [_planar(a, t) for a, t in zip(TURNS, OFFS)]
    feats = [rim_features(*_scan(T, seed=10 + k, end_sigma_mm=0.05), (0.0, 1.0)) for k, T in enumerate(Ts)]
    reg = [_as4(Ts[0] @ np.linalg.inv(T)) for T in Ts]
    centre = Ts[0][:2, :2] @ np.array([L_MM / 2, W_MM / 2]) + Ts[0][:2, 2]
    for i, j in ((0, 1), (0, 2), (1, 3)):
        c = pose_check(_moved(feats[i], reg[i]), feats[j], reg[j], centre_xy=centre, labels=(i, j))
        names, R = c["sources"]
        R = R[:, :3]
        Cm = c["model_covariance"]
        s = np.sqrt(np.diag(Cm))
        np.testing.assert_allclose((R.T @ R) / np.outer(s, s), Cm / np.outer(s, s), atol=1e-6)
        assert len(set(names)) == len(names)
        assert any(k[0] == "end" and k[1] == i for k in names) and any(k[0] == "line" and k[1] == j for k in names)
    g = pose_graph(feats, reg, centre_xy=centre)
    for k in range(1, 4):
        assert g["rotation_sigma_deg"][k] >= g["rotation_sigma_independent_deg"][k]
        assert g["translation_sigma_mm"][k] >= g["translation_sigma_independent_mm"][k]


def test_pose_graph_without_a_joint_covariance_takes_the_bound_for_any_correlation(monkeypatch):
    # where the pairs' joint covariance is not finite, each standard deviation is the sum of the
    # pairs' contributions (Cauchy-Schwarz: fully correlated pairs), at least the independent one
    from fusedge.reconstruct.laser import features

    Ts = [_planar(a, t) for a, t in zip(TURNS, OFFS)]
    feats = [rim_features(*_scan(T, seed=10 + k, end_sigma_mm=0.05), (0.0, 1.0)) for k, T in enumerate(Ts)]
    reg = [_as4(Ts[0] @ np.linalg.inv(T)) for T in Ts]
    centre = Ts[0][:2, :2] @ np.array([L_MM / 2, W_MM / 2]) + Ts[0][:2, 2]
    g = features.pose_graph(feats, reg, centre_xy=centre)
    monkeypatch.setattr(features, "_pairs_covariance", lambda pairs: np.full((3 * len(pairs),) * 2, np.nan))
    b = features.pose_graph(feats, reg, centre_xy=centre)
    for k in range(1, 4):
        assert np.isfinite(b["rotation_sigma_deg"][k]) and np.isfinite(b["translation_sigma_mm"][k])
        assert b["rotation_sigma_deg"][k] >= g["rotation_sigma_deg"][k]
        assert b["translation_sigma_mm"][k] >= g["translation_sigma_mm"][k]


def test_pairs_joint_covariance_keeps_each_pairs_own_and_correlates_through_shared_sources():
    from fusedge.reconstruct.laser.features import _pairs_covariance

    rng = np.random.default_rng(0)
    R = rng.normal(size=(3, 4))
    C1, C3 = np.diag([4.0, 1.0, 2.0]), np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 3.0]])
    S = _pairs_covariance([((list("abc"), R), C1), ((list("cab"), R[[2, 0, 1]]), C1),
                           ((list("def"), rng.normal(size=(3, 4))), C3)])
    np.testing.assert_allclose(S[:3, :3], C1, atol=1e-12)
    np.testing.assert_allclose(S[6:, 6:], C3, atol=1e-12)
    np.testing.assert_allclose(S[:3, 3:6], C1, atol=1e-12)  # the same sources: fully correlated
    np.testing.assert_allclose(S[:6, 6:], 0.0, atol=1e-12)  # none shared: independent


@pytest.mark.parametrize("graph", [True, False])
def test_a_view_shown_off_is_moved_where_the_pose_graph_agrees_else_refused(graph, monkeypatch):
    # four synthetic views, view 3 registered 0.25 mm off (its height-image pose, say): its rims
    # against view 0's show it off; the rims of every pair agree with them (a consistent graph),
    # so it takes its rims' pose -- within half the tolerance of the truth (0.025 deg / 0.05 mm;
    # measured 0.021 deg) -- doubtful (the rims
    # and the first pose disagree), not refused. Without the graph's confirmation (the graph off,
    # or its chi-square bound 0) the scan is refused, as before.
    from fusedge.reconstruct.laser import pipeline

    monkeypatch.setattr(pipeline, "RIM_POSE_GRAPH", graph)
    Ts, obj, fr, reg, steps = _four_scans([_planar(0.0, (0.0, 0.0))] * 3 + [_planar(0.0, (0.2, -0.15))])
    checks = pipeline.check_registration(obj, fr, steps, reg)
    c = checks[3]
    if not graph:
        assert c["refuse"] and "mm (+-" in c["reason"], c
        return
    assert not c["refuse"] and c["refined"] and c["refined_from"] == "pose graph", c
    # the graph's correction at the first pose (evidence in result.json): the 0.25 mm put in
    assert c["pose_graph"]["n_pairs"] == 6 and abs(c["pose_graph"]["translation_mm"] - 0.25) < 0.05, c["pose_graph"]
    assert c["verdict"] == "doubtful" and "disagree by 0.2" in c["reason"], c["reason"]
    D = np.linalg.inv(_as4(Ts[0] @ np.linalg.inv(Ts[3]))) @ c["T_view0_from_view"]
    centre = Ts[0][:2, :2] @ np.array([L_MM / 2, W_MM / 2]) + Ts[0][:2, 2]
    assert abs(np.degrees(np.arctan2(D[1, 0], D[0, 0]))) < 0.025
    assert np.linalg.norm(D[:2, :2] @ centre + D[:2, 3] - centre) < 0.05
    monkeypatch.setattr(pipeline, "GRAPH_MAX_CHI2", 0.0)
    assert pipeline.check_registration(obj, fr, steps, reg)[3]["refuse"]


@pytest.mark.parametrize("verifies", [True, False])
def test_a_view_at_its_pose_graph_pose_carries_the_graphs_three_sigma_bound(verifies, monkeypatch):
    # four synthetic views with small known errors: each view takes its consistent graph's pose and
    # carries the graph's own bound, GRAPH_BOUND_SIGMAS x the graph's shared-source sigma (the
    # translation's with the shared end offset); with a tolerance tighter than both bounds the
    # reason names both (the graph's in brackets); with GRAPH_VERIFIES off there is no graph bound
    from fusedge.reconstruct.laser import pipeline
    from fusedge.reconstruct.laser.features import pose_graph

    monkeypatch.setattr(pipeline, "GRAPH_VERIFIES", verifies)
    _, obj, fr, reg, steps = _four_scans([_planar(0.0, (0.0, 0.0)), _planar(0.02, (0.03, 0.0)),
                                          _planar(-0.01, (0.0, 0.02)), _planar(0.0, (0.02, -0.01))])
    checks = pipeline.check_registration(obj, fr, steps, reg)
    feats, centre = pipeline.view_rim_features(obj, fr, steps)
    g = pose_graph(feats, reg, centre_xy=centre)
    for k in range(1, 4):
        c = checks[k]
        assert c["refined_from"] == "pose graph" and c["verdict"] == "ok", c["reason"]
        if not verifies:
            assert "graph_bound_deg" not in c
            continue
        assert c["graph_bound_deg"] == pytest.approx(3.0 * g["rotation_sigma_deg"][k], rel=1e-9)
        assert c["graph_bound_mm"] == pytest.approx(3.0 * np.hypot(g["translation_sigma_mm"][k],
                                                                   c["shared_offset_sigma_mm"]), rel=1e-9)
    tight = pipeline.check_registration(obj, fr, steps, reg, max_rotation_error_deg=0.015)
    for k in range(1, 4):
        assert tight[k]["verdict"] == "doubtful"
        assert ("(by the pose graph to" in tight[k]["reason"]) == verifies, tight[k]["reason"]


@pytest.mark.parametrize("verifies", [True, False])
def test_the_graphs_bound_alone_verifies_a_view_only_where_its_height_images_agree(verifies, monkeypatch):
    # the decisive case of the graph's bound: within the tolerance where view 0's rims' bound is not.
    # The four views above, the graph's bound made tighter than the rims' (0.3 sigma: 0.003 deg
    # against 0.020 - 0.031) and a rotation tolerance of 0.015 deg between them: views 1 and 2 are
    # ok by the graph's bound alone (doubtful without it); view 3's graph pose is 0.021 deg from its
    # height images' (its known error 0.02 deg), beyond the tolerance: doubtful with the graph too
    from fusedge.reconstruct.laser import pipeline

    monkeypatch.setattr(pipeline, "GRAPH_VERIFIES", verifies)
    monkeypatch.setattr(pipeline, "GRAPH_BOUND_SIGMAS", 0.3)
    _, obj, fr, reg, steps = _four_scans([_planar(0.0, (0.0, 0.0)), _planar(0.02, (0.03, 0.0)),
                                          _planar(-0.01, (0.0, 0.02)), _planar(0.0, (0.02, -0.01))])
    checks = pipeline.check_registration(obj, fr, steps, reg, max_rotation_error_deg=0.015)
    for k in range(1, 4):
        c = checks[k]
        assert c["refined_from"] == "pose graph" and c["bound_deg"] > 0.015, c
        if verifies:
            assert c["graph_bound_deg"] < 0.015
    assert [c["verdict"] for c in checks[1:]] == (["ok", "ok", "doubtful"] if verifies else ["doubtful"] * 3)
    if verifies:
        assert abs(checks[3]["refined_by_deg"]) > 0.015 and "height images disagree" in checks[3]["reason"]
    else:
        assert all("rotation verified to" in c["reason"] for c in checks[1:])


def test_ransac_pairs_are_distinct_and_uniform():
    # the two-point hypotheses: two distinct indices each, every ordered pair of n equally likely
    # (chi-square over the n (n - 1) pairs), the same pairs from the same seed
    from scipy.stats import chisquare

    from fusedge.reconstruct.laser.features import _two_point_draws

    for n in (2, 3, 7):
        ij = _two_point_draws(np.random.default_rng(n), n, 60000)
        assert ij.shape == (60000, 2) and ij.min() >= 0 and ij.max() < n and np.all(ij[:, 0] != ij[:, 1])
        counts = np.bincount(ij[:, 0] * n + ij[:, 1], minlength=n * n).reshape(n, n)
        assert not np.diag(counts).any()
        assert chisquare(counts[~np.eye(n, dtype=bool)]).pvalue > 1e-3
    np.testing.assert_array_equal(_two_point_draws(np.random.default_rng(1), 519, 150),
                                  _two_point_draws(np.random.default_rng(1), 519, 150))


def test_ransac_line_finds_skimages_line():
    # oracle: skimage.measure.ransac with LineModelND on a noisy rim (0.03 mm) among 40 % outliers:
    # the same inliers (the draws differ; both find the one line), the line within the noise
    from skimage.measure import LineModelND, ransac

    from fusedge.reconstruct.laser.features import ransac_line

    rng = np.random.default_rng(7)
    t = rng.uniform(-30, 30, 300)
    d = np.array([np.cos(0.4), np.sin(0.4)])
    line = np.array([5.0, -3.0]) + t[:, None] * d + rng.normal(0, 0.03, 300)[:, None] * np.array([-d[1], d[0]])
    P = np.vstack([line, rng.uniform(-30, 30, (200, 2))])
    mine = ransac_line(P, 0.12, trials=150, rng=0)
    _, theirs = ransac(P, LineModelND, min_samples=2, residual_threshold=0.12, max_trials=150, rng=0)
    assert mine is not None and mine[:300].mean() > 0.99
    assert (mine != theirs).sum() <= 2
    c = P[mine].mean(0)
    assert abs((c - np.array([5.0, -3.0])) @ np.array([-d[1], d[0]])) < 0.01


def test_end_scatter_is_the_ends_not_the_ransac_inliers():
    # ends scattered by 0.17 mm along their stripes (speckle 20 %): the RANSAC inliers lie within
    # the 0.12 mm band by construction (rms ~0.065 mm whatever the scatter); each rim is refitted to
    # its ends within 2.5 sigma, so its rms and the end sigma the check weights the ends by are the
    # ends' own (truth 0.17 mm, rms of the cut normal 0.95 of it; medians of 5 scans within 25 %)
    from fusedge.reconstruct.laser.features import _end_sigma

    got, rms = [], []
    for seed in range(5):
        F = rim_features(*_scan(_planar(2.0, (-25.0, -20.0)), along_mm=0.05, seed=seed, end_sigma_mm=0.17),
                         (0.0, 1.0))
        got.append(_end_sigma(F))
        rms += [ln["rms_mm"] for ln in F.lines if ln["n"] >= 40]
    assert float(np.median(rms)) == pytest.approx(0.95 * 0.17, rel=0.25)
    assert float(np.median(got)) == pytest.approx(0.17, rel=0.25)


def test_an_end_counts_for_its_own_rim_only():
    # a view's ends on its own rim y = 50 (crossed steeply by its stripes) near the corner with the
    # rim x = 0: the first lies 0.19 mm off x = 0, inside the gate of that rim without being a
    # sample of it; the ends on no rim of another direction stay
    from fusedge.reconstruct.laser.features import OTHER_RIM_SIN, RimFeatures, _own_rims

    ends = np.column_stack([np.r_[0.19, np.arange(2.0, 40.0, 2.0)], np.full(20, 50.0)])
    ends = np.vstack([ends, [[-0.02, 20.0], [0.03, 30.0]]])  # two ends on x = 0 (grazing stripes)
    line = {"point_xy_mm": np.array([20.0, 50.0]), "direction_xy": np.array([1.0, 0.0]), "length_mm": 39.8,
            "rms_mm": 0.03, "scatter_mm": 0.03, "n": 20, "ends_xy_mm": np.array([[0.19, 50.0], [39.99, 50.0]])}
    F = RimFeatures(lines=[line], n_ends=len(ends), ends_xy_mm=ends, stripe_dir_xy=np.array([0.0, 1.0]))
    (d, on), = _own_rims(F)
    n_other = np.array([-1.0, 0.0])  # the normal of the rim x = 0
    assert abs(float(d @ n_other)) > OTHER_RIM_SIN
    assert on[:20].all() and not on[20:].any()


@pytest.mark.parametrize("deg_err, t_err, verdict", [(0.02, (0.02, -0.01), "ok"), (0.055, (0.03, 0.02), "doubtful"),
                                                     (0.005, (0.105, 0.0), "doubtful"), (0.09, (0.0, 0.0), "refused")])
def test_a_view_moved_onto_its_rims_is_ok_only_where_the_two_poses_agree(deg_err, t_err, verdict):
    # a view registered with a known error E (truth): the rims fix it to 0.006 deg / 0.014 mm (one
    # sigma), so it takes the rims' pose (within 0.005 deg / 0.01 mm of the truth) unless E is shown
    # beyond the tolerance by more than two sigma (refused); it is ok only where the height images'
    # pose (E) was within the tolerance of it (0.05 deg, 0.1 mm), else doubtful with the
    # disagreement named
    from fusedge.reconstruct.laser.pipeline import check_registration

    T0 = _planar(6.0, (-25.0, -20.0))
    T1 = _planar(6.0 + 90.0 - 4.0, (30.0, -35.0))
    P0, f0 = _scan(T0, seed=1, along_mm=0.05)
    P1, f1 = _scan(T1, seed=2, along_mm=0.05)
    E = _planar(deg_err, t_err)
    T_true = _as4(T0 @ np.linalg.inv(T1))
    T = _as4(E) @ T_true
    steps = [(np.array([0.0, 1.0, 0.0]), 0.8)] * 2
    c = check_registration([P0, P1], [f0, f1], steps, [np.eye(4), T])[1]
    if verdict == "refused":
        assert c["refuse"] and not c["refined"]
        return
    assert c["refined"] and not c["refuse"]
    D = np.linalg.inv(T_true) @ c["T_view0_from_view"]
    centre = np.array([L_MM / 2, W_MM / 2, 0.0])
    assert abs(np.degrees(np.arctan2(D[1, 0], D[0, 0]))) < 0.005
    assert np.linalg.norm(D[:3, :3] @ centre + D[:3, 3] - centre) < 0.01
    assert c["verdict"] == verdict, c["reason"]
    assert ("disagree" in c["reason"]) == (verdict == "doubtful")
