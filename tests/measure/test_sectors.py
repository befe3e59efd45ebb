"""refine._sectors (a polynomial atan2 with the exact expression near sector boundaries) against NumPy's
arctan2 expression it replaces: the same integers on every element."""
import numpy as np
import pytest

from fusedge.measure.refine import _SECTOR_DIRECT, _sectors


def _expression(y, x, n_sec):
    return np.floor((np.arctan2(y, x) + np.pi) / (2 * np.pi) * n_sec).astype(np.intp) % n_sec


@pytest.mark.parametrize("n_sec", [8, 12, 36, 72, 180])
def test_sectors_equal_the_arctan2_expression_float32(n_sec):
    rng = np.random.default_rng(n_sec)
    n = 200_000
    # random directions at radii of a ROI (0.01-300 px) ...
    r = np.exp(rng.uniform(np.log(0.01), np.log(300.0), n))
    a = rng.uniform(-np.pi, np.pi, n)
    # ... half of them within a few ulps of a sector boundary, where rounding decides
    k = rng.integers(0, n_sec, n // 2)
    a[: n // 2] = -np.pi + 2 * np.pi * k / n_sec + rng.normal(0.0, 1e-6, n // 2)
    y = (r * np.sin(a)).astype(np.float32)
    x = (r * np.cos(a)).astype(np.float32)
    # the axes, the diagonals, zeros and a NaN
    y = np.concatenate([y, np.float32([0, 0, 1, -1, 0, 1, -1, 1, -1, 0, np.nan, -0.0])])
    x = np.concatenate([x, np.float32([1, -1, 0, 0, 0, 1, 1, -1, -1, -0.0, 1, -1])])
    with np.errstate(invalid="ignore"):
        want = _expression(y, x, n_sec)
        got = _sectors(y, x, n_sec)
    finite = np.isfinite(y) & np.isfinite(x)
    assert got.dtype == want.dtype
    np.testing.assert_array_equal(got[finite], want[finite])
    assert np.all((got[finite] >= 0) & (got[finite] < n_sec))


def test_sectors_small_and_float64_inputs_take_the_expression():
    rng = np.random.default_rng(7)
    y64, x64 = rng.normal(size=(2, 5000))
    np.testing.assert_array_equal(_sectors(y64, x64, 36), _expression(y64, x64, 36))
    y32, x32 = rng.normal(size=(2, _SECTOR_DIRECT - 1)).astype(np.float32)
    np.testing.assert_array_equal(_sectors(y32, x32, 36), _expression(y32, x32, 36))
