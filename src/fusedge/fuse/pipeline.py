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

Beyond the paper, every alignment found is a *hypothesis* scored by its trust score
(:mod:`fusedge.fuse.quality`: the fraction of all range edges within 1 px of an intensity edge of
the same orientation), and the alternatives a user would try by hand are tried before giving up:

* the edge-based fallback (chamfer-scored multi-start ICP) when the corner path fails or does not
  reach the ``ok`` score;
* a second reading of the range map when it has no-data pixels: no data as a background far
  behind the data, so that data/no-data borders are depth edges (a height map whose platform was
  stored as 0 = "no data" and read as a depth map);
* the identity (refined by a similarity ICP) when both images have the same size (registered
  RGB-D sensors; ``model="identity-near"`` tries nothing else);
* the best alignment rotated by 180 degrees about the range edges' centroid, refined by ICP.

The hypothesis with the best score is kept; the runner-up and a null hypothesis (the same map
scored against the intensity edges shifted cyclically by half and by a third of the image) are
reported with it, and :func:`fusedge.fuse.quality.verdict` says ``ok``, ``doubtful`` or ``failed``.
"""

from __future__ import annotations

import re

import time
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.spatial import cKDTree

from fusedge.edges2d.edge_maps import EdgeMap, intensity_edges, range_edges, to_grey
from fusedge.errors import EstimationError
from fusedge.fuse.affine import affine_from_control_points, affine_is_plausible, map_points
from fusedge.fuse.correspondence import Correspondence, invariant_correspondence, paper_correspondence
from fusedge.fuse.fallback import multistart_alignment
from fusedge.fuse.icp2d import ICPResult, icp_2d
from fusedge.fuse.quality import (FAILED_NULL_RATIO, FAILED_WITHIN_1PX, OK_NULL_RATIO, OK_SUPPORT_EXTENT,
                                  OK_WITHIN_1PX, NULL_SHIFTS, EdgeAgreement, edge_agreement, null_edges, verdict)
from fusedge.fuse.regions import Region, segment_regions
from fusedge.fuse.signatures import ShapeSignature, shape_signature, snap_corners
from fusedge.types import SCHEMA_VERSION

LABELS = ("range_only", "intensity_only", "both")
MODEL_PRIORS = ("affine", "similarity", "identity-near")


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
    max_icp_points: int = 6000
    range_is_height: bool = False         # a height map (0 = the platform, valid; NaN = no data)
    model: str = "affine"                 # prior on the map: affine | similarity | identity-near
    nodata: str = "auto"                  # fill | background | auto (try both when there is no data)
    try_alternatives: bool = True         # the 180-degree start, the other no-data reading, the fallback
    identity_max_scale: float = 0.05      # identity-near: |scale - 1|, rotation and shift bounds
    identity_max_rotation_deg: float = 3.0
    identity_max_shift_frac: float = 0.05

    def __post_init__(self):
        from fusedge.validate import FUSION_OPTIONS, check_settings  # types, ranges, units

        check_settings({f.name: getattr(self, f.name) for f in fields(self)}, schema=FUSION_OPTIONS,
                       known=(f.name for f in fields(self)))

    @property
    def final_model(self) -> str:
        """The transform class of the result: ``icp_model`` restricted by the ``model`` prior."""
        order = {"rigid": 0, "similarity": 1, "affine": 2}
        cap = "affine" if self.model == "affine" else "similarity"
        return min(self.icp_model, cap, key=order.get)


@dataclass(frozen=True)
class Hypothesis:
    """One candidate alignment and its trust score.

    Attributes
    ----------
    name : str
        How it was found: "corners", "fallback", "identity", "rotated-180".
    reading : str
        How the range map was read: "depth" or "height", "+ no data as background" when
        data/no-data borders were taken as depth edges.
    affine, affine_coarse : ndarray (3, 3)
        Final (after ICP) and start.
    agreement : EdgeAgreement
        Trust score over all range edges of ``reading``.
    """

    name: str
    reading: str
    affine: np.ndarray
    affine_coarse: np.ndarray
    icp: ICPResult
    agreement: EdgeAgreement
    range_edges: EdgeMap
    control_range_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    control_intensity_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    range_regions: list = field(default_factory=list)
    range_signatures: list = field(default_factory=list)
    note: str = ""

    @property
    def score(self) -> float:
        return self.agreement.score

    @property
    def label(self) -> str:
        return f"{self.reading}/{self.name}"


@dataclass(frozen=True)
class FusionResult:
    """Everything :func:`fuse_edge_maps` found.

    Attributes
    ----------
    affine : ndarray (3, 3)
        Final range px -> intensity px (after ICP) of the best hypothesis.
    affine_coarse : ndarray (3, 3)
        Its start: from the control points, the best chamfer start on the fallback path, the
        identity, or the 180-degree turn of another hypothesis.
    path : str
        How the best hypothesis was found: "corners", "fallback", "identity" or "rotated-180".
    control_range_px, control_intensity_px : ndarray (M, 2)
        Control points used by the coarse affine (inliers; empty off the corner path).
    icp : ICPResult
        The refinement of the best hypothesis (its ``rms_px`` is over the trimmed pairs only; the
        alignment quality is ``quality``).
    range_edges, intensity_edges : EdgeMap
    range_regions, intensity_regions : list of Region
    range_signatures, intensity_signatures : list of ShapeSignature (one per region)
    fused_points_px : ndarray (K, 2)
        Labelled edge points in the intensity frame.
    fused_labels : ndarray (K,) int8
        Index into ``LABELS``.
    fused_range_px : ndarray (K, 2)
        The range-map position of range-derived points (NaN for intensity-only ones).
    quality : EdgeAgreement
        Trust score of the best hypothesis over all its range edges.
    verdict, verdict_reason : str
        "ok" | "doubtful" | "failed" and why (:func:`fusedge.fuse.quality.verdict`).
    hypotheses : tuple of Hypothesis
        Every hypothesis tried, the best first.
    null_score : float, null_kind : str
        ``within_1px`` of the null hypothesis ("shifted" or "shifted-third", the higher).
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
    quality: EdgeAgreement | None = None
    verdict: str = "ok"
    verdict_reason: str = ""
    hypotheses: tuple = ()
    null_score: float = 0.0
    null_kind: str = ""
    range_reading: str = "depth"

    def counts(self) -> dict:
        return {name: int(np.count_nonzero(self.fused_labels == k)) for k, name in enumerate(LABELS)}

    def to_dict(self) -> dict:
        """The ``result.json`` content (:func:`result_dict`)."""
        return result_dict(self)

    @property
    def runner_up(self) -> Hypothesis | None:
        """The best hypothesis whose map differs from the chosen one by more than 3 px somewhere
        on the range edges (hypotheses that converged to the same map are not competitors)."""
        best = self.hypotheses[0] if self.hypotheses else None
        for h in self.hypotheses[1:]:
            if _map_distance_px(best.affine, h.affine, self.range_edges.points_px) > 3.0:
                return h
        return None


