"""Direct linear transform: a 3x4 projection matrix from scene-image control points.

The 2009 paper's eq. (4)-(5): ``c_h = P [X Y Z 1]^T``, ``x = c_h1 / c_h4``, ``y = c_h2 / c_h4``.
Hartley's normalisation (centroid at the origin, mean distance sqrt(2) / sqrt(3)) conditions the system.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusedge.errors import EstimationError
from fusedge.geometry.camera import _as_points


@dataclass(frozen=True)
class DLTResult:
    P: np.ndarray  # (3, 4), scaled so that ||P[2, :3]|| = 1 with positive depth for the points
    rms_px: float
    residuals_px: np.ndarray  # (N,) reprojection error per point


def _normaliser(pts: np.ndarray) -> np.ndarray:
    dim = pts.shape[1]
    c = pts.mean(axis=0)
    s = np.sqrt(dim) / max(np.mean(np.linalg.norm(pts - c, axis=1)), 1e-300)
    T = np.eye(dim + 1)
    T[:dim, :dim] *= s
    T[:dim, dim] = -s * c
    return T


def solve_dlt(src, dst_xy, what: str) -> np.ndarray:
    """Normalised DLT: the matrix M with ``dst ~ M [src, 1]`` for (N, k) ``src`` and (N, 2) ``dst``.

    Returns the 3 x (k + 1) matrix (3x4 projection for k = 3, 3x3 homography for k = 2) in the
    original (denormalised) coordinates, up to scale. Raises EstimationError when degenerate.
    """
    Ts, Td = _normaliser(src), _normaliser(dst_xy)
    sn = np.c_[src, np.ones(len(src))] @ Ts.T
    dn = (np.c_[dst_xy, np.ones(len(dst_xy))] @ Td.T)[:, :2]
    m = sn.shape[1]
    A = np.zeros((2 * len(src), 3 * m))
    A[0::2, 0:m] = sn
    A[0::2, 2 * m :] = -dn[:, :1] * sn
    A[1::2, m : 2 * m] = sn
    A[1::2, 2 * m :] = -dn[:, 1:2] * sn
    _, sv, vt = np.linalg.svd(A)
    if sv[-2] < 1e-10 * sv[0]:
        raise EstimationError(f"{what}: points are degenerate (coplanar or collinear)")
    return np.linalg.inv(Td) @ vt[-1].reshape(3, m) @ Ts


def project_with_P(P, points_mm) -> np.ndarray:
    """(N, 3) -> (N, 2) with a 3x4 projection matrix (eq. (4)-(5))."""
    X = _as_points(points_mm, "points_mm", 3)
    h = np.c_[X, np.ones(len(X))] @ np.asarray(P, float).T
    return h[:, :2] / h[:, 2:3]


def estimate_projection_dlt(points_mm, uv_px) -> DLTResult:
    """Estimate P from >= 6 non-coplanar scene points and their pixels.

    Parameters
    ----------
    points_mm : ndarray (N, 3), scene coordinates
    uv_px : ndarray (N, 2), image coordinates (x, y)
    """
    X = _as_points(points_mm, "points_mm", 3)
    u = _as_points(uv_px, "uv_px", 2)
    if len(X) != len(u):
        raise EstimationError(f"DLT: {len(X)} scene points but {len(u)} image points")
    if len(X) < 6:
        raise EstimationError(f"DLT needs >= 6 control point pairs, got {len(X)}")
    n = len(X)
    P = solve_dlt(X, u, "DLT: control points")
    P /= np.linalg.norm(P[2, :3])
    h = np.c_[X, np.ones(n)] @ P.T
    if np.median(h[:, 2]) < 0:
        P = -P
    res = np.linalg.norm(project_with_P(P, X) - u, axis=1)
    return DLTResult(P=P, rms_px=float(np.sqrt(np.mean(res**2))), residuals_px=res)
