"""The 2-D camera to the 3-D sensor of a fixed rig (``fusedge calibrate extrinsics``).

From views where both see a drilled plate (>= 3 through-holes anywhere; or a stepped plate, >= 3 holes
on each of two parallel levels, whose depth differences tell the camera's rotation from a shift): the
holes' top-rim centres are found in the cloud with the project's 3-D stage (top-plane segmentation,
Algorithm 1 step edges, hole regions, a rim circle in the plane, refined on the boundary of the
top-surface points; level by level) and in the image (dark regions, sub-pixel Canny edges on their outline, a direct ellipse
fit).  The camera intrinsics come from ``cam.json``.  Correspondences are made per view (hole
layout in the sensor's x-y against the image by a similarity fit and the radii, over the
pairings that two holes' similarity proposes), then one pose over all views: ``cv2.solvePnP`` (SQPnP) on every pair, refined by
least squares (``scipy.optimize.least_squares``) with the perspective bias of an ellipse's
centre removed (a circle's image is an ellipse whose centre is not the image of the circle's
centre: it is predicted from the current pose, the rim circle and the plane, and subtracted).
The uncertainty of the six pose parameters is a bootstrap over the views.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.geometry.camera import Camera
from fusedge.geometry.zup import Z_UP_TURN, camera_z_offset_mm
from fusedge.types import Plane


@dataclass(frozen=True)
class CloudHoles:
    """Holes of a plate found in its cloud (sensor frame, mm)."""

    plane: Plane
    centres_mm: np.ndarray  # (k, 3) on the top plane
    radii_mm: np.ndarray  # (k,)
    frame_u: np.ndarray
    frame_v: np.ndarray
    level: np.ndarray | None = None  # (k,) int: 0 the top-most level of the plate, 1 the next (a stepped plate)


@dataclass(frozen=True)
class ImageHoles:
    """Dark elliptical regions of an image: ellipse centres, semi-axes (a >= b) and angles."""

    centres_px: np.ndarray  # (m, 2)
    axes_px: np.ndarray  # (m, 2)
    angle_deg: np.ndarray  # (m,)
    rms_px: np.ndarray  # (m,) edge-point residual of the ellipse fit
    n_points: np.ndarray  # (m,)


MIN_STEP_MM = 1.0  # a lower level of a stepped plate lies at least this far below the one above it


def find_cloud_holes(points_mm: np.ndarray, *, min_radius_mm: float = 0.4, max_radius_mm: float = 12.0,
                     view: str = "", max_levels: int = 2) -> CloudHoles:
    """Through-holes of a plate in its cloud: centres on their level's plane and radii.

    A stepped plate (levels parallel to the top, ``MIN_STEP_MM`` or more apart) gives its holes on up to
    ``max_levels`` levels: the top-most level first (:func:`_level_holes`), then, when at least 10 % of
    the points lie below it, the same on the points below it (a level with no hole adds none).  The
    holes' depth differences within a view are what tells a rotation of the camera from a shift."""
    pts = np.asarray(points_mm, float)
    first = _level_holes(pts, min_radius_mm, max_radius_mm, view)
    out = [first]
    nrm = np.asarray(first.plane.normal, float)
    for _ in range(max_levels - 1):
        below = pts @ nrm < out[-1].plane.d_mm - MIN_STEP_MM
        if below.mean() < 0.1:
            break
        pts = pts[below]
        try:
            nxt = _level_holes(pts, min_radius_mm, max_radius_mm, view)
        except (NothingFoundError, EstimationError):
            break
        nn = np.asarray(nxt.plane.normal, float)
        parallel = abs(float(nn @ nrm)) > np.cos(np.radians(1.0))
        if not parallel or len(nxt.centres_mm) < 3:
            break
        out.append(nxt)
    if len(out) == 1:
        return first
    return CloudHoles(first.plane, np.vstack([h.centres_mm for h in out]), np.concatenate([h.radii_mm for h in out]),
                      first.frame_u, first.frame_v,
                      level=np.concatenate([np.full(len(h.centres_mm), i) for i, h in enumerate(out)]))