def _map_distance_px(A, B, pts) -> float:
    """Largest distance between two maps over the bounding box of ``pts``."""
    if not len(pts):
        return 0.0
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    box = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return float(np.linalg.norm(map_points(A, box) - map_points(B, box), axis=1).max())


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


def _project_to_model(A, model: str, center) -> np.ndarray:
    """The nearest ``model`` ("rigid", "similarity", "affine") to affine ``A``, mapping ``center``
    where ``A`` does (polar decomposition of the linear part)."""
    A = np.asarray(A, dtype=np.float64)
    if model == "affine":
        return A.copy()
    U, S, Vt = np.linalg.svd(A[:2, :2])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    L = R if model == "rigid" else R * float(np.mean(S))
    c = np.asarray(center, dtype=np.float64)
    T = np.eye(3)
    T[:2, :2] = L
    T[:2, 2] = map_points(A, c[None])[0] - L @ c
    return T


class _Aligner:
    """The intensity side (edges, regions, KD tree) and the refinement shared by all hypotheses."""

    def __init__(self, intensity, o: FusionOptions):
        self.o = o
        self.grey = to_grey(intensity)
        self.ei = intensity_edges(intensity, sigma_px=o.canny_sigma_px, low=o.canny_low, high=o.canny_high)
        self.tree = cKDTree(self.ei.points_px) if self.ei.n_points else None
        self._regions = None
        self.nulls = {}
        self.data_bbox = None   # (x0, y0, x1, y1) of the range map's data

    def regions(self):
        if self._regions is None:
            reg = segment_regions(self.ei.mask)
            sig, pts, kind = region_corners(reg, self.ei.points_px)
            self._regions = (reg, sig, pts, kind)
        return self._regions

    def subset(self, er: EdgeMap, n: int):
        """A deterministic subset of at most ``n`` range edge points (and normals) for ICP."""
        sel = np.arange(er.n_points)
        if er.n_points > n:
            sel = np.sort(np.random.default_rng(0).choice(er.n_points, n, replace=False))
        return er.points_px[sel], er.normals[sel]

    def refine(self, er: EdgeMap, init, *, dst=None, n_max=None, trim_px=None, max_iterations: int = 60) -> ICPResult:
        """ICP from ``init`` in the final model (a non-affine start is first projected to it)."""
        o = self.o
        rp, rn = self.subset(er, n_max or o.max_icp_points)
        ip, inn, tree = (self.ei.points_px, self.ei.normals, self.tree) if dst is None else dst
        model = o.final_model
        T = _project_to_model(init, model, rp.mean(axis=0))
        trim = max(4.0, 2 * o.ransac_threshold_px) if trim_px is None else trim_px
        return icp_2d(rp, ip, init=T, model=model, metric=o.icp_metric, src_normals=rn, dst_normals=inn,
                      tree=tree, trim_px=trim, tol_px=1e-3, max_iterations=max_iterations)

    def score(self, er: EdgeMap, A, dst=None) -> EdgeAgreement:
        ip, inn, tree = (self.ei.points_px, self.ei.normals, self.tree) if dst is None else dst
        return edge_agreement(A, er.points_px, er.normals, ip, inn, tree, label_tol_px=self.o.label_tol_px,
                              data_bbox=self.data_bbox)

    def null(self, h: Hypothesis) -> tuple[float, str]:
        """``within_1px`` of the hypothesis' map against the null intensity edges (the image shifted
        cyclically by half its size, and by a third / two thirds), the higher of the two: the
        agreement that chance alone gives with edges as dense and as oriented as these."""
        key = id(h)
        if key not in self.nulls:
            best = (0.0, "shifted")
            for kind in NULL_SHIFTS:
                p, n = null_edges(self.ei.points_px, self.ei.normals, self.grey.shape, kind)
                best = max(best, (self.score(h.range_edges, h.affine, dst=(p, n, cKDTree(p))).within_1px, kind))
            self.nulls[key] = best
        return self.nulls[key]

    def is_ok(self, h: Hypothesis | None) -> bool:
        if h is None or h.score < OK_WITHIN_1PX:
            return False
        return verdict(h.score, self.null(h)[0], h.agreement.support_extent)[0] == "ok"

    def hypothesis(self, name, reading, er, start, icp, **kw) -> Hypothesis | None:
        A = icp.T_dst_src
        if not affine_is_plausible(A):
            return None
        return Hypothesis(name, reading, A, np.asarray(start, dtype=np.float64), icp, self.score(er, A), er, **kw)

    # -- the hypotheses -----------------------------------------------------------------------
    def identity(self, er: EdgeMap, reading: str) -> Hypothesis | None:
        """The identity refined by ICP, kept only if it stays near the identity (else the identity)."""
        o = self.o
        I = np.eye(3)
        note = ""
        try:
            icp = self.refine(er, I, trim_px=6.0)
            A = icp.T_dst_src
            h, w = self.grey.shape
            box = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float)
            sv = np.linalg.svd(A[:2, :2], compute_uv=False)
            rot = abs(np.degrees(np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1])))
            shift = float(np.linalg.norm(map_points(A, box) - box, axis=1).max())
            if (np.abs(sv - 1).max() > o.identity_max_scale or rot > o.identity_max_rotation_deg
                    or shift > o.identity_max_shift_frac * max(h, w)):
                note = (f"the refinement left the identity (scale {sv.min():.3f}-{sv.max():.3f}, rotation "
                        f"{rot:.1f} deg, {shift:.1f} px at the image corners): the identity kept")
                icp = ICPResult.not_run(I, "px")
        except EstimationError as e:
            note = f"identity refinement failed: {e}"
            icp = ICPResult.not_run(I, "px")
        return self.hypothesis("identity", reading, er, I, icp, note=note)

    def corners(self, er: EdgeMap, reading: str, reg_r, sig_r, pr, kr) -> tuple[Hypothesis | None, str]:
        o = self.o
        reg_i, sig_i, pi, ki = self.regions()
        if len(reg_r) < o.min_regions or len(reg_i) < o.min_regions:
            return None, f"too few closed regions ({len(reg_r)} range, {len(reg_i)} intensity)"
        try:
            if o.correspondence == "invariant":
                corr: Correspondence = invariant_correspondence(
                    pr, pi, range_frame=(reg_r[0].centroid_px, reg_r[0].cov_px2),
                    intensity_frame=(reg_i[0].centroid_px, reg_i[0].cov_px2),
                    range_kind=kr, intensity_kind=ki, angle_threshold_deg=o.angle_threshold_deg)
            else:
                corr = paper_correspondence(pr[kr == 0], pi[ki == 0], angle_threshold_deg=o.angle_threshold_deg)
            if corr.n_pairs < o.min_control_points:
                raise EstimationError(f"only {corr.n_pairs} control points matched")
            est = affine_from_control_points(corr.range_px, corr.intensity_px, robust=o.robust,
                                             threshold_px=o.ransac_threshold_px,
                                             min_inliers=o.min_control_points)
            if not affine_is_plausible(est.matrix):
                raise EstimationError("coarse affine is implausible (fold or extreme scale)")
            icp = self.refine(er, est.matrix)
        except EstimationError as e:
            return None, f"corner path failed: {e}"
        h = self.hypothesis("corners", reading, er, est.matrix, icp,
                            control_range_px=corr.range_px[est.inliers],
                            control_intensity_px=corr.intensity_px[est.inliers],
                            range_regions=reg_r, range_signatures=sig_r)
        return h, ("" if h is not None else "corner path ICP ended on an implausible affine")

    def fallback(self, er: EdgeMap, reading: str) -> Hypothesis | None:
        o = self.o
        rp, rn = self.subset(er, o.max_icp_points)
        fb = multistart_alignment(rp, self.ei.points_px, range_shape=er.mask.shape,
                                  intensity_shape=self.grey.shape, intensity_mask=self.ei.mask,
                                  range_normals=rn, intensity_normals=self.ei.normals)
        icp = fb.icp
        if o.final_model != "affine":
            icp = self.refine(er, icp.T_dst_src, trim_px=3.0)
        return self.hypothesis("fallback", reading, er, fb.start, icp)

    def carry(self, h: Hypothesis, er: EdgeMap, reading: str) -> Hypothesis | None:
        """``h`` refined on the range edges of another reading of the range map (only when its map
        already puts most of them, 80 % of its own ``within_3px``, near intensity edges: a reading
        that adds edges the intensity image does not have cannot win)."""
        if self.score(er, h.affine).within_3px < 0.8 * h.agreement.within_3px:
            return None
        try:
            icp = self.refine(er, h.affine, trim_px=3.0)
        except EstimationError:
            return None
        return self.hypothesis(h.name, reading, er, h.affine_coarse, icp, control_range_px=h.control_range_px,
                               control_intensity_px=h.control_intensity_px, range_regions=h.range_regions,
                               range_signatures=h.range_signatures, note=h.note)

    def rotated(self, h: Hypothesis) -> Hypothesis | None:
        """``h`` turned by 180 degrees about the centroid of its range edges, refined by ICP."""
        c = h.range_edges.points_px.mean(axis=0)
        F = np.array([[-1.0, 0.0, 2 * c[0]], [0.0, -1.0, 2 * c[1]], [0.0, 0.0, 1.0]])
        start = h.affine @ F
        try:
            icp = self.refine(h.range_edges, start, n_max=2000, max_iterations=30)
            if self.score(h.range_edges, icp.T_dst_src).within_1px > h.score:   # a contender: in full
                icp = self.refine(h.range_edges, icp.T_dst_src)
        except EstimationError:
            return None
        return self.hypothesis("rotated-180", h.reading, h.range_edges, start, icp)


