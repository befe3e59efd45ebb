"""3-D pre-processing and edge detectors on synthetic grid clouds with exact geometry."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fusedge.edges3d.detectors import laplacian_edges, step_edges
from fusedge.errors import InputError
from fusedge.edges3d.preprocess import (
    build_ortho_grid, estimate_pitch_mm, remove_outliers_grid, remove_outliers_knn, segment_top_surface,
    voxel_downsample,
)

PITCH = 0.05


def _plate_cloud(rng, n_out=300, hole_r=1.5, noise=0.005):
    """Plate top at z=100 with a through-hole (table at z=102 seen through it), on a 0.05 mm grid."""
    x, y = np.meshgrid(np.arange(-5, 5, PITCH), np.arange(-4, 4, PITCH))
    x, y = x.ravel(), y.ravel()
    inside = x**2 + y**2 < hole_r**2
    z = np.where(inside, 102.0, 100.0) + rng.normal(0, noise, x.size)
    P = np.column_stack([x, y, z])
    idx = rng.choice(len(P), n_out, replace=False)
    P[idx, 2] += rng.choice([-1, 1], n_out) * rng.uniform(0.3, 3.0, n_out)
    out = np.zeros(len(P), bool)
    out[idx] = True
    perm = rng.permutation(len(P))
    return P[perm], out[perm], inside[perm]


def test_pitch_and_grid(rng):
    P, _, _ = _plate_cloud(rng)
    assert abs(estimate_pitch_mm(P) - PITCH) < 1e-9
    g = build_ortho_grid(P)
    assert g.shape == (160, 200) and g.count.max() == 1 and g.occupied.sum() == len(P)
    coarse = build_ortho_grid(P, pitch_mm=2 * PITCH)  # the paper's down-sampling
    assert coarse.occupied.sum() < 0.3 * len(P)
    assert abs(g.cloud_pitch_mm - PITCH) < 1e-9 and coarse.cloud_pitch_mm is None  # (given a pitch: not estimated)
    # automatic down-sampling (32 k points, at most 4 k cells): the smallest integer multiple of the
    # cloud's own pitch that keeps the grid below the limit; the cloud's pitch kept beside it
    auto = build_ortho_grid(P, max_cells=4000, reduce="pick")
    assert abs(auto.pitch_mm - 3 * PITCH) < 1e-9 and abs(auto.cloud_pitch_mm - PITCH) < 1e-9
    assert auto.occupied.sum() <= 4000
    cleaned, _ = remove_outliers_grid(auto)
    assert cleaned.cloud_pitch_mm == auto.cloud_pitch_mm


def test_nn_distances_against_kdtree(rng):
    # blocks of 64 rows: a count that is no multiple of it, duplicates included (distance 0)
    from fusedge.edges3d.preprocess import _nn_distances

    from fusedge.edges3d.preprocess import _nn_distances_brute

    xy = rng.uniform(0, 3, (150, 2))
    xy[149] = xy[3]
    d, _ = cKDTree(xy).query(xy, k=2)
    assert np.allclose(_nn_distances(xy), d[:, 1], rtol=0, atol=1e-12)
    # the sorted sweep (a few steps on a grid, brute force where 64 steps do not settle it: a column
    # of equal x) gives the brute force's values exactly, and the k-d tree's to 1e-12
    gx, gy = np.meshgrid(np.arange(25) * PITCH, np.arange(24) * PITCH)
    for pts in (np.column_stack([gx.ravel(), gy.ravel()]) + rng.normal(0, 1e-3 * PITCH, (600, 2)),
                np.column_stack([np.zeros(300), rng.uniform(0, 1, 300)]), np.round(rng.uniform(0, 1, (400, 2)), 1)):
        d, _ = cKDTree(pts).query(pts, k=2)
        assert np.array_equal(_nn_distances(pts), _nn_distances_brute(pts))
        assert np.allclose(_nn_distances(pts), d[:, 1], rtol=0, atol=1e-12)


def test_grid_in_chunks(rng, monkeypatch):
    # The grid's two passes over the cloud run in chunks of rows: with chunks of 97 rows (the pitch
    # window's points spread over many of them, a chunk's extent missing the window skipped) the same
    # grid as in one chunk, and each cell the last of its points, rint((c - min) / pitch) per axis.
    import fusedge.edges3d.preprocess as pp

    P, _, _ = _plate_cloud(rng)
    one = [pp.build_ortho_grid(P, max_cells=4000, reduce=r) for r in ("pick", "mean")]
    monkeypatch.setattr(pp, "_CHUNK", 97)
    many = [pp.build_ortho_grid(P, max_cells=4000, reduce=r) for r in ("pick", "mean")]
    for a, b in zip(one, many):
        assert a.pitch_mm == b.pitch_mm == 3 * a.cloud_pitch_mm and a.cloud_pitch_mm == b.cloud_pitch_mm
        assert np.array_equal(a.xyz_mm, b.xyz_mm, equal_nan=True) and np.array_equal(a.count, b.count)
    p = many[0].pitch_mm
    ix = np.rint((P[:, 0] - P[:, 0].min()) / p).astype(int)
    iy = np.rint((P[:, 1] - P[:, 1].min()) / p).astype(int)
    last = np.full(many[0].shape, -1)
    last[iy, ix] = np.arange(len(P))
    occ = last >= 0
    assert np.array_equal(many[0].occupied, occ) and np.array_equal(many[0].xyz_mm[occ], P[last[occ]])
    assert abs(many[0].cloud_pitch_mm - PITCH) < 1e-9


def test_grid_cells_match_per_point_rounding(rng):
    # each point's cell is rint((c - min) / pitch) per axis: counts per cell against np.unique of those
    P, _, _ = _plate_cloud(rng)
    P[:, :2] += rng.uniform(-0.3, 0.3, (len(P), 2)) * PITCH  # off the exact lattice
    g = build_ortho_grid(P, pitch_mm=2.5 * PITCH)
    ix = np.rint((P[:, 0] - P[:, 0].min()) / (2.5 * PITCH)).astype(int)
    iy = np.rint((P[:, 1] - P[:, 1].min()) / (2.5 * PITCH)).astype(int)
    assert g.shape == (iy.max() + 1, ix.max() + 1)
    cells, counts = np.unique(np.column_stack([iy, ix]), axis=0, return_counts=True)
    assert np.array_equal(g.count[cells[:, 0], cells[:, 1]], counts) and g.count.sum() == len(P)
    picked = build_ortho_grid(P, pitch_mm=2.5 * PITCH, reduce="pick")
    last = np.full(g.shape, -1)
    last[iy, ix] = np.arange(len(P))  # the last point of each cell is the one picked
    occ = last >= 0
    assert np.array_equal(picked.occupied, occ) and np.array_equal(picked.xyz_mm[occ], P[last[occ]])
    F = np.asfortranarray(P)  # (its columns are contiguous: the grid must still copy them)
    g_f = build_ortho_grid(F, pitch_mm=2.5 * PITCH)
    assert np.array_equal(F, P) and np.array_equal(g_f.count, g.count)
    bad = P.copy()
    bad[7, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        build_ortho_grid(bad, pitch_mm=PITCH)


@pytest.mark.parametrize("method", ["grid", "knn"])
def test_outlier_removal(rng, method):
    P, out, _ = _plate_cloud(rng)
    if method == "grid":
        g = build_ortho_grid(P)
        _, removed = remove_outliers_grid(g)
        # Map removed cells back to points.
        ij = np.rint((P[:, :2] - g.origin_mm) / g.pitch_mm).astype(int)
        rem_pts = removed[ij[:, 1], ij[:, 0]]
    else:
        rem_pts = ~remove_outliers_knn(P, std_ratio=1.0)
    # >= 98 % of the injected outliers go; the grid method keeps >= 99.5 % of the good points (the
    # median neighbour distance keeps points beside the 2 mm step); the paper's mean-distance k-NN
    # rule with PCL's 1-sigma default also removes points beside the step (> 95 % kept).
    assert rem_pts[out].mean() >= 0.98
    keep = 0.995 if method == "grid" else 0.95
    assert (~rem_pts[~out]).mean() >= keep


def test_voxel_downsample_matches_numpy_oracle(rng):
    P, _, _ = _plate_cloud(rng, n_out=0)
    v = voxel_downsample(P, voxel_mm=0.2)
    keys = np.unique(np.floor(P / 0.2).astype(np.int64), axis=0)
    assert len(v) == len(keys)
    # Each output point is the mean of its voxel: its nearest input lies within the voxel.
    d, _ = cKDTree(P).query(v)
    assert d.max() < 0.2 * np.sqrt(3)


def test_segment_and_step_edges_ring(rng):
    P, _, _ = _plate_cloud(rng)
    g, _ = remove_outliers_grid(build_ortho_grid(P))
    seg = segment_top_surface(g)
    assert abs(seg.plane.normal[2]) > 0.9999 and abs(-seg.plane.d_mm - 100.0) < 0.002
    e = step_edges(g, seg.top_mask, radius_cells=3, support_mask=seg.support_mask)
    r = np.hypot(e.points_mm[:, 0], e.points_mm[:, 1])
    # Algorithm 1 marks the plate-top cells bordering the hole: within the 3-cell disc of the rim.
    assert len(r) > 150
    assert np.all((r > 1.5 - 0.02) & (r < 1.5 + 3 * PITCH + 0.02))
    # The end of the data (field-of-view border) is not an edge.
    assert np.all(np.abs(e.points_mm[:, 0]) < 4.5)


def test_laplacian_edges_ring(rng):
    P, _, _ = _plate_cloud(rng)
    g, _ = remove_outliers_grid(build_ortho_grid(P))
    seg = segment_top_surface(g)
    e = laplacian_edges(g, seg.top_mask, threshold_mm=0.5, support_mask=seg.support_mask)
    r = np.hypot(e.points_mm[:, 0], e.points_mm[:, 1])
    # eq. (4): the near-side cell of a 2 mm step has lap ~ +2 mm; ring one cell wide outside the rim.
    assert len(r) > 100
    assert np.all((r > 1.5 - 0.02) & (r < 1.5 + 2 * PITCH + 0.02))


def _void_plate_cloud(rng, hole_r=1.2, gap=(2.5, -2.0, 0.6)):
    """Plate top at z=100 over a void: no points beyond the boundary x > 3 nor in a round through-hole
    at the origin; a small round gap (a specular spot, radius ``gap[2]``) elsewhere on the top."""
    x, y = np.meshgrid(np.arange(-5, 5, PITCH), np.arange(-4, 4, PITCH))
    x, y = x.ravel(), y.ravel()
    keep = (x <= 3.0) & (x**2 + y**2 >= hole_r**2) & ((x - gap[0]) ** 2 + (y - gap[1]) ** 2 >= 0.1**2)
    P = np.column_stack([x, y, 100.0 + rng.normal(0, 0.005, x.size)])[keep]
    return P


def test_void_segmentation_keeps_holes_and_outside_open(rng):
    """Nothing behind the part: the outside (reaching the end of the data) and the round floorless
    hole stay open; a small gap on the top is filled."""
    P = _void_plate_cloud(rng)
    g = build_ortho_grid(P)  # spans the data only: it ends at the boundary x = 3
    seg = segment_top_surface(g)
    xy = g.origin_mm + np.stack(np.meshgrid(np.arange(g.shape[1]), np.arange(g.shape[0])), -1) * g.pitch_mm
    r = np.hypot(xy[..., 0], xy[..., 1])
    assert not seg.top_mask[r < 1.0].any()  # the hole stays open (round, 1.2 mm radius)
    gx, gy = 2.5, -2.0
    small = np.hypot(xy[..., 0] - gx, xy[..., 1] - gy) < 0.08
    assert seg.top_mask[small].all()  # the 0.1 mm specular spot is filled
    # Step edges ring the hole; the boundary is the end of the data's hull here (the measure stage
    # adds the camera's footprint to the field of view to make it an edge).
    e = step_edges(g, seg.top_mask, support_mask=seg.support_mask)
    d = np.hypot(e.points_mm[:, 0], e.points_mm[:, 1])
    assert np.all(np.abs(d - 1.2) < 4 * PITCH)


def test_outer_envelope_moves_the_line_to_the_edge(rng):
    """Border cells of a top surface whose edge band (0.3 mm) lost 70 % of its points: the fit through
    them lies inside the edge; the envelope is within two cells of it."""
    from fusedge.edges3d.features import _outer_envelope
    from fusedge.geometry.fit2d import fit_line

    x = np.arange(0, 20, PITCH)
    pts = []
    for xi in x:
        depth = 0.0
        while True:  # cells from the edge (y = 0) inward; each survives with probability 0.3 in the band
            if depth > 0.3 or rng.random() < 0.3:
                pts.append((xi, -depth))
                break
            depth += PITCH
    pts = np.array(pts)
    lf = fit_line(pts, robust=False)
    assert abs(lf.point[1]) > 2 * PITCH  # the plain fit is biased inside (toward -y)
    side = 1.0 if lf.normal[1] < 0 else -1.0  # the part lies toward -y
    p = _outer_envelope(lf, side, pts, reach_mm=0.6)
    assert abs(p[1]) < 2 * PITCH


def test_neighbour_median_against_nanmedian(rng):
    # The outlier test's per-cell median of the 3-D distances to the neighbours present: a pruned
    # sorting network on the 4 directions' distances, the cells lacking a neighbour sorted apart;
    # numpy.nanmedian over the 8 neighbour planes is the oracle (bit-identical: same float32 values)
    import warnings

    from fusedge.edges3d.preprocess import _neighbour_median_mm, neighbour_distances_mm

    P, _, _ = _plate_cloud(rng)
    g = build_ortho_grid(P, max_cells=4000, reduce="pick")
    xyz = g.xyz_mm.copy()
    xyz[rng.random(g.shape) < 0.15] = np.nan  # gaps: cells with 0 - 8 neighbours
    xyz[5:8, 5:8] = np.nan
    xyz[6, 6] = g.xyz_mm[6, 6]  # an isolated cell: no neighbour
    xyz[10, 10, 2] = np.nan  # an occupied cell whose depth is missing
    xyz[30:33, 30:34] = np.nan
    xyz[31, 31:33] = g.xyz_mm[31, 31:33]  # two cells of one neighbour each
    cnt = np.where(np.isnan(xyz[..., 0]), 0, 1)
    g = type(g)(xyz, cnt, g.origin_mm, g.pitch_mm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # (all-NaN cells)
        ref = np.nanmedian(neighbour_distances_mm(g), axis=-1)
    got = _neighbour_median_mm(g)
    assert got.dtype == np.float32 and np.array_equal(got, ref, equal_nan=True)
    assert np.isnan(got[6, 6]) and np.isnan(got[10, 10]) and np.isfinite(got[20, 20]) == np.isfinite(ref[20, 20])
    n = np.isfinite(neighbour_distances_mm(g)).sum(-1)
    assert {0, 1, 2, 3, 4, 5, 6, 7, 8} <= set(n[g.occupied].tolist())  # every count of neighbours tried


@pytest.mark.parametrize("radius", [2, 3, 4, 6])
@pytest.mark.parametrize("fraction", [0.25, 0.3])
def test_step_edges_rule_against_hypot(rng, radius, fraction):
    # Algorithm 1's |vector sum| > fraction * S_half (the sum's magnitude by np.hypot, as the paper
    # writes it) on random object masks: the same edge cells and points, in np.argwhere's order
    from scipy import ndimage

    from fusedge.edges3d.detectors import _disc_offsets, neighbour_vector_sum
    from fusedge.edges3d.preprocess import OrthoGrid

    h, w = 70, 90
    obj = ndimage.binary_opening(rng.random((h, w)) < 0.6)
    xyz = np.dstack([*np.meshgrid(np.arange(w) * PITCH, np.arange(h) * PITCH), np.full((h, w), 100.0)])
    xyz[rng.random((h, w)) < 0.05] = np.nan
    g = OrthoGrid(xyz, np.isfinite(xyz[..., 0]).astype(int), np.zeros(2), PITCH)
    e = step_edges(g, obj, radius_cells=radius, min_sum_fraction=fraction)
    s = neighbour_vector_sum(obj, radius_cells=radius)
    s_half = float(np.clip(_disc_offsets(radius)[0], 0, None).sum())
    ref = obj & g.occupied & (np.hypot(s[..., 0], s[..., 1]) > fraction * s_half)
    assert ref.any() and np.array_equal(e.mask, ref)
    assert np.array_equal(e.cells, np.argwhere(ref)) and np.array_equal(e.points_mm, xyz[ref])
