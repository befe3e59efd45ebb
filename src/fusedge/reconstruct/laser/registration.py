"""Registration of laser-scan views into the first view's platform frame (the paper's section II.C).

1. :func:`rotate_nominal` -- rotate a view clockwise about the platform normal by the angle the
   object was turned (the paper's eq. (3); no translation).
2. :func:`left_bottom_corner` -- the paper's 3-step rule for the left-bottom corner on the object's
   surface; the coarse alignment translates the view so that its corner meets view 0's.
3. :func:`icp` -- fine registration, point-to-point with Horn's unit-quaternion closed form
   (:func:`fusedge.geometry.transforms.horn_quaternion`, as Besl and McKay) or point-to-plane
   (linearised, small-angle least squares); trimmed so that parts seen in one view only do not pull.

All points are (N, 3) mm in a platform frame (z = height above the platform).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from fusedge.errors import EstimationError, ShapeError
from fusedge.geometry.icp import ICP_METHODS_3D as ICP_METHODS, ICPResult, REFINE_METHODS_LASER
from fusedge.geometry.stats import robust_scale
from fusedge.geometry.transforms import apply_transform, horn_quaternion
from fusedge.reconstruct.laser.outline import spread_over_scan_step, stripe_runs, top_face_samples

#: The final refinements :func:`register_views` offers: none, the two ICP methods, and "auto"
#: (point-to-plane where the views' sloped faces fix the in-plane pose: :func:`slope_information`).
REFINE_METHODS = REFINE_METHODS_LASER

#: ECC runs in chunks of this many iterations and stops when a chunk moves the warp by less than
#: ``ECC_SETTLED_PX`` (at most ``ECC_MAX_ITER`` in all): on some views the finest level creeps by
#: less than 1e-4 px per iteration up to any cap, which an epsilon on the increment does not stop
#: (measured: one view 8.8 s of a scan's 9.4 s in ECC at 200 iterations; in chunks the poses of
#: 7 benchmark scans agree with 200 iterations to 1e-4 deg / 1e-4 mm).
ECC_CHUNK = 10
ECC_SETTLED_PX = 0.01
ECC_MAX_ITER = 200


def _ecc(template, image, mask_t, mask_i, warp, motion):
    """``cv2.findTransformECCWithMask`` (Gaussian 3) in chunks of ``ECC_CHUNK`` iterations until
    the warp settles (see ``ECC_SETTLED_PX``): the 2x3 float32 warp."""
    import cv2

    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, ECC_CHUNK, 1e-7)
    W = np.asarray(warp, dtype=np.float32)
    h, w = template.shape
    corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], dtype=np.float64)
    for _ in range(max(1, ECC_MAX_ITER // ECC_CHUNK)):
        _, W1 = cv2.findTransformECCWithMask(template, image, mask_t, mask_i, W.copy(), motion, crit, 3)
        moved = float(np.abs(corners @ (W1.astype(np.float64) - W.astype(np.float64)).T).max())
        W = W1
        if moved < ECC_SETTLED_PX:
            break
    return W


def _pts(a, name="points_mm") -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ShapeError(f"`{name}` must have shape (N, 3), got {a.shape}")
    return a


def rotation_z(angle_deg: float) -> np.ndarray:
    """4x4 anticlockwise rotation about the platform normal (z) by ``angle_deg``."""
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def rotate_nominal(points_mm, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's eq. (3): rotate a view *clockwise* by the angle the object was turned.

    Returns (rotated points (N, 3), the 4x4 transform used, ``R_theta`` with t = 0)."""
    P = _pts(points_mm)
    T = rotation_z(-angle_deg)
    return apply_transform(T, P) if len(P) else P.copy(), T


def left_bottom_corner(points_mm, *, z_threshold_mm: float, order: str = "diagonal") -> np.ndarray:
    """The paper's 3-step rule.

    Step 1: the first point with z above the threshold is the corner; step 2: a later point above the
    threshold replaces it if both its x and y are <= the corner's; step 3: repeat to the end.

    The rule's result depends on the order the points are visited in: on a rectangle turned by a
    few degrees every point of its lower or left edge is "left-bottom" by step 2, so visiting in scan
    order (``order="scan"``, the points as given) may stop anywhere on that edge.  The default
    ``order="diagonal"`` visits the points by increasing ``x + y``, which makes the rule return the
    corner of a rectangle turned by less than 45 degrees (the first point visited can then never
    be replaced).

    Returns
    -------
    ndarray (3,)
    """
    P = _pts(points_mm)
    idx = np.flatnonzero(P[:, 2] > z_threshold_mm)
    if idx.size == 0:
        raise EstimationError(f"no point above the corner threshold {z_threshold_mm:g} mm")
    Q = P[idx]
    if order == "diagonal":
        Q = Q[np.argsort(Q[:, 0] + Q[:, 1], kind="stable")]
    elif order != "scan":
        raise ShapeError(f"unknown corner order {order!r}; choose diagonal or scan")
    i = 0
    # Each pass jumps to the next point that satisfies step 2 (vectorised search).
    while True:
        cand = np.flatnonzero((Q[i + 1:, 0] <= Q[i, 0]) & (Q[i + 1:, 1] <= Q[i, 1]))
        if cand.size == 0:
            return Q[i].copy()
        i = i + 1 + int(cand[0])


def voxel_downsample(points_mm, voxel_mm: float) -> np.ndarray:
    """Centroid of the points in each cubic voxel of side ``voxel_mm``: (M, 3)."""
    P = _pts(points_mm)
    if voxel_mm <= 0 or len(P) == 0:
        return P.copy()
    key = np.floor(P / voxel_mm).astype(np.int64)
    # one integer per voxel, in the lexicographic order of (i, j, k): np.unique on it groups and
    # orders the voxels as np.unique(key, axis=0) does, several times faster
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    _, inv, cnt = np.unique((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2], return_inverse=True,
                            return_counts=True)
    inv = inv.ravel()
    out = np.zeros((len(cnt), 3))
    np.add.at(out, inv, P)
    return out / cnt[:, None]


