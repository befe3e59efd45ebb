"""3-D model/cloud -> 2-D range map by a 3x4 projection (the 2009 paper, section IV, eq. (4)-(5)).

The paper projects the 3-D edge points of the model onto a 2-D plane with a perspective matrix
before fusing them with the intensity edges. Here the whole cloud is projected (so that the range
edges can be detected on the projected depth): every point goes through the camera
(``fusedge.geometry.camera.Camera``, built from ``{"P": 3x4}`` or K/dist/R/t), and a z-buffer keeps
the nearest depth per pixel. Pixels with no point within the support distance stay invalid; the
others are filled from the nearest projected point (the interpolated depth the LoG runs on). The
support distance grows with the cloud's own spacing in the image: a cloud sparser than the pixels
(a probe pitch of 3 px, say) leaves no false no-data holes between its points, which would
otherwise each become a ring of range edges.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera


def projected_spacing_px(hit: np.ndarray, max_points: int = 20000) -> float:
    """Median distance (px) from a pixel holding a point to the nearest other such pixel.

    1 for a cloud at least as dense as the pixels; the probe pitch in px for a sparser one. Up to
    ``max_points`` pixels (a regular subsample) are queried against all of them.
    """
    from scipy.spatial import cKDTree

    rr, cc = np.nonzero(hit)
    if len(rr) < 2:
        return 1.0
    pts = np.column_stack([cc, rr]).astype(np.float64)
    q = pts[:: max(1, len(pts) // max_points)]
    d, _ = cKDTree(pts).query(q, k=2)
    return float(np.median(d[:, 1]))


def _isolated_spikes(zbuf: np.ndarray, hit: np.ndarray, n_mads: float, k: int = 8) -> tuple[np.ndarray, float]:
    """(hit pixels that are isolated outliers among their ``k`` nearest hit pixels (see ``spike_mads``),
    the spacing of the hit pixels as :func:`projected_spacing_px` gives it, from the same neighbours)."""
    from scipy.spatial import cKDTree

    none = np.zeros_like(hit)
    rr, cc = np.nonzero(hit)
    if len(rr) <= k:
        return none, projected_spacing_px(hit)
    xy = np.column_stack([cc, rr]).astype(np.float64)
    z = zbuf[rr, cc]
    dist, nb = cKDTree(xy).query(xy, k=k + 1)
    spacing = float(np.median(dist[:, 1]))
    res = z - np.median(z[nb[:, 1:]], axis=1)
    mad = 1.4826 * float(np.median(np.abs(res - np.median(res))))
    out = np.abs(res) > n_mads * mad if mad > 0 else np.zeros(len(res), bool)
    if not out.any():
        return none, spacing
    flagged = none.copy()
    flagged[rr[out], cc[out]] = True
    # patches of the spacing's size: flagged neighbouring points (a line along a step) touch
    size = max(1, int(np.ceil(spacing))) + 1
    lab, n = ndimage.label(ndimage.binary_dilation(flagged, np.ones((size, size), bool)), np.ones((3, 3), int))
    area = np.bincount(lab.ravel(), minlength=n + 1)
    small = area <= 2 * size * size  # one or two points; a depth step's mixed pixels make long lines
    small[0] = False
    return flagged & small[lab], spacing


def project_cloud_to_range(points_mm, camera: Camera, *, image_size=None,
                           support_px: float = 2.0, reduce: str = "mean",
                           spike_mads: float | None = 6.0) -> tuple[np.ndarray, np.ndarray]:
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
        Pixels farther than this from every projected point are invalid (NaN); at least the
        cloud's median nearest-neighbour spacing in the image + 1 px.
    reduce : {"mean", "min"}
        Depth of a pixel from the points that fall in it: their mean (default: a mixed pixel at a
        depth step gets the area-weighted depth, so the LoG edge is unbiased; right for a
        single-view cloud or a height map) or the nearest (z-buffer: hides back surfaces of a
        multi-view model, but moves depth edges up to half a pixel towards the background).
    spike_mads : float or None
        Drop isolated outlier points first: pixels whose depth differs from the median of their 8
        nearest pixels with a point by more than this many robust standard deviations (MAD) of
        those differences, alone or in pairs (a depth step's mixed pixels form long lines and are
        kept). None keeps every point.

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
    if spike_mads is not None:
        spikes, spacing_px = _isolated_spikes(zbuf, hit, spike_mads)
        hit &= ~spikes
        zbuf[spikes] = np.inf
    else:
        spacing_px = projected_spacing_px(hit)
    dist, idx = ndimage.distance_transform_edt(~hit, return_indices=True)
    filled = zbuf[tuple(idx)]
    valid = dist <= max(float(support_px), spacing_px + 1.0)
    out = np.where(valid, filled, np.nan)
    return out, valid