def _level_holes(points_mm: np.ndarray, min_radius_mm: float, max_radius_mm: float, view: str) -> CloudHoles:
    """Through-holes of the top-most plane of the cloud (the nearest to the sensor with 5 % of its cells)."""
    from fusedge.edges3d.detectors import step_edges
    from fusedge.edges3d.features import group_edges
    from fusedge.edges3d.preprocess import build_ortho_grid, remove_outliers_grid, segment_top_surface
    from fusedge.geometry.plane import PlaneFrame

    where = f"{view}: " if view else ""
    try:
        grid = build_ortho_grid(points_mm, reduce="pick")
        grid, _ = remove_outliers_grid(grid)
        seg = segment_top_surface(grid)
    except EstimationError as e:
        raise NothingFoundError(f"{where}no plate top found in the cloud ({e})") from None
    top = grid.xyz_mm[seg.top_mask & grid.occupied]
    frame = PlaneFrame(seg.plane, origin_hint_mm=top.mean(0))
    e3 = step_edges(grid, seg.top_mask, radius_cells=3, support_mask=seg.support_mask)
    coarse, _ = group_edges(e3, frame, grid, seg, radius_cells=3, min_hole_radius_mm=min_radius_mm,
                            max_hole_radius_mm=max_radius_mm)
    if not coarse:
        raise NothingFoundError(f"{where}no hole found in the cloud")
    # Refine each rim on the top surface's own points: whether a point lies on the top plane is a
    # step across the rim (drop-outs and mixed points blur it over a band, symmetric about the
    # rim), so a logistic model P(on top) = sigmoid((|ab - c| - R) / s) fitted to every point near
    # the rim gives an unbiased centre c from thousands of points (R sits inside the band and is
    # not used for the pose).
    p = grid.pitch_mm
    pts = np.asarray(points_mm, float)
    nrm = np.asarray(seg.plane.normal, float)
    d = pts @ nrm - seg.plane.d_mm
    on_top = np.abs(d) < max(4 * seg.plane.rms_mm, 2 * p / 3, 0.02)
    # Each point where its probe ray (along the sensor's z) meets the top plane: a point below the top
    # (a hole wall, a mixed depth at the rim) projected along the tilted plane's normal instead would
    # land d tan(tilt) sideways, inside the rim's band on one side only (on a plate tilted by 2 deg and
    # 4 mm thick, up to 0.14 mm), and shift the rim's centre by tens of um.
    ab_all = frame.to_2d(pts - (d / nrm[2])[:, None] * np.array([0.0, 0.0, 1.0]))
    centres, radii = [], []
    for h in coarse:
        fit = _rim_logistic(ab_all, on_top, h.center_ab_mm, h.radius_mm, p)
        if fit is None:
            continue
        centres.append(fit[0])
        radii.append(fit[1])
    if not centres:
        raise NothingFoundError(f"{where}no hole rim could be refined in the cloud")
    c3 = frame.to_3d(np.array(centres))
    return CloudHoles(seg.plane, c3, np.array(radii), frame.u, frame.v, level=np.zeros(len(c3), int))


