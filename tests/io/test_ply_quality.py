"""A PLY's per-point quality (``sigma_mm`` of a fringe cloud, ``residual_mm`` of a laser cloud) read with
its coordinates, in every layout the reader has: mixed types (double x y z + float sigma), one type
(float x y z residual), ascii, and with the rows of non-finite points dropped from both."""

import numpy as np

from fusedge.io import read_cloud, write_cloud_ply


def _ply(path, header_props, rows, fmt="binary_little_endian"):
    head = f"ply\nformat {fmt} 1.0\nelement vertex {len(rows)}\n" + "".join(f"property {t} {n}\n" for t, n in header_props)
    if fmt == "ascii":
        path.write_bytes((head + "end_header\n").encode() + b"".join((" ".join(map(repr, r)) + "\n").encode() for r in rows))
    else:
        dt = np.dtype([(n, "<f8" if t == "double" else "<f4") for t, n in header_props])
        rec = np.array([tuple(r) for r in rows], dtype=dt)
        path.write_bytes((head + "end_header\n").encode() + rec.tobytes())


def test_fringe_layout_double_xyz_float_sigma(tmp_path):
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 3))
    sig = rng.random(50).astype(np.float32)
    write_cloud_ply(tmp_path / "c.ply", P, scalars={"sigma_mm": sig})
    pc = read_cloud(tmp_path / "c.ply")
    np.testing.assert_array_equal(pc.points_mm, P)
    np.testing.assert_array_equal(pc.quality["sigma_mm"], sig.astype(np.float64))
    assert pc.points_mm.flags.c_contiguous


def test_laser_layout_one_float_type_with_nan_residuals_and_scale(tmp_path):
    rows = [(1.0, 2.0, 3.0, 0.01), (np.nan, 0.0, 0.0, 0.5), (4.0, 5.0, 6.0, np.nan), (7.0, 8.0, 9.0, -0.02)]
    _ply(tmp_path / "l.ply", [("float", "x"), ("float", "y"), ("float", "z"), ("float", "residual_mm")], rows)
    pc = read_cloud(tmp_path / "l.ply", scale_to_mm=1000)
    np.testing.assert_allclose(pc.points_mm, 1000 * np.array([r[:3] for r in rows if np.isfinite(r[0])]), rtol=1e-7)
    q = pc.quality["residual_mm"]  # the non-finite point's row dropped; the unit is the property's (mm)
    np.testing.assert_allclose(q[[0, 2]], [0.01, -0.02], rtol=1e-6)
    assert np.isnan(q[1]) and len(q) == pc.n_points == 3


def test_ascii_and_properties_in_another_order(tmp_path):
    rows = [(0.5, 1.0, 2.0, 3.0, 9.0), (0.25, 4.0, 5.0, 6.0, 9.0)]
    props = [("float", "sigma_mm"), ("double", "x"), ("double", "y"), ("double", "z"), ("float", "intensity")]
    for fmt in ("ascii", "binary_little_endian"):
        _ply(tmp_path / f"{fmt}.ply", props, rows, fmt)
        pc = read_cloud(tmp_path / f"{fmt}.ply")
        np.testing.assert_array_equal(pc.points_mm, [[1, 2, 3], [4, 5, 6]])
        np.testing.assert_array_equal(pc.quality["sigma_mm"], [0.5, 0.25])


def test_a_cloud_without_quality_has_none(tmp_path):
    write_cloud_ply(tmp_path / "c.ply", np.ones((4, 3)), scalars={"intensity": np.ones(4)})
    assert read_cloud(tmp_path / "c.ply").quality is None
    np.save(tmp_path / "c.npy", np.ones((4, 3)))
    assert read_cloud(tmp_path / "c.npy").quality is None


def test_a_list_quality_property_is_skipped_and_the_scalar_one_keeps_its_name(tmp_path):
    # a list-valued sigma_mm is not a per-point quality: the scalar residual_mm after it is read,
    # under its own name
    head = ("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
            "property list uchar float sigma_mm\nproperty float residual_mm\nend_header\n")
    (tmp_path / "c.ply").write_text(head + "0 0 1 1 0.5 0.25\n1 2 3 1 0.5 0.75\n")
    pc = read_cloud(tmp_path / "c.ply")
    assert list(pc.quality) == ["residual_mm"]
    np.testing.assert_array_equal(pc.quality["residual_mm"], [0.25, 0.75])
    np.testing.assert_array_equal(pc.points_mm, [[0, 0, 1], [1, 2, 3]])
