"""Camera + projector of a fringe-projection head (``fusedge calibrate fringe``), the projector as an
inverse camera.

Captures: a flat checkerboard at >= 3 poses, not all parallel; at each pose one image of the board
lit by the projector's white (the camera's view of the corners) and the phase-shift sequences of both
projector axes (the projector's view: the absolute phase at a camera pixel is the projector pixel
that lit it), optionally a grey ramp (uniform projector levels 0..1).

1. Camera corners: :func:`fusedge.calibrate.boards.detect_board` on the white image.
2. Projector gamma (the projector emits ``v ** gamma`` for a pattern value ``v``): with a ramp, from
   its frames; otherwise from the fringe frames themselves.  Every selected camera pixel sees
   ``I = a + b v ** gamma`` with its own ``a`` (ambient) and ``b`` (albedo x incidence) and ``v``
   known from the decoded projector coordinates; ``a, b`` are solved in closed form per pixel and
   gamma is the one value that minimises the total residual (:func:`estimate_gamma`).  Only the
   periods coarser than the finest one are used: the camera's blur does not bend their profile.
3. Projector corners: both axes decoded with :func:`fusedge.reconstruct.fringe.pipeline.decode_fringes`
   (gamma compensated), and at each camera corner the projector coordinates from a weighted
   quadratic fit of the decoded maps over a window of one square centred on the corner (weights:
   the fringe modulation squared, the inverse phase variance).  A checkerboard is point-symmetric
   about its corners, so the phase bias that the blur of the dark/light squares causes cancels at
   the centre of the fit (:func:`projector_corners`).
4. ``cv2.calibrateCamera`` for each (through :func:`fusedge.calibrate.camera.calibrate_camera` with
   its checks), then ``cv2.stereoCalibrate`` refines both with the pose ``X_proj = R X_cam + t``
   jointly; the standard deviations of the pose and the focal lengths come from a bootstrap over
   the views.
5. Self-checks: every corner triangulated as ``reconstruct fringe`` does (camera ray and the
   projector's surface of constant coded coordinate) and the distances between the corners of each
   view compared with the board's; refused when a view's fringes do not belong to its board image
   (its projector rms far above the others'), when the triangulation angle is below 3 degrees, or
   when gamma is implausible.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusedge.calibrate.boards import BoardCorners
from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.geometry.camera import Camera

GAMMA_RANGE = (0.3, 5.0)


def estimate_gamma(intensity: np.ndarray, value: np.ndarray) -> dict:
    """Projector gamma from samples ``I_ij = a_i + b_i v_ij ** gamma``.

    Parameters
    ----------
    intensity, value : ndarray (n_pixels, n_samples)
        Camera grey levels and the pattern values ``v`` in [0, 1] that lit them.

    Returns
    -------
    dict
        ``gamma``, ``std`` (from the curvature of the residual, pixels' ``a, b`` profiled out),
        ``rms_gl`` (residual rms), ``n_pixels``.
    """
    from scipy.optimize import minimize_scalar

    I = np.asarray(intensity, np.float64)
    v = np.clip(np.asarray(value, np.float64), 0.0, 1.0)
    if I.shape != v.shape or I.ndim != 2 or I.shape[1] < 3 or I.shape[0] < 10:
        raise EstimationError(f"gamma needs >= 10 pixels with >= 3 samples each, got {I.shape}")
    logv = np.log(np.maximum(v, 1e-12))

    def sse(g):
        x = np.where(v > 0, np.exp(g * logv), 0.0)
        xm, im = x.mean(1, keepdims=True), I.mean(1, keepdims=True)
        xc, ic = x - xm, I - im
        b = (xc * ic).sum(1) / np.maximum((xc * xc).sum(1), 1e-12)
        r = ic - b[:, None] * xc
        return float((r * r).sum())

    sol = minimize_scalar(sse, bounds=GAMMA_RANGE, method="bounded", options={"xatol": 1e-5})
    g = float(sol.x)
    n, m = I.shape
    dof = max(1, n * m - 2 * n - 1)
    s0 = sse(g)
    h = 1e-3
    curv = (sse(g + h) - 2 * s0 + sse(g - h)) / h ** 2
    sigma2 = s0 / dof
    std = float(np.sqrt(2 * sigma2 / curv)) if curv > 0 else float("inf")
    return {"gamma": g, "std": std, "rms_gl": float(np.sqrt(sigma2)), "n_pixels": int(n)}


def pattern_values(coordinate_px: np.ndarray, period_px: float, shift_index: int, steps: int) -> np.ndarray:
    """Pattern value ``v = (1 + cos(2 pi u / p - 2 pi k / N)) / 2`` at projector coordinate ``u``."""
    return 0.5 * (1.0 + np.cos(2 * np.pi * np.asarray(coordinate_px, np.float64) / period_px
                               - 2 * np.pi * shift_index / steps))


def projector_corners(coord_x: np.ndarray, coord_y: np.ndarray, mod_x: np.ndarray, mod_y: np.ndarray,
                      uv_px: np.ndarray, half_window_px: float, *, min_valid: float = 0.45) -> tuple[np.ndarray, np.ndarray]:
    """Projector pixel of each camera corner from the decoded coordinate maps.

    Parameters
    ----------
    coord_x, coord_y : ndarray (H, W)
        Absolute projector column and row at each camera pixel (NaN where not decoded).
    mod_x, mod_y : ndarray (H, W)
        Fringe modulation of each axis' finest period (weights ``B ** 2``).
    uv_px : ndarray (N, 2)
        Camera corners (x, y) px.
    half_window_px : float
        Half side of the square window of the fit (about half a board square).
    min_valid : float
        Fraction of the window's pixels that must be decoded in both axes.

    Returns
    -------
    (ndarray (N, 2), ndarray (N,) bool)
        Projector (u, v) px of each corner (NaN where not enough of its window is decoded) and the
        valid flags.
    """
    h, w = coord_x.shape
    r = max(2, int(np.floor(half_window_px)))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    out = np.full((len(uv_px), 2), np.nan)
    for i, (x, y) in enumerate(np.asarray(uv_px, float)):
        cx, cy = int(round(x)), int(round(y))
        if cx - r < 0 or cy - r < 0 or cx + r >= w or cy + r >= h:
            continue
        sl = (slice(cy - r, cy + r + 1), slice(cx - r, cx + r + 1))
        u, v = coord_x[sl], coord_y[sl]
        ok = np.isfinite(u) & np.isfinite(v)
        if ok.mean() < min_valid:
            continue
        px, py = (cx + dx - x)[ok], (cy + dy - y)[ok]
        A = np.column_stack([np.ones(px.size), px, py, px * px, px * py, py * py])
        for k, (c, m) in enumerate(((u, mod_x), (v, mod_y))):
            wgt = np.asarray(m[sl], np.float64)[ok]
            sw = wgt  # sqrt of the weight B^2
            coef, *_ = np.linalg.lstsq(A * sw[:, None], np.asarray(c, np.float64)[ok] * sw, rcond=None)
            out[i, k] = coef[0]
    valid = np.all(np.isfinite(out), axis=1)
    return out, valid


@dataclass(frozen=True)
class FringeView:
    """One board pose: camera corners and the projector pixels of the same corners."""

    name: str
    camera: BoardCorners
    projector_uv_px: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class FringeCalibrationResult:
    """Result of :func:`calibrate_fringe`.

    camera, projector : Camera (the projector's R, t: ``X_proj = R X_cam + t``, its image_size the resolution)
    rms_px : stereo reprojection rms over both devices; per_view : list of dicts; std : bootstrap std
    corner_distance_um : rms and max error of the triangulated corners' distances against the board's
    triangulation_deg : angle between the camera's and the projector's axes
    """

    camera: Camera
    projector: Camera
    rms_px: float
    per_view: list
    std: dict
    corner_distance_um: dict
    triangulation_deg: float
    warnings: list = field(default_factory=list)


def _stereo(obj, img_c, img_p, cam, proj, flags):
    import cv2

    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
    rms, Kc, dc, Kp, dp, R, T, *_rest = cv2.stereoCalibrateExtended(
        obj, img_c, img_p, cam.K.copy(), cam.dist.copy(), proj.K.copy(), proj.dist.copy(), cam.image_size,
        np.eye(3), np.zeros((3, 1)), flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS, criteria=crit)
    per_view = np.asarray(_rest[-1]).reshape(-1, 2)
    return float(rms), Kc, dc.ravel()[:5], Kp, dp.ravel()[:5], R, T.ravel(), per_view


def _pose_params(R, t):
    import cv2

    return np.r_[np.degrees(cv2.Rodrigues(R)[0].ravel()), t]


def corner_distance_errors(views: list[FringeView], camera: Camera, projector: Camera, axis: str) -> list[np.ndarray]:
    """Per view: errors (mm) of the distances from every corner to every other corner, the corners
    triangulated as ``reconstruct fringe`` does (camera ray and the projector coordinate along
    ``axis``), against the board's own distances."""
    from fusedge.reconstruct.fringe.triangulation import triangulate

    out = []
    k = 0 if axis == "x" else 1
    for v in views:
        m = v.valid
        X = triangulate(v.camera.uv_px[m], v.projector_uv_px[m, k], camera=camera, projector=projector, axis=axis)
        B = v.camera.board_mm[m]
        iu = np.triu_indices(len(X), 1)
        dX = np.linalg.norm(X[:, None] - X[None], axis=2)[iu]
        dB = np.linalg.norm(B[:, None] - B[None], axis=2)[iu]
        out.append(dX - dB)
    return out


def _blame_view(views, cam_boards, proj_boards, cam_cal, resolution, n_radial, tangential) -> None:
    """After the projector alone failed its checks: a view whose fringe frames belong to another pose
    still maps the board to the projector by a homography, so only the fixed camera-projector pose
    shows it.  Stereo-calibrate every leave-one-out subset (camera held at its calibration) and
    raise EstimationError naming the view without which the others fit (and which does not fit them)."""
    import cv2

    from fusedge.calibrate.camera import _model_flags

    n = len(views)
    if n < 4:
        return
    flags, *_ = _model_flags(n - 1, None, n_radial, tangential)
    obj = [b.board_mm.astype(np.float32) for b in cam_boards]
    ic = [b.uv_px.astype(np.float32).reshape(-1, 1, 2) for b in cam_boards]
    ip = [b.uv_px.astype(np.float32).reshape(-1, 1, 2) for b in proj_boards]
    cam = Camera.create(cam_cal.camera.K, cam_cal.camera.dist, image_size=cam_cal.camera.image_size)
    rms = []
    for i in range(n):
        keep = [j for j in range(n) if j != i]
        try:
            _, Kp, dp, _, _ = cv2.calibrateCamera([obj[j] for j in keep], [ip[j] for j in keep], resolution, None, None,
                                                  flags=flags)
            proj = Camera.create(Kp, dp.ravel()[:5], image_size=resolution)
            r, *_ = _stereo([obj[j] for j in keep], [ic[j] for j in keep], [ip[j] for j in keep], cam, proj,
                            flags | cv2.CALIB_FIX_INTRINSIC)
            rms.append(r)
        except cv2.error:
            rms.append(np.inf)
    rms = np.array(rms)
    best = int(np.argmin(rms))
    others = np.delete(rms, best)
    if np.isfinite(rms[best]) and rms[best] < 0.2 * np.median(others):
        raise EstimationError(f"{views[best].name}: without this view the others fit one camera-projector pair "
                              f"({rms[best]:.3f} px rms, {np.median(others):.2f} px with it): its fringe frames do "
                              f"not belong to its board image (or the board moved during the capture)")


def calibrate_fringe(views: list[FringeView], image_size, projector_resolution, *, axis: str = "x",
                     n_radial: int = 1, tangential: bool = False, n_bootstrap: int = 30, max_rms_px: float = 1.0,
                     seed: int = 0) -> FringeCalibrationResult:
    """Stereo calibration of the camera and the projector from the corners of every view.

    Raises
    ------
    InputError
        Fewer than 3 views.
    EstimationError
        A check failed (the message names the view where one is to blame).
    """
    import cv2

    from fusedge.calibrate.camera import _model_flags, calibrate_camera

    if len(views) < 3:
        raise InputError(f"{len(views)} view(s) given: the camera and the projector need >= 3 board poses")
    used = []
    for v in views:
        n_ok = int(v.valid.sum())
        if n_ok < max(6, 0.5 * len(v.valid)):
            raise NothingFoundError(f"{v.name}: only {n_ok} of {len(v.valid)} board corners carry decoded fringes "
                                    f"(the board must lie inside the projector's light, its fringes in focus)")
        used.append(v)
    cam_boards = [BoardCorners(v.camera.uv_px[v.valid], v.camera.board_mm[v.valid], v.camera.grid_shape,
                               view=v.name, noise_px=v.camera.noise_px) for v in used]
    proj_boards = [BoardCorners(v.projector_uv_px[v.valid], v.camera.board_mm[v.valid], v.camera.grid_shape,
                                view=v.name) for v in used]
    model = dict(n_radial=n_radial, tangential=tangential)
    cc = calibrate_camera(cam_boards, tuple(image_size), **model)
    try:
        pc = calibrate_camera(proj_boards, tuple(projector_resolution), max_rms_px=max(max_rms_px, 2.0), **model)
    except EstimationError as e:
        _blame_view(used, cam_boards, proj_boards, cc, tuple(projector_resolution), n_radial, tangential)
        raise EstimationError(f"projector: {e}") from None
    flags, *_ = _model_flags(len(used), None, n_radial, tangential)
    obj = [b.board_mm.astype(np.float32) for b in cam_boards]
    ic = [b.uv_px.astype(np.float32).reshape(-1, 1, 2) for b in cam_boards]
    ip = [b.uv_px.astype(np.float32).reshape(-1, 1, 2) for b in proj_boards]
    cam0 = Camera.create(cc.camera.K, cc.camera.dist, image_size=tuple(image_size))
    proj0 = Camera.create(pc.camera.K, pc.camera.dist, image_size=tuple(projector_resolution))
    try:
        rms, Kc, dc, Kp, dp, R, T, per_view = _stereo(obj, ic, ip, cam0, proj0, flags)
    except cv2.error as e:
        raise EstimationError(f"OpenCV's stereo calibration failed ({str(e).strip().splitlines()[-1]})") from None
    camera = Camera.create(Kc, dc, image_size=tuple(image_size))
    projector = Camera.create(Kp, dp, R, T, tuple(projector_resolution))
    base = float(np.linalg.norm(projector.center_mm))
    # angle between the optical axes
    ang = float(np.degrees(np.arccos(np.clip(R[2] @ np.array([0, 0, 1.0]), -1, 1))))
    warnings = [f"camera: {w}" for w in cc.warnings] + [f"projector: {w}" for w in pc.warnings
                                                         if "cover" not in w]
    med = np.median(per_view, axis=0)
    per = []
    for v, (ec, ep) in zip(used, per_view):
        per.append({"view": v.name, "corners": int(v.valid.sum()), "camera_rms_px": float(ec),
                    "projector_rms_px": float(ep)})
    worst = int(np.argmax(per_view[:, 1]))
    if per_view[worst, 1] > max(5 * med[1], 0.2) and len(used) >= 3:
        raise EstimationError(f"{used[worst].name}: projector reprojection rms {per_view[worst, 1]:.2f} px, "
                              f"{per_view[worst, 1] / max(med[1], 1e-9):.0f}x the median view's: its fringe frames do "
                              f"not belong to its board image (or the board moved during the capture)")
    if not np.isfinite(rms) or rms > max_rms_px:
        raise EstimationError(f"stereo reprojection rms {rms:.2f} px is above {max_rms_px:g} px (worst view: "
                              f"{used[worst].name}): the views do not fit one camera-projector pair")
    if ang < 3.0:
        raise EstimationError(f"the projector's axis is {ang:.1f} deg from the camera's: too little triangulation "
                              f"angle for depth (baseline {base:.1f} mm)")
    errs = corner_distance_errors(used, camera, projector, axis)
    for p, e in zip(per, errs):
        p["corner_distance_rms_um"] = float(1e3 * np.sqrt(np.mean(e ** 2)))
    allerr = np.concatenate(errs)
    cd = {"rms": float(1e3 * np.sqrt(np.mean(allerr ** 2))), "max": float(1e3 * np.abs(allerr).max()),
          "pairs": int(allerr.size)}
    # bootstrap over the views: std of the pose and of the focal lengths
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(int(n_bootstrap)):
        idx = rng.integers(0, len(used), len(used))
        if len(set(idx.tolist())) < 3:
            continue
        try:
            _, Kc_b, _, Kp_b, _, R_b, T_b, _ = _stereo([obj[i] for i in idx], [ic[i] for i in idx], [ip[i] for i in idx],
                                                       camera, Camera.create(Kp, dp, image_size=tuple(projector_resolution)),
                                                       flags)
        except cv2.error:
            continue
        samples.append(np.r_[_pose_params(R_b, T_b), Kc_b[0, 0], Kp_b[0, 0], np.linalg.norm(-R_b.T @ T_b)])
    keys = ("rx_deg", "ry_deg", "rz_deg", "tx_mm", "ty_mm", "tz_mm", "camera_f_px", "projector_f_px", "baseline_mm")
    if len(samples) >= 5:
        s = np.std(np.array(samples), axis=0, ddof=1)
        std = {k: float(x) for k, x in zip(keys, s)}
    else:
        std = {k: float("nan") for k in keys}
        warnings.append("too few views for a bootstrap of the uncertainty")
    std["n_bootstrap"] = len(samples)
    # The focal length's std: the larger of the bootstrap's and the camera-only calibration's (from its
    # Jacobian, cv2.calibrateCameraExtended). A bootstrap over ~10 views scatters and runs low (on
    # simulated heads the stereo focal errors reached 3.7 bootstrap sigma, but 1.2 of the camera-only
    # sigma): the depth scale is fixed by the board's perspective in the camera's corners, which the
    # projector's corners copy (they are read at the camera's corners), so the camera-only std bounds it.
    std["camera_f_px_bootstrap"] = std["camera_f_px"]
    std["camera_f_px_camera_only"] = float(max(cc.std_fx_px, cc.std_fy_px))
    std["camera_f_px"] = float(np.nanmax([std["camera_f_px_bootstrap"], std["camera_f_px_camera_only"]]))
    # the focal length sets the scale of depth: Z moves by Z std(f) / f (lengths and heights by std(f) / f)
    z_board = float(np.median(cc.board_distance_mm))
    std["depth_at_working_distance_um"] = float(1e3 * z_board * std["camera_f_px"] / camera.K[0, 0])
    std["working_distance_mm"] = z_board
    return FringeCalibrationResult(camera=camera, projector=projector, rms_px=rms, per_view=per, std=std,
                                   corner_distance_um=cd, triangulation_deg=ang, warnings=warnings)