def _rim_logistic(ab, on_top, c0, r0, pitch):
    """(centre (2,), radius) of the top surface's inner boundary around a coarse rim, or None.

    On the top side of a rim the probe's points are on the top plane only in part over a band
    (drop-outs and mixed depths), inside the hole never, past the band always: two concentric steps,
    from none to some at the rim and from some to all at the band's outer end.  Model:
    P(on top) = A1 sigmoid((r - R) / s) + A2 sigmoid((r - R - B) / s), r = |ab - c|, over an annulus
    from inside the hole to past the band, fitted by maximum likelihood to every point: both steps
    locate the centre c (a one-step model over a window that holds the band's end as well is pulled
    between the two).
    """
    from scipy.optimize import minimize

    rel = ab - c0
    r = np.hypot(rel[:, 0], rel[:, 1])
    near = (r > max(0.3 * r0, r0 - 1.0)) & (r < r0 + 1.0)
    if near.sum() < 200:
        return None
    # first pass: the innermost on-top radius in 10-degree sectors (its median: the step)
    q0, y0 = rel[near], on_top[near]
    a = np.floor((np.degrees(np.arctan2(q0[y0, 1], q0[y0, 0])) + 180) / 10).astype(int)
    if np.unique(a).size < 27:  # the rim must be seen over >= 270 deg
        return None
    rin = np.array([np.sort(r[near][y0][a == k])[:2].mean() for k in np.unique(a)])
    r_step = float(np.median(rin))
    outer = min(0.6, 0.8 * r0)
    sel = (r > r_step - min(0.25, 0.5 * r_step)) & (r < r_step + outer)
    q, y = ab[sel], on_top[sel].astype(float)

    width = 0.3 * pitch  # the steps' width in the model: a grid samples them at the pitch

    def sig(z):
        return 1 / (1 + np.exp(np.clip(-z, -50, 50)))

    def nll(x):  # the negative log-likelihood and its gradient
        dx, dy = q[:, 0] - x[0], q[:, 1] - x[1]
        rr = np.maximum(np.hypot(dx, dy), 1e-12)
        g3, g5 = sig(x[3]), sig(x[5])
        a1 = 0.02 + 0.96 * g3
        a2 = (0.98 - a1) * g5
        s1 = sig((rr - x[2]) / width)
        s2 = sig((rr - x[2] - x[4]) / width)
        pr = 0.01 + a1 * s1 + a2 * s2
        f = -float(np.sum(y * np.log(pr) + (1 - y) * np.log1p(-pr)))
        g = -(y / pr - (1 - y) / (1 - pr))  # d nll / d pr
        d1, d2 = a1 * s1 * (1 - s1) / width, a2 * s2 * (1 - s2) / width  # d pr / d rr by step
        drr = g * (d1 + d2)
        da1 = 0.96 * g3 * (1 - g3)
        grad = np.array([np.sum(drr * -dx / rr), np.sum(drr * -dy / rr), -np.sum(g * (d1 + d2)),
                         np.sum(g * (s1 * da1 - s2 * da1 * g5)), -np.sum(g * d2),
                         np.sum(g * s2 * (0.98 - a1) * g5 * (1 - g5))])
        return f, grad

    # start: the band's end where the on-top fraction first exceeds the mean of its two plateaus
    rr0 = r[sel]
    edges = np.arange(r_step, r_step + outer, pitch)
    frac = np.array([y[(rr0 >= e) & (rr0 < e + pitch)].mean() if np.any((rr0 >= e) & (rr0 < e + pitch)) else np.nan
                     for e in edges])
    hi = np.nanmax(frac) if np.any(np.isfinite(frac)) else 1.0
    lo = np.nanmedian(frac[: max(2, len(frac) // 4)]) if np.any(np.isfinite(frac)) else 0.5
    band0 = float(edges[np.argmax(np.nan_to_num(frac) > 0.5 * (lo + hi))] - r_step) if hi - lo > 0.2 else outer
    best = None
    for b0 in {band0, outer}:
        x0 = np.r_[c0, r_step - pitch / 2, 0.0, min(max(b0, pitch), outer), 2.0]
        bounds = [(c0[0] - 0.5 * r0, c0[0] + 0.5 * r0), (c0[1] - 0.5 * r0, c0[1] + 0.5 * r0),
                  (max(r_step - 0.3, 0.5 * r_step), r_step + 0.3), (-8, 8), (0.0, outer + 0.2), (-8, 8)]
        res = minimize(nll, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"ftol": 1e-12, "gtol": 1e-7, "maxiter": 1000})
        if best is None or res.fun < best.fun:
            best = res
    x = best.x
    if np.hypot(*(x[:2] - c0)) > 0.5 * r0 or not np.all(np.isfinite(x)) or not x[2] > 0:
        return None
    return x[:2], float(x[2])


def find_image_holes(image: np.ndarray, *, min_radius_px: float = 8.0, view: str = "") -> ImageHoles:
    """Dark, closed, elliptical regions (holes seen on a bright plate top) with sub-pixel outlines."""
    import cv2

    from fusedge.calibrate.boards import grey_u8

    g8 = grey_u8(image)
    blur = cv2.GaussianBlur(g8, (0, 0), 2.0)
    # Two thresholds: Otsu's over the image (the holes dark against the plate), and Otsu's over the pixels
    # above it (a deep hole seen at an angle shows its wall, grey, not the dark table beyond: the
    # first threshold then finds at most a crescent of it).  Of two overlapping ellipses the larger is
    # the hole's top rim.
    t1, _ = cv2.threshold(blur, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    above = blur[blur > t1]
    t2 = cv2.threshold(above.reshape(1, -1), 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)[0] if above.size > 100 else t1
    found = []
    for thr in sorted({float(t1), float(t2)}):
        for fit, area in _dark_ellipses(g8, (blur <= thr).astype(np.uint8), min_radius_px):
            found.append((fit, area))
    out = []
    for fit, area in sorted(found, key=lambda f: -f[1]):
        if all(np.hypot(*(fit[0] - o[0])) > 0.5 * o[1][1] for o in out):
            out.append(fit)
    if not out:
        raise NothingFoundError(f"{view + ': ' if view else ''}no hole (dark elliptical region) found in the image")
    c, ax, an, rms, npts = (np.array(v) for v in zip(*out))
    return ImageHoles(c, ax, an, rms, npts)


def _dark_ellipses(g8, dark, min_radius_px):
    """(ellipse fit, region area) of each closed dark region of ``dark`` (uint8 mask) that is elliptical,
    with its sub-pixel outline (Canny edges whose gradient points outward) fitted by an ellipse."""
    import cv2

    from fusedge.edges2d.subpixel import canny_subpixel

    n, lab, stats, _ = cv2.connectedComponentsWithStats(dark, connectivity=8)
    H, W = g8.shape[:2]
    out = []
    for k in range(1, n):
        x, y, w, h, area = stats[k]
        if area < np.pi * min_radius_px ** 2 or x <= 1 or y <= 1 or x + w >= W - 1 or y + h >= H - 1:
            continue
        if area > 0.25 * H * W:
            continue
        cnts, _ = cv2.findContours((lab[y:y + h, x:x + w] == k).astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
        cnt = max(cnts, key=len).reshape(-1, 2).astype(np.float64) + [x, y]
        if len(cnt) < 20:
            continue
        (cx, cy), (A, B), ang = cv2.fitEllipse(cnt.astype(np.float32))
        if min(A, B) / max(A, B) < 0.6 or area < 0.85 * np.pi * A * B / 4:
            continue
        # sub-pixel edges in a band around the outline, gradient pointing outward (to the bright top)
        band = np.zeros((h + 12, w + 12), np.uint8)
        cv2.polylines(band, [np.round(cnt - [x - 6, y - 6]).astype(np.int32).reshape(-1, 1, 2)], True, 1, 7)
        sub = g8[max(y - 6, 0):y + h + 6, max(x - 6, 0):x + w + 6]
        inner = lab[max(y - 6, 0):y + h + 6, max(x - 6, 0):x + w + 6] == k
        contrast = float(np.median(sub[~inner]) - np.median(sub[inner]))
        if contrast < 10:
            continue
        peak = contrast / (np.sqrt(2 * np.pi) * 1.6)  # a blurred step's gradient peak (blur ~1.6 px in all)
        e = canny_subpixel(g8, mask=band.astype(bool), bbox=(x - 6, y - 6, x + w + 6, y + h + 6), sigma_px=1.0,
                           high=0.4 * peak, low=0.15 * peak)
        if len(e) < 20:
            continue
        radial = e.uv_px - [cx, cy]
        outward = np.sum(radial * e.normal, axis=1) > 0.5 * np.linalg.norm(radial, axis=1)
        pts = e.uv_px[outward]
        fit = _ellipse_fit(pts)
        if fit is None:
            continue
        out.append((fit, float(area)))
    return out


def _ellipse_fit(pts: np.ndarray):
    """Direct ellipse fit with two rounds of outlier rejection (3 x the robust residual)."""
    import cv2

    keep = np.ones(len(pts), bool)
    for _ in range(3):
        if keep.sum() < 20:
            return None
        (cx, cy), (A, B), ang = cv2.fitEllipseDirect(pts[keep].astype(np.float32))
        res = _ellipse_residual(pts, (cx, cy), (A / 2, B / 2), ang)
        s = 1.4826 * np.median(np.abs(res[keep])) + 1e-3
        keep = np.abs(res) < 3 * s
    a, b = max(A, B) / 2, min(A, B) / 2
    if A < B:
        ang += 90.0
    return np.array([cx, cy]), np.array([a, b]), float(ang % 180), float(np.sqrt(np.mean(res[keep] ** 2))), int(keep.sum())


def _ellipse_residual(pts, c, ax, ang_deg):
    """Approximate geometric distance of points to an ellipse (radial, in px)."""
    t = np.radians(ang_deg)
    q = pts - c
    x = q[:, 0] * np.cos(t) + q[:, 1] * np.sin(t)
    y = -q[:, 0] * np.sin(t) + q[:, 1] * np.cos(t)
    rho = np.hypot(x, y)
    phi = np.arctan2(y, x)
    r_e = ax[0] * ax[1] / np.hypot(ax[1] * np.cos(phi), ax[0] * np.sin(phi))
    return rho - r_e


@dataclass(frozen=True)
class ViewPairs:
    """Matched hole centres of one view."""

    name: str
    centres_mm: np.ndarray  # (k, 3) sensor frame
    radii_mm: np.ndarray
    uv_px: np.ndarray  # (k, 2) ellipse centres
    plane: Plane
    n_cloud: int
    n_image: int
    level: np.ndarray | None = None  # (k,) the cloud level of each pair (0: the top-most)

    def levels(self, keep) -> "ViewPairs":
        """The pairs on the levels ``keep`` only (e.g. ``(0,)``: the top-most level's holes)."""
        from dataclasses import replace

        lv = np.zeros(len(self.centres_mm), int) if self.level is None else np.asarray(self.level)
        sel = np.isin(lv, list(keep))
        return replace(self, centres_mm=self.centres_mm[sel], radii_mm=self.radii_mm[sel], uv_px=self.uv_px[sel],
                       level=lv[sel])


def _similarity_residual(src, dst):
    """RMS residual of the best 2-D similarity src -> dst, relative to dst's spread."""
    cs, cd = src.mean(0), dst.mean(0)
    a, b = src - cs, dst - cd
    za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
    s = np.vdot(za, zb) / max(np.vdot(za, za).real, 1e-300)
    r = zb - s * za
    return float(np.sqrt(np.mean(np.abs(r) ** 2)) / max(np.sqrt(np.mean(np.abs(zb) ** 2)), 1e-12)), s


def _candidate_assignments(src: np.ndarray, dst: np.ndarray):
    """Pairings of the 2-D points ``src`` (k) with ``dst`` (m), min(k, m) pairs each: every pair of
    ``src`` points sent onto every ordered pair of ``dst`` points fixes a similarity, and the mapped
    ``src`` points are paired with ``dst`` by the optimal assignment
    (``scipy.optimize.linear_sum_assignment``) on their distances.  The true pairing is among them
    whenever the layout maps by a similarity to within a fraction of the holes' spacing; there are
    k (k - 1) m (m - 1) / 2 hypotheses, not every injective assignment (8! for 8 holes)."""
    from scipy.optimize import linear_sum_assignment

    zs, zd = src[:, 0] + 1j * src[:, 1], dst[:, 0] + 1j * dst[:, 1]
    seen = set()
    for i, j in itertools.combinations(range(len(zs)), 2):
        for p, q in itertools.permutations(range(len(zd)), 2):
            s = (zd[q] - zd[p]) / (zs[j] - zs[i])
            mapped = zd[p] + s * (zs - zs[i])
            r, c = linear_sum_assignment(np.abs(mapped[:, None] - zd[None, :]))
            key = (tuple(r.tolist()), tuple(c.tolist()))
            if key not in seen:
                seen.add(key)
                yield list(r), list(c)


def _pairing_cost(src, xy, cloud_radii_mm, image_radii, ci, perm):
    """Layout residual of the best similarity and the spread of the radii's log scale."""
    res, s = _similarity_residual(src[ci], xy[perm])
    rr = image_radii[perm] / (cloud_radii_mm[ci] * abs(s))
    return res + 0.5 * float(np.std(np.log(rr))), res


def match_view(cloud: CloudHoles, img: ImageHoles, camera: Camera, name: str = "") -> ViewPairs:
    """Pair the cloud's holes with the image's: of the candidate pairings
    (:func:`_candidate_assignments`), the one whose hole layout maps onto the image by the best
    similarity and whose radii scale consistently."""
    k, m = len(cloud.centres_mm), len(img.centres_px)
    where = f"{name}: " if name else ""
    if k < 3:
        raise NothingFoundError(f"{where}{k} hole(s) found in the cloud: a view needs >= 3")
    if m < 3:
        raise NothingFoundError(f"{where}{m} hole(s) found in the image: a view needs >= 3")
    # undistorted, normalised image positions: the similarity holds for them, not for the pixels
    xy = camera.undistort_normalized(camera.pixels_to_normalized(img.centres_px))
    radii_n = img.axes_px[:, 0] / camera.K[0, 0]
    level = np.zeros(k, int) if cloud.level is None else np.asarray(cloud.level, int)
    # level by level (the levels' perspective scales and parallax differ), the top-most first; a lower
    # level pairs with the image holes left over and is dropped when it does not match
    free = np.arange(m)
    idx_c, idx_i, lv_out = [], [], []
    for lv in np.unique(level):
        own = np.flatnonzero(level == lv)
        if len(own) < 3 or len(free) < 3:
            continue
        src = cloud.centres_mm[own, :2]
        best = None
        for ci, perm in _candidate_assignments(src, xy[free]):
            cost, res = _pairing_cost(src, xy[free], cloud.radii_mm[own], radii_n[free], ci, perm)
            if best is None or cost < best[0]:
                best = (cost, ci, perm, res)
        cost, ci, perm, res = best
        if res > 0.05:
            if lv == level.min():
                raise EstimationError(f"{where}the holes of the cloud and of the image do not match (layout residual "
                                      f"{100 * res:.1f} % of its size)")
            continue
        idx_c += own[ci].tolist()
        idx_i += free[perm].tolist()
        lv_out += [int(lv)] * len(ci)
        free = np.setdiff1d(free, free[perm])
    if len(idx_c) < 3:
        raise NothingFoundError(f"{where}no level of the plate has >= 3 holes in the cloud that pair with the image")
    ic, ii = np.array(idx_c, int), np.array(idx_i, int)
    return ViewPairs(name, cloud.centres_mm[ic], cloud.radii_mm[ic], img.centres_px[ii], cloud.plane, k, m,
                     level=np.array(lv_out, int))


def _ellipse_centre_bias(camera: Camera, centres_mm, radii_mm, plane: Plane, u, n=96) -> np.ndarray:
    """(k, 2) px: centre of the ellipse through each projected rim minus the projected centre."""
    import cv2

    nrm = np.asarray(plane.normal, float)
    u = np.asarray(u, float) - (np.asarray(u, float) @ nrm) * nrm
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    out = []
    for c, r in zip(centres_mm, radii_mm):
        rim = c + r * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
        uv = camera.project(rim)
        (ex, ey), _, _ = cv2.fitEllipseDirect(uv.astype(np.float32))
        out.append(np.array([ex, ey]) - camera.project(c[None])[0])
    return np.array(out)


def _rvec(R):
    import cv2

    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def _R(rvec):
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, float))[0]


def solve_pose(pairs: list[ViewPairs], intrinsics: Camera, *, bias_rounds: int = 2, init=None, bias=None):
    """One pose (R, t) over all views' pairs; returns (R, t, residual (N, 2) px, bias (N, 2) px).

    ``bias``: fixed ellipse-centre corrections (N, 2) px instead of ``bias_rounds`` of estimating them."""
    import cv2
    from scipy.optimize import least_squares

    X = np.vstack([p.centres_mm for p in pairs])
    uv = np.vstack([p.uv_px for p in pairs])
    K, dist = intrinsics.K, intrinsics.dist
    if init is None:
        ok, rv, tv = cv2.solvePnP(X, uv, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            raise EstimationError("PnP failed on the hole centres")
        rv, tv = rv.ravel(), tv.ravel()
    else:
        rv, tv = _rvec(init[0]), np.asarray(init[1], float)
    if bias is not None:
        bias_rounds = 0
    bias = np.zeros_like(uv) if bias is None else np.asarray(bias, float)
    for rnd in range(bias_rounds + 1):
        obs = uv - bias

        def f(x):
            return (cv2.projectPoints(X, x[:3], x[3:], K, dist)[0].reshape(-1, 2) - obs).ravel()

        # Huber: a hole whose cloud rim was poorly seen (a 3-D centre tens of um off) weighs less
        sol = least_squares(f, np.r_[rv, tv], method="trf", x_scale="jac", loss="huber", f_scale=0.5)
        rv, tv = sol.x[:3], sol.x[3:]
        if rnd < bias_rounds:
            cam = Camera.create(K, dist, _R(rv), tv, intrinsics.image_size)
            bias = np.vstack([_ellipse_centre_bias(cam, p.centres_mm, p.radii_mm, p.plane, [1.0, 0, 0])
                              for p in pairs])
    resid = f(sol.x).reshape(-1, 2)
    return _R(rv), tv, resid, bias


@dataclass(frozen=True)
class ExtrinsicsCalibration:
    """Result of :func:`calibrate_extrinsics`.

    camera : Camera (the intrinsics with R, t: X_cam = R X_sensor + t)
    rms_px : reprojection rms over all hole centres
    residual_mm : rms 3-D distance between each cloud hole centre and its camera ray
    std : bootstrap std of the six pose parameters (rx, ry, rz deg about the camera axes; tx, ty, tz mm)
    pose_cov : (6, 6) bootstrap covariance of the pose perturbation ``(w rad, d mm)``, ``X_cam' = X_cam +
        w x X_cam + d`` (what ``fusedge measure`` propagates into its calibration term)
    geometry : the views' spread (tilt between plate normals, deg; depth spread of the hole centres along
        the optical axis, mm) and the rotation std the Gauss-Newton covariance predicts
    per_view : list of dicts (view, holes in cloud / image / matched, rms_px, residual_mm)
    """

    camera: Camera
    rms_px: float
    residual_mm: float
    std: dict
    per_view: list
    max_ellipse_bias_px: float
    n_pairs: int
    warnings: list = field(default_factory=list)
    pose_cov: np.ndarray | None = None
    geometry: dict = field(default_factory=dict)


def _ray_distance_mm(cam: Camera, X, uv):
    o, d = cam.pixel_rays(uv)
    q = X - o
    return np.linalg.norm(q - (q * d).sum(1, keepdims=True) * d, axis=1)


def calibrate_extrinsics(pairs: list[ViewPairs], intrinsics: Camera, *, n_bootstrap: int = 200,
                         seed: int = 0) -> ExtrinsicsCalibration:
    """The camera's pose in the 3-D sensor frame from matched hole centres of several views."""
    if len(pairs) < 2:
        raise InputError(f"{len(pairs)} view(s): extrinsics need >= 2 views of the plate in different positions")
    X = np.vstack([p.centres_mm for p in pairs])
    if len(X) < 6:
        raise EstimationError(f"only {len(X)} matched holes over all views: need >= 6")
    R, t, resid, bias = solve_pose(pairs, intrinsics)
    cam = Camera.create(intrinsics.K, intrinsics.dist, R, t, intrinsics.image_size)
    geometry, gn_cov = _view_geometry(pairs, cam, resid)
    geometry_warnings(geometry)  # refuses parallel views
    # bootstrap over views
    rng = np.random.default_rng(seed)
    samples = []
    starts = np.cumsum([0] + [len(p.centres_mm) for p in pairs])
    for _ in range(n_bootstrap):
        pick = rng.integers(0, len(pairs), len(pairs))
        if len(set(pick.tolist())) < 2:
            continue
        try:
            bb = np.vstack([bias[starts[i]:starts[i + 1]] for i in pick])
            Rb, tb, _, _ = solve_pose([pairs[i] for i in pick], intrinsics, init=(R, t), bias=bb)
        except EstimationError:
            continue
        dR = Rb @ R.T  # small rotation in the camera frame
        w = _rvec(dR)
        # X_cam' = dR X_cam + tb - dR t: the perturbation (w, d) of camera-frame points
        samples.append(np.r_[np.degrees(w), tb - t, w, tb - dR @ t])
    samples = np.array(samples)
    std_v = samples[:, :6].std(axis=0, ddof=1) if len(samples) > 2 else np.full(6, np.nan)
    pose_cov = np.cov(samples[:, 6:].T) if len(samples) > 2 else None
    std = dict(zip(("rx_deg", "ry_deg", "rz_deg", "tx_mm", "ty_mm", "tz_mm"), map(float, std_v)))
    geometry["bootstrap_rotation_std_deg"] = float(np.max(std_v[:3]))
    if pose_cov is not None:
        Xm_cam = cam.to_camera(X).mean(0)
        geometry["bootstrap_scale_std_ppm"] = scale_std_ppm(pose_cov, Xm_cam)
        pose_cov, geometry["pose_cov_inflation"] = _no_smaller_than(pose_cov, gn_cov, Xm_cam)
    warnings = geometry_warnings(geometry, residual_mm=float(np.sqrt(np.mean(
        _ray_distance_mm(cam, X, np.vstack([p.uv_px for p in pairs]) - bias) ** 2))))
    rms = float(np.sqrt(np.mean(np.sum(resid ** 2, axis=1))))
    res3 = _ray_distance_mm(cam, X, np.vstack([p.uv_px for p in pairs]) - bias)
    per_view, i0 = [], 0
    for p in pairs:
        k = len(p.centres_mm)
        r = resid[i0:i0 + k]
        per_view.append({"view": p.name, "holes_cloud": p.n_cloud, "holes_image": p.n_image, "matched": k,
                         "levels": 1 if p.level is None else int(len(np.unique(p.level))),
                         "rms_px": float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))),
                         "residual_mm": float(np.sqrt(np.mean(res3[i0:i0 + k] ** 2)))})
        i0 += k
    med = np.median([v["rms_px"] for v in per_view])
    for v in per_view:
        if v["rms_px"] > 4 * med and v["rms_px"] > 0.2:
            warnings.append(f"{v['view']}: rms {v['rms_px']:.2f} px is {v['rms_px'] / med:.1f}x the median view's")
    res3_rms = float(np.sqrt(np.mean(res3 ** 2)))
    if res3_rms > 0.1:
        raise EstimationError(f"the cloud's hole centres lie {1000 * res3_rms:.0f} um (rms) from their camera rays "
                              f"(worst view {max(per_view, key=lambda v: v['residual_mm'])['view']}): the pairs or "
                              f"the intrinsics are wrong")
    if res3_rms > 0.03:
        warnings.append(f"the cloud's hole centres lie {1000 * res3_rms:.0f} um (rms) from their camera rays: "
                        f"a coarse probe or poorly seen rims; use more views")
    return ExtrinsicsCalibration(cam, rms, res3_rms, std, per_view, float(np.abs(bias).max()), len(X), warnings,
                                 pose_cov=pose_cov, geometry=geometry)


