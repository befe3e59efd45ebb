"""Run a batch on Dask distributed: plan (resume), submit one task per part, stream, tabulate.

``DIR`` (the output folder) holds::

    parts/<part_id>/result.json (+ the job's files)   one per part, written by the task
    recipe.toml                                        the batch's copy of the recipe
    results.csv, results.parquet                       the tidy table (fusedge.batch.tables)
    summary.json                                       yield, statistics (fusedge.batch.summary)
    report.html                                        the summary report (fusedge.batch.html)

The tables are derived from the per-part files at the end of every run, so a killed batch, once
re-run, writes the same tables as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import time
import uuid
import warnings
from contextlib import contextmanager
from pathlib import Path

from fusedge.batch.manifest import Part, read_batch_manifest
from fusedge.batch.task import (batch_record, fingerprints, part_key, read_record, run_part, warm_worker,
                                write_part_record)
from fusedge.errors import InputError

__all__ = ["run", "plan", "default_workers"]

#: Dask retries of a task that raised (a task records its own part's failures and never raises;
#: worker loss is counted by the scheduler's ``allowed-failures`` and ends in KilledWorker).
TASK_RETRIES = 2


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _lock(out: Path):
    """One batch at a time writes into ``out``: returns the open lock file (closing it unlocks)."""
    import fcntl

    fh = open(out / ".batch.lock", "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise InputError("another fusedge batch is writing into this folder", out) from None
    return fh


def _clean_staging(parts_dir: Path) -> None:
    """Remove what a killed run left half-done (``.<id>.tmp-*`` / ``.<id>.old-*`` folders)."""
    for d in parts_dir.glob(".*"):
        if d.is_dir() and (".tmp-" in d.name or ".old-" in d.name):
            shutil.rmtree(d, ignore_errors=True)


def _read_recipe(recipe):
    """(Recipe, sha256 of its bytes) of the batch's recipe, checked up front (one error, not one per part)."""
    if recipe is None:
        return None, None
    from fusedge.measure.recipe import read_recipe

    rec = read_recipe(recipe)
    return rec, hashlib.sha256(Path(recipe).read_bytes()).hexdigest()


def _copy_recipe(recipe, out: Path) -> str | None:
    """``DIR/recipe.toml``, the copy of the recipe the workers read."""
    if recipe is None:
        return None
    from fusedge.io import write_bytes_atomic

    data, copy = Path(recipe).read_bytes(), out / "recipe.toml"
    if not copy.exists() or copy.read_bytes() != data:
        write_bytes_atomic(copy, data)
    return str(copy)


def plan(parts: list[Part], out: Path, recipe_sha256, *, retry_failed: bool = False):
    """Split ``parts`` into (to run: [(part, fingerprints)], done: {part_id: record}).

    A part is done when its ``result.json`` holds the key its inputs and the recipe give now
    (files whose size and modification time did not change are not hashed again); a failed part
    is done too unless ``retry_failed``.
    """
    todo, done = [], {}
    for p in parts:
        rec = read_record(out / "parts" / p.part_id)
        if rec is None:
            todo.append((p, None))
            continue
        b = rec["batch"]
        fp = fingerprints(p, b.get("inputs"))
        current = b.get("key") == part_key(p.kind, fp, recipe_sha256) and b.get("kind") == p.kind
        if current and not (retry_failed and b["status"] == "error"):
            done[p.part_id] = rec
        else:
            todo.append((p, fp))
    return todo, done


def _lost_record(out: Path, part: Part, recipe_sha256, kind: str, message: str) -> dict:
    """Record a part whose task did not come back (its worker died, the task was cancelled)."""
    fp = fingerprints(part)
    b = batch_record(part, part_key(part.kind, fp, recipe_sha256), fp, recipe_sha256, "error",
                     {"kind": kind, "message": message})
    return write_part_record(out, part, {"schema_version": 1}, b)


