"""Work buffers reused from call to call, one set per thread.

A measurement's large temporaries (a boundary ROI's gradient, flag and Canny buffers, a cloud chunk's
projection, a profile's crop) are a few MB each call. Fresh memory that size comes from the operating
system as zeroed pages touched for the first time, which on a loaded 2-core machine costs more than the
arithmetic done in them (measured: the boundary's tiled Canny 0.62-0.69x with reused buffers, the same
values). A buffer here is only ever a work area inside one function call: never part of a returned
array, and its contents are undefined when handed out.
"""

from __future__ import annotations

import threading

import numpy as np

_LOCAL = threading.local()


def work_buffer(name: str, n: int, dtype) -> np.ndarray:
    """A 1-D work area of ``n`` elements of ``dtype`` named ``name`` (one per name and thread; reused, grown
    when too small; contents undefined). Reshape it as needed: it is contiguous."""
    dtype = np.dtype(dtype)
    key = (name, dtype.str)
    bufs = _LOCAL.__dict__.setdefault("bufs", {})
    buf = bufs.get(key)
    if buf is None or buf.size < n:
        buf = bufs[key] = np.empty(max(int(n), 1 << 12), dtype)
    return buf[:n]
