"""Transforms from point pairs: rigid (Horn's unit quaternions, or SVD), similarity, affine, projective.

All fits map ``src`` onto ``dst`` (``dst ~ T @ [src, 1]``) and return a homogeneous matrix of size
``(d + 1, d + 1)`` for d-dimensional points (d = 2 or 3). Each has an optional robust mode
(``"ransac"`` or ``"lmeds"``) that reports the inliers.

References: B. K. P. Horn, "Closed-form solution of absolute orientation using unit quaternions",
JOSA A 4(4), 1987; S. Umeyama, IEEE TPAMI 13(4), 1991; the 2009 paper's eq. (8) for the affine fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusedge.errors import EstimationError, ShapeError

MODELS = ("rigid", "similarity", "affine", "projective")


@dataclass(frozen=True)
class TransformFit:
    """A fitted transform.

    Attributes
    ----------
    matrix : ndarray (d+1, d+1)
        Homogeneous transform mapping src to dst.
    model : str
    method : str
        ``lsq``, ``ransac`` or ``lmeds``.
    rms : float
        RMS residual over the inliers, in the points' units.
    residuals : ndarray (N,)
        Euclidean residual of every pair.
    inliers : ndarray (N,) of bool
    """

    matrix: np.ndarray
    model: str
    method: str
    rms: float
    residuals: np.ndarray
    inliers: np.ndarray

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def _pairs(src, dst) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(src, dtype=np.float64)
    d = np.asarray(dst, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] not in (2, 3) or s.shape != d.shape:
        raise ShapeError(f"`src` and `dst` must both have shape (N, 2) or (N, 3), got {s.shape} and {d.shape}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(d))):
        raise ShapeError("`src`/`dst` contain NaN or infinite values")
    return s, d


def apply_transform(matrix, points) -> np.ndarray:
    """Apply a homogeneous (d+1, d+1) transform to (N, d) points (perspective division included)."""
    T = np.asarray(matrix, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    h = p @ T[:-1, :-1].T + T[:-1, -1]
    w = p @ T[-1, :-1] + T[-1, -1]
    return h / w[:, None]


def horn_quaternion(src, dst) -> tuple[np.ndarray, np.ndarray]:
    """Horn's closed-form absolute orientation with unit quaternions (3-D, no scale).

    Returns ``R`` (3, 3) and ``t`` (3,) minimising ``sum ||dst - (R src + t)||^2``.
    """
    s, d = _pairs(src, dst)
    if s.shape[1] == 2:
        s, d = np.c_[s, np.zeros(len(s))], np.c_[d, np.zeros(len(d))]
    cs, cd = s.mean(0), d.mean(0)
    S = (s - cs).T @ (d - cd)  # S[a, b] = sum src_a dst_b
    Sxx, Sxy, Sxz = S[0]
    Syx, Syy, Syz = S[1]
    Szx, Szy, Szz = S[2]
    N = np.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
    ])
    w, v = np.linalg.eigh(N)
    q0, qx, qy, qz = v[:, np.argmax(w)]
    R = np.array([
        [q0 * q0 + qx * qx - qy * qy - qz * qz, 2 * (qx * qy - q0 * qz), 2 * (qx * qz + q0 * qy)],
        [2 * (qy * qx + q0 * qz), q0 * q0 - qx * qx + qy * qy - qz * qz, 2 * (qy * qz - q0 * qx)],
        [2 * (qz * qx - q0 * qy), 2 * (qz * qy + q0 * qx), q0 * q0 - qx * qx - qy * qy + qz * qz],
    ])
    return R, cd - R @ cs


def _svd_similarity(s: np.ndarray, d: np.ndarray, with_scale: bool) -> np.ndarray:
    """Kabsch / Umeyama: rotation (and scale) by SVD of the cross-covariance."""
    dim = s.shape[1]
    cs, cd = s.mean(0), d.mean(0)
    qs, qd = s - cs, d - cd
    H = qd.T @ qs / len(s)
    U, sv, Vt = np.linalg.svd(H)
    D = np.eye(dim)
    D[-1, -1] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ D @ Vt
    scale = 1.0
    if with_scale:
        var = (qs**2).sum() / len(s)
        if var <= 0:
            raise EstimationError("similarity fit: source points coincide")
        scale = float(np.trace(np.diag(sv) @ D) / var)
    T = np.eye(dim + 1)
    T[:dim, :dim] = scale * R
    T[:dim, dim] = cd - scale * R @ cs
    return T


def _fit_rigid_lsq(s, d, method="svd"):
    dim = s.shape[1]
    if method == "horn":
        R, t = horn_quaternion(s, d)
        T = np.eye(dim + 1)
        T[:dim, :dim] = R[:dim, :dim]
        T[:dim, dim] = t[:dim]
        return T
    return _svd_similarity(s, d, with_scale=False)


def _fit_affine_lsq(s, d):
    """The 2009 paper's eq. (8): A = X' X^T (X X^T)^-1 with homogeneous columns."""
    X = np.c_[s, np.ones(len(s))].T
    Xp = np.c_[d, np.ones(len(d))].T
    G = X @ X.T
    if np.linalg.cond(G) > 1e12:
        raise EstimationError("affine fit: control points are degenerate (collinear)")
    A = Xp @ X.T @ np.linalg.inv(G)
    A[-1] = 0.0
    A[-1, -1] = 1.0
    return A


def _fit_projective_lsq(s, d):
    if s.shape[1] != 2:
        raise ShapeError("projective fit is 2-D only (a homography)")
    from fusedge.geometry.dlt import solve_dlt

    H = solve_dlt(s, d, "projective fit")
    return H / H[2, 2]


def _min_samples(model: str, dim: int) -> int:
    return {"rigid": 2 if dim == 2 else 3, "similarity": 2 if dim == 2 else 3,
            "affine": dim + 1, "projective": 4}[model]


def _lsq(model, s, d, rigid_method):
    if model == "rigid":
        return _fit_rigid_lsq(s, d, rigid_method)
    if model == "similarity":
        return _svd_similarity(s, d, with_scale=True)
    if model == "affine":
        return _fit_affine_lsq(s, d)
    if model == "projective":
        return _fit_projective_lsq(s, d)
    raise ValueError(f"model must be one of {MODELS}, got {model!r}")


def fit_transform(
    src,
    dst,
    *,
    model: str = "affine",
    robust: str | None = None,
    threshold: float | None = None,
    max_iterations: int = 2000,
    rigid_method: str = "svd",
    rng=0,
) -> TransformFit:
    """Fit a transform of ``model`` mapping ``src`` (N, d) onto ``dst`` (N, d).

    Parameters
    ----------
    model : {"rigid", "similarity", "affine", "projective"}
    robust : {None, "ransac", "lmeds"}
        ``ransac``: the minimal-sample hypothesis with most pairs within ``threshold`` (default 2.0
        in the points' units), refitted on them. ``lmeds``: the hypothesis with the least median of
        squared residuals; inliers are those within 2.5 robust standard deviations (Rousseeuw's
        scale estimate), refitted on them.
    rigid_method : {"svd", "horn"}
        Closed form used for rigid fits: SVD (Kabsch) or Horn's unit quaternions.
    rng : seed for the random samples (deterministic by default).
    """
    s, d = _pairs(src, dst)
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    dim = s.shape[1]
    k = _min_samples(model, dim)
    if len(s) < k:
        raise EstimationError(f"{model} fit in {dim}-D needs >= {k} point pairs, got {len(s)}")
    if robust is None:
        T = _lsq(model, s, d, rigid_method)
        inliers = np.ones(len(s), bool)
        method = "lsq"
    elif robust in ("ransac", "lmeds"):
        rng = np.random.default_rng(rng)
        thr = 2.0 if threshold is None else float(threshold)
        best_score, best_T = None, None
        n = len(s)
        for _ in range(max_iterations):
            idx = rng.choice(n, size=k, replace=False)
            try:
                with np.errstate(all="ignore"):
                    T = _lsq(model, s[idx], d[idx], rigid_method)
                    r = np.linalg.norm(apply_transform(T, s) - d, axis=1)
            except (EstimationError, np.linalg.LinAlgError):
                continue
            if not np.all(np.isfinite(r)):
                continue
            score = -(r < thr).sum() if robust == "ransac" else np.median(r**2)
            if best_score is None or score < best_score:
                best_score, best_T = score, T
        if best_T is None:
            raise EstimationError(f"robust {model} fit: every sample was degenerate")
        r = np.linalg.norm(apply_transform(best_T, s) - d, axis=1)
        if robust == "lmeds":
            sigma = 1.4826 * (1 + 5.0 / max(n - k, 1)) * np.sqrt(np.median(r**2))
            thr = max(2.5 * sigma, 1e-12) if threshold is None else thr
        inliers = r < thr
        if inliers.sum() < k:
            raise EstimationError(f"robust {model} fit: fewer than {k} inliers")
        T = _lsq(model, s[inliers], d[inliers], rigid_method)
        # One more consensus step with the refined model.
        r = np.linalg.norm(apply_transform(T, s) - d, axis=1)
        if (r < thr).sum() >= k:
            inliers = r < thr
            T = _lsq(model, s[inliers], d[inliers], rigid_method)
        method = robust
    else:
        raise ValueError(f"robust must be None, 'ransac' or 'lmeds', got {robust!r}")
    res = np.linalg.norm(apply_transform(T, s) - d, axis=1)
    rms = float(np.sqrt(np.mean(res[inliers] ** 2)))
    return TransformFit(matrix=T, model=model, method=method, rms=rms, residuals=res, inliers=inliers)


def fit_rigid(src, dst, *, method: str = "svd", **kw) -> TransformFit:
    """Rigid fit (rotation + translation); ``method`` "svd" (Kabsch) or "horn" (unit quaternions)."""
    return fit_transform(src, dst, model="rigid", rigid_method=method, **kw)


def fit_similarity(src, dst, **kw) -> TransformFit:
    """Similarity fit (rotation, uniform scale, translation), Umeyama's closed form."""
    return fit_transform(src, dst, model="similarity", **kw)


def fit_affine(src, dst, **kw) -> TransformFit:
    """Least-squares affine fit, the 2009 paper's eq. (8)."""
    return fit_transform(src, dst, model="affine", **kw)


def fit_projective(src, dst, **kw) -> TransformFit:
    """2-D projective (homography) fit, normalised DLT."""
    return fit_transform(src, dst, model="projective", **kw)