def surface_samples(points_mm, *, pitch_mm: float = 0.7, support_mm: float = 3.0) -> np.ndarray:
    """Resample a view's 2.5-D surface on a regular xy grid: (M, 3).

    A laser scan samples the surface densely along each stripe but only every scan step across
    the stripes, and the stripes of two views turned by 90 degrees cross each other: nearest
    neighbours between such line sets are biased by the stripe spacing.  Resampling both views on
    a grid (median height per cell, linear interpolation on a Delaunay triangulation, no further than
    ``support_mm`` from data) gives ICP surfaces sampled alike in every direction.
    """
    from scipy import ndimage
    from scipy.interpolate import griddata

    P = _pts(points_mm)
    if len(P) < 10:
        return P.copy()
    lo = np.floor(P[:, :2].min(0) / pitch_mm) * pitch_mm
    ij = np.rint((P[:, :2] - lo) / pitch_mm).astype(np.int64)
    w, h = ij.max(0) + 1
    flat = ij[:, 1] * w + ij[:, 0]
    order = np.lexsort((P[:, 2], flat))
    fs, zs = flat[order], P[order, 2]
    cells, start, counts = np.unique(fs, return_index=True, return_counts=True)
    med = zs[start + (counts - 1) // 2]
    r, c = np.divmod(cells, w)
    occ = np.zeros((h, w), dtype=bool)
    occ[r, c] = True
    near = ndimage.distance_transform_edt(~occ) * pitch_mm <= support_mm
    rr, cc = np.nonzero(near)
    xy = lo + np.column_stack([cc, rr]) * pitch_mm
    z = griddata(lo + np.column_stack([c, r]) * pitch_mm, med, xy, method="linear")
    ok = np.isfinite(z)
    return np.column_stack([xy[ok], z[ok]])


def estimate_normals(points_mm, *, k: int = 12, tree: cKDTree | None = None) -> np.ndarray:
    """Unit normals (N, 3) by PCA of the k nearest neighbours, oriented toward +z."""
    P = _pts(points_mm)
    tree = cKDTree(P) if tree is None else tree
    k = min(k, len(P))
    _, nn = tree.query(P, k=k)
    return _pca_normals(P[nn])


def _pca_normals(G: np.ndarray) -> np.ndarray:
    """(N, 3) unit normals (toward +z) of the neighbourhoods ``G`` (N, k, 3) by PCA."""
    Q = G - G.mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", Q, Q)
    _, v = np.linalg.eigh(C)
    n = v[:, :, 0]
    n[n[:, 2] < 0] *= -1
    return n


#: Point-to-plane ICP pairs only points inside a face (:func:`inner_surface`): not on the border of
#: a view's cloud -- the centroid of a point's ``BORDER_K`` nearest neighbours, in its tangent plane,
#: farther than ``BORDER_SHIFT`` of their mean distance (a view's partner there lies beyond the
#: overlap, and the stripe ends there carry the end's own error) -- and not at a crease: the
#: smallest share of the variance of its ``CREASE_K`` neighbours at most ``CREASE_MAX_VARIATION``
#: (a thick sheet's band wraps round a chamfer's edges: its points there lay 0.1-0.4 mm off the
#: faces, the same way in every view, which ICP read as a shift along the scan; independent
#: renderer, chamfered part seed 9: view 2 0.153 -> 0.074 mm).
BORDER_K, BORDER_SHIFT = 16, 0.35
CREASE_K, CREASE_MAX_VARIATION = 24, 0.01
#: Point-to-plane ICP's gate on the distance along the target's normal ends here (mm).
PLANE_MIN_GATE_MM = 0.25


def inner_surface(points_mm, *, tree: cKDTree | None = None, k_normals: int = 12) -> np.ndarray:
    """(N,) bool: the points inside a face, off the cloud's border and off creases (see
    ``BORDER_*`` and ``CREASE_*``); the normals from the ``k_normals`` nearest neighbours."""
    P = _pts(points_mm)
    k = min(max(BORDER_K, CREASE_K, k_normals), len(P))
    if k < 4:
        return np.ones(len(P), dtype=bool)
    tree = cKDTree(P) if tree is None else tree
    d, nn = tree.query(P, k=k)
    G = P[nn]
    n = _pca_normals(G[:, :min(k_normals, k)])
    kb = min(BORDER_K, k)
    off = G[:, :kb].mean(axis=1) - P
    off -= np.einsum("ij,ij->i", off, n)[:, None] * n
    border = np.linalg.norm(off, axis=1) > BORDER_SHIFT * d[:, 1:kb].mean(axis=1)
    Q = G[:, :min(CREASE_K, k)]
    Q = Q - Q.mean(axis=1, keepdims=True)
    w = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", Q, Q))
    crease = w[:, 0] > CREASE_MAX_VARIATION * w.sum(axis=1)
    return ~border & ~crease


def _point_to_plane_step(s: np.ndarray, d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Linearised point-to-plane update (small rotation): 4x4 that moves s toward d's planes."""
    A = np.column_stack([np.cross(s, n), n])  # (N, 6): [rx ry rz tx ty tz]
    b = ((d - s) * n).sum(axis=1)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    w, t = x[:3], x[3:]
    th = np.linalg.norm(w)
    if th > 1e-15:
        k = w / th
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
    else:
        R = np.eye(3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def icp(source_mm, target_mm, *, init: np.ndarray | None = None, method: str = "point_to_point",
        max_iter: int = 150, max_dist_mm: float = 5.0, trim_fraction: float = 0.85,
        min_dist_mm: float = 1.0, tol_rot_deg: float = 1e-4, tol_trans_mm: float = 1e-4,
        target_normals: np.ndarray | None = None, min_plane_dist_mm: float = PLANE_MIN_GATE_MM,
        target_inner: np.ndarray | None = None) -> ICPResult:
    """Trimmed ICP of ``source_mm`` onto ``target_mm``.

    Every iteration pairs each transformed source point with its nearest target point (cKDTree),
    keeps the pairs closer than a distance gate and, of those, the ``trim_fraction`` closest (overlap
    trimming: parts seen by one view only find no close partner and are dropped), then solves for the
    increment -- Horn's quaternions (point-to-point) or the linearised point-to-plane system.
    The gate starts at ``max_dist_mm`` and is halved each time ICP has converged at the current gate,
    down to ``min_dist_mm`` (a gate that followed the median pair distance would collapse on the
    flat faces, which fit at once, and drop the rims that fix the sliding directions).

    Point-to-plane pairs each source point with its nearest target point within ``max_dist_mm``
    and gates the pair by its distance along the target's normal (what it minimises), halved from
    ``max_dist_mm`` down to ``min_plane_dist_mm``: a Euclidean gate of 0.5 mm, less than the stripe
    spacing across a chamfer, kept the pairs whose stripes happened to lie close and slid a view
    along the chamfers (independent renderer, chamfered part seed 6: 0.8 mm of 1.5 mm per pass);
    and it pairs only points inside a face of both clouds (:func:`inner_surface`).

    Parameters
    ----------
    source_mm, target_mm : ndarray (N, 3), (M, 3)
    init : ndarray (4, 4), optional
        Initial source-to-target transform.
    method : {"point_to_point", "point_to_plane"}
    target_normals : ndarray (M, 3), optional
        For point-to-plane; estimated by PCA if absent.
    target_inner : ndarray (M,) bool, optional
        For point-to-plane: the target's :func:`inner_surface`, if already known (one target, many
        sources); found here if absent.

    Returns
    -------
    ICPResult
    """
    if method not in ICP_METHODS:
        raise ShapeError(f"unknown ICP method {method!r}; choose one of {', '.join(ICP_METHODS)}")
    S = _pts(source_mm, "source_mm")
    D = _pts(target_mm, "target_mm")
    if len(S) < 6 or len(D) < 6:
        raise EstimationError(f"ICP needs at least 6 points in each cloud (got {len(S)} and {len(D)})")
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    tree = cKDTree(D)
    normals = None
    plane = method == "point_to_plane"
    gate, floor = float(max_dist_mm), float(min_dist_mm)
    if plane:
        normals = estimate_normals(D, tree=tree) if target_normals is None else np.asarray(target_normals)
        inner_t = inner_surface(D, tree=tree) if target_inner is None else np.asarray(target_inner, dtype=bool)
        inner_s = inner_surface(S)
        floor = min(float(min_plane_dist_mm), gate)
    converged = False
    rms, n_pairs, it = np.inf, 0, 0
    for it in range(1, max_iter + 1):
        Sx = apply_transform(T, S)
        dist, nn = tree.query(Sx, distance_upper_bound=max_dist_mm if plane else gate)
        ok = np.isfinite(dist)
        if plane:
            ok &= inner_s
            ok[ok] &= inner_t[nn[ok]]
            sel = np.flatnonzero(ok)
            score = np.abs(np.einsum("ij,ij->i", Sx[sel] - D[nn[sel]], normals[nn[sel]]))
            sel, score = sel[score <= gate], score[score <= gate]
        else:
            sel = np.flatnonzero(ok)
            score = dist[sel]
        if sel.size < 6:
            raise EstimationError(f"ICP lost the overlap: only {int(sel.size)} pairs within {gate:.3g} mm")
        if trim_fraction < 1.0:
            m = max(6, int(np.ceil(trim_fraction * sel.size)))
            sel = sel[np.argpartition(score, m - 1)[:m]]
        s, d = Sx[sel], D[nn[sel]]
        if method == "point_to_point":
            R, t = horn_quaternion(s, d)
            dT = np.eye(4)
            dT[:3, :3], dT[:3, 3] = R, t
        else:
            c = s.mean(axis=0)  # linearise about the centroid for conditioning
            dT0 = _point_to_plane_step(s - c, d - c, normals[nn[sel]])
            C1, C2 = np.eye(4), np.eye(4)
            C1[:3, 3], C2[:3, 3] = -c, c
            dT = C2 @ dT0 @ C1
        T = dT @ T
        rms = float(np.sqrt(np.mean(dist[sel] ** 2)))
        n_pairs = int(sel.size)
        ang = np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1)))
        if ang < tol_rot_deg and np.linalg.norm(dT[:3, 3]) < tol_trans_mm:
            if gate <= floor:
                converged = True
                break
            gate = max(floor, 0.5 * gate)
    Sx = apply_transform(T, S)
    dist, _ = tree.query(Sx, distance_upper_bound=max_dist_mm if plane else gate)
    ok = np.isfinite(dist)
    return ICPResult(T_dst_src=T, rms=rms, unit="mm", iterations=it, converged=converged, n_matched=n_pairs,
                     inlier_fraction=float(ok.mean()))


