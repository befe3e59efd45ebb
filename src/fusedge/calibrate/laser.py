"""The sheet of light of a laser-stripe scanner and its scan step (``fusedge calibrate laser``).

Captures: a flat board (any board of :mod:`fusedge.calibrate.boards`) at >= 2 poses, not all
parallel; at each pose one image of the board under ambient light and stripe frames of the sheet
at known scan positions (frame indices of the scan).  The first pose lies on the platform.

Each pose's board plane comes from the board's corners (``cv2.solvePnP`` with the camera's
intrinsics); each stripe frame gives stripe centres (per column: the intensity-weighted centre of
the peak above the background, within the board's corner hull), whose rays meet the board plane
in 3-D points of the sheet.  The sheet translates with the scan: one unit normal ``n`` and
``d_k = d_0 + k step`` for frame ``k``, fitted by least squares to every point of every pose and
frame (``scipy.optimize.least_squares``).  The platform plane is the first pose's board plane
(lowered by the board's thickness).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusedge.calibrate.boards import BoardCorners
from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.geometry.camera import Camera
from fusedge.types import Plane


def board_plane(corners: BoardCorners, camera: Camera, *, offset_mm: float = 0.0) -> tuple[Plane, np.ndarray, float]:
    """The board's plane in the camera frame (unit normal toward the camera, ``offset_mm`` behind the
    board's face), the corners' image hull and the PnP rms (px)."""
    import cv2

    ok, rv, tv = cv2.solvePnP(corners.board_mm, corners.uv_px, camera.K, camera.dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise EstimationError(f"{corners.view}: the board's pose could not be solved")
    rv, tv = cv2.solvePnPRefineLM(corners.board_mm, corners.uv_px, camera.K, camera.dist, rv, tv)
    R, _ = cv2.Rodrigues(rv)
    proj = cv2.projectPoints(corners.board_mm, rv, tv, camera.K, camera.dist)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - corners.uv_px) ** 2, axis=1))))
    n = R[:, 2].copy()
    t = tv.ravel()
    d = float(n @ t)
    if d > 0:  # orient toward the camera (the origin): n . 0 - d > 0
        n, d = -n, -d
    d -= offset_mm  # a plane offset_mm behind the face, away from the camera
    hull = cv2.convexHull(corners.uv_px.astype(np.float32)).reshape(-1, 2)
    return Plane(normal=n, d_mm=d), hull, rms


def stripe_centres(image: np.ndarray, *, mask_hull: np.ndarray | None = None, min_peak_gl: float = 25.0) -> np.ndarray:
    """Stripe centres (N, 2) px, one per column: the intensity-weighted centre of the brightest
    run above half its height over the background (median of the column), inside ``mask_hull``."""
    import cv2

    img = np.asarray(image, np.float64)
    h, w = img.shape
    bg = np.median(img, axis=0)
    sm = cv2.GaussianBlur(img, (0, 0), 1.0)
    rows = np.argmax(sm, axis=0)
    cols = np.arange(w)
    peak = sm[rows, cols] - bg
    out = []
    for c in np.flatnonzero(peak > min_peak_gl):
        r0 = rows[c]
        lo, hi = max(r0 - 6, 0), min(r0 + 7, h)
        v = img[lo:hi, c] - bg[c]
        v = np.where(v > 0.5 * peak[c], v, 0.0)
        if v.sum() <= 0:
            continue
        out.append((float(c), float(lo + (np.arange(hi - lo) * v).sum() / v.sum())))
    pts = np.array(out).reshape(-1, 2)
    if mask_hull is not None and len(pts):
        inside = np.array([cv2.pointPolygonTest(mask_hull.astype(np.float32), (float(x), float(y)), True) > 2.0
                           for x, y in pts])
        pts = pts[inside]
    return pts


@dataclass(frozen=True)
class SheetCalibration:
    """Result of :func:`calibrate_sheet`.

    normal : unit normal of the sheet (camera frame); d0_mm, step_mm : ``n . X = d0 + k step``
    platform : Plane (the first pose's board plane, toward the camera)
    rms_mm : rms distance of the stripe points to their frame's plane
    std : {"normal_deg", "d0_mm", "step_mm"} from the fit's covariance
    per_frame : list of dicts (pose, frame index, points, rms_mm)
    """

    normal: np.ndarray
    d0_mm: float
    step_mm: float
    platform: Plane
    rms_mm: float
    std: dict
    per_frame: list
    warnings: list = field(default_factory=list)

    def plane(self, k: int) -> list[float]:
        return [*map(float, self.normal), float(self.d0_mm + k * self.step_mm)]


def calibrate_sheet(observations: list[dict], platform: Plane) -> SheetCalibration:
    """Fit the sheet to stripe points.

    Parameters
    ----------
    observations : list of {"pose": str, "index": int, "points_mm": (N, 3)}
        3-D stripe points (camera frame) of each (pose, frame).
    platform : Plane
    """
    from scipy.optimize import least_squares

    obs = [o for o in observations if len(o["points_mm"]) >= 10]
    for o in observations:
        if len(o["points_mm"]) < 10:
            raise NothingFoundError(f"{o['pose']}: frame {o['index']}: {len(o['points_mm'])} stripe point(s) on the "
                                    f"board (need >= 10)")
    idx = sorted({o["index"] for o in obs})
    poses = sorted({o["pose"] for o in obs})
    if len(poses) < 2:
        raise InputError(f"{len(poses)} board pose(s): the sheet needs >= 2 poses of the board")
    # the points of one frame must span a plane: two poses' lines must not coincide
    P = np.vstack([o["points_mm"] for o in obs])
    k = np.concatenate([np.full(len(o["points_mm"]), o["index"], float) for o in obs])
    spans = []
    for i in idx:
        Q = P[k == i]
        sv = np.linalg.svd(Q - Q.mean(0), compute_uv=False)
        spans.append(sv[1] / np.sqrt(len(Q)))
    if max(spans) < 0.5:
        raise EstimationError(f"the stripe points of each frame lie on one line (spread {max(spans):.2f} mm across "
                              f"it): the board poses ({', '.join(poses)}) are parallel at one height; raise or tilt "
                              f"the board")
    # initial: a plane through the frame with the widest spread, the step from the others' offsets
    i_best = idx[int(np.argmax(spans))]
    Q = P[k == i_best]
    _, _, vt = np.linalg.svd(Q - Q.mean(0))
    n0 = vt[2] if vt[2] @ Q.mean(0) < 0 else -vt[2]
    d_i = np.array([np.median(P[k == i] @ n0) for i in idx])
    A = np.column_stack([np.ones(len(idx)), idx])
    d00, st0 = np.linalg.lstsq(A, d_i, rcond=None)[0] if len(idx) > 1 else (d_i[0], 0.0)
    th0, ph0 = np.arccos(np.clip(n0[2], -1, 1)), np.arctan2(n0[1], n0[0])

    def unit(th, ph):
        return np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])

    def f(x):
        return P @ unit(x[0], x[1]) - (x[2] + x[3] * k)

    x0 = np.array([th0, ph0, d00, st0 if len(idx) > 1 else 0.0])
    if len(idx) == 1:
        sol = least_squares(lambda x: f(np.r_[x, 0.0]), x0[:3], method="lm")
        x = np.r_[sol.x, 0.0]
        cov_ok = False
    else:
        sol = least_squares(f, x0, method="lm")
        x = sol.x
        cov_ok = True
    r = f(x)
    rms = float(np.sqrt(np.mean(r ** 2)))
    J = sol.jac
    dof = max(1, len(r) - J.shape[1])
    try:
        cov = np.linalg.inv(J.T @ J) * (r @ r) / dof
        sd = np.sqrt(np.diag(cov))
    except np.linalg.LinAlgError:
        sd = np.full(J.shape[1], np.nan)
    n = unit(x[0], x[1])
    std = {"normal_deg": float(np.degrees(np.hypot(sd[0], np.sin(x[0]) * sd[1]))), "d0_mm": float(sd[2]),
           "step_mm": float(sd[3]) if cov_ok else float("nan")}
    per_frame = []
    for o in obs:
        res = o["points_mm"] @ n - (x[2] + x[3] * o["index"])
        per_frame.append({"pose": o["pose"], "index": int(o["index"]), "n_points": int(len(res)),
                          "rms_mm": float(np.sqrt(np.mean(res ** 2)))})
    warnings = []
    if len(idx) == 1:
        warnings.append("stripe frames at one scan position only: the scan step is not calibrated (0)")
    if rms > 0.2:
        raise EstimationError(f"the stripe points fit one moving sheet to {rms:.3f} mm rms only (worst: "
                              f"{max(per_frame, key=lambda v: v['rms_mm'])['pose']}): not one sheet, or a bent board")
    return SheetCalibration(n, float(x[2]), float(x[3]), platform, rms, std, per_frame, warnings)
