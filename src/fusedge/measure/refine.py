"""3-D-guided 2-D refinement of one hole or one boundary line (the 2018 method's steps 3-5, then beyond).

A coarse feature (from the 3-D edges, or from a 2-D Hough detection) gives a region of interest in the
image. Inside it: Canny edges refined to sub-pixel positions, filtered by the direction of their normal,
back-projected through the calibrated (distorted) camera onto the part's top plane, a Hough vote in the
plane seeded by the coarse geometry (radius about the coarse centre for a hole, offset along the normal
for a line, counted as angular/length coverage so that a fibre segment cannot outvote a whole rim), and
finally a robust geometric fit in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusedge.edges2d.subpixel import SubpixelEdges, canny_subpixel
from fusedge.errors import EstimationError
from fusedge.geometry.camera import Camera
from fusedge.geometry.fit2d import CircleFit, LineFit, circumcircles, fit_circle, fit_line
from fusedge.geometry.plane import PlaneFrame


@dataclass(frozen=True)
class RefinedHole:
    fit: CircleFit
    edges: SubpixelEdges          # accepted edge points (image)
    roi_px: list                  # polygons (K, 2) outlining the ROI
    mm_per_px: float
    polarity: int                 # +1: brighter outside the hole


@dataclass(frozen=True)
class RefinedLine:
    fit: LineFit
    edges: SubpixelEdges
    roi_px: list
    mm_per_px: float
    polarity: int


def _project_ab(cam: Camera, frame: PlaneFrame, ab: np.ndarray) -> np.ndarray:
    return cam.project(frame.to_3d(ab))


def _roi_mask(polys_in: list, polys_out: list, image_shape) -> tuple[np.ndarray, tuple]:
    """Mask of (union of polys_in) minus (union of polys_out), on its bounding box."""
    H, W = image_shape[:2]
    allp = np.vstack([p for p in polys_in if len(p)])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if len(allp) == 0:
        return np.zeros((0, 0), bool), (0, 0, 0, 0)
    x0, y0 = np.floor(allp.min(0)).astype(int) - 2
    x1, y1 = np.ceil(allp.max(0)).astype(int) + 3
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 - x0 < 5 or y1 - y0 < 5:
        return np.zeros((0, 0), bool), (0, 0, 0, 0)
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    shift = np.array([x0, y0], float)
    def pts(p):
        q = p[np.all(np.isfinite(p), axis=1)] - shift
        return [np.round(q * 16).astype(np.int32)]
    for p in polys_in:
        cv2.fillPoly(m, pts(p), 1, lineType=cv2.LINE_8, shift=4)
    for p in polys_out:
        cv2.fillPoly(m, pts(p), 0, lineType=cv2.LINE_8, shift=4)
    return m.astype(bool), (x0, y0, x1, y1)


def _backproject(cam, frame, e: SubpixelEdges):
    X = cam.intersect_plane(e.uv_px, frame.plane)
    ok = np.all(np.isfinite(X), axis=1)
    return frame.to_2d(X[ok]), ok


def _roi_edges(image, cam, frame, polys_in, polys_out, sigma_px, what):
    """Sub-pixel Canny edges inside the ROI and their plane coordinates (mm)."""
    mask, bbox = _roi_mask(polys_in, polys_out, image.shape)
    if mask.size == 0:
        raise EstimationError(f"{what} ROI falls outside the image")
    e = canny_subpixel(image, mask=mask, bbox=bbox, sigma_px=sigma_px)
    if len(e) < 12:
        raise EstimationError(f"no 2-D edges in the {what}'s region of interest")
    ab, ok = _backproject(cam, frame, e)
    return e.select(ok), ab


def _image_direction(cam, frame, ab, dir_ab, uv):
    """Unit image direction of the plane direction ``dir_ab`` at plane points ``ab`` (pixels ``uv``)."""
    step_mm = 0.01
    uv2 = _project_ab(cam, frame, ab + step_mm * dir_ab)
    d = uv2 - uv
    L = np.linalg.norm(d, axis=1)
    return d / np.maximum(L, 1e-12)[:, None], step_mm / np.maximum(L, 1e-12)


def _coverage_vote(values, sectors, n_sectors, lo, hi, bin_w, halfwidth_bins=2):
    """For each value bin in [lo, hi): how many sectors hold a value within +-halfwidth bins."""
    nb = max(int(np.ceil((hi - lo) / bin_w)), 1)
    b = np.floor((values - lo) / bin_w).astype(int)
    ok = (b >= 0) & (b < nb)
    occ = np.zeros((nb, n_sectors), bool)
    occ[b[ok], sectors[ok]] = True
    # dilate along the value axis
    k = halfwidth_bins
    dil = occ.copy()
    for s in range(1, k + 1):
        dil[s:] |= occ[:-s]
        dil[:-s] |= occ[s:]
    cov = dil.sum(1)
    return cov, lo + (np.arange(nb) + 0.5) * bin_w


def _inliers_of(fit, sel: np.ndarray) -> np.ndarray:
    """The fit's inlier flags spread back onto the full point set (False outside ``sel``)."""
    out = np.zeros(len(sel), bool)
    out[np.flatnonzero(sel)[fit.inliers]] = True
    return out