def registration_rms(source_mm, target_mm, *, max_dist_mm: float = 1.0, voxel_mm: float = 0.5,
                     k: int = 12) -> tuple[float, float]:
    """How well a registered view lies on another: point-to-plane RMS over the overlap.

    Both views voxel-downsampled (``voxel_mm``); every source point paired with its nearest
    target point within ``max_dist_mm`` (farther: not in the overlap); the distance is along the
    target's local normal (PCA of its ``k`` neighbours), so the stripe spacing (point-to-point
    distances of ~0.4 mm between two stripe sets that cross) does not count, a misfit does.
    (:func:`fit_to` prepares the target once for several views.)

    Returns
    -------
    (rms_mm, overlap_fraction)
    """
    return fit_to(target_mm, max_dist_mm=max_dist_mm, voxel_mm=voxel_mm, k=k)(source_mm)


def fit_to(target_mm, *, max_dist_mm: float = 1.0, voxel_mm: float = 0.5, k: int = 12,
           normals: np.ndarray | None = None):
    """``source_mm -> (rms_mm, overlap_fraction)`` against one target (see :func:`registration_rms`).
    ``normals``: those of the target voxel-downsampled (:func:`estimate_normals` with ``k``) where
    the caller has them (:attr:`ViewRegistration.target_normals`), else estimated here."""
    D = voxel_downsample(_pts(target_mm, "target_mm"), voxel_mm)
    tree = cKDTree(D) if len(D) >= k else None
    if tree is not None and normals is not None and len(normals) != len(D):
        raise ShapeError(f"`normals` has {len(normals)} rows for {len(D)} downsampled target points")
    n = None if tree is None else (estimate_normals(D, k=k, tree=tree) if normals is None else normals)

    def fit(source_mm) -> tuple[float, float]:
        S = voxel_downsample(_pts(source_mm, "source_mm"), voxel_mm)
        if len(S) == 0 or tree is None:
            return float("nan"), 0.0
        dist, nn = tree.query(S, distance_upper_bound=max_dist_mm)
        ok = np.isfinite(dist)
        if not ok.any():
            return float("nan"), 0.0
        r = np.einsum("ij,ij->i", S[ok] - D[nn[ok]], n[nn[ok]])
        return float(np.sqrt(np.mean(r * r))), float(ok.mean())

    return fit


#: The main top face is the highest horizontal plane whose area is at least this share of the
#: largest plane's (:func:`top_face`): a boss, a step or a rib standing above the top face covers
#: far less (the independent renderer's boss: ~6 % of the top face; its 99th height percentile,
#: which the alignment used before, was the boss disk's and the views came out 28-55 deg off).
TOP_MIN_SHARE_OF_LARGEST = 0.5
#: The top face (with whatever stands on it) must cover at least this share of the part's
#: footprint (both outlines filled, stripe gaps closed) to be trusted as the face that fixes the
#: views' planar pose (the renderer's chamfered top: ~0.6; a boss disk alone: ~0.04).
TOP_MIN_FOOTPRINT_SHARE = 0.3
#: The top face's points are those within this many standard deviations of its level (the
#: height noise of its points, a robust estimate), clipped to ``TOP_BAND_MM``: where the top
#: face meets a chamfer or a ramp the stripe runs on down the slope, so the band's edge is the
#: top face's outline only if the band is tight -- a slope that one view lights and another
#: (grazing) does not is cut at the band's depth in one and at the crease in the other
#: (independent chamfered scans, band 1.5 mm below the top: views 0.5-1.6 mm off; 0.2 mm: 0.03-0.2 mm).
TOP_BAND_SIGMAS = 5.0
#: A horizontal plane's cells lie within this (robust standard deviation) of its level; a gentle
#: slope (a cone, a ramp) fills the whole +-``plane_tol_mm`` window evenly (0.29 mm) and is no plane.
PLANE_MAX_SPREAD_MM = 0.15
TOP_BAND_MM = (0.15, 1.5)


