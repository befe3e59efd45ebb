"""One-partition median and quantile against NumPy's np.median / np.quantile (the oracle): the same
value and scalar type, ties and both dtypes included."""

import numpy as np
import pytest

from fusedge.geometry.stats import (count_rows, median, median_and_quantile, median_in_place, median_rows,
                                   nanmedian_columns, quantile, robust_scale)


def _samples(n, dtype):
    rng = np.random.default_rng(n)
    for k in range(12):
        v = (rng.random(n) * rng.integers(1, 1000) - 200).astype(dtype)
        yield np.round(v) if k % 3 == 0 else v  # ties


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 3, 6, 31, 1000, 20001])
def test_same_as_numpy(dtype, n):
    for v in _samples(n, dtype):
        want, got = np.median(v), median(v)
        assert got == want and type(got) is type(want), (want, got)
        for q in (0.0, 0.02, 0.25, 1 / 3, 0.5, 0.9, 0.98, 0.995, 1.0):
            want, got = np.quantile(v, q), quantile(v, q)
            assert got == want and type(got) is type(want), (q, want, got)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 3, 6, 31, 1000, 20001])
def test_in_place_median_and_the_median_quantile_pair_same_as_numpy(dtype, n):
    for v in _samples(n, dtype):
        want = np.median(v)
        w = v.copy()
        got = median_in_place(w)
        assert got == want and type(got) is type(want), (want, got)
        assert np.array_equal(np.sort(w), np.sort(v))  # reordered, the same values
        for q in (0.0, 0.25, 0.5, 0.9, 0.995, 1.0):  # (below the median: the two calls)
            m, x = median_and_quantile(v, q)
            want_q = np.quantile(v, q)
            assert m == want and type(m) is type(want), (q, want, m)
            assert x == want_q and type(x) is type(want_q), (q, want_q, x)
    with pytest.raises(ValueError):
        median_in_place(np.zeros(0))
    with pytest.raises(ValueError):
        median_and_quantile(np.zeros(0), 0.9)


def test_input_unchanged_and_empty_refused():
    v = np.array([3.0, 1.0, 2.0, 0.5])
    assert median(v) == 1.5 and quantile(v, 0.5) == 1.5 and v.tolist() == [3.0, 1.0, 2.0, 0.5]
    with pytest.raises(ValueError):
        median(np.zeros(0))
    with pytest.raises(ValueError):
        quantile(np.zeros(0), 0.5)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("rows", [1, 2, 5, 6, 101])
def test_row_median_and_column_nanmedian_same_as_numpy(dtype, rows):
    rng = np.random.default_rng(rows)
    a = (rng.random((rows, 40)) * 300 - 100).astype(dtype)
    a[:, ::4] = np.round(a[:, ::4])  # ties
    want, got = np.median(a, axis=0), median_rows(a)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    assert np.array_equal(median_rows(list(a)), want)  # a list of rows, as np.median takes
    b = a.T.copy()
    b[rng.random(b.shape) < 0.3] = np.nan
    b[:, -1] = np.nan  # a column of NaN only
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanmedian(b, axis=0)
    got = nanmedian_columns(b)
    assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)


@pytest.mark.parametrize("shape", [(1, 1), (3, 5000), (100, 257), (13, 1)])
def test_count_rows_same_as_count_nonzero(shape):
    rng = np.random.default_rng(shape[1])
    for p in (0.0, 0.03, 0.5, 1.0):
        flags = rng.random(shape) < p
        assert count_rows(flags).tolist() == np.count_nonzero(flags, axis=1).tolist()
        assert count_rows(flags[:, ::2]).tolist() == np.count_nonzero(flags[:, ::2], axis=1).tolist()  # a view


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape", [(1,), (2,), (7,), (1000,), (20001,), (31, 8), (8, 31)])
def test_robust_scale_same_as_the_written_out_mad(dtype, shape):
    n = int(np.prod(shape))
    for v in _samples(n, dtype):
        v = v.reshape(shape)
        r = v - np.median(v)
        want = 1.4826 * float(np.median(np.abs(r)))
        got = robust_scale(r)
        assert got == want and type(got) is float, (want, got)
        if dtype is np.float64:  # (the other order the code wrote: the same double product)
            assert got == float(1.4826 * np.median(np.abs(r)))
        assert np.array_equal(r, v - np.median(v))  # the input unchanged


def test_robust_scale_of_a_normal_sample_is_its_sigma():
    x = np.random.default_rng(0).normal(0.0, 0.3, 200001)
    assert robust_scale(x) == pytest.approx(0.3, rel=0.01)  # (sd of the MAD estimate ~0.16 %)
