"""Fuzzing the readers: damaged files must give an InputError naming the file, nothing else.

A seeded byte-flipper / truncator runs over one valid file of every format; a few hypothesis
cases (derandomized, so the run is deterministic) add arbitrary bodies and headers. A reader may
also succeed on a damaged file (a flipped digit is still a number): then its result must satisfy
the reader's contract (finite float64 (N, 3) points, a consistent grid, a non-empty image).
"""

from __future__ import annotations

import io
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
import tifffile
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fusedge.errors import InputError
from fusedge.io import read_cloud, read_image, read_range_image, write_cloud_npy, write_cloud_pcd, write_cloud_ply, write_image
from fusedge.io.pcd import lzf_compress, lzf_decompress
from fusedge.types import PointCloud

N_MUTATIONS = 24  # per file; 13 files -> ~310 cases, a few seconds
HYP = settings(max_examples=40, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _check_cloud(c: PointCloud) -> None:
    assert isinstance(c, PointCloud)
    p = c.points_mm
    assert p.dtype == np.float64 and p.ndim == 2 and p.shape[1] == 3 and len(p) > 0
    assert np.isfinite(p).all()
    if c.grid_shape is not None:
        h, w = c.grid_shape
        gi = c.grid_index
        assert gi.shape == (len(p),) and (np.diff(gi) > 0).all() and gi[0] >= 0 and gi[-1] < h * w


def _check_image(a: np.ndarray) -> None:
    assert isinstance(a, np.ndarray) and a.ndim == 2 and a.size > 0


def _check_range(a: np.ndarray) -> None:
    _check_image(a)
    assert a.dtype == np.float64 and np.isfinite(a).any()


def _valid_files(d: Path) -> dict[str, tuple[bytes, str, object]]:
    """name -> (bytes, suffix, read function)"""
    rng = np.random.default_rng(99)
    pts = rng.normal(size=(40, 3)) * 20
    grid = pts[:36].reshape(6, 6, 3).copy()
    grid[2, 3] = np.nan
    write_cloud_ply(d / "a.ply", pts, binary=False)
    write_cloud_ply(d / "b.ply", pts)
    mesh = trimesh.creation.icosphere(subdivisions=1)
    (d / "m.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
    write_cloud_pcd(d / "a.pcd", pts, data="ascii")
    write_cloud_pcd(d / "b.pcd", grid, data="binary", dtype=np.float32)
    write_cloud_pcd(d / "c.pcd", grid, data="binary_compressed", dtype=np.float32)
    (d / "a.csv").write_text("# export\nx,y,z,i\n" + "".join(f"{x!r},{y!r},{z!r},1\n" for x, y, z in pts.tolist()))
    write_cloud_npy(d / "a.npy", grid)
    write_image(d / "g.png", rng.integers(0, 65535, size=(12, 10)).astype(np.uint16))
    write_image(d / "c.png", rng.integers(0, 255, size=(8, 9, 3)).astype(np.uint8))
    write_image(d / "f.tif", rng.normal(size=(9, 7)).astype(np.float32))
    tifffile.imwrite(d / "x.tiff", grid.astype(np.float32), photometric="rgb")
    write_image(d / "r.png", rng.integers(1, 4000, size=(10, 10)).astype(np.uint16))
    range_reader = lambda p: read_range_image(p, depth_scale_mm_per_count=0.2)  # noqa: E731
    readers = {
        "a.ply": read_cloud, "b.ply": read_cloud, "m.ply": read_cloud, "a.pcd": read_cloud,
        "b.pcd": read_cloud, "c.pcd": read_cloud, "a.csv": read_cloud, "a.npy": read_cloud,
        "x.tiff": read_cloud, "g.png": read_image, "c.png": read_image, "f.tif": read_image,
        "r.png": range_reader,
    }  # fmt: skip
    return {n: ((d / n).read_bytes(), Path(n).suffix, f) for n, f in readers.items()}


def _mutate(blob: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(blob)
    kind = rng.integers(0, 5)
    if kind == 0:  # flip a few bytes anywhere
        for i in rng.integers(0, len(b), size=rng.integers(1, 9)):
            b[i] = int(rng.integers(0, 256))
    elif kind == 1:  # flip bytes in the header region, where parsers branch
        for i in rng.integers(0, min(len(b), 300), size=rng.integers(1, 4)):
            b[i] = int(rng.integers(0, 256))
    elif kind == 2:  # truncate
        del b[int(rng.integers(0, len(b))) :]
    elif kind == 3:  # cut a chunk out of the middle
        i = int(rng.integers(0, len(b)))
        del b[i : i + int(rng.integers(1, 64))]
    else:  # replace a digit in the header by a large number (counts, sizes)
        head = bytes(b[:300])
        pos = [i for i, c in enumerate(head) if 48 <= c <= 57]
        if pos:
            i = pos[int(rng.integers(0, len(pos)))]
            b[i : i + 1] = str(int(rng.integers(10, 10**10))).encode()
    return bytes(b)


def _run(read, path: Path, check) -> str | None:
    """None if the reader behaved; else a description of what went wrong."""
    try:
        out = read(path)
    except InputError as e:
        return None if str(path) in str(e) else f"InputError without the file name: {e}"
    except Exception as e:  # anything else is a bug
        return f"{type(e).__name__}: {e}"
    try:
        check(out)
    except AssertionError:
        return f"accepted a damaged file and returned an invalid result: {out!r}"[:300]
    return None


@pytest.mark.parametrize("name", ["a.ply", "b.ply", "m.ply", "a.pcd", "b.pcd", "c.pcd", "a.csv", "a.npy", "x.tiff", "g.png", "c.png", "f.tif", "r.png"])
def test_byte_flips_and_truncations_give_only_input_errors(tmp_path, name):
    files = _valid_files(tmp_path)
    blob, suffix, read = files[name]
    check = _check_cloud if read is read_cloud else (_check_image if read is read_image else _check_range)
    assert _run(read, tmp_path / name, check) is None  # the original is valid
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # stable seed per file
    bad = []
    for k in range(N_MUTATIONS):
        p = tmp_path / f"mut{k}{suffix}"
        p.write_bytes(_mutate(blob, rng))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tifffile warns about the damage it meets
            err = _run(read, p, check)
        if err:
            bad.append(f"mutation {k}: {err}")
    assert not bad, "\n".join(bad)


# ------------------------------------------------------------------------------------- hypothesis

_PLY_HEAD = b"ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty float x\nproperty float y\nproperty float z\nproperty list uchar int idx\nend_header\n"


@HYP
@given(n=st.integers(0, 5), body=st.binary(max_size=120))
def test_hyp_ply_arbitrary_binary_body(tmp_path, n, body):
    p = tmp_path / "h.ply"
    p.write_bytes(_PLY_HEAD % n + body)
    assert _run(read_cloud, p, _check_cloud) is None


@HYP
@given(text=st.text(alphabet="0123456789.-+eE,; \t#\nxyzna", max_size=200))
def test_hyp_xyz_arbitrary_text(tmp_path, text):
    p = tmp_path / "h.xyz"
    p.write_text(text)
    if p.stat().st_size == 0:
        p.write_text("#")
    assert _run(read_cloud, p, _check_cloud) is None


@HYP
@given(
    width=st.integers(-2, 2**33),
    height=st.integers(-2, 5),
    size=st.sampled_from(["4", "8", "2", "0", "x"]),
    typ=st.sampled_from(["F", "U", "I", "Q"]),
    count=st.sampled_from(["1", "2", "0", "-1"]),
    data=st.sampled_from(["ascii", "binary", "binary_compressed", "lzma"]),
    body=st.binary(max_size=64),
)
def test_hyp_pcd_header_values(tmp_path, width, height, size, typ, count, data, body):
    head = (
        f"VERSION 0.7\nFIELDS x y z\nSIZE {size} {size} {size}\nTYPE {typ} {typ} {typ}\nCOUNT {count} 1 1\n"
        f"WIDTH {width}\nHEIGHT {height}\nPOINTS {max(width, 0) * max(height, 0)}\nDATA {data}\n"
    ).encode()
    p = tmp_path / "h.pcd"
    p.write_bytes(head + body)
    assert _run(read_cloud, p, _check_cloud) is None


@HYP
@given(blob=st.binary(max_size=300), n=st.integers(0, 2000))
def test_hyp_lzf_arbitrary_stream_and_round_trip(blob, n):
    try:
        out = lzf_decompress(blob, n)
        assert len(out) == n
    except ValueError:
        pass  # the only failure lzf_decompress may report
    assert lzf_decompress(lzf_compress(blob), len(blob)) == blob


@HYP
@given(blob=st.binary(min_size=1, max_size=200))
def test_hyp_npy_header_damage(tmp_path, blob):
    buf = io.BytesIO()
    np.save(buf, np.ones((3, 3)))
    good = buf.getvalue()
    p = tmp_path / "h.npy"
    p.write_bytes(good[:10] + blob + good[10 + len(blob) :])
    assert _run(read_cloud, p, _check_cloud) is None
    p.write_bytes(good[: 10 + len(blob) % 118])
    assert _run(read_cloud, p, _check_cloud) is None


def test_lzf_compressed_pcd_with_lying_sizes(tmp_path):
    head = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n"
    soa = np.arange(6, dtype="<f4").tobytes()
    comp = lzf_compress(soa)
    p = tmp_path / "l.pcd"
    for csize, usize, msg in [(len(comp) + 5, 24, "truncated: compressed block"), (len(comp), 25, "uncompressed size 25"), (len(comp) - 1, 24, "LZF")]:
        p.write_bytes(head + struct.pack("<II", csize, usize) + comp)
        with pytest.raises(InputError, match=msg):
            read_cloud(p)
    p.write_bytes(head + struct.pack("<II", len(comp), 24) + comp)
    np.testing.assert_array_equal(read_cloud(p).points_mm, np.arange(6.0).reshape(3, 2).T)  # exact: SoA layout
