"""One batch task: run one part's file-level job into ``DIR/parts/<part_id>/`` and record it.

This is what a Dask worker executes (it carries paths, never arrays). The part's files are written
into a staging folder ``DIR/parts/.<part_id>.tmp-<random>/`` and the folder is then renamed onto
``DIR/parts/<part_id>/``: a part folder is always complete (``result.json`` with its ``batch``
record, and the job's other files), and a kill at any moment leaves either the old folder, the new
one, or none (the part is then recomputed), never a half-written one.

``result.json``'s ``batch`` record::

    {"part_id", "kind", "key", "status": "pass" | "fail" | "doubtful" | "measured" | "error",
     "error": null | {"kind": "input" | "nothing-found" | "crash" | "worker-lost", "message"},
     "inputs": {"image": {"path", "size", "mtime_ns", "sha256"}, "cloud": ..., "calib": ...},
     "recipe_sha256", "captured_utc", "elapsed_ms", "peak_rss_mib", "worker", "software_version"}

``key`` hashes the kind, the inputs' contents and the recipe's: a part is done when its
``result.json`` holds the key its inputs give now. A folder input (the frames of a reconstruct kind)
is fingerprinted as a whole: ``size`` and ``mtime_ns`` are the sum and the newest of its files',
``n_files`` their count and ``sha256`` the hash of every file's relative path and contents.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import stat
import time
import traceback
import uuid
from datetime import datetime, timezone
from pathlib import Path

from fusedge.batch.manifest import Part
from fusedge.errors import EstimationError, InputError, NothingFoundError

__all__ = ["run_part", "part_key", "fingerprints", "read_record", "write_part_record", "ERROR_KINDS"]

#: Error kinds of a part, in the order the summary lists them.
ERROR_KINDS = ("input", "nothing-found", "crash", "worker-lost")
_CHUNK = 1 << 20


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _folder_files(root: Path) -> list[tuple[str, os.stat_result]]:
    """(relative POSIX path, stat) of every regular file under ``root`` (hidden ones too), sorted."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in filenames:
            p = Path(dirpath) / name
            st = p.stat()
            if stat.S_ISREG(st.st_mode):
                out.append((p.relative_to(root).as_posix(), st))
    return sorted(out)


def _fingerprint_folder(path: str, old: dict) -> dict:
    files = _folder_files(Path(path))
    size = sum(st.st_size for _, st in files)
    mtime = max((st.st_mtime_ns for _, st in files), default=0)
    same = (old.get("path") == path and old.get("size") == size and old.get("mtime_ns") == mtime
            and old.get("n_files") == len(files) and old.get("sha256"))
    if same:
        return dict(old)
    h = hashlib.sha256()
    for rel, _ in files:
        h.update(rel.encode() + b"\0" + sha256_file(Path(path) / rel).encode() + b"\0")
    return {"path": path, "size": size, "mtime_ns": mtime, "n_files": len(files), "sha256": h.hexdigest()}


