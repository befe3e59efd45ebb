"""Canny edges refined to sub-pixel positions (gradient-maximum interpolation).

For every Canny edge pixel a parabola through the gradient magnitude of the pixel and its two
neighbours along the image axis closest to the gradient direction gives where the edge crosses that
row (or column). Along any line across a straight blurred step the magnitude peaks on the step, so
no interpolation between pixels is needed, and a parabola on the log-magnitude locates the peak
of its Gaussian profile exactly. This avoids the periodic error of interpolating the
magnitude along the gradient direction (measured: up to 0.1 px at 40 degrees, against 0.01 px here).
For a symmetric blur the gradient maximum lies on the step whatever the grey levels on either side,
so the position does not depend on the local contrast (unlike an iso-level contour).

Reference: F. Devernay, "A non-maxima suppression method for edge detection with sub-pixel accuracy",
INRIA RR-2724, 1995.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusedge._scratch import aligned_empty, work_buffer
from fusedge.geometry.stats import median_and_quantile  # np.median and np.quantile by partitions


@dataclass(frozen=True)
class SubpixelEdges:
    """Sub-pixel edge points.

    uv_px : (N, 2) float64 (x, y) = (col, row), full-image coordinates
    normal : (N, 2) unit gradient direction, pointing toward the brighter side
    magnitude : (N,) gradient magnitude (grey levels per px, after the pre-smoothing)
    """

    uv_px: np.ndarray
    normal: np.ndarray
    magnitude: np.ndarray

    def __len__(self) -> int:
        return len(self.uv_px)

    def select(self, keep: np.ndarray) -> "SubpixelEdges":
        """The points of ``keep`` (a bool mask or indices), by ``take`` (the same rows; a row gather of an
        (N, 2) array by a mask or a fancy index costs 10-25x more)."""
        keep = np.asarray(keep)
        i = keep.ravel().nonzero()[0] if keep.dtype == bool else keep
        return SubpixelEdges(self.uv_px.take(i, axis=0), self.normal.take(i, axis=0), self.magnitude.take(i))


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = img.shape
    x = np.clip(x, 0, w - 1.000001)
    y = np.clip(y, 0, h - 1.000001)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    a = img[y0, x0]
    b = img[y0, x0 + 1]
    c = img[y0 + 1, x0]
    d = img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def gradients(image: np.ndarray, *, sigma_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian pre-smoothing then Sobel; float32 (gx, gy) in grey levels per px."""
    f = image.astype(np.float32)
    if sigma_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8, borderType=cv2.BORDER_REFLECT)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8, borderType=cv2.BORDER_REFLECT)
    return gx, gy


def _tile_gradients(image, mask, bbox, sigma_px, min_size=5):
    """Gradients of one region of interest on its padded crop: ``(px0, py0, gx, gy, mag, win, m)`` or None;
    ``win`` the region's (rows, columns) slices in the crop, ``m`` its bool mask there (None: all of it)."""
    H, W = image.shape[:2]
    x0, y0, x1, y1 = (0, 0, W, H) if bbox is None else [int(v) for v in bbox]
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 - x0 < min_size or y1 - y0 < min_size:
        return None
    # Pad the crop so that the smoothing and the +-1 px interpolation see real data.
    pad = int(np.ceil(3 * sigma_px)) + 3
    px0, py0, px1, py1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, W), min(y1 + pad, H)
    gx, gy = gradients(image[py0:py1, px0:px1], sigma_px=sigma_px)
    # (np.hypot on float32 costs ~20x more) Into a 64-byte aligned array: OpenCV's IPP magnitude rounds
    # differently (1 ulp, ~0.4 % of the pixels) by the alignment of its output, which NumPy's allocator
    # leaves to the heap's state: the same image could give other edges from one call to the next.
    mag = cv2.magnitude(gx, gy, magnitude=aligned_empty(gx.shape, np.float32))
    win = (slice(y0 - py0, y1 - py0), slice(x0 - px0, x1 - px0))
    # (the mask as the region's bool flags, of its shape: where it is not, the error of assigning it there)
    m = None if mask is None else np.broadcast_to(np.asarray(mask, bool), (y1 - y0, x1 - x0))
    return px0, py0, gx, gy, mag, win, m


