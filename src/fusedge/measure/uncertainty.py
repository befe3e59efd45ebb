"""Standard uncertainty of each measured feature: the fit's statistical term and the systematic terms.

The fit's KCR sigma (``sigma_*_mm``) says how well the edge points pin the circle or line down if their
errors were independent. It leaves out what moves all of them together; this module adds those terms,
each from what the capture shows, and combines them in quadrature (GUM, uncorrelated terms):

``statistical``
    max(KCR sigma, sector sigma): the residuals averaged per angular sector (hole) or per length sector
    (line), the spread of those means over sqrt(number of sectors). Texture along an edge (fibres, a
    scratch) moves neighbouring points together; the sector means see it, the KCR sigma does not.
``texture``
    texture on the top surface next to an edge (fibres, grain) shifts the gradient maximum of whole
    stretches of it the same way: ``TEXTURE_FACTOR`` times the fit rms in excess of the image noise's
    share (D.1 of the limits note), per edge, not divided by the number of points.
``edge_location``
    the sub-pixel detector's residual bias on a blurred step, ``EDGE_BIAS_PX`` times the pixel footprint
    in mm (``mm_per_px`` at the feature), per edge; a diameter has two.
``curvature``
    the gradient maximum of a blurred circle lies inside the true rim by about ``S^2 / (2 R)`` px (``S`` the
    total blur, lens + pre-smoothing, estimated from the edge profile; ``R`` the radius in px). A diameter
    reads short by twice that; the term is its magnitude.
``competing_edge``
    another edge ``g`` px away (side-face strip, the hole's visible wall, a shadow) pulls the gradient
    maximum by about ``c g exp(-g^2 / (2 S^2))`` px (``c`` the share of the feature it runs along).
``plane``
    the top plane's height and tilt error propagated to a length in it (scale ``dz / h``).
``calibration``
    the camera's stated reprojection uncertainty, when the calibration gives one (``rms_px``); else 0
    and listed as not included.

``k`` (coverage factor) is 2: the expanded uncertainty ``U = k u`` is what the decision rule uses. The
coefficients were calibrated on benchmarks/measure_uncertainty.py (simulated captures 320 x 240 to
1600 x 1200, all set-ups and textures) so that ``|error| <= 2 u`` holds for >= 95 % of the features.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

K_COVERAGE = 2.0
EDGE_BIAS_PX = 0.02          # residual per-edge bias of the sub-pixel detector (calibrated)
CURVATURE_FACTOR = 1.0       # multiplier of S^2 / (2 R) (calibrated)
TEXTURE_FACTOR = 0.5         # per-edge shift per px of excess fit rms (calibrated)
SECTORS_HOLE = 16
SECTOR_LEN_PX = 12.0         # length sector of a line, in px along it
FALLBACK_BLUR_PX = 1.2       # lens blur assumed when the edge profile cannot be read
MAX_ASSUMED_SHARE = 0.5      # a budget more than half (in variance) made of assumed terms is doubtful

# Terms whose size the capture shows ("capture"), the fit gives ("fit"), a calibrated model states
# ("model"), or nothing in the capture supports ("assumed": e.g. a blur that the profile could not give).
_BASIS = ("fit", "capture", "model", "assumed")


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = img.shape
    x = np.clip(x, 0, w - 1.000001)
    y = np.clip(y, 0, h - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return ((img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx) * (1 - fy)
            + (img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx) * fy)


def edge_blur_px(image: np.ndarray, uv_px: np.ndarray, normal: np.ndarray, magnitude: np.ndarray,
                 smoothing_px: float, *, reach_px: float = 4.0, max_points: int = 400) -> float | None:
    """Total blur ``S`` (px, lens + pixel + pre-smoothing) of an edge from its profile.

    A step of height ``h`` blurred by ``S`` has a peak gradient of about ``h / (sqrt(2 pi) S)``: ``h`` from the
    grey levels ``reach_px`` each side along the normal, the peak from the edge points' gradient magnitude.
    Median over the points; None when fewer than 12 points give a step. Never below the pre-smoothing.
    """
    n = len(uv_px)
    if n < 12:
        return None
    idx = np.linspace(0, n - 1, min(n, max_points)).astype(int)
    f = image.astype(np.float64)
    uv, nm, g = uv_px[idx], normal[idx], magnitude[idx]
    ts = np.arange(reach_px - 1.0, reach_px + 1.01, 0.5)
    hi = np.median([_bilinear(f, uv[:, 0] + t * nm[:, 0], uv[:, 1] + t * nm[:, 1]) for t in ts], axis=0)
    lo = np.median([_bilinear(f, uv[:, 0] - t * nm[:, 0], uv[:, 1] - t * nm[:, 1]) for t in ts], axis=0)
    h = hi - lo
    ok = (h > 0) & (g > 0)
    if ok.sum() < 12:
        return None
    # The detector's derivative is a central difference (Sobel / 8): on a step blurred by S its peak is
    # h erf(1 / (S sqrt 2)) / 2 (-> h / (sqrt(2 pi) S) for a wide blur).
    r = np.median(g[ok] / h[ok])
    if not 0 < 2 * r < 1:
        return None
    S = 1.0 / NormalDist().inv_cdf(0.5 + float(r))  # 1 / (sqrt 2 erfinv(2 r)), without SciPy's import
    return float(max(S, smoothing_px)) if np.isfinite(S) else None


def _sector_sigma(values: np.ndarray, sectors: np.ndarray, n_sec: int, *, min_per_sector: int = 3) -> tuple[float, int]:
    """Standard error of the mean of ``values`` from their per-sector means: std(means) / sqrt(K)."""
    means = [values[sectors == k].mean() for k in range(n_sec) if np.sum(sectors == k) >= min_per_sector]
    K = len(means)
    if K < 4:
        return float("nan"), K
    return float(np.std(means, ddof=1) / np.sqrt(K)), K


def _competing_px(competing: list, blur_px: float, max_gap_px: float = 12.0) -> float:
    """Pull (px) of the nearest competing edges on the chosen one: ``c g exp(-g^2 / (2 S^2))``, summed."""
    tot = 0.0
    for c in competing or []:
        g = abs(float(c.get("offset_px", np.inf)))
        if not np.isfinite(g) or g > max_gap_px or g < 1e-6:
            continue
        cov = float(min(max(c.get("coverage", 1.0), 0.0), 1.0))
        tot += cov * g * np.exp(-g * g / (2 * blur_px * blur_px))
    return float(tot)


def _texture_px(fit_rms_px: float, expected_px: float | None) -> float:
    """Fit rms (px) beyond what the image noise explains, times ``TEXTURE_FACTOR``."""
    e = expected_px if expected_px is not None and np.isfinite(expected_px) else 0.0
    return float(TEXTURE_FACTOR * np.sqrt(max(fit_rms_px * fit_rms_px - e * e, 0.0)))


def _combine(terms: dict, basis: dict) -> dict:
    """Root-sum-square of the terms, the dominant one and the share of assumed terms (variance)."""
    var = {k: float(v) ** 2 for k, v in terms.items() if v is not None and np.isfinite(v)}
    tot = sum(var.values())
    u = float(np.sqrt(tot))
    dom = max(var, key=var.get) if var else None
    assumed = sum(v for k, v in var.items() if basis.get(k) == "assumed")
    return {"u_mm": u, "k": K_COVERAGE, "U_mm": K_COVERAGE * u, "terms_mm": {k: float(v) for k, v in terms.items()},
            "basis": dict(basis), "dominant": dom, "share": {k: (v / tot if tot > 0 else 0.0) for k, v in var.items()},
            "assumed_share": float(assumed / tot) if tot > 0 else 0.0}


def _calibration_px(camera) -> float | None:
    v = getattr(camera, "rms_px", None)
    return float(v) if v is not None and np.isfinite(v) else None


def _plane_rel(plane: dict | None, camera_height_mm: float | None) -> float:
    """Relative scale error of lengths in the top plane: the plane height's standard error / height."""
    if not plane or not camera_height_mm:
        return 0.0
    rms, n = float(plane.get("rms_mm", 0.0) or 0.0), max(int(plane.get("n_cells", 1) or 1), 1)
    return float(rms / np.sqrt(n) / camera_height_mm)


