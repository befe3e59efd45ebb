"""Automatic fusion of range and intensity edge maps (the 2009 paper, sections III-V), end to end.

``fuse_edge_maps(range_mm, intensity)``:

1. range edges (LoG on the interpolated depth) and intensity edges (Canny), sub-pixel;
2. closed regions of each edge map;
3. shape signatures, peaks, prominent peaks -> corners of each region;
4. correspondence of corners (+ region centroids): the invariant method (moment normalisation,
   rotation search, then the paper's steps 1-5) or the paper's steps alone;
5. least-squares affine (eq. (8)) and a RANSAC estimate -> the coarse affine;
6. ICP of the mapped range edges onto the intensity edges (affine point-to-line by default, or
   rigid/similarity by SVD) -> the final affine;
7. every edge labelled by provenance: range only, intensity only, both.

When too few closed regions give corners, or the coarse affine fails its checks, the edge-based
fallback (chamfer-scored multi-start ICP) is used instead of steps 2-5; ``path`` says which.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.spatial import cKDTree

from fusedge.edges2d.edge_maps import EdgeMap, intensity_edges, range_edges, to_grey
from fusedge.errors import EstimationError, InputError
from fusedge.fuse.affine import affine_from_control_points, affine_is_plausible, map_points
from fusedge.fuse.correspondence import Correspondence, invariant_correspondence, paper_correspondence
from fusedge.fuse.fallback import multistart_alignment
from fusedge.fuse.icp2d import ICP_MODELS, ICPResult, icp_2d
from fusedge.fuse.regions import Region, segment_regions
from fusedge.fuse.signatures import ShapeSignature, shape_signature, snap_corners
from fusedge.types import SCHEMA_VERSION

LABELS = ("range_only", "intensity_only", "both")


@dataclass(frozen=True)
class FusionOptions:
    """Parameters of :func:`fuse_edge_maps` (defaults suit the block and Kinect-class data)."""

    range_sigma_px: float = 1.5
    min_step_mm: float | None = None
    canny_sigma_px: float = 1.0
    canny_low: float | None = None
    canny_high: float | None = None
    correspondence: str = "invariant"     # or "paper"
    angle_threshold_deg: float = 5.0
    robust: bool = True
    ransac_threshold_px: float = 3.0
    icp_model: str = "affine"             # rigid | similarity | affine
    icp_metric: str = "line"              # line | point (affine only)
    label_tol_px: float = 2.0
    min_regions: int = 2
    min_control_points: int = 4
    force_fallback: bool = False
    min_agreement: float = 0.6            # below: the corner path result is checked against the fallback
    max_icp_points: int = 6000
    range_is_height: bool = False         # a height map (0 = the platform, valid; NaN = no data)

    def __post_init__(self):
        from fusedge.validate import FUSION_OPTIONS, check_settings  # types, ranges, units

        check_settings({f.name: getattr(self, f.name) for f in fields(self)}, schema=FUSION_OPTIONS,
                       known=(f.name for f in fields(self)))


@dataclass(frozen=True)
class FusionResult:
    """Everything :func:`fuse_edge_maps` found.

    Attributes
    ----------
    affine : ndarray (3, 3)
        Final range px -> intensity px (after ICP).
    affine_coarse : ndarray (3, 3)
        From the control points (or the best chamfer start on the fallback path).
    path : str
        "corners" or "fallback".
    control_range_px, control_intensity_px : ndarray (M, 2)
        Control points used by the coarse affine (inliers).
    icp : ICPResult
    range_edges, intensity_edges : EdgeMap
    range_regions, intensity_regions : list of Region
    range_signatures, intensity_signatures : list of ShapeSignature (one per region)
    fused_points_px : ndarray (K, 2)
        Labelled edge points in the intensity frame.
    fused_labels : ndarray (K,) int8
        Index into ``LABELS``.
    fused_range_px : ndarray (K, 2)
        The range-map position of range-derived points (NaN for intensity-only ones).
    timings_s : dict
    """

    affine: np.ndarray
    affine_coarse: np.ndarray
    path: str
    control_range_px: np.ndarray
    control_intensity_px: np.ndarray
    icp: ICPResult
    range_edges: EdgeMap
    intensity_edges: EdgeMap
    range_regions: list
    intensity_regions: list
    range_signatures: list
    intensity_signatures: list
    fused_points_px: np.ndarray
    fused_labels: np.ndarray
    fused_range_px: np.ndarray
    intensity_shape: tuple
    timings_s: dict = field(default_factory=dict)
    note: str = ""

    def counts(self) -> dict:
        return {name: int(np.count_nonzero(self.fused_labels == k)) for k, name in enumerate(LABELS)}

    def to_dict(self) -> dict:
        """The ``result.json`` content (:func:`result_dict`)."""
        return result_dict(self)


def region_corners(regions: list[Region], edge_points_px=None) -> tuple[list[ShapeSignature], np.ndarray, np.ndarray]:
    """Signatures of the regions, and the stacked candidate points with their kind.

    Corners are snapped onto the (sub-pixel) edge points when given. Returns (signatures,
    points (P, 2), kind (P,)) where kind 0 = corner, 1 = region centroid.
    """
    sigs, pts, kind = [], [], []
    tree = None if edge_points_px is None or not len(regions) else cKDTree(edge_points_px)
    for r in regions:
        if r.n_boundary < 8:
            continue
        s = shape_signature(r.boundary_px, r.centroid_px)
        sigs.append(s)
        c = s.corners_px if tree is None else snap_corners(s.corners_px, s.centroid_px, edge_points_px, tree=tree)
        pts.append(c)
        kind += [0] * len(c)
        pts.append(r.centroid_px[None])
        kind.append(1)
    if not pts:
        return sigs, np.zeros((0, 2)), np.zeros(0, int)
    return sigs, np.vstack(pts), np.asarray(kind, int)


def _coverage(A, rp, tree_i, tol) -> float:
    d, _ = tree_i.query(map_points(A, rp), distance_upper_bound=tol)
    return float(np.mean(np.isfinite(d)))


def oriented_agreement(A, range_px, range_normals, intensity_px, intensity_normals, tree=None,
                       *, tol_px: float = 2.0, min_cos: float = 0.8) -> float:
    """Fraction of mapped range edge points with an intensity edge within ``tol_px`` whose normal
    agrees (|cos| >= min_cos): the consistency score used to choose between alignments."""
    A = np.asarray(A, dtype=np.float64)
    tree = cKDTree(intensity_px) if tree is None else tree
    d, j = tree.query(map_points(A, range_px), distance_upper_bound=tol_px)
    ok = np.isfinite(d)
    if not ok.any():
        return 0.0
    m = np.asarray(range_normals) @ np.linalg.inv(A[:2, :2])
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
    jj = np.where(ok, j, 0)
    ok &= np.abs(np.sum(m * np.asarray(intensity_normals)[jj], axis=1)) >= min_cos
    return float(ok.mean())


def label_edges(range_edge_px, intensity_edge_px, A, *, tol_px: float = 2.0):
    """Provenance labels in the intensity frame.

    Range edge points are mapped by ``A``; a mapped range point with an intensity edge point within
    ``tol_px`` is "both", else "range_only"; an intensity point with no mapped range point within
    ``tol_px`` is "intensity_only".

    Returns (points_px (K, 2), labels (K,) int8, range_px (K, 2) with NaN for intensity-only).
    """
    rp = np.asarray(range_edge_px, dtype=np.float64).reshape(-1, 2)
    ip = np.asarray(intensity_edge_px, dtype=np.float64).reshape(-1, 2)
    mp = map_points(A, rp)
    if len(ip):
        d, _ = cKDTree(ip).query(mp, distance_upper_bound=tol_px)
        both = np.isfinite(d)
    else:
        both = np.zeros(len(mp), bool)
    if len(mp):
        d2, _ = cKDTree(mp).query(ip, distance_upper_bound=tol_px)
        i_only = ~np.isfinite(d2)
    else:
        i_only = np.ones(len(ip), bool)
    pts = np.vstack([mp, ip[i_only]])
    lab = np.concatenate([np.where(both, 2, 0), np.ones(int(i_only.sum()))]).astype(np.int8)
    rpx = np.vstack([rp, np.full((int(i_only.sum()), 2), np.nan)])
    return pts, lab, rpx


def fuse_edge_maps(range_mm, intensity, *, range_valid=None, options: FusionOptions | None = None) -> FusionResult:
    """Fuse a range map and an intensity image: find their affine automatically and label edges.

    Parameters
    ----------
    range_mm : ndarray (H_r, W_r)
        Depth or height map (mm) on its own pixel grid; invalid pixels NaN / <= 0.
    intensity : ndarray (H_i, W_i) or (H_i, W_i, 3)
        Intensity image.
    range_valid : ndarray (H_r, W_r) bool, optional
        Pixels that carry a measurement.
    options : FusionOptions

    Raises
    ------
    InputError for unusable images; EstimationError when no alignment is found.
    """
    o = options or FusionOptions()
    t0 = time.perf_counter()
    tm = {}
    er = range_edges(range_mm, sigma_px=o.range_sigma_px, min_step_mm=o.min_step_mm, valid=range_valid,
                     height=o.range_is_height)
    grey = to_grey(intensity)
    ei = intensity_edges(intensity, sigma_px=o.canny_sigma_px, low=o.canny_low, high=o.canny_high)
    tm["edges"] = time.perf_counter() - t0
    if er.n_points < 20 or ei.n_points < 20:
        raise EstimationError(f"too few edges to fuse ({er.n_points} range, {ei.n_points} intensity)")
    t1 = time.perf_counter()
    reg_r = segment_regions(er.mask)
    reg_i = segment_regions(ei.mask)
    sig_r, pr, kr = region_corners(reg_r, er.points_px)
    sig_i, pi, ki = region_corners(reg_i, ei.points_px)
    tm["regions"] = time.perf_counter() - t1
    tree_i = cKDTree(ei.points_px)
    coarse, path, note = None, "corners", ""
    ctrl_r = ctrl_i = np.zeros((0, 2))
    t2 = time.perf_counter()
    if not o.force_fallback and len(reg_r) >= o.min_regions and len(reg_i) >= o.min_regions:
        try:
            if o.correspondence == "invariant":
                corr: Correspondence = invariant_correspondence(
                    pr, pi, range_frame=(reg_r[0].centroid_px, reg_r[0].cov_px2),
                    intensity_frame=(reg_i[0].centroid_px, reg_i[0].cov_px2),
                    range_kind=kr, intensity_kind=ki, angle_threshold_deg=o.angle_threshold_deg)
            else:
                c0 = kr == 0
                c1 = ki == 0
                corr = paper_correspondence(pr[c0], pi[c1], angle_threshold_deg=o.angle_threshold_deg)
            if corr.n_pairs < o.min_control_points:
                raise EstimationError(f"only {corr.n_pairs} control points matched")
            est = affine_from_control_points(corr.range_px, corr.intensity_px, robust=o.robust,
                                             threshold_px=o.ransac_threshold_px,
                                             min_inliers=o.min_control_points)
            if not affine_is_plausible(est.matrix):
                raise EstimationError("coarse affine is implausible (fold or extreme scale)")
            cov = _coverage(est.matrix, er.points_px, tree_i, 3.0)
            if cov < 0.3:
                raise EstimationError(f"coarse affine puts only {cov:.0%} of range edges near intensity edges")
            coarse = est.matrix
            ctrl_r, ctrl_i = corr.range_px[est.inliers], corr.intensity_px[est.inliers]
        except EstimationError as e:
            note = f"corner path failed: {e}"
    else:
        note = (f"fallback forced" if o.force_fallback else
                f"too few closed regions ({len(reg_r)} range, {len(reg_i)} intensity)")
    tm["correspondence"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    # ICP works on at most max_icp_points range edge points (a deterministic subset)
    sel = np.arange(er.n_points)
    if er.n_points > o.max_icp_points:
        sel = np.sort(np.random.default_rng(0).choice(er.n_points, o.max_icp_points, replace=False))
    rp, rn = er.points_px[sel], er.normals[sel]
    icp = None
    if coarse is not None:
        try:
            icp = icp_2d(rp, ei.points_px, init=coarse, model=o.icp_model, metric=o.icp_metric,
                         src_normals=rn, dst_normals=ei.normals, tree=tree_i,
                         trim_px=max(4.0, 2 * o.ransac_threshold_px))
            agree = oriented_agreement(icp.matrix, rp, rn, ei.points_px, ei.normals, tree_i)
            if agree < o.min_agreement:
                note = f"corner path agreement only {agree:.0%}; compared with the fallback"
        except EstimationError as e:
            note, icp = f"corner path ICP failed: {e}", None
    if icp is None or note.startswith("corner path agreement"):
        fb = multistart_alignment(rp, ei.points_px, range_shape=er.mask.shape,
                                  intensity_shape=grey.shape, intensity_mask=ei.mask,
                                  range_normals=rn, intensity_normals=ei.normals)
        fb_icp = fb.icp
        if o.icp_model != "affine":
            fb_icp = icp_2d(rp, ei.points_px, init=fb_icp.matrix, model=o.icp_model,
                            src_normals=rn, dst_normals=ei.normals, tree=tree_i, trim_px=3.0)
        if icp is None or (oriented_agreement(fb_icp.matrix, rp, rn, ei.points_px, ei.normals, tree_i)
                           > oriented_agreement(icp.matrix, rp, rn, ei.points_px, ei.normals, tree_i)):
            path, coarse, icp = "fallback", fb.start, fb_icp
            ctrl_r = ctrl_i = np.zeros((0, 2))
    tm["icp"] = time.perf_counter() - t3
    A = icp.matrix
    if not affine_is_plausible(A):
        raise EstimationError("ICP ended on an implausible affine")
    pts, lab, rpx = label_edges(er.points_px, ei.points_px, A, tol_px=o.label_tol_px)
    tm["total"] = time.perf_counter() - t0
    return FusionResult(A, coarse, path, ctrl_r, ctrl_i, icp, er, ei, reg_r, reg_i, sig_r, sig_i,
                        pts, lab, rpx, grey.shape, tm, note)


def result_dict(res: FusionResult) -> dict:
    """The ``result.json`` content (schema_version 1) of the issue."""
    return {
        "schema_version": SCHEMA_VERSION,
        "path": res.path,
        "affine_range_to_intensity": np.asarray(res.affine).tolist(),
        "affine_coarse": np.asarray(res.affine_coarse).tolist(),
        "control_points": [{"range_px": r.tolist(), "intensity_px": i.tolist()}
                           for r, i in zip(res.control_range_px, res.control_intensity_px)],
        "icp": {"iterations": int(res.icp.iterations), "rms_px": float(res.icp.rms_px),
                "n_matched": int(res.icp.n_matched), "converged": bool(res.icp.converged)},
        "edges": res.counts(),
        "regions": {"range": len(res.range_regions), "intensity": len(res.intensity_regions)},
        "time_s": round(float(res.timings_s.get("total", 0.0)), 4),
        "note": res.note,
    }


def fused_image(res: FusionResult, intensity) -> np.ndarray:
    """(H, W, 3) uint8 RGB: the dimmed intensity image with edges coloured by provenance.

    Red = range only, green = intensity only, yellow = both.
    """
    g = to_grey(intensity)
    g = (g - g.min()) / max(float(np.ptp(g)), 1e-9) * 110.0
    img = np.repeat(g[..., None], 3, axis=2).astype(np.uint8)
    h, w = g.shape
    colours = {0: (255, 0, 0), 1: (0, 200, 0), 2: (255, 255, 0)}
    for k in (1, 0, 2):
        p = np.rint(res.fused_points_px[res.fused_labels == k]).astype(int)
        ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
        img[p[ok, 1], p[ok, 0]] = colours[k]
    return img
