"""Shape signatures, peaks, prominent peaks and corner points (the 2009 paper, III C-D, Fig. 8-11).

The signature of a region is the distance from its centroid to each boundary point, as a function
of the angle of that point about the centroid (taken in boundary order). Its peaks are the local
maxima of the digitised signature; the prominent peaks are the significant maxima of the lightly
smoothed signature (a minimum prominence) that are above the mean of the peaks; the corner points
are the boundary points at the prominent peaks (refined to the raw maximum nearby).

Along a straight boundary segment the distance to a fixed point is convex, so on a polygon the
local maxima of the signature are exactly at (convex, outward) vertices: the corners of a polygon
come out exact to the pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from fusedge.errors import InputError


@dataclass(frozen=True)
class ShapeSignature:
    """Signature of one region.

    Attributes
    ----------
    centroid_px : ndarray (2,)
    boundary_px : ndarray (K, 2)
        Boundary points in order.
    angle_rad : ndarray (K,)
        Angle of each boundary point about the centroid, in [-pi, pi) (image axes: x right, y down).
    distance_px : ndarray (K,)
        Centroid-to-boundary distance.
    peak_index : ndarray (P,)
        Indices (into the boundary) of the peaks.
    prominent_index : ndarray (Q,)
        Indices of the prominent peaks (above the mean of the peaks); these are the corners.
    """

    centroid_px: np.ndarray
    boundary_px: np.ndarray
    angle_rad: np.ndarray
    distance_px: np.ndarray
    peak_index: np.ndarray
    prominent_index: np.ndarray

    @property
    def corners_px(self) -> np.ndarray:
        """(Q, 2) corner points (boundary points at the prominent peaks)."""
        return self.boundary_px[self.prominent_index]


def shape_signature(boundary_px, centroid_px=None, *, smooth_frac: float = 0.004,
                    min_prominence_frac: float = 0.02, min_separation_frac: float = 0.03,
                    rule: str = "height") -> ShapeSignature:
    """Centroid-distance signature of a closed boundary, with peaks and prominent peaks.

    Parameters
    ----------
    boundary_px : array (K, 2)
        Closed boundary in order (x, y); K >= 8.
    centroid_px : array (2,), optional
        Default: the area centroid of the boundary polygon.
    smooth_frac : float
        Gaussian smoothing of the signature, sigma as a fraction of K (at least 1 sample).
    min_prominence_frac : float
        A prominent peak must also stand out by this fraction of the mean distance (the pixel
        staircase makes small peaks; they are peaks, and they lower the mean as in the paper).
    min_separation_frac : float
        Prominent peaks at least this fraction of K apart.
    rule : {"height", "prominence"}
        "height" (the paper, default): a corner is a significant peak of the smoothed signature
        whose distance is above the mean of all the peaks of the digitised signature (its local
        maxima, many of them pixel-staircase maxima); "prominence": every significant peak is a
        corner (keeps vertices near the centroid, e.g. the notch corners).
    """
    if rule not in ("prominence", "height"):
        raise InputError(f"rule must be 'prominence' or 'height', got {rule!r}")
    b = np.asarray(boundary_px, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 2 or len(b) < 8:
        raise InputError(f"boundary must be (K >= 8, 2), got shape {b.shape}")
    if centroid_px is None:
        x, y = b[:, 0], b[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cr = x * yn - xn * y
        a = cr.sum() / 2
        if abs(a) < 1e-9:
            c = b.mean(axis=0)
        else:
            c = np.array([((x + xn) * cr).sum(), ((y + yn) * cr).sum()]) / (6 * a)
    else:
        c = np.asarray(centroid_px, dtype=np.float64).reshape(2)
    d = b - c
    r = np.hypot(d[:, 0], d[:, 1])
    ang = np.arctan2(d[:, 1], d[:, 0])
    k = len(b)
    sig = max(1.0, smooth_frac * k)
    rs = gaussian_filter1d(r, sig, mode="wrap")
    # wrap: pad by a third so that peaks at the start/end are found once
    pad = k // 3
    ext = np.concatenate([rs[-pad:], rs, rs[:pad]])
    pk, props = find_peaks(ext, prominence=0.25)
    prom_v = props["prominences"]
    keep = (pk >= pad) & (pk < pad + k)
    pk, prom_v = pk[keep] - pad, prom_v[keep]
    # refine each to the raw maximum within +-2 sigma (exact vertex on a polygon)
    w = int(np.ceil(2 * sig)) + 1
    ref = np.array([(np.arange(p - w, p + w + 1) % k)[np.argmax(r[np.arange(p - w, p + w + 1) % k])]
                    for p in pk], dtype=int)
    if len(ref):
        ref, first = np.unique(ref, return_index=True)
        prom_v = prom_v[first]
    pk = ref
    # the peaks of the signature as digitised: every local maximum of the raw distance (the
    # paper's "peaks"; the pixel staircase makes many small ones, which set the mean)
    raw_pk = np.flatnonzero((r >= np.roll(r, 1)) & (r > np.roll(r, -1)))
    if len(pk):
        # candidates: the significant peaks of the smoothed signature (refined to the vertex)
        strong = prom_v >= min_prominence_frac * float(r.mean())
        if rule == "height" and len(raw_pk) > 1:
            # prominent peaks (the paper): above the mean of the peaks
            strong &= r[pk] >= r[raw_pk].mean() - 0.5   # 0.5 px: equal peaks (a square) tie
        prom = pk[strong]
        # peaks closer than the separation: keep the higher one
        order = prom[np.argsort(-r[prom])]
        sep = max(1, int(min_separation_frac * k))
        chosen = []
        for p in order:
            if all(min(abs(p - q), k - abs(p - q)) >= sep for q in chosen):
                chosen.append(p)
        prom = np.sort(np.asarray(chosen, dtype=int))
    else:
        prom = pk
    pk = np.union1d(raw_pk, prom)
    return ShapeSignature(c, b, ang, r, pk, prom)


def plot_signature(sig: ShapeSignature, path, *, title: str = "") -> None:
    """Write a Fig. 8-style plot: boundary, signature with peaks, prominent peaks (PNG, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    b = sig.boundary_px
    ax[0].plot(b[:, 0], b[:, 1], "k-", lw=0.8)
    ax[0].plot(*sig.centroid_px, "b+")
    ax[0].plot(sig.corners_px[:, 0], sig.corners_px[:, 1], "ro", ms=4)
    ax[0].invert_yaxis()
    ax[0].set_aspect("equal")
    ax[0].set_title("(a) boundary and corners")
    deg = np.degrees(sig.angle_rad)
    order = np.argsort(deg)
    ax[1].plot(deg[order], sig.distance_px[order], "k.", ms=1.5)
    ax[1].plot(deg[sig.peak_index], sig.distance_px[sig.peak_index], "g^", ms=5)
    ax[1].set_xlabel("angle (deg)")
    ax[1].set_ylabel("distance (px)")
    ax[1].set_title("(b) signature and peaks")
    pk = sig.peak_index
    ax[2].stem(deg[pk], sig.distance_px[pk], linefmt="g-", markerfmt="g^", basefmt=" ")
    if len(pk):
        ax[2].axhline(sig.distance_px[pk].mean(), color="gray", ls="--", lw=0.8, label="mean of peaks")
    pp = sig.prominent_index
    ax[2].plot(deg[pp], sig.distance_px[pp], "ro", ms=6, label="prominent")
    ax[2].set_xlabel("angle (deg)")
    ax[2].legend(fontsize=7)
    ax[2].set_title("(c) prominent peaks")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def snap_corners(corners_px, centroid_px, edge_points_px, *, radius_px: float = 3.0, tree=None) -> np.ndarray:
    """Move each corner to the edge point farthest from the centroid within ``radius_px``.

    The region boundary is traced inside the closed edge curve, which rounds off acute vertices by
    about 1 / sin(angle / 2) px; the vertex itself is the locally farthest point of the edge.
    """
    from scipy.spatial import cKDTree

    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2)
    e = np.asarray(edge_points_px, dtype=np.float64).reshape(-1, 2)
    if len(c) == 0 or len(e) == 0:
        return c.copy()
    tree = cKDTree(e) if tree is None else tree
    out = c.copy()
    cen = np.asarray(centroid_px, dtype=np.float64)
    for k, idx in enumerate(tree.query_ball_point(c, radius_px)):
        if idx:
            cand = e[idx]
            out[k] = cand[np.argmax(np.hypot(*(cand - cen).T))]
    return out
