"""Edge maps of the two modalities (the 2009 fusion paper, section III A-B).

* Range edges: Laplacian of Gaussian on the (hole-filled, interpolated) depth map; an edge is a
  zero crossing of the LoG whose jump is at least that of an ideal depth step of ``min_step_mm``.
  Sub-pixel position by linear interpolation of the zero crossing.
* Intensity edges: Canny (OpenCV) on the grey image for the pixel mask; sub-pixel positions from
  :func:`fusedge.edges2d.subpixel.canny_subpixel` (the project's one sub-pixel Canny).

Both return an :class:`EdgeMap` with pixel mask, sub-pixel points (x=col, y=row) and unit normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from fusedge.errors import InputError


@dataclass(frozen=True)
class EdgeMap:
    """Edge pixels of one image.

    Attributes
    ----------
    mask : ndarray (H, W) bool
        Edge pixels.
    points_px : ndarray (N, 2) float64
        Sub-pixel edge positions (x=col, y=row), one per edge pixel (same order as ``pixels_px``;
        intensity edges: the pixels the sub-pixel refinement could place).
    pixels_px : ndarray (N, 2) int
        The edge pixels (x, y).
    normals : ndarray (N, 2) float64
        Unit normals across the edge (gradient direction).
    strength : ndarray (N,)
        LoG jump (range, mm/px^2) or gradient magnitude (intensity, grey levels/px).
    """

    mask: np.ndarray
    points_px: np.ndarray
    pixels_px: np.ndarray
    normals: np.ndarray
    strength: np.ndarray

    @property
    def n_points(self) -> int:
        return int(len(self.points_px))


def fill_depth_holes(depth: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Interpolate invalid depth (NaN, inf, <= 0) from the nearest valid pixel.

    Returns a float64 copy. Raises InputError when no pixel is valid.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise InputError(f"range image must be 2-D, got shape {d.shape}")
    ok = np.isfinite(d) & (d > 0) if valid is None else (np.asarray(valid, bool) & np.isfinite(d))
    if not ok.any():
        raise InputError("range image has no valid pixel")
    if ok.all():
        return d.copy()
    idx = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
    return d[tuple(idx)]


def _drop_short(mask: np.ndarray, min_length_px: int) -> np.ndarray:
    """Remove 8-connected edge fragments with fewer than ``min_length_px`` pixels."""
    if min_length_px <= 1 or not mask.any():
        return mask
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_length_px
    keep[0] = False
    return keep[lab]


def _log_step_jump(sigma_px: float, step: float) -> float:
    """The LoG jump across the zero crossing of an ideal 1-D step of height ``step``."""
    n = int(8 * sigma_px) + 8
    prof = np.zeros((9, 2 * n))
    prof[:, n:] = step
    L = ndimage.gaussian_laplace(prof, sigma_px, mode="nearest", truncate=6.0)[4]
    return float(abs(L[n] - L[n - 1]))


def range_edges(depth_mm: np.ndarray, *, sigma_px: float = 1.5, min_step_mm: float | None = None,
                valid: np.ndarray | None = None, min_length_px: int = 8, height: bool = False,
                nodata: str = "fill") -> EdgeMap:
    """LoG zero-crossing edges of a depth map.

    Parameters
    ----------
    depth_mm : ndarray (H, W)
        Depth (or height) in mm; invalid pixels (NaN, inf, <= 0) are filled from their neighbours.
    sigma_px : float
        LoG scale in pixels.
    min_step_mm : float, optional
        Smallest depth step reported (the same everywhere). Default, per pixel: max(1 mm, 10 x the
        depth noise (MAD of the second difference), 4 x the depth quantum at that depth), where the
        quantum is modelled as c z^2 (structured-light sensors quantise disparity) with c the 25th
        percentile of (non-zero neighbour step) / z^2.
    valid : ndarray (H, W) bool, optional
        Pixels that carry a measurement (default: finite and > 0).
    min_length_px : int
        Edge fragments (8-connected) shorter than this are dropped (sensor speckle).
    height : bool
        The map is a height map (``fusedge reconstruct laser``'s ``height.tiff``): 0 is a valid
        height (the platform), only NaN/inf is invalid, and there is no depth quantum.
    nodata : {"fill", "background"}
        "fill": invalid pixels take the value of the nearest valid one (the paper's interpolated
        depth: no edge at a data/no-data border). "background": they are a constant background
        behind all the data -- for a height map with no negative height the platform at 0, for a
        depth map a plane well behind the farthest point -- so every data/no-data border is a
        depth edge (a height map whose platform 0 was read as "no data").
    """
    if sigma_px <= 0:
        raise InputError(f"sigma_px must be > 0, got {sigma_px}")
    if nodata not in ("fill", "background"):
        raise InputError(f"nodata must be 'fill' or 'background', got {nodata!r}")
    raw = np.asarray(depth_mm, dtype=np.float64)
    if valid is not None:
        ok = np.asarray(valid, bool)
    else:
        ok = np.isfinite(raw) if height else np.isfinite(raw) & (raw > 0)
    if height:
        raw = -raw  # as a depth: the higher pixel is the nearer one, which owns the edge
    d = fill_depth_holes(raw, ok)
    if min_step_mm is None:
        # noise from the second difference of the depth (robust, MAD)
        dd = d[:, 2:] - 2 * d[:, 1:-1] + d[:, :-2]
        noise = 1.4826 * float(np.median(np.abs(dd - np.median(dd)))) / np.sqrt(6.0)
        min_step_mm = max(1.0, 10.0 * noise)
        # depth quantisation of structured-light sensors grows as z^2 (uniform in disparity):
        # estimate the quantum / z^2 from the smallest non-zero steps between neighbours
        rel = 0.0  # a height map has no depth quantum
        if not height:
            both = ok[:, 1:] & ok[:, :-1]
            steps = np.abs(np.diff(raw, axis=1))[both]
            z2 = (raw[:, 1:][both]) ** 2
            nz = steps > 1e-6
            # (only when most neighbours differ: noise-free data has non-zero steps at its edges only)
            if nz.mean() > 0.08:
                rel = float(np.percentile(steps[nz] / z2[nz], 25))
        step_map = np.maximum(float(min_step_mm), 4.0 * rel * d ** 2)
    else:
        step_map = np.full(d.shape, float(min_step_mm))
    if nodata == "background" and not ok.all():
        # the no-data area as a constant background behind all the data: for a height map the
        # platform at 0 (when no height is negative; the mixed pixels at the border then locate the
        # edge to a fraction of a pixel), for a depth map a plane well behind the farthest point
        lo, hi = np.percentile(d[ok], [1, 99])
        far = float(d[ok].max()) + max(20.0 * float(np.max(step_map)), 0.2 * float(hi - lo))
        if height and float(d[ok].max()) <= 0:
            far = 0.0
        d = np.where(ok, d, far)
    thr_map = _log_step_jump(sigma_px, 1.0) * 0.5 * step_map
    L = ndimage.gaussian_laplace(d, sigma_px, mode="nearest", truncate=6.0)
    h, w = L.shape
    best = np.zeros((h, w))          # jump of the strongest zero crossing owned by each pixel
    offs = np.zeros((h, w, 2))       # its sub-pixel offset
    for axis, (dx, dy) in ((1, (1, 0)), (0, (0, 1))):
        a = L[:, :-1] if axis == 1 else L[:-1, :]
        b = L[:, 1:] if axis == 1 else L[1:, :]
        jump = np.abs(a - b)
        ta = thr_map[:, :-1] if axis == 1 else thr_map[:-1, :]
        zc = (np.sign(a) != np.sign(b)) & (jump > ta)
        t = np.where(zc, a / np.where(zc, a - b, 1.0), 0.0)     # zero at a + t (b - a)
        rr, cc = np.nonzero(zc)
        tt = t[rr, cc]
        jj = jump[rr, cc]
        own_a = tt <= 0.5                                        # the nearer pixel owns the crossing
        r_own = np.where(own_a, rr, rr + dy)
        c_own = np.where(own_a, cc, cc + dx)
        off = np.where(own_a, tt, tt - 1.0)
        upd = jj > best[r_own, c_own]
        best[r_own[upd], c_own[upd]] = jj[upd]
        offs[r_own[upd], c_own[upd]] = np.column_stack([off[upd] * dx, off[upd] * dy])
    # a real step also has a steep smoothed slope at its zero crossing (an ideal step of height h
    # has max slope h / (sigma sqrt(2 pi))); this rejects the ripples of the LoG's tails
    g = ndimage.gaussian_filter(d, sigma_px, mode="nearest")
    gy, gx = np.gradient(g)
    slope = np.hypot(gx, gy)
    mask = (best > 0) & (slope >= 0.5 * step_map / (sigma_px * np.sqrt(2 * np.pi)))
    # only where the measurement is real (not inside filled holes)
    mask &= ndimage.binary_dilation(ok, iterations=1)
    mask = _drop_short(mask, min_length_px)
    rr, cc = np.nonzero(mask)
    n = np.column_stack([gx[rr, cc], gy[rr, cc]])
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(nn > 0, n / np.where(nn > 0, nn, 1), [1.0, 0.0])
    # sub-pixel: move along the normal by the projection of the axis offset (one axis crossing)
    o = offs[rr, cc]
    pts = np.column_stack([cc, rr]).astype(np.float64) + o
    return EdgeMap(mask, pts, np.column_stack([cc, rr]), n, best[rr, cc])


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3|4) RGB(A) image -> (H, W) float64 grey (:func:`fusedge.io.images.to_grey`)."""
    from fusedge.io.images import to_grey as luma

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = luma(img.astype(np.float64), name="intensity")  # float: no rounding to the input dtype
    if img.ndim != 2:
        raise InputError(f"intensity image must be (H, W) or (H, W, 3), got shape {img.shape}")
    img = img.astype(np.float64)
    if not np.isfinite(img).all():
        raise InputError("intensity image contains NaN or inf")
    return img


#: OpenCV's 3x3 Sobel without a scale is 8x the gradient in grey levels per px (the unit of
#: :func:`fusedge.edges2d.subpixel.canny_subpixel`'s thresholds and magnitudes).
SOBEL_GAIN = 8.0


def intensity_edges(image: np.ndarray, *, sigma_px: float = 1.0, low: float | None = None,
                    high: float | None = None) -> EdgeMap:
    """Canny edges of an intensity image with sub-pixel positions.

    The pixel mask is OpenCV's Canny (its closed contours bound the regions the fusion matches);
    the sub-pixel points are those of :func:`fusedge.edges2d.subpixel.canny_subpixel` with the same
    thresholds (the project's one sub-pixel Canny: a log-parabola along the pixel axis, about 0.01 px
    on a blurred step), one point per edge pixel the refinement could place.

    Parameters
    ----------
    image : ndarray (H, W) or (H, W, 3)
        Grey or colour image (any numeric dtype; rescaled to 0-255).
    sigma_px : float
        Gaussian pre-smoothing.
    low, high : float, optional
        Hysteresis thresholds on the Sobel gradient magnitude of the 0-255 smoothed image
        (L2 norm, ``cv2.Canny`` with ``L2gradient``). Default: Otsu's threshold of the
        gradient magnitude x 0.6 for ``high`` (so that soft shadow edges are kept) and 0.5 x that
        for ``low``.

    Returns
    -------
    EdgeMap
        ``strength``: the gradient magnitude at the sub-pixel peak, in the units of ``low`` / ``high``.
    """
    from fusedge.edges2d.subpixel import canny_subpixel

    g = to_grey(image)
    lo, hi = float(g.min()), float(g.max())
    if hi - lo <= 0:
        raise InputError("intensity image is constant: no edges")
    if np.asarray(image).dtype != np.uint8:
        g = (g - lo) * (255.0 / (hi - lo))
    s = cv2.GaussianBlur(g.astype(np.float32), (0, 0), sigma_px) if sigma_px > 0 else g.astype(np.float32)
    gx = cv2.Sobel(s, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(s, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    if high is None:
        m8 = np.clip(mag / max(float(mag.max()), 1e-9) * 255.0, 0, 255).astype(np.uint8)
        otsu, _ = cv2.threshold(m8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        high = 0.6 * float(otsu) / 255.0 * float(mag.max())
    if low is None:
        low = 0.5 * high
    dx16 = np.rint(gx).astype(np.int16)
    dy16 = np.rint(gy).astype(np.int16)
    mask = cv2.Canny(dx16, dy16, float(low), float(high), L2gradient=True) > 0
    e = canny_subpixel(g, sigma_px=sigma_px, high=float(high) / SOBEL_GAIN, low=float(low) / SOBEL_GAIN)
    pixels = np.rint(e.uv_px).astype(np.int64)
    return EdgeMap(mask, e.uv_px, pixels, e.normal, SOBEL_GAIN * e.magnitude)
