"""Plane fitting: total least squares and RANSAC."""

from __future__ import annotations

import numpy as np

from fusedge.errors import EstimationError
from fusedge.types import Plane
from fusedge.geometry.camera import _as_points


def _tls_plane(points: np.ndarray, weights=None) -> tuple[np.ndarray, float]:
    if weights is None:
        c = points.mean(axis=0)
        q = points - c
    else:
        w = weights / weights.sum()
        c = w @ points
        q = (points - c) * np.sqrt(w)[:, None]
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    n = vt[2]
    return n, float(n @ c)


def fit_plane(
    points_mm,
    *,
    method: str = "lsq",
    threshold_mm: float = 0.05,
    max_iterations: int = 200,
    toward=None,
    rng=None,
) -> Plane:
    """Fit a plane ``n . X = d`` to (N, 3) points.

    Parameters
    ----------
    points_mm : ndarray of shape (N, 3)
    method : {"lsq", "ransac"}
        ``lsq``: total least squares (SVD). ``ransac``: best 3-point hypothesis by inlier count
        (``|distance| < threshold_mm``), refined by least squares on its inliers (twice).
    toward : ndarray (3,), optional
        Orient the normal so that ``n . toward > d`` (e.g. the sensor origin), else ``n_z < 0``
        (toward a sensor looking along +z).
    rng : seed or Generator, for RANSAC.

    Returns
    -------
    Plane with ``rms_mm`` over the inliers, ``n_inliers`` and ``inlier_mask``.
    """
    P = _as_points(points_mm, "points_mm", 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 3:
        raise EstimationError(f"plane fit needs >= 3 finite points, got {len(P)}")
    if method == "lsq":
        n, d = _tls_plane(P)
        mask = np.ones(len(P), bool)
    elif method == "ransac":
        rng = np.random.default_rng(rng)
        m = max_iterations
        idx = rng.integers(0, len(P), size=(m, 3))
        a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
        normals = np.cross(b - a, c - a)
        norm = np.linalg.norm(normals, axis=1)
        ok = norm > 1e-12
        if not ok.any():
            raise EstimationError("plane RANSAC: all samples degenerate (collinear points)")
        normals, a = normals[ok] / norm[ok, None], a[ok]
        ds = np.einsum("ij,ij->i", normals, a)
        # Score hypotheses on a subsample for speed, then refine the best one on all points.
        sub = P if len(P) <= 20000 else P[rng.choice(len(P), 20000, replace=False)]
        counts = (np.abs(sub @ normals.T - ds) < threshold_mm).sum(axis=0)
        best = int(np.argmax(counts))
        n, d = normals[best], float(ds[best])
        for _ in range(3):
            mask = np.abs(P @ n - d) < threshold_mm
            if mask.sum() < 3:
                raise EstimationError("plane RANSAC: fewer than 3 inliers")
            n, d = _tls_plane(P[mask])
        mask = np.abs(P @ n - d) < threshold_mm
    else:
        raise ValueError(f"method must be 'lsq' or 'ransac', got {method!r}")
    if toward is not None:
        if np.asarray(toward, float) @ n < d:
            n, d = -n, -d
    elif n[2] > 0:
        n, d = -n, -d
    res = P[mask] @ n - d
    return Plane(normal=n, d_mm=d, rms_mm=float(np.sqrt(np.mean(res**2))), n_inliers=int(mask.sum()),
                 inlier_mask=mask)