@contextmanager
def _client(client, scheduler, workers, memory_limit):
    """The Dask client to use: the caller's, one connected to ``scheduler``, or a LocalCluster's
    (None when ``client`` is False: nothing to run)."""
    if client is False:
        yield None
        return
    if client is not None:
        yield client
        return
    from distributed import Client

    if scheduler:
        try:
            c = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(f"cannot connect to the Dask scheduler at {scheduler} (--scheduler): {e}") from None
        try:
            yield c
        finally:
            c.close()
        return
    import importlib.util

    import dask
    from distributed import LocalCluster

    n = workers or default_workers()
    dashboard = ":0" if importlib.util.find_spec("bokeh") else None
    with dask.config.set({"distributed.nanny.pre-spawn-environ": _worker_environ()}), warnings.catch_warnings():
        # its HTTP servers take another port when 8787 is taken (another cluster): not the user's concern
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, memory_limit=memory_limit,
                               dashboard_address=dashboard, silence_logs=logging.CRITICAL)
    c = Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def _worker_environ() -> dict:
    """Dask's pre-spawn environment of the workers (one thread for OpenMP/MKL/OpenBLAS) without
    ``MALLOC_TRIM_THRESHOLD_``: setting it switches off glibc's dynamic mmap threshold, and every
    large array then costs fresh pages: a part measures about 1.6 x slower in such a worker."""
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ"))
    default = env.get("MALLOC_TRIM_THRESHOLD_")
    env["MALLOC_TRIM_THRESHOLD_"] = None  # None: not set (distributed.nanny._get_env_variables)
    if default is not None and os.environ.get("MALLOC_TRIM_THRESHOLD_") == str(default):
        # a Nanny started earlier in this process copied its environment into ours (Nanny.start)
        del os.environ["MALLOC_TRIM_THRESHOLD_"]
    return env


def _dashboard(client) -> str | None:
    try:
        if "dashboard" in client.scheduler_info().get("services", {}):
            return client.dashboard_link
    except Exception:  # noqa: BLE001 - a link is a courtesy, never a failure
        pass
    return None


def _compute(client, todo, out: Path, recipe_copy, recipe_sha256, progress) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    token = uuid.uuid4().hex[:8]
    futures = {}
    for part, fp in todo:
        f = client.submit(run_part, part, str(out), recipe_copy, recipe_sha256, fp,
                          key=f"fusedge-part-{part.part_id}-{token}", pure=False, retries=TASK_RETRIES)
        futures[f] = part
    try:
        for f in as_completed(list(futures)):
            part = futures.pop(f)
            try:
                b = f.result()
            except KilledWorker as e:
                b = _lost_record(out, part, recipe_sha256, "worker-lost",
                                 f"the workers running it died: {e}")["batch"]
            except Exception as e:  # noqa: BLE001 - a task that did not come back is one error row
                b = _lost_record(out, part, recipe_sha256, "crash", f"{type(e).__name__}: {e}")["batch"]
            f.release()
            progress.update(b)
    finally:
        if futures:  # interrupted: nothing more is started; finished parts are on disk
            client.cancel(list(futures))


