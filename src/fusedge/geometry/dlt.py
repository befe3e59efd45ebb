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
    T3, T2 = _normaliser(X), _normaliser(u)
    Xn = (np.c_[X, np.ones(len(X))] @ T3.T)
    un = (np.c_[u, np.ones(len(u))] @ T2.T)[:, :2]
    n = len(X)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xn
    A[0::2, 8:12] = -un[:, :1] * Xn
    A[1::2, 4:8] = Xn
    A[1::2, 8:12] = -un[:, 1:2] * Xn
    _, sv, vt = np.linalg.svd(A)
    if sv[-2] < 1e-10 * sv[0]:
        raise EstimationError("DLT: control points are degenerate (coplanar or collinear)")
    Pn = vt[-1].reshape(3, 4)
    P = np.linalg.inv(T2) @ Pn @ T3
    P /= np.linalg.norm(P[2, :3])
    h = np.c_[X, np.ones(n)] @ P.T
    if np.median(h[:, 2]) < 0:
        P = -P
    res = np.linalg.norm(project_with_P(P, X) - u, axis=1)
    return DLTResult(P=P, rms_px=float(np.sqrt(np.mean(res**2))), residuals_px=res)