# The views constrain the rotation only when the plate changes height or tilt between them: with every
# hole centre on nearly one plane, a rotation of the camera and a translation across the optical axis
# move the image alike. Height changes and tilts of 8-15 deg both help (a tilted plate's rim centres are
# unbiased once the cloud's points are placed on the top plane along the probe's rays).
MIN_TILT_SPREAD_DEG = 1.0      # below this and MIN_DEPTH_SPREAD_MM: the views are parallel, refused
MIN_DEPTH_SPREAD_MM = 1.0
GOOD_TILT_SPREAD_DEG = 10.0    # advice when the predicted rotation std is above MAX_ROTATION_STD_DEG
GOOD_HEIGHT_STEP_MM = 5.0
MAX_ROTATION_STD_DEG = 0.005 / 3


def view_geometry(pairs: list[ViewPairs], cam: Camera, resid: np.ndarray) -> dict:
    """The views' spread and the rotation std the Gauss-Newton covariance of the pose predicts
    (:func:`_view_geometry`'s dict)."""
    return _view_geometry(pairs, cam, resid)[0]


def _view_geometry(pairs: list[ViewPairs], cam: Camera, resid: np.ndarray) -> tuple[dict, np.ndarray | None]:
    """The views' spread and the rotation std the Gauss-Newton covariance of the pose predicts.

    ``tilt_spread_deg``: the largest angle between two views' plate normals; ``depth_spread_mm``: the rms
    distance of all hole centres from one best-fit plane (0: every view shows the same plane);
    ``predicted_rotation_std_deg``: from the Jacobian
    of the image residuals in the perturbation (w, d) of camera-frame points, scaled by their rms; and that
    (6, 6) covariance of (w, d) itself (None where J^T J is singular)."""
    normals = np.array([p.plane.normal for p in pairs], float)
    cosang = np.clip(np.abs(normals @ normals.T), 0, 1)
    tilt = float(np.degrees(np.arccos(cosang)).max())
    Xc = cam.to_camera(np.vstack([p.centres_mm for p in pairs]))
    # rms distance of all hole centres from one best-fit plane: 0 when every view shows the same plane
    depth = float(np.linalg.svd(Xc - Xc.mean(0), compute_uv=False)[2] / np.sqrt(len(Xc)))
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
    # d(u, v) / d(w, d) of a pinhole projection of X + w x X + d (distortion left out: a conditioning figure)
    J = []
    for i in range(len(Xc)):
        dX = np.hstack([-_skew(Xc[i]), np.eye(3)])  # dX/dw = -[X]x, dX/dd = I
        du = fx * (dX[0] / z[i] - x[i] * dX[2] / z[i] ** 2)
        dv = fy * (dX[1] / z[i] - y[i] * dX[2] / z[i] ** 2)
        J += [du, dv]
    J = np.array(J)
    sigma = float(np.sqrt(np.mean(np.asarray(resid, float) ** 2)))
    try:
        cov = sigma ** 2 * np.linalg.inv(J.T @ J)
        rot = float(np.degrees(np.sqrt(np.max(np.diag(cov)[:3]))))
        scale = scale_std_ppm(cov, Xc.mean(0))
    except np.linalg.LinAlgError:
        cov, rot, scale = None, float("inf"), float("inf")
    return {"tilt_spread_deg": tilt, "depth_spread_mm": depth, "predicted_rotation_std_deg": rot,
            "predicted_scale_std_ppm": scale, "views": len(pairs)}, cov