def run(manifest, recipe, out, client=None, *, workers: int | None = None, scheduler: str | None = None,
        retry_failed: bool = False, memory_limit: str | int = "auto", progress=None) -> dict:
    """Inspect every part of ``manifest`` on Dask; write the tables, summary and report into ``out``.

    Parameters
    ----------
    manifest : path-like
        A CSV (``part_id,image,cloud,calib[,kind]``) or a folder of part folders
        (see :mod:`fusedge.batch.manifest`).
    recipe : path-like or None
        A TOML recipe (pass/fail per characteristic); None reports every hole, boundary and CD found.
    out : path-like
        The batch folder ``DIR`` (made when missing; a re-run resumes in it).
    client : distributed.Client, optional
        Run on this client's cluster. Default: ``scheduler`` if given, else an in-process
        ``LocalCluster`` (``workers`` processes, one thread each, ``memory_limit`` each).
    workers : int, optional
        Workers of the LocalCluster (default: the CPUs this process may use).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    retry_failed : bool
        Run again the parts whose last run errored (default: kept as they are).
    memory_limit : str or int
        Per LocalCluster worker (``"auto"``: the machine's memory / workers).
    progress : Progress, optional
        Receives the parts as they finish (default: a bar on a terminal, plain lines otherwise).

    Returns
    -------
    dict
        The summary (``summary.json``'s content; ``exit_code`` 0, 1 or 4).
    """
    from fusedge.batch.progress import Progress

    tic = time.perf_counter()
    if workers is not None and workers < 1:
        raise InputError(f"`workers` must be >= 1, got {workers}")
    if memory_limit != "auto" and not isinstance(memory_limit, int):
        from fusedge.validate import memory_size

        memory_size(memory_limit, "memory_limit")  # as Dask reads it, before the cluster starts
    parts = read_batch_manifest(manifest)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError("`out_dir` must be a folder, this is a file", out)
    rec, recipe_sha = _read_recipe(recipe)
    todo, done = plan(parts, out, recipe_sha, retry_failed=retry_failed)
    n_workers, dashboard, run_s = 0, None, 0.0
    # the cluster first: a scheduler that cannot be reached leaves nothing written
    with _client(client if todo else False, scheduler, workers, memory_limit) as c:
        (out / "parts").mkdir(parents=True, exist_ok=True)
        lock = _lock(out)
        try:
            recipe_copy = _copy_recipe(recipe, out)
            _clean_staging(out / "parts")
            progress = progress or Progress(len(todo), skipped=len(done))
            try:
                progress.message(f"batch: {len(parts)} parts, {len(done)} done before, {len(todo)} to run")
                if c is not None:
                    n_workers = len(c.scheduler_info().get("workers", {}))
                    dashboard = _dashboard(c)
                    if dashboard:
                        progress.message(f"batch: Dask dashboard {dashboard}")
                    c.run(warm_worker)  # the imports of every worker, in parallel, before the clock starts
                    t_run = time.perf_counter()
                    _compute(c, todo, out, recipe_copy, recipe_sha, progress)
                    run_s = time.perf_counter() - t_run
            finally:
                progress.close()
        except BaseException:
            lock.close()
            raise
    try:  # the cluster is closed; the tables are written under the lock
        return _finish(parts, out, rec, recipe_sha, summary_extra={
            "manifest": str(Path(manifest).resolve()), "out": str(out.resolve()),
            "recipe": None if recipe is None else str(Path(recipe).resolve()),
            "run": {"computed": len(todo), "skipped": len(done), "retry_failed": retry_failed,
                    "workers": n_workers, "scheduler": scheduler or ("caller's client" if client else "local"),
                    "dashboard": dashboard, "compute_s": run_s,  # the parts, workers started and warm
                    "parts_per_minute": 60.0 * len(todo) / run_s if run_s > 0 else None,
                    "wall_s": time.perf_counter() - tic}})
    finally:
        lock.close()


def _part_reports(out: Path, worst: list[dict]) -> None:
    """The worst parts' own reports (``parts/<id>/report.html``, :mod:`fusedge.report.html`), which
    the summary report links to; a part folder is replaced whole when recomputed, so one that has a
    report has the current one."""
    from fusedge.report.html import write_report

    for w in worst:
        d = out / "parts" / w["part_id"]
        if not (d / "report.html").exists():
            try:
                write_report(d)
            except (InputError, OSError):  # a result the report does not know, no room: the summary links result.json
                pass


def _finish(parts: list[Part], out: Path, rec, recipe_sha, summary_extra: dict) -> dict:
    """Derive the tables, the summary and the report from the parts' files; returns the summary."""
    from fusedge.batch.html import write_report
    from fusedge.batch.summary import build_summary
    from fusedge.batch.tables import part_rows, write_tables
    from fusedge.io import write_json_atomic

    records, rows = [], []
    for p in parts:
        r = read_record(out / "parts" / p.part_id)
        if r is None:  # cannot happen short of a part folder removed during the run
            r = _lost_record(out, p, recipe_sha, "crash", "no result.json after the run")
        records.append(r)
        rows += part_rows(r, rec)
    summary = {**build_summary(records, rows, recipe_sha256=recipe_sha), **summary_extra}
    _part_reports(out, summary["worst_parts"])
    from fusedge.io._atomic import atomic_folder

    with atomic_folder(out):  # the tables, summary.json and report.html replace the previous ones together
        write_tables(out, rows)
        write_json_atomic(out / "summary.json", summary)
        write_report(out / "report.html", summary, rows)
    return summary