def _subpixel_points(xs, ys, gxf, gyf, magf, w, h, base=0):
    """Sub-pixel positions (crop coordinates), unit normals and peak magnitudes of edge pixels, and the
    indices of the pixels placed. ``gxf, gyf, magf``: a crop's raveled gradients, or several crops'
    concatenated (``base``: each pixel's crop's offset in them); ``w, h``: each pixel's crop size
    (numbers for one crop, arrays for several: the same operations on every pixel in one pass)."""
    inside = ((xs > 0) & (xs < w - 1) & (ys > 0) & (ys < h - 1)).ravel().nonzero()[0]
    xs, ys = xs.take(inside), ys.take(inside)
    if np.ndim(w):
        w = w.take(inside)
    if np.ndim(base):
        base = base.take(inside)
    # Gathers by flat index (a fancy (rows, cols) index costs several times more).
    flat = base + ys * w + xs
    m0 = magf.take(flat).astype(np.float64)
    # the unit normal column by column (the values of an (N, 2) array divided by m0[:, None])
    mq = np.maximum(m0, 1e-12)
    nx, ny = gxf.take(flat).astype(np.float64), gyf.take(flat).astype(np.float64)
    nx /= mq
    ny /= mq
    # Along the pixel axis closer to the gradient (then the other one): a parabola through the
    # magnitude of the pixel and its two axis neighbours. Along any line crossing a straight blurred
    # step the magnitude peaks exactly on the step, and no interpolation between pixels is needed.
    along_x = np.abs(nx) >= np.abs(ny)
    # (the first axis on every pixel at once, the second on those it could not place: the same
    # arithmetic on each pixel as one pass per axis over the pixels still to place)
    u, v, peak, placed = xs.astype(np.float64), ys.astype(np.float64), m0.copy(), np.zeros(len(xs), bool)
    todo = None
    for attempt in range(2):
        if todo is not None and len(todo) == 0:
            break
        ax = along_x if todo is None else ~along_x.take(todo)  # second: the other axis
        wt = w if np.ndim(w) == 0 or todo is None else w.take(todo)
        step = np.where(ax, 1, wt)  # the flat offset of the axis neighbour
        f = flat if todo is None else flat.take(todo)
        mm = magf.take(f - step).astype(np.float64)
        mp = magf.take(f + step).astype(np.float64)
        c = m0 if todo is None else m0.take(todo)
        ok = (c >= mm) & (c >= mp) & (mm > 0) & (mp > 0)
        # Parabola on the log-magnitude: exact for the Gaussian profile of a Gaussian-blurred
        # step (no phase bias), where a parabola on the magnitude itself is off by up to 0.02 px.
        # (the pixel's own log from the first pass on the second: np.log's values, elementwise)
        with np.errstate(divide="ignore", invalid="ignore"):
            lm, lp = np.log(mm), np.log(mp)
            if todo is None:
                l0 = log_m0 = np.log(c)
            else:
                l0 = log_m0.take(todo)
            den = lm - 2 * l0 + lp
            off = 0.5 * (lm - lp) / den
        ok &= den < 0
        ok &= np.abs(off) <= 0.5
        if todo is None:
            placed |= ok
            o = np.where(ok, off, 0.0)  # (x + 0.0 == x: the pixels not placed keep their values, unused)
            np.add(u, o, out=u, where=ax)
            np.add(v, o, out=v, where=~ax)
            pk = c - 0.25 * (mm - mp) * off
            np.copyto(peak, pk, where=ok)
            todo = (~ok).ravel().nonzero()[0]
        else:
            idx = todo.take(ok.ravel().nonzero()[0])
            o, axo = off[ok], ax[ok]
            u[idx] += np.where(axo, o, 0.0)
            v[idx] += np.where(axo, 0.0, o)
            peak[idx] = c[ok] - 0.25 * (mm[ok] - mp[ok]) * o
            placed[idx] = True
    keep = placed.ravel().nonzero()[0]
    uv = np.empty((len(keep), 2))
    uv[:, 0], uv[:, 1] = u.take(keep), v.take(keep)
    n = np.empty((len(keep), 2))
    n[:, 0], n[:, 1] = nx.take(keep), ny.take(keep)
    return uv, n, peak.take(keep), inside.take(keep)



def _auto_high(vals, high_quantile: float, high_fraction_of_peak) -> float:
    """Canny's automatic high threshold from the gradient magnitudes ``vals`` at the ROI's pixels: their
    ``high_quantile`` (or ``high_fraction_of_peak`` of the 99.5 % quantile), at least 4x their median
    (one partition and one of the upper part: geometry.stats.median_and_quantile)."""
    med, ref = median_and_quantile(vals, 0.995 if high_fraction_of_peak is not None else high_quantile)
    if high_fraction_of_peak is not None:
        ref = high_fraction_of_peak * ref
    return float(max(ref, 4 * med, 1e-6))

