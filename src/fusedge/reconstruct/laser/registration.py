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

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fusedge.errors import EstimationError, ShapeError
from fusedge.geometry.icp import ICP_METHODS_3D as ICP_METHODS, ICPResult, REFINE_METHODS_3D as REFINE_METHODS
from fusedge.geometry.transforms import apply_transform, horn_quaternion
from fusedge.reconstruct.laser.outline import spread_over_scan_step, top_face_samples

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
    Q = P[nn] - P[nn].mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", Q, Q)
    _, v = np.linalg.eigh(C)
    n = v[:, :, 0]
    n[n[:, 2] < 0] *= -1
    return n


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
        target_normals: np.ndarray | None = None) -> ICPResult:
    """Trimmed ICP of ``source_mm`` onto ``target_mm``.

    Every iteration pairs each transformed source point with its nearest target point (cKDTree),
    keeps the pairs closer than a distance gate and, of those, the ``trim_fraction`` closest (overlap
    trimming: parts seen by one view only find no close partner and are dropped), then solves for the
    increment -- Horn's quaternions (point-to-point) or the linearised point-to-plane system.
    The gate starts at ``max_dist_mm`` and is halved each time ICP has converged at the current gate,
    down to ``min_dist_mm`` (a gate that followed the median pair distance would collapse on the
    flat faces, which fit at once, and drop the rims that fix the sliding directions).

    Parameters
    ----------
    source_mm, target_mm : ndarray (N, 3), (M, 3)
    init : ndarray (4, 4), optional
        Initial source-to-target transform.
    method : {"point_to_point", "point_to_plane"}
    target_normals : ndarray (M, 3), optional
        For point-to-plane; estimated by PCA if absent.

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
    if method == "point_to_plane":
        normals = estimate_normals(D, tree=tree) if target_normals is None else np.asarray(target_normals)
    gate = float(max_dist_mm)
    converged = False
    rms, n_pairs, it = np.inf, 0, 0
    for it in range(1, max_iter + 1):
        Sx = apply_transform(T, S)
        dist, nn = tree.query(Sx, distance_upper_bound=gate)
        ok = np.isfinite(dist)
        if ok.sum() < 6:
            raise EstimationError(f"ICP lost the overlap: only {int(ok.sum())} pairs within {gate:.3g} mm")
        sel = np.flatnonzero(ok)
        if trim_fraction < 1.0:
            m = max(6, int(np.ceil(trim_fraction * sel.size)))
            sel = sel[np.argpartition(dist[sel], m - 1)[:m]]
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
            if gate <= min_dist_mm:
                converged = True
                break
            gate = max(min_dist_mm, 0.5 * gate)
    Sx = apply_transform(T, S)
    dist, _ = tree.query(Sx, distance_upper_bound=gate)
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


def fit_to(target_mm, *, max_dist_mm: float = 1.0, voxel_mm: float = 0.5, k: int = 12):
    """``source_mm -> (rms_mm, overlap_fraction)`` against one target (see :func:`registration_rms`)."""
    D = voxel_downsample(_pts(target_mm, "target_mm"), voxel_mm)
    tree = cKDTree(D) if len(D) >= k else None
    n = estimate_normals(D, k=k, tree=tree) if tree is not None else None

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


def align_height_images(source_mm, target_mm, *, init: np.ndarray | None = None, pitch_mm: float = 0.25,
                        margin_mm: float = 20.0, levels=(2.0, 1.0, 0.5, 0.25),
                        top_band_mm: float | None = 1.5, source_scan_step=None,
                        target_scan_step=None, source_frames=None, target_frames=None,
                        target_cache: dict | None = None) -> np.ndarray:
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
    top_band_mm : float or None
        Use only the top face (points within this of the 99th percentile height); None: the whole
        height image.
    source_scan_step, target_scan_step : (direction_xy, step_mm) or None
        How the stripes advance per frame on a horizontal face (see ``pipeline.scan_step``).
    source_frames, target_frames : ndarray (N,) int, optional
        The frame of every point.  With them (and the scan steps) the top face's outline between
        the stripes is modelled (:func:`fusedge.reconstruct.laser.outline.top_face_samples`); the
        cells the model cannot tell are left out, and the gaps it can only guess are left out of
        the rotation and used for a last translation-only step.  Without them each stripe is
        spread over one scan step.
    target_cache : dict, optional
        Holds the target's top-face samples between calls (the same target for every view).

    Returns
    -------
    ndarray (4, 4)
        Source-to-target transform (``init`` followed by the planar correction).
    """
    import cv2

    S = _pts(source_mm, "source_mm")
    D = _pts(target_mm, "target_mm")
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()

    # Each stripe stands for the surface half-way to its neighbours: spread every point over one
    # scan step along the scan direction (in its own view), so that an edge running along the
    # stripes sits, on average, where it is instead of at the last stripe that hit it -- or, with
    # the frame of every point known, model the top face's outline between the stripes
    # (:func:`fusedge.reconstruct.laser.outline.top_face_samples`).
    def top(P, frames, step, Tv):
        none = np.zeros((0, 2))
        if top_band_mm is None:
            return apply_transform(Tv, spread_over_scan_step(P, step, pitch_mm)), none, none
        m = P[:, 2] > float(np.percentile(P[:, 2], 99.0)) - top_band_mm
        if frames is not None and step is not None:
            xy, unknown, guessed = top_face_samples(P[m], np.asarray(frames)[m], step[0], pitch_mm=pitch_mm)
            Q = np.column_stack([xy, np.zeros(len(xy))])
            unknown = unknown @ Tv[:2, :2].T + Tv[:2, 3]
            guessed = guessed @ Tv[:2, :2].T + Tv[:2, 3]
        else:
            Q, unknown, guessed = spread_over_scan_step(P[m], step, pitch_mm), none, none
        Q = apply_transform(Tv, Q)
        # Only the top face: nothing can hide it from the laser or the camera, so its outline (the
        # part's outline and its pockets' rims) is the same in every view, unlike walls and floors.
        Q[:, 2] = 1.0
        return Q, unknown, guessed

    Sx, unk_s, gue_s = top(S, source_frames, source_scan_step, T)
    if target_cache is None:
        D, unk_d, gue_d = top(D, target_frames, target_scan_step, np.eye(4))
    else:
        import threading

        with target_cache.setdefault("lock", threading.Lock()):  # (views aligned in threads share it)
            if "top" not in target_cache:
                target_cache["top"] = top(D, target_frames, target_scan_step, np.eye(4))
        D, unk_d, gue_d = target_cache["top"]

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
    """

    T_view0_from_view: np.ndarray
    T_coarse: np.ndarray
    corner_mm: np.ndarray
    icp: ICPResult | None


def register_views(views_mm: list[np.ndarray], nominal_deg: list[float], *, method: str = "none",
                   voxel_mm: float = 0.5, corner_threshold_mm: float | None = None,
                   max_dist_mm: float = 8.0, trim_fraction: float = 1.0, resample_mm: float | None = None,
                   support_mm: float = 3.0, planar_prealign: bool = True,
                   icp_max_dist_mm: float = 1.0, icp_min_dist_mm: float = 0.5,
                   scan_steps: list | None = None, frame_ids: list | None = None) -> list[ViewRegistration]:
    """Register every view's object points (platform removed) onto view 0's.

    Parameters
    ----------
    views_mm : list of ndarray (N_k, 3)
        Each view's object points in its own (the common) platform frame.
    nominal_deg : list of float
        The angle the object was turned (anticlockwise seen from the camera) for each view.
    method : {"none", "point_to_point", "point_to_plane"}
        Final ICP refinement: none (stop after the planar pre-alignment), Horn's point-to-point, or
        point-to-plane.
    corner_threshold_mm : float, optional
        The paper's corner threshold; default half the 99th percentile height of view 0.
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
    """
    if len(views_mm) != len(nominal_deg) or not views_mm:
        raise ShapeError("need one nominal angle per view")
    V = [_pts(v, f"views_mm[{i}]") for i, v in enumerate(views_mm)]
    if corner_threshold_mm is None:
        corner_threshold_mm = 0.5 * float(np.percentile(V[0][:, 2], 99)) if len(V[0]) else 0.0
    c0 = left_bottom_corner(V[0], z_threshold_mm=corner_threshold_mm)
    def prep(v):
        if resample_mm:
            return surface_samples(v, pitch_mm=resample_mm, support_mm=support_mm)
        return voxel_downsample(v, voxel_mm)

    target = prep(V[0]) if method != "none" else V[0]
    if method not in REFINE_METHODS:
        raise ShapeError(f"unknown ICP method {method!r}; choose one of {', '.join(REFINE_METHODS)}")
    if method == "none" and not planar_prealign:
        raise ShapeError("method='none' needs planar_prealign=True")
    normals = estimate_normals(target) if method == "point_to_plane" else None
    target_cache: dict = {}  # view 0's top face, modelled once for all views

    def one(k):
        rot, Tr = rotate_nominal(V[k], nominal_deg[k] - nominal_deg[0])
        ck = left_bottom_corner(rot, z_threshold_mm=corner_threshold_mm)
        Tc = np.eye(4)
        Tc[:3, 3] = c0 - ck
        Tc[2, 3] = 0.0  # both corners are on the top face: only the platform translation is coarse
        T_coarse = Tc @ Tr
        init, gate = T_coarse, max_dist_mm
        if planar_prealign:
            ss = scan_steps or [None] * len(V)
            fi = frame_ids or [None] * len(V)
            init = align_height_images(V[k], V[0], init=T_coarse, source_scan_step=ss[k],
                                       target_scan_step=ss[0], source_frames=fi[k], target_frames=fi[0],
                                       target_cache=target_cache)
            gate = icp_max_dist_mm
        if method == "none":
            return ViewRegistration(init, T_coarse, ck, None)
        res = icp(prep(V[k]), target, init=init, method=method, max_dist_mm=gate,
                  min_dist_mm=min(icp_min_dist_mm, gate), trim_fraction=trim_fraction, target_normals=normals)
        return ViewRegistration(res.T_dst_src, T_coarse, ck, res)

    # the views one by one onto view 0, independent of each other: in 2 threads (ECC, most of
    # the time, releases the GIL); the same poses as one by one
    if len(V) > 2:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=2) as ex:
            rest = list(ex.map(one, range(1, len(V))))
    else:
        rest = [one(k) for k in range(1, len(V))]
    return [ViewRegistration(np.eye(4), np.eye(4), c0, None)] + rest
