"""Worker processes for the 2-D stage's holes: a line's process measures part after part, and on a
machine with a free core its holes' refinements run beside the calling process.

The per-feature work is bound by the interpreter (many small NumPy calls: threads do not overlap it,
``docs/measure.md``), so the holes go to other processes. :func:`start` starts them once (about half a
second: each imports the measuring path); from then on every :func:`fusedge.measure.pipeline.measure_part`
call in this process shares its holes between itself and the workers: each takes the next hole nobody
has taken (the calling process from the first, the workers from the last), so a slow hole does not hold
the others up. Each hole is refined, checked and given its budget by the same code on the same image as
in the calling process: the answers are the same bit for bit; the calling process merges them in the
seeds' order as it does its own. The image is copied once per call into a block of shared memory (no
image is pickled); the call's task (camera, plane, seeds, settings: a few kB) goes down a pipe of the
calling thread itself and each worker's holes come back the same way (no helper thread between: a
thread of the calling process would wait for the interpreter while the call holds it). Boundaries stay
in the calling process (they read the whole cloud).

Without :func:`start` nothing is started (the CLI's one measurement, the tests). A worker that fails, dies
or does not answer within ``_TIMEOUT_S`` (plus ten times the call's own time so far) is stopped with the
others and its holes are measured in the calling process: the call answers, later calls measure alone.
The workers end with the calling process, however it ends (daemon processes, and each watches its
parent). Memory: each worker is a process with the measuring path imported (about 150 MB resident), and
the shared block holds one image.

The calling script needs the usual ``if __name__ == "__main__":`` guard of multiprocessing (the workers
are started from a fresh server process that imports the main script's module).
"""

from __future__ import annotations

import atexit
import contextlib
import threading
import time

import numpy as np

# (multiprocessing is imported by start(): not on a cold start's path)

_CLAIMS = 4096  # holes one call can share (more: the rest in the calling process); one byte each
_TIMEOUT_S = 10.0  # a worker silent this long after the calling process's share (plus 10x the call's time): stopped
_LOCK_TIMEOUT_S = 2.0  # the claims' lock held this long (by a worker that ended holding it): the pool is stopped
_pool = None    # the running _Pool, or None
_guard = threading.Lock()  # one call at a time shares the pool (another measures alone meanwhile)
_suspended = 0  # > 0: calls measure alone (suspended(): a benchmark's runs without the workers)


