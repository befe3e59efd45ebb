"""Block geometry and the `sim block` renderer."""

import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.sim.block import make_block


def _polygon_area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_nominal_block_heights_and_paint():
    b = make_block()
    assert (b.length_mm, b.width_mm, b.height_mm) == (122.0, 125.0, 35.0)
    kinds = [f.kind for f in b.features]
    assert kinds == ["triangle", "rectangle", "circle", "notch"]
    tri = b.features[0].polygon_mm
    c = tri.mean(axis=0)
    # exact values: the heights are piecewise constant by construction
    h = b.height_at(np.array([c, [5.0, 5.0], [-1.0, 5.0], [84.0, 5.0], [60.0, 120.0]]))
    assert np.allclose(h, [35 - 6, 35, 0, 0, 35])
    assert b.painted_at(np.array([c, [5.0, 5.0], [84.0, 5.0]])).tolist() == [True, False, False]


def test_outline_area_matches_grid_count():
    # The area of the outline polygon vs the fraction of a fine grid with height > 0: a 0.1 mm grid
    # resolves the ~500 mm of boundary to about 0.5 * 0.1 * 500 = 25 mm^2, so 40 mm^2 tolerance.
    b = make_block(seed=3)
    xs = np.arange(-2, 130, 0.1) + 0.05
    g = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    area_grid = np.count_nonzero(b.height_at(g) > 0) * 0.01
    assert abs(area_grid - _polygon_area(b.outline_mm())) < 40.0


def test_seed_is_deterministic_and_jitters():
    a, b, c = make_block(seed=7), make_block(seed=7), make_block(seed=8)
    assert np.array_equal(a.corners_mm(), b.corners_mm())
    assert not np.allclose(a.corners_mm(), c.corners_mm())
    d = np.abs(a.corners_mm() - make_block().corners_mm()).max()
    assert 0 < d < 8  # jitter is bounded (+-2 mm size, +-3 mm positions, scaled)


def test_bad_parameters():
    with pytest.raises(InputError):
        make_block(colour=3)
    with pytest.raises(InputError):
        make_block(pocket_depth_mm=50)


def test_render_truth_is_consistent():
    from fusedge.sim.block import render_block_scene

    s = render_block_scene(seed=5)
    g = s.geometry
    A, P = s.affine_range_to_intensity, s.range_px_to_mm
    lin = np.linalg.svd(A[:2, :2], compute_uv=False)
    assert 1.3 * 0.95 <= lin.min() and lin.max() <= 1.8 * 1.05  # scale 1.3-1.8, shear <= 0.05
    Pinv = np.linalg.inv(P)
    for f in g.features[:3]:
        c_mm = f.polygon_mm.mean(axis=0)
        c_r = Pinv[:2, :2] @ c_mm + Pinv[:2, 2]
        col, row = np.rint(c_r).astype(int)
        # range noise is 0.05 mm, so 0.3 mm is 6 sigma
        assert abs(s.range_mm[row, col] - (500.0 - (g.height_mm - f.depth_mm))) < 0.3
        c_i = A[:2, :2] @ c_r + A[:2, 2]
        col, row = np.rint(c_i).astype(int)
        assert s.intensity[row, col] < 40  # black paint (albedo 0.07 -> ~16 counts)
    # truth corners: range px and intensity px related by the affine exactly
    assert np.allclose(s.corners_range_px @ A[:2, :2].T + A[:2, 2], s.corners_intensity_px)
    assert len(s.corners_mm) == 8 + 3 + 4
    assert np.array_equal(render_block_scene(seed=5).intensity, s.intensity)  # deterministic


def test_notch_shadow_is_dark(tmp_path):
    from fusedge.sim.block import render_block_scene

    s = render_block_scene(seed=11)
    g = s.geometry
    notch = g.features[3].polygon_mm
    # middle of the notch floor, just inside the back wall: shadowed for any light azimuth used
    p_mm = np.array([notch[:, 0].mean(), notch[:, 1].max() - 3.0])
    Pinv = np.linalg.inv(s.range_px_to_mm)
    p_i = s.affine_range_to_intensity[:2, :2] @ (Pinv[:2, :2] @ p_mm + Pinv[:2, 2]) + s.affine_range_to_intensity[:2, 2]
    col, row = np.rint(p_i).astype(int)
    assert s.intensity[row, col] < 0.30 * 235 * 0.35 + 12  # shadowed platform ~25 counts


def test_cli_sim_block(cli, tmp_path):
    import json

    code, out, err = cli("sim", "block", "--seed", "3", "--out", tmp_path, "--json")
    assert code == 0, err
    r = json.loads(out)
    t = json.loads((tmp_path / "truth.json").read_text())
    assert t["schema_version"] == 1 and len(t["corners"]) == r["n_corners"] == 15
    assert (tmp_path / "range.tiff").stat().st_size > 0 and (tmp_path / "intensity.png").is_file()
    code, out, err = cli("sim", "block", "--seed", "3", "--out", tmp_path, "--range-px-mm", "0")
    assert code == 2 and "error" in err


def test_simulator_shares_no_code_with_what_it_tests():
    import ast
    from pathlib import Path

    src = Path(__file__).resolve().parents[2] / "src" / "fusedge" / "sim" / "block.py"
    mods = set()
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module)
        elif isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
    # Within the sim stage modules may share (the file helpers of sim._ply); nothing outside it
    # but errors and types.
    outside = {m for m in mods if m.startswith("fusedge") and not m.startswith("fusedge.sim.")}
    assert outside <= {"fusedge.errors", "fusedge.types"}