def hole_budget(image, fit, edges, mm_per_px: float, competing: list, *, smoothing_px: float,
                ab_mm: np.ndarray, plane: dict | None = None, camera_height_mm: float | None = None,
                calibration_px: float | None = None, expected_noise_px: float | None = None) -> dict:
    """Uncertainty budgets of a hole's diameter and centre.

    ``fit``: the CircleFit (plane mm), ``edges``: its inlier SubpixelEdges, ``ab_mm``: those points in the
    plane (same order), ``competing``: the refinement's competing edges (``offset_px``, ``coverage``).
    Returns ``{"diameter": budget, "center": budget, "blur_px", "blur_source"}``; a budget is
    ``{"u_mm", "k", "U_mm", "terms_mm", "basis", "dominant", "share", "assumed_share"}``.
    """
    S = edge_blur_px(image, edges.uv_px, edges.normal, edges.magnitude, smoothing_px)
    src = "edge profile"
    if S is None:
        S, src = float(np.hypot(FALLBACK_BLUR_PX, smoothing_px)), "assumed"
    rel = ab_mm - fit.center
    res = np.hypot(rel[:, 0], rel[:, 1]) - fit.radius
    sec = (np.floor((np.arctan2(rel[:, 1], rel[:, 0]) + np.pi) / (2 * np.pi) * SECTORS_HOLE).astype(int)
           % SECTORS_HOLE)
    s_sec, _ = _sector_sigma(res, sec, SECTORS_HOLE)
    s_r = float(np.nanmax([fit.sigma_radius, s_sec]))
    s_c = float(np.nanmax([fit.sigma_center, np.sqrt(2) * s_sec]))
    R_px = fit.radius / mm_per_px
    curv = CURVATURE_FACTOR * S * S / (2 * R_px) * mm_per_px
    comp = _competing_px(competing, S) * mm_per_px
    cal = (calibration_px or 0.0) * mm_per_px
    p_rel = _plane_rel(plane, camera_height_mm)
    blur_basis = "capture" if src == "edge profile" else "assumed"
    tex = _texture_px(fit.rms / mm_per_px, expected_noise_px) * mm_per_px
    basis = {"statistical": "fit", "texture": "fit", "edge_location": "model", "curvature": blur_basis,
             "competing_edge": blur_basis, "plane": "fit",
             "calibration": "capture" if calibration_px is not None else "model"}
    d_terms = {"statistical": 2 * s_r, "texture": 2 * tex, "edge_location": 2 * EDGE_BIAS_PX * mm_per_px,
               "curvature": 2 * curv,
               "competing_edge": 2 * comp, "plane": 2 * fit.radius * p_rel, "calibration": 2 * cal}
    c_terms = {"statistical": s_c, "competing_edge": comp, "calibration": cal}
    return {"diameter": _combine(d_terms, basis), "center": _combine(c_terms, basis), "blur_px": S,
            "blur_source": src, "mm_per_px": float(mm_per_px),
            "calibration": "included" if calibration_px is not None else "not included (no rms_px in the calibration)"}


