"""Critical-dimension measurement by 3-D-guided 2-D edge fusion (Chen et al. 2018), and its two foils.

``mode="fused"`` (the paper's method, then beyond it): cloud pre-processing on the orthographic grid,
3-D edges (Algorithm 1 or the Laplacian), coarse holes/boundaries from them, regions of interest in the
image, sub-pixel Canny edges, a seeded Hough vote and robust fits in the part's top plane (mm).
``mode="2d"``: the conventional method the paper argues against — Canny + Hough on the whole image — with
the same sub-pixel refinement and metric conversion. ``mode="3d"``: the coarse 3-D features alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from fusedge.edges3d.detectors import laplacian_edges, step_edges
from fusedge.edges3d.features import group_edges
from fusedge.edges3d.preprocess import build_ortho_grid, estimate_pitch_mm, remove_outliers_grid, segment_top_surface
from fusedge.errors import EstimationError, InputError
from fusedge.geometry.camera import Camera
from fusedge.geometry.plane import PlaneFrame
from fusedge.geometry.zup import Z_UP_TURN, camera_z_offset_mm  # (the z-up turn, shared with calibrate)
from fusedge.geometry.stats import median  # np.median imports numpy.ma (~40 ms of a cold start)
from fusedge.measure.config import MeasureConfig
from fusedge.measure.refine import refine_hole, refine_line
from fusedge.measure.rim_parallax import dark_wall_doubts, parallax_doubts
from fusedge.measure import uncertainty as unc
from fusedge.measure import workers
from fusedge.types import SCHEMA_VERSION

#: A boundary's top edge lies at most this many of the raw cloud's pitches inside its 3-D seed (the
#: cloud sees the top surface out to the seed); long 2-D edges further inside are texture on the top.
#: Counted in the cloud's own pitch, not the grid's, so that the edge choice does not depend on the
#: down-sampling chosen for speed.
MAX_INWARD_PITCHES = 4.0
WALL_AGREE_REL = 0.02  # holes' wall-rim thicknesses within this of their median cross-check each other


@dataclass(frozen=True)
class Hole:
    center_mm: np.ndarray
    diameter_mm: float
    center_px: np.ndarray
    fit_rms_mm: float
    n_edge_points: int
    roundness_mm: float
    sigma_center_mm: float
    sigma_diameter_mm: float
    coverage_deg: float
    source: str                      # fused | 2d | 3d
    edge_uv_px: np.ndarray = field(repr=False)
    roi_px: list = field(repr=False, default_factory=list)
    center_ab_mm: np.ndarray = field(repr=False, default=None)
    quality: dict = field(default_factory=dict)
    verdict: str = "ok"              # ok | doubtful (quality["doubtful_because"] says why)
    u_diameter_mm: float | None = None   # combined standard uncertainty (measure/uncertainty.py)
    u_center_mm: float | None = None
    uncertainty: dict | None = None      # the budgets: terms, basis, dominant term


@dataclass(frozen=True)
class Line:
    point_mm: np.ndarray
    direction: np.ndarray
    fit_rms_mm: float
    n_edge_points: int
    sigma_offset_mm: float
    sigma_angle_rad: float
    length_mm: float
    source: str
    edge_uv_px: np.ndarray = field(repr=False)
    roi_px: list = field(repr=False, default_factory=list)
    point_ab_mm: np.ndarray = field(repr=False, default=None)
    direction_ab: np.ndarray = field(repr=False, default=None)
    quality: dict = field(default_factory=dict)
    verdict: str = "ok"
    u_offset_mm: float | None = None
    u_angle_rad: float | None = None
    uncertainty: dict | None = field(repr=False, default=None)


@dataclass(frozen=True)
class Measurement:
    mode: str
    holes: list
    lines: list
    critical_dimensions: list        # dicts: hole, line, distance_mm, sigma_mm
    plane: dict
    cloud: dict
    timing_ms: dict
    edges3d_uv_px: np.ndarray = field(repr=False)
    notes: list = field(default_factory=list)
    # Finer wall-clock split of the stages (ms), in run order, for benchmarks: "stage.step" keys
    # summing to the stage's timing_ms entry (not written to result.json).
    profile_ms: dict = field(default_factory=dict, repr=False)
    # The 2-D stage (edges2d_fit) split by feature (ms): "H0", "H1", ..., "L0", ... (each seed's time
    # charged to the hole or boundary it gave, or to "unconfirmed" seeds), "other" the rest of the
    # stage; the values add up to timing_ms["edges2d_fit"] (not written to result.json).
    feature_ms: dict = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict:
        holes = [{
            "center_mm": h.center_mm, "diameter_mm": h.diameter_mm, "center_px": h.center_px,
            "fit_rms_mm": h.fit_rms_mm, "n_edge_points": h.n_edge_points, "roundness_mm": h.roundness_mm,
            "sigma_center_mm": h.sigma_center_mm, "sigma_diameter_mm": h.sigma_diameter_mm,
            "coverage_deg": h.coverage_deg, "verdict": h.verdict, "quality": h.quality,
            "u_diameter_mm": h.u_diameter_mm, "u_center_mm": h.u_center_mm, "uncertainty": _public_budget(h.uncertainty),
        } for h in self.holes]
        lines = [{
            "point_mm": ln.point_mm, "direction": ln.direction, "fit_rms_mm": ln.fit_rms_mm,
            "n_edge_points": ln.n_edge_points, "sigma_offset_mm": ln.sigma_offset_mm,
            "sigma_angle_rad": ln.sigma_angle_rad, "length_mm": ln.length_mm, "verdict": ln.verdict,
            "quality": ln.quality, "u_offset_mm": ln.u_offset_mm, "u_angle_rad": ln.u_angle_rad,
            "uncertainty": _public_budget(ln.uncertainty),
        } for ln in self.lines]
        return {"schema_version": SCHEMA_VERSION, "units": "mm", "mode": self.mode, "holes": holes,
                "lines": lines, "critical_dimensions": self.critical_dimensions, "plane": self.plane,
                "cloud": self.cloud, "timing_ms": self.timing_ms, "notes": self.notes}


def _public_budget(b):
    return None if b is None else {k: v for k, v in b.items() if not k.startswith("_")}


class _Laps:
    """Wall-clock laps: ``lap("stage.step")`` adds the time since the previous lap to that key."""

    def __init__(self):
        self.ms: dict = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + 1e3 * (now - self._t)
        self._t = now

    def stage(self, prefix: str) -> float:
        return sum(v for k, v in self.ms.items() if k.split(".")[0] == prefix)


def _verdict(reasons: list) -> str:
    return "doubtful" if reasons else "ok"


def _common_quality(st: dict, choice: dict, cfg: MeasureConfig, scale: float) -> tuple[dict, list]:
    """Quality entries shared by holes and lines, and the reasons for a doubtful verdict."""
    exp_px = st["expected_edge_noise_px"]
    rms_px = st["fit_rms_px"]
    ratio = rms_px / exp_px if exp_px and np.isfinite(exp_px) else float("nan")
    near = [abs(c["offset_px"]) for c in choice["competing_edges"]]
    q = {"fit_rms_px": rms_px, "expected_edge_noise_px": exp_px, "fit_rms_over_expected": ratio,
         "image_noise_gl": st["noise_gl"], "edge_contrast_gl": st["contrast_gl"],
         "competing_edges": len(near), "nearest_competing_edge_px": min(near) if near else None,
         "edge_choice": choice}
    why = []
    sat = st["saturated_fraction"]
    q["saturated_fraction"] = sat
    if sat > cfg.max_saturated_fraction:
        why.append(f"{100 * sat:.0f} % of the edge points have a saturated bright side (the clipped step "
                   "pulls the edge toward the dark side)")
    if np.isfinite(ratio) and ratio > cfg.max_rms_over_expected and rms_px > cfg.rms_floor_px:
        why.append(f"fit rms {rms_px:.2f} px is {ratio:.1f}x the expected edge noise ({exp_px:.3f} px)")
    if near and min(near) < cfg.min_competing_edge_gap_px:
        why.append(f"another edge {min(near):.1f} px away blurs into the chosen one (they bias each other)")
    return q, why


def _weak_edge(st: dict) -> str:
    cn = st["contrast_gl"] / st["noise_gl"] if st["noise_gl"] else float("inf")
    return (f"its contrast is {cn:.1f}x the image noise, so its points scatter by {st['expected_edge_noise_px']:.2f} "
            "px (expected) and texture can pull it")


def _u_doubts(budget: dict, what: str, cfg: MeasureConfig, st: dict | None = None) -> list:
    """A weak edge (expected noise above ``cfg.max_expected_edge_noise_px``; with ``cfg.expanded_u_rule``
    "all", any feature) whose expanded uncertainty ``U`` (k = 2) exceeds ``cfg.max_ok_expanded_u_mm``: it
    cannot be ok. The reason names the weak edge, ``U``, the bound and the budget's largest term."""
    U = budget["U_mm"]
    exp_px = (st or {}).get("expected_edge_noise_px")
    weak = exp_px is not None and np.isfinite(exp_px) and exp_px > cfg.max_expected_edge_noise_px
    if not (weak or cfg.expanded_u_rule == "all"):
        return []
    head = f"weak edge: {_weak_edge(st)}; the" if weak else "the"
    if not np.isfinite(U):  # (right or refuse: an uncertainty that could not be computed bounds nothing)
        return [f"{head} {what}'s expanded uncertainty is not finite"]
    if not U > cfg.max_ok_expanded_u_mm:
        return []
    return [f"{head} {what}'s expanded uncertainty U = {1e3 * U:.1f} um (k = 2) exceeds "
            f"{1e3 * cfg.max_ok_expanded_u_mm:.1f} um (largest term: {budget.get('dominant')})"]