def _window(residuals: np.ndarray, scale_mm_per_px: float) -> float:
    """Re-selection half-width: 4 robust sigmas of the inliers' residuals, within 0.5-3 px.

    From the robust scale (MAD), never the RMS, so that outliers cannot widen their own window.
    """
    if len(residuals) < 3:
        return 3 * scale_mm_per_px
    sig = 1.4826 * np.median(np.abs(residuals - np.median(residuals)))
    return float(np.clip(4 * sig, 0.5 * scale_mm_per_px, 3 * scale_mm_per_px))


def _vote_both_polarities(cosang, cmin, values, sectors, n_sec, lo, hi, bin_w):
    """Coverage vote for edges whose normal agrees with +expected (bright outside / on the part) and
    with -expected; returns the better ``(coverage, polarity, value, keep_mask)`` or None."""
    best = None
    for pol in (1, -1):
        keep = pol * cosang > cmin
        if keep.sum() < 12:
            continue
        cov, centers = _coverage_vote(values[keep], sectors[keep], n_sec, lo, hi, bin_w)
        i = int(np.argmax(cov))
        if best is None or cov[i] > best[0]:
            best = (int(cov[i]), pol, float(centers[i]), keep)
    return best


def _ransac_rim(pts: np.ndarray, c0, r_in, r_out, search, scale, n_sec, *, n_hyp: int = 600, rng=0):
    """Best circle (coverage, centre, radius) through 3 of ``pts``, centre within ``search`` of ``c0``."""
    n = len(pts)
    if n < 12:
        return None
    rng = np.random.default_rng(rng)
    idx = rng.integers(0, n, size=(n_hyp, 3))
    cen, rad, ok = circumcircles(pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]])
    ok &= (rad >= r_in) & (rad <= r_out) & (np.hypot(*(cen - c0).T) <= search)
    cen, rad = cen[ok], rad[ok]
    if len(cen) == 0:
        return None
    tol = 1.0 * scale
    best = None
    for k in range(0, len(cen), 100):
        cc, rr = cen[k : k + 100], rad[k : k + 100]
        rel = pts[None, :, :] - cc[:, None, :]
        dist = np.hypot(rel[..., 0], rel[..., 1])
        inl = np.abs(dist - rr[:, None]) < tol
        sec = (np.floor((np.arctan2(rel[..., 1], rel[..., 0]) + np.pi) / (2 * np.pi) * n_sec).astype(int) % n_sec)
        occ = np.zeros((len(cc), n_sec), bool)
        h_idx = np.broadcast_to(np.arange(len(cc))[:, None], inl.shape)
        occ[h_idx[inl], sec[inl]] = True
        cov = occ.sum(1)
        j = int(np.argmax(cov))
        if best is None or cov[j] > best[0]:
            best = (int(cov[j]), cc[j].copy(), float(rr[j]))
    return best


