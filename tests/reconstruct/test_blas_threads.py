"""One BLAS thread inside the reconstructions (fusedge._blas.one_blas_thread, on decode_fringes,
reconstruct_fringe, reconstruct_fringe_relative and the laser reconstructions), the caller's setting back
afterwards: also after an error, and when two threads are inside at once (threadpoolctl's own limiter
left the process at one thread then: the second in restored the first's 1)."""

import subprocess
import sys

import pytest

from fusedge._blas import one_blas_thread

# In a fresh interpreter: OpenBLAS (0.3.31, pthreads) ignores a thread's setting once the main thread
# has set one, so the overlap is played before anything sets from the main thread.
_OVERLAP = """
import threading
import numpy  # (its BLAS loaded)
from threadpoolctl import threadpool_info
from {module} import {name} as limit

def blas():
    return sorted({{i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}})

before = blas()
a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

@limit
def a():
    a_in.set()
    b_in.wait(60)

@limit
def b():
    b_in.set()
    a_out.wait(60)

ta = threading.Thread(target=a)
ta.start()
a_in.wait(60)
tb = threading.Thread(target=b)
tb.start()
ta.join(60)
a_out.set()
tb.join(60)
print(before, blas())
"""


def _overlap(module, name):
    out = subprocess.run([sys.executable, "-c", _OVERLAP.format(module=module, name=name)], capture_output=True,
                         text=True, timeout=120, check=True).stdout.split("]")
    return out[0] + "]", out[1].strip() + "]"


def test_two_threads_inside_at_once_give_the_process_its_setting_back():
    before, after = _overlap("fusedge._blas", "one_blas_thread")
    if before in ("[]", "[1]"):
        pytest.skip(f"BLAS threads {before}: nothing to limit")
    assert after == before


def test_an_error_inside_and_nested_calls_give_it_back():
    from threadpoolctl import threadpool_info

    import numpy  # noqa: F401  (its BLAS loaded)

    def blas():
        return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

    before = blas()

    @one_blas_thread
    def inner():
        raise ValueError("inside")

    @one_blas_thread
    def outer():
        with pytest.raises(ValueError):
            inner()
        assert blas() in ([], [1])  # (the outer call is still inside)
        raise KeyError("outer")

    with pytest.raises(KeyError):
        outer()
    assert blas() == before


def test_the_reconstructions_take_it():
    from fusedge.reconstruct.fringe import pipeline as fringe
    from fusedge.reconstruct.laser import pipeline as laser

    for fn in (fringe.decode_fringes, fringe.reconstruct_fringe, fringe.reconstruct_fringe_relative,
               laser.reconstruct_laser, laser.reconstruct_from_points):
        assert fn.__code__ is one_blas_thread(lambda: None).__code__, fn.__name__