#: An uncorrected wall-pull term (the budget's ``wall``, where the rim's profiles gave no correction) may
#: take at most this share of ``max_ok_expanded_u_mm``: the pull it bounds has a sign the image does not
#: give (the wall's grey level against the hole's), and has reached 1.1 x the term (benchmarks/measure.py's
#: fringe chain at 0.1 mm/px, bright table: +23.5 um against a 21.2 um term), so a term of 8 um moves a
#: diameter by up to ~9 um, inside the 10 um.
UNCORRECTED_WALL_SHARE = 0.8


def _wall_doubts(ub: dict, cfg: MeasureConfig) -> list:
    """A hole whose wall strip blurs into its rim, the pull not corrected from the rim's profiles (a strip
    too narrow to resolve, under ~1.2 px: coarse pixels; profiles that do not fit; or the sectors a partial
    correction left: the budget's ``_wall_uncorrected_mm``), that model pull above
    ``UNCORRECTED_WALL_SHARE`` x ``cfg.max_ok_expanded_u_mm``: the term bounds a pull whose sign depends on
    the wall's grey level against the hole's (a wall between the top's and the hole's pulls the rim in, one
    darker than what the hole shows pushes it out), so the diameter may be off by about the term either
    way. The reason names the term and the bound."""
    t = ub.get("_wall_uncorrected_mm", 0.0)
    bound = UNCORRECTED_WALL_SHARE * cfg.max_ok_expanded_u_mm
    if not np.isfinite(t):  # (right or refuse: a wall term that could not be computed bounds nothing)
        return ["the hole's wall-pull term is not finite: the wall's pull on the rim is unbounded"]
    if not t > bound:
        return []
    how = ("its profiles corrected part of the turn only" if (ub.get("wall") or {}).get("profile_correction") else
           "its profiles gave no correction (a strip under ~1.2 px, or profiles that do not fit)")
    return [f"the hole's wall blurs into its rim and {how}: the pull left, of either sign (the wall's level against "
            f"the hole's), may move the diameter by about {1e3 * t:.1f} um (the wall term), beyond {1e3 * bound:.1f} um"]