def _stage_key(reading: str) -> str:
    """The timing key of one range reading's alignment (``align_depth_no_data_as_background``)."""
    return "align_" + "_".join(re.findall(r"[a-z0-9]+", reading.lower()))


def _readings(range_mm, range_valid, o: FusionOptions) -> tuple[list[tuple[str, bool, str]], float]:
    """(name, as height, nodata mode) of the range readings to try, in order, and the no-data fraction.

    With no-data pixels (>= 0.5 %), besides the map as given (no data filled from its neighbours),
    no data is read as a background behind the data, in the given convention and in the other one
    (depth: a far plane; height: the platform at 0) -- what a user would try by hand with and
    without ``--height``. :func:`fuse_edge_maps` tries them when the map as given is not ``ok``, or
    when the no-data area is large (>= 20 %: likely a platform or background stored as 0).
    """
    h = bool(o.range_is_height)
    name = {False: "depth", True: "height"}
    z = np.asarray(range_mm, dtype=np.float64)
    ok = (np.asarray(range_valid, bool) if range_valid is not None else
          (np.isfinite(z) if h else np.isfinite(z) & (z > 0)))
    missing = 1.0 - float(ok.mean()) if ok.size else 0.0
    bg = [(f"{name[h]}, no data as background", h, "background"),
          (f"{name[not h]}, no data as background", not h, "background")]
    if o.nodata == "fill" or (o.nodata == "auto" and missing < 0.005):
        return [(name[h], h, "fill")], missing
    if o.nodata == "background":
        return bg, missing
    return [(name[h], h, "fill")] + (bg if o.try_alternatives else []), missing


