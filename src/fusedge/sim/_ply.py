"""The simulator's own file output: atomic writes and a minimal binary PLY writer.

Independent of :mod:`fusedge.io`'s readers and writers on purpose (the simulator must not share code
with what it tests); only :func:`fusedge.io._atomic.staged_path` is shared, so that a scene written
inside an output folder being staged (``atomic_folder``) appears whole or not at all.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp_path)`` on a temporary file next to ``path`` (same suffix, so writers that
    choose the format by extension work), then rename it onto ``path`` with ordinary permissions.

    A crash never leaves a half-written file under the final name.
    """
    from fusedge.io._atomic import staged_path

    final = Path(path)
    path = staged_path(final)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.fchmod(fd, 0o666 & ~mask)  # mkstemp makes 0600; give the file ordinary permissions
        os.close(fd)
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return final


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def ply_bytes(points_mm: np.ndarray, *, comment: str = "") -> bytes:
    """Binary little-endian PLY with one ``vertex`` element of ``double x, y, z``.

    Parameters
    ----------
    points_mm : ndarray (N, 3)
        Points, written as float64 in row order.
    comment : str
        Optional one-line header comment.
    """
    pts = np.ascontiguousarray(np.asarray(points_mm, dtype="<f8").reshape(-1, 3))
    lines = ["ply", "format binary_little_endian 1.0"]
    if comment:
        lines.append("comment " + " ".join(comment.split()))
    lines += [f"element vertex {pts.shape[0]}", "property double x", "property double y",
              "property double z", "end_header"]
    return ("\n".join(lines) + "\n").encode("ascii") + pts.tobytes()


def write_ply_xyz(path: str | os.PathLike, points_mm: np.ndarray, *, comment: str = "") -> Path:
    """Write an (N, 3) point cloud as binary little-endian PLY (double x y z), atomically."""
    return write_bytes_atomic(path, ply_bytes(points_mm, comment=comment))
