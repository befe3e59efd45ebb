"""Range (depth) images: one z value per pixel, read to float64 mm with NaN for no data.

Integer images (16-bit PNG/TIFF from RGB-D and structured-light sensors) store *counts*; the
scale in mm per count is not in the file, so the caller must give it
(``depth_scale_mm_per_count``, ``--depth-scale`` on the command line). Examples: TUM RGB-D
PNGs hold 5000 counts per metre -> 0.2 mm/count; Kinect/OpenNI 16-bit TIFFs hold mm -> 1.0.
Float TIFF and ``.npy`` hold mm already (multiplied by the scale if one is given).
A stored 0 or NaN (and inf) means "no measurement" and becomes NaN.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.io._registry import load_npy, positive_scale, read_input_bytes, suffix_of
from fusedge.io.images import decode_raster

__all__ = ["read_range_image", "RANGE_IMAGE_SUFFIXES"]

RANGE_IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".npy")


def read_range_image(path: str | os.PathLike, *, depth_scale_mm_per_count: float | None = None,
                     zero_is_valid: bool = False) -> np.ndarray:
    """Read a range image as z in mm.

    Parameters
    ----------
    path : path-like
        ``.png``, ``.tif``/``.tiff`` (single channel) or ``.npy`` (2-D).
    depth_scale_mm_per_count : float > 0, optional
        mm per stored count. Required for integer images; for float images a factor applied to
        the stored values (which are taken as mm when it is None).
    zero_is_valid : bool
        A height map (0 = the platform): only NaN/inf are missing.  Default: a depth map, where
        0 means no return.

    Returns
    -------
    ndarray of shape (H, W), float64
        z in mm, NaN where the file holds 0 (unless ``zero_is_valid``), NaN or inf.

    Raises
    ------
    InputError
        Unreadable file, unsupported suffix, not single-channel, integer data without a scale,
        bad scale, or no valid pixel ("no valid depth").
    """
    p = Path(path)
    sfx = suffix_of(p)
    if sfx not in RANGE_IMAGE_SUFFIXES:
        raise InputError(f"unsupported range-image format '{sfx}'; supported: {' '.join(RANGE_IMAGE_SUFFIXES)}", p)
    scale = depth_scale_mm_per_count
    if scale is not None:
        scale = positive_scale(scale, "depth_scale_mm_per_count", " (mm per count)")
    data = read_input_bytes(p)
    if sfx == ".npy":
        arr = load_npy(data, p)
    else:
        arr, _ = decode_raster(data, p)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise InputError(f"range image must be single-channel (H, W), got shape {arr.shape}", p)
    if arr.size == 0:
        raise InputError(f"zero-size range image (shape {arr.shape})", p)
    kind = arr.dtype.kind
    if kind in "iu":
        if scale is None:
            raise InputError(
                f"{arr.dtype} range image holds integer counts, not mm: pass --depth-scale "
                "(mm per count, e.g. 0.2 for 5000 counts/m, 1.0 for counts in mm)",
                p,
            )
        missing = (arr == 0) & (not zero_is_valid)
        z = arr.astype(np.float64) * scale
    elif kind == "f":
        missing = ((arr == 0) & (not zero_is_valid)) | ~np.isfinite(arr)
        z = arr.astype(np.float64)
        if scale is not None:
            with np.errstate(over="ignore"):
                z *= scale
    else:
        raise InputError(f"unsupported range-image pixel type {arr.dtype}", p)
    missing |= ~np.isfinite(z)
    z[missing] = np.nan
    if missing.all():
        raise InputError(f"no valid depth (all {arr.size} pixels are {'NaN' if zero_is_valid else '0 or NaN'})", p)
    return z
