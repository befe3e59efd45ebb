"""Edge-based alignment for cluttered scenes with too few closed regions (no usable corners).

Chamfer matching: the distance transform of the intensity edge map (OpenCV) scores a candidate
affine by the mean (truncated) distance of the mapped range edge points to the nearest intensity
edge of similar orientation (oriented chamfer: one distance transform per 30-degree orientation
bin, when normals are given). A grid of starts (rotation, scale, translation, around the frame-to-frame map) is scored,
and the best few starts are refined by ICP (similarity by SVD, then affine: multi-start ICP); the
candidate that puts the most range edges within 1 px of an intensity edge wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from fusedge.errors import EstimationError
from fusedge.fuse.icp2d import ICPResult, icp_2d


@dataclass(frozen=True)
class FallbackResult:
    """Best multi-start alignment.

    Attributes
    ----------
    start : ndarray (3, 3)
        Best chamfer start (the "coarse" affine of this path).
    icp : ICPResult
        Its ICP refinement.
    chamfer_px : float
        Mean truncated distance (px) of the mapped range edges after ICP.
    n_starts : int
    inlier_fraction : float
        Fraction of range edge points within 1 px of an intensity edge after the alignment.
    """

    start: np.ndarray
    icp: ICPResult
    chamfer_px: float
    n_starts: int
    inlier_fraction: float


def chamfer_score(dt: np.ndarray, pts_px: np.ndarray, *, cap_px: float = 10.0) -> float:
    """Mean of min(distance transform, cap) at the points (outside the image counts as cap)."""
    h, w = dt.shape
    x = np.rint(pts_px[:, 0]).astype(int)
    y = np.rint(pts_px[:, 1]).astype(int)
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    v = np.full(len(pts_px), cap_px)
    v[inside] = np.minimum(dt[y[inside], x[inside]], cap_px)
    return float(v.mean())


def _orientation_bin(normals: np.ndarray, nb: int) -> np.ndarray:
    ang = np.mod(np.arctan2(normals[:, 1], normals[:, 0]), np.pi)
    return np.minimum((ang / np.pi * nb).astype(int), nb - 1)


def _rot(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def multistart_alignment(range_pts, intensity_pts, *, range_shape, intensity_shape,
                         intensity_mask, range_normals=None, intensity_normals=None,
                         rotations_deg=(-10, -5, 0, 5, 10), scales=(0.9, 1.0, 1.1),
                         shift_frac: float = 0.1, shift_step_px: float = 3.0, n_refine: int = 3,
                         max_points: int = 800, seed: int = 0) -> FallbackResult:
    """Chamfer-scored grid of affine starts, best few refined by affine ICP.

    Parameters
    ----------
    range_pts, intensity_pts : array (N, 2), (M, 2)
        Edge points of each map (px).
    range_shape, intensity_shape : (H, W)
        Image sizes; the base start maps the range frame onto the intensity frame.
    intensity_mask : ndarray (H, W) bool
        Intensity edge pixels (for the distance transform).
    shift_frac, shift_step_px : float
        Translations searched: +- shift_frac of the intensity size, in steps of shift_step_px.
    """
    rp = np.asarray(range_pts, dtype=np.float64).reshape(-1, 2)
    ip = np.asarray(intensity_pts, dtype=np.float64).reshape(-1, 2)
    if len(rp) < 20 or len(ip) < 20:
        raise EstimationError(f"too few edge points to align ({len(rp)} range, {len(ip)} intensity)")
    rng = np.random.default_rng(seed)
    pick = np.arange(len(rp)) if len(rp) <= max_points else rng.choice(len(rp), max_points, replace=False)
    sub = rp[pick]
    mask = np.asarray(intensity_mask, bool)
    dt = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    oriented = range_normals is not None and intensity_normals is not None
    if oriented:
        # oriented chamfer: one distance transform per edge-orientation bin (30 deg, sign-free)
        nb = 6
        ib = _orientation_bin(np.asarray(intensity_normals, dtype=np.float64), nb)
        ipx = np.rint(ip).astype(int)
        dts = np.empty((nb,) + mask.shape, np.float32)
        for b in range(nb):
            m = np.zeros(mask.shape, np.uint8)
            sel = ipx[(ib == b) | (ib == (b + 1) % nb) | (ib == (b - 1) % nb)]
            ok = (sel[:, 0] >= 0) & (sel[:, 0] < mask.shape[1]) & (sel[:, 1] >= 0) & (sel[:, 1] < mask.shape[0])
            m[sel[ok, 1], sel[ok, 0]] = 1
            dts[b] = cv2.distanceTransform((1 - m).astype(np.uint8), cv2.DIST_L2, 5)
        sub_n = np.asarray(range_normals, dtype=np.float64)[pick]
    hr, wr = range_shape
    hi, wi = intensity_shape
    base = np.diag([wi / wr, hi / hr, 1.0])
    cr = np.array([(wr - 1) / 2, (hr - 1) / 2])
    ci = np.array([(wi - 1) / 2, (hi - 1) / 2])
    span = shift_frac * max(hi, wi)
    shifts = np.arange(-span, span + 1e-9, shift_step_px)
    def grid_scores(a, s, tx, ty):
        L = _rot(a) @ base[:2, :2] * s
        p0 = (sub - cr) @ L.T + ci
        x = np.rint(p0[None, :, 0] + tx[:, None]).astype(np.int32)
        y = np.rint(p0[None, :, 1] + ty[:, None]).astype(np.int32)
        inside = (x >= 0) & (x < wi) & (y >= 0) & (y < hi)
        np.clip(x, 0, wi - 1, out=x)
        np.clip(y, 0, hi - 1, out=y)
        if oriented:
            n_map = sub_n @ np.linalg.inv(L)      # normals map with the inverse transpose
            look = dts[_orientation_bin(n_map, nb)[None, :], y, x]
        else:
            look = dt[y, x]
        return np.where(inside, np.minimum(look, 10.0), 10.0).mean(axis=1)

    # coarse grid of translations (2 x the step), then a fine grid around the best coarse cells
    cands = []
    tx, ty = np.meshgrid(shifts[::2], shifts[::2])
    tx, ty = tx.ravel(), ty.ravel()
    for a in rotations_deg:
        for s in scales:
            sc = grid_scores(a, s, tx, ty)
            for k in np.argsort(sc)[:3]:
                cands.append((float(sc[k]), a, s, float(tx[k]), float(ty[k])))
    cands.sort(key=lambda c: c[0])
    fine = np.arange(-2 * shift_step_px, 2 * shift_step_px + 1e-9, shift_step_px / 2)
    fx, fy = np.meshgrid(fine, fine)
    refined = []
    for _, a, s, x0, y0 in cands[:6]:
        sc = grid_scores(a, s, x0 + fx.ravel(), y0 + fy.ravel())
        k = int(np.argmin(sc))
        refined.append((float(sc[k]), a, s, float(x0 + fx.ravel()[k]), float(y0 + fy.ravel()[k])))
    n_starts = len(tx) * len(rotations_deg) * len(scales) + len(refined) * fx.size
    cands = refined
    cands.sort(key=lambda c: c[0])
    tree = cKDTree(ip)
    best = None
    metric = "line" if intensity_normals is not None else "point"
    for sc0, a, s, tx, ty in cands[:n_refine]:
        T = np.eye(3)
        T[:2, :2] = _rot(a) @ base[:2, :2] * s
        T[:2, 2] = ci - T[:2, :2] @ cr + [tx, ty]
        # candidates: similarity ICP (SVD), then affine ICP from it; the one that puts most range
        # edges within 1 px of an intensity edge wins (affine ICP can shrink or slide along the
        # long straight edges of a cluttered scene, so it must earn its extra freedom)
        options = []
        try:
            sim = icp_2d(rp, ip, init=T, model="similarity", src_normals=range_normals,
                         dst_normals=intensity_normals, trim_px=5.0, min_trim_px=1.5, tree=tree)
            options.append(sim)
            options.append(icp_2d(rp, ip, init=sim.T_dst_src, model="affine", metric=metric,
                                  src_normals=range_normals, dst_normals=intensity_normals,
                                  trim_px=3.0, min_trim_px=1.5, tree=tree))
        except EstimationError:
            pass
        if not options:      # ICP lost its matches: the start itself is the candidate
            options = [ICPResult.not_run(T, "px", len(rp))]
        for k, res in enumerate(options):
            d, _ = tree.query(rp @ res.T_dst_src[:2, :2].T + res.T_dst_src[:2, 2], distance_upper_bound=1.0)
            frac = float(np.mean(np.isfinite(d)))
            key = frac - (0.0, 0.10)[k]   # the affine must earn 10 points of agreement (see the README, stage reference: fuse)
            if best is None or key > best[0]:
                best = (key, T, res, frac)
    if best is None:
        raise EstimationError("no start of the multi-start alignment converged")
    icp = best[2]
    chamfer = chamfer_score(dt, rp @ icp.T_dst_src[:2, :2].T + icp.T_dst_src[:2, 2])
    return FallbackResult(best[1], icp, chamfer, n_starts, best[3])