def refine_hole(image, cam: Camera, frame: PlaneFrame, center_ab, radius_mm, *, inner_mm, outer_mm,
                sigma_px=1.0, max_angle_deg=30.0, polarity: int | None = None,
                min_coverage: float = 0.4) -> RefinedHole:
    """Measure one hole's rim in the image, seeded by a coarse circle in the plane.

    ``polarity`` +1 requires the part to be brighter than the hole (-1 darker; None: either), and
    ``min_coverage`` is the fraction of the rim's angular sectors that must hold edge points.
    Raises EstimationError when no rim is found in the ROI.
    """
    c0 = np.asarray(center_ab, float)
    r_in = max(radius_mm - inner_mm, 0.25 * radius_mm)
    r_out = radius_mm + outer_mm
    th = np.linspace(0, 2 * np.pi, 721)
    circ = np.column_stack([np.cos(th), np.sin(th)])
    poly_out = _project_ab(cam, frame, c0 + r_out * circ)
    poly_in = _project_ab(cam, frame, c0 + r_in * circ)
    e, ab = _roi_edges(image, cam, frame, [poly_out], [poly_in], sigma_px, "hole")
    # Local linear map from plane directions to image directions at every edge point.
    n_pts = len(ab)
    Ju, mm_u = _image_direction(cam, frame, ab, np.tile([1.0, 0.0], (n_pts, 1)), e.uv_px)
    Jv, mm_v = _image_direction(cam, frame, ab, np.tile([0.0, 1.0], (n_pts, 1)), e.uv_px)
    Ju, Jv = Ju / mm_u[:, None], Jv / mm_v[:, None]  # px per mm
    scale = float(np.median(np.r_[mm_u, mm_v]))
    cmin = np.cos(np.radians(max_angle_deg))
    n_sec = 90

    def expected_cos(c):
        rel_c = ab - c
        d_c = np.hypot(rel_c[:, 0], rel_c[:, 1])
        rad = rel_c / np.maximum(d_c, 1e-12)[:, None]
        img = Ju * rad[:, :1] + Jv * rad[:, 1:]
        img /= np.maximum(np.linalg.norm(img, axis=1), 1e-12)[:, None]
        sec = np.floor((np.arctan2(rel_c[:, 1], rel_c[:, 0]) + np.pi) / (2 * np.pi) * n_sec).astype(int) % n_sec
        return np.einsum("ij,ij->i", e.normal, img), d_c, sec

    # Hough vote seeded by the 3-D circle: radius about the coarse centre, within the ROI, scored by
    # the angular coverage of each radius bin (a fibre segment cannot outvote a whole rim).
    search = min(0.35, 0.5 * radius_mm)
    cosang, dist_c, sec_c = expected_cos(c0)
    best = _vote_both_polarities(cosang, cmin, dist_c, sec_c, n_sec, r_in, r_out, 0.5 * scale)
    best_c = c0
    if best is None or best[0] < 0.75 * n_sec:
        # The coarse centre does not see most of a rim (drop-outs or shadows cut into the 3-D rim):
        # RANSAC circles through three edge points of either polarity, scored by the angular
        # coverage of their points within 1 px; the rim (a full circle) outscores the wall/bottom-rim
        # edge (half a circle), highlights and fibres.
        for pol in (1, -1):
            keep = pol * cosang > cmin
            cand = _ransac_rim(ab[keep], c0, r_in, r_out, search, scale, n_sec)
            if cand is None:
                continue
            cov, c, r = cand
            if best is None or cov > best[0]:
                best, best_c = (cov, pol, r, keep), c
        if best is not None:
            cosang, _, _ = expected_cos(best_c)
            best = (best[0], best[1], best[2], best[1] * cosang > cmin)
    if best is not None and polarity is not None and best[1] != polarity:
        raise EstimationError("the closed edge in the region of interest is brighter inside (a highlight)")
    if best is None or best[0] < min_coverage * n_sec:
        raise EstimationError("no closed rim found in the hole's region of interest")
    c0 = best_c
    _, dist, _ = expected_cos(c0)
    _, pol, r0, keep = best
    sel = keep & (np.abs(dist - r0) < 3 * scale)
    fit = fit_circle(ab[sel], init=(c0, r0), robust=True, scale_floor=0.02 * scale)
    for _ in range(2):
        d2 = np.hypot(*(ab - fit.center).T) - fit.radius
        sel = keep & (np.abs(d2) < _window(d2[sel & _inliers_of(fit, sel)], scale))
        fit = fit_circle(ab[sel], init=(fit.center, fit.radius), robust=True, scale_floor=0.02 * scale)
    idx = np.flatnonzero(sel)[fit.inliers]
    return RefinedHole(fit=fit, edges=e.select(idx), roi_px=[poly_out, poly_in], mm_per_px=scale, polarity=pol)