def _data_bbox(range_mm, range_valid, as_height: bool):
    z = np.asarray(range_mm, dtype=np.float64)
    ok = (np.asarray(range_valid, bool) if range_valid is not None else
          (np.isfinite(z) if as_height else np.isfinite(z) & (z > 0)))
    rows, cols = np.nonzero(ok)
    if not len(rows):
        return None
    return float(cols.min()), float(rows.min()), float(cols.max()), float(rows.max())


def _rank(al: "_Aligner", h: Hypothesis):
    """Sort key (descending): an ``ok`` hypothesis first, and among those the one that puts the most
    range edges (a count: readings differ in their edges) within 1 px; else the best fraction."""
    ok = al.is_ok(h)
    return (ok, h.score * h.agreement.n_range if ok else h.score)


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

    Returns
    -------
    FusionResult with ``verdict`` "ok", "doubtful" or "failed" (a failed alignment is returned,
    not raised, so that its diagnostic picture can be drawn).

    Raises
    ------
    InputError for unusable images; EstimationError when there are too few edges to align.
    """
    o = options or FusionOptions()
    t0 = time.perf_counter()
    tm = {}
    al = _Aligner(intensity, o)
    ei = al.ei
    tm["edges"] = time.perf_counter() - t0
    if ei.n_points < 20:
        raise EstimationError(f"too few edges to fuse ({ei.n_points} intensity)")
    same_size = tuple(np.shape(range_mm)[:2]) == tuple(al.grey.shape)
    al.data_bbox = _data_bbox(range_mm, range_valid, o.range_is_height)
    hyps: list[Hypothesis] = []
    notes = []
    n_range = 0
    edges = []
    # 1. per reading of the range map: the identity (same-size images), then the corner path
    readings, missing = _readings(range_mm, range_valid, o)
    for k, (reading, as_height, nodata) in enumerate(readings):
        if k and nodata == "background" and missing < 0.2 and any(al.is_ok(x) for x in hyps):
            break   # ok as given, and the no-data area is small (sensor holes, not a platform stored as 0)
        t1 = time.perf_counter()
        er = range_edges(range_mm, sigma_px=o.range_sigma_px, min_step_mm=o.min_step_mm, valid=range_valid,
                         height=as_height, nodata=nodata)
        n_range = max(n_range, er.n_points)
        if er.n_points < 20:
            notes.append(f"{reading}: only {er.n_points} range edges")
            continue
        edges.append((reading, er))
        h = None
        ok_so_far = [x for x in hyps if al.is_ok(x)]
        if ok_so_far:
            # an ok alignment exists: refine it on this reading's edges rather than search again
            h = al.carry(max(ok_so_far, key=lambda x: _rank(al, x)), er, reading)
            if h is not None:
                hyps.append(h)
            tm[_stage_key(reading)] = time.perf_counter() - t1
            continue
        if o.model == "identity-near" or same_size:
            h = al.identity(er, reading)
            if h is not None:
                hyps.append(h)
                if h.note:
                    notes.append(h.note)
        if o.model != "identity-near" and not o.force_fallback and not al.is_ok(h):
            reg_r = segment_regions(er.mask)
            sig_r, pr, kr = region_corners(reg_r, er.points_px)
            h, why = al.corners(er, reading, reg_r, sig_r, pr, kr)
            if h is not None:
                hyps.append(h)
            if why:
                notes.append(f"{reading}: {why}" if len(edges) > 1 else why)
        tm[_stage_key(reading)] = time.perf_counter() - t1
    if o.force_fallback:
        notes.append("fallback forced")
    # 2. nothing ok: the edge-based fallback on the most promising reading (the best score so far;
    #    the map as given first on a tie), then on the map as given, until one is ok
    if o.model != "identity-near" and not any(al.is_ok(h) for h in hyps):
        t2 = time.perf_counter()
        top = {r: max([h.score for h in hyps if h.reading == r], default=-1.0) for r, _ in edges}
        order = sorted(range(len(edges)), key=lambda k: (-top[edges[k][0]], k))[:1]
        if edges and 0 not in order:
            order.append(0)
        for reading, er in (edges[k] for k in order):
            try:
                hf = al.fallback(er, reading)
            except EstimationError as e:
                notes.append(f"fallback failed: {e}")
                continue
            if hf is not None:
                hyps.append(hf)
                if al.is_ok(hf) or not o.try_alternatives:
                    break
        tm["fallback"] = time.perf_counter() - t2
    hyps.sort(key=lambda x: _rank(al, x), reverse=True)
    best = hyps[0] if hyps else None
    if best is None:
        raise EstimationError(f"no alignment found ({'; '.join(notes) or f'{n_range} range edges'})")
    t3 = time.perf_counter()
    if o.try_alternatives and o.model != "identity-near":
        hr = al.rotated(best)
        if hr is not None:
            hyps.append(hr)
            hyps.sort(key=lambda x: _rank(al, x), reverse=True)
            best = hyps[0]
    null_score, null_kind = al.null(best)
    v, why = verdict(best.score, null_score, best.agreement.support_extent)
    tm["alternatives"] = time.perf_counter() - t3
    er = best.range_edges
    pts, lab, rpx = label_edges(er.points_px, ei.points_px, best.affine, tol_px=o.label_tol_px)
    tm["total"] = time.perf_counter() - t0
    reg_i, sig_i, _, _ = al.regions() if al._regions is not None else ([], [], None, None)
    return FusionResult(best.affine, best.affine_coarse, best.name, best.control_range_px,
                        best.control_intensity_px, best.icp, er, ei, best.range_regions, reg_i,
                        best.range_signatures, sig_i, pts, lab, rpx, al.grey.shape, tm, "; ".join(notes),
                        best.agreement, v, why, tuple(hyps), null_score, null_kind, best.reading)


def quality_dict(res: FusionResult) -> dict:
    """The ``quality`` block of ``result.json``: the trust score, the verdict and what it beat."""
    q = res.quality.to_dict() if res.quality is not None else {}
    ru = res.runner_up
    best = res.hypotheses[0] if res.hypotheses else None
    return {
        "verdict": res.verdict,
        "reason": res.verdict_reason,
        **q,
        "path": res.path,
        "range_reading": res.range_reading,
        "null_hypothesis": {"kind": res.null_kind, "within_1px": round(res.null_score, 4),
                            "ratio": round(res.quality.within_1px / max(res.null_score, 0.01), 3)
                            if res.quality is not None else None},
        "runner_up": None if ru is None else {
            "hypothesis": ru.label, "within_1px": round(ru.score, 4),
            "max_distance_px": round(_map_distance_px(best.affine, ru.affine, res.range_edges.points_px), 2)},
        "hypotheses": [{"hypothesis": h.label, "within_1px": round(h.score, 4)} for h in res.hypotheses],
        "thresholds": {"ok_within_1px": OK_WITHIN_1PX, "ok_null_ratio": OK_NULL_RATIO,
                       "ok_support_extent": OK_SUPPORT_EXTENT,
                       "failed_within_1px": FAILED_WITHIN_1PX, "failed_null_ratio": FAILED_NULL_RATIO},
    }


def result_dict(res: FusionResult) -> dict:
    """The ``result.json`` content (schema_version 1)."""
    return {
        "schema_version": SCHEMA_VERSION,
        "path": res.path,
        "verdict": res.verdict,
        "affine_range_to_intensity": np.asarray(res.affine).tolist(),
        "affine_coarse": np.asarray(res.affine_coarse).tolist(),
        "control_points": [{"range_px": r.tolist(), "intensity_px": i.tolist()}
                           for r, i in zip(res.control_range_px, res.control_intensity_px)],
        "icp": {"iterations": int(res.icp.iterations), "rms_px": float(res.icp.rms_px),
                "n_matched": int(res.icp.n_matched), "converged": bool(res.icp.converged)},
        "quality": quality_dict(res),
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
