"""Point-cloud reader registry and the input-file plumbing shared by every reader.

Each cloud format module registers a reader for its suffixes with :func:`register`; a reader
takes the file's bytes and path and returns a :class:`RawCloud` (coordinates as stored, in the
file's unit, non-finite values allowed). :func:`fusedge.io.clouds.read_cloud` looks the reader
up by suffix in :data:`READERS`, then scales, drops non-finite points and builds the
:class:`~fusedge.types.PointCloud`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fusedge.errors import InputError, ShapeError

__all__ = ["RawCloud", "Reader", "READERS", "register", "reader_for", "read_input_bytes", "suffix_of", "check_points", "load_npy", "check_suffix"]


@dataclass(frozen=True)
class RawCloud:
    """What a format reader returns, before scaling and filtering.

    Attributes
    ----------
    xyz : ndarray of shape (N, 3), float64
        Coordinates as stored in the file (file units). May contain NaN/inf (= missing).
    grid_shape : tuple (H, W) or None
        For organised data, the grid; then ``N == H * W`` and rows are in row-major order.
    quality : dict or None
        ``{name: (N,) float64}``: a per-point quality the file holds beside the coordinates (PLY
        ``sigma_mm`` or ``residual_mm``; NaN = unknown), row for row with ``xyz``.
    """

    xyz: np.ndarray
    grid_shape: tuple[int, int] | None = None
    quality: dict | None = None


Reader = Callable[[bytes, Path], RawCloud]

#: suffix (lower case, with dot) -> reader. Filled by the format modules when imported.
READERS: dict[str, Reader] = {}


def register(*suffixes: str) -> Callable[[Reader], Reader]:
    """Decorator: register ``reader`` for ``suffixes`` (e.g. ``".ply"``)."""

    def deco(reader: Reader) -> Reader:
        for s in suffixes:
            READERS[s.lower()] = reader
        return reader

    return deco


def suffix_of(path: str | os.PathLike) -> str:
    """Lower-case suffix of ``path`` including the dot (``""`` if none)."""
    return Path(path).suffix.lower()


def reader_for(path: str | os.PathLike) -> Reader:
    """The registered reader for ``path``'s suffix; InputError listing the supported ones."""
    sfx = suffix_of(path)
    try:
        return READERS[sfx]
    except KeyError:
        supported = " ".join(sorted(READERS))
        what = f"suffix '{sfx}'" if sfx else "no suffix"
        raise InputError(f"unsupported point-cloud format ({what}); supported: {supported}", path) from None


def read_input_bytes(path: str | os.PathLike) -> bytes:
    """Read a whole input file, turning every way it can fail into an :class:`InputError`.

    Missing file, directory, unreadable file and a zero-byte file are all reported with the path.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError("no such file", p) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a file", p) from None
    except PermissionError:
        raise InputError("permission denied", p) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror or e}", p) from None
    if len(data) == 0:
        raise InputError("empty file (0 bytes)", p)
    return data


def load_npy(data: bytes, path: str | os.PathLike) -> np.ndarray:
    """Decode ``.npy`` bytes (no pickles) into a real-valued numeric array; InputError otherwise."""
    import io

    from numpy.lib import format as npformat

    try:
        f = io.BytesIO(data)
        version = npformat.read_magic(f)
        if version in ((1, 0), (2, 0)):  # a corrupt header must not make np.load allocate GBs
            read = npformat.read_array_header_1_0 if version == (1, 0) else npformat.read_array_header_2_0
            shape, _, dtype = read(f)
            need = math.prod(shape) * dtype.itemsize
            if need > len(data) - f.tell():
                raise InputError(f"truncated .npy: header says shape {shape} ({need} bytes), file holds {len(data) - f.tell()}", path)
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except InputError:
        raise
    except Exception as e:  # numpy raises ValueError, EOFError, OSError, ... on bad files
        raise InputError(f"cannot read .npy: {e}", path) from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "iuf":
        what = getattr(arr, "dtype", type(arr).__name__)
        raise InputError(f".npy must hold real numbers, got dtype {what}", path)
    return arr


def check_points(points_mm, name: str = "points_mm", *, allow_grid: bool = False) -> np.ndarray:
    """Validate a points argument of a writer; return it as float64.

    Accepts an (N, 3) array of finite numbers (or a :class:`~fusedge.types.PointCloud`); with
    ``allow_grid`` also an organised (H, W, 3) array whose missing cells are NaN.
    """
    from fusedge.types import PointCloud

    if isinstance(points_mm, PointCloud):
        points_mm = points_mm.points_mm
    a = np.asarray(points_mm)
    if a.dtype.kind not in "iuf":
        raise ShapeError(f"must be real numbers, got dtype {a.dtype}", name)
    a = a.astype(np.float64, copy=False)
    if allow_grid and a.ndim == 3 and a.shape[2] == 3:
        if np.isinf(a).any():
            raise ShapeError("organised (H, W, 3) points may hold NaN for missing cells, not inf", name)
        return a
    if a.ndim != 2 or a.shape[1] != 3:
        want = "(N, 3) or (H, W, 3)" if allow_grid else "(N, 3)"
        raise ShapeError(f"must have shape {want}, got {a.shape}", name)
    if not np.isfinite(a).all():  # the flat test first: a row-wise reduction is ~50 x slower
        bad = int((~np.isfinite(a).all(axis=1)).sum())
        raise ShapeError(f"{bad} of {a.shape[0]} points are not finite", name)
    return a


def check_suffix(path: str | os.PathLike, suffix: str) -> None:
    """Writers: the output name must carry the format's suffix (readers dispatch on it)."""
    if suffix_of(path) != suffix:
        raise InputError(f"output file must end in {suffix}", path)


def positive_scale(value, name: str, unit: str = "") -> float:
    """``value`` as a finite float > 0, else InputError naming the argument ``name``."""
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise InputError(f"must be a number, got {value!r}", name) from None
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"must be finite and > 0{unit}, got {scale}", name)
    return scale
