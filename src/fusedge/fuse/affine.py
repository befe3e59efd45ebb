"""Affine estimation from control points (the 2009 paper, eq. (6)-(8)) and its sanity checks.

:func:`affine_from_control_points` is the paper's least-squares estimate of the six parameters
(eq. (8), via :func:`fusedge.geometry.transforms.fit_transform`), optionally made robust with
RANSAC (OpenCV's ``estimateAffine2D``, then eq. (8) over its consensus set): the paper's own Table 1 contains mismatched pairs (pairs 1 and 5 share one intensity
point), which pull a plain least-squares fit by several pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusedge.errors import EstimationError
from fusedge.geometry.transforms import TransformFit, apply_transform, fit_transform


@dataclass(frozen=True)
class AffineEstimate:
    """Affine from control points.

    Attributes
    ----------
    matrix : ndarray (3, 3)
        Range px -> intensity px.
    lsq_matrix : ndarray (3, 3)
        The plain least-squares (eq. (8)) fit over all pairs.
    inliers : ndarray (M,) bool
    rms_px : float
        RMS residual over the inliers.
    method : str
        "lsq" or "ransac".
    """

    matrix: np.ndarray
    lsq_matrix: np.ndarray
    inliers: np.ndarray
    rms_px: float
    method: str


def affine_from_control_points(range_px, intensity_px, *, robust: bool = True,
                               threshold_px: float = 3.0, min_inliers: int = 4) -> AffineEstimate:
    """Least-squares affine (eq. (8)); with ``robust`` a RANSAC estimate over the same pairs.

    Parameters
    ----------
    range_px, intensity_px : array (M, 2)
        Control points, M >= 3.
    threshold_px : float
        RANSAC inlier distance in intensity pixels.
    min_inliers : int
        The robust fit is used only when at least this many pairs agree with it.
    """
    s = np.asarray(range_px, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(intensity_px, dtype=np.float64).reshape(-1, 2)
    if len(s) < 3:
        raise EstimationError(f"an affine needs >= 3 control points, got {len(s)}")
    lsq: TransformFit = fit_transform(s, d, model="affine")
    if not robust or len(s) < 4:
        return AffineEstimate(lsq.matrix, lsq.matrix, lsq.inliers, lsq.rms, "lsq")
    # RANSAC by OpenCV (a minimal-sample consensus over 3-point affines), then the paper's
    # least squares (eq. (8)) over the consensus set
    import cv2

    _, inl = cv2.estimateAffine2D(s.astype(np.float32), d.astype(np.float32), method=cv2.RANSAC,
                                  ransacReprojThreshold=float(threshold_px), maxIters=2000,
                                  confidence=0.999, refineIters=0)
    inliers = np.zeros(len(s), bool) if inl is None else inl.ravel().astype(bool)
    if inliers.sum() < max(3, min(min_inliers, len(s))):
        raise EstimationError(f"only {int(inliers.sum())} of {len(s)} control points agree on one affine")
    rob = fit_transform(s[inliers], d[inliers], model="affine")
    # the refit can admit or drop borderline pairs: the consensus set of the refitted affine
    r = np.linalg.norm(apply_transform(rob.matrix, s) - d, axis=1)
    inliers = r < threshold_px
    if inliers.sum() < max(3, min(min_inliers, len(s))):
        raise EstimationError(f"only {int(inliers.sum())} of {len(s)} control points agree on one affine")
    rob = fit_transform(s[inliers], d[inliers], model="affine")
    rms = float(np.sqrt(np.mean(np.sum((apply_transform(rob.matrix, s[inliers]) - d[inliers]) ** 2, axis=1))))
    return AffineEstimate(rob.matrix, lsq.matrix, inliers, rms, "ransac")


def affine_is_plausible(A, *, min_scale: float = 0.2, max_scale: float = 5.0,
                        max_anisotropy: float = 3.0) -> bool:
    """True if ``A`` is orientation-preserving with singular values in range (no fold, no collapse)."""
    A = np.asarray(A, dtype=np.float64)
    if not np.all(np.isfinite(A)):
        return False
    L = A[:2, :2]
    if np.linalg.det(L) <= 0:
        return False
    sv = np.linalg.svd(L, compute_uv=False)
    return bool(sv.min() >= min_scale and sv.max() <= max_scale and sv.max() / sv.min() <= max_anisotropy)


def map_points(A, points_px) -> np.ndarray:
    """Apply a 3x3 affine to (N, 2) points."""
    return apply_transform(np.asarray(A, dtype=np.float64), np.asarray(points_px, dtype=np.float64))