def refine_line(image, cam: Camera, frame: PlaneFrame, point_ab, direction_ab, *, object_side: float | None,
                inner_mm, outer_mm, sigma_px=1.0, max_angle_deg=30.0) -> RefinedLine:
    """Measure one straight boundary in the image, seeded by a coarse line in the plane.

    ``object_side`` (+1/-1: the part lies on the +normal/-normal side) makes the ROI asymmetric
    (``outer_mm`` onto the part, ``inner_mm`` off it); None for a symmetric ROI of ``inner_mm``.
    """
    p0 = np.asarray(point_ab, float)
    d = np.asarray(direction_ab, float)
    d = d / np.linalg.norm(d)
    nrm = np.array([-d[1], d[0]])
    s = 1.0 if object_side is None else float(np.sign(object_side) or 1.0)
    lo, hi = (-inner_mm, outer_mm) if object_side is not None else (-inner_mm, inner_mm)
    # Extent along the line that projects into the image.
    t = np.linspace(-200, 200, 4001)
    uv = _project_ab(cam, frame, p0 + t[:, None] * d)
    H, W = image.shape[:2]
    inside = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > 2) & (uv[:, 0] < W - 3) & (uv[:, 1] > 2) & (uv[:, 1] < H - 3)
    if inside.sum() < 2:
        raise EstimationError("line ROI falls outside the image")
    t = np.linspace(t[inside].min(), t[inside].max(), 200)
    side_a = _project_ab(cam, frame, p0 + t[:, None] * d + (s * hi) * nrm)
    side_b = _project_ab(cam, frame, p0 + t[:, None] * d + (s * lo) * nrm)
    poly = np.vstack([side_a, side_b[::-1]])
    e, ab = _roi_edges(image, cam, frame, [poly], [], sigma_px, "boundary")
    off = (ab - p0) @ (s * nrm)
    along = (ab - p0) @ d
    duv, mm_per_px = _image_direction(cam, frame, ab, np.tile(s * nrm, (len(ab), 1)), e.uv_px)
    scale = float(np.median(mm_per_px))
    cosang = np.einsum("ij,ij->i", e.normal, duv)
    cmin = np.cos(np.radians(max_angle_deg))
    L = max(float(t.max() - t.min()), 1e-6)
    n_sec = int(np.clip(L / 0.25, 8, 400))
    sectors = np.clip(((along - t.min()) / L * n_sec).astype(int), 0, n_sec - 1)
    best = _vote_both_polarities(cosang, cmin, off, sectors, n_sec, lo, hi, 0.5 * scale)
    if best is None or best[0] < 0.3 * n_sec:
        raise EstimationError("no straight boundary found in its region of interest")
    _, pol, o0, keep = best
    sel = keep & (np.abs(off - o0) < 3 * scale)
    fit = fit_line(ab[sel], init=(p0 + o0 * s * nrm, d), robust=True, scale_floor=0.02 * scale)
    for _ in range(2):
        r = (ab - fit.point) @ fit.normal
        sel = keep & (np.abs(r) < _window(r[sel & _inliers_of(fit, sel)], scale))
        fit = fit_line(ab[sel], init=(fit.point, fit.direction), robust=True, scale_floor=0.02 * scale)
    idx = np.flatnonzero(sel)[fit.inliers]
    return RefinedLine(fit=fit, edges=e.select(idx), roi_px=[poly], mm_per_px=scale, polarity=pol)