def line_budget(image, fit, edges, mm_per_px: float, competing: list, *, smoothing_px: float, ab_mm: np.ndarray,
                plane: dict | None = None, camera_height_mm: float | None = None,
                calibration_px: float | None = None, expected_noise_px: float | None = None) -> dict:
    """Uncertainty budgets of a boundary line: ``offset`` (mm, along its normal) and ``angle`` (rad)."""
    S = edge_blur_px(image, edges.uv_px, edges.normal, edges.magnitude, smoothing_px)
    src = "edge profile"
    if S is None:
        S, src = float(np.hypot(FALLBACK_BLUR_PX, smoothing_px)), "assumed"
    rel = ab_mm - fit.point
    res = rel @ fit.normal
    t = rel @ fit.direction
    L = max(float(t.max() - t.min()), 1e-9) if len(t) else 1e-9
    n_sec = int(np.clip(L / (SECTOR_LEN_PX * mm_per_px), 4, 200))
    sec = np.clip(((t - t.min()) / L * n_sec).astype(int), 0, n_sec - 1)
    s_sec, _ = _sector_sigma(res, sec, n_sec)
    s_off = float(np.nanmax([fit.sigma_offset, s_sec]))
    # the slope of K independent sector means (std sqrt(K) s_sec each) spread over L: sqrt(12) s_sec / L
    s_ang_sec = np.sqrt(12.0) * s_sec / L if np.isfinite(s_sec) else np.nan
    s_ang = float(np.nanmax([fit.sigma_angle_rad, s_ang_sec]))
    comp = _competing_px(competing, S) * mm_per_px
    cal = (calibration_px or 0.0) * mm_per_px
    blur_basis = "capture" if src == "edge profile" else "assumed"
    tex = _texture_px(fit.rms / mm_per_px, expected_noise_px) * mm_per_px
    basis = {"statistical": "fit", "texture": "fit", "edge_location": "model", "competing_edge": blur_basis,
             "plane": "fit", "calibration": "capture" if calibration_px is not None else "model"}
    o_terms = {"statistical": s_off, "texture": tex, "edge_location": EDGE_BIAS_PX * mm_per_px,
               "competing_edge": comp, "calibration": cal}
    return {"offset": _combine(o_terms, basis), "u_angle_rad": s_ang, "blur_px": S, "blur_source": src,
            "mm_per_px": float(mm_per_px), "plane_rel": _plane_rel(plane, camera_height_mm),
            "calibration": "included" if calibration_px is not None else "not included (no rms_px in the calibration)"}


