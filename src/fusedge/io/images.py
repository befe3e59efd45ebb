"""Intensity images: reading (PNG, TIFF, BMP, JPEG) to a 2-D array, and atomic writing.

Pixel values are never rescaled: an 8-bit image comes back as uint8, a 16-bit one as uint16 with
its stored values, a float32 TIFF as float32. Colour is converted to grey explicitly with
``cv2.cvtColor`` (``*2GRAY``, weights 0.299 R + 0.587 G + 0.114 B) in the native dtype; an alpha
channel is dropped. TIFF is decoded with tifffile (first page; stored channel order RGB), falling
back to OpenCV for codecs tifffile cannot decode without ``imagecodecs`` (e.g. LZW, the OpenCV
default). Other formats are decoded by OpenCV (``IMREAD_UNCHANGED``: no EXIF rotation).
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import cv2
import numpy as np

from fusedge.errors import InputError, ShapeError
from fusedge.io._atomic import atomic_path, write_bytes_atomic
from fusedge.io._registry import read_input_bytes, suffix_of

__all__ = ["read_image", "write_image", "to_grey", "IMAGE_SUFFIXES", "IMAGE_WRITE_SUFFIXES", "decode_raster"]

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")
IMAGE_WRITE_SUFFIXES = (".png", ".tif", ".tiff")
TIFF_SUFFIXES = (".tif", ".tiff")
#: Largest image accepted, in samples (OpenCV's default CV_IO_MAX_IMAGE_PIXELS): a corrupt
#: header must not make us allocate gigabytes.
MAX_SAMPLES = 1 << 30

_CVT_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32))
_GREY_WEIGHTS_RGB = np.array([0.299, 0.587, 0.114])


def _decode_tiff(data: bytes, path: Path) -> tuple[np.ndarray, bool]:
    import tifffile  # (imported when a TIFF is read: its import costs more than a PNG capture's reading)

    err: Exception | None = None
    try:
        with tifffile.TiffFile(io.BytesIO(data)) as tif:
            if len(tif.pages) == 0:
                raise InputError("cannot decode TIFF: no image page in the file", path)
            page = tif.pages[0]
            shape = tuple(int(s) for s in page.shape)
            if math.prod(shape) > MAX_SAMPLES:
                raise InputError(f"image too large ({shape}, more than {MAX_SAMPLES} samples)", path)
            if page.photometric == tifffile.PHOTOMETRIC.PALETTE:
                raise InputError("palette (indexed-colour) TIFF is not supported", path)
            arr = page.asarray()
            axes = page.axes
        if arr.ndim == 3 and axes == "SYX":  # planar configuration: channels first
            arr = np.moveaxis(arr, 0, -1)
        elif arr.ndim >= 3 and axes != "YXS":
            raise InputError(f"unsupported TIFF layout (axes {axes}, shape {arr.shape})", path)
        return arr, False
    except InputError:
        raise
    except Exception as e:  # tifffile raises many types on bad data; OpenCV gets a second try
        err = e
    arr, noise = _cv2_decode(data)
    if arr is None:
        raise InputError(f"cannot decode TIFF: {err}{f' ({noise})' if noise else ''}", path)
    return arr, arr.ndim == 3


def _cv2_decode(data: bytes) -> tuple[np.ndarray | None, str]:
    """OpenCV's decoding and what its codecs (libpng, libjpeg) printed on stderr meanwhile, on one line."""
    from fusedge.validate import library_stderr

    with library_stderr() as noise:
        try:
            arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            arr = None
    return arr, noise.line()


def decode_raster(data: bytes, path: str | os.PathLike) -> tuple[np.ndarray, bool]:
    """Decode image bytes as stored; return ``(array, bgr)``.

    ``array`` is (H, W) or (H, W, C) in the file's dtype; ``bgr`` says whether the channels are
    in OpenCV's BGR(A) order (True) or in stored RGB(A) order (False). Zero-size images and
    undecodable data raise :class:`InputError`.
    """
    p = Path(path)
    if suffix_of(p) in TIFF_SUFFIXES:
        arr, bgr = _decode_tiff(data, p)
    else:
        arr, noise = _cv2_decode(data)
        if arr is None:
            kind = suffix_of(p).lstrip(".").upper() or "image"
            raise InputError(f"cannot decode as {kind} (corrupt or not an image{f': {noise}' if noise else ''})", p)
        bgr = arr.ndim == 3
    if arr.size == 0 or arr.ndim < 2:
        raise InputError(f"zero-size image (shape {arr.shape})", p)
    return arr, bgr


