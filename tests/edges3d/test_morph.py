"""edges3d._morph (OpenCV) against scipy.ndimage (test-only oracle) on random masks."""

import numpy as np
import pytest
from scipy import ndimage

from fusedge.edges3d import _morph


def _masks(seed):
    rng = np.random.default_rng(seed)
    for shape, p in (((57, 83), 0.5), ((120, 90), 0.3), ((64, 64), 0.7), ((1, 40), 0.5), ((33, 1), 0.5)):
        m = rng.random(shape) < p
        yield ndimage.binary_opening(m) if seed % 2 else m
    yield np.zeros((20, 30), bool)
    yield np.ones((20, 30), bool)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("connectivity", [4, 8])
def test_label_matches_ndimage(seed, connectivity):
    for m in _masks(seed):
        st = np.ones((3, 3)) if connectivity == 8 else ndimage.generate_binary_structure(2, 1)
        ref, n = ndimage.label(m, structure=st)
        got = _morph.label(m, connectivity=connectivity)
        assert got.n == n
        assert np.array_equal(got.lab, ref)  # same numbering (raster order of the first cell)
        assert np.array_equal(got.area, np.bincount(ref.ravel(), minlength=n + 1))
        assert got.slices == ndimage.find_objects(ref)
        # OpenCV's own numbering: the same components (by first cell), boxes, areas and largest one
        un = _morph.label(m, connectivity=connectivity, ordered=False)
        assert un.n == n
        if n:
            # each label's first cell (raster order), one label at a time from its box as for all at once
            fresh = _morph.label(m, connectivity=connectivity, ordered=False)  # (its first not yet computed)
            want = [int(np.flatnonzero(fresh.lab.ravel() == k)[0]) for k in range(1, n + 1)]
            assert [fresh.first_cell(k) for k in range(1, n + 1)] == want == fresh.first[1:].tolist()
            assert [fresh.first_cell(k, fresh.box(k)) for k in range(1, n + 1)] == want
            old = ref.ravel()[un.first[1:]]  # the ordered label of each component's first cell
            assert np.array_equal(np.r_[0, old][un.lab], ref)
            assert np.array_equal(un.area[1:], got.area[old]) and un.area[0] == got.area[0]
            assert [un.box(k) for k in range(1, n + 1)] == [got.slices[o - 1] for o in old]
            sizes = got.area.copy()
            sizes[0] = 0
            assert old[un.largest() - 1] == np.argmax(sizes) == got.largest()
        else:
            assert un.largest() == 0 and un.slices == []


def test_largest_ties_to_first_in_raster_order():
    m = np.zeros((9, 12), bool)
    m[6:8, 1:3] = m[1:3, 8:10] = m[4, 4:6] = True  # two of 4 cells (the upper right first), one of 2
    for ordered in (True, False):
        lab = _morph.label(m, ordered=ordered)
        assert lab.n == 3 and lab.lab[1, 8] == lab.largest() != lab.lab[6, 1]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("iterations", [1, 2, 4])
def test_erode_dilate_match_ndimage(seed, iterations):
    for m in _masks(seed):
        assert np.array_equal(_morph.erode(m, iterations),
                              ndimage.binary_erosion(m, iterations=iterations, border_value=0))
        assert np.array_equal(_morph.dilate(m, iterations), ndimage.binary_dilation(m, iterations=iterations))
        assert np.array_equal(_morph.dilate(m, iterations, square=True),
                              ndimage.binary_dilation(m, structure=np.ones((3, 3)), iterations=iterations))
