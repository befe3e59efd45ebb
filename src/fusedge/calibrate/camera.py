"""Camera intrinsics from views of a calibration board (``fusedge calibrate camera``), checked.

The intrinsics come from ``cv2.calibrateCameraExtended`` (Zhang's method, Levenberg-Marquardt),
which also gives the standard deviations of every intrinsic from the covariance of the fit and
the reprojection rms of every view.  The calibration then checks itself and refuses
(:class:`~fusedge.errors.EstimationError`, exit 3) or warns:

* refused: rms above ``max_rms_px``; a focal length whose reported std is above 1 % (the views do
  not determine it: all boards parallel, or a single untilted view); fx / fy beyond 5 %; a
  distortion that moves an image corner by more than 25 % of its radius or folds back inside the
  image; a principal point outside the image;
* warned: rms above 3x the corner noise measured on the grids themselves (the model does not fit:
  a cropped image, a bent board, a distortion model too small); a view whose rms is 3x the
  median; corners covering less than half of the image (the distortion is extrapolated); fewer
  views than the distortion model needs (>= 3 for a free principal point, >= 6 for k1, k2, p1, p2).

Circle grids: a circle's image is an ellipse whose centroid is not the image of the circle's
centre (perspective).  With the board's ``diameter_mm`` known the bias is corrected: each circle's
projected outline is computed with the current estimate, its area centroid compared with the
projected centre, the observations shifted by the difference and the camera re-estimated (two
rounds); the largest correction is reported.  Without ``diameter_mm`` it is only reported as not
corrected.

From a single view only the focal length (and the pose) is determinable: the principal point is
then fixed at the image centre, the pixels square, and the distortion limited to k1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusedge.calibrate.boards import Board, BoardCorners, detect_board, find_board_corners  # noqa: F401
from fusedge.errors import EstimationError, InputError
from fusedge.geometry.camera import Camera

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class CameraCalibration:
    """Result of :func:`calibrate_camera`.

    Attributes
    ----------
    camera : Camera
        Intrinsics + distortion, with the extrinsics of the first view's board
        (X_cam = R X_board + t, mm).
    rms_px : float
        RMS reprojection error over all features.
    per_view_rms_px : ndarray (n_views,)
    std : dict
        Standard deviation of each intrinsic (``fx, fy, cx, cy`` px, ``k1 .. k3``), 0 where fixed.
    std_fx_px, std_fy_px : float
    noise_px : float
        Feature noise measured on the grids (median over the views).
    coverage : float
        Fraction of the cells of an 8 x 8 grid over the image that hold a feature.
    n_corners : list of int
    board_distance_mm : list of float
        Distance from the camera centre to the board origin in each view.
    board_poses : list of (rvec (3,), tvec (3,))
        Board pose per view (X_cam = R(rvec) X_board + tvec).
    flags : list of str
    warnings : list of str
    ellipse_bias_px : float or None
        Circle grids: largest ellipse-centre correction applied (NaN: not corrected).
    views : list of str
    """

    camera: Camera
    rms_px: float
    per_view_rms_px: np.ndarray
    std: dict
    std_fx_px: float
    std_fy_px: float
    noise_px: float
    coverage: float
    n_corners: list
    board_distance_mm: list
    board_poses: list
    flags: list
    warnings: list = field(default_factory=list)
    ellipse_bias_px: float | None = None
    views: list = field(default_factory=list)


def coverage_fraction(uv_list, image_size, cells: int = 8) -> tuple[float, np.ndarray]:
    """Fraction of a ``cells x cells`` grid over the image holding a feature, and the (cells, cells)
    count map."""
    w, h = image_size
    counts = np.zeros((cells, cells), int)
    for uv in uv_list:
        i = np.clip((uv[:, 1] + 0.5) / h * cells, 0, cells - 1).astype(int)
        j = np.clip((uv[:, 0] + 0.5) / w * cells, 0, cells - 1).astype(int)
        np.add.at(counts, (i, j), 1)
    return float((counts > 0).mean()), counts


def _model_flags(n_views, fix_principal_point, n_radial, tangential):
    import cv2

    if fix_principal_point is None:
        fix_principal_point = n_views < 3
    if n_radial is None:
        n_radial = 1 if n_views < 3 else 2
    if tangential is None:
        tangential = n_views >= 3
    flags, names = 0, []
    if fix_principal_point:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
        names += ["FIX_PRINCIPAL_POINT", "FIX_ASPECT_RATIO"]
    if not tangential:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
        names.append("ZERO_TANGENT_DIST")
    for k, f in ((1, cv2.CALIB_FIX_K1), (2, cv2.CALIB_FIX_K2), (3, cv2.CALIB_FIX_K3)):
        if n_radial < k:
            flags |= f
            names.append(f"FIX_K{k}")
    return flags, names, fix_principal_point, n_radial, tangential


def _run_opencv(obj, img, size, K0, flags):
    import cv2

    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    return cv2.calibrateCameraExtended(obj, img, size, K0.copy(), np.zeros(5), flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS,
                                       criteria=crit)


def _ellipse_bias(cam: Camera, rvec, tvec, centres_mm, radius_mm, n=96) -> np.ndarray:
    """(N, 2) area centroid of each projected circle outline minus the projected centre, px."""
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, float))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1) * radius_mm
    pts = (centres_mm[:, None, :] + ring[None]).reshape(-1, 3)
    view = Camera.create(cam.K, cam.dist, R, np.asarray(tvec, float).ravel())
    poly = view.project(pts).reshape(len(centres_mm), n, 2)
    x, y = poly[..., 0], poly[..., 1]
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cr = x * y1 - x1 * y
    area = 0.5 * cr.sum(1)
    cx = ((x + x1) * cr).sum(1) / (6 * area)
    cy = ((y + y1) * cr).sum(1) / (6 * area)
    return np.stack([cx, cy], 1) - view.project(centres_mm)


def calibrate_camera(boards: list[BoardCorners], image_size: tuple[int, int], *,
                     fix_principal_point: bool | None = None, n_radial: int | None = None,
                     tangential: bool | None = None, board: Board | None = None,
                     max_rms_px: float = 2.0) -> CameraCalibration:
    """Intrinsic calibration from the features of one or more views of a planar board, checked.

    Parameters
    ----------
    boards : list of BoardCorners
    image_size : (W, H)
    fix_principal_point, n_radial, tangential : optional
        Model choices; defaults depend on the number of views (one or two: principal point fixed
        at the centre, square pixels, k1 only, no tangential; three or more: everything free with
        k1, k2, p1, p2).
    board : Board, optional
        The board (circle grids: enables the ellipse-centre correction).
    max_rms_px : float
        Refuse above this reprojection rms.

    Raises
    ------
    InputError
        No views, or a view with fewer than 6 features.
    EstimationError
        The calibration failed one of its checks (the message says which and why).
    """
    import cv2

    if not boards:
        raise InputError("no calibration views given")
    n = len(boards)
    for b in boards:
        if len(b.uv_px) < 6:
            raise InputError(f"only {len(b.uv_px)} board features found (need >= 6)", b.view or None)
    flags, names, fix_pp, n_radial, tangential = _model_flags(n, fix_principal_point, n_radial, tangential)
    w, h = int(image_size[0]), int(image_size[1])
    # Initial guess: a 50 deg field of view, principal point at the centre, unless the homographies say better.
    f0 = 0.5 * w / np.tan(np.radians(25.0))
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1.0]])
    # Planes fix the focal length with a known principal point (Zhang's constraints per view): the
    # start value (a long lens seen from a 50 deg guess ends in a false minimum)
    fs = [f for f in (_focal_from_homography(b, K0) for b in boards) if f is not None]
    if fs:
        K0[0, 0] = K0[1, 1] = float(np.median(fs))
    obj = [b.board_mm.astype(np.float32) for b in boards]
    img = [b.uv_px.astype(np.float64) for b in boards]
    circles = board is not None and board.kind == "circles"
    rounds = 3 if circles and board.diameter_mm else 1
    bias_max = None
    warnings: list[str] = []
    for rnd in range(rounds):
        try:
            rms, K, dist, rvecs, tvecs, std_in, _, per_view = _run_opencv(
                obj, [u.astype(np.float32).reshape(-1, 1, 2) for u in img], (w, h), K0, flags)
        except cv2.error as e:
            raise EstimationError(f"OpenCV's calibration failed ({str(e).strip().splitlines()[-1]})") from None
        if rnd + 1 < rounds:
            cam = Camera.create(K, dist.ravel()[:5])
            shifts = [_ellipse_bias(cam, rv, tv, b.board_mm, board.diameter_mm / 2) for b, rv, tv in
                      zip(boards, rvecs, tvecs)]
            if rnd == 0:
                bias_max = float(max(np.abs(s).max() for s in shifts))
            img = [b.uv_px - s for b, s in zip(boards, shifts)]
            K0 = K
    if circles and not board.diameter_mm:
        bias_max = float("nan")
        warnings.append("circle grid without diameter_mm: the ellipse-centre bias is not corrected")
    dist5 = dist.ravel()[:5]
    R, _ = cv2.Rodrigues(rvecs[0])
    cam = Camera.create(K, dist5, R, np.asarray(tvecs[0]).ravel(), (w, h))
    std_in = np.asarray(std_in).ravel()
    std = {k: float(v) for k, v in zip(INTRINSIC_NAMES, std_in[:9])}
    if fix_pp:  # with a fixed aspect ratio OpenCV reports the focal length's deviation under fy only
        std["fx"] = std["fy"] = max(std["fx"], std["fy"])
    per_view = np.asarray(per_view).ravel()
    noise = np.nanmedian([b.noise_px for b in boards]) if np.any(np.isfinite([b.noise_px for b in boards])) else np.nan
    cov, _ = coverage_fraction([b.uv_px for b in boards], (w, h))
    views = [b.view or f"view {i}" for i, b in enumerate(boards)]
    normals = np.array([cv2.Rodrigues(np.asarray(r, float))[0][:, 2] for r in rvecs])
    spread = float(np.degrees(np.arccos(np.clip(np.abs(normals @ normals[0]), -1, 1))).max())
    _check(cam, float(rms), std, per_view, float(noise), cov, n, n_radial, tangential, fix_pp, views, max_rms_px,
           warnings, spread)
    return CameraCalibration(
        camera=cam, rms_px=float(rms), per_view_rms_px=per_view, std=std, std_fx_px=std["fx"], std_fy_px=std["fy"],
        noise_px=float(noise), coverage=cov, n_corners=[int(len(b.uv_px)) for b in boards],
        board_distance_mm=[float(np.linalg.norm(np.asarray(t).ravel())) for t in tvecs],
        board_poses=[(np.asarray(r).ravel(), np.asarray(t).ravel()) for r, t in zip(rvecs, tvecs)],
        flags=names, warnings=warnings, ellipse_bias_px=bias_max, views=views)


def _check(cam: Camera, rms, std, per_view, noise, cov, n, n_radial, tangential, fix_pp, views, max_rms_px,
           warnings, normal_spread_deg) -> None:
    """Refuse (EstimationError) or append warnings; see the module docstring."""
    K, (w, h) = cam.K, cam.image_size
    fx, fy = K[0, 0], K[1, 1]
    if not np.isfinite(rms) or rms > max_rms_px:
        worst = views[int(np.argmax(per_view))]
        raise EstimationError(f"reprojection rms {rms:.2f} px is above {max_rms_px:g} px (worst view: {worst}, "
                              f"{per_view.max():.2f} px): the board model does not fit these views")
    if not std["fx"] < 0.01 * fx:
        why = (f"all {n} views show the board in parallel planes (normals within {normal_spread_deg:.1f} deg)"
               if n >= 2 and normal_spread_deg < 3 else "the views do not fix it")
        raise EstimationError(f"focal length undetermined: {fx:.1f} +- {std['fx']:.1f} px ({why}: tilt the board "
                              f"20-45 deg, in different directions)")
    if abs(fx / fy - 1) > 0.05:
        raise EstimationError(f"implausible fx / fy = {fx / fy:.3f}")
    if not (-0.5 <= K[0, 2] <= w - 0.5 and -0.5 <= K[1, 2] <= h - 0.5):
        raise EstimationError(f"principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) px lies outside the image")
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    xy_d = cam.pixels_to_normalized(corners)
    r_u = np.hypot(*cam.undistort_normalized(xy_d).T)
    if not np.all(np.isfinite(r_u)) or cam.max_radius_normalized < r_u.max():
        raise EstimationError(f"the distortion {', '.join(f'{v:.3g}' for v in cam.dist)} folds back inside the image")
    change = np.abs(np.hypot(*xy_d.T) / np.maximum(r_u, 1e-12) - 1)
    if change.max() > 0.25:
        raise EstimationError(f"implausible distortion: it moves the image corners by {100 * change.max():.0f} % "
                              f"of their radius (dist {', '.join(f'{v:.3g}' for v in cam.dist)})")
    if np.isfinite(noise) and rms > 3 * noise + 0.05:
        warnings.append(f"rms {rms:.3f} px is {rms / max(noise, 1e-9):.1f}x the corner noise {noise:.3f} px measured "
                        f"on the grids: the model does not fit (cropped image? bent board? more distortion terms?)")
    med = float(np.median(per_view))
    for v, r in zip(views, per_view):
        if n >= 3 and r > 3 * med and r > 0.2:
            warnings.append(f"{v}: rms {r:.2f} px is {r / med:.1f}x the median view's: check that view")
    if cov < 0.5:
        warnings.append(f"the corners cover {100 * cov:.0f} % of the image: the distortion is extrapolated outside "
                        f"(add views with the board near the corners)")
    need = 1 if fix_pp else (6 if n_radial >= 2 or tangential else 3)
    if n < 3 and not fix_pp:
        warnings.append(f"{n} view(s) for a free principal point: use >= 3 (better 10-20)")
    elif n < need:
        warnings.append(f"{n} views for a {n_radial}-radial{' + tangential' if tangential else ''} model: use >= {need}")
    if fix_pp:
        warnings.append(f"{n} view(s): principal point held at the image centre, square pixels, k1 only; "
                        f"use >= 3 tilted views for a full calibration")


def _focal_from_homography(board: BoardCorners, K0: np.ndarray) -> float | None:
    """Focal length from one plane's homography with a known principal point (square pixels)."""
    import cv2

    H, _ = cv2.findHomography(board.board_mm[:, :2], board.uv_px, 0)
    if H is None:
        return None
    c = K0[:2, 2]
    T = np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1.0]])
    Hc = T @ H
    h1, h2 = Hc[:, 0], Hc[:, 1]
    # Orthogonality h1^T w h2 = 0 and equal norms with w = diag(1/f^2, 1/f^2, 1).
    a1 = h1[0] * h2[0] + h1[1] * h2[1]
    b1 = h1[2] * h2[2]
    a2 = h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2
    b2 = h1[2] ** 2 - h2[2] ** 2
    cands = []
    for a, b in ((a1, b1), (a2, b2)):
        if abs(b) > 1e-18 and -a / b > 0:
            cands.append(np.sqrt(-a / b))
    return float(np.median(cands)) if cands else None


def calibration_dict(cal: CameraCalibration) -> dict:
    """The calibration JSON (fusedge's format) plus the quality figures."""
    d = cal.camera.to_dict()
    return {**d, "schema_version": 2, "rms_px": cal.rms_px, "per_view_rms_px": cal.per_view_rms_px,
            "std": cal.std, "std_fx_px": cal.std_fx_px, "std_fy_px": cal.std_fy_px,
            "corner_noise_px": cal.noise_px, "coverage": cal.coverage, "n_corners": cal.n_corners,
            "board_distance_mm": cal.board_distance_mm, "flags": cal.flags, "warnings": cal.warnings,
            "ellipse_bias_px": cal.ellipse_bias_px, "views": cal.views,
            "frame": "R, t: the first view's board (X_cam = R X_board + t, mm)"}
