"""Range images: integer counts with a depth scale, float mm, NaN for missing.

Oracles: the values the test wrote; for the real files, OpenCV's decode of the same file and the
numbers stated in the data folders' SOURCE.md.
"""

from __future__ import annotations


import cv2
import numpy as np
import pytest
import tifffile

from fusedge.errors import InputError
from fusedge.io import read_range_image, write_image



def test_uint16_png_needs_scale_and_maps_zero_to_nan(tmp_path):
    counts = np.array([[0, 1, 5000], [65535, 12345, 0]], dtype=np.uint16)
    write_image(tmp_path / "d.png", counts)
    with pytest.raises(InputError, match="pass --depth-scale") as ei:
        read_range_image(tmp_path / "d.png")
    assert "d.png" in str(ei.value)
    z = read_range_image(tmp_path / "d.png", depth_scale_mm_per_count=0.2)
    assert z.dtype == np.float64
    expect = counts.astype(np.float64) * 0.2
    expect[counts == 0] = np.nan
    np.testing.assert_array_equal(z, expect)  # exact: the same float64 product


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_float_tiff_is_mm_and_scale_multiplies(tmp_path, dtype):
    z = np.random.default_rng(1).uniform(100, 300, size=(6, 7)).astype(dtype)
    z[0, 0], z[1, 1], z[2, 2], z[3, 3] = 0, np.nan, np.inf, -5.0  # negative heights are data
    tifffile.imwrite(tmp_path / "z.tif", z)
    out = read_range_image(tmp_path / "z.tif")
    expect = z.astype(np.float64)
    expect[0, 0] = expect[2, 2] = np.nan
    np.testing.assert_array_equal(out, expect)  # exact: float -> float64
    np.testing.assert_array_equal(read_range_image(tmp_path / "z.tif", depth_scale_mm_per_count=1000.0), expect * 1000.0)


def test_npy_and_integer_npy(tmp_path):
    z = np.random.default_rng(2).uniform(1, 2, size=(4, 5))
    np.save(tmp_path / "z.npy", z)
    np.testing.assert_array_equal(read_range_image(tmp_path / "z.npy"), z)
    np.save(tmp_path / "c.npy", (z * 1000).astype(np.int32))
    with pytest.raises(InputError, match="--depth-scale"):
        read_range_image(tmp_path / "c.npy")
    np.save(tmp_path / "3d.npy", np.ones((4, 5, 3)))
    with pytest.raises(InputError, match="single-channel"):
        read_range_image(tmp_path / "3d.npy")


def test_errors(tmp_path):
    write_image(tmp_path / "zeros.png", np.zeros((4, 4), np.uint16))
    with pytest.raises(InputError, match="no valid depth"):
        read_range_image(tmp_path / "zeros.png", depth_scale_mm_per_count=1.0)
    np.save(tmp_path / "nan.npy", np.full((3, 3), np.nan))
    with pytest.raises(InputError, match="no valid depth"):
        read_range_image(tmp_path / "nan.npy")
    write_image(tmp_path / "rgb.png", np.ones((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match=r"single-channel \(H, W\), got shape \(4, 4, 3\)"):
        read_range_image(tmp_path / "rgb.png", depth_scale_mm_per_count=1.0)
    with pytest.raises(InputError, match=r"unsupported range-image format '\.jpg'; supported: \.png"):
        read_range_image(tmp_path / "d.jpg")
    write_image(tmp_path / "ok.png", np.ones((4, 4), np.uint16))
    for bad in (0, -0.2, float("nan"), float("inf"), "x"):
        with pytest.raises(InputError, match="depth_scale_mm_per_count"):
            read_range_image(tmp_path / "ok.png", depth_scale_mm_per_count=bad)
    with pytest.raises(InputError, match="no such file"):
        read_range_image(tmp_path / "missing.png", depth_scale_mm_per_count=1.0)


def test_real_tum_depth_png(shared_data):
    TUM = shared_data / "tum_rgbd_open3d" / "TUM_depth.png"
    z = read_range_image(TUM, depth_scale_mm_per_count=0.2)  # 5000 counts per metre
    raw = cv2.imread(str(TUM), cv2.IMREAD_UNCHANGED)
    valid = np.isfinite(z)
    np.testing.assert_array_equal(valid, raw > 0)
    np.testing.assert_array_equal(z[valid], raw[valid] * 0.2)  # exact: same float64 product
    # SOURCE.md: "81 % valid; median 2.42 m" (stated to 1 % and 10 mm)
    assert abs(valid.mean() - 0.81) <= 0.005
    assert abs(np.median(z[valid]) - 2420.0) <= 5.0


def test_real_pcl_depth_tiffs(shared_data):
    PCL = shared_data / "pcl_kinect_rgbd"
    files = sorted(PCL.glob("*_depth.tiff"))
    assert len(files) == 3
    lo, hi = [], []
    for p in files:
        with pytest.raises(InputError, match="--depth-scale"):
            read_range_image(p)  # uint16 counts: the scale must be given
        z = read_range_image(p, depth_scale_mm_per_count=1.0)  # counts are mm (SOURCE.md)
        valid = np.isfinite(z)
        # SOURCE.md: "~88 % of pixels valid" (stated to ~1 %)
        assert abs(valid.mean() - 0.88) <= 0.006
        lo.append(np.nanmin(z))
        hi.append(np.nanmax(z))
    # SOURCE.md: "range 0.67-1.73 m" over the three frames (stated to 10 mm)
    assert abs(min(lo) - 670.0) <= 5.0 and abs(max(hi) - 1730.0) <= 5.0


def test_height_map_keeps_zero(tmp_path):
    # A height map (reconstruct laser's height.tiff): 0 is the platform, only NaN/inf are missing.
    h = np.array([[0.0, 35.0, np.nan], [0.0, 29.0, np.inf]], dtype=np.float32)
    tifffile.imwrite(tmp_path / "h.tiff", h)
    z = read_range_image(tmp_path / "h.tiff", zero_is_valid=True)
    np.testing.assert_array_equal(z, [[0.0, 35.0, np.nan], [0.0, 29.0, np.nan]])
    assert np.isnan(read_range_image(tmp_path / "h.tiff")[0, 0])  # as a depth map: no return
    tifffile.imwrite(tmp_path / "n.tiff", np.full((2, 2), np.nan, dtype=np.float32))
    with pytest.raises(InputError, match="all 4 pixels are NaN"):
        read_range_image(tmp_path / "n.tiff", zero_is_valid=True)
