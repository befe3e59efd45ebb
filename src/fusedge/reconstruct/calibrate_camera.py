"""Camera calibration from checkerboard photos (OpenCV underneath): ``fusedge calibrate camera``.

Corners come from ``cv2.findChessboardCornersSBWithMeta`` (the sector-based detector, with
``CALIB_CB_LARGER`` so that a board larger than the given pattern, or partly outside the image,
is still found) with a fallback to ``cv2.findChessboardCorners`` + ``cornerSubPix``; the
intrinsics from ``cv2.calibrateCameraExtended``.  From a single photo only the focal length (and
the board pose) is determinable: the principal point is then fixed at the image centre, the pixels
square, and the distortion limited to k1 unless asked otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.geometry.camera import Camera


@dataclass(frozen=True)
class BoardCorners:
    """Checkerboard corners of one photo.

    Attributes
    ----------
    uv_px : ndarray (N, 2)
        Corner positions (x, y) px.
    board_mm : ndarray (N, 3)
        The same corners on the board (z = 0), mm.
    grid_shape : (cols, rows)
        Inner corners found along x and y.
    """

    uv_px: np.ndarray
    board_mm: np.ndarray
    grid_shape: tuple[int, int]


def _grey(image: np.ndarray) -> np.ndarray:
    import cv2

    a = np.asarray(image)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.dtype != np.uint8:
        a = cv2.normalize(a.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return a


def find_board_corners(image: np.ndarray, pattern: tuple[int, int], *, square_mm: float,
                       scale: float = 1.0) -> BoardCorners:
    """Find the inner corners of a checkerboard.

    Parameters
    ----------
    image : ndarray (H, W) or (H, W, 3)
    pattern : (cols, rows)
        Inner corners (at least) along x and y.
    square_mm : float
        Side of one square.
    scale : float
        Detect on the image resized by ``scale`` (speed), then refine at full resolution.

    Raises
    ------
    NothingFoundError
        No board of at least ``pattern`` corners was found.
    """
    import cv2

    if square_mm <= 0:
        raise InputError(f"square size must be > 0, got {square_mm}")
    g = _grey(image)
    det = g if scale == 1.0 else cv2.resize(g, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    ok = False
    for flags in (cv2.CALIB_CB_LARGER, cv2.CALIB_CB_LARGER | cv2.CALIB_CB_EXHAUSTIVE):
        ok, corners, meta = cv2.findChessboardCornersSBWithMeta(det, tuple(int(v) for v in pattern), flags)
        if ok:
            break
    if ok:
        rows, cols = meta.shape
        uv = corners.reshape(-1, 2).astype(np.float64) / scale
        ij = np.array([(c, r) for r in range(rows) for c in range(cols)], dtype=np.float64)
    else:
        ok, corners = cv2.findChessboardCorners(det, tuple(int(v) for v in pattern),
                                                cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            raise NothingFoundError(f"no {pattern[0]}x{pattern[1]} checkerboard found")
        cols, rows = int(pattern[0]), int(pattern[1])
        uv = corners.reshape(-1, 2).astype(np.float64) / scale
        ij = np.array([(c, r) for r in range(rows) for c in range(cols)], dtype=np.float64)
    # Refine at full resolution.
    win = max(3, int(round(4 / scale)))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    uv = cv2.cornerSubPix(g, uv.astype(np.float32).reshape(-1, 1, 2), (win, win), (-1, -1), crit)
    uv = uv.reshape(-1, 2).astype(np.float64)
    board = np.column_stack([ij * square_mm, np.zeros(len(ij))])
    return BoardCorners(uv, board, (int(cols), int(rows)))


@dataclass(frozen=True)
class CameraCalibration:
    """Result of :func:`calibrate_camera`.

    Attributes
    ----------
    camera : Camera
        Intrinsics + distortion, with the extrinsics of the first photo's board
        (X_cam = R X_board + t, mm).
    rms_px : float
        RMS reprojection error over all corners.
    per_view_rms_px : ndarray (n_images,)
    std_fx_px, std_fy_px : float
        Standard deviations of the focal lengths from OpenCV's covariance.
    n_corners : list of int
    board_distance_mm : list of float
        Distance from the camera centre to the board origin in each photo.
    flags : list of str
    """

    camera: Camera
    rms_px: float
    per_view_rms_px: np.ndarray
    std_fx_px: float
    std_fy_px: float
    n_corners: list
    board_distance_mm: list
    flags: list


def calibrate_camera(boards: list[BoardCorners], image_size: tuple[int, int], *,
                     fix_principal_point: bool | None = None, n_radial: int | None = None,
                     tangential: bool | None = None) -> CameraCalibration:
    """Intrinsic calibration from the corners of one or more photos of a planar board.

    Parameters
    ----------
    boards : list of BoardCorners
    image_size : (W, H)
    fix_principal_point, n_radial, tangential : optional
        Model choices; defaults depend on the number of photos (one photo: principal point fixed
        at the centre, square pixels, k1 only, no tangential; three or more: everything free,
        k1..k3 and tangential).
    """
    import cv2

    if not boards:
        raise InputError("no checkerboard photos given")
    n = len(boards)
    if fix_principal_point is None:
        fix_principal_point = n < 3
    if n_radial is None:
        n_radial = 1 if n < 3 else 3
    if tangential is None:
        tangential = n >= 3
    w, h = int(image_size[0]), int(image_size[1])
    flags = 0
    names = []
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
    # Initial guess: a 50 deg field of view, principal point at the centre.
    f0 = 0.5 * w / np.tan(np.radians(25.0))
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1.0]])
    obj = [b.board_mm.astype(np.float32) for b in boards]
    img = [b.uv_px.astype(np.float32).reshape(-1, 1, 2) for b in boards]
    if any(len(b.uv_px) < 6 for b in boards):
        raise EstimationError("a photo has fewer than 6 corners")
    if n == 1 and fix_principal_point:
        # A single plane: initialise the focal length from the homography (Zhang's constraint).
        f_init = _focal_from_homography(boards[0], K0)
        if f_init is not None:
            K0[0, 0] = K0[1, 1] = f_init
    flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        obj, img, (w, h), K0, np.zeros(5), flags=flags, criteria=crit)
    R, _ = cv2.Rodrigues(rvecs[0])
    cam = Camera.create(K, dist.ravel()[:5], R, np.asarray(tvecs[0]).ravel(), (w, h))
    std_in = np.asarray(std_in).ravel()
    return CameraCalibration(
        camera=cam, rms_px=float(rms), per_view_rms_px=np.asarray(per_view).ravel(),
        # With a fixed aspect ratio OpenCV reports the focal length's deviation under fy only.
        std_fx_px=float(max(std_in[0], std_in[1]) if fix_principal_point else std_in[0]),
        std_fy_px=float(std_in[1]),
        n_corners=[int(len(b.uv_px)) for b in boards],
        board_distance_mm=[float(np.linalg.norm(np.asarray(t).ravel())) for t in tvecs], flags=names)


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
    return {**d, "schema_version": 1, "rms_px": cal.rms_px, "per_view_rms_px": cal.per_view_rms_px,
            "std_fx_px": cal.std_fx_px, "std_fy_px": cal.std_fy_px, "n_corners": cal.n_corners,
            "board_distance_mm": cal.board_distance_mm, "flags": cal.flags,
            "frame": "R, t: the first photo's board (X_cam = R X_board + t, mm)"}