def _no_smaller_than(boot_cov: np.ndarray, gn_cov: np.ndarray | None, X_mm: np.ndarray):
    """The bootstrap covariance scaled up (by a factor on the whole matrix, its shape kept) until neither
    its largest rotation std nor its scale std at the data ``X_mm`` is below the Gauss-Newton prediction's:
    a bootstrap over few views can understate them (rig 2001, 8 views: scale std 55 ppm bootstrap, 85
    predicted, error -120).  Returns (covariance, factor on the std)."""
    if gn_cov is None or not np.all(np.isfinite(gn_cov)):
        return boot_cov, 1.0
    rot_b, rot_g = np.sqrt(np.max(np.diag(boot_cov)[:3])), np.sqrt(np.max(np.diag(gn_cov)[:3]))
    sc_b, sc_g = scale_std_ppm(boot_cov, X_mm), scale_std_ppm(gn_cov, X_mm)
    k = max(1.0, rot_g / rot_b if rot_b > 0 else 1.0, sc_g / sc_b if sc_b > 0 else 1.0)
    return boot_cov * k ** 2, float(k)


def scale_std_ppm(cov: np.ndarray, X_mm: np.ndarray) -> float:
    """The relative std (ppm) of the camera's distance to the point ``X_mm`` (camera frame, the data's
    centre) under the pose covariance ``cov`` of the perturbation (w rad, d mm): the scale error of lengths
    that `measure` takes from the image at that distance.  The hole layout's size in the cloud against its
    size in the image is what fixes that distance, so the cloud centres' noise over the layout's extent
    sets it."""
    G = np.hstack([-_skew(np.asarray(X_mm, float)), np.eye(3)])  # the displacement w x X + d at X
    return float(1e6 * np.sqrt(max((G @ cov @ G.T)[2, 2], 0.0)) / X_mm[2])


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], float)


