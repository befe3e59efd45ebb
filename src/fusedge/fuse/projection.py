"""3-D model/cloud -> 2-D range map by a 3x4 projection (the 2009 paper, section IV, eq. (4)-(5)).

The paper projects the 3-D edge points of the model onto a 2-D plane with a perspective matrix
before fusing them with the intensity edges. Here the whole cloud is projected (so that the range
edges can be detected on the projected depth): every point goes through the camera
(``fusedge.geometry.camera.Camera``, built from ``{"P": 3x4}`` or K/dist/R/t), and a z-buffer keeps
the nearest depth per pixel. Pixels with no point within ``support_px`` stay invalid; the others
are filled from the nearest projected point (the interpolated depth the LoG runs on).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera


def project_cloud_to_range(points_mm, camera: Camera, *, image_size=None,
                           support_px: float = 2.0, reduce: str = "mean") -> tuple[np.ndarray, np.ndarray]:
    """Project a cloud to a depth map on the camera's pixel grid.

    Parameters
    ----------
    points_mm : array (N, 3)
    camera : Camera
        Projection (``Camera.from_projection_matrix(P)`` for a bare 3x4 P).
    image_size : (W, H), optional
        Grid size; default the camera's ``image_size``, else the bounding box of the projections
        (then pixel (0, 0) is the camera's pixel (0, 0): the projections must be non-negative).
    support_px : float
        Pixels farther than this from every projected point are invalid (NaN).
    reduce : {"mean", "min"}
        Depth of a pixel from the points that fall in it: their mean (default: a mixed pixel at a
        depth step gets the area-weighted depth, so the LoG edge is unbiased; right for a
        single-view cloud or a height map) or the nearest (z-buffer: hides back surfaces of a
        multi-view model, but moves depth edges up to half a pixel towards the background).

    Returns
    -------
    (range_mm (H, W) float64 with NaN where invalid, valid (H, W) bool)
    """
    if reduce not in ("mean", "min"):
        raise InputError(f"reduce must be 'mean' or 'min', got {reduce!r}")
    p = np.asarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise InputError(f"cloud must be (N >= 1, 3), got shape {p.shape}")
    uv, depth = camera.project(p, return_depth=True)
    ok = np.isfinite(uv).all(axis=1) & np.isfinite(depth) & (depth > 0)
    if not ok.any():
        raise InputError("no cloud point projects in front of the camera (check the calibration)")
    uv, depth = uv[ok], depth[ok]
    size = image_size if image_size is not None else camera.image_size
    if size is None:
        mx = np.ceil(uv.max(axis=0)).astype(int) + 1
        if mx.min() <= 1 or mx.max() > 20000:
            raise InputError(f"projected cloud spans an unusable pixel range (max {mx.tolist()})")
        size = (int(mx[0]), int(mx[1]))
    w, h = int(size[0]), int(size[1])
    col = np.rint(uv[:, 0]).astype(np.int64)
    row = np.rint(uv[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    if np.count_nonzero(inside) < 10:
        raise InputError(f"only {int(np.count_nonzero(inside))} cloud points project into the {w}x{h} image")
    col, row, depth = col[inside], row[inside], depth[inside]
    flat = row * w + col
    if reduce == "min":
        zbuf = np.full(h * w, np.inf)
        np.minimum.at(zbuf, flat, depth)
    else:
        cnt = np.bincount(flat, minlength=h * w).astype(np.float64)
        sm = np.bincount(flat, weights=depth, minlength=h * w)
        with np.errstate(invalid="ignore", divide="ignore"):
            zbuf = np.where(cnt > 0, sm / cnt, np.inf)
    zbuf = zbuf.reshape(h, w)
    hit = np.isfinite(zbuf)
    dist, idx = ndimage.distance_transform_edt(~hit, return_indices=True)
    filled = zbuf[tuple(idx)]
    valid = dist <= support_px
    out = np.where(valid, filled, np.nan)
    return out, valid
