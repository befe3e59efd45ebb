"""Atomic output: every file is written to a temporary name and renamed; a whole output folder is
staged and moved into place at the end (:func:`atomic_folder`).

So a crash, a full disk or a user error never leaves a half-written result behind: a failed run
leaves nothing, or leaves a complete previous result untouched.
"""

from __future__ import annotations

import contextvars
import errno
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

#: The files that say "this folder holds a complete result": moved into place last.
MARKER_FILES = ("result.json", "repeat.json")
#: errno values of a write that failed for lack of room (full disk, quota, file-size limit).
NO_ROOM = {errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


class _Staging:
    """An output folder being written: ``final`` (where it goes) and ``staging`` (where it is written)."""

    def __init__(self, final: Path, staging: Path):
        self.final, self.staging = final, staging


#: The output folders being staged in this thread / task (innermost last).
_ACTIVE: contextvars.ContextVar[tuple] = contextvars.ContextVar("fusedge_staging", default=())


def _abs(path) -> Path:
    return Path(os.path.abspath(os.fspath(path)))


def staged_path(path: str | os.PathLike) -> Path:
    """Where a file meant for ``path`` is written now: inside the staging folder of the
    :func:`atomic_folder` that holds ``path``, else ``path`` itself."""
    p = _abs(path)
    for st in reversed(_ACTIVE.get()):
        try:
            rel = p.relative_to(st.final)
        except ValueError:
            continue
        return st.staging / rel
    return Path(path)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _dirs_below(root: Path, depth: int = 3, cap: int = 5000) -> set | None:
    """The folders under ``root`` (``depth`` levels), or None when there are more than ``cap``."""
    seen = set()
    for cur, dirs, _ in os.walk(root):
        level = len(Path(cur).relative_to(root).parts)
        if level >= depth:
            dirs[:] = []
        for d in dirs:
            seen.add(Path(cur) / d)
            if len(seen) > cap:
                return None
    return seen


def _remove_new_empty_dirs(root: Path, before: set | None) -> None:
    if before is None or not root.is_dir():
        return
    for cur, dirs, files in sorted(os.walk(root), key=lambda t: -len(t[0])):
        p = Path(cur)
        if p != root and p not in before and not files and not os.listdir(p):
            try:
                p.rmdir()
            except OSError:
                pass


def _commit(st: _Staging, existed: bool) -> None:
    final, staging = st.final, st.staging
    os.chmod(staging, 0o777 & ~_umask())
    if final.is_dir() and not existed and not any(f for _, _, f in os.walk(final)):
        shutil.rmtree(final)  # only empty folders made by a writer's own mkdir
    if not final.exists():
        os.rename(staging, final)  # the whole result appears at once
        return
    # merge into an existing folder: one rename per file, the marker files last
    files = sorted((Path(c) / f for c, _, fs in os.walk(staging) for f in fs),
                   key=lambda q: (q.name in MARKER_FILES, len(q.relative_to(staging).parts) == 1, str(q)))
    for src in files:
        dst = final / src.relative_to(staging)
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.is_dir():
            shutil.rmtree(dst)
        os.replace(src, dst)
    shutil.rmtree(staging, ignore_errors=True)


@contextmanager
def atomic_folder(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Stage the output folder ``out_dir``: inside the block every atomic write (:func:`atomic_path`
    and the writers built on it) meant for a file under ``out_dir`` goes into a temporary folder
    ``.NAME.tmp-XXXX`` beside it; at the end the staged folder is renamed to ``out_dir`` (or, when
    ``out_dir`` exists, its files are moved in, ``result.json`` last). On any error the staging
    folder is removed and ``out_dir`` is as it was: absent, or with its previous result untouched.

    A write that fails for lack of room (full disk, quota, file-size limit) is raised as an
    InputError naming ``out_dir``. Inside an active :func:`atomic_folder` that holds ``out_dir``,
    this one joins it. Yields ``out_dir`` as a Path.
    """
    from fusedge.errors import InputError
    from fusedge.validate import library_stderr, out_folder

    out = out_folder(out_dir)
    final = _abs(out)
    if any(final == st.final or st.final in final.parents for st in _ACTIVE.get()):
        yield out  # joins the enclosing staged folder
        return
    existed = final.exists()
    first_missing = None
    a = final
    while not a.exists():
        first_missing, a = a, a.parent
    before = _dirs_below(final) if existed else None
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=final.parent))
    st = _Staging(final, staging)
    token = _ACTIVE.set(_ACTIVE.get() + (st,))
    try:
        try:
            with library_stderr() as noise:  # libpng's "Write Error" of a failed cv2.imwrite, ...
                yield out
        finally:
            _ACTIVE.reset(token)
        _commit(st, existed)
    except BaseException as e:
        shutil.rmtree(staging, ignore_errors=True)
        if first_missing is not None:
            shutil.rmtree(first_missing, ignore_errors=True)
        else:
            _remove_new_empty_dirs(final, before)
        lib = f"; {noise.line()}" if noise.line() else ""
        if isinstance(e, OSError) and (e.errno in NO_ROOM or e.errno is None and "written" in str(e)):
            why = e.strerror if e.errno is not None else f"{e}: a short write, the disk is full or a file-size limit was hit"
            raise InputError(f"cannot write the output ({why}{lib}); nothing was written", out) from None
        if isinstance(e, InputError) and e.path and _abs(e.path).is_relative_to(staging):
            # a writer's own error on its temporary file: name the output folder, not the temporary file
            raise InputError(f"cannot write the output ({e.problem}{lib}); nothing was written", out) from None
        raise


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it onto ``path``.

    The temporary name keeps the final suffix (``suffix`` or ``path``'s) so that writers that
    choose a format by extension (OpenCV, tifffile) work on it. Inside an :func:`atomic_folder`
    holding ``path``, the file goes to its staging folder.
    """
    path = staged_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sfx = suffix if suffix is not None else path.suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{sfx}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; results are ordinary files (0666 less the umask).
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, data) -> Path:
    """Write ``data`` (bytes, or a list of bytes-like pieces written one after the other) atomically."""
    with atomic_path(path) as tmp:
        if isinstance(data, list):
            with open(tmp, "wb") as f:
                f.writelines(data)
        else:
            tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy values converted, non-finite floats as null)."""
    return write_text_atomic(path, json.dumps(_jsonable(obj), indent=2) + "\n")