def _blur_doubts(budget: dict, rms_px: float, cfg: MeasureConfig) -> list:
    """A hole rim blurred over ``cfg.blur_doubt_px`` or more (the budget's blur, read from the edge profile)
    whose fit scatters more than ``cfg.max_blurred_rms_px``: on a wide step the gradient's peak is flat, the
    image noise moves the sub-pixel points by several tenths of a px, and more of them toward the step's
    noisier (brighter) side: the rim drifts by 0.1-0.2 px, beyond what its scatter's share of the budget
    states as a bias."""
    S = budget.get("blur_px")
    if budget.get("blur_source") != "edge profile" or S is None or S < cfg.blur_doubt_px:
        return []
    if not (np.isfinite(rms_px) and rms_px > cfg.max_blurred_rms_px):
        return []
    return [f"the rim's edge is blurred over {S:.1f} px and its points scatter by {rms_px:.2f} px: the sub-pixel "
            "edge of a wide, noisy step drifts toward its noisier side (by 0.1-0.2 px)"]


def _hole_from_fit(ref, cam, frame, source, cfg: MeasureConfig, image=None, plane=None, thickness_mm=None) -> Hole:
    f = ref.fit
    c3 = frame.to_3d(f.center)[0]
    res = f.residuals[f.inliers]
    st = ref.stats
    q, why = _common_quality(st, ref.choice, cfg, ref.mm_per_px)
    d_c = float(np.linalg.norm(f.center - st["seed_center_ab_mm"]))
    d_r = float(f.radius - st["seed_radius_mm"])
    q = {"coverage_deg": f.coverage_deg, **q, "seed_center_offset_mm": d_c, "seed_radius_offset_mm": d_r,
         "wall_rim": st["wall_rim"], "wall_profile": st.get("wall_profile")}
    if f.coverage_deg < cfg.min_ok_coverage_deg:
        why.append(f"the rim is seen over {f.coverage_deg:.0f} deg only")
    why += parallax_doubts((ref.choice or {}).get("parallax"), st["wall_rim"], st.get("wall_profile"),
                           cfg.parallax_doubt_px)
    why += dark_wall_doubts((ref.choice or {}).get("parallax"), cfg.pull_doubt_px)
    r_in, r_out = st["roi_radii_mm"]
    if min(f.radius - r_in, r_out - f.radius) < ref.mm_per_px:
        why.append("the rim lies at the border of the region of interest placed by the 3-D seed")
    ub = None
    if image is not None:
        ub = unc.refined_budget(unc.hole_budget, image, cam, frame, ref, cfg.smoothing_sigma_px, plane, thickness_mm)
        why += unc.doubt_from_budget(ub["diameter"], "diameter") + _u_doubts(ub["diameter"], "diameter", cfg, st)
        why += _wall_doubts(ub, cfg) + _blur_doubts(ub, st["fit_rms_px"], cfg)
        q["calibration"] = ub["calibration"]
    q["doubtful_because"] = why
    return Hole(u_diameter_mm=None if ub is None else ub["diameter"]["u_mm"],
                u_center_mm=None if ub is None else ub["center"]["u_mm"], uncertainty=ub,
                center_mm=c3, diameter_mm=2 * f.radius + (0.0 if ub is None else ub["curvature_correction_mm"]),
                center_px=cam.project(c3[None])[0],
                fit_rms_mm=f.rms, n_edge_points=f.n_points, roundness_mm=float(res.max() - res.min()),
                sigma_center_mm=f.sigma_center, sigma_diameter_mm=2 * f.sigma_radius, coverage_deg=f.coverage_deg,
                source=source, edge_uv_px=ref.edges.uv_px, roi_px=ref.roi_px, center_ab_mm=f.center,
                quality=q, verdict=_verdict(why))