def canny_subpixel(image: np.ndarray, *, mask: np.ndarray | None = None, bbox=None, tiles=None,
                   sigma_px: float = 1.0, high: float | None = None, low: float | None = None,
                   high_quantile: float = 0.9, high_fraction_of_peak: float | None = None) -> SubpixelEdges:
    """Canny edge pixels (the paper's 2-D detector) refined to sub-pixel positions.

    Parameters
    ----------
    image : (H, W) grey image, any dtype (not rescaled: thresholds are in its grey levels per px)
    mask : (h, w) bool, optional
        Region of interest within ``bbox`` (or the whole image); only its pixels are edges.
    bbox : (x0, y0, x1, y1), optional
        Work on ``image[y0:y1, x0:x1]`` (exclusive ends); outputs are in full-image coordinates.
    tiles : list of (mask, bbox), optional
        Instead of ``mask`` and ``bbox``: a region of interest given as disjoint pieces (a long
        oblique band cut into short pieces has a far smaller area than its bounding box). The
        thresholds are those of the whole region; points come in raster order, as for one piece.
    sigma_px : float
        Gaussian pre-smoothing before the Sobel gradient.
    high, low : float, optional
        Canny hysteresis thresholds on the gradient magnitude. Default: ``high`` is the
        ``high_quantile`` of the magnitude in the ROI (at least 4x its median), ``low = high / 2.5``.
    high_fraction_of_peak : float, optional
        Instead of the quantile: ``high`` is this fraction of the ROI's strongest gradient (its
        99.5th percentile), at least 4x the median. For ROIs that hold a strong edge and a weaker
        parallel one (a side-face strip): the quantile would rise above the weaker edge's peak.
    """
    if tiles is not None and len(tiles) > 1:
        return _canny_tiles(image, tiles, sigma_px, high, low, high_quantile, high_fraction_of_peak)
    empty = SubpixelEdges(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    if tiles is not None and not len(tiles):
        return empty
    t = (_tile_gradients(image, mask, bbox, sigma_px) if tiles is None else
         _tile_gradients(image, tiles[0][0], tiles[0][1], sigma_px, min_size=1))
    if t is None or (t[6] is not None and not t[6].any()):
        return empty
    px0, py0, gx, gy, mag, win, m = t
    if high is None:
        # the magnitude at the ROI's pixels (raster order; their quantiles do not depend on it), its median
        # and quantile by one partition and one of the upper part (geometry.stats.median_and_quantile)
        sub = mag[win]
        vals = sub.ravel() if m is None else sub[m]
        high = _auto_high(vals, high_quantile, high_fraction_of_peak)
    if low is None:
        low = high / 2.5
    # OpenCV's Canny on our own gradients (int16 via a common scale keeps any image dtype exact enough;
    # |g| <= magnitude, so the scaled values fit without clipping).
    scale = 16000.0 / max(float(mag.max()), 1e-9)
    # (the float32 product cast to int16 on output: the values of (gx * scale).astype(np.int16)
    # without the float32 temporary)
    dx, dy = np.empty(gx.shape, np.int16), np.empty(gy.shape, np.int16)
    np.multiply(gx, scale, out=dx, casting="unsafe")
    np.multiply(gy, scale, out=dy, casting="unsafe")
    # The edge pixels inside the ROI: Canny's output on the ROI's window, cut to its mask (OpenCV's AND
    # with the flags as 0 / 1 bytes), in raster order by OpenCV's findNonZero (the pixels and order of
    # np.flatnonzero of the crop's flags: fewer passes over the crop)
    ce = cv2.Canny(dx, dy, low * scale, high * scale, L2gradient=True)[win]
    if m is not None:
        ce = cv2.bitwise_and(ce, m.view(np.uint8))
    pts = cv2.findNonZero(ce)
    if pts is None:
        return empty
    pts = pts.reshape(-1, 2)
    xs = pts[:, 0].astype(np.intp) + win[1].start
    ys = pts[:, 1].astype(np.intp) + win[0].start
    uv, n, peak, _ = _subpixel_points(xs, ys, gx.ravel(), gy.ravel(), mag.ravel(), mag.shape[1], mag.shape[0])
    return SubpixelEdges(uv + np.array([px0, py0], float), n, peak)


def _canny_tiles(image, tiles, sigma_px, high, low, high_quantile, high_fraction_of_peak) -> SubpixelEdges:
    """:func:`canny_subpixel` on several pieces: each piece's padded crop's gradients (as
    :func:`_tile_gradients`), its ROI flags and Canny's output written into one flat buffer each, pieces one
    after another, so that the thresholds, the int16 scaling, the edge pixels and the sub-pixel step are one
    call each over every piece (no concatenation of the pieces' arrays). The same values, pixels and order
    as one piece at a time."""
    empty = SubpixelEdges(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    H, W = image.shape[:2]
    pad = int(np.ceil(3 * sigma_px)) + 3
    geo = []  # (crop box, the piece's box inside its crop, mask) of the pieces with ROI pixels
    for m, b in tiles:
        x0, y0, x1, y1 = (int(v) for v in b)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 - x0 < 1 or y1 - y0 < 1 or not m.any():
            continue
        px0, py0 = max(x0 - pad, 0), max(y0 - pad, 0)
        geo.append(((px0, py0, min(x1 + pad, W), min(y1 + pad, H)), (x0 - px0, y0 - py0, x1 - px0, y1 - py0), m))
    if not geo:
        return empty
    ws = np.array([g[0][2] - g[0][0] for g in geo])
    hs = np.array([g[0][3] - g[0][1] for g in geo])
    sizes = ws * hs
    # Each piece starts on a 64-byte boundary of the (64-byte aligned) buffers: cv2.magnitude (IPP) rounds
    # by the alignment of its output (1 ulp on a few weak gradients), so every piece's magnitude is
    # computed at the same alignment every call (and as into a fresh 64-byte aligned array of its own).
    # The gaps between pieces are never ROI pixels (their flags False, their magnitude 0).
    room = -(-sizes // 16) * 16
    starts = np.cumsum(room) - room
    total = int(room.sum())
    # (work buffers reused from call to call: fresh memory of this size costs more than the work in it;
    # fusedge._scratch)
    gxf, gyf, magf = (work_buffer(f"tiles.{k}", total, np.float32) for k in ("gx", "gy", "mag"))
    roif = work_buffer("tiles.roi", total, bool)
    roif[:] = False
    for s0, n_ in zip(starts.tolist(), sizes.tolist()):
        for f in (gxf, gyf, magf):  # (the gap after the piece: 0, no part of the maximum or the scaling)
            f[s0 + n_ : s0 + -(-n_ // 16) * 16] = 0.0
    views = []
    for ((px0, py0, px1, py1), (a0, b0, a1, b1), m), s0, w, h in zip(geo, starts.tolist(), ws.tolist(), hs.tolist()):
        v = slice(s0, s0 + w * h)
        gx, gy, mag, roi = (f[v].reshape(h, w) for f in (gxf, gyf, magf, roif))
        f = image[py0:py1, px0:px1].astype(np.float32)
        if sigma_px > 0:
            f = cv2.GaussianBlur(f, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
        cv2.Sobel(f, cv2.CV_32F, 1, 0, dst=gx, ksize=3, scale=1 / 8, borderType=cv2.BORDER_REFLECT)
        cv2.Sobel(f, cv2.CV_32F, 0, 1, dst=gy, ksize=3, scale=1 / 8, borderType=cv2.BORDER_REFLECT)
        cv2.magnitude(gx, gy, magnitude=mag)
        roi[b0:b1, a0:a1] = m  # (bool flags: the values of m.astype(bool), no copy)
        views.append((v, h, w))
    if high is None:
        high = _auto_high(magf[roif], high_quantile, high_fraction_of_peak)
    if low is None:
        low = high / 2.5
    scale = 16000.0 / max(float(magf.max()), 1e-9)
    dxf, dyf = work_buffer("tiles.dx", total, np.int16), work_buffer("tiles.dy", total, np.int16)
    np.multiply(gxf, scale, out=dxf, casting="unsafe")
    np.multiply(gyf, scale, out=dyf, casting="unsafe")
    ef = work_buffer("tiles.canny", total, np.uint8)
    for v, h, w in views:
        cv2.Canny(dxf[v].reshape(h, w), dyf[v].reshape(h, w), low * scale, high * scale, edges=ef[v].reshape(h, w),
                  L2gradient=True)
    # the edge pixels inside the ROI in buffer order: OpenCV's AND of Canny's output with the flags as 0 / 1
    # bytes and its findNonZero on the buffer as one row (the indices of np.flatnonzero((ef > 0) & roif))
    edges = cv2.bitwise_and(ef.reshape(1, -1), roif.view(np.uint8).reshape(1, -1),
                            dst=work_buffer("tiles.edges", total, np.uint8).reshape(1, -1))
    pts = cv2.findNonZero(edges)
    if pts is None:
        return empty
    flat = pts.reshape(-1, 2)[:, 0].astype(np.intp)
    k = np.searchsorted(starts, flat, side="right") - 1  # each edge pixel's piece
    w, h, base = ws.take(k), hs.take(k), starts.take(k)
    ys, xs = np.divmod(flat - base, w)
    uv, n, peak, idx = _subpixel_points(xs, ys, gxf, gyf, magf, w, h, base)
    ki = k.take(idx)
    ox, oy = np.array([g[0][0] for g in geo]).take(ki), np.array([g[0][1] for g in geo]).take(ki)
    uv = uv + np.column_stack([ox, oy]).astype(float)
    order = np.lexsort((xs.take(idx) + ox, ys.take(idx) + oy))  # raster order of the edge pixels, as from one piece
    return SubpixelEdges(uv.take(order, axis=0), n.take(order, axis=0), peak.take(order))