def geometry_warnings(g: dict, residual_mm: float | None = None) -> list:
    """Refuse parallel views (EstimationError); warn with what to capture when the rotation is poorly
    constrained (the larger of the predicted and the bootstrap std above ``MAX_ROTATION_STD_DEG``): tilt
    the plate when the views barely tilt, else the hole centres in the cloud limit the pose."""
    if g["tilt_spread_deg"] < MIN_TILT_SPREAD_DEG and g["depth_spread_mm"] < MIN_DEPTH_SPREAD_MM:
        raise EstimationError(
            f"the {g['views']} views are parallel (plate tilt spread {g['tilt_spread_deg']:.2f} deg, depth spread "
            f"{g['depth_spread_mm']:.2f} mm): the pose is not constrained; raise or lower the plate by >= "
            f"{GOOD_HEIGHT_STEP_MM:.0f} mm between views (or tilt it by >= {GOOD_TILT_SPREAD_DEG:.0f} deg in at least "
            "2 views)")
    rot = max(g["predicted_rotation_std_deg"], g.get("bootstrap_rotation_std_deg", 0.0))
    if not rot > MAX_ROTATION_STD_DEG:
        return []
    what = (f"raise or lower the plate by >= {GOOD_HEIGHT_STEP_MM:.0f} mm between views (or tilt it by >= "
            f"{GOOD_TILT_SPREAD_DEG:.0f} deg in at least 2 views)"
            if g["depth_spread_mm"] < GOOD_HEIGHT_STEP_MM / 2 and g["tilt_spread_deg"] < GOOD_TILT_SPREAD_DEG else
            "the views' geometry is adequate: the cloud's hole centres limit the pose"
            + (f" (they lie {1000 * residual_mm:.0f} um rms from their camera rays)" if residual_mm is not None else "")
            + "; add views, or use a finer 3-D sensor setting or larger holes")
    return [f"the rotation is constrained to {rot:.4f} deg only (1 sigma, the larger of the predicted and the "
            f"bootstrap std; plate tilt spread {g['tilt_spread_deg']:.1f} deg, depth spread "
            f"{g['depth_spread_mm']:.1f} mm): {what}; `measure` includes it in its calibration term"]