def _line_from_fit(ref, frame, source, cfg: MeasureConfig, image=None, cam=None, plane=None) -> Line:
    f = ref.fit
    st = ref.stats
    q, why = _common_quality(st, ref.choice, cfg, ref.mm_per_px)
    q = {"coverage": st["coverage"], **q, "seed_offset_mm": st["seed_offset_mm"]}
    if st["coverage"] < cfg.min_ok_line_coverage:
        why.append(f"edge points cover {100 * st['coverage']:.0f} % of the boundary's length only")
    lo, hi = st["roi_offsets_mm"]
    if min(st["seed_offset_mm"] - lo, hi - st["seed_offset_mm"]) < ref.mm_per_px:
        why.append("the edge lies at the border of the region of interest placed by the 3-D seed")
    ch = ref.choice
    strip = ch.get("side_face_strip_px")
    if ch.get("side_face_visible"):
        longs = [c for c in ch["competing_edges"] if c["long"]]
        if strip is not None and strip < cfg.min_competing_edge_gap_px:
            why.append(f"the side face is predicted {strip:.1f} px wide: its far edge blurs into the top edge")
        elif (not longs and not ch.get("paired") and not ch.get("far_edge_reading_excluded")
              and not (ch.get("top_side_3d") or {}).get("decisive") and not ch.get("narrow_strip_profile")):
            t3 = ch.get("top_side_3d") or {}
            short = (len(t3.get("hypotheses", [])) == 1
                     and t3["hypotheses"][0]["n_part_side"] <= t3["hypotheses"][0]["n_beyond"])
            why.append("the camera sees the side face, but only one long edge shows: "
                       + ("the cloud's top surface ends inside it, so it is the face's far edge" if short else
                          "it may be the face's far edge")
                       + " (a face as bright as the top hides the top edge)"
                       + ("" if strip is not None else "; the plate thickness is unknown"))
    ub = None
    if image is not None:
        ub = unc.refined_budget(unc.line_budget, image, cam, frame, ref, cfg.smoothing_sigma_px, plane)
        why += (unc.doubt_from_budget(ub["offset"], "boundary") + unc.edge_choice_doubts(ref.choice)
                + _u_doubts(ub["offset"], "boundary's offset", cfg, st))
        q["calibration"] = ub["calibration"]
    q["doubtful_because"] = why
    return Line(u_offset_mm=None if ub is None else ub["offset"]["u_mm"],
                u_angle_rad=None if ub is None else ub["u_angle_rad"], uncertainty=ub,
                point_mm=frame.to_3d(f.point)[0], direction=frame.direction_to_3d(f.direction)[0],
                fit_rms_mm=f.rms, n_edge_points=f.n_points, sigma_offset_mm=f.sigma_offset,
                sigma_angle_rad=f.sigma_angle_rad, length_mm=f.length, source=source,
                edge_uv_px=ref.edges.uv_px, roi_px=ref.roi_px, point_ab_mm=f.point, direction_ab=f.direction,
                quality=q, verdict=_verdict(why))


def _same_line(a: Line, b: Line, *, angle_deg: float = 1.0, offset_mm: float = 0.1) -> bool:
    cosang = abs(float(a.direction_ab @ b.direction_ab))
    nrm = np.array([-a.direction_ab[1], a.direction_ab[0]])
    return cosang > np.cos(np.radians(angle_deg)) and abs((b.point_ab_mm - a.point_ab_mm) @ nrm) < offset_mm


def _critical_dimensions(holes, lines, cfg: MeasureConfig | None = None) -> list:
    out = []
    for i, h in enumerate(holes):
        for j, ln in enumerate(lines):
            nrm = np.array([-ln.direction_ab[1], ln.direction_ab[0]])
            rel = h.center_ab_mm - ln.point_ab_mm
            dist = float(abs(rel @ nrm))
            along = float(rel @ ln.direction_ab)
            # D.3 of the limits note: centre variance along the normal + line offset + angle lever arm.
            sig = np.sqrt(h.sigma_center_mm**2 + ln.sigma_offset_mm**2 + (along * ln.sigma_angle_rad) ** 2)
            bad = [f"H{i} doubtful"] * (h.verdict != "ok") + [f"L{j} doubtful"] * (ln.verdict != "ok")
            ub = (unc.cd_budget(h.uncertainty, ln.uncertainty, dist, along)
                  if h.uncertainty is not None and ln.uncertainty is not None else None)
            if ub is not None and cfg is not None:
                bad += _u_doubts(ub, "CD", cfg)
            out.append({"hole": i, "line": j, "distance_mm": dist, "sigma_mm": float(sig),
                        "u_mm": None if ub is None else ub["u_mm"], "uncertainty": ub,
                        "verdict": _verdict(bad), "doubtful_because": bad})
    return out


