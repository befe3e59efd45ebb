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
    the gradient maximum of a blurred circle lies inside the true rim by ``(S^2 + 1/3) / (2 R)`` px (``S`` the
    total blur, lens + pixel + pre-smoothing, estimated from the edge profile; ``1/3`` px^2 the variance of
    the detector's central difference, which averages the profile over +-1 px; ``R`` the radius in px). When
    the blur is read from the profile the diameter is corrected by that bias (``curvature_correction_mm``,
    tested on blurred discs: 0.6 - 1.5 px blur, 8 - 60 px radius, residual <= 0.003 px); the term,
    ``S^2 / (2 R)`` per edge, stays in the budget as the correction's uncertainty.
``competing_edge``
    another edge ``g`` px away (side-face strip, the hole's visible wall, a shadow) pulls the gradient
    maximum by about ``c g exp(-g^2 / (2 S^2))`` px (``c`` the share of the feature it runs along).
``wall``
    a through-hole's wall, seen inside the far side of its rim as a strip ``g = s (R + (c - F) . u) / mm_per_px``
    px wide (``s = T / (h + T)``, ``T`` the plate thickness, ``h`` the camera's height, ``F`` its foot,
    ``u`` the rim direction), blurs into the rim where ``g`` is under about 3 blurs and pulls it inward by
    about ``WALL_WEIGHT g exp(-g^2 / (2 S^2))`` px (the wall's grey level between the top's and the hole's);
    the diameter term is twice the mean pull over the rim, the centre's twice its first harmonic. With
    the thickness unknown (no table in the cloud, no far rim in the image), the largest pull over
    ``T`` 0.3 - 10 mm, marked assumed (a budget it dominates makes the hole doubtful). Where the rim's
    radial profiles gave the wall's level and the blur and the rim was corrected by the pull they give
    (``refine._rim_wall_profile``), the term is ``WALL_PROFILE_REL`` of that correction and, in
    quadrature, the model's pull times the share of the wall's sectors the profiles left uncorrected.
``plane``
    the top plane's height and tilt error propagated to a length in it (scale ``dz / h``).
``calibration``
    what the calibration file states (``fusedge.io.calibration``): the lens model's residual (its
    reprojection rms beyond the corner noise) times the pixel footprint, per edge, and the pose's
    covariance propagated to the depth of the top plane along the feature's ray: a plane placed ``dz``
    too far scales every length in it by ``dz / z``. Not stated: 0, and the budget and the quality block
    say "calibration uncertainty unknown".

``k`` (coverage factor) is 2: the expanded uncertainty ``U = k u`` is what the decision rule uses. The
coefficients were calibrated on benchmarks/measure_uncertainty.py (simulated captures 320 x 240 to
1600 x 1200, all set-ups and textures) so that ``|error| <= 2 u`` holds for >= 95 % of the features.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

from fusedge.geometry.stats import median, median_rows  # (np.median imports numpy.ma)

K_COVERAGE = 2.0
EDGE_BIAS_PX = 0.02          # residual per-edge bias of the sub-pixel detector (calibrated)
CURVATURE_FACTOR = 1.0       # multiplier of S^2 / (2 R) (calibrated)
TEXTURE_FACTOR = 0.5         # per-edge shift per px of excess fit rms (calibrated)
SECTORS_HOLE = 16
SECTOR_LEN_PX = 12.0         # length sector of a line, in px along it
FALLBACK_BLUR_PX = 1.2       # lens blur assumed when the edge profile cannot be read
DERIVATIVE_VAR_PX2 = 1.0 / 3.0  # the central difference averages a profile over +-1 px (variance 1/3)
MAX_ASSUMED_SHARE = 0.5      # a budget more than half (in variance) made of assumed terms is doubtful
WALL_WEIGHT = 0.5            # share of a merged wall strip's width that the rim moves (the wall's grey level)
WALL_PROFILE_REL = 0.3       # uncertainty of the wall-pull correction from the rim's profiles, share of it

# Terms whose size the capture shows ("capture"), the fit gives ("fit"), a calibrated model states
# ("model"), or nothing in the capture supports ("assumed": e.g. a blur that the profile could not give).
_BASIS = ("fit", "capture", "model", "assumed")


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = img.shape
    x = np.clip(x, 0, w - 1.000001)
    y = np.clip(y, 0, h - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    if img.flags.c_contiguous:  # the four neighbours by flat index (the same values; a (row, col) gather costs more)
        f, i = img.ravel(), y0 * w + x0
        a, b, c, d = f.take(i), f.take(i + 1), f.take(i + w), f.take(i + w + 1)
    else:
        a, b, c, d = img[y0, x0], img[y0, x0 + 1], img[y0 + 1, x0], img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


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
    f = image  # (sampled in its own dtype: _bilinear's float64 weights promote exactly; no whole-image copy)
    uv, nm, g = uv_px[idx], normal[idx], magnitude[idx]
    ts = np.arange(reach_px - 1.0, reach_px + 1.01, 0.5)
    # every offset on both sides in one sampling (the same values, point by point, as one call per
    # offset): rows 0..k-1 the brighter side, k..2k-1 the darker one
    tt = np.r_[ts, -ts][:, None]
    v = _bilinear(f, (uv[:, 0] + tt * nm[:, 0]).ravel(), (uv[:, 1] + tt * nm[:, 1]).ravel()).reshape(len(tt), -1)
    hi, lo = median_rows(v[: len(ts)]), median_rows(v[len(ts):])
    h = hi - lo
    ok = (h > 0) & (g > 0)
    if ok.sum() < 12:
        return None
    # The detector's derivative is a central difference (Sobel / 8): on a step blurred by S its peak is
    # h erf(1 / (S sqrt 2)) / 2 (-> h / (sqrt(2 pi) S) for a wide blur).
    r = median(g[ok] / h[ok])
    if not 0 < 2 * r < 1:
        return None
    S = 1.0 / NormalDist().inv_cdf(0.5 + float(r))  # 1 / (sqrt 2 erfinv(2 r)), without SciPy's import
    return float(max(S, smoothing_px)) if np.isfinite(S) else None


def _nanmax(*v) -> float:
    """``np.nanmax`` of a few numbers (its value; NaN when all are NaN), without an array."""
    ok = [float(x) for x in v if x == x]
    return max(ok) if ok else float("nan")


def _sector_sigma(values: np.ndarray, sectors: np.ndarray, n_sec: int, *, min_per_sector: int = 3) -> tuple[float, int]:
    """Standard error of the mean of ``values`` from their per-sector means: std(means) / sqrt(K)."""
    # per-sector sums and counts in one pass each (a mask per sector costs ~3 array operations per sector)
    values = np.asarray(values, float)
    sectors = np.asarray(sectors, np.intp)
    cnt = np.bincount(sectors, minlength=n_sec)[:n_sec]
    ok = cnt >= min_per_sector
    means = np.bincount(sectors, weights=values, minlength=n_sec)[:n_sec][ok] / cnt[ok]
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


def wall_pull_px(center_ab, radius_mm: float, mm_per_px: float, blur_px: float, foot_ab, height_mm: float,
                 thickness_mm: float | None) -> tuple[float, float]:
    """(diameter, centre) pull in px of a through-hole's wall strip merging with the rim (module doc)."""
    th = np.linspace(0.0, 2 * np.pi, 180, endpoint=False)
    u = np.c_[np.cos(th), np.sin(th)]
    lever = radius_mm + u @ (np.asarray(center_ab, float) - np.asarray(foot_ab, float))
    Ts = np.geomspace(0.3, 10.0, 40) if thickness_mm is None else np.array([float(thickness_mm)])
    best = (0.0, 0.0)
    for T in Ts:
        g = np.maximum(T / (height_mm + T) * lever / mm_per_px, 0.0)
        pull = WALL_WEIGHT * g * np.exp(-g * g / (2 * blur_px * blur_px))
        d, c = 2 * float(pull.mean()), 2 * float(np.hypot(*(pull @ u)) / len(th))
        if d > best[0]:
            best = (d, c)
    return best


def wall_from_blur(image, edges, ab_mm, fit, foot_ab, height_mm: float, mm_per_px: float,
                   smoothing_px: float) -> dict | None:
    """The merged wall strip read from the rim's edge profile: the blur on the far side of the rim (away
    from the camera's foot, where the wall shows) against the near side (where the top rim hides it).

    Two steps ``g`` apart, the far one carrying ``WALL_WEIGHT`` of the contrast, blur like one of variance
    ``S^2 + W (1 - W) g^2``: ``g_far`` from the two blurs, then the thickness whose strip is that wide there.
    Returns ``{"blur_far_px", "blur_near_px", "strip_far_px", "thickness_mm"}`` or None (the hole lies
    under the camera, or too few points on either side)."""
    c = np.asarray(fit.center, float)
    away = c - np.asarray(foot_ab, float)
    d = float(np.hypot(*away))
    if d < 1.2 * fit.radius:
        return None
    rel = ab_mm - c
    cosang = (rel @ away) / np.maximum(np.sqrt(rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1]) * d, 1e-12)
    far, near = cosang > 0.7, cosang < -0.7
    if far.sum() < 12 or near.sum() < 12:
        return None
    sf = edge_blur_px(image, edges.uv_px[far], edges.normal[far], edges.magnitude[far], smoothing_px)
    sn = edge_blur_px(image, edges.uv_px[near], edges.normal[near], edges.magnitude[near], smoothing_px)
    if sf is None or sn is None:
        return None
    g = float(np.sqrt(max(sf * sf - sn * sn, 0.0) / (WALL_WEIGHT * (1 - WALL_WEIGHT))))
    lever = fit.radius + d * float(np.mean(cosang[far]))  # R + (c - F) . u over the far points
    s_ = min(g * mm_per_px / max(lever, 1e-9), 0.5)
    return {"blur_far_px": sf, "blur_near_px": sn, "strip_far_px": g, "thickness_mm": float(s_ * height_mm / (1 - s_))}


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


CALIBRATION_UNKNOWN = "calibration uncertainty unknown (the calibration file states no rms_px / pose_std)"


def _calibration_px(camera) -> float | None:
    v = getattr(camera, "lens_residual_px", None)
    return float(v) if v is not None and np.isfinite(v) else None


def pose_scale_rel(camera, point_mm: np.ndarray, plane_normal: np.ndarray, direction=None) -> float | None:
    """Relative error (1 sigma) of a length in the top plane at ``point_mm`` (cloud frame) from the pose
    covariance of ``camera`` (``pose_cov``: ``X_cam' = X_cam + w x X_cam + d``), or None.

    The ray through ``X`` (camera frame) meets the perturbed plane at ``s X``, ``s - 1 = (n . d - w . (n x X))
    / (n . X)`` to first order; a length along ``e`` (in the plane) changes by ``(s - 1) + (grad s . e)
    (X . e)`` with ``grad s . e = -w . (n x e) / (n . X)``. ``direction`` (cloud frame) gives ``e``; None:
    the mean over all directions (a circle's diameter): ``-1.5 w . (n x X) / (n . X)`` for the rotation."""
    cov = getattr(camera, "pose_cov", None)
    if cov is None:
        return None
    X = camera.to_camera(np.asarray(point_mm, float).reshape(1, 3))[0]
    n = camera.R @ np.asarray(plane_normal, float)
    nx = float(n @ X)
    if abs(nx) < 1e-9:
        return None
    if direction is None:
        g_w = -1.5 * np.cross(n, X)
    else:
        e = camera.R @ np.asarray(direction, float)
        e = e - (e @ n) * n
        e /= max(np.linalg.norm(e), 1e-12)
        g_w = -np.cross(n, X) - np.cross(n, e) * float(X @ e)
    g = np.r_[g_w, n] / nx
    return float(np.sqrt(max(g @ np.asarray(cov, float) @ g, 0.0)))


def _calibration_status(calibration_px, calibration_rel) -> str:
    if calibration_px is None and calibration_rel is None:
        return CALIBRATION_UNKNOWN
    parts = [f"lens model residual {calibration_px:.3f} px" if calibration_px is not None else
             "lens model residual unknown (no rms_px)",
             f"pose: scale {1e6 * calibration_rel:.1f} ppm" if calibration_rel is not None else
             "pose uncertainty unknown (no pose_std)"]
    return "included: " + ", ".join(parts)


def _plane_rel(plane: dict | None, camera_height_mm: float | None) -> float:
    """Relative scale error of lengths in the top plane: the plane height's standard error / height."""
    if not plane or not camera_height_mm:
        return 0.0
    rms, n = float(plane.get("rms_mm", 0.0) or 0.0), max(int(plane.get("n_cells", 1) or 1), 1)
    return float(rms / np.sqrt(n) / camera_height_mm)


def hole_budget(image, fit, edges, mm_per_px: float, competing: list, *, smoothing_px: float,
                ab_mm: np.ndarray, plane: dict | None = None, camera_height_mm: float | None = None,
                calibration_px: float | None = None, calibration_rel: float | None = None,
                expected_noise_px: float | None = None, wall: dict | None = None) -> dict:
    """Uncertainty budgets of a hole's diameter and centre.

    ``wall``: ``{"foot_ab", "thickness_mm" (None: unknown), "thickness_source"}`` for the wall term.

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
    res = np.sqrt(rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1]) - fit.radius  # (np.hypot within 1 ulp, 5-8x faster)
    sec = (np.floor((np.arctan2(rel[:, 1], rel[:, 0]) + np.pi) / (2 * np.pi) * SECTORS_HOLE).astype(int)
           % SECTORS_HOLE)
    s_sec, _ = _sector_sigma(res, sec, SECTORS_HOLE)
    s_r = _nanmax(fit.sigma_radius, s_sec)
    s_c = _nanmax(fit.sigma_center, np.sqrt(2) * s_sec)
    R_px = fit.radius / mm_per_px
    curv = CURVATURE_FACTOR * S * S / (2 * R_px) * mm_per_px
    # the diameter's curvature bias, corrected when the profile gives the blur
    corr_d = (S * S + DERIVATIVE_VAR_PX2) / R_px * mm_per_px if src == "edge profile" else 0.0
    comp = _competing_px(competing, S) * mm_per_px
    cal = (calibration_px or 0.0) * mm_per_px
    p_rel = _plane_rel(plane, camera_height_mm)
    blur_basis = "capture" if src == "edge profile" else "assumed"
    tex = _texture_px(fit.rms / mm_per_px, expected_noise_px) * mm_per_px
    known = calibration_px is not None or calibration_rel is not None
    w_d = w_c = w_left = 0.0  # w_left: the model's diameter pull over the wall's sectors not corrected
    wall_basis, wall_info = blur_basis, None
    prof = (wall or {}).get("profile")
    if prof is not None and camera_height_mm and wall is not None:
        # The pull was measured from the rim's profiles and corrected: the correction's uncertainty, and
        # the model's pull over the share of the wall's sectors left uncorrected.
        wall_info = {"thickness_mm": prof["thickness_mm"], "thickness_source": prof["thickness_source"],
                     "profile_correction": True}
        m_d, m_c = (v * mm_per_px for v in wall_pull_px(fit.center, fit.radius, mm_per_px, S, wall["foot_ab"],
                                                         camera_height_mm, prof["thickness_mm"]))
        left = prof["sectors_uncorrected"] / max(prof["sectors_wall"], 1)
        w_left = left * m_d
        w_d = float(np.hypot(WALL_PROFILE_REL * prof["correction_diameter_mm"], w_left))
        w_c = float(np.hypot(WALL_PROFILE_REL * prof["correction_center_mm"], left * m_c))
    elif wall is not None and camera_height_mm:
        T = wall.get("thickness_mm")
        wall_info = {"thickness_mm": T, "thickness_source": wall.get("thickness_source")}
        if T is None:
            seen = wall_from_blur(image, edges, ab_mm, fit, wall["foot_ab"], camera_height_mm, mm_per_px,
                                  smoothing_px)
            if seen is not None:
                T, wall_info = seen["thickness_mm"], {**seen, "thickness_source": "blur on the rim's far side"}
            else:
                wall_basis = "assumed"
                wall_info["thickness_source"] = "unknown: the largest pull over 0.3 - 10 mm"
        w_d, w_c = (v * mm_per_px for v in wall_pull_px(fit.center, fit.radius, mm_per_px, S, wall["foot_ab"],
                                                         camera_height_mm, T))
        w_left = w_d
    basis = {"statistical": "fit", "texture": "fit", "edge_location": "model", "curvature": blur_basis,
             "competing_edge": blur_basis, "wall": wall_basis, "plane": "fit",
             "calibration": "capture" if known else "model"}
    d_terms = {"statistical": 2 * s_r, "texture": 2 * tex, "edge_location": 2 * EDGE_BIAS_PX * mm_per_px,
               "curvature": 2 * curv, "competing_edge": 2 * comp, "wall": w_d, "plane": 2 * fit.radius * p_rel,
               "calibration": float(np.hypot(2 * cal, 2 * fit.radius * (calibration_rel or 0.0)))}
    c_terms = {"statistical": s_c, "competing_edge": comp, "wall": w_c, "calibration": cal}
    return {"diameter": _combine(d_terms, basis), "center": _combine(c_terms, basis), "blur_px": S,
            "blur_source": src, "mm_per_px": float(mm_per_px), "calibration_rel": calibration_rel or 0.0, "wall": wall_info,
            "curvature_correction_mm": float(corr_d), "_wall_uncorrected_mm": float(w_left),
            "calibration": _calibration_status(calibration_px, calibration_rel)}


def line_budget(image, fit, edges, mm_per_px: float, competing: list, *, smoothing_px: float, ab_mm: np.ndarray,
                plane: dict | None = None, camera_height_mm: float | None = None,
                calibration_px: float | None = None, calibration_rel: float | None = None,
                expected_noise_px: float | None = None, predicted_strip: dict | None = None) -> dict:
    """Uncertainty budgets of a boundary line: ``offset`` (mm, along its normal) and ``angle`` (rad).
    ``predicted_strip``: where the top edge was placed with a predicted side-face strip width (one strip
    inside the face's far edge, or the two-step profile of a narrow strip), ``{"u_mm", "basis"}`` of that
    placement (from the plate thickness's)."""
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
    known = calibration_px is not None or calibration_rel is not None
    basis = {"statistical": "fit", "texture": "fit", "edge_location": "model", "competing_edge": blur_basis,
             "plane": "fit", "calibration": "capture" if known else "model"}
    o_terms = {"statistical": s_off, "texture": tex, "edge_location": EDGE_BIAS_PX * mm_per_px,
               "competing_edge": comp, "calibration": cal}
    if predicted_strip is not None:
        o_terms["strip_prediction"], basis["strip_prediction"] = float(predicted_strip["u_mm"]), predicted_strip["basis"]
    return {"offset": _combine(o_terms, basis), "u_angle_rad": s_ang, "blur_px": S, "blur_source": src,
            "mm_per_px": float(mm_per_px), "plane_rel": _plane_rel(plane, camera_height_mm),
            "calibration_rel": calibration_rel or 0.0, "calibration": _calibration_status(calibration_px, calibration_rel)}


def refined_budget(budget_fn, image, cam, frame, ref, smoothing_px: float, plane: dict | None,
                   thickness_mm: float | None = None) -> dict:
    """``budget_fn`` (:func:`hole_budget` or :func:`line_budget`) of a refined feature (RefinedHole or
    RefinedLine): its inlier edges back-projected onto the top plane, the camera's height above it; for a
    hole, its wall's strip from the plate thickness (``thickness_mm``, else its own wall rim's)."""
    ab = getattr(ref, "edges_ab_mm", None)  # (a hole keeps its edges' plane coordinates: no second back-projection)
    if ab is None:
        ab = frame.to_2d(cam.intersect_plane(ref.edges.uv_px, frame.plane))
    height = float(abs(np.asarray(cam.center_mm, float) @ frame.plane.normal - frame.plane.d_mm))
    is_hole = hasattr(ref.fit, "center")
    at = frame.to_3d(ref.fit.center if is_hole else ref.fit.point)[0]
    # a hole: its diameter (every direction); a line: the CD's direction, the line's normal in the plane
    along = None if is_hole else frame.direction_to_3d(np.array([[-ref.fit.direction[1], ref.fit.direction[0]]]))[0]
    extra = {}
    if is_hole:
        rim = ref.stats.get("wall_rim")
        T, src = ((thickness_mm, "plate thickness (table plane in the cloud)") if thickness_mm is not None else
                  (rim["thickness_mm"], "the wall's far rim in the image") if rim else (None, None))
        extra["wall"] = {"foot_ab": frame.to_2d(np.asarray(cam.center_mm, float)[None])[0], "thickness_mm": T,
                         "thickness_source": src, "profile": ref.stats.get("wall_profile")}
    elif ref.choice.get("top_edge_predicted") or ref.choice.get("narrow_strip_profile"):
        extra["predicted_strip"] = ref.choice.get("top_edge_predicted") or ref.choice["narrow_strip_profile"]
    competing = ref.choice["competing_edges"]
    if not is_hole and ref.choice.get("narrow_strip_profile"):
        # the two-step profile models the face's far edge (its pull is what it removes): not a competitor
        competing = [c for c in competing if c.get("role") != "far edge of the side face"]
    return budget_fn(image, ref.fit, ref.edges, ref.mm_per_px, competing, smoothing_px=smoothing_px,
                     ab_mm=ab, plane=plane, camera_height_mm=height, calibration_px=_calibration_px(cam),
                     calibration_rel=pose_scale_rel(cam, at, frame.plane.normal, along),
                     expected_noise_px=ref.stats["expected_edge_noise_px"], **extra)


def cd_budget(hole: dict, line: dict, distance_mm: float, along_mm: float) -> dict:
    """Budget of a hole-centre-to-line distance: the centre's and the line offset's terms (independent
    features, added in quadrature per term), the angle's lever arm and the plane's scale."""
    hc, lo = hole["center"], line["offset"]
    terms = {}
    for k in dict.fromkeys([*hc["terms_mm"], *lo["terms_mm"]]):  # ordered: the same JSON in every run
        terms[k] = float(np.hypot(hc["terms_mm"].get(k, 0.0), lo["terms_mm"].get(k, 0.0)))
    terms["angle_lever"] = float(abs(along_mm) * line["u_angle_rad"]) if np.isfinite(line["u_angle_rad"]) else 0.0
    terms["plane"] = float(abs(distance_mm) * line.get("plane_rel", 0.0))
    # the pose's scale error is common to the hole and the line: it scales the CD as a whole (the larger of
    # the line's, along its normal at its centroid, and the hole's, the mean over directions at its centre)
    rel = max(hole.get("calibration_rel", 0.0), line.get("calibration_rel", 0.0))
    terms["calibration"] = float(np.hypot(terms.get("calibration", 0.0), abs(distance_mm) * rel))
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
        why = ("the plate thickness is unknown (no table in the cloud, no far rim of the wall in the image): "
               "the hole's wall may blur into its rim" if names == ["wall"] else
               "the top edge is placed with a predicted side-face strip width, from a plate thickness read from "
               "the holes' wall rims (+-10 %)" if names == ["strip_prediction"] else
               "the edge profile gives no blur")
        return [f"the {what}'s uncertainty is dominated by assumed terms ({', '.join(names)}: "
                f"{100 * budget['assumed_share']:.0f} % of the variance; {why})"]
    return []