def fingerprints(part: Part, stored: dict | None = None) -> dict:
    """``{"image"|"cloud"|"calib": {"path", "size", "mtime_ns", "sha256"}}`` of a part's inputs.

    A file whose path, size and modification time match ``stored`` (a previous record's
    ``inputs``) keeps the stored hash without being read again; any other file is hashed.
    A folder (see the module docstring) likewise, by its files' total size, newest time and count.
    A missing file has ``sha256`` None.
    """
    out = {}
    for what, path in part.inputs().items():
        old = (stored or {}).get(what) or {}
        try:
            st = os.stat(path)
            if stat.S_ISDIR(st.st_mode):
                out[what] = _fingerprint_folder(path, old)
                continue
        except OSError:
            out[what] = {"path": path, "size": None, "mtime_ns": None, "sha256": None}
            continue
        same = old.get("path") == path and old.get("size") == st.st_size and old.get("mtime_ns") == st.st_mtime_ns
        try:
            sha = old["sha256"] if same and old.get("sha256") else sha256_file(path)
        except OSError:
            sha = None
        out[what] = {"path": path, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": sha}
    return out


def part_key(kind: str, inputs: dict, recipe_sha256: str | None) -> str:
    """The hash that says a part's result is current: kind, input contents and recipe."""
    text = json.dumps([kind, [inputs[k]["sha256"] for k in ("image", "cloud", "calib") if k in inputs],
                       recipe_sha256])
    return hashlib.sha256(text.encode()).hexdigest()


def read_record(part_dir: str | os.PathLike) -> dict | None:
    """A part folder's ``result.json`` when it is readable and carries a ``batch`` record, else None."""
    try:
        rec = json.loads((Path(part_dir) / "result.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and isinstance(rec.get("batch"), dict) else None


def _utc(ts: float) -> str:
    return datetime.fromtimestamp(ts, timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _peak_rss_mib() -> float | None:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    except (ImportError, OSError):  # pragma: no cover - not POSIX
        return None


def _publish(staging: Path, final: Path) -> None:
    """Rename the complete ``staging`` folder onto ``final`` (the old folder, if any, set aside first)."""
    for _ in range(3):  # a concurrent duplicate of the same task (a presumed-dead worker) may race us
        old = None
        if final.exists():
            old = final.with_name(f".{final.name}.old-{uuid.uuid4().hex[:8]}")
            try:
                os.rename(final, old)
            except FileNotFoundError:
                old = None
        try:
            os.rename(staging, final)
        except OSError:
            if old is not None and not final.exists():
                os.rename(old, final)
            continue
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return
    shutil.rmtree(staging, ignore_errors=True)  # the duplicate's identical result is in place


def _staging(parts_dir: Path, part_id: str) -> Path:
    d = parts_dir / f".{part_id}.tmp-{uuid.uuid4().hex[:8]}"
    d.mkdir(parents=True)
    return d


def write_part_record(out_root, part: Part, body: dict, batch: dict, staging: Path | None = None) -> dict:
    """Write ``body`` + ``{"batch": batch}`` as ``result.json`` into ``staging`` (the folder the
    job wrote its other files into; a new one by default) and publish it as the part's folder."""
    from fusedge.io import write_json_atomic

    parts_dir = Path(out_root) / "parts"
    record = {**body, "batch": batch}
    staging = staging or _staging(parts_dir, part.part_id)
    write_json_atomic(staging / "result.json", record)
    _publish(staging, parts_dir / part.part_id)
    return record


def part_status(result: dict) -> str:
    """A finished job's part status: ``pass`` / ``fail`` / ``doubtful`` under a recipe (doubtful: not
    passed and not proven out of tolerance, i.e. a doubtful or an indeterminate row and no failed
    one), else ``measured``, or ``doubtful`` when the job's own verdict says so."""
    if "recipe" in result:
        rows = list(result["recipe"]["holes"]) + list(result["recipe"]["critical_dimensions"])
        doubtful = (any(r.get("status") in ("doubtful", "indeterminate") for r in rows)
                    and not any(r.get("status") == "fail" for r in rows))
        return "pass" if result["recipe"]["pass"] else "doubtful" if doubtful else "fail"
    return "doubtful" if result_verdict(result) == "doubtful" else "measured"


def result_verdict(result: dict) -> str | None:
    """The verdict a fuse (``quality.verdict``) or reconstruct-laser (``verdict``) result carries."""
    q = result.get("quality")
    return q.get("verdict") if isinstance(q, dict) and "verdict" in q else result.get("verdict")


def _measure(part: Part, out_dir: Path, recipe):
    from fusedge.jobs.measure import measure_files

    return measure_files(part.image, part.cloud, part.calib, out_dir, recipe=recipe)


def _fuse(part: Part, out_dir: Path, recipe):
    from fusedge.jobs.fuse import fuse_files

    return fuse_files(part.image, out_dir, cloud=part.cloud, calib=part.calib)


def _fringe(part: Part, out_dir: Path, recipe):
    from fusedge.jobs.fringe import reconstruct_fringe_files

    return reconstruct_fringe_files(part.image, part.calib, out_dir)


def _laser(part: Part, out_dir: Path, recipe):
    from fusedge.jobs.laser import reconstruct_laser_files

    return reconstruct_laser_files(part.image, part.calib, out_dir).result


JOBS = {"measure": _measure, "fuse": _fuse, "reconstruct-fringe": _fringe, "reconstruct-laser": _laser}

_threads_set = False


def _one_thread() -> None:
    """OpenCV's own thread pool to 1 (it ignores OMP_NUM_THREADS): one task per core."""
    global _threads_set
    if not _threads_set:
        import cv2

        cv2.setNumThreads(1)
        _threads_set = True


def warm_worker() -> None:
    """Import the jobs and set the thread pool (run once on every worker before the parts)."""
    import fusedge.jobs.fringe  # noqa: F401
    import fusedge.jobs.fuse  # noqa: F401
    import fusedge.jobs.laser  # noqa: F401
    import fusedge.jobs.measure  # noqa: F401

    _one_thread()


def batch_record(part: Part, key: str, inputs: dict, recipe_sha256, status: str, error=None, *,
                 elapsed_ms=None, worker=None) -> dict:
    from fusedge import __version__

    mtime = inputs["image"]["mtime_ns"]
    return {"part_id": part.part_id, "kind": part.kind, "key": key, "status": status, "error": error,
            "inputs": inputs, "recipe_sha256": recipe_sha256,
            "captured_utc": None if mtime is None else _utc(mtime / 1e9), "elapsed_ms": elapsed_ms,
            "peak_rss_mib": _peak_rss_mib(), "worker": worker or socket.gethostname(),
            "software_version": __version__}


def run_part(part: Part, out_root: str, recipe: str | None = None, recipe_sha256: str | None = None,
             stored_inputs: dict | None = None) -> dict:
    """Run ``part``'s job into ``out_root/parts/<part_id>/``; returns its ``batch`` record.

    Every failure of the part itself (bad file, nothing measurable, an exception in the job) is
    recorded as an error (``batch.status == "error"``) and returned, never raised.

    Parameters
    ----------
    part : Part
    out_root : str
        The batch's output folder ``DIR``.
    recipe : str, optional
        Path of the recipe TOML (``DIR/recipe.toml``, the batch's copy).
    recipe_sha256 : str, optional
        The recipe's hash (recorded, part of the key).
    stored_inputs : dict, optional
        The previous record's ``inputs`` (see :func:`fingerprints`).
    """
    _one_thread()
    tic = time.perf_counter()
    inputs = fingerprints(part, stored_inputs)
    key = part_key(part.kind, inputs, recipe_sha256)
    parts_dir = Path(out_root) / "parts"
    staging = _staging(parts_dir, part.part_id)
    body, status, error = {"schema_version": 1}, "error", None
    try:
        result = JOBS[part.kind](part, staging, recipe)
        body = {k: v for k, v in result.items() if k != "files"}
        status = part_status(result)
    except InputError as e:
        if e.path is not None and Path(e.path) == staging:  # the job could not write (full disk, size limit)
            error = {"kind": "output", "message": f"{parts_dir / part.part_id}: {e.problem}"}
        else:
            error = {"kind": "input", "message": str(e)}
    except (NothingFoundError, EstimationError) as e:
        error = {"kind": "nothing-found", "message": str(e)}
    except Exception as e:  # a crash in one part must not stop the batch: recorded with its traceback
        error = {"kind": "crash", "message": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}
    if error is not None:  # nothing of a failed job is kept
        shutil.rmtree(staging, ignore_errors=True)
        staging = None
    worker = None
    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        pass
    batch = batch_record(part, key, inputs, recipe_sha256, status, error,
                         elapsed_ms=1e3 * (time.perf_counter() - tic), worker=worker)
    write_part_record(out_root, part, body, batch, staging)
    return batch
