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