@dataclass(frozen=True)
class TopFace:
    """The main top face of a view (:func:`top_face`).

    Attributes
    ----------
    level_mm : float
        Its height (median of its cells).
    area_mm2 : float
        Its area (cells within ``plane_tol_mm`` of the level).
    noise_mm : float
        The robust standard deviation of its points' heights about the level.
    band_mm : float
        The top face's points are those higher than ``level_mm - band_mm`` (``TOP_BAND_SIGMAS``
        times ``noise_mm``, within ``TOP_BAND_MM``).
    footprint_share : float
        The area inside its outline (its cells and everything above it, holes filled) over the
        area inside the part's outline (every object point).
    plane_share : float
        The same for the plane alone (its cells, holes filled), without what stands on it.
    planes : list of (level_mm, area_mm2)
        The horizontal planes found, largest first.
    verified : bool
        ``footprint_share`` and ``plane_share`` both at least
        ``TOP_MIN_FOOTPRINT_SHARE`` (a top face that is not horizontal -- the paper2009
        calibration's orthographic frame tilts it -- spreads over many heights: its plane is small).
    """

    level_mm: float
    area_mm2: float
    noise_mm: float
    band_mm: float
    footprint_share: float
    plane_share: float
    planes: list
    verified: bool

    def to_dict(self) -> dict:
        return {"level_mm": self.level_mm, "area_mm2": self.area_mm2, "noise_mm": self.noise_mm,
                "band_mm": self.band_mm, "footprint_share": self.footprint_share, "plane_share": self.plane_share,
                "planes_mm_mm2": [[float(z), float(a)] for z, a in self.planes], "verified": self.verified}


