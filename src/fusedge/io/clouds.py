"""Point clouds: :func:`read_cloud` for every supported format, and the ``.npy`` writer.

Formats, dispatched by suffix through :data:`fusedge.io._registry.READERS`:

* ``.ply``  ascii / binary little / big endian (:mod:`fusedge.io.ply`)
* ``.pcd``  ascii / binary / binary_compressed, organised when HEIGHT > 1 (:mod:`fusedge.io.pcd`)
* ``.xyz .txt .csv``  text, whitespace or comma separated, >= 3 columns, ``#`` comments, an
  optional header line of names (columns named x, y, z are used if present, else the first 3)
* ``.npy``  (N, 3), or organised (H, W, 3)
* ``.tif .tiff``  organised float (H, W, 3) XYZ image as MVTec 3D-AD ships; (0, 0, 0) or NaN =
  missing

Non-finite points are dropped; for organised clouds ``grid_index`` remembers where each kept
point sat. ``scale_to_mm`` converts the file's unit (e.g. 1000 for metres).
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.io import pcd as _pcd  # noqa: F401  (registers .pcd)
from fusedge.io import ply as _ply  # noqa: F401  (registers .ply)
from fusedge.io._atomic import atomic_path
from fusedge.io._registry import (
    RawCloud, check_points, check_suffix, load_npy, positive_scale, read_input_bytes, reader_for, register,
)
from fusedge.io.images import decode_raster
from fusedge.types import PointCloud

__all__ = ["read_cloud", "write_cloud_npy", "read_xyz_text", "read_npy_cloud", "read_tiff_cloud"]


# ---------------------------------------------------------------- text


def _split(line: str, delim: str | None) -> list[str]:
    return [f.strip() for f in line.split(delim)] if delim else line.split()


@register(".xyz", ".txt", ".csv")
def read_xyz_text(data: bytes, path: Path) -> RawCloud:
    """Parse an XYZ/CSV text file; return the x, y, z columns as stored (float64)."""
    if b"\x00" in data:
        raise InputError("not a text file (contains NUL bytes)", path)
    lines = data.decode("utf-8", errors="replace").splitlines()
    first = next((i for i, ln in enumerate(lines) if ln.split("#", 1)[0].strip()), None)
    if first is None:
        raise InputError("no valid points (no data lines)", path)
    s = lines[first].split("#", 1)[0].strip()
    delim = "," if "," in s else None
    fields = _split(s, delim)
    if len(fields) < 3:
        raise InputError(f"line {first + 1}: {len(fields)} columns, need at least 3 (x y z)", path)
    cols = (0, 1, 2)
    skip = first
    try:
        [float(f) for f in fields[:3]]
    except ValueError:  # a header line of names
        names = [f.strip("\"' ").lower() for f in fields]
        if {"x", "y", "z"} <= set(names):
            cols = (names.index("x"), names.index("y"), names.index("z"))
        skip = first + 1
    text = "\n".join(lines)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" for a header-only file
            xyz = np.loadtxt(io.StringIO(text), delimiter=delim, comments="#", skiprows=skip, usecols=cols, ndmin=2, dtype=np.float64)
    except ValueError as e:
        raise InputError(_diagnose_text(lines, skip, delim, cols) or f"cannot parse: {e}", path) from None
    return RawCloud(xyz.reshape(-1, 3))


def _diagnose_text(lines: list[str], skip: int, delim: str | None, cols: tuple[int, ...]) -> str | None:
    for i in range(skip, len(lines)):
        s = lines[i].split("#", 1)[0].strip()
        if not s:
            continue
        f = _split(s, delim)
        if len(f) <= max(cols):
            return f"line {i + 1}: {len(f)} columns, need at least {max(cols) + 1}"
        for c in cols:
            try:
                float(f[c])
            except ValueError:
                return f"line {i + 1}: cannot parse '{f[c][:30]}' as a number"
    return None


# ---------------------------------------------------------------- npy, tiff


@register(".npy")
def read_npy_cloud(data: bytes, path: Path) -> RawCloud:
    """Parse ``.npy`` bytes holding (N, 3) points or an organised (H, W, 3) grid."""
    arr = load_npy(data, path)
    if arr.ndim == 2 and arr.shape[1] == 3:
        return RawCloud(arr.astype(np.float64))
    if arr.ndim == 3 and arr.shape[2] == 3:
        h, w = arr.shape[:2]
        return RawCloud(arr.reshape(-1, 3).astype(np.float64), (h, w))
    raise InputError(f".npy cloud must have shape (N, 3) or (H, W, 3), got {arr.shape}", path)


@register(".tif", ".tiff")
def read_tiff_cloud(data: bytes, path: Path) -> RawCloud:
    """Parse an organised float (H, W, 3) XYZ TIFF; (0, 0, 0) and NaN cells are missing."""
    arr, bgr = decode_raster(data, path)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype.kind != "f":
        raise InputError(f"expected a float (H, W, 3) XYZ TIFF, got {arr.dtype} with shape {arr.shape}", path)
    if bgr:  # OpenCV fallback decoder reverses the stored channel order
        arr = arr[:, :, ::-1]
    h, w = arr.shape[:2]
    xyz = arr.reshape(-1, 3).astype(np.float64)
    xyz[(xyz == 0).all(axis=1)] = np.nan
    return RawCloud(xyz, (h, w))


# ---------------------------------------------------------------- public


def read_cloud(path: str | os.PathLike, *, scale_to_mm: float = 1.0) -> PointCloud:
    """Read a point cloud (format by suffix) into a :class:`~fusedge.types.PointCloud` in mm.

    Parameters
    ----------
    path : path-like
        ``.ply .pcd .xyz .txt .csv .npy .tif .tiff``.
    scale_to_mm : float > 0
        Factor from the file's unit to mm (1000 for a file in metres).

    Returns
    -------
    PointCloud
        ``points_mm`` (N, 3) finite float64; organised files (PCD with HEIGHT > 1, (H, W, 3)
        ``.npy``, XYZ TIFF) keep ``grid_shape`` (H, W) and ``grid_index`` (N,); a PLY with a
        per-point quality (``sigma_mm``, ``residual_mm``) keeps it in ``quality``, in mm (not
        scaled by ``scale_to_mm``: the property's name gives its unit).

    Raises
    ------
    InputError
        Unsupported suffix (lists the supported ones), missing/empty/truncated/malformed file,
        bad ``scale_to_mm``, "no valid points" when nothing finite is left.
    """
    p = Path(path)
    scale = positive_scale(scale_to_mm, "scale_to_mm")
    reader = reader_for(p)
    raw = reader(read_input_bytes(p), p)
    xyz = np.asarray(raw.xyz, dtype=np.float64).reshape(-1, 3)
    if scale != 1.0:
        with np.errstate(over="ignore", invalid="ignore"):
            xyz = xyz * scale
    fin = np.isfinite(xyz)
    if fin.all():  # fast path: a contiguous reduction, no per-row mask
        ok, n_ok = np.ones(len(xyz), dtype=bool), len(xyz)
    else:
        ok = fin[:, 0] & fin[:, 1] & fin[:, 2]
        n_ok = int(np.count_nonzero(ok))
    if n_ok == 0:
        held = f"all {len(xyz)} points are non-finite" if len(xyz) else "the file holds 0 points"
        raise InputError(f"no valid points ({held})", p)
    pts = xyz if n_ok == len(xyz) else xyz[ok]
    grid_index = np.flatnonzero(ok) if raw.grid_shape is not None else None
    quality = None if raw.quality is None else {k: (v if n_ok == len(xyz) else v[ok]) for k, v in raw.quality.items()}
    return PointCloud(points_mm=np.ascontiguousarray(pts), grid_shape=raw.grid_shape, grid_index=grid_index, source=str(p),
                      quality=quality)


def write_cloud_npy(path: str | os.PathLike, points_mm: np.ndarray) -> Path:
    """Write points as ``.npy`` float64, atomically.

    Parameters
    ----------
    path : path-like
        Output file (``.npy``).
    points_mm : ndarray of shape (N, 3) (finite), or organised (H, W, 3) with NaN for missing
        cells (e.g. ``cloud.grid_xyz()``), or a PointCloud (its ``points_mm``).

    Returns
    -------
    Path
        ``path``.
    """
    check_suffix(path, ".npy")
    pts = check_points(points_mm, "points_mm", allow_grid=True)
    with atomic_path(path, suffix=".npy") as tmp:
        np.save(tmp, pts, allow_pickle=False)
    return Path(path)
