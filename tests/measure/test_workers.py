"""The holes measured by worker processes beside the calling one (fusedge.measure.workers) give the
answers of the calling process alone, bit for bit, and the same split of the 2-D stage by feature."""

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
    shared = measure_part(s.image, s.cloud_mm, cam)  # answers (the worker's share measured here), no hang
    for k in ("holes", "lines", "critical_dimensions", "notes"):
        _same(getattr(alone, k), getattr(shared, k), k)
    assert workers.running() == 0  # (the pool stopped: later calls measure alone)
    workers.stop()
    assert not any(p.is_alive() for p in procs)