def top_face(points_mm, *, cell_mm: float = 1.0, bin_mm: float = 0.25, plane_tol_mm: float = 0.5,
             max_planes: int = 8, min_plane_share: float = 0.02, fill_mm: float = 3.0) -> TopFace:
    """The main top face of a view's object points (platform removed), by area, not by percentile.

    The points are gridded on ``cell_mm`` cells (the median height of each); the histogram of the
    cells' heights (bins of ``bin_mm``) has one peak per horizontal face.  Planes are taken peak by
    peak (the cells within ``plane_tol_mm`` of the largest remaining peak; their median is the
    level) while they hold at least ``min_plane_share`` of the cells (a window whose heights spread
    more than ``PLANE_MAX_SPREAD_MM``, a slope, is left out); the main top face is the
    highest plane with at least ``TOP_MIN_SHARE_OF_LARGEST`` of the largest plane's area, so that a
    boss, a step or a ramp (whose heights spread over many bins) does not become "the top".  It is
    verified against the part's outline: the area inside the outline of the top face and of what
    stands on it (cells above ``level - plane_tol_mm``) over the area inside the outline of all cells,
    both with stripe gaps closed over ``fill_mm`` and holes filled, at least
    ``TOP_MIN_FOOTPRINT_SHARE``.

    Returns
    -------
    TopFace
    """
    import cv2
    from scipy import ndimage

    P = _pts(points_mm)
    if len(P) == 0:
        raise EstimationError("no object points: no top face")
    ij = np.floor((P[:, :2] - P[:, :2].min(0)) / cell_mm).astype(np.int64)
    w, h = ij.max(0) + 1
    flat = ij[:, 1] * w + ij[:, 0]
    order = np.lexsort((P[:, 2], flat))
    fs, zs = flat[order], P[order, 2]
    cells, start, counts = np.unique(fs, return_index=True, return_counts=True)
    zc = zs[start + (counts - 1) // 2]  # median height of each cell
    free = np.ones(len(zc), dtype=bool)
    edges = np.arange(np.floor(zc.min() / bin_mm) * bin_mm, zc.max() + 2 * bin_mm, bin_mm)
    planes = []
    for _ in range(len(edges)):  # (every window taken leaves at least one bin empty)
        if len(planes) == max_planes:
            break
        hist, _ = np.histogram(zc[free], bins=edges)
        if hist.sum() == 0:
            break
        b = int(np.argmax(np.convolve(hist, np.ones(3), mode="same")))  # a face's heights straddle bins
        near = free & (np.abs(zc - (edges[b] + 0.5 * bin_mm)) <= plane_tol_mm)
        if near.sum() < max(3, min_plane_share * len(zc)):
            break
        level = float(np.median(zc[near]))
        near = free & (np.abs(zc - level) <= plane_tol_mm)
        free &= ~near
        if robust_scale(zc[near] - level) > PLANE_MAX_SPREAD_MM:
            continue  # a slope's heights (spread over the whole window), not a plane's
        planes.append((level, float(near.sum()) * cell_mm ** 2))
    if not planes:
        raise EstimationError("no horizontal face in the object points: no top face")
    largest = max(a for _, a in planes)
    level, area = max((p for p in planes if p[1] >= TOP_MIN_SHARE_OF_LARGEST * largest), key=lambda p: p[0])
    r = max(1, int(np.ceil(fill_mm / cell_mm / 2)))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disk = (xx * xx + yy * yy <= r * r).astype(np.uint8)
    pad = r + 1

    def filled(sel):
        occ = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.uint8)
        rr, cc = np.divmod(cells[sel], w)
        occ[rr + pad, cc + pad] = 1
        closed = cv2.morphologyEx(occ, cv2.MORPH_CLOSE, disk, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return ndimage.binary_fill_holes(closed)

    foot = max(1.0, float(filled(np.ones(len(zc), bool)).sum()))
    share = float(filled(zc > level - plane_tol_mm).sum()) / foot
    plane_share = float(filled(np.abs(zc - level) <= plane_tol_mm).sum()) / foot
    verified = min(share, plane_share) >= TOP_MIN_FOOTPRINT_SHARE
    planes.sort(key=lambda p: -p[1])
    r = P[np.abs(P[:, 2] - level) <= plane_tol_mm, 2] - level
    noise = robust_scale(r - np.median(r)) if r.size else 0.0
    band = float(np.clip(TOP_BAND_SIGMAS * noise, *TOP_BAND_MM))
    return TopFace(level, area, noise, band, share, plane_share, planes, verified)


#: How far below the top face a stripe's points may droop where the stripe ends at a rim (the
#: stripe's last points, partly over the edge, triangulate low) and still count as the top face's.
TOP_DROOP_MM = 1.5


def top_face_mask(points_mm, top: TopFace, frame_ids=None, direction_xy=None, *, droop_mm: float = TOP_DROOP_MM,
                  gap_mm: float = 1.0) -> np.ndarray:
    """Which of a view's points are its top face's, and what stands on it: (N,) bool.

    The points within ``top.band_mm`` of the level or above it, and -- stripe by stripe (with the
    frame of every point and the scan direction) -- the runs of points between the band and
    ``droop_mm`` below it that end the stripe or lie between top-face points: the last points of a
    stripe that ends at a rim triangulate low (they are the rim's), while a stripe that runs on
    down a chamfer or a ramp (its points go on below ``droop_mm``, no gap wider than ``gap_mm``
    along the stripe) leaves the top face at the band, where every view sees the same outline
    whether it lights the slope or not.  Without frames: the band only.  A top face that is not
    verified (:attr:`TopFace.verified`) has no level to trust: the points higher than the 99th
    height percentile less ``droop_mm``, as before the top face was found by area.
    """
    P = _pts(points_mm)
    if not top.verified:
        return P[:, 2] > (float(np.percentile(P[:, 2], 99.0)) if len(P) else 0.0) - droop_mm
    d = top.level_mm - P[:, 2]
    cls = np.where(d <= top.band_mm, 0, np.where(d < droop_mm, 1, 2))  # 0 top, 1 droop?, 2 off the face
    if frame_ids is None or direction_xy is None or len(P) == 0:
        return cls == 0
    o, brk, _ = stripe_runs(P, np.asarray(frame_ids), direction_xy, gap_mm)
    c = cls[o]
    seg = np.cumsum(np.r_[True, brk])
    change = np.r_[True, (c[1:] != c[:-1]) | (seg[1:] != seg[:-1])]
    starts = np.flatnonzero(change)
    ends = np.r_[starts[1:], len(c)] - 1
    rc = c[starts]
    prev, nxt = starts - 1, ends + 1
    low_before = (prev >= 0) & (seg[np.maximum(prev, 0)] == seg[starts]) & (c[np.maximum(prev, 0)] == 2)
    nxt_c = np.minimum(nxt, len(c) - 1)
    low_after = (nxt < len(c)) & (seg[nxt_c] == seg[starts]) & (c[nxt_c] == 2)
    keep_run = (rc == 0) | ((rc == 1) & ~low_before & ~low_after)
    keep = np.empty(len(P), dtype=bool)
    keep[o] = keep_run[np.cumsum(change) - 1]
    return keep


def _height_image(points_mm: np.ndarray, origin: np.ndarray, pitch: float, shape: tuple[int, int],
                  fill_mm: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Height image (float32) of object points on a grid and its validity mask (uint8).

    Cell maximum of the heights; gaps narrower than ``fill_mm`` (between stripes) are closed with
    the nearest measured height (a morphological closing, which does not grow the outline); off
    the object the platform (0) is known; holes enclosed by the object (laser or camera shadows in
    pockets) are unknown and masked out."""
    import cv2

    h, w = shape
    # (per coordinate: the same values as np.rint((points_mm[:, :2] - origin) / pitch), contiguous)
    ix, iy = (np.rint(np.divide(points_mm[:, k] - origin[k], pitch)).astype(np.int64) for k in (0, 1))
    # (unsigned: a negative index is out of range too)
    ok = (ix.view(np.uint64) < w) & (iy.view(np.uint64) < h)
    cell = iy * w + ix
    z = points_mm[:, 2]
    if not ok.all():  # (the grids of align_height_images hold every point: no copies then)
        cell, z = cell[ok], z[ok]
    # the cell maximum (np.maximum.at's, ~2.5x faster): the runs of consecutive points in one cell
    # (a stripe's neighbours) reduced first, then the runs' cells sorted and reduced again
    img = np.full(h * w, -np.inf)
    if cell.size:
        r0 = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
        cell, z = cell[r0], np.maximum.reduceat(z, r0)
        o = np.argsort(cell, kind="stable")
        cell = cell[o]
        r1 = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
        img[cell[r1]] = np.maximum.reduceat(z[o], r1)
    img = img.reshape(h, w)
    occ = np.isfinite(img)
    if not occ.any():
        return np.zeros((h, w), dtype=np.float32), np.ones((h, w), dtype=np.uint8)
    r = max(1, int(np.ceil(fill_mm / pitch / 2)))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disk = (xx * xx + yy * yy <= r * r).astype(np.uint8)
    # closing (OpenCV: the same result as scipy.ndimage.binary_closing with border 0, ~20x faster)
    closed = cv2.morphologyEx(occ.astype(np.uint8), cv2.MORPH_CLOSE, disk, borderType=cv2.BORDER_CONSTANT,
                              borderValue=0)
    # holes: what a flood from the border does not reach
    reach = np.pad(closed, 1)
    cv2.floodFill(reach, None, (0, 0), 2)
    holes = reach[1:-1, 1:-1] == 0
    closed = closed.astype(bool)
    z = img[occ]
    if z.min() == z.max():  # one height (the top face): the nearest measured height is that one
        out = np.where(closed, z[0], 0.0)
    else:
        from scipy import ndimage

        _, idx = ndimage.distance_transform_edt(~occ, return_indices=True)
        out = np.where(closed, img[tuple(idx)], 0.0)
    return out.astype(np.float32), (~holes).astype(np.uint8)


def top_samples(points_mm, frames, step, T, *, top_band_mm: str | None = "auto", top: TopFace | None = None,
                pitch_mm: float = 0.25, mask: np.ndarray | None = None) -> tuple:
    """A view's top face as :func:`align_height_images` correlates it: (samples (M, 3) moved by ``T``
    with z = 1, the cells the outline model cannot tell (K, 2) and the gaps it can only guess
    (G, 2), both xy mm moved by ``T``, the mask of the view's points used (N,) bool or None).

    Each stripe stands for the surface half-way to its neighbours: every point is spread over one
    scan step along the scan direction (in its own view), so that an edge running along the stripes
    sits, on average, where it is instead of at the last stripe that hit it -- or, with the frame of
    every point known, the top face's outline between the stripes is modelled
    (:func:`fusedge.reconstruct.laser.outline.top_face_samples`).  ``top``: the main top face to use
    (default the view's own, :func:`top_face`); ``mask``: the view's :func:`top_face_mask` when the
    caller has it (the same one this would compute)."""
    P = points_mm
    none = np.zeros((0, 2))
    if top_band_mm is None:
        return apply_transform(T, spread_over_scan_step(P, step, pitch_mm)), none, none, None
    if mask is None:
        mask = top_face_mask(P, top_face(P) if top is None else top, frames, None if step is None else step[0])
    m = mask
    if frames is not None and step is not None:
        xy, unknown, guessed = top_face_samples(P[m], np.asarray(frames)[m], step[0], pitch_mm=pitch_mm)
        Q = np.column_stack([xy, np.zeros(len(xy))])
        unknown = unknown @ T[:2, :2].T + T[:2, 3]
        guessed = guessed @ T[:2, :2].T + T[:2, 3]
    else:
        Q, unknown, guessed = spread_over_scan_step(P[m], step, pitch_mm), none, none
    Q = apply_transform(T, Q)
    # Only the top face: nothing can hide it from the laser or the camera, so its outline (the
    # part's outline and its pockets' rims) is the same in every view, unlike walls and floors.
    Q[:, 2] = 1.0
    return Q, unknown, guessed, mask


def align_height_images(source_mm, target_mm, *, init: np.ndarray | None = None, pitch_mm: float = 0.25,
                        margin_mm: float = 20.0, levels=(2.0, 1.0, 0.5, 0.25),
                        top_band_mm: str | None = "auto", top0: TopFace | None = None,
                        source_scan_step=None, target_scan_step=None, source_frames=None, target_frames=None,
                        target_top: tuple | None = None, source_top_mask: np.ndarray | None = None) -> np.ndarray:
    """Planar (rotation about z + translation in xy) pre-alignment of two 2.5-D views by maximising the
    correlation of their height images (``cv2.findTransformECC``, Euclidean motion, coarse to fine).

    The height image of a view on the platform is the same whatever the view (up to occlusions):
    the object's outline (a step of its full height) and its pockets fix the in-plane pose far more
    firmly than nearest-neighbour pairs between sparse stripes do.

    Parameters
    ----------
    source_mm, target_mm : ndarray (N, 3), (M, 3)
        The two views' object points, each in its own platform frame.
    init : ndarray (4, 4), optional
        Source-to-target starting transform (the nominal rotation and the corner).
    top_band_mm : "auto" or None
        "auto": use only the top face and what stands on it (:func:`top_face_mask`: the points
        within the top face's band, :attr:`TopFace.band_mm`, of its level or above it, and the
        stripes' drooping ends); None: the whole height image.
    top0 : TopFace, optional
        The main top face (:func:`top_face`) of view 0, for both clouds (the views share the
        platform's z); default each cloud's own.
    source_scan_step, target_scan_step : (direction_xy, step_mm) or None
        How the stripes advance per frame on a horizontal face (see ``pipeline.scan_step``).
    source_frames, target_frames : ndarray (N,) int, optional
        The frame of every point.  With them (and the scan steps) the top face's outline between
        the stripes is modelled (:func:`fusedge.reconstruct.laser.outline.top_face_samples`); the
        cells the model cannot tell are left out, and the gaps it can only guess are left out of
        the rotation and used for a last translation-only step.  Without them each stripe is
        spread over one scan step.
    target_top : tuple, optional
        :func:`top_samples` of the target (with ``top0``, ``target_frames`` and ``target_scan_step``,
        not moved) when the caller has it (the same target for every view): not computed again.
    source_top_mask : ndarray (N,) bool, optional
        The source's :func:`top_face_mask` (with ``top0`` and ``source_frames``) when the caller
        has it: not computed again.

    Returns
    -------
    ndarray (4, 4)
        Source-to-target transform (``init`` followed by the planar correction).
    """
    import cv2

    if top_band_mm not in ("auto", None):
        raise ShapeError(f"`top_band_mm` must be 'auto' or None, got {top_band_mm!r}")
    S = _pts(source_mm, "source_mm")
    D = _pts(target_mm, "target_mm")
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()

    def top(P, frames, step, Tv, mask=None):
        return top_samples(P, frames, step, Tv, top_band_mm=top_band_mm, top=top0, pitch_mm=pitch_mm, mask=mask)

    Sx, unk_s, gue_s, _ = top(S, source_frames, source_scan_step, T, source_top_mask)
    D, unk_d, gue_d, _ = top(D, target_frames, target_scan_step, np.eye(4)) if target_top is None else target_top

    def mask_out(m, g, lo, pitch, shape):
        if len(g):
            ij = np.rint((g - lo) / pitch).astype(np.int64)
            ok = (ij[:, 0] >= 0) & (ij[:, 0] < shape[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < shape[0])
            m[ij[ok, 1], ij[ok, 0]] = 0

    lo = np.minimum(Sx[:, :2].min(0), D[:, :2].min(0)) - margin_mm
    hi = np.maximum(Sx[:, :2].max(0), D[:, :2].max(0)) + margin_mm
    W = np.eye(3, dtype=np.float32)  # ECC warp in mm (source coarse <- target), about ``lo``
    for pitch in levels:
        pitch = max(pitch, pitch_mm)
        shape = (int(np.ceil((hi[1] - lo[1]) / pitch)) + 1, int(np.ceil((hi[0] - lo[0]) / pitch)) + 1)
        tmpl, m_t = _height_image(D, lo, pitch, shape)
        inp, m_i = _height_image(Sx, lo, pitch, shape)
        finest = (tmpl, m_t.copy(), inp, m_i.copy())  # (the last level's: the translation step's below)
        for g, m in ((unk_s, m_i), (unk_d, m_t), (gue_s, m_i), (gue_d, m_t)):  # where the outline is unknown
            mask_out(m, g, lo, pitch, shape)
        Wpx = W[:2].copy()
        Wpx[:, 2] /= pitch
        try:
            Wpx = _ecc(tmpl, inp, m_t, m_i, Wpx, cv2.MOTION_EUCLIDEAN)
        except cv2.error as e:
            why = " ".join((getattr(e, "err", None) or str(e)).split())  # one line
            raise EstimationError(f"planar pre-alignment of the height images failed at {pitch:g} mm: {why}") from None
        W = np.eye(3, dtype=np.float32)
        W[:2] = Wpx
        W[:2, 2] *= pitch
    if len(gue_s) or len(gue_d):
        # The rotation found without the guessed gaps, the translation once more with them (at the
        # finest level): where both views of a pair have edges along their stripes, those guesses
        # are the only hold across the stripes.
        tmpl, m_t, inp, m_i = finest  # (the same grid as the finest level's: its height images)
        mask_out(m_i, unk_s, lo, pitch, shape)
        mask_out(m_t, unk_d, lo, pitch, shape)
        Wt = np.eye(2, 3, dtype=np.float32)
        # rotation held: warp the input by W's rotation first (about the grid origin)
        R2 = np.eye(2, 3, dtype=np.float32)
        R2[:, :2] = W[:2, :2]
        inp_r = cv2.warpAffine(inp, R2, (shape[1], shape[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        m_ir = cv2.warpAffine(m_i, R2, (shape[1], shape[0]), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        try:
            Rinv = np.linalg.inv(W[:2, :2].astype(np.float64))
            Wt[:, 2] = (Rinv @ W[:2, 2].astype(np.float64)) / pitch
            Wt = _ecc(tmpl, inp_r, m_t, m_ir, Wt, cv2.MOTION_TRANSLATION)
            W[:2, 2] = (W[:2, :2].astype(np.float64) @ (Wt[:, 2].astype(np.float64) * pitch)).astype(np.float32)
        except (cv2.error, np.linalg.LinAlgError):
            pass  # keep the translation found with the rotation
    # W maps target (view 0) grid mm -> source (coarse) grid mm, both about ``lo``.
    Wm = np.eye(3)
    Wm[:2, :2] = W[:2, :2]
    Wm[:2, 2] = W[:2, 2] + lo - W[:2, :2] @ lo
    Ainv = np.linalg.inv(Wm)  # source coarse -> target
    C = np.eye(4)
    C[:2, :2], C[:2, 3] = Ainv[:2, :2], Ainv[:2, 2]
    # Re-orthonormalise (ECC's Euclidean warp is a rotation already, up to float32 rounding).
    U, _, Vt = np.linalg.svd(C[:3, :3])
    C[:3, :3] = U @ Vt
    return C @ T


@dataclass(frozen=True)
class ViewRegistration:
    """Registration of one view onto view 0.

    Attributes
    ----------
    T_view0_from_view : ndarray (4, 4)
    T_coarse : ndarray (4, 4)
        After the nominal rotation and the corner alignment only.
    corner_mm : ndarray (3,)
        The view's left-bottom corner after the nominal rotation.
    icp : ICPResult or None (None for view 0 and without ICP)
    top_face : TopFace or None
        The view's own main top face (:func:`top_face`); the alignment used view 0's level.
    refined_by : str
        The final refinement run: "none" or the ICP method.
    slope_information : float or None
        With ``method="auto"``: the smaller of view 0's and the view's :func:`slope_information`
        -- view 0's alone where that is below ``ICP_MIN_SLOPE_INFORMATION`` (no view is refined
        then, and the view's own is not estimated).
    top_mask : ndarray (N,) bool or None
        Which of the view's points the alignment took for the top face (:func:`top_face_mask`
        with view 0's top face); None without frames or a scan direction.
    target_normals : (voxel_mm, ndarray (M, 3)) or None
        View 0's only, where the refinement needed them: the normals (:func:`estimate_normals`)
        of view 0's points voxel-downsampled at ``voxel_mm`` (ICP's target), for a caller that
        needs the same (:func:`fit_to`); None elsewhere.
    top_result : object
        What :func:`register_views`' ``on_top_mask`` returned for the view's ``top_mask`` (None
        without it).
    """

    T_view0_from_view: np.ndarray
    T_coarse: np.ndarray
    corner_mm: np.ndarray
    icp: ICPResult | None
    top_face: TopFace | None = None
    refined_by: str = "none"
    slope_information: float | None = None
    top_mask: np.ndarray | None = None
    target_normals: tuple | None = None
    top_result: object = None


#: A normal steeper than this (the sine of its angle from the platform normal: 15 deg) is a
#: sloped face's, which pins the in-plane pose in point-to-plane ICP.
SLOPE_MIN_SIN = 0.26
#: ``icp_method="auto"`` runs point-to-plane ICP after the height-image alignment where both views'
#: :func:`slope_information` reaches this (mm^0: the weakest in-plane direction counted in points
#: of a fully vertical face); elsewhere it stops after the alignment.  Measured (independent
#: renderer, 0.5 mm voxels): pocket blocks, whose walls no view both lights and sees, 0.1-14 --
#: there ICP slid the views 0.2-13 mm along the faces; chamfered parts and the boss part 350-720,
#: where it took the views from 0.02-0.33 deg / 0.03-0.97 mm to 0.003-0.021 deg / 0.03-0.17 mm.
ICP_MIN_SLOPE_INFORMATION = 100.0


def slope_information(normals) -> float:
    """How firmly a view's sloped faces fix its in-plane translation in point-to-plane ICP: the
    smaller eigenvalue of the sum of ``n_xy n_xy^T`` over the points whose normal is steeper than
    ``SLOPE_MIN_SIN`` (a flat face's noise normals left out; a horizontal face gives nothing)."""
    n = np.asarray(normals, dtype=np.float64)
    nh = n[:, :2][np.hypot(n[:, 0], n[:, 1]) > SLOPE_MIN_SIN]
    if len(nh) < 2:
        return 0.0
    lam = float(np.linalg.eigvalsh(nh.T @ nh)[0])
    return lam if lam > 1e-9 else 0.0


def register_views(views_mm: list[np.ndarray], nominal_deg: list[float], *, method: str = "none",
                   voxel_mm: float = 0.5, corner_threshold_mm: float | None = None,
                   max_dist_mm: float = 8.0, trim_fraction: float = 1.0, resample_mm: float | None = None,
                   support_mm: float = 3.0, planar_prealign: bool = True,
                   icp_max_dist_mm: float = 1.0, icp_min_dist_mm: float = 0.5,
                   scan_steps: list | None = None, frame_ids: list | None = None,
                   on_top_mask=None) -> list[ViewRegistration]:
    """Register every view's object points (platform removed) onto view 0's.

    Parameters
    ----------
    views_mm : list of ndarray (N_k, 3)
        Each view's object points in its own (the common) platform frame.
    nominal_deg : list of float
        The angle the object was turned (anticlockwise seen from the camera) for each view.
    method : {"none", "point_to_point", "point_to_plane", "auto"}
        Final ICP refinement: none (stop after the planar pre-alignment), Horn's point-to-point,
        point-to-plane, or "auto": point-to-plane where the faces fix the in-plane pose (both
        views' :func:`slope_information` at least ``ICP_MIN_SLOPE_INFORMATION``), else none.
    corner_threshold_mm : float, optional
        The paper's corner threshold; default half the height of view 0's main top face
        (:func:`top_face`).
    resample_mm : float or None
        ICP runs on each view's surface resampled on a grid of this pitch (:func:`surface_samples`);
        None: on the voxel-downsampled raw points.
    planar_prealign : bool
        Between the corner alignment and ICP, align the views' height images
        (:func:`align_height_images`); ICP then starts with the gate ``icp_max_dist_mm``.
    scan_steps : list of (direction_xy, step_mm) or None
        Per view, the direction in which the stripes advance on a horizontal face and the advance
        per frame (see :func:`align_height_images`).
    frame_ids : list of ndarray (N_k,) int or None
        Per view, the frame each point came from; with ``scan_steps`` the alignment models where the
        top face's outline lies between the stripes
        (:func:`fusedge.reconstruct.laser.outline.top_face_samples`).
    on_top_mask : callable (k, mask) -> object, optional
        Run in the registration's threads on every view whose top-face points are known
        (:attr:`ViewRegistration.top_mask`: with frames and a scan direction), its result in
        :attr:`ViewRegistration.top_result` (the rim check's features of the same points, found
        while the other views are being aligned).
    """
    if len(views_mm) != len(nominal_deg) or not views_mm:
        raise ShapeError("need one nominal angle per view")
    if method not in REFINE_METHODS:
        raise ShapeError(f"unknown ICP method {method!r}; choose one of {', '.join(REFINE_METHODS)}")
    if method in ("none", "auto") and not planar_prealign:
        raise ShapeError(f"method={method!r} needs planar_prealign=True")
    from concurrent.futures import ThreadPoolExecutor

    V = [_pts(v, f"views_mm[{i}]") for i, v in enumerate(views_mm)]
    top0 = top_face(V[0]) if len(V[0]) else None
    if corner_threshold_mm is None:
        corner_threshold_mm = 0.5 * top0.level_mm if top0 is not None else 0.0
    c0 = left_bottom_corner(V[0], z_threshold_mm=corner_threshold_mm)
    ss = scan_steps or [None] * len(V)
    fi = frame_ids or [None] * len(V)

    def prep(v):
        if resample_mm:
            return surface_samples(v, pitch_mm=resample_mm, support_mm=support_mm)
        return voxel_downsample(v, voxel_mm)

    def mask_of(k):  # the view's top-face points, as the alignment takes them (view 0's top face)
        if top0 is None or ss[k] is None or fi[k] is None:
            return None
        return top_face_mask(V[k], top0, fi[k], ss[k][0])

    def target_top():  # view 0's top face as every view's alignment correlates it
        m = mask_of(0)
        return top_samples(V[0], fi[0], ss[0], np.eye(4), top=top0, mask=m), m

    def target_points():  # ICP's target (with its normals for point-to-plane) and its slope information
        target = prep(V[0])
        normals = estimate_normals(target) if method in ("point_to_plane", "auto") else None
        return target, normals, (slope_information(normals) if method == "auto" else None)

    def align(k):
        top_k = top_face(V[k]) if len(V[k]) else None
        rot, Tr = rotate_nominal(V[k], nominal_deg[k] - nominal_deg[0])
        ck = left_bottom_corner(rot, z_threshold_mm=corner_threshold_mm)
        Tc = np.eye(4)
        Tc[:3, 3] = c0 - ck
        Tc[2, 3] = 0.0  # both corners are on the top face: only the platform translation is coarse
        T_coarse = Tc @ Tr
        init, m = T_coarse, None
        if planar_prealign:
            m = mask_of(k)
            init = align_height_images(V[k], V[0], init=T_coarse, source_scan_step=ss[k],
                                       target_scan_step=ss[0], source_frames=fi[k], target_frames=fi[0],
                                       target_top=top0_samples.result()[0], top0=top0, source_top_mask=m)
        return init, T_coarse, ck, top_k, m

    def own_information(k):
        src = prep(V[k])
        return src, slope_information(estimate_normals(src))

    def refine(k, src, init, gate, how, inner):
        return icp(src if src is not None else prep(V[k]), target, init=init, method=how, max_dist_mm=gate,
                   min_dist_mm=min(icp_min_dist_mm, gate), trim_fraction=trim_fraction, target_normals=normals,
                   target_inner=inner.result() if how == "point_to_plane" else None)

    # Every step that does not need another's result is a task of its own, in two threads (ECC,
    # the normals' neighbour search and eigen-solutions release the GIL): view 0's modelled top face
    # (which every view's alignment correlates), view 0's resampled points and normals (ICP's
    # target, the slope information), each view's top face and alignment onto view 0, each view's
    # own slope information (only where view 0's reaches ICP_MIN_SLOPE_INFORMATION: the smaller of
    # the two decides), then ICP where it runs, and the caller's ``on_top_mask``.  The same poses as
    # one step after another.
    with ThreadPoolExecutor(max_workers=2) as ex:
        top0_samples = ex.submit(target_top) if planar_prealign else None
        fut_t = ex.submit(target_points) if method != "none" else None
        fut_a = {k: ex.submit(align, k) for k in range(1, len(V))}
        m0, fut_x = (top0_samples.result()[1] if top0_samples is not None else None), {}
        if on_top_mask is not None and m0 is not None:
            fut_x[0] = ex.submit(on_top_mask, 0, m0)
        target, normals, info0 = fut_t.result() if fut_t is not None else (V[0], None, None)
        # a view's own slope information only where view 0's reaches the bound (below it no view
        # is refined, whatever its own)
        fut_i = ({k: ex.submit(own_information, k) for k in fut_a}
                 if method == "auto" and info0 >= ICP_MIN_SLOPE_INFORMATION else {})
        out, fut_r, inner_t = {}, {}, None
        for k, f in fut_a.items():
            init, T_coarse, ck, top_k, m = f.result()
            if on_top_mask is not None and m is not None:
                fut_x[k] = ex.submit(on_top_mask, k, m)
            gate = icp_max_dist_mm if planar_prealign else max_dist_mm
            if method == "none":
                out[k] = ViewRegistration(init, T_coarse, ck, None, top_k, top_mask=m)
                continue
            how, info, src = method, None, None
            if method == "auto":
                src, own = fut_i[k].result() if k in fut_i else (None, info0)
                info = min(info0, own)
                if info < ICP_MIN_SLOPE_INFORMATION:
                    out[k] = ViewRegistration(init, T_coarse, ck, None, top_k, "none", info, top_mask=m)
                    continue
                how = "point_to_plane"
            if how == "point_to_plane" and inner_t is None:  # view 0's inner surface, once for every view
                inner_t = ex.submit(inner_surface, target)
            fut_r[k] = (ex.submit(refine, k, src, init, gate, how, inner_t), T_coarse, ck, top_k, how, info, m)
        for k, (f, T_coarse, ck, top_k, how, info, m) in fut_r.items():
            res = f.result()
            out[k] = ViewRegistration(res.T_dst_src, T_coarse, ck, res, top_k, how, info, top_mask=m)
        done = {k: f.result() for k, f in fut_x.items()}
        out = {k: replace(r, top_result=done.get(k)) for k, r in out.items()}
    prepared = (voxel_mm, normals) if normals is not None and not resample_mm else None
    return ([ViewRegistration(np.eye(4), np.eye(4), c0, None, top0, top_mask=m0, target_normals=prepared,
                              top_result=done.get(0))]
            + [out[k] for k in sorted(out)])
