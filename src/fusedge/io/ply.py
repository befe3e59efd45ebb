"""PLY (Stanford polygon format) reading of vertex coordinates, and writing of point clouds.

Reads ``ascii``, ``binary_little_endian`` and ``binary_big_endian`` files. The ``x``, ``y``, ``z``
properties of the ``vertex`` element are used, and the first of :data:`QUALITY_PROPERTIES`
(a per-point quality: ``sigma_mm`` of ``fusedge reconstruct fringe``, ``residual_mm`` of
``fusedge reconstruct laser``) when the vertex element has it; they may have any PLY scalar type.
Other vertex properties are ignored; list properties (in the vertex element or in other elements such
as ``face``) are skipped row by row. Elements after ``vertex`` are not read at all.

Binary vertex data without list properties is read with one ``np.frombuffer`` over a structured
dtype (a 0.6 M-vertex double file in ~10-20 ms); a vertex element with list properties falls back
to a per-row loop (correct, slower).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.io._atomic import atomic_path
from fusedge.io._registry import RawCloud, check_suffix, check_points, register

__all__ = ["read_ply_xyz", "write_cloud_ply", "PLY_SCALAR_TYPES", "QUALITY_PROPERTIES"]

#: Per-point quality properties read with the coordinates (the first one a file has), in mm:
#: a depth standard deviation, and a residual against a fitted surface.
QUALITY_PROPERTIES = ("sigma_mm", "residual_mm")

#: PLY scalar type names (both spellings) -> numpy type code (without byte order).
PLY_SCALAR_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}  # fmt: skip

_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass(frozen=True)
class _Prop:
    name: str
    code: str  # numpy type code of the value (items, for a list)
    count_code: str | None = None  # numpy type code of the list count; None for a scalar


@dataclass(frozen=True)
class _Element:
    name: str
    count: int
    props: tuple[_Prop, ...]

    @property
    def has_lists(self) -> bool:
        return any(p.count_code is not None for p in self.props)


def _parse_header(data: bytes, path: Path) -> tuple[str | None, list[_Element], int]:
    """Return (byte order or None for ascii, elements, offset of the body)."""
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise InputError("not a PLY file (does not start with 'ply')", path)
    pos = data.find(b"\nend_header")
    if pos < 0:
        raise InputError("PLY header has no 'end_header' line", path)
    body = pos + len(b"\nend_header")
    while body < len(data) and data[body : body + 1] in (b" ", b"\t", b"\r"):
        body += 1
    if body < len(data):
        if data[body : body + 1] != b"\n":
            raise InputError("PLY header: 'end_header' is not followed by a line break", path)
        body += 1
    lines = data[:pos].decode("latin-1").splitlines()[1:]
    byte_order: str | None = ""
    elements: list[tuple[str, int, list[_Prop]]] = []
    for raw in lines:
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        key = tok[0]
        if key == "format":
            if len(tok) < 2 or tok[1] not in _FORMATS:
                raise InputError(f"PLY header: unknown format line '{raw.strip()}'", path)
            byte_order = _FORMATS[tok[1]]
        elif key == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise InputError(f"PLY header: bad element line '{raw.strip()}'", path)
            elements.append((tok[1], int(tok[2]), []))
        elif key == "property":
            if not elements:
                raise InputError("PLY header: property before any element", path)
            if len(tok) == 3 and tok[1] in PLY_SCALAR_TYPES:
                prop = _Prop(tok[2], PLY_SCALAR_TYPES[tok[1]])
            elif len(tok) == 5 and tok[1] == "list" and tok[2] in PLY_SCALAR_TYPES and tok[3] in PLY_SCALAR_TYPES:
                if PLY_SCALAR_TYPES[tok[2]][0] == "f":
                    raise InputError(f"PLY header: list count of float type in '{raw.strip()}'", path)
                prop = _Prop(tok[4], PLY_SCALAR_TYPES[tok[3]], PLY_SCALAR_TYPES[tok[2]])
            else:
                raise InputError(f"PLY header: bad property line '{raw.strip()}'", path)
            elements[-1][2].append(prop)
        else:
            raise InputError(f"PLY header: unknown line '{raw.strip()[:60]}'", path)
    if byte_order == "":
        raise InputError("PLY header has no 'format' line", path)
    return byte_order, [_Element(n, c, tuple(p)) for n, c, p in elements], body


def _vertex_layout(elements: list[_Element], path: Path) -> tuple[int, list[int]]:
    """Index of the vertex element and the property indices of x, y, z in it, then that of the first
    scalar :data:`QUALITY_PROPERTIES` it has, if any."""
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise InputError("PLY file has no 'vertex' element", path)
    iv = names.index("vertex")
    props = elements[iv].props
    pnames = [p.name for p in props]
    idx = []
    for axis in ("x", "y", "z"):
        if axis not in pnames:
            raise InputError(f"PLY vertex element has no '{axis}' property", path)
        i = pnames.index(axis)
        if props[i].count_code is not None:
            raise InputError(f"PLY vertex property '{axis}' is a list", path)
        idx.append(i)
    q = next((pnames.index(n) for n in QUALITY_PROPERTIES if n in pnames
              and props[pnames.index(n)].count_code is None), None)
    return iv, idx + ([] if q is None else [q])


def _truncated(n_declared: int, n_held: int, path: Path) -> InputError:
    return InputError(f"truncated: header says {n_declared} vertices, file holds {n_held}", path)


# ---------------------------------------------------------------- binary


def _skip_rows_binary(data: bytes, off: int, el: _Element, bo: str, path: Path) -> tuple[int, list[int]]:
    """Walk ``el.count`` rows of an element with list properties from ``off``.

    Returns the end offset and, per row, the start offset (used to gather vertex values).
    """
    n = len(data)
    plan = []  # (scalar size) or (count struct format, count size, item size)
    for p in el.props:
        if p.count_code is None:
            plan.append((int(p.code[1]), None, 0))
        else:
            plan.append((int(p.count_code[1]), struct.Struct(bo + _STRUCT[p.count_code]), int(p.code[1])))
    starts = []
    for _ in range(el.count):
        if off >= n:
            break
        starts.append(off)
        for size, cfmt, isize in plan:
            if cfmt is None:
                off += size
            else:
                if off + size > n:
                    off = n + 1
                    break
                c = cfmt.unpack_from(data, off)[0]
                if c < 0:
                    raise InputError(f"PLY element '{el.name}': negative list count {c}", path)
                off += size + c * isize
        if off > n:
            starts.pop()
            break
    return off, starts


_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


def _read_binary(data: bytes, off: int, elements: list[_Element], bo: str, path: Path) -> np.ndarray:
    iv, idx = _vertex_layout(elements, path)
    for el in elements[:iv]:
        if el.has_lists:
            end, starts = _skip_rows_binary(data, off, el, bo, path)
            if len(starts) < el.count:
                raise InputError(f"truncated in element '{el.name}' before the vertices", path)
            off = end
        else:
            off += el.count * sum(int(p.code[1]) for p in el.props)
            if off > len(data):
                raise InputError(f"truncated in element '{el.name}' before the vertices", path)
    vert = elements[iv]
    if not vert.has_lists:
        dt = np.dtype([(f"f{i}", bo + p.code) for i, p in enumerate(vert.props)])
        avail = len(data) - off
        if dt.itemsize == 0:
            raise InputError("PLY vertex element has no properties", path)
        if avail < vert.count * dt.itemsize:
            raise _truncated(vert.count, max(avail, 0) // dt.itemsize, path)
        codes = {p.code for p in vert.props}
        if len(codes) == 1:  # one scalar type (the usual case): a plain (N, k) array, one copy
            k = len(vert.props)
            flat = np.frombuffer(data, dtype=bo + codes.pop(), count=vert.count * k, offset=off).reshape(vert.count, k)
            n = len(idx)
            cols = slice(idx[0], idx[0] + n) if idx == list(range(idx[0], idx[0] + n)) else idx
            return flat[:, cols].astype(np.float64)
        rows = np.frombuffer(data, dtype=dt, count=vert.count, offset=off)
        xyz = np.empty((vert.count, len(idx)), dtype=np.float64)
        for j, i in enumerate(idx):
            xyz[:, j] = rows[f"f{i}"]
        return xyz
    # vertex element with list properties: walk the rows, then gather x, y, z
    _, starts = _skip_rows_binary(data, off, vert, bo, path)
    if len(starts) < vert.count:
        raise _truncated(vert.count, len(starts), path)
    xyz = np.empty((vert.count, len(idx)), dtype=np.float64)
    for j, i in enumerate(idx):
        # offset of property i inside a row = sum of sizes of the scalar props before it, plus
        # the lists before it, whose lengths vary: recompute per row.
        fmt = struct.Struct(bo + _STRUCT[vert.props[i].code])
        for r, start in enumerate(starts):
            o = start
            for p in vert.props[:i]:
                if p.count_code is None:
                    o += int(p.code[1])
                else:
                    c = struct.unpack_from(bo + _STRUCT[p.count_code], data, o)[0]
                    o += int(p.count_code[1]) + c * int(p.code[1])
            xyz[r, j] = fmt.unpack_from(data, o)[0]
    return xyz


# ---------------------------------------------------------------- ascii


def _as_declared(values, code: str):
    """Ascii values of a ``float`` property are rounded to float32, as a binary file of the same
    header would hold them (and as trimesh, PCL and Open3D read them)."""
    return values.astype(np.float32).astype(np.float64) if code == "f4" else values


def _read_ascii(data: bytes, off: int, elements: list[_Element], path: Path) -> np.ndarray:
    iv, idx = _vertex_layout(elements, path)
    # PLY ascii: one element instance per line. Blank lines are tolerated.
    lines = [ln for ln in data[off:].splitlines() if ln.strip()]
    first = sum(el.count for el in elements[:iv])
    if first > len(lines):
        raise InputError(f"truncated in element '{elements[iv - 1].name}' before the vertices", path)
    vert = elements[iv]
    rows = lines[first : first + vert.count]
    if len(rows) < vert.count:
        raise _truncated(vert.count, len(rows), path)
    k = len(vert.props)
    if not vert.has_lists:
        toks = b" ".join(rows).split()
        if len(toks) != vert.count * k:
            for r, ln in enumerate(rows):
                if len(ln.split()) != k:
                    raise InputError(f"PLY vertex {r}: {len(ln.split())} values, header declares {k}", path)
        try:
            cols = [_as_declared(np.array(toks[i::k], dtype=np.bytes_).astype(np.float64), vert.props[i].code) for i in idx]
        except ValueError as e:
            raise InputError(f"PLY ascii vertex data: {e}", path) from None
        return np.stack(cols, axis=1) if vert.count else np.empty((0, len(idx)))
    xyz = np.empty((vert.count, len(idx)), dtype=np.float64)
    for r, ln in enumerate(rows):
        tok = ln.split()
        t = 0
        vals = []
        try:
            for p in vert.props:
                if p.count_code is None:
                    vals.append(tok[t])
                    t += 1
                else:
                    c = int(tok[t])
                    if c < 0:
                        raise ValueError(f"negative list count {c}")
                    vals.append(None)
                    t += 1 + c
            if t != len(tok):
                raise ValueError(f"{len(tok)} values, header declares {t}")
            xyz[r] = [_as_declared(np.float64(vals[i]), vert.props[i].code) for i in idx]
        except (ValueError, IndexError) as e:
            raise InputError(f"PLY vertex {r}: {e or 'too few values'}", path) from None
    return xyz


@register(".ply")
def read_ply_xyz(data: bytes, path: Path) -> RawCloud:
    """Parse a PLY file's bytes; return the vertex coordinates as stored (float64).

    Parameters
    ----------
    data : bytes
        The whole file.
    path : Path
        For messages.

    Returns
    -------
    RawCloud
        ``xyz`` (N, 3) float64 in the file's unit; never organised. ``quality`` ``{name: (N,)}``
        float64 with the first of :data:`QUALITY_PROPERTIES` the vertices have, else None.
    """
    byte_order, elements, off = _parse_header(data, path)
    if byte_order is None:
        cols = _read_ascii(data, off, elements, path)
    else:
        cols = _read_binary(data, off, elements, byte_order, path)
    if cols.shape[1] == 3:
        return RawCloud(cols)
    iv, idx = _vertex_layout(elements, path)  # (the 4th column: the property it found)
    name = elements[iv].props[idx[3]].name
    return RawCloud(np.ascontiguousarray(cols[:, :3]), quality={name: np.ascontiguousarray(cols[:, 3])})


def write_cloud_ply(path: str | os.PathLike, points_mm: np.ndarray, *, binary: bool = True, dtype=np.float64,
                    comment: str = "written by fusedge; units: mm", scalars: dict | None = None) -> Path:
    """Write points as a PLY vertex list, atomically.

    Parameters
    ----------
    path : path-like
        Output file (``.ply``).
    points_mm : ndarray of shape (N, 3) or PointCloud
        Finite coordinates in mm.
    binary : bool
        True: ``binary_little_endian`` with ``double x, y, z`` (exact). False: ``ascii`` with 17
        significant digits (also exact on reading back).
    dtype : numpy.float64 or numpy.float32
        Binary only: ``double`` (exact) or ``float`` (half the size; ~0.1 um at 1 m).
    comment : str
        The header's comment line.
    scalars : dict {name: (N,) array}, optional
        Binary only: extra ``float`` vertex properties after x, y, z (e.g. a per-point quality);
        readers that know only x, y, z skip them.

    Returns
    -------
    Path
        ``path``.
    """
    check_suffix(path, ".ply")
    pts = check_points(points_mm, "points_mm")
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float64), np.dtype(np.float32)):
        raise InputError(f"dtype must be float64 or float32, got {dt}", "dtype")
    kind = "double" if dt == np.float64 or not binary else "float"
    header = (
        "ply\n"
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0\n"
        f"comment {comment}\n"
        f"element vertex {pts.shape[0]}\n"
        f"property {kind} x\nproperty {kind} y\nproperty {kind} z\n"
        + "".join(f"property float {name}\n" for name in (scalars or {}))
        + "end_header\n"
    ).encode("ascii")
    if scalars:
        if not binary:
            raise InputError("extra vertex properties are written in binary PLY only", "scalars")
        for name, v in scalars.items():
            if not str(name).isidentifier() or np.shape(v) != (pts.shape[0],):
                raise InputError(f"scalar {name!r} must be a name and one value per point", "scalars")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            if binary and scalars:
                rec = np.empty(pts.shape[0], dtype=[("xyz", dt.newbyteorder("<"), 3)]
                               + [(str(n), "<f4") for n in scalars])
                rec["xyz"] = pts
                for name, v in scalars.items():
                    rec[str(name)] = v
                rec.tofile(f)  # straight from the array: no bytes copy of the whole cloud
            elif binary:
                np.ascontiguousarray(pts, dtype=dt.newbyteorder("<")).tofile(f)
            else:
                np.savetxt(f, pts, fmt="%.17g")
    return Path(path)