class _Pool:
    def __init__(self, n: int):
        import multiprocessing as mp

        # (a fork of this process would copy OpenCV's thread pool's state; spawn where there is no forkserver)
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        self.lock = ctx.Lock()
        self.n = n
        self.conns, self.procs = [], []
        for _ in range(n):
            here, there = ctx.Pipe()
            p = ctx.Process(target=_serve, args=(there, self.lock), daemon=True, name="fusedge-measure-worker")
            p.start()
            there.close()
            self.conns.append(here)
            self.procs.append(p)
        self.ready = [False] * n
        self.shm = None

    def wait_ready(self, timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        for k, c in enumerate(self.conns):
            if not self.ready[k]:
                if not c.poll(max(t_end - time.monotonic(), 0.0)):
                    return False
                self.ready[k] = c.recv() == "ready"
        return all(self.ready)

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
        for c in self.conns:
            with contextlib.suppress(OSError):
                c.send(None)  # (the worker's loop ends)
        for p in self.procs:
            p.join(timeout=2.0)
            if p.is_alive():
                p.terminate()
                p.join(timeout=2.0)
        for c in self.conns:
            c.close()
        self.close_shm()


def start(n: int = 1, *, wait: bool = True, timeout_s: float = 30.0) -> None:
    """Start ``n`` worker processes for the holes of later ``measure_part`` calls in this process (``n`` 0:
    stop them). With ``wait``, return once they have imported the measuring path (else the calls made
    before then measure alone); a worker not ready within ``timeout_s``: RuntimeError, none started."""
    global _pool
    stop()
    if n <= 0:
        return
    import multiprocessing as mp

    if mp.current_process().daemon:  # (a Dask worker's, a multiprocessing pool's process)
        raise RuntimeError(f"fusedge.measure.workers.start({n}): this process is a daemon ({mp.current_process().name}), "
                           "which may not start processes; measure alone here (do not call start)")
    _pool = _Pool(int(n))
    if wait and not _pool.wait_ready(timeout_s):
        stop()
        raise RuntimeError(f"fusedge.measure.workers.start: the workers were not ready within {timeout_s:g} s")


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
    if p is None or _suspended:
        return 0
    return p.n if p.wait_ready(0.0) else 0


def share_holes(n_holes: int, image: np.ndarray, task_args: tuple, local, first=None):
    """Refine ``n_holes`` holes, the workers beside this process: ``local(i)`` refines hole ``i`` here,
    ``fusedge.measure.pipeline._hole_task(i, image, *task_args)`` in a worker; each side claims the next
    hole nobody has (this process from the first, the workers from the last). ``first`` (optional): work
    of this process that does not depend on the holes (the boundaries), done here once the workers have
    their task. Returns ``(results, first_done)``: the results by hole, each ``(result, ms)`` (``local``'s
    and ``_hole_task``'s return value and the time it took), and whether ``first`` ran. Without running
    workers (or while another call uses them, or with one hole and nothing ``first``), every hole here and
    ``first`` not run (the caller's order)."""
    global _pool
    p, claims = _pool, None
    if (n_holes < (1 if first is not None else 2) or n_holes > _CLAIMS or not running()
            or not _guard.acquire(blocking=False)):
        return [_timed(local, i) for i in range(n_holes)], False
    t0 = time.monotonic()
    broken = False
    try:
        shm = p.buffer(image.nbytes)
        claims = np.ndarray((_CLAIMS,), np.uint8, buffer=shm.buf)
        claims[:n_holes] = 0
        img = np.ndarray(image.shape, image.dtype, buffer=shm.buf, offset=_CLAIMS)
        img[...] = image
        del img
        msg = (shm.name, n_holes, image.shape, image.dtype.str, task_args)
        sent = []
        for c in p.conns:
            try:
                c.send(msg)
                sent.append(c)
            except OSError:  # (a worker gone: its share is measured here)
                broken = True
        out = [None] * n_holes
        try:
            if first is not None:
                first()
            for i in range(n_holes):
                if not p.lock.acquire(timeout=_LOCK_TIMEOUT_S):  # (a worker that ended holding it)
                    broken = True
                    break
                try:
                    if claims[i]:
                        break
                    claims[i] = 1
                finally:
                    p.lock.release()
                out[i] = _timed(local, i)
        finally:
            # every worker's answer (it is done with this call's block before the block is used again),
            # also after an error here; a worker silent too long, or dead, stops the pool
            wait_s = _TIMEOUT_S + 10 * (time.monotonic() - t0)
            for c in sent:
                try:
                    if not c.poll(wait_s):
                        broken = True
                        continue
                    kind, res = c.recv()
                except (EOFError, OSError):
                    broken = True
                    continue
                if kind == "ok":
                    for i, r in res:
                        out[i] = r
        claims = None  # (no view of the block outlives the call: it may be replaced by a larger one)
        return [r if r is not None else _timed(local, i) for i, r in enumerate(out)], first is not None
    finally:
        claims = None
        if broken:  # (the others too: a silent worker may still read the block)
            import warnings

            warnings.warn("fusedge.measure.workers: a worker process ended or stopped answering: the workers are "
                          "stopped and this process measures alone (workers.start to start new ones)",
                          RuntimeWarning, stacklevel=3)
            p.close()
            _pool = None
        _guard.release()


def _timed(fn, i):
    t0 = time.perf_counter()
    r = fn(i)
    return r, 1e3 * (time.perf_counter() - t0)


def _serve(conn, lock) -> None:
    """A worker's life: import the measuring path, say "ready", then take each call's holes
    (:func:`_worker_holes`) until told to stop (None) or the calling process is gone."""
    import multiprocessing as mp
    import os

    import cv2

    cv2.setNumThreads(1)  # (the calling process runs beside it: one core each)
    import fusedge.measure.pipeline  # noqa: F401  (the measuring path, imported once)

    parent = mp.parent_process()
    if parent is not None:  # (ends with the calling process, killed too: no atexit runs there)
        threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True).start()
    conn.send("ready")
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            os._exit(0)
        if msg is None:
            return
        try:
            conn.send(("ok", _worker_holes(lock, *msg)))
        except Exception as err:  # noqa: BLE001  (the calling process measures this worker's holes itself)
            conn.send(("error", f"{type(err).__name__}: {err}"))


def _exit_with(sentinel) -> None:
    import os
    from multiprocessing.connection import wait

    wait([sentinel])
    os._exit(0)


def _worker_holes(lock, shm_name: str, n_holes: int, shape, dtype: str, task_args: tuple) -> list:
    """In a worker: claim holes from the last down, refine each (``pipeline._hole_task``)."""
    from multiprocessing import shared_memory

    from fusedge.measure.pipeline import _hole_task

    shm = shared_memory.SharedMemory(name=shm_name)
    claims = image = None
    try:
        claims = np.ndarray((_CLAIMS,), np.uint8, buffer=shm.buf)
        image = np.ndarray(shape, np.dtype(dtype), buffer=shm.buf, offset=_CLAIMS)
        done = []
        for i in range(n_holes - 1, -1, -1):
            with lock:
                if claims[i]:
                    continue
                claims[i] = 2
            t0 = time.perf_counter()
            res = _hole_task(i, image, *task_args)
            done.append((i, (res, 1e3 * (time.perf_counter() - t0))))
        return done
    finally:
        claims = image = None  # (no view of the block may outlive it, an error's traceback included)
        with contextlib.suppress(BufferError):
            shm.close()