def to_grey(image: np.ndarray, *, bgr: bool = False, name="image") -> np.ndarray:
    """The one colour-to-grey of fusedge: (H, W) as it is, (H, W, 3|4) to (H, W) grey in its own dtype.

    Colour uses ITU-R 601 luma, 0.299 R + 0.587 G + 0.114 B (``cv2.cvtColor`` for uint8, uint16 and
    float32; the same weights for float64); alpha is dropped; (H, W, 1|2) keeps channel 0.
    ``bgr`` says the channels are in OpenCV's BGR(A) order (an array decoded by OpenCV); arrays
    from elsewhere are RGB(A). Errors name ``name`` (a file or an argument).
    """
    arr = np.asarray(image)
    path = name
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8)  # bilevel TIFF: values 0/1, not rescaled
    if arr.dtype.kind not in "iuf":
        raise InputError(f"unsupported pixel type {arr.dtype}", path)
    if arr.ndim == 2:
        return arr
    if arr.ndim == 3 and arr.shape[2] in (1, 2):  # grey, grey + alpha
        return np.ascontiguousarray(arr[:, :, 0])
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        if arr.dtype in _CVT_DTYPES:
            if arr.shape[2] == 3:
                code = cv2.COLOR_BGR2GRAY if bgr else cv2.COLOR_RGB2GRAY
            else:
                code = cv2.COLOR_BGRA2GRAY if bgr else cv2.COLOR_RGBA2GRAY
            return cv2.cvtColor(np.ascontiguousarray(arr), code)
        if arr.dtype == np.float64:
            w = _GREY_WEIGHTS_RGB[::-1] if bgr else _GREY_WEIGHTS_RGB
            return arr[:, :, :3] @ w
        raise InputError(f"colour image of type {arr.dtype}: grey conversion needs uint8, uint16, float32 or float64", path)
    raise InputError(f"unsupported image layout (shape {arr.shape})", path)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an intensity image as a 2-D array in its stored dtype.

    Parameters
    ----------
    path : path-like
        ``.png .tif .tiff .bmp .jpg .jpeg``. 8/16-bit grey or colour, float32/float64 TIFF.

    Returns
    -------
    ndarray of shape (H, W)
        uint8, uint16 or float as stored (never rescaled); colour converted to grey with
        ``cv2.cvtColor`` in the same dtype (alpha dropped). A 1-bit TIFF gives uint8 0/1.

    Raises
    ------
    InputError
        Missing, empty, undecodable or zero-size file, unsupported suffix or pixel type.
    """
    p = Path(path)
    if suffix_of(p) not in IMAGE_SUFFIXES:
        raise InputError(f"unsupported image format '{suffix_of(p)}'; supported: {' '.join(IMAGE_SUFFIXES)}", p)
    data = read_input_bytes(p)
    arr, bgr = decode_raster(data, p)
    return to_grey(arr, bgr=bgr, name=p)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    import zlib

    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(data, zlib.crc32(kind)).to_bytes(4, "big")


def _deflate_module():
    """The deflate encoder of the fast PNG: ISA-L's (``isal.isal_zlib``, level 1: about 4 x zlib's
    level-1 speed and a smaller stream on an overlay), or the standard library's zlib where python-isal
    is not installed (level 1). Both write a standard raw deflate stream that any inflater reads."""
    try:
        from isal import isal_zlib

        return isal_zlib
    except ImportError:  # (a platform without its wheel)
        import zlib

        return zlib


def _compress_part(data, last: bool, out: list, k: int, z) -> None:
    c = z.compressobj(1, z.DEFLATED, -15)  # raw deflate, level 1
    out[k] = c.compress(data) + c.flush(z.Z_FINISH if last else z.Z_FULL_FLUSH)


def _png_fast(img: np.ndarray, parts: int = 2, deflate=None) -> bytes:
    """A PNG of a uint8/uint16 (H, W), (H, W, 3) RGB or (H, W, 4) RGBA image: "up" row filter, deflate
    level 1 (``deflate``: a zlib-like module, default :func:`_deflate_module`), the rows deflated in
    ``parts`` threads (the encoders release the GIL) as consecutive pieces of one deflate stream (each
    but the last ends on a full flush, so the next starts byte-aligned with no back-reference across
    the cut; the stream's Adler-32 covers the whole). Lossless; read back by any PNG decoder (tested
    against OpenCV's). The file's bytes are :func:`_png_fast_pieces` joined."""
    return b"".join(_png_fast_pieces(img, parts, deflate))


def _png_fast_pieces(img: np.ndarray, parts: int = 2, deflate=None) -> list:
    """:func:`_png_fast` as the consecutive pieces of the file (the deflated parts as they came, the
    chunks' lengths and CRCs around them), for a writer to write one after the other: joining 1.6 MB
    of pieces into one IDAT chunk, and that into the file, are two copies of it."""
    import threading
    import zlib

    z = deflate or _deflate_module()
    h, w = img.shape[:2]
    ch = 1 if img.ndim == 2 else img.shape[2]
    if ch == 3 and img.dtype == np.uint8 and img[:, :, ::-1].flags.c_contiguous:
        # The channel-reversed view of a BGR array (an OpenCV drawing written as RGB): OpenCV's swap,
        # not NumPy's copy of a negative-stride axis (~10 ms on 1600 x 1200 x 3)
        rows = cv2.cvtColor(img[:, :, ::-1], cv2.COLOR_BGR2RGB)
    else:
        rows = np.ascontiguousarray(img.astype(">u2", copy=False) if img.dtype == np.uint16 else img)
    rows = rows.view(np.uint8).reshape(h, -1)
    f = np.empty((h, rows.shape[1] + 1), np.uint8)
    f[:, 0] = 2  # filter type "up": each byte minus the one above (modulo 256)
    f[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=f[1:, 1:])
    flat = memoryview(f.reshape(-1))
    cuts = [round(h * k / parts) * f.shape[1] for k in range(parts + 1)]
    out = [b""] * parts
    threads = [threading.Thread(target=_compress_part, args=(flat[cuts[k]:cuts[k + 1]], k == parts - 1, out, k, z))
               for k in range(parts - 1)]
    for t in threads:
        t.start()
    _compress_part(flat[cuts[-2]:cuts[-1]], True, out, parts - 1, z)
    adler = z.adler32(flat)
    for t in threads:
        t.join()
    ihdr = (w.to_bytes(4, "big") + h.to_bytes(4, "big")
            + bytes([16 if img.dtype == np.uint16 else 8, {1: 0, 3: 2, 4: 6}[ch], 0, 0, 0]))
    idat = [b"\x78\x01", *out, adler.to_bytes(4, "big")]
    crc = zlib.crc32(b"IDAT")
    for piece in idat:
        crc = zlib.crc32(piece, crc)
    size = sum(len(piece) for piece in idat)
    return [b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + size.to_bytes(4, "big") + b"IDAT", *idat,
            crc.to_bytes(4, "big") + _png_chunk(b"IEND", b"")]


def write_image(path: str | os.PathLike, image: np.ndarray, *, compression: str = "small") -> Path:
    """Write an image atomically: PNG (uint8/uint16) or TIFF (uint8/uint16/float32/float64).

    Parameters
    ----------
    path : path-like
        ``.png``, ``.tif`` or ``.tiff``.
    image : ndarray of shape (H, W), or (H, W, 3) RGB / (H, W, 4) RGBA
        Values are written as they are (no rescaling). TIFF is zlib-compressed.
    compression : {"small", "fast", "none"}
        "small" (default): OpenCV's default PNG zlib level, zlib-compressed TIFF. "fast": PNG with zlib
        level 1 and the "up" row filter (for previews such as the measure overlay: faster to encode
        than the default, and smaller), an image over 1 MB deflated in two threads (the two halves of
        its rows: about half the time on two idle cores), TIFF as "small". "none": PNG stored without
        compression or row filters, TIFF without zlib (about 10 x faster to write a 1.3 MP image, twice
        the size). Every choice is lossless.

    Returns
    -------
    Path
        ``path``.
    """
    p = Path(path)
    sfx = suffix_of(p)
    if sfx not in IMAGE_WRITE_SUFFIXES:
        raise InputError(f"cannot write image format '{sfx}'; supported: {' '.join(IMAGE_WRITE_SUFFIXES)}", p)
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)) or img.size == 0:
        raise ShapeError(f"must be (H, W), (H, W, 3) or (H, W, 4) and non-empty, got {img.shape}", "image")
    if sfx == ".png":
        if img.dtype not in (np.uint8, np.uint16):
            raise ShapeError(f"PNG holds uint8 or uint16, got {img.dtype} (write float images as .tif)", "image")
        if compression == "fast":
            return write_bytes_atomic(p, _png_fast_pieces(img, parts=2 if img.nbytes > 1 << 20 else 1))
        if img.ndim == 3:
            img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
        opts = {"small": [], "fast": [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP],
                "none": [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]}
        if compression not in opts:
            raise ValueError(f"compression must be one of {', '.join(opts)}, got {compression!r}")
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), opts[compression])
        if not ok:
            raise InputError("OpenCV could not encode the image as PNG", p)
        return write_bytes_atomic(p, buf.tobytes())
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise ShapeError(f"TIFF output holds uint8, uint16, float32 or float64, got {img.dtype}", "image")
    import tifffile

    with atomic_path(p) as tmp:
        tifffile.imwrite(tmp, img, photometric="rgb" if img.ndim == 3 else "minisblack",
                         compression=None if compression == "none" else "zlib")
    return p