def refined_budget(budget_fn, image, cam, frame, ref, smoothing_px: float, plane: dict | None) -> dict:
    """``budget_fn`` (:func:`hole_budget` or :func:`line_budget`) of a refined feature (RefinedHole or
    RefinedLine): its inlier edges back-projected onto the top plane, the camera's height above it."""
    ab = frame.to_2d(cam.intersect_plane(ref.edges.uv_px, frame.plane))
    height = float(abs(np.asarray(cam.center_mm, float) @ frame.plane.normal - frame.plane.d_mm))
    return budget_fn(image, ref.fit, ref.edges, ref.mm_per_px, ref.choice["competing_edges"], smoothing_px=smoothing_px,
                     ab_mm=ab, plane=plane, camera_height_mm=height, calibration_px=_calibration_px(cam),
                     expected_noise_px=ref.stats["expected_edge_noise_px"])


def cd_budget(hole: dict, line: dict, distance_mm: float, along_mm: float) -> dict:
    """Budget of a hole-centre-to-line distance: the centre's and the line offset's terms (independent
    features, added in quadrature per term), the angle's lever arm and the plane's scale."""
    hc, lo = hole["center"], line["offset"]
    terms = {}
    for k in dict.fromkeys([*hc["terms_mm"], *lo["terms_mm"]]):  # ordered: the same JSON in every run
        terms[k] = float(np.hypot(hc["terms_mm"].get(k, 0.0), lo["terms_mm"].get(k, 0.0)))
    terms["angle_lever"] = float(abs(along_mm) * line["u_angle_rad"]) if np.isfinite(line["u_angle_rad"]) else 0.0
    terms["plane"] = float(abs(distance_mm) * line.get("plane_rel", 0.0))
    basis = {**lo["basis"], **hc["basis"], "angle_lever": "fit", "plane": "fit"}
    return _combine(terms, basis)


def edge_choice_doubts(choice: dict) -> list:
    """Reasons to doubt a boundary's edge choice that its budget cannot bound: where the camera cannot see
    the side face, nothing beyond the top edge should run as a long straight edge along it; one that does
    means the taken edge may be texture on the top and the real top edge the one beyond."""
    if choice.get("side_face_visible"):
        return []
    beyond = [c for c in choice.get("competing_edges", []) if c.get("long") and c.get("offset_px", 0) < 0]
    if not beyond:
        return []
    g = min(abs(c["offset_px"]) for c in beyond)
    return [f"a long straight edge {g:.1f} px beyond the chosen top edge, where the camera cannot see the side "
            "face: the chosen edge may be texture on the top surface"]


def doubt_from_budget(budget: dict, what: str) -> list:
    """Reasons for a doubtful verdict from a budget: dominated by terms nothing in the capture supports."""
    if budget["assumed_share"] > MAX_ASSUMED_SHARE:
        names = [k for k, b in budget["basis"].items() if b == "assumed" and budget["share"].get(k, 0) > 0]
        return [f"the {what}'s uncertainty is dominated by assumed terms ({', '.join(names)}: "
                f"{100 * budget['assumed_share']:.0f} % of the variance; the edge profile gives no blur)"]
    return []
