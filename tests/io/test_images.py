"""Intensity image reading and writing.

Oracles: the pixel values the test wrote; the grey formula 0.299 R + 0.587 G + 0.114 B; OpenCV's
own reader for the real files.
"""

from __future__ import annotations


import cv2
import numpy as np
import pytest
import tifffile

from fusedge.errors import InputError
from fusedge.io import read_image, write_image



def _grey_formula(rgb: np.ndarray) -> np.ndarray:
    return rgb[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.mark.parametrize(
    "suffix,dtype",
    [(".png", np.uint8), (".png", np.uint16), (".tif", np.uint8), (".tiff", np.uint16), (".tif", np.float32), (".tif", np.float64)],
)
def test_grey_round_trip_keeps_dtype_and_values(tmp_path, rng, suffix, dtype):
    if np.dtype(dtype).kind == "f":
        img = (rng.normal(size=(17, 23)) * 1e3).astype(dtype)
        img[0, 0] = np.nan  # float images may carry NaN; written and read as is
    else:
        info = np.iinfo(dtype)
        img = rng.integers(0, info.max, size=(17, 23), endpoint=True).astype(dtype)
        img[0, 0], img[0, 1] = info.max, 1  # extremes survive: no rescaling
    p = write_image(tmp_path / f"g{suffix}", img)
    out = read_image(p)
    assert out.dtype == img.dtype and out.shape == img.shape
    np.testing.assert_array_equal(out, img)  # lossless formats: exact
    assert not [f for f in tmp_path.iterdir() if ".tmp" in f.name]  # atomic: no temp left behind


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("channels", [3, 4])
def test_colour_png_to_grey_in_native_dtype(tmp_path, rng, dtype, channels):
    hi = np.iinfo(dtype).max
    rgb = rng.integers(0, hi, size=(12, 15, channels), endpoint=True).astype(dtype)
    write_image(tmp_path / "c.png", rgb)  # write_image takes RGB(A)
    grey = read_image(tmp_path / "c.png")
    assert grey.dtype == dtype and grey.shape == (12, 15)
    # OpenCV converts with fixed-point coefficients and rounds. uint8: within 1 count of the
    # exact formula. uint16: a full-scale channel alone is off by up to ~1.04 counts (R: 19596
    # vs 19594.97, B: 7470 vs 7470.99), so two channels plus rounding stay below 2.5 counts.
    tol = 1.0 if dtype == np.uint8 else 2.5
    assert np.abs(grey - _grey_formula(rgb)).max() <= tol
    if dtype == np.uint16:
        assert grey.max() > 255  # really 16-bit values, not rescaled to 8 bit


@pytest.mark.parametrize("compression", ["fast", "none"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_fast_png_is_lossless(tmp_path, rng, dtype, compression):
    """``compression="fast"`` (the overlay's zlib level 1, up filter) and ``"none"`` keep every value of an
    RGB image (OpenCV's reader)."""
    rgb = rng.integers(0, np.iinfo(dtype).max, size=(31, 40, 3), endpoint=True).astype(dtype)
    rgb[5:20, 3:30] = rgb[5, 3]  # flat areas, where the filter and the run-length coding act
    write_image(tmp_path / "f.png", rgb, compression=compression)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED)[..., ::-1], rgb)


@pytest.mark.parametrize("shape", [(1, 1), (13, 9), (600, 700, 3), (410, 500, 4)])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_fast_png_in_two_threads_is_lossless(tmp_path, rng, shape, dtype):
    """The fast PNG (written here, not by OpenCV: "up" filter, zlib level 1, an image over 1 MB deflated
    as two pieces of one stream in two threads) read back by OpenCV's decoder: every value, grey, RGB and
    RGBA, 8 and 16 bit; the same bytes whichever the image's memory layout."""
    from fusedge.io.images import _png_fast

    img = rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)
    img[: shape[0] // 2, : shape[1] // 3] = img[0, 0]  # flat areas
    write_image(tmp_path / "f.png", img, compression="fast")
    back = cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED)
    if img.ndim == 3:
        back = back[..., [2, 1, 0, 3][: shape[2]]]  # OpenCV reads BGR(A)
    assert back.dtype == img.dtype
    np.testing.assert_array_equal(back, img)
    import zlib

    for parts in (1, 3):  # any cut of the rows decodes to the same image, with either deflate encoder
        for z in (None, zlib):  # ISA-L's (python-isal), the standard library's (the fallback)
            dec = cv2.imdecode(np.frombuffer(_png_fast(img, parts, z), np.uint8), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(dec, cv2.imdecode(np.frombuffer(_png_fast(img, 2), np.uint8),
                                                            cv2.IMREAD_UNCHANGED))
    assert _png_fast(np.asfortranarray(img)) == _png_fast(img)
    if img.ndim == 3:  # a channel-reversed view (the overlay: an OpenCV BGR drawing written as RGB)
        rev = np.ascontiguousarray(img[:, :, ::-1])
        assert _png_fast(rev[:, :, ::-1]) == _png_fast(img)


def test_fast_png_uses_isa_l_when_installed():
    """python-isal is a dependency: the fast PNG's deflate is ISA-L's (the zlib fallback is for a
    platform without its wheel)."""
    from fusedge.io.images import _deflate_module

    assert _deflate_module().__name__ == "isal.isal_zlib"


def test_rgb_tiff_channel_order_agrees_with_png(tmp_path, rng):
    rgb = rng.integers(0, 255, size=(9, 11, 3), endpoint=True).astype(np.uint8)
    rgb[..., 0] = 255  # strongly red: a swapped R/B would move grey by ~0.185 * 255
    rgb[..., 2] = 0
    write_image(tmp_path / "c.png", rgb)
    tifffile.imwrite(tmp_path / "c.tif", rgb, photometric="rgb")  # stored RGB, read by tifffile
    cv2.imwrite(str(tmp_path / "c_lzw.tif"), rgb[..., ::-1])  # LZW: OpenCV fallback decoder
    ref = read_image(tmp_path / "c.png")
    # identical: all three go through cvtColor on the same values in the right order
    np.testing.assert_array_equal(read_image(tmp_path / "c.tif"), ref)
    np.testing.assert_array_equal(read_image(tmp_path / "c_lzw.tif"), ref)
    assert np.abs(ref - _grey_formula(rgb)).max() <= 1.0


def test_float_colour_tiff_to_grey(tmp_path, rng):
    for dtype in (np.float32, np.float64):
        rgb = rng.random((5, 6, 3)).astype(dtype)
        tifffile.imwrite(tmp_path / "f.tif", rgb, photometric="rgb")
        grey = read_image(tmp_path / "f.tif")
        assert grey.dtype == dtype
        # float arithmetic only: float32 rounding of a sum of three products (~1e-7 relative)
        np.testing.assert_allclose(grey, _grey_formula(rgb), rtol=1e-6, atol=1e-7)


def test_bmp_jpeg_and_grey_alpha(tmp_path, rng):
    g = rng.integers(0, 255, size=(8, 10), endpoint=True).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "g.bmp"), g)
    np.testing.assert_array_equal(read_image(tmp_path / "g.bmp"), g)  # BMP is lossless
    bgr = np.dstack([g, 255 - g, g // 2])
    for name in ("c.jpg", "c.jpeg"):
        cv2.imwrite(str(tmp_path / name), bgr)
        # oracle: OpenCV's own decode + conversion (JPEG is lossy, so no written values to compare)
        ref = cv2.cvtColor(cv2.imread(str(tmp_path / name), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2GRAY)
        np.testing.assert_array_equal(read_image(tmp_path / name), ref)
    ga = np.dstack([g, np.full_like(g, 255)])  # grey + alpha TIFF: the grey sample is kept
    tifffile.imwrite(tmp_path / "ga.tif", ga, photometric="minisblack", extrasamples=["unassalpha"])
    np.testing.assert_array_equal(read_image(tmp_path / "ga.tif"), g)


def test_real_files_match_opencv(shared_data):
    DATA = shared_data
    for p in sorted((DATA / "pcl_kinect_rgbd").glob("*_rgb.tiff"))[:1] + sorted((DATA / "fpp_lens_4step").glob("*.jpg"))[:1]:
        ref = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if ref.ndim == 3:
            ref = cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY)
        # PackBits RGB TIFF read by tifffile (RGB order) vs OpenCV's libtiff (BGR): identical
        np.testing.assert_array_equal(read_image(p), ref)
    depth = read_image(DATA / "tum_rgbd_open3d" / "TUM_depth.png")
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    assert depth.max() > 255 * 100  # 16-bit counts kept (5000 per metre; several metres)


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match=r"unsupported image format '\.gif'; supported: \.png \.tif") as ei:
        read_image(tmp_path / "a.gif")
    assert "a.gif" in str(ei.value)
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty file \(0 bytes\)"):
        read_image(tmp_path / "empty.png")
    (tmp_path / "junk.png").write_bytes(b"this is not a png" * 10)
    with pytest.raises(InputError, match="cannot decode as PNG"):
        read_image(tmp_path / "junk.png")
    (tmp_path / "junk.tif").write_bytes(b"II*\x00" + b"\xff" * 40)
    with pytest.raises(InputError, match="cannot decode TIFF") as ei:
        read_image(tmp_path / "junk.tif")
    assert "junk.tif" in str(ei.value)
    with pytest.warns(UserWarning, match="zero-size"):  # tifffile warns: nonconformant TIFF
        tifffile.imwrite(tmp_path / "zero.tif", np.zeros((0, 5), np.uint8))
    with pytest.raises(InputError, match="zero-size image"):
        read_image(tmp_path / "zero.tif")


def test_write_errors(tmp_path):
    with pytest.raises(InputError, match=r"cannot write image format '\.jpg'"):
        write_image(tmp_path / "a.jpg", np.zeros((4, 4), np.uint8))
    with pytest.raises(InputError, match="PNG holds uint8 or uint16"):
        write_image(tmp_path / "a.png", np.zeros((4, 4), np.float32))
    with pytest.raises(InputError, match=r"\(H, W\)"):
        write_image(tmp_path / "a.png", np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(InputError, match="non-empty"):
        write_image(tmp_path / "a.tif", np.zeros((0, 4), np.uint8))
    with pytest.raises(InputError, match="TIFF output holds"):
        write_image(tmp_path / "a.tif", np.zeros((4, 4), np.int64))
    assert list(tmp_path.iterdir()) == []


def test_to_grey_is_the_one_colour_to_grey():
    """io.images.to_grey (arrays, RGB or BGR order) against the ITU-R 601 weights; the stages use it."""
    from fusedge.edges2d.edge_maps import to_grey as fuse_grey
    from fusedge.io.images import to_grey
    from fusedge.reconstruct.laser.stripes import to_grey as laser_grey

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (7, 9, 3)).astype(np.uint8)
    want = rgb.astype(float) @ [0.299, 0.587, 0.114]
    assert np.abs(to_grey(rgb).astype(float) - want).max() <= 0.5 + 1e-9           # cvtColor, rounded to uint8
    assert np.abs(to_grey(rgb[..., ::-1], bgr=True).astype(float) - want).max() <= 0.5 + 1e-9
    assert np.allclose(to_grey(rgb.astype(np.float64)), want)
    for stage_grey in (fuse_grey, laser_grey):
        g = stage_grey(rgb)
        assert g.dtype == np.float64 and np.allclose(g, want)                       # float, not rounded
    assert to_grey(rgb[..., 0]) is not None and np.array_equal(to_grey(rgb[..., 0]), rgb[..., 0])


def test_a_broken_png_gives_the_same_one_line_message_every_time(tmp_path):
    """The codec's complaint is folded into the error without OpenCV's log prefix, whose
    "[ERROR:0@41.973]" holds the seconds since start: the same file, the same message."""
    import time

    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n broken")
    messages = []
    for _ in range(2):
        with pytest.raises(InputError) as e:
            read_image(bad)
        messages.append(str(e.value))
        time.sleep(0.01)
    assert messages[0] == messages[1]
    assert "bad.png" in messages[0] and "\n" not in messages[0]
    assert "@" not in messages[0].replace(str(tmp_path), "") and "[ERROR" not in messages[0]
