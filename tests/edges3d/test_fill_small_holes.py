"""edges3d.preprocess.fill_small_holes against scikit-image's remove_small_holes (test-only oracle)."""

import numpy as np
import pytest
from skimage.morphology import remove_small_holes

from fusedge.edges3d.preprocess import fill_small_holes


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("max_size", [1, 4, 30, 500])
def test_equals_skimage(seed, max_size):
    rng = np.random.default_rng(seed)
    mask = rng.random((80, 90)) < rng.uniform(0.3, 0.8)
    got = fill_small_holes(mask, max_size=max_size)
    assert np.array_equal(got, remove_small_holes(mask, max_size=max_size))
    assert not np.shares_memory(got, mask)


def test_no_holes_and_all_holes():
    full = np.ones((5, 5), bool)
    assert np.array_equal(fill_small_holes(full, max_size=3), full)
    empty = np.zeros((5, 5), bool)      # one 25-cell hole
    assert not fill_small_holes(empty, max_size=24).any()
    assert fill_small_holes(empty, max_size=25).all()