CLOUD_Z = ("auto", "away", "up")


def _turned(p: ViewPairs, F: np.ndarray) -> ViewPairs:
    """A view's pairs with their 3-D data turned by ``F`` (``F = F^-1``; the plane n . X = d keeps d)."""
    from dataclasses import replace

    pl = replace(p.plane, normal=F @ np.asarray(p.plane.normal, float), inlier_mask=None)
    return replace(p, centres_mm=p.centres_mm @ F.T, plane=pl)


def _camera_on_minus_z(pairs: list[ViewPairs], intrinsics: Camera) -> bool:
    """True when the pose from ``pairs`` puts the camera's centre (-R^T t) on the -z side of the hole
    centres (their median z): the side a sensor whose z points away from it sees them from."""
    R, t, _, _ = solve_pose(pairs, intrinsics, bias_rounds=0)
    return camera_z_offset_mm(R, t, np.vstack([p.centres_mm for p in pairs])[:, 2]) < 0


def pair_views(views, intrinsics: Camera, *, max_levels: int = 2, cloud_z: str = "auto"):
    """Holes of every view's cloud and image, paired; the cloud's z convention told or found.

    ``views``: ``(name, image, points_mm)`` per view.  ``cloud_z``: ``"away"`` (z along the sensor's view,
    away from it: the 3-D stage's frame), ``"up"`` (z towards the camera: a height map), or ``"auto"``: the
    clouds as given when their pose puts the camera on their -z side, else turned by :data:`Z_UP_TURN`
    (a z-up cloud over a table is read as given with the table for the plate's top, and no hole is found;
    over a void its holes do not pair with the image's, the z-up frame mirroring the sensor's in x-y, or
    where they do, their pose puts the camera on the clouds' +z side).  The 3-D stage runs in the turned frame (the
    points turned exactly: sign flips), the pairs come back in the cloud's own frame.
    Returns (pairs, ``"away"`` or ``"up"``)."""
    pairs, conv = _pair_views(views, intrinsics, max_levels=max_levels, cloud_z=cloud_z)
    return ([_turned(p, Z_UP_TURN) for p in pairs] if conv == "up" else pairs), conv


