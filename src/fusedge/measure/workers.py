"""Worker processes for the 2-D stage's holes: a line's process measures part after part, and on a
machine with a free core its holes' refinements run beside the calling process.

The per-feature work is bound by the interpreter (many small NumPy calls: threads do not overlap it,
``docs/measure.md``), so the holes go to other processes. :func:`start` starts them once (a few hundred
ms: each imports the measuring path); from then on every :func:`fusedge.measure.pipeline.measure_part`
call in this process shares its holes between itself and the workers: each takes the next hole nobody
has taken (the calling process from the first, the workers from the last), so a slow hole does not hold
the others up. Each hole is refined, checked and given its budget by the same code on the same image
(copied once per call into shared memory) as in the calling process: the answers are the same bit for
bit; the calling process merges them in the seeds' order as it does its own. Boundaries stay in the
calling process (they read the whole cloud). Without :func:`start` nothing is started (the CLI's one
measurement, the tests). A worker that fails leaves its holes to the calling process.

The calling script needs the usual ``if __name__ == "__main__":`` guard of multiprocessing (the workers
are forked from a fresh server process that imports the main script's module).
"""

from __future__ import annotations

import atexit
import contextlib
import threading
import time

import numpy as np

# (multiprocessing and concurrent.futures are imported by start(): not on a cold start's path)

_CLAIMS = 4096  # holes one call can share (more: the rest in the calling process); one byte each
_pool = None    # the running _Pool, or None
_guard = threading.Lock()  # one call at a time shares the pool (another measures alone meanwhile)
_claim_lock = None  # in a worker: the lock the claims are taken under
_suspended = 0  # > 0: calls measure alone (suspended(): a benchmark's runs without the workers)


class _Pool:
    def __init__(self, n: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # (a fork of this process would copy OpenCV's thread pool's state; spawn where there is no forkserver)
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        self.lock = ctx.Lock()
        self.n = n
        self.ex = ProcessPoolExecutor(n, mp_context=ctx, initializer=_init, initargs=(self.lock,))
        self.shm = None
        self.ready = [self.ex.submit(_warm) for _ in range(n)]

    def buffer(self, nbytes: int):
        """The shared block (claims, then the image), at least ``_CLAIMS + nbytes`` bytes."""
        from multiprocessing import shared_memory

        if self.shm is None or self.shm.size < _CLAIMS + nbytes:
            self.close_shm()
            self.shm = shared_memory.SharedMemory(create=True, size=_CLAIMS + nbytes)
        return self.shm

    def close_shm(self):
        if self.shm is not None:
            self.shm.close()
            self.shm.unlink()
            self.shm = None

    def close(self):
        self.ex.shutdown(wait=True, cancel_futures=True)
        self.close_shm()


def _init(lock):
    global _claim_lock
    _claim_lock = lock
    # A worker ends with the calling process, however it ends (killed too: no atexit then, and the pool's
    # queues would keep an idle worker waiting for ever).
    import multiprocessing as mp

    parent = mp.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True).start()
    import cv2

    cv2.setNumThreads(1)  # (the calling process runs beside it: one core each)
    import fusedge.measure.pipeline  # noqa: F401  (the measuring path, imported once)


def _exit_with(sentinel) -> None:
    import os
    from multiprocessing.connection import wait

    wait([sentinel])
    os._exit(0)


def _warm() -> bool:
    return True


def start(n: int = 1, *, wait: bool = True, timeout_s: float = 30.0) -> None:
    """Start ``n`` worker processes for the holes of later ``measure_part`` calls in this process (``n`` 0:
    stop them). With ``wait``, return once they have imported the measuring path (else the calls made
    before then measure alone)."""
    global _pool
    stop()
    if n <= 0:
        return
    _pool = _Pool(int(n))
    if wait:
        for f in _pool.ready:
            f.result(timeout=timeout_s)