def _mm_per_px_at_center(cam: Camera, frame: PlaneFrame, image_shape) -> float:
    h, w = image_shape[:2]
    uv = np.array([[w / 2, h / 2], [w / 2 + 10, h / 2]], float)
    X = cam.intersect_plane(uv, frame.plane)
    return float(np.linalg.norm(X[1] - X[0]) / 10)


def _camera_footprint(cam: Camera, plane, grid, image_shape) -> np.ndarray:
    """(H, W) grid cells whose top-plane point the camera sees (the image border back-projected)."""
    h, w = image_shape[:2]
    t = np.linspace(0, 1, 33)[:-1]
    border = np.concatenate([np.column_stack([t * w, 0 * t]), np.column_stack([w + 0 * t, t * h]),
                             np.column_stack([w - t * w, h + 0 * t]), np.column_stack([0 * t, h - t * h])]) - 0.5
    X = cam.intersect_plane(border, plane)
    X = X[np.all(np.isfinite(X), axis=1)]
    m = np.zeros(grid.shape, np.uint8)
    if len(X) >= 3:
        cells = (X[:, :2] - grid.origin_mm) / grid.pitch_mm
        cv2.fillPoly(m, [np.round(cells * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return m.astype(bool)


def _thickness_mm(seg) -> float | None:
    """Distance from the top plane to a parallel plane behind it (the table the part rests on), or
    None when the cloud holds none (a void behind the part)."""
    n, d = seg.plane.normal, seg.plane.d_mm
    best = None
    for pl in seg.other_planes:
        c = float(pl.normal @ n)
        if abs(c) < np.cos(np.radians(2.0)):
            continue
        gap = abs(float(np.sign(c) * pl.d_mm - d))
        if 0.05 < gap < 100 and (best is None or gap < best):
            best = gap
    return best


def _detect_2d_seeds(image, cam, frame, cfg) -> tuple[list, list]:
    """The conventional method: Canny + Hough circles and lines on the whole image."""
    scale = _mm_per_px_at_center(cam, frame, image.shape)
    img8 = image if image.dtype == np.uint8 else cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    blur = cv2.GaussianBlur(img8, (0, 0), 1.5)
    edges = cv2.Canny(blur, 40, 100)
    rmin = max(int(cfg.min_hole_diameter_mm / 2 / scale), 3)
    rmax = int(cfg.max_hole_diameter_mm / 2 / scale)
    circles = cv2.HoughCircles(blur, cv2.HOUGH_GRADIENT, dp=1.5, minDist=2 * rmin, param1=100, param2=40,
                               minRadius=rmin, maxRadius=rmax)
    seeds_h = []
    circles = None if circles is None else np.asarray(circles).reshape(-1, np.asarray(circles).shape[-1])
    if circles is not None:
        for x, y, r in circles[: cfg.max_holes_2d, :3]:
            X = cam.intersect_plane(np.array([[x, y], [x + r, y]]), frame.plane)
            if np.all(np.isfinite(X)):
                ab = frame.to_2d(X)
                seeds_h.append((ab[0], float(np.linalg.norm(ab[1] - ab[0]))))
    seeds_l = []
    lines = cv2.HoughLines(edges, 1, np.pi / 360, threshold=max(100, min(image.shape) // 4))
    lines = None if lines is None else np.asarray(lines).reshape(-1, np.asarray(lines).shape[-1])
    if lines is not None and len(lines):
        rho, theta = lines[0][:2]
        p = np.array([np.cos(theta) * rho, np.sin(theta) * rho])
        d = np.array([-np.sin(theta), np.cos(theta)])
        X = cam.intersect_plane(np.array([p - 50 * d, p + 50 * d]), frame.plane)
        if np.all(np.isfinite(X)):
            ab = frame.to_2d(X)
            dd = ab[1] - ab[0]
            seeds_l.append(((ab[0] + ab[1]) / 2, dd / np.linalg.norm(dd)))
    return seeds_h, seeds_l


def _z_points_to_camera(points_mm: np.ndarray, camera: Camera) -> bool:
    """True when the camera's centre lies on the cloud's +z side of its points (z up, towards the camera)."""
    P = np.asarray(points_mm, float)
    if P.ndim != 2 or P.shape[1] != 3 or not len(P):
        return False
    return camera_z_offset_mm(camera.R, camera.t, P[:: max(1, len(P) // 20000), 2]) > 0


def _turned_back(m: "Measurement", F: np.ndarray) -> "Measurement":
    """A measurement made in the turned frame, its 3-D results given in the cloud's own frame (F = F^-1)."""
    holes = [replace(h, center_mm=F @ h.center_mm) for h in m.holes]
    lines = []
    for ln in m.lines:
        q = dict(ln.quality)
        ch = q.get("edge_choice")
        if isinstance(ch, dict) and ch.get("toward_part") is not None:
            q["edge_choice"] = dict(ch, toward_part=F @ np.asarray(ch["toward_part"], float))
        lines.append(replace(ln, point_mm=F @ ln.point_mm, direction=F @ ln.direction, quality=q))
    plane = dict(m.plane, normal=F @ np.asarray(m.plane["normal"], float))
    return replace(m, holes=holes, lines=lines, plane=plane)


def _hole_task(i: int, image, camera, frame, seeds_h, cfg: MeasureConfig, inner, outer, plane_q, thickness):
    """Hole seed ``i`` of ``seeds_h`` refined in the image, its size checked and its budget made:
    ``("hole", centre_ab, radius, Hole)``, ``("note", why)`` (not confirmed in 2-D) or ``("skip",)`` (a size
    outside the configured range). (Run by :func:`_measure_part`, or beside it by a worker process:
    :mod:`fusedge.measure.workers`.)"""
    c_ab, r, empty = seeds_h[i]
    try:
        # A 3-D candidate with no point inside (no floor seen, or a sensor gap) must show a
        # nearly closed rim in the image, dark or bright: a specular gap shows none.
        ref = refine_hole(image, camera, frame, c_ab, r, inner_mm=inner, outer_mm=outer,
                          sigma_px=cfg.smoothing_sigma_px, max_angle_deg=cfg.max_normal_angle_deg,
                          min_coverage=0.7 if empty else 0.4, thickness_mm=thickness)
    except EstimationError as err:
        return ("note", f"hole seed at {np.round(c_ab, 3).tolist()} mm (plane) not confirmed in 2-D: {err}")
    if not (cfg.min_hole_diameter_mm <= 2 * ref.fit.radius <= cfg.max_hole_diameter_mm):
        return ("skip",)
    new = _hole_from_fit(ref, camera, frame, cfg.mode, cfg, image=image, plane=plane_q, thickness_mm=thickness)
    return ("hole", ref.fit.center, ref.fit.radius, new)


def measure_part(image: np.ndarray, points_mm: np.ndarray, camera: Camera, *,
                 config: MeasureConfig | None = None, timing_ms: dict | None = None) -> Measurement:
    """Measure holes, straight boundaries and hole-to-boundary critical dimensions.

    Parameters
    ----------
    image : (H, W) grey image (not rescaled), same viewpoint as the cloud's sensor
    points_mm : (N, 3) cloud in the sensor frame (mm), z along the sensor axis (away from the sensor),
        or a height map with z up towards the camera (a profiler's convention: told from the camera's
        position in the calibration, measured in a frame turned 180 deg about x, results in this frame)
    camera : calibrated camera, ``X_cam = R X_cloud + t``
    config : settings (mode, detectors, ROI widths, ...)
    timing_ms : extra timings to report (e.g. loading), merged into the result

    Raises
    ------
    InputError for inconsistent inputs; EstimationError when no part surface is found.
    """
    if not _z_points_to_camera(points_mm, camera):
        return _measure_part(image, points_mm, camera, config=config, timing_ms=timing_ms)
    F = Z_UP_TURN
    turned = replace(camera, R=camera.R @ F)  # X_cam = R X = (R F)(F X): the same camera, the turned cloud
    m = _measure_part(image, np.asarray(points_mm, float) @ F, turned, config=config, timing_ms=timing_ms)
    m = _turned_back(m, F)
    note = ("the cloud's z axis points towards the camera (a height map, z up): its 3-D stages ran in a "
            "frame turned 180 deg about x; every result is given in the cloud's own frame")
    return replace(m, notes=[note] + list(m.notes))


def _measure_part(image: np.ndarray, points_mm: np.ndarray, camera: Camera, *,
                  config: MeasureConfig | None = None, timing_ms: dict | None = None) -> Measurement:
    """:func:`measure_part` on a cloud whose z axis points away from the camera."""
    cfg = config or MeasureConfig()
    T = dict(timing_ms or {})
    t0 = time.perf_counter()
    if image.ndim != 2 or image.size == 0:
        raise InputError(f"image must be a non-empty (H, W) grey array, got shape {image.shape}")
    P = np.asarray(points_mm, float)
    notes = []
    laps = _Laps()
    # The 3-D stages only place regions of interest: a grid of ~100 k cells is plenty, and the
    # down-sampling (the paper's, by selection of one point per cell) makes them 4-9x cheaper.
    grid = build_ortho_grid(P, pitch_mm=cfg.lateral_resolution_mm, max_cells=cfg.max_grid_cells, reduce="pick")
    # The raw cloud's own pitch (the grid's is a multiple of it, chosen for speed): what the 3-D side
    # of the boundary edge choice can resolve, independent of the grid size.
    cloud_pitch = grid.cloud_pitch_mm if grid.cloud_pitch_mm is not None else estimate_pitch_mm(P)
    laps.lap("preprocess.grid")
    grid, removed = remove_outliers_grid(grid, std_ratio=cfg.outlier_std_ratio)
    laps.lap("preprocess.outliers")
    seg = segment_top_surface(grid)
    laps.lap("preprocess.segment")
    top_pts = grid.points(seg.top_mask)
    frame = PlaneFrame(seg.plane, origin_hint_mm=np.ones(len(top_pts)) @ top_pts / max(len(top_pts), 1))
    # The field of view is what the camera sees of the top plane as well as the data's hull: where
    # nothing lies behind the part (a void, a dark table the sensor does not return), the data end
    # at the part's boundary, and that boundary is inside the camera's view.
    seg = replace(seg, support_mask=seg.support_mask | _camera_footprint(camera, seg.plane, grid, image.shape))
    thickness = _thickness_mm(seg)
    thickness_source = "table plane in the cloud" if thickness is not None else None
    laps.lap("preprocess.frame")
    T["preprocess"] = laps.stage("preprocess")

    if cfg.edges3d == "step":
        e3 = step_edges(grid, seg.top_mask, radius_cells=cfg.step_radius_cells, support_mask=seg.support_mask)
    else:
        e3 = laplacian_edges(grid, seg.top_mask, threshold_mm=cfg.laplacian_threshold_mm,
                             support_mask=seg.support_mask)
    laps.lap("edges3d.detect")
    coarse_h, coarse_l = group_edges(e3, frame, grid, seg, radius_cells=cfg.step_radius_cells,
                                     min_hole_radius_mm=cfg.min_hole_diameter_mm / 2,
                                     max_hole_radius_mm=cfg.max_hole_diameter_mm / 2,
                                     min_line_length_mm=cfg.min_line_length_mm)
    laps.lap("edges3d.group")
    e3_uv = camera.project(e3.points_mm) if len(e3.points_mm) else np.zeros((0, 2))
    laps.lap("edges3d.project")
    T["edges3d"] = laps.stage("edges3d")

    holes, lines = [], []
    plane_q = {"rms_mm": seg.plane.rms_mm, "n_cells": int(seg.top_mask.sum())}
    feat_ms = {}

    def charge(label: str, since: float) -> None:
        feat_ms[label] = feat_ms.get(label, 0.0) + 1e3 * (time.perf_counter() - since)
    if cfg.mode == "3d":
        # The 3-D edges alone: located to the point spacing and biased by the sensor's diffraction
        # band (tens of um); every feature says so.
        why3d = ["3-D edges only (--mode 3d): located to the point spacing and the sensor's edge band"]
        q3d = {"doubtful_because": why3d}
        for ch in coarse_h:
            c3 = frame.to_3d(ch.center_ab_mm)[0]
            holes.append(Hole(center_mm=c3, diameter_mm=2 * ch.radius_mm, center_px=camera.project(c3[None])[0],
                              fit_rms_mm=ch.rms_mm, n_edge_points=ch.n_points, roundness_mm=float("nan"),
                              sigma_center_mm=ch.rms_mm * np.sqrt(2 / max(ch.n_points, 1)),
                              sigma_diameter_mm=2 * ch.rms_mm / np.sqrt(max(ch.n_points, 1)),
                              coverage_deg=ch.coverage_deg, source="3d", edge_uv_px=np.zeros((0, 2)),
                              center_ab_mm=ch.center_ab_mm, quality=q3d, verdict="doubtful"))
        for cl in coarse_l:
            lines.append(Line(point_mm=frame.to_3d(cl.point_ab_mm)[0],
                              direction=frame.direction_to_3d(cl.direction_ab)[0], fit_rms_mm=cl.rms_mm,
                              n_edge_points=cl.n_points, sigma_offset_mm=cl.rms_mm / np.sqrt(max(cl.n_points, 1)),
                              sigma_angle_rad=float("nan"), length_mm=cl.length_mm, source="3d",
                              edge_uv_px=np.zeros((0, 2)), point_ab_mm=cl.point_ab_mm,
                              direction_ab=cl.direction_ab, quality=q3d, verdict="doubtful"))
        laps.lap("edges2d_fit.3d")
    else:
        if cfg.mode == "fused":
            seeds_h = [(ch.center_ab_mm, ch.radius_mm, ch.empty) for ch in coarse_h]
            seeds_l = [(cl.point_ab_mm, cl.direction_ab, cl.object_side) for cl in coarse_l]
            inner, outer = cfg.roi_inner_mm, cfg.roi_outer_mm
        else:
            sh, sl = _detect_2d_seeds(image, camera, frame, cfg)
            seeds_h = [(c, r, False) for c, r in sh]
            seeds_l = [(p, d, None) for p, d in sl]
            inner = outer = 0.25
            laps.lap("seeds2d.hough")
            T["seeds2d"] = laps.stage("seeds2d")  # whole-image Canny + Hough
        line_notes = []

        def measure_lines(thickness, thickness_u):
            for p_ab, d_ab, side in seeds_l:
                t_seed = time.perf_counter()
                try:
                    ref = refine_line(image, camera, frame, p_ab, d_ab, object_side=side, inner_mm=inner,
                                      outer_mm=outer, sigma_px=cfg.smoothing_sigma_px,
                                      max_angle_deg=cfg.max_normal_angle_deg, thickness_mm=thickness,
                                      max_inward_mm=MAX_INWARD_PITCHES * cloud_pitch if cfg.mode == "fused" else None,
                                      cloud_mm=P if cfg.mode == "fused" else None, cloud_pitch_mm=cloud_pitch,
                                      thickness_u=thickness_u)
                except EstimationError as err:
                    line_notes.append(f"boundary seed not confirmed in 2-D: {err}")
                    charge("unconfirmed", t_seed)
                    continue
                new = _line_from_fit(ref, frame, cfg.mode, cfg, image=image, cam=camera, plane=plane_q)
                dup = [k for k, ln in enumerate(lines) if _same_line(ln, new)]
                if dup:
                    if lines[dup[0]].n_edge_points < new.n_edge_points:
                        lines[dup[0]] = new
                    charge(f"L{dup[0]}", t_seed)
                    continue
                lines.append(new)
                charge(f"L{len(lines) - 1}", t_seed)
            laps.lap("edges2d_fit.lines")

        thickness_u = (0.01, "fit")  # the table plane's
        task = (camera, frame, seeds_h, cfg, inner, outer, plane_q, thickness)
        # Each seed's refinement, checks and budget, merged in the seeds' order: here, or shared with the
        # worker processes beside this one where workers.start ran (the same values). With the plate
        # thickness known (the table plane) the boundaries do not wait for the holes: with workers they
        # are measured here while the workers take the first holes.
        early = (lambda: measure_lines(thickness, thickness_u)) if thickness is not None and seeds_l else None
        shared, lines_done = workers.share_holes(len(seeds_h), image, task, lambda i: _hole_task(i, image, *task),
                                                 first=early)
        for (kind, *res), ms in shared:
            if kind != "hole":
                if kind == "note":
                    notes.append(res[0])
                feat_ms["unconfirmed"] = feat_ms.get("unconfirmed", 0.0) + ms
                continue
            center, radius, new = res
            dup = [k for k, h in enumerate(holes) if np.linalg.norm(h.center_ab_mm - center) < 0.5 * radius]
            if dup:
                # Two seeds led to one hole (a 3-D candidate beside a real hole, or repeated Hough
                # circles): keep the better fit.
                if new.fit_rms_mm < holes[dup[0]].fit_rms_mm:
                    holes[dup[0]] = new
                label = f"H{dup[0]}"
            else:
                holes.append(new)
                label = f"H{len(holes) - 1}"
            feat_ms[label] = feat_ms.get(label, 0.0) + ms
        laps.lap("edges2d_fit.holes")
        if thickness is None:
            # Nothing behind the part in the cloud: the plate thickness from the far rims of the
            # holes' visible walls in the image, when they show. Two or more holes that agree within
            # WALL_AGREE_REL cross-check it (u: their largest deviation from the median, at least 1 %);
            # one hole, or holes that disagree: +-10 %, assumed.
            walls = [h.quality["wall_rim"]["thickness_mm"] for h in holes if h.quality.get("wall_rim")]
            if walls:
                thickness = float(median(np.asarray(walls)))
                thickness_source = "far rim of the holes' visible walls (image)"
                dev = max(abs(w / thickness - 1) for w in walls)
                thickness_u = ((max(dev, 0.01), "fit") if len(walls) >= 2 and dev <= WALL_AGREE_REL
                               else (0.1, "assumed"))
        if not lines_done:
            measure_lines(thickness, thickness_u)
        notes += line_notes
    T["edges2d_fit"] = laps.stage("edges2d_fit")
    if feat_ms:
        feat_ms = dict(sorted(feat_ms.items(), key=lambda kv: (kv[0][0] != "H", len(kv[0]), kv[0])))
        feat_ms["other"] = max(T["edges2d_fit"] - sum(feat_ms.values()), 0.0)
    cds = _critical_dimensions(holes, lines, cfg)
    T["total"] = T.get("load", 0.0) + 1e3 * (time.perf_counter() - t0)
    plane = {"normal": seg.plane.normal, "d_mm": seg.plane.d_mm, "rms_mm": seg.plane.rms_mm,
             "n_cells": int(seg.top_mask.sum())}
    cloud = {"n_points": int(len(P)), "pitch_mm": grid.pitch_mm, "n_outlier_cells_removed": int(removed.sum()),
             "edges3d_method": e3.method, "n_edge_points_3d": int(len(e3.points_mm)),
             "coarse_holes": len(coarse_h), "coarse_lines": len(coarse_l),
             "mm_per_px_center": _mm_per_px_at_center(camera, frame, image.shape),
             "plate_thickness_mm": thickness, "plate_thickness_source": thickness_source}
    return Measurement(mode=cfg.mode, holes=holes, lines=lines, critical_dimensions=cds, plane=plane, cloud=cloud,
                       timing_ms=T, edges3d_uv_px=e3_uv, notes=notes, profile_ms=laps.ms, feature_ms=feat_ms)