def test_cli_out_is_a_file(cli, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    code, out, err = cli("sim", "block", "--out", f)
    assert code == 2 and "folder" in err


# --- the variety of real captures (issue 11) ---------------------------------------------------------
def test_height_format_is_zero_on_the_platform():
    from fusedge.sim.block import render_block_scene

    s = render_block_scene(seed=5, range_format="height")
    d = render_block_scene(seed=5)
    assert s.range_format == "height" and d.range_format == "depth"
    P = np.linalg.inv(s.range_px_to_mm)
    g = s.geometry
    top = np.array([5.0, g.width_mm - 5.0])                 # a top-face point away from the features
    c, r = np.rint(P[:2, :2] @ top + P[:2, 2]).astype(int)
    assert abs(s.range_mm[r, c] - g.height_mm) < 0.3          # 6 sigma of the 0.05 mm noise
    assert s.range_mm[2, 2] == 0.0 and s.range_mm[-3, -3] == 0.0   # the platform, exactly
    # the same scene in the two conventions (one noise draw, added to each): on the block
    # height + depth = stand-off + 2 x noise (sigma 0.1 mm)
    on = s.range_mm > 1.0
    dev = (s.range_mm + d.range_mm)[on] - 500.0
    assert abs(dev.mean()) < 0.01 and 0.08 < dev.std() < 0.12
    assert np.array_equal(s.intensity, d.intensity)


def test_variety_draws_in_the_issue_ranges():
    from fusedge.sim.block import POCKET_STYLES, block_variety, render_block_scene

    seen = set()
    for seed in range(40):
        g, kw = block_variety(seed)
        assert 0.5 <= kw["range_px_mm"] <= 1.0 and kw["scale_range"] == (1.2, 2.0)
        assert kw["max_rotation_deg"] == 15.0 and kw["max_shear"] == 0.05
        assert 0 <= kw["light_azimuth_deg"] < 360 and 45 <= kw["light_elevation_deg"] <= 70
        assert 0.01 <= kw["grain_amp"] <= 0.06
        seen |= {(f.kind, f.depth_mm > 0, f.painted) for f in g.features if f.kind != "notch"}
    assert {(k, True, True) for k in ("triangle", "rectangle", "circle")} <= seen
    assert any(not cut for _, cut, _ in seen) and any(not painted for _, _, painted in seen)
    g, kw = block_variety(3)
    s = render_block_scene(g, seed=3, **kw)
    lin = np.linalg.svd(s.affine_range_to_intensity[:2, :2], compute_uv=False)
    assert 1.2 * 0.95 <= lin.min() and lin.max() <= 2.0 * 1.05
    assert set(s.look["pockets"].values()) <= set(POCKET_STYLES)
    assert s.look["light_azimuth_deg"] == kw["light_azimuth_deg"]


def test_pocket_styles_cut_and_painted():
    from fusedge.sim.block import render_block_scene, with_pocket_styles

    g = with_pocket_styles(make_block(), {"triangle": "painted", "rectangle": "cut", "circle": "cut+painted"})
    tri, rect, circ = g.features[:3]
    h = g.height_at(np.array([tri.polygon_mm.mean(axis=0), rect.polygon_mm.mean(axis=0), circ.center_mm]))
    assert np.allclose(h, [35.0, 29.0, 29.0])                   # painted only: no pocket
    assert g.painted_at(np.array([tri.polygon_mm.mean(axis=0), rect.polygon_mm.mean(axis=0)])).tolist() == [True, False]
    # light straight down the shadow direction -y, 45 deg: the rectangle's floor is shadowed within
    # its depth (6 mm) of the wall the light comes over (+y side) and lit beyond
    s = render_block_scene(g, seed=2, light_azimuth_deg=0.0, light_elevation_deg=45.0, range_format="height")
    A, P = s.affine_range_to_intensity, np.linalg.inv(s.range_px_to_mm)
    c = rect.polygon_mm.mean(axis=0)
    y1 = rect.polygon_mm[:, 1].max()

    def grey(p_mm):
        r = P[:2, :2] @ p_mm + P[:2, 2]
        i = A[:2, :2] @ r + A[:2, 2]
        col, row = np.rint(i).astype(int)
        return float(s.intensity[row, col])

    shadowed, lit = grey(np.array([c[0], y1 - 3.0])), grey(np.array([c[0], y1 - 9.0]))
    assert lit > 120 and shadowed < 0.5 * lit                    # bare wood 0.66 x 235, shadow x 0.35
    assert s.range_mm[tuple(np.rint(P[:2, :2] @ c + P[:2, 2]).astype(int)[::-1])] == pytest.approx(29.0, abs=0.3)


def test_write_png_range_with_scale(tmp_path):
    import cv2
    import json

    from fusedge.sim.block import render_block_scene, write_block_scene

    s = render_block_scene(seed=4, range_format="height")
    files = write_block_scene(s, tmp_path, range_file="png", scale_mm_per_count=0.01)
    counts = cv2.imread(files["range"], cv2.IMREAD_UNCHANGED)
    assert counts.dtype == np.uint16 and counts.shape == s.range_mm.shape
    assert np.abs(counts * 0.01 - s.range_mm).max() <= 0.005 + 1e-6     # half a count
    t = json.loads((tmp_path / "truth.json").read_text())
    assert t["range_format"] == "height" and t["range_file"]["scale_mm_per_count"] == 0.01
    with pytest.raises(InputError):
        write_block_scene(render_block_scene(seed=4), tmp_path / "x", range_file="png", scale_mm_per_count=0.001)