def stop() -> None:
    """Stop the worker processes (if any) and free the shared block."""
    global _pool
    with _guard:
        if _pool is not None:
            _pool.close()
            _pool = None


atexit.register(stop)


@contextlib.contextmanager
def suspended():
    """Within it, calls in this process measure alone (the workers stay started): the same process's runs
    with and without them, alternating, for a benchmark."""
    global _suspended
    _suspended += 1
    try:
        yield
    finally:
        _suspended -= 1


def running() -> int:
    """How many workers are started and ready (0: the holes are measured in the calling process)."""
    p = _pool
    return p.n if p is not None and not _suspended and all(f.done() and not f.exception() for f in p.ready) else 0


def share_holes(n_holes: int, image: np.ndarray, task_args: tuple, local, first=None):
    """Refine ``n_holes`` holes, the workers beside this process: ``local(i)`` refines hole ``i`` here,
    ``fusedge.measure.pipeline._hole_task(i, image, *task_args)`` in a worker; each side claims the next
    hole nobody has (this process from the first, the workers from the last). ``first`` (optional): work
    of this process that does not depend on the holes (the boundaries), done here once the workers have
    started. Returns ``(results, first_done)``: the results by hole, each ``(result, ms)`` (``local``'s and
    ``_hole_task``'s return value and the time it took), and whether ``first`` ran. Without running
    workers (or while another call uses them, or with one hole and nothing ``first``), every hole here and
    ``first`` not run (the caller's order)."""
    p, claims = _pool, None
    if (n_holes < (1 if first is not None else 2) or n_holes > _CLAIMS or not running()
            or not _guard.acquire(blocking=False)):
        return [_timed(local, i) for i in range(n_holes)], False
    try:
        shm = p.buffer(image.nbytes)
        claims = np.ndarray((_CLAIMS,), np.uint8, buffer=shm.buf)
        claims[:n_holes] = 0
        img = np.ndarray(image.shape, image.dtype, buffer=shm.buf, offset=_CLAIMS)
        img[...] = image
        del img
        futs = [p.ex.submit(_worker_holes, shm.name, n_holes, image.shape, image.dtype.str, task_args)
                for _ in range(p.n)]
        out = [None] * n_holes
        try:
            if first is not None:
                first()
            for i in range(n_holes):
                with p.lock:
                    if claims[i]:
                        break
                    claims[i] = 1
                out[i] = _timed(local, i)
        finally:
            # (every worker done with this call's block before it is used again, also after an error here)
            for f in futs:
                try:
                    for i, res in f.result():
                        out[i] = res
                except Exception:  # noqa: BLE001  (a worker that failed: its holes are measured here below)
                    pass
        claims = None  # (no view of the block outlives the call: it may be replaced by a larger one)
        return [r if r is not None else _timed(local, i) for i, r in enumerate(out)], first is not None
    finally:
        claims = None
        _guard.release()


def _timed(fn, i):
    t0 = time.perf_counter()
    r = fn(i)
    return r, 1e3 * (time.perf_counter() - t0)


def _worker_holes(shm_name: str, n_holes: int, shape, dtype: str, task_args: tuple) -> list:
    """In a worker: claim holes from the last down, refine each (``pipeline._hole_task``)."""
    from multiprocessing import shared_memory

    from fusedge.measure.pipeline import _hole_task

    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        claims = np.ndarray((_CLAIMS,), np.uint8, buffer=shm.buf)
        image = np.ndarray(shape, np.dtype(dtype), buffer=shm.buf, offset=_CLAIMS)
        done = []
        for i in range(n_holes - 1, -1, -1):
            with _claim_lock:
                if claims[i]:
                    continue
                claims[i] = 2
            t0 = time.perf_counter()
            res = _hole_task(i, image, *task_args)
            done.append((i, (res, 1e3 * (time.perf_counter() - t0))))
        del claims, image  # (no view of the block may outlive it)
        return done
    finally:
        shm.close()
