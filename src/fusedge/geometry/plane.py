"""Plane fitting: total least squares and RANSAC."""

from __future__ import annotations

import numpy as np

from fusedge.errors import EstimationError
from fusedge.types import Plane
from fusedge.geometry.camera import _as_points
from fusedge.geometry.stats import count_rows


def _tls_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least squares: the normal is the covariance's eigenvector of least eigenvalue."""
    c = np.ones(len(points)) @ points / len(points)  # (an axis-0 mean of an (N, 3) array is slow)
    # (column by column: the values of ``points - c``, whose broadcast along rows of three costs ~2x more)
    q = np.empty(points.shape)
    for k in range(3):
        np.subtract(points[:, k], c[k], out=q[:, k])
    _, v = np.linalg.eigh(q.T @ q)
    n = v[:, 0]
    return n, float(n @ c)


#: Hypotheses of the plane RANSAC scored on its whole sample (the best of a first scoring on a tenth).
_PREEMPT = 20


def _count_inliers(n32, d32, sx, sy, sz, threshold_mm) -> np.ndarray:
    """Each hypothesis' (rows of ``n32``, ``d32``) inliers among the points (``sx, sy, sz``), float32.

    (hypotheses, points), column by column: a (M, 3) x (3, K) matrix product goes to a threaded BLAS
    kernel that costs 10-40x more than this on a loaded 2-core machine; in blocks of hypotheses on two
    reused buffers (a block's distances stay in cache; no (M, K) temporaries)."""
    counts = np.empty(len(n32), np.intp)
    blk = max(1, 65536 // len(sx))
    buf, tmp = np.empty((blk, len(sx)), np.float32), np.empty((blk, len(sx)), np.float32)
    inl = np.empty((blk, len(sx)), bool)
    for k in range(0, len(n32), blk):
        nb = n32[k:k + blk]
        dist, t = buf[: len(nb)], tmp[: len(nb)]
        np.multiply(nb[:, :1], sx, out=dist)
        np.multiply(nb[:, 1:2], sy, out=t)
        dist += t
        np.multiply(nb[:, 2:3], sz, out=t)
        dist += t
        dist -= d32[k:k + blk, None]
        np.abs(dist, out=dist)
        flags = inl[: len(nb)]
        counts[k:k + blk] = count_rows(np.less(dist, threshold_mm, out=flags))
    return counts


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
    # (a finite sum has no NaN or inf among its terms: the rows' finite mask only where it is not)
    if not np.isfinite(P.sum()):
        finite = np.isfinite(P[:, 0]) & np.isfinite(P[:, 1]) & np.isfinite(P[:, 2])
        if not finite.all():
            P = P[finite]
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
        sub = P if len(P) <= 5000 else P[rng.choice(len(P), 5000, replace=False)]
        # float32 about the sample's first point: ~1e-5 mm on part-sized offsets, for choosing a hypothesis.
        o = sub[0]
        sx, sy, sz = (np.ascontiguousarray(sub[:, k] - o[k], dtype=np.float32) for k in range(3))
        n32 = normals.astype(np.float32)
        d32 = (ds - normals @ o).astype(np.float32)
        # Preemptive scoring: every hypothesis on a strided tenth of the sample (~500 points), the
        # _PREEMPT best of them on all of it (a hypothesis' count on 500 points tells the good ones from
        # the bad; among the good, the whole sample chooses; the refinement below then settles on the
        # inliers' own plane).
        st = max(1, len(sx) // 500)
        counts = _count_inliers(n32, d32, *(np.ascontiguousarray(c[::st]) for c in (sx, sy, sz)), threshold_mm)
        if st > 1 and len(n32) > _PREEMPT:
            keep = np.argsort(-counts, kind="stable")[:_PREEMPT]  # (ties: the first hypothesis, as argmax)
            keep.sort()
            best = int(keep[np.argmax(_count_inliers(n32[keep], d32[keep], sx, sy, sz, threshold_mm))])
        else:
            best = int(np.argmax(counts))
        n, d = normals[best], float(ds[best])
        # Refine on a subsample (20 k points: as good for the estimate, much cheaper), then label all points.
        ref = P if len(P) <= 20000 else P[rng.choice(len(P), 20000, replace=False)]
        prev = None
        for _ in range(3):
            mask = np.abs(ref @ n - d) < threshold_mm
            if mask.sum() < 3:
                raise EstimationError("plane RANSAC: fewer than 3 inliers")
            if prev is not None and np.array_equal(mask, prev):
                break  # the same inliers give the same plane again: the rounds left change nothing
            n, d = _tls_plane(ref[mask])
            prev = mask
        mask = np.abs(P @ n - d) < threshold_mm
    else:
        raise ValueError(f"method must be 'lsq' or 'ransac', got {method!r}")
    if toward is not None:
        if np.asarray(toward, float) @ n < d:
            n, d = -n, -d
    elif n[2] > 0:
        n, d = -n, -d
    res = P @ n - d
    if method != "lsq":
        res = res[mask]
    return Plane(normal=n, d_mm=d, rms_mm=float(np.sqrt(np.mean(res**2))), n_inliers=int(mask.sum()),
                 inlier_mask=mask)


class PlaneFrame:
    """2-D coordinates (mm) in a plane: ``X = origin + a * u + b * v``.

    ``u`` is the reference axis (default the cloud's x axis) projected onto the plane, ``v = n x u``.
    """

    def __init__(self, plane: Plane, origin_hint_mm=None, ref_axis=(1.0, 0.0, 0.0)):
        n = np.asarray(plane.normal, float)
        n = n / np.linalg.norm(n)
        hint = np.zeros(3) if origin_hint_mm is None else np.asarray(origin_hint_mm, float)
        self.normal = n
        self.origin = hint - (hint @ n - plane.d_mm) * n
        u = np.asarray(ref_axis, float)
        u = u - (u @ n) * n
        if np.linalg.norm(u) < 1e-6:
            u = np.array([0.0, 1.0, 0.0]) - n[1] * n
        self.u = u / np.linalg.norm(u)
        self.v = np.cross(n, self.u)
        self.plane = plane

    def to_2d(self, points_mm) -> np.ndarray:
        P = np.asarray(points_mm, float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 16:
            q = P - self.origin
            return np.column_stack([q @ self.u, q @ self.v])
        # (the difference column by column and the two columns written in place: the values of
        # ``P - origin`` and np.column_stack, whose broadcast along rows of three and wrapper cost more
        # on more than a few points)
        q = np.empty(P.shape)
        for k in range(3):
            np.subtract(P[:, k], self.origin[k], out=q[:, k])
        out = np.empty((len(P), 2))
        out[:, 0], out[:, 1] = q @ self.u, q @ self.v
        return out

    def to_3d(self, ab_mm) -> np.ndarray:
        ab = np.asarray(ab_mm, float).reshape(-1, 2)
        if len(ab) < 16:
            return self.origin + ab[:, :1] * self.u + ab[:, 1:2] * self.v
        # column by column: the values of the expression above, whose broadcasts along rows of three
        # cost 1.4 - 3x more on the few hundred to few thousand points of a ROI
        a, b = ab[:, 0], ab[:, 1]
        out = np.empty((len(ab), 3))
        for k in range(3):
            out[:, k] = self.origin[k] + a * self.u[k] + b * self.v[k]
        return out

    def direction_to_3d(self, dir_ab) -> np.ndarray:
        d = np.asarray(dir_ab, float).reshape(-1, 2)
        out = d[:, :1] * self.u + d[:, 1:2] * self.v
        return out / np.linalg.norm(out, axis=1, keepdims=True)
