"""`fusedge batch --scheduler` on a real cluster (`dask scheduler` + two `dask worker` processes on
127.0.0.1), a worker killed mid-batch, and the batch process killed and restarted."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from _parts import write_repeat_manifest

BIN = Path(sys.executable).parent
FUSEDGE = [sys.executable, "-m", "fusedge.cli.app"]


def _start(cmd, log: Path):
    # a session of its own: the test kills the process with all its children (the nanny's worker)
    return subprocess.Popen(cmd, stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True)


def _kill(p) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait(timeout=30)


def _wait_for(cond, timeout_s: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = cond()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture
def dask_cluster(tmp_path):
    """`dask scheduler` and two `dask worker`s (one thread each): (address, [worker processes])."""
    sched_file = tmp_path / "scheduler.json"
    procs = [_start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], tmp_path / "scheduler.log")]
    try:
        _wait_for(sched_file.exists, 120, "the scheduler file")
        address = _wait_for(lambda: json.loads(sched_file.read_text() or "{}").get("address"), 30, "its address")
        workers = [_start([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                           "--name", f"w{k}", "--memory-limit", "2GiB"], tmp_path / f"worker{k}.log") for k in range(2)]
        procs += workers
        from distributed import Client

        with Client(address, timeout="60s") as c:
            c.wait_for_workers(2, timeout=180)
        yield address, workers
    finally:
        for p in reversed(procs):
            _kill(p)


def _done(out: Path) -> list[str]:
    d = out / "parts"
    return sorted(p.name for p in d.iterdir() if not p.name.startswith(".") and (p / "result.json").exists()) \
        if d.is_dir() else []


def test_external_cluster_gives_the_local_results_and_survives_a_worker_killed_mid_batch(
        cli, parts, reference_run, dask_cluster, tmp_path):
    address, workers = dask_cluster
    code, out, err = cli("batch", parts["manifest"], "--out", tmp_path / "same", "--recipe", parts["recipe"],
                         "--scheduler", address, "--json")
    assert code == reference_run[0] == 4
    s = json.loads(out)
    assert s["run"]["workers"] == 2 and s["run"]["scheduler"] == address
    assert (tmp_path / "same" / "results.csv").read_text() == (reference_run[1] / "results.csv").read_text()

    manifest = write_repeat_manifest(tmp_path, 10, parts_root=parts["manifest"].parent)
    out = tmp_path / "out"
    batch = _start([*FUSEDGE, "batch", str(manifest), "--out", str(out), "--recipe", str(parts["recipe"]),
                    "--scheduler", address], tmp_path / "batch.log")
    try:
        _wait_for(lambda: len(_done(out)) >= 2, 300, "2 finished parts")
        _kill(workers[0])  # the worker and its nanny: gone for good, with the part it was measuring
        n_at_kill = len(_done(out))
        assert batch.wait(timeout=600) == 0, (tmp_path / "batch.log").read_text()
    finally:
        _kill(batch)
    ids = sorted(f"M{k:03d}" for k in range(10))
    assert n_at_kill < 10
    rows = (out / "results.csv").read_text().splitlines()[1:]
    assert sorted(r.split(",")[0] for r in rows) == ids  # each part once
    assert all(",pass," in r for r in rows) and _done(out) == ids
    s = json.loads((out / "summary.json").read_text())
    assert s["parts"]["passed"] == 10 and s["exit_code"] == 0


def test_batch_killed_and_restarted_resumes_without_recomputing(parts, tmp_path, thread_client):
    from fusedge.batch import run

    manifest = write_repeat_manifest(tmp_path, 8, parts_root=parts["manifest"].parent)
    out = tmp_path / "out"
    batch = _start([*FUSEDGE, "batch", str(manifest), "--out", str(out), "--recipe", str(parts["recipe"]),
                    "--workers", "2"], tmp_path / "batch.log")
    try:
        _wait_for(lambda: len(_done(out)) >= 2, 300, "2 finished parts")
    finally:
        _kill(batch)  # SIGKILL to the batch and its local cluster, mid-write or not
    finished = _done(out)
    stamps = {p: (out / "parts" / p / "result.json").stat().st_mtime_ns for p in finished}
    assert 2 <= len(finished) < 8
    s = run(manifest, parts["recipe"], out, client=thread_client)
    assert s["exit_code"] == 0 and s["parts"]["passed"] == 8
    assert (s["run"]["skipped"], s["run"]["computed"]) == (len(finished), 8 - len(finished))
    assert {p: (out / "parts" / p / "result.json").stat().st_mtime_ns for p in finished} == stamps
    assert _done(out) == sorted(f"M{k:03d}" for k in range(8))
    assert not [d for d in (out / "parts").iterdir() if d.name.startswith(".")]  # the killed run's staging: cleaned
