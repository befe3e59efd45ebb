"""ICP between two 2-D edge point sets (the 2009 paper, section V B: fine fusion).

Each iteration maps the source (range) edge points with the current transform, pairs every one
with its nearest destination (intensity) edge point (``scipy.spatial.cKDTree``), keeps the pairs
closer than a trimming distance (which shrinks with the residual, so that shadow and texture
edges that exist in one map only do not pull) and whose edge normals agree, and re-estimates:

* ``model="rigid"`` / ``"similarity"``: closed form by SVD (``fit_transform``, Kabsch/Umeyama),
  composed onto the current transform, as in the paper;
* ``model="affine"``: the affine ICP variant, least squares over all six parameters, either
  point-to-point (``metric="point"``) or point-to-line (``metric="line"``: the residual is the
  distance along the destination edge normal, which is what sub-pixel edges measure well).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from fusedge.errors import EstimationError
from fusedge.geometry.icp import ICPResult
from fusedge.geometry.transforms import fit_transform

__all__ = ["ICP_MODELS", "ICPResult", "icp_2d"]

ICP_MODELS = ("rigid", "similarity", "affine")


def _apply(T, p):
    return p @ T[:2, :2].T + T[:2, 2]


def _affine_point_to_line(s, d, n, w=None) -> np.ndarray:
    """Affine minimising sum (n . (A s + t - d))^2; s, d, n (N, 2).

    Normal equations of the 6 parameters on centred source coordinates (well conditioned; a
    LAPACK least-squares call costs 100x more for this 6-column system).
    """
    c = s.mean(axis=0)
    x, y = s[:, 0] - c[0], s[:, 1] - c[1]
    nx, ny = n[:, 0], n[:, 1]
    J = np.column_stack([nx * x, nx * y, nx, ny * x, ny * y, ny])
    b = nx * d[:, 0] + ny * d[:, 1]
    if w is not None:
        J, b = J * w[:, None], b * w
    try:
        sol = np.linalg.solve(J.T @ J, J.T @ b)
    except np.linalg.LinAlgError:
        sol, *_ = np.linalg.lstsq(J, b, rcond=None)
    T = np.eye(3)
    T[0], T[1] = sol[:3], sol[3:]
    T[:2, 2] -= T[:2, :2] @ c
    return T


def icp_2d(src_px, dst_px, *, init=None, model: str = "affine", metric: str = "line",
           src_normals=None, dst_normals=None, max_iterations: int = 60, trim_px: float = 6.0,
           min_trim_px: float = 1.0, normal_cos: float = 0.7, tol_px: float = 1e-4,
           tree: cKDTree | None = None) -> ICPResult:
    """Iterative closest point, 2-D.

    Parameters
    ----------
    src_px, dst_px : array (N, 2), (M, 2)
        Source (moved) and destination edge points (x, y).
    init : array (3, 3), optional
        Initial source -> destination transform (default identity).
    model : {"rigid", "similarity", "affine"}
    metric : {"line", "point"}
        Affine only: point-to-line (needs ``dst_normals``) or point-to-point.
    src_normals, dst_normals : array (N, 2), (M, 2), optional
        Unit edge normals; with both, pairs whose normals differ by more than
        ``arccos(normal_cos)`` (sign ignored: edge polarity differs between modalities) are dropped.
    trim_px, min_trim_px : float
        Initial pairing distance, and its floor; each iteration uses max(min_trim, 3 x RMS) capped
        by the previous value.

    Returns
    -------
    ICPResult
        ``T_dst_src`` (3, 3) source px -> destination px, ``rms_px`` (point-to-line distance for
        ``metric="line"``), ``iterations``, ``converged``, ``n_matched`` pairs and ``matched`` (N,)
        of the last iteration.
    """
    if model not in ICP_MODELS:
        raise ValueError(f"model must be one of {ICP_MODELS}, got {model!r}")
    if metric not in ("line", "point"):
        raise ValueError(f"metric must be 'line' or 'point', got {metric!r}")
    s = np.asarray(src_px, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(dst_px, dtype=np.float64).reshape(-1, 2)
    if len(s) < 3 or len(d) < 3:
        raise EstimationError(f"ICP needs >= 3 points on each side ({len(s)}, {len(d)})")
    use_line = model == "affine" and metric == "line" and dst_normals is not None
    dn = None if dst_normals is None else np.asarray(dst_normals, dtype=np.float64)
    sn = None if src_normals is None else np.asarray(src_normals, dtype=np.float64)
    T = np.eye(3) if init is None else np.asarray(init, dtype=np.float64).copy()
    tree = cKDTree(d) if tree is None else tree
    trim = float(trim_px)
    rms, it, converged = np.inf, 0, False
    matched = np.zeros(len(s), bool)
    n_used = 0
    for it in range(1, max_iterations + 1):
        p = _apply(T, s)
        dist, j = tree.query(p, distance_upper_bound=trim)
        ok = np.isfinite(dist)
        if sn is not None and dn is not None and ok.any():
            L = T[:2, :2]
            m = sn @ np.linalg.inv(L)            # normals map with the inverse transpose
            m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
            jj = np.where(ok, j, 0)
            ok &= np.abs(np.sum(m * dn[jj], axis=1)) >= normal_cos
        n_used = int(ok.sum())
        if n_used < 6:
            raise EstimationError(f"ICP lost its matches ({n_used} pairs within {trim:.2f} px)")
        jj = j[ok]
        if use_line:
            r = np.sum((p[ok] - d[jj]) * dn[jj], axis=1)
            # robust (Huber-like) weights against the odd wrong pair
            sc = max(1.4826 * float(np.median(np.abs(r))), 0.05)
            w = np.sqrt(np.minimum(1.0, 2.0 * sc / np.maximum(np.abs(r), 1e-12)))
            T_new = _affine_point_to_line(s[ok], d[jj], dn[jj], w)
        else:
            if model == "affine":
                T_new = fit_transform(s[ok], d[jj], model="affine").matrix
            else:
                dT = fit_transform(p[ok], d[jj], model=model, rigid_method="svd").matrix
                T_new = dT @ T
        step = float(np.abs(_apply(T_new, s[ok]) - p[ok]).max())
        T = T_new
        p2 = _apply(T, s[ok])
        res = np.sum((p2 - d[jj]) * dn[jj], axis=1) if use_line else np.linalg.norm(p2 - d[jj], axis=1)
        rms = float(np.sqrt(np.mean(res ** 2)))
        matched = ok
        trim = min(trim, max(min_trim_px, 3.0 * rms))
        if step < tol_px:
            converged = True
            break
    return ICPResult(T_dst_src=T, rms=rms, unit="px", iterations=it, converged=converged, n_matched=n_used,
                     inlier_fraction=float(matched.mean()), matched=matched)
