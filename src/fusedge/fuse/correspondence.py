"""Automatic corner correspondence between the two edge maps (the 2009 paper, section V A).

:func:`paper_correspondence` is the paper's five steps: shift the corners of each map to their
centroid (1), polar length and angle of each corner about it (2), difference matrices of lengths
and angles (3), for each range corner the intensity corners within an angle threshold and among
them the one with the least length difference (4), repeated for all corners, the pairs found are
the control points (5). It assumes the maps differ by little more than a translation.

:func:`invariant_correspondence` goes beyond the paper: it first normalises each map by the
second moments of its largest closed region (the block outline), which removes any affine up to
a rotation (anisotropic scale and shear included, since area moments are affine-covariant), then
finds that rotation by a search over angles that maximises the number of points (corners and
region centroids) that fall near one another, and then runs the paper's steps in the normalised,
de-rotated frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fusedge.errors import EstimationError


@dataclass(frozen=True)
class Correspondence:
    """Matched control points.

    Attributes
    ----------
    range_px, intensity_px : ndarray (M, 2)
        Matched points (x, y) in the range and intensity maps.
    range_index, intensity_index : ndarray (M,)
        Indices into the input point sets.
    length_diff, angle_diff_deg : ndarray (M,)
        Step-3 differences of the pairs (in the frame where they were matched).
    rotation_deg : float
        Rotation found between the normalised maps (0 for the paper's method).
    """

    range_px: np.ndarray
    intensity_px: np.ndarray
    range_index: np.ndarray
    intensity_index: np.ndarray
    length_diff: np.ndarray
    angle_diff_deg: np.ndarray
    rotation_deg: float = 0.0

    @property
    def n_pairs(self) -> int:
        return int(len(self.range_index))


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def polar_about_centroid(points_px, centroid=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-2: centroid of the points, and each point's length and angle (deg) about it."""
    p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    c = p.mean(axis=0) if centroid is None else np.asarray(centroid, dtype=np.float64)
    d = p - c
    return c, np.hypot(d[:, 0], d[:, 1]), np.degrees(np.arctan2(d[:, 1], d[:, 0]))


def paper_correspondence(range_px, intensity_px, *, angle_threshold_deg: float = 5.0,
                         centroids=None, one_to_one: bool = False) -> Correspondence:
    """The paper's steps 1-5 on two corner sets.

    Parameters
    ----------
    range_px, intensity_px : array (N, 2), (M, 2)
        Corner points (x, y) of the (projected) range map and of the intensity map.
    angle_threshold_deg : float
        Step 4: candidates are the intensity corners whose angle differs by less than this.
    centroids : pair of (2,) arrays, optional
        Origins to use instead of the corners' centroids (step 1).
    one_to_one : bool
        The paper lets two range corners take the same intensity corner (its Table 1 has such
        pairs); True keeps only the pair with the least length difference for each.
    """
    r = np.asarray(range_px, dtype=np.float64).reshape(-1, 2)
    q = np.asarray(intensity_px, dtype=np.float64).reshape(-1, 2)
    if len(r) == 0 or len(q) == 0:
        raise EstimationError("no corners to match")
    cr, cq = (None, None) if centroids is None else centroids
    _, lr, ar = polar_about_centroid(r, cr)
    _, lq, aq = polar_about_centroid(q, cq)
    dl = np.abs(lr[:, None] - lq[None, :])                 # step 3: length differences
    da = np.abs(_wrap_deg(ar[:, None] - aq[None, :]))      # and angle differences
    ri, qi = [], []
    for i in range(len(r)):                                # steps 4-5
        cand = np.flatnonzero(da[i] < angle_threshold_deg)
        if cand.size:
            ri.append(i)
            qi.append(int(cand[np.argmin(dl[i, cand])]))
    ri, qi = np.asarray(ri, dtype=int), np.asarray(qi, dtype=int)
    if one_to_one and len(ri):
        keep = []
        for j in np.unique(qi):
            sel = np.flatnonzero(qi == j)
            keep.append(sel[np.argmin(dl[ri[sel], j])])
        keep = np.sort(np.asarray(keep))
        ri, qi = ri[keep], qi[keep]
    return Correspondence(r[ri], q[qi], ri, qi, dl[ri, qi], da[ri, qi], 0.0)


def _inv_sqrt(cov):
    w, v = np.linalg.eigh(np.asarray(cov, dtype=np.float64))
    if w.min() <= 1e-9 * max(w.max(), 1e-30):
        raise EstimationError("degenerate region moments (a line, not an area)")
    return v @ np.diag(w ** -0.5) @ v.T


def normalising_transform(centroid_px, cov_px2) -> np.ndarray:
    """3x3 affine that maps a region to zero mean and identity second moments (whitening)."""
    N = np.eye(3)
    W = _inv_sqrt(cov_px2)
    N[:2, :2] = W
    N[:2, 2] = -W @ np.asarray(centroid_px, dtype=np.float64)
    return N


def _rot(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def invariant_correspondence(range_pts, intensity_pts, *, range_frame, intensity_frame,
                             range_kind=None, intensity_kind=None, tolerance: float = 0.08,
                             angle_threshold_deg: float = 5.0, step_deg: float = 0.5) -> Correspondence:
    """Rotation- and anisotropic-scale-invariant correspondence.

    Parameters
    ----------
    range_pts, intensity_pts : array (N, 2), (M, 2)
        Candidate points (corners, region centroids) of each map (px).
    range_frame, intensity_frame : (centroid (2,), cov (2, 2))
        Area moments of the same reference region in each map (the largest closed region).
    range_kind, intensity_kind : array (N,), (M,) of int, optional
        Point types (e.g. 0 corner, 1 centroid): only points of the same type are matched.
    tolerance : float
        Match radius in the normalised frame (unit = the reference region's RMS radius).
    angle_threshold_deg : float
        The paper's step-4 angle threshold, applied in the normalised frame.
    step_deg : float
        Angular step of the rotation search (refined to 0.05 deg around the best).
    """
    r = np.asarray(range_pts, dtype=np.float64).reshape(-1, 2)
    q = np.asarray(intensity_pts, dtype=np.float64).reshape(-1, 2)
    if len(r) < 3 or len(q) < 3:
        raise EstimationError(f"too few points to match ({len(r)} range, {len(q)} intensity)")
    kr = np.zeros(len(r), int) if range_kind is None else np.asarray(range_kind, int)
    kq = np.zeros(len(q), int) if intensity_kind is None else np.asarray(intensity_kind, int)
    Nr = normalising_transform(*range_frame)
    Nq = normalising_transform(*intensity_frame)
    rn = r @ Nr[:2, :2].T + Nr[:2, 2]
    qn = q @ Nq[:2, :2].T + Nq[:2, 2]
    # type-separated search: offset each type far apart so that nearest neighbours stay in type
    rn_t = rn + kr[:, None] * 1000.0
    qn_t = qn + kq[:, None] * 1000.0
    tree = cKDTree(qn_t)

    def scores(degs):
        """Soft count of points near a point of the other map, for each rotation (one KD query)."""
        t = np.radians(np.asarray(degs, dtype=np.float64))
        c, s_ = np.cos(t)[:, None], np.sin(t)[:, None]
        p = np.stack([c * rn[None, :, 0] - s_ * rn[None, :, 1],
                      s_ * rn[None, :, 0] + c * rn[None, :, 1]], axis=-1) + (kr[:, None] * 1000.0)[None]
        d, _ = tree.query(p.reshape(-1, 2), distance_upper_bound=3 * tolerance)
        d = np.minimum(d, 3 * tolerance).reshape(len(t), -1)
        return np.sum(np.exp(-0.5 * (d / tolerance) ** 2), axis=1)

    grid = np.arange(-180.0, 180.0, step_deg)
    best = float(grid[int(np.argmax(scores(grid)))])
    fine = np.arange(best - step_deg, best + step_deg + 1e-9, 0.05)
    best = float(fine[int(np.argmax(scores(fine)))])
    R = _rot(best)
    rr = rn @ R.T
    # the paper's steps in the normalised, de-rotated frame, about the common origin (0, 0)
    ri, qi, dls, das = [], [], [], []
    for t in np.unique(kr):
        ir, iq = np.flatnonzero(kr == t), np.flatnonzero(kq == t)
        if not len(iq):
            continue
        c = paper_correspondence(rr[ir], qn[iq], angle_threshold_deg=angle_threshold_deg,
                                 centroids=(np.zeros(2), np.zeros(2)), one_to_one=True)
        # keep pairs that are also close in position (the angle/length test alone allows far pairs
        # near the origin)
        close = np.hypot(*(rr[ir][c.range_index] - qn[iq][c.intensity_index]).T) < tolerance
        ri += list(ir[c.range_index[close]])
        qi += list(iq[c.intensity_index[close]])
        dls += list(c.length_diff[close])
        das += list(c.angle_diff_deg[close])
    del rn_t, qn_t
    ri, qi = np.asarray(ri, int), np.asarray(qi, int)
    return Correspondence(r[ri], q[qi], ri, qi, np.asarray(dls), np.asarray(das), best)
