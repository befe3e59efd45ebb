"""The holes measured by worker processes beside the calling one (fusedge.measure.workers) give the
answers of the calling process alone, bit for bit, and the same split of the 2-D stage by feature."""

import threading
import time

import numpy as np
import pytest

from fusedge.io.calibration import camera_from_dict
from fusedge.measure import workers
from fusedge.measure.pipeline import measure_part
from fusedge.sim.plate import simulate_plate


def _same(a, b, path=""):
    """Every value of two results equal (arrays: equal values, shape and dtype; NaN equals NaN)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), path
    elif hasattr(a, "__dataclass_fields__"):
        _same(vars(a), vars(b), path)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), path
    else:
        assert type(a) is type(b) and a == b, path


@pytest.fixture
def one_worker():
    workers.start(1)
    yield
    workers.stop()


@pytest.mark.parametrize("seed, kw", [(300, {"background": "void", "texture": "plain"}),
                                      (102, {"background": "table", "texture": "shiny"})])
def test_workers_give_the_same_answers(one_worker, seed, kw):
    s = simulate_plate(seed, image_size=(800, 600), **kw)
    cam = camera_from_dict(s.calib)
    with workers.suspended():
        assert workers.running() == 0
        alone = measure_part(s.image, s.cloud_mm, cam)
    assert workers.running() == 1
    shared = measure_part(s.image, s.cloud_mm, cam)
    assert len(alone.holes) >= 2 and alone.lines
    for k in ("holes", "lines", "critical_dimensions", "notes", "plane", "cloud"):
        _same(getattr(alone, k), getattr(shared, k), k)
    assert set(alone.feature_ms) == set(shared.feature_ms)


def test_without_start_nothing_runs():
    workers.stop()
    assert workers.running() == 0
    res, first_done = workers.share_holes(2, np.zeros((4, 4), np.uint8), (), lambda i: ("skip",), first=lambda: 1 / 0)
    assert res[1][0] == ("skip",) and not first_done


def test_a_dead_worker_leaves_its_holes_to_the_call():
    s = simulate_plate(300, image_size=(800, 600), background="void", texture="plain")
    cam = camera_from_dict(s.calib)
    alone = measure_part(s.image, s.cloud_mm, cam)
    workers.start(1)
    procs = list(workers._pool.procs)
    procs[0].kill()
    procs[0].join(5)
    with pytest.warns(RuntimeWarning, match="a worker process ended"):
        shared = measure_part(s.image, s.cloud_mm, cam)  # answers (the worker's share measured here), no hang
    for k in ("holes", "lines", "critical_dimensions", "notes"):
        _same(getattr(alone, k), getattr(shared, k), k)
    assert workers.running() == 0  # (the pool stopped: later calls measure alone)
    workers.stop()
    assert not any(p.is_alive() for p in procs)


def _plate_300():
    s = simulate_plate(300, image_size=(800, 600), background="void", texture="plain")
    cam = camera_from_dict(s.calib)
    with workers.suspended():
        alone = measure_part(s.image, s.cloud_mm, cam)
    return s, cam, alone


def _same_answers(a, b):
    for k in ("holes", "lines", "critical_dimensions", "notes", "plane", "cloud"):
        _same(getattr(a, k), getattr(b, k), k)


def test_the_worker_itself_gives_the_same_holes(one_worker, monkeypatch):
    """Every hole measured by the worker (the calling process waits, before it claims one, until the worker
    has claimed them all): the same answers bit for bit. (Without the wait the calling process may take
    every hole itself, and the tests above would pass with a worker that always fails.)"""
    s, cam, alone = _plate_300()
    share = workers.share_holes

    def all_to_the_worker(n, image, task, local, first=None):
        def wait():
            if first is not None:
                first()
            claims, deadline = np.ndarray((n,), np.uint8, buffer=workers._pool.shm.buf), time.monotonic() + 120
            while not claims.all() and time.monotonic() < deadline:
                time.sleep(0.005)
            del claims

        res, done = share(n, image, task, local, first=wait)
        taken = np.ndarray((n,), np.uint8, buffer=workers._pool.shm.buf).tolist()
        assert taken == [2] * n, taken  # (2: the worker's claim)
        return res, done and first is not None

    monkeypatch.setattr(workers, "share_holes", all_to_the_worker)
    _same_answers(alone, measure_part(s.image, s.cloud_mm, cam))


def test_a_claims_lock_held_for_ever_does_not_hang_the_call(one_worker, monkeypatch):
    """The claims' lock held and never freed (as by a worker that ended holding it): the call stops waiting
    after ``_LOCK_TIMEOUT_S``, stops the pool (one warning) and measures the holes itself, the same answers."""
    monkeypatch.setattr(workers, "_LOCK_TIMEOUT_S", 0.5)
    monkeypatch.setattr(workers, "_TIMEOUT_S", 1.0)
    s, cam, alone = _plate_300()
    lock = workers._pool.lock
    assert lock.acquire(timeout=10)
    got = []
    with pytest.warns(RuntimeWarning, match="stopped answering"):
        t = threading.Thread(target=lambda: got.append(measure_part(s.image, s.cloud_mm, cam)), daemon=True)
        t.start()
        t.join(120)
    lock.release()
    assert not t.is_alive() and len(got) == 1  # (without the lock's timeout: waits for ever)
    assert workers.running() == 0
    _same_answers(alone, got[0])


def _start_in_a_daemon(q):
    try:
        workers.start(1)
        q.put("started")
    except RuntimeError as e:
        q.put(str(e))


def test_start_in_a_daemon_process_is_a_one_line_error():
    """A daemon process (a Dask worker's, a multiprocessing pool's) may not start processes: start()
    says so in one line instead of multiprocessing's bare AssertionError from deep inside."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_start_in_a_daemon, args=(q,), daemon=True)
    p.start()
    msg = q.get(timeout=60)
    p.join(10)
    assert "is a daemon" in msg and "\n" not in msg, msg
