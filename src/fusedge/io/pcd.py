"""PCD (Point Cloud Library) reading and writing, including ``binary_compressed`` (LZF).

Header keys used: ``FIELDS``, ``SIZE``, ``TYPE``, ``COUNT`` (default 1), ``WIDTH``, ``HEIGHT``
(default 1), ``POINTS`` (must equal WIDTH x HEIGHT), ``DATA`` (``ascii``, ``binary``,
``binary_compressed``). ``VERSION`` and ``VIEWPOINT`` are accepted and ignored (PCL does not
apply the viewpoint to the points either). ``HEIGHT > 1`` means an organised cloud: the reader
returns its grid so that :func:`fusedge.io.read_cloud` keeps ``grid_shape`` / ``grid_index``.

``binary_compressed`` layout (as PCL writes it): ``uint32 compressed_size``, ``uint32
uncompressed_size``, then an LZF stream whose output stores the fields one after the other
(all x, then all y, ...), each field ``SIZE x COUNT`` bytes per point. LZF (liblzf's format) is
decompressed here in pure Python (:func:`lzf_decompress`).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.io._atomic import atomic_path
from fusedge.io._registry import RawCloud, check_suffix, check_points, register

__all__ = ["read_pcd_xyz", "write_cloud_pcd", "lzf_decompress", "lzf_compress"]

_TYPES = {
    ("F", 4): "f4", ("F", 8): "f8",
    ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
    ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8",
}  # fmt: skip
_DATA_KINDS = ("ascii", "binary", "binary_compressed")


# ---------------------------------------------------------------- LZF


def lzf_decompress(src: bytes, out_len: int) -> bytes:
    """Decompress an LZF stream (liblzf format) that must expand to exactly ``out_len`` bytes.

    Raises ``ValueError`` on a malformed stream (run past the input, reference before the start
    of the output, output longer or shorter than ``out_len``).
    """
    out = bytearray()
    i, n = 0, len(src)
    olen = 0  # len(out), kept by hand (faster than calling len)
    while i < n:
        ctrl = src[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            j = i + ctrl + 1
            if j > n:
                raise ValueError("LZF literal run past the end of the input")
            out += src[i:j]
            olen += j - i
            i = j
        else:  # back reference: length (ctrl >> 5) + 2, offset ((ctrl & 31) << 8 | next) + 1
            length = ctrl >> 5
            if length == 7:
                if i >= n:
                    raise ValueError("LZF back reference past the end of the input")
                length += src[i]
                i += 1
            if i >= n:
                raise ValueError("LZF back reference past the end of the input")
            back = ((ctrl & 0x1F) << 8) + src[i] + 1
            i += 1
            length += 2
            start = olen - back
            if start < 0:
                raise ValueError("LZF back reference before the start of the output")
            if back >= length:
                out += out[start : start + length]
            else:  # overlapping copy = the last `back` bytes repeated
                out += (out[start:] * (length // back + 1))[:length]
            olen += length
        if olen > out_len:
            raise ValueError(f"LZF output longer than the declared {out_len} bytes")
    if olen != out_len:
        raise ValueError(f"LZF output is {olen} bytes, header declares {out_len}")
    return bytes(out)


def lzf_compress(src: bytes) -> bytes:
    """Compress ``src`` into an LZF stream (greedy, 3-byte hash; pure Python, ~1 MB/s)."""
    n = len(src)
    out = bytearray()
    table: dict[bytes, int] = {}
    lit = 0  # start of the pending literal run
    i = 0

    def flush(a: int, b: int) -> None:
        while a < b:
            m = min(32, b - a)
            out.append(m - 1)
            out.extend(src[a : a + m])
            a += m

    while i + 2 < n:
        key = src[i : i + 3]
        ref = table.get(key)
        table[key] = i
        if ref is not None and i - ref - 1 < 8192:
            off = i - ref - 1
            maxlen = min(264, n - i)
            length = 3
            while length < maxlen and src[ref + length] == src[i + length]:
                length += 1
            flush(lit, i)
            code = length - 2
            if code < 7:
                out.append((code << 5) | (off >> 8))
            else:
                out.append((7 << 5) | (off >> 8))
                out.append(code - 7)
            out.append(off & 0xFF)
            i += length
            lit = i
        else:
            i += 1
    flush(lit, n)
    return bytes(out)


# ---------------------------------------------------------------- reading


def _parse_header(data: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    """Return the header keys (upper case) -> value tokens, and the body offset."""
    hdr: dict[str, list[str]] = {}
    pos = 0
    while True:
        nl = data.find(b"\n", pos)
        end = len(data) if nl < 0 else nl
        line = data[pos:end].decode("latin-1").strip()
        pos = end + 1
        if line and not line.startswith("#"):
            tok = line.split()
            key = tok[0].upper()
            if key not in ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"):
                raise InputError(f"not a PCD file or bad header line '{line[:60]}'", path)
            hdr[key] = tok[1:]
            if key == "DATA":
                return hdr, min(pos, len(data))
        if nl < 0:
            raise InputError("PCD header has no DATA line", path)


def _ints(hdr: dict[str, list[str]], key: str, path: Path, default: list[int] | None = None) -> list[int]:
    if key not in hdr:
        if default is None:
            raise InputError(f"PCD header has no {key} line", path)
        return default
    try:
        vals = [int(v) for v in hdr[key]]
    except ValueError:
        raise InputError(f"PCD header: {key} must be integers, got {' '.join(hdr[key])}", path) from None
    if any(v < 0 for v in vals):
        raise InputError(f"PCD header: negative {key}", path)
    return vals


def _one(vals: list[int], key: str, path: Path) -> int:
    if len(vals) != 1:
        raise InputError(f"PCD header: {key} needs one value", path)
    return vals[0]


@register(".pcd")
def read_pcd_xyz(data: bytes, path: Path) -> RawCloud:
    """Parse a PCD file's bytes; return x, y, z of every point as stored (float64, NaN kept).

    Returns
    -------
    RawCloud
        ``xyz`` (WIDTH*HEIGHT, 3) float64 in the file's unit; ``grid_shape`` (HEIGHT, WIDTH)
        when HEIGHT > 1.
    """
    hdr, off = _parse_header(data, path)
    names = hdr.get("FIELDS", [])
    if not names:
        raise InputError("PCD header has no FIELDS", path)
    nf = len(names)
    sizes = _ints(hdr, "SIZE", path)
    counts = _ints(hdr, "COUNT", path, default=[1] * nf)
    types = [t.upper() for t in hdr.get("TYPE", [])]
    if not (len(sizes) == len(types) == len(counts) == nf):
        raise InputError(f"PCD header: FIELDS/SIZE/TYPE/COUNT lengths differ ({nf}/{len(sizes)}/{len(types)}/{len(counts)})", path)
    codes = []
    for name, t, s in zip(names, types, sizes):
        if (t, s) not in _TYPES:
            raise InputError(f"PCD header: field '{name}' has unsupported TYPE {t} SIZE {s}", path)
        codes.append(_TYPES[(t, s)])
    width = _one(_ints(hdr, "WIDTH", path), "WIDTH", path)
    height = _one(_ints(hdr, "HEIGHT", path, default=[1]), "HEIGHT", path)
    npts = _one(_ints(hdr, "POINTS", path, default=[width * height]), "POINTS", path)
    if npts != width * height:
        raise InputError(f"PCD header: POINTS {npts} != WIDTH {width} x HEIGHT {height}", path)
    kind = hdr["DATA"][0].lower() if hdr["DATA"] else ""
    if kind not in _DATA_KINDS:
        raise InputError(f"PCD header: unknown DATA '{kind}' (expected one of {', '.join(_DATA_KINDS)})", path)
    idx = []
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise InputError(f"PCD file has no '{axis}' field", path)
        i = names.index(axis)
        if counts[i] != 1:
            raise InputError(f"PCD field '{axis}' has COUNT {counts[i]}, expected 1", path)
        idx.append(i)

    if kind == "ascii":
        xyz = _read_ascii(data[off:], npts, counts, codes, idx, path)
    elif kind == "binary":
        dt = np.dtype([(f"f{i}", "<" + c, (n,)) if n != 1 else (f"f{i}", "<" + c) for i, (c, n) in enumerate(zip(codes, counts))])
        avail = len(data) - off
        if dt.itemsize == 0 or avail < npts * dt.itemsize:
            held = avail // dt.itemsize if dt.itemsize else 0
            raise InputError(f"truncated: header says {npts} points, file holds {held}", path)
        if len(set(codes)) == 1 and set(counts) == {1}:  # one scalar type: a plain (N, k) array
            flat = np.frombuffer(data, dtype="<" + codes[0], count=npts * nf, offset=off).reshape(npts, nf)
            cols = slice(idx[0], idx[0] + 3) if idx == list(range(idx[0], idx[0] + 3)) else idx
            xyz = flat[:, cols].astype(np.float64)
        else:
            rows = np.frombuffer(data, dtype=dt, count=npts, offset=off)
            xyz = np.stack([rows[f"f{i}"].astype(np.float64) for i in idx], axis=1) if npts else np.empty((0, 3))
    else:
        field_bytes = [s * n for s, n in zip(sizes, counts)]
        need = npts * sum(field_bytes)
        if len(data) - off < 8:
            raise InputError("truncated: binary_compressed PCD has no size words", path)
        csize, usize = struct.unpack_from("<II", data, off)
        off += 8
        if usize != need:
            raise InputError(f"PCD binary_compressed: uncompressed size {usize} bytes, expected {need} for {npts} points", path)
        if len(data) - off < csize:
            raise InputError(f"truncated: compressed block of {csize} bytes, file holds {len(data) - off}", path)
        try:
            raw = lzf_decompress(data[off : off + csize], usize)
        except ValueError as e:
            raise InputError(f"PCD binary_compressed: {e}", path) from None
        starts = np.concatenate([[0], np.cumsum(field_bytes)[:-1]]) * npts
        xyz = np.empty((npts, 3), dtype=np.float64)
        for j, i in enumerate(idx):
            xyz[:, j] = np.frombuffer(raw, dtype="<" + codes[i], count=npts, offset=int(starts[i]))
    return RawCloud(xyz, (height, width) if height > 1 else None)


def _read_ascii(body: bytes, npts: int, counts: list[int], codes: list[str], idx: list[int], path: Path) -> np.ndarray:
    lines = [ln for ln in body.splitlines() if ln.strip()]
    if len(lines) < npts:
        raise InputError(f"truncated: header says {npts} points, file holds {len(lines)}", path)
    rows = lines[:npts]
    k = sum(counts)
    toks = b" ".join(rows).split()
    if len(toks) != npts * k:
        for r, ln in enumerate(rows):
            if len(ln.split()) != k:
                raise InputError(f"PCD point {r}: {len(ln.split())} values, header declares {k}", path)
    col = np.concatenate([[0], np.cumsum(counts)[:-1]])
    try:
        cols = [np.array(toks[int(col[i]) :: k], dtype=np.bytes_).astype(np.float64) for i in idx]
        # F 4 fields are float32 (as PCL reads them): round the text to it
        cols = [c.astype(np.float32).astype(np.float64) if codes[i] == "f4" else c for c, i in zip(cols, idx)]
    except ValueError as e:
        raise InputError(f"PCD ascii data: {e}", path) from None
    return np.stack(cols, axis=1) if npts else np.empty((0, 3))


# ---------------------------------------------------------------- writing


def write_cloud_pcd(path: str | os.PathLike, points_mm: np.ndarray, *, data: str = "binary", dtype=np.float64) -> Path:
    """Write points as a PCD v0.7 file (fields x y z), atomically.

    Parameters
    ----------
    path : path-like
        Output file (``.pcd``).
    points_mm : ndarray of shape (N, 3), or organised (H, W, 3) with NaN for missing cells
        Coordinates in mm. An (H, W, 3) array is written organised (WIDTH W, HEIGHT H).
    data : {"binary", "ascii", "binary_compressed"}
        PCD DATA kind. ``binary_compressed`` runs the pure-Python LZF compressor (~1 MB/s).
    dtype : float64 or float32
        Stored type of x, y, z. float64 (default) is exact; PCL's typed loaders
        (``pcl::PointXYZ``) need float32.

    Returns
    -------
    Path
        ``path``.
    """
    check_suffix(path, ".pcd")
    pts = check_points(points_mm, "points_mm", allow_grid=True)
    if data not in _DATA_KINDS:
        raise InputError(f"data must be one of {', '.join(_DATA_KINDS)}, got '{data}'", "data")
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise InputError(f"dtype must be float32 or float64, got {dt}", "dtype")
    h, w = (pts.shape[0], pts.shape[1]) if pts.ndim == 3 else (1, pts.shape[0])
    flat = np.ascontiguousarray(pts.reshape(-1, 3), dtype=dt.newbyteorder("<"))
    s = dt.itemsize
    header = (
        "# .PCD v0.7 - Point Cloud Data file format (written by fusedge; units: mm)\n"
        f"VERSION 0.7\nFIELDS x y z\nSIZE {s} {s} {s}\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {h * w}\nDATA {data}\n"
    ).encode("ascii")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            if data == "ascii":
                np.savetxt(f, flat, fmt="%.17g" if s == 8 else "%.9g")
            elif data == "binary":
                f.write(flat.tobytes())
            else:
                soa = np.ascontiguousarray(flat.T).tobytes()
                comp = lzf_compress(soa)
                f.write(struct.pack("<II", len(comp), len(soa)))
                f.write(comp)
    return Path(path)