def _pair_views(views, intrinsics: Camera, *, max_levels: int, cloud_z: str):
    """:func:`pair_views` with the pairs in the frame the 3-D stage ran in (a z-up cloud's turned one)."""
    if cloud_z not in CLOUD_Z:
        raise InputError(f"`cloud_z` must be one of {', '.join(CLOUD_Z)}, got {cloud_z!r}")
    F = Z_UP_TURN
    imgs = {}

    def paired(turn: bool) -> list[ViewPairs]:
        out = []
        for name, image, pts in views:
            P = np.asarray(pts, float)
            ch = find_cloud_holes(P @ F if turn else P, view=name, max_levels=max_levels)
            if name not in imgs:
                imgs[name] = find_image_holes(image, view=name)
            out.append(match_view(ch, imgs[name], intrinsics, name))
        return out

    if cloud_z != "auto":
        return paired(cloud_z == "up"), cloud_z
    err = None
    try:
        pairs = paired(False)
        if len(pairs) < 2 or _camera_on_minus_z(pairs, intrinsics):
            return pairs, "away"
    except (NothingFoundError, EstimationError) as e:
        err = e
    try:
        turned = paired(True)
    except (NothingFoundError, EstimationError):
        if err is not None:
            raise err from None
        turned = None
    if turned is not None and _camera_on_minus_z(turned, intrinsics):
        return turned, "up"
    if err is not None:
        raise err
    raise EstimationError("the camera lies on the cloud's +z side of the plate read either way (z away or z up): "
                          "the clouds and the images do not show the same plate from one camera")


def calibrate_extrinsics_views(views, intrinsics: Camera, *, max_levels: int = 2, cloud_z: str = "auto",
                               n_bootstrap: int = 200, seed: int = 0):
    """:func:`pair_views` then :func:`calibrate_extrinsics`; returns (calibration, pairs, cloud z convention).

    The pose is solved in the frame the 3-D stage ran in (a z-up cloud's turned one, where the pairs are
    the same numbers as a z-away sensor's) and given in the cloud's own frame: ``R F``, ``t`` (exact)."""
    from dataclasses import replace

    pairs, conv = _pair_views(views, intrinsics, max_levels=max_levels, cloud_z=cloud_z)
    if conv == "away":
        return calibrate_extrinsics(pairs, intrinsics, n_bootstrap=n_bootstrap, seed=seed), pairs, conv
    F = Z_UP_TURN
    # (solved on the pairs in the turned frame, returned in the clouds' own: each turned once)
    cal = calibrate_extrinsics(pairs, intrinsics, n_bootstrap=n_bootstrap, seed=seed)
    cam = replace(cal.camera, R=cal.camera.R @ F)  # X_cam = R (F X) + t: camera-frame figures unchanged
    note = ("the clouds' z axis points towards the camera (a height map, z up): the holes were found in a frame "
            "turned 180 deg about x; the pose is given in the clouds' own frame")
    return replace(cal, camera=cam, warnings=[note] + list(cal.warnings)), [_turned(p, F) for p in pairs], conv
