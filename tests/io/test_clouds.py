"""Point-cloud readers and writers: PLY, PCD, XYZ text, NPY, XYZ TIFF.

Oracles: the exact coordinates the test itself wrote (with its own small PLY/PCD encoders, not the
library's writers), trimesh's PLY loader, and for the real PCL files the depth TIFF they were made
from (back-projection with the intrinsics stated in SOURCE.md).
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
import tifffile
import trimesh

from fusedge.errors import InputError
from fusedge.io import read_cloud, write_cloud_npy, write_cloud_pcd, write_cloud_ply
from fusedge.io.pcd import lzf_compress, lzf_decompress

FRAME = "frame_20121214T142255.814212"

# PLY type name -> (numpy code, value range used for test coordinates)
PLY_TYPES = {
    "char": ("i1", (-120, 120)), "int8": ("i1", (-120, 120)),
    "uchar": ("u1", (0, 250)), "uint8": ("u1", (0, 250)),
    "short": ("i2", (-30000, 30000)), "int16": ("i2", (-30000, 30000)),
    "ushort": ("u2", (0, 65000)), "uint16": ("u2", (0, 65000)),
    "int": ("i4", (-2_000_000_000, 2_000_000_000)), "int32": ("i4", (-2_000_000_000, 2_000_000_000)),
    "uint": ("u4", (0, 4_000_000_000)), "uint32": ("u4", (0, 4_000_000_000)),
    "float": ("f4", None), "float32": ("f4", None),
    "double": ("f8", None), "float64": ("f8", None),
}  # fmt: skip


def _coords(code: str, rng: np.random.Generator, n: int, lim) -> np.ndarray:
    if code[0] == "f":
        return (rng.normal(size=(n, 3)) * 123.456).astype(code)
    return rng.integers(lim[0], lim[1], size=(n, 3)).astype(code)


def _ply_bytes(xyz, tname, fmt, *, extra=True, faces=None, vertex_list=False, faces_first=False) -> bytes:
    """An independent little PLY encoder: vertex props [nx?] x y z [red] [list idx], faces."""
    code = PLY_TYPES[tname][0]
    bo = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}[fmt]
    props = ([("nx", "float", "f4")] if extra else []) + [(a, tname, code) for a in "xyz"]
    props += [("red", "uchar", "u1")] if extra else []
    n = len(xyz)
    head = ["ply", f"format {fmt} 1.0", "comment made by the test", "obj_info test 1"]
    vert = [f"element vertex {n}"] + [f"property {t} {name}" for name, t, _ in props]
    if vertex_list:
        vert.append("property list uchar int idx")
    face = ["element face %d" % len(faces), "property list uchar int vertex_indices"] if faces is not None else []
    head += (face + vert) if faces_first else (vert + face)
    head.append("end_header")
    out = bytearray(("\n".join(head) + "\n").encode())

    def vrow(i):
        vals = ([0.5] if extra else []) + list(xyz[i]) + ([7] if extra else [])
        codes = (["f4"] if extra else []) + [code] * 3 + (["u1"] if extra else [])
        lst = list(range(i % 3)) if vertex_list else None
        return vals, codes, lst

    def frow(f):
        return [len(f)] + list(f)

    def emit_vertices():
        for i in range(n):
            vals, codes, lst = vrow(i)
            if bo is None:
                toks = [repr(float(v)) if c[0] == "f" else str(int(v)) for v, c in zip(vals, codes)]
                if lst is not None:
                    toks += [str(len(lst))] + [str(v) for v in lst]
                out.extend((" ".join(toks) + "\n").encode())
            else:
                for v, c in zip(vals, codes):
                    out.extend(np.array(v, dtype=bo + c).tobytes())
                if lst is not None:
                    out.extend(struct.pack(bo + "B", len(lst)) + np.array(lst, dtype=bo + "i4").tobytes())

    def emit_faces():
        for f in faces:
            if bo is None:
                out.extend((" ".join(map(str, frow(f))) + "\n").encode())
            else:
                out.extend(struct.pack(bo + "B", len(f)) + np.array(f, dtype=bo + "i4").tobytes())

    if faces is not None and faces_first:
        emit_faces()
    emit_vertices()
    if faces is not None and not faces_first:
        emit_faces()
    return bytes(out)


# ------------------------------------------------------------------------------------- PLY


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("tname", list(PLY_TYPES))
def test_ply_every_scalar_type_and_format_matches_truth_and_trimesh(tmp_path, fmt, tname):
    rng = np.random.default_rng(abs(hash((fmt, tname))) % 2**32)
    code, lim = PLY_TYPES[tname]
    xyz = _coords(code, rng, 40, lim)
    faces = [[0, 1, 2], [2, 3, 4]]  # equal lengths: trimesh's binary loader needs them
    p = tmp_path / "m.ply"
    p.write_bytes(_ply_bytes(xyz, tname, fmt, faces=faces))
    cloud = read_cloud(p)
    # exact: every PLY scalar type converts to float64 without rounding; ascii 'float' values
    # were printed with repr of the float32 value and are read back rounded to float32
    np.testing.assert_array_equal(cloud.points_mm, xyz.astype(np.float64))
    oracle = np.asarray(trimesh.load(p, process=False).vertices, dtype=np.float64)
    np.testing.assert_array_equal(cloud.points_mm, oracle)
    assert cloud.grid_shape is None and cloud.source == str(p)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("layout", ["vertex_list", "faces_first", "vertex_list+faces_first"])
def test_ply_list_properties_are_skipped(tmp_path, fmt, layout):
    rng = np.random.default_rng(3)
    xyz = _coords("f8", rng, 25, None)
    faces = [[0, 1, 2], [1, 2, 3, 4], [4, 5, 6]]
    p = tmp_path / "l.ply"
    p.write_bytes(_ply_bytes(xyz, "double", fmt, faces=faces, vertex_list="vertex_list" in layout, faces_first="faces_first" in layout))
    # exact: doubles copied bit for bit
    np.testing.assert_array_equal(read_cloud(p).points_mm, xyz)


def test_ply_round_trip_binary_and_ascii(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [10.0, 1e3, 1e-3] + [0, 0, 1e5]
    write_cloud_ply(tmp_path / "b.ply", pts)
    write_cloud_ply(tmp_path / "a.ply", pts, binary=False)
    # exact: binary doubles; ascii uses 17 significant digits, which round-trips float64
    np.testing.assert_array_equal(read_cloud(tmp_path / "b.ply").points_mm, pts)
    np.testing.assert_array_equal(read_cloud(tmp_path / "a.ply").points_mm, pts)
    np.testing.assert_array_equal(np.asarray(trimesh.load(tmp_path / "b.ply", process=False).vertices), pts)
    assert not [f for f in tmp_path.iterdir() if ".tmp" in f.name]  # atomic: no temp left


def test_ply_mesh_written_by_trimesh(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=3.25)
    for enc in ("binary", "ascii"):
        p = tmp_path / f"s_{enc}.ply"
        p.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding=enc))
        pts = read_cloud(p).points_mm
        ref = np.asarray(trimesh.load(p, process=False).vertices)
        # binary: float64 vertices, exact. ascii: trimesh declares 'property float' and prints 8
        # decimals; both readers round the text to the declared float32: exact too
        np.testing.assert_array_equal(pts, ref)
        assert len(pts) == len(mesh.vertices)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_truncated_names_counts(tmp_path, fmt):
    xyz = _coords("f4", np.random.default_rng(1), 10, None)
    full = _ply_bytes(xyz, "float", fmt, extra=False)
    if fmt == "ascii":
        cut = full[: full.rindex(b"\n", 0, len(full) - 1) + 1]  # drop the last line
        cut = cut[: cut.rindex(b"\n", 0, len(cut) - 1) + 1]  # and one more: 8 of 10 left
    else:
        cut = full[: len(full) - 2 * 12 - 5]  # 10 rows of 12 bytes, cut inside row 8
    p = tmp_path / "t.ply"
    p.write_bytes(cut)
    with pytest.raises(InputError, match=r"truncated: header says 10 vertices, file holds \d+") as ei:
        read_cloud(p)
    assert str(p) in str(ei.value)
    held = int(str(ei.value).rsplit(" ", 1)[1])
    assert held == (8 if fmt == "ascii" else 7)


def test_ply_bad_headers(tmp_path):
    cases = {
        b"plyx\n": "not a PLY",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n": "end_header",
        b"ply\nformat weird 1.0\nend_header\n": "format",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n": "no 'z'",
        b"ply\nformat ascii 1.0\nelement face 0\nend_header\n": "no 'vertex'",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n": "bad property",
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 5\n": "vertex 1: 2 values",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 abc\n": "ascii vertex",
    }
    for i, (blob, msg) in enumerate(cases.items()):
        p = tmp_path / f"h{i}.ply"
        p.write_bytes(blob)
        with pytest.raises(InputError, match=msg) as ei:
            read_cloud(p)
        assert str(p) in str(ei.value)


def test_ply_crlf_header_and_nan_only(tmp_path):
    p = tmp_path / "c.ply"
    p.write_bytes(b"ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nend_header\r\n1 2 3\r\n4 5 6\r\n")
    np.testing.assert_array_equal(read_cloud(p).points_mm, [[1, 2, 3], [4, 5, 6]])
    write_cloud_ply(tmp_path / "n.ply", np.zeros((0, 3)))
    with pytest.raises(InputError, match="no valid points"):
        read_cloud(tmp_path / "n.ply")
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 1 2\n3 inf 4\n")
    with pytest.raises(InputError, match="no valid points"):
        read_cloud(p)


# ------------------------------------------------------------------------------------- PCD


def _lzf_literals(b: bytes) -> bytes:
    """An LZF stream of literal runs only (valid LZF, independent of the library's encoder)."""
    out = bytearray()
    for i in range(0, len(b), 32):
        chunk = b[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def _pcd_bytes(xyz, data, *, width=None, height=1) -> bytes:
    """Fields: normal (F4, COUNT 3), x y z (F4), _ padding (U1 x4), rgb (U4) -- a PCL-like mix."""
    n = len(xyz)
    width = n if width is None else width
    head = (
        "# .PCD v0.7 - test\nVERSION 0.7\nFIELDS normal x y z _ rgb\nSIZE 4 4 4 4 1 4\nTYPE F F F F U U\n"
        f"COUNT 3 1 1 1 4 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    ).encode()
    xyz = xyz.astype("<f4")
    normal = np.tile(np.array([0.25, -0.5, 1.0], "<f4"), (n, 1))
    pad = np.full((n, 4), 9, "<u1")
    rgb = np.arange(n, dtype="<u4") * 1000
    if data == "ascii":
        lines = []
        for i in range(n):
            t = [repr(float(v)) for v in normal[i]] + [repr(float(v)) for v in xyz[i]] + [str(v) for v in pad[i]] + [str(rgb[i])]
            lines.append(" ".join(t))
        return head + ("\n".join(lines) + "\n").encode()
    dt = np.dtype([("normal", "<f4", (3,)), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", (4,)), ("rgb", "<u4")])
    rec = np.empty(n, dt)
    rec["normal"], rec["x"], rec["y"], rec["z"], rec["_"], rec["rgb"] = normal, xyz[:, 0], xyz[:, 1], xyz[:, 2], pad, rgb
    if data == "binary":
        return head + rec.tobytes()
    soa = b"".join(np.ascontiguousarray(rec[f]).tobytes() for f in dt.names)  # field after field
    comp = _lzf_literals(soa)
    return head + struct.pack("<II", len(comp), len(soa)) + comp


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
def test_pcd_variants_with_extra_fields_and_organised_grid(tmp_path, data):
    rng = np.random.default_rng(7)
    h, w = 4, 6
    xyz = (rng.normal(size=(h * w, 3)) * 0.5).astype(np.float32)
    xyz[[3, 10, 11]] = np.nan
    p = tmp_path / "o.pcd"
    p.write_bytes(_pcd_bytes(xyz, data, width=w, height=h))
    c = read_cloud(p, scale_to_mm=1000.0)
    keep = np.isfinite(xyz).all(axis=1)
    # float32 metres -> float64, times 1000: the same product numpy computes, so exact
    np.testing.assert_array_equal(c.points_mm, xyz[keep].astype(np.float64) * 1000.0)
    assert c.grid_shape == (h, w)
    np.testing.assert_array_equal(c.grid_index, np.flatnonzero(keep))
    grid = c.grid_xyz()
    assert np.isnan(grid[0, 3]).all() and np.isnan(grid[1, 4]).all()
    np.testing.assert_array_equal(grid[2, 1], xyz[13].astype(np.float64) * 1000.0)
    # HEIGHT 1: unorganised
    p.write_bytes(_pcd_bytes(xyz, data))
    assert read_cloud(p).grid_shape is None


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pcd_round_trip(tmp_path, data, dtype):
    rng = np.random.default_rng(11)
    pts = rng.normal(size=(300, 3)) * 50
    pts[::7] = np.round(pts[::7])  # repetitive bytes give the LZF encoder back references
    write_cloud_pcd(tmp_path / "r.pcd", pts, data=data, dtype=dtype)
    got = read_cloud(tmp_path / "r.pcd").points_mm
    # exact after the chosen storage rounding (float32: values rounded once on writing)
    np.testing.assert_array_equal(got, pts.astype(dtype).astype(np.float64))
    grid = pts[:24].reshape(4, 6, 3).copy()
    grid[1, 2] = np.nan
    write_cloud_pcd(tmp_path / "g.pcd", grid, data=data, dtype=dtype)
    c = read_cloud(tmp_path / "g.pcd")
    assert c.grid_shape == (4, 6) and c.n_points == 23
    np.testing.assert_array_equal(c.grid_xyz(), grid.astype(dtype).astype(np.float64))


def test_lzf_known_streams_and_round_trip():
    # hand-assembled from the liblzf format: literal "abc", then back reference length 9,
    # offset 3 (overlapping copy) -> ctrl 0xE0 (len code 7), extra length 0, offset-1 = 2
    assert lzf_decompress(b"\x02abc\xe0\x00\x02", 12) == b"abcabcabcabc"
    # literal "hello world " then reference length 5 at offset 12: ctrl (3 << 5), low byte 11
    assert lzf_decompress(b"\x0bhello world \x60\x0b", 17) == b"hello world hello"
    for bad, n in [(b"\x05ab", 6), (b"\x20\x05", 3), (b"\x02abc", 4), (b"\x02abc\xe0", 12)]:
        with pytest.raises(ValueError):
            lzf_decompress(bad, n)
    rng = np.random.default_rng(5)
    for blob in [b"", b"a", rng.bytes(3000), b"xyz" * 2000, bytes(5000), rng.integers(0, 4, 4000).astype(np.uint8).tobytes()]:
        comp = lzf_compress(blob)
        assert lzf_decompress(comp, len(blob)) == blob
    assert len(lzf_compress(bytes(5000))) < 200  # back references really used


def test_pcd_header_errors(tmp_path):
    base = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
    cases = {
        base + "DATA ascii\n1 2 3\n": "truncated: header says 2 points, file holds 1",
        base + "DATA binary\n" + "x" * 20: "truncated: header says 2 points, file holds 1",  # 12 B/point
        base.replace("POINTS 2", "POINTS 3") + "DATA ascii\n": "POINTS 3 != WIDTH 2",
        base.replace("SIZE 4 4 4", "SIZE 4 4") + "DATA ascii\n": "lengths differ",
        base.replace("TYPE F F F", "TYPE F F X") + "DATA ascii\n": "unsupported TYPE",
        base.replace("FIELDS x y z", "FIELDS x y w") + "DATA ascii\n1 2 3\n4 5 6\n": "no 'z'",
        base + "DATA zip\n": "unknown DATA",
        base: "no DATA",
        "hello\n": "not a PCD",
        base + "DATA ascii\n1 2 3\n4 5\n": "point 1: 2 values",
    }
    for i, (text, msg) in enumerate(cases.items()):
        p = tmp_path / f"e{i}.pcd"
        p.write_bytes(text.encode())
        with pytest.raises(InputError, match=msg) as ei:
            read_cloud(p)
        assert str(p) in str(ei.value)


def test_real_pcl_frame_matches_depth_tiff_back_projection(shared_data):
    PCL = shared_data / "pcl_kinect_rgbd"
    c = read_cloud(PCL / f"{FRAME}.pcd", scale_to_mm=1000.0)
    depth = cv2.imread(str(PCL / f"{FRAME}_depth.tiff"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    assert c.grid_shape == depth.shape == (480, 640)
    # NaN points (dropped) are exactly the pixels with depth 0
    np.testing.assert_array_equal(c.grid_index, np.flatnonzero(depth.ravel() > 0))
    r, col = np.divmod(c.grid_index, 640)
    z = depth.ravel()[c.grid_index]
    pred = np.stack([(col - 320) * z / 525, (r - 240) * z / 525, z], axis=1)
    # PCL stored depth_mm * 0.001 as float32 metres: <= 2 float32 ulps at 1.73 m = 2.4e-4 mm
    # (SOURCE.md measured 1.3e-7 m)
    assert np.abs(c.points_mm - pred).max() < 2.5e-4


def test_real_pcl_milk_carton_numbers_from_source_md(shared_data):
    PCL = shared_data / "pcl_kinect_rgbd"
    c = read_cloud(PCL / "milk_cartoon_all_small_clorox.pcd", scale_to_mm=1000.0)
    assert c.grid_shape == (480, 640)
    # SOURCE.md: 78.6 % valid (rounded to 0.1 %), z 0.50-2.06 m (rounded to 10 mm)
    assert abs(c.n_points / (480 * 640) - 0.786) < 0.0005
    assert 495 <= c.points_mm[:, 2].min() <= 505 and 2055 <= c.points_mm[:, 2].max() <= 2065
    # SOURCE.md: back-projection fx = fy = 525, cx = 319.5, cy = 239.5 with residual < 1 um;
    # here as pixel residual of the grid position: < 1e-3 px (float32 metres)
    r, col = np.divmod(c.grid_index, 640)
    x, y, z = c.points_mm.T
    assert np.abs(319.5 + 525 * x / z - col).max() < 1e-3
    assert np.abs(239.5 + 525 * y / z - r).max() < 1e-3


# ------------------------------------------------------------------------------------- text


@pytest.mark.parametrize("suffix", [".xyz", ".txt", ".csv"])
def test_xyz_text_variants(tmp_path, suffix):
    pts = np.random.default_rng(2).normal(size=(20, 3)) * 100
    def rows(sep, extra=""):
        return "\n".join(sep.join(repr(float(v)) for v in r) + extra for r in pts) + "\n"

    variants = {
        "ws": rows(" "),
        "tabs_extra_cols": rows("\t", "\t1.0\t2"),
        "comma": rows(","),
        "comma_space": rows(", "),
        "header_comments": "# scanner export\n\nx,y,z,intensity\n" + rows(",", ",5") + "# end\n",
        "named_cols_reordered": "intensity z x y\n" + "\n".join(f"1 {float(r[2])!r} {float(r[0])!r} {float(r[1])!r}" for r in pts),
        "crlf_trailing_comment": rows(" ", " # c").replace("\n", "\r\n"),
    }
    for name, text in variants.items():
        p = tmp_path / f"{name}{suffix}"
        p.write_text(text)
        # exact: repr() text round-trips float64
        np.testing.assert_array_equal(read_cloud(p).points_mm, pts, err_msg=name)


def test_xyz_text_errors(tmp_path):
    cases = {
        "1 2\n3 4\n": "line 1: 2 columns",
        "1 2 3\n4 5 abc\n": "line 2: cannot parse 'abc'",
        "1 2 3\n4 5\n": "line 2: 2 columns",
        "# only comments\n": "no valid points",
        "x y z\n": "no valid points",
        "nan nan nan\n1 inf 2\n": "no valid points",
    }
    for i, (text, msg) in enumerate(cases.items()):
        p = tmp_path / f"e{i}.xyz"
        p.write_text(text)
        with pytest.raises(InputError, match=msg) as ei:
            read_cloud(p)
        assert str(p) in str(ei.value)
    p = tmp_path / "nan.xyz"
    p.write_text("1 2 3\nnan 0 0\n4 5 6\n")
    np.testing.assert_array_equal(read_cloud(p).points_mm, [[1, 2, 3], [4, 5, 6]])  # NaN row dropped


# ------------------------------------------------------------------------------------- npy, tiff


def test_npy_flat_and_organised(tmp_path):
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(50, 3))
    write_cloud_npy(tmp_path / "a.npy", pts)
    c = read_cloud(tmp_path / "a.npy", scale_to_mm=25.4)
    np.testing.assert_array_equal(c.points_mm, pts * 25.4)  # exact: same float64 product
    grid = rng.normal(size=(5, 7, 3)).astype(np.float32)
    grid[2, 3] = np.nan
    np.save(tmp_path / "g.npy", grid)
    c = read_cloud(tmp_path / "g.npy")
    assert c.grid_shape == (5, 7) and c.n_points == 34
    assert 2 * 7 + 3 not in c.grid_index
    write_cloud_npy(tmp_path / "g2.npy", c.grid_xyz())  # organised with NaN holes is writable
    np.testing.assert_array_equal(read_cloud(tmp_path / "g2.npy").grid_index, c.grid_index)
    np.save(tmp_path / "bad.npy", np.zeros((4, 2)))
    with pytest.raises(InputError, match=r"shape \(N, 3\) or \(H, W, 3\)"):
        read_cloud(tmp_path / "bad.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="cannot read .npy"):
        read_cloud(tmp_path / "obj.npy")


@pytest.mark.parametrize("writer", ["tifffile_rgb", "tifffile_minisblack", "tifffile_planar", "opencv_lzw"])
def test_xyz_tiff_organised_missing_cells(tmp_path, writer):
    rng = np.random.default_rng(6)
    h, w = 6, 5
    xyz = rng.normal(size=(h, w, 3)).astype(np.float32) * [1, 10, 100] + [0, 0, 300]
    xyz = xyz.astype(np.float32)
    xyz[0, 0] = 0.0  # MVTec 3D-AD marks missing cells with (0, 0, 0)
    xyz[3, 4] = np.nan
    xyz[2, 2, 0] = 0.0  # one zero coordinate alone is a real point
    p = tmp_path / "c.tiff"
    if writer == "tifffile_rgb":
        tifffile.imwrite(p, xyz, photometric="rgb")
    elif writer == "tifffile_minisblack":  # 3 samples per pixel without colour meaning
        tifffile.imwrite(p, xyz, photometric="minisblack", planarconfig="contig")
    elif writer == "tifffile_planar":
        tifffile.imwrite(p, np.moveaxis(xyz, -1, 0), photometric="rgb", planarconfig="separate")
    else:  # OpenCV writes LZW (tifffile needs imagecodecs for it): tests the fallback decoder
        assert cv2.imwrite(str(p), np.ascontiguousarray(xyz[:, :, ::-1]))  # cv2 takes BGR
    c = read_cloud(p)
    assert c.grid_shape == (h, w)
    keep = np.ones(h * w, bool)
    keep[[0, 3 * w + 4]] = False
    np.testing.assert_array_equal(c.grid_index, np.flatnonzero(keep))
    # exact: float32 -> float64, channel order x, y, z preserved by every decoder path
    np.testing.assert_array_equal(c.points_mm, xyz.reshape(-1, 3)[keep].astype(np.float64))


def test_tiff_cloud_rejects_rgb_image(tmp_path):
    tifffile.imwrite(tmp_path / "rgb.tif", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match=r"float \(H, W, 3\) XYZ TIFF"):
        read_cloud(tmp_path / "rgb.tif")


# ------------------------------------------------------------------------------------- generic


def test_read_cloud_generic_errors(tmp_path):
    with pytest.raises(InputError, match=r"unsupported point-cloud format.*\.pcd.*\.ply") as ei:
        read_cloud(tmp_path / "a.obj")
    assert "a.obj" in str(ei.value)
    with pytest.raises(InputError, match="no such file"):
        read_cloud(tmp_path / "missing.ply")
    (tmp_path / "empty.pcd").write_bytes(b"")
    with pytest.raises(InputError, match="empty file"):
        read_cloud(tmp_path / "empty.pcd")
    (tmp_path / "d.ply").mkdir()
    with pytest.raises(InputError, match="directory"):
        read_cloud(tmp_path / "d.ply")
    write_cloud_npy(tmp_path / "ok.npy", np.ones((3, 3)))
    for bad in (0, -1, float("nan"), float("inf"), "abc"):
        with pytest.raises(InputError, match="scale_to_mm"):
            read_cloud(tmp_path / "ok.npy", scale_to_mm=bad)


def test_writers_validate_input(tmp_path):
    ok = np.zeros((3, 3))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        write_cloud_ply(tmp_path / "a.ply", np.zeros((3, 2)))
    with pytest.raises(InputError, match="1 of 3 points are not finite"):
        write_cloud_ply(tmp_path / "a.ply", np.array([[0, 0, 0], [np.nan, 1, 2], [1, 2, 3.0]]))
    with pytest.raises(InputError, match=r"must end in \.ply"):
        write_cloud_ply(tmp_path / "a.xyz", ok)
    with pytest.raises(InputError, match=r"must end in \.npy"):
        write_cloud_npy(tmp_path / "a.ply", ok)
    with pytest.raises(InputError, match="data must be one of"):
        write_cloud_pcd(tmp_path / "a.pcd", ok, data="zip")
    with pytest.raises(InputError, match="dtype"):
        write_cloud_pcd(tmp_path / "a.pcd", ok, dtype=np.int32)
    assert list(tmp_path.iterdir()) == []  # nothing written on bad input
    c = read_cloud(write_cloud_ply(tmp_path / "pc.ply", ok))
    write_cloud_ply(tmp_path / "pc2.ply", c)  # a PointCloud is accepted too
    np.testing.assert_array_equal(read_cloud(tmp_path / "pc2.ply").points_mm, ok)


def test_xyz_properties_out_of_order_and_interleaved(tmp_path):
    rng = np.random.default_rng(8)
    xyz = rng.normal(size=(30, 3))
    other = rng.normal(size=30)
    # all double (homogeneous fast path) but columns in the order y, w, z, x
    table = np.stack([xyz[:, 1], other, xyz[:, 2], xyz[:, 0]], axis=1)
    ply_head = b"ply\nformat binary_big_endian 1.0\nelement vertex 30\nproperty double y\nproperty double w\nproperty double z\nproperty double x\nend_header\n"
    (tmp_path / "o.ply").write_bytes(ply_head + table.astype(">f8").tobytes())
    pcd_head = b"VERSION 0.7\nFIELDS y w z x\nSIZE 8 8 8 8\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 30\nHEIGHT 1\nPOINTS 30\nDATA binary\n"
    (tmp_path / "o.pcd").write_bytes(pcd_head + table.astype("<f8").tobytes())
    for name in ("o.ply", "o.pcd"):
        np.testing.assert_array_equal(read_cloud(tmp_path / name).points_mm, xyz, err_msg=name)  # exact doubles
    np.testing.assert_array_equal(np.asarray(trimesh.load(tmp_path / "o.ply", process=False).vertices), xyz)
