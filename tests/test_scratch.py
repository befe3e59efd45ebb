"""fusedge._scratch.work_buffer: reused per name, dtype and thread, grown when too small."""

import threading

import numpy as np

from fusedge._scratch import work_buffer


def test_work_buffer_is_reused_grown_and_per_thread():
    a = work_buffer("test.a", 1000, np.float32)
    assert a.shape == (1000,) and a.dtype == np.float32 and a.flags["C_CONTIGUOUS"]
    b = work_buffer("test.a", 500, np.float32)
    assert np.shares_memory(a, b)  # the same memory, handed out again
    assert not np.shares_memory(a, work_buffer("test.a", 500, np.int16))  # another dtype: its own
    assert not np.shares_memory(a, work_buffer("test.b", 500, np.float32))  # another name: its own
    big = work_buffer("test.a", 10_000_000, np.float32)
    assert big.shape == (10_000_000,) and not np.shares_memory(a, big)  # grown
    other = []
    t = threading.Thread(target=lambda: other.append(work_buffer("test.a", 500, np.float32)))
    t.start()
    t.join()
    assert not np.shares_memory(other[0], work_buffer("test.a", 500, np.float32))  # another thread: its own
