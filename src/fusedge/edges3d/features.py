"""Group 3-D edge points into coarse features: hole rims and straight boundaries.

Holes are found topologically: connected regions of the field of view that are not the part's top
surface and do not reach the edge of the data are holes in the part; the 3-D edge points around each
give its coarse rim circle. The remaining edge points give straight boundaries by sequential RANSAC.
These coarse features only place the 2-D regions of interest; the final geometry comes from the image.
Works in 2-D coordinates of the part's top plane (:class:`fusedge.geometry.plane.PlaneFrame`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusedge.edges3d._morph import dilate, erode, label
from fusedge.edges3d.detectors import Edges3D
from fusedge.edges3d.preprocess import OrthoGrid, Segmentation, is_round
from fusedge.errors import EstimationError
from fusedge.geometry.fit2d import fit_circle, fit_line, ransac_circle, ransac_line
from fusedge.geometry.plane import PlaneFrame
from fusedge.geometry.stats import median


@dataclass(frozen=True)
class CoarseHole:
    center_ab_mm: np.ndarray  # (2,) in the plane frame
    radius_mm: float
    rms_mm: float
    n_points: int
    coverage_deg: float
    empty: bool = False       # no point inside (a hole whose floor the sensor did not see, or a gap)


@dataclass(frozen=True)
class CoarseLine:
    point_ab_mm: np.ndarray
    direction_ab: np.ndarray
    object_side: float        # +1 if the part lies on the +normal side of the line, -1 otherwise
    rms_mm: float
    n_points: int
    length_mm: float


def find_hole_regions(seg: Segmentation, pitch_mm: float, *, min_radius_mm: float,
                      occupied: np.ndarray | None = None) -> list:
    """Regions enclosed by the top surface (holes), at least ``min_radius_mm`` in size.

    Returns ``(slices, mask, empty)``: the region's bounding box in the grid, its mask there and
    whether it holds (almost) no point.
    """
    inner = erode(seg.support_mask, 2)
    not_top = seg.support_mask & ~seg.top_mask
    comp = label(not_top, connectivity=8, ordered=False)  # (the regions kept are put in raster order below)
    lab, n = comp.lab, comp.n
    if n == 0:
        return []
    touching = np.zeros(n + 1, bool)
    touching[lab[not_top & ~inner]] = True  # (marks: no sort as np.unique)
    min_area = np.pi * (min_radius_mm / pitch_mm) ** 2 * 0.5
    keep = np.flatnonzero(~touching[1:] & (comp.area[1:] >= min_area)) + 1
    # In raster order of their first cell.
    boxes = {k: comp.box(k) for k in keep.tolist()}
    out = []
    for k in sorted(boxes, key=lambda k: comp.first_cell(k, boxes[k])):
        sl = boxes[k]
        region = lab[sl] == k
        # A through-hole usually shows another surface (the table) inside. A region without points
        # is either a hole whose floor the sensor did not see or a gap in the data (a specular
        # streak): kept only when it is round (second moments), and flagged "empty" so that the
        # 2-D stage confirms it more strictly.
        empty = occupied is not None and occupied[sl][region].mean() < 0.05
        if empty and not is_round(region):
            continue
        out.append((sl, region, bool(empty)))
    return out


def group_edges(edges: Edges3D, frame: PlaneFrame, grid: OrthoGrid, seg: Segmentation, *,
                radius_cells: int = 3, min_hole_radius_mm: float = 0.4, max_hole_radius_mm: float = 12.0,
                min_line_length_mm: float = 3.0) -> tuple[list[CoarseHole], list[CoarseLine]]:
    """Split 3-D edge points into hole rims (around enclosed regions) and straight boundaries."""
    if len(edges.points_mm) == 0:
        return [], []
    p = grid.pitch_mm
    ab = frame.to_2d(edges.points_mm)
    used = np.zeros(len(ab), bool)
    holes = []
    H, W = grid.shape
    pad = radius_cells + 3
    for sl, region, empty in find_hole_regions(seg, p, min_radius_mm=min_hole_radius_mm, occupied=grid.occupied):
        y0, x0 = max(sl[0].start - pad, 0), max(sl[1].start - pad, 0)
        y1, x1 = min(sl[0].stop + pad, H), min(sl[1].stop + pad, W)
        big = np.zeros((y1 - y0, x1 - x0), bool)
        big[sl[0].start - y0 : sl[0].stop - y0, sl[1].start - x0 : sl[1].stop - x0] = region
        zone = dilate(big, pad)
        r, c = edges.cells[:, 0] - y0, edges.cells[:, 1] - x0
        inside = (r >= 0) & (r < zone.shape[0]) & (c >= 0) & (c < zone.shape[1])
        sel = np.zeros(len(ab), bool)
        sel[inside] = zone[r[inside], c[inside]]
        sel &= ~used
        if sel.sum() < 12:
            continue
        # A hole merged with a sensor gap (a specular streak touching the rim) has an appendage:
        # RANSAC finds the rim's arc first, then a robust fit on its points.
        pts = ab[sel]
        arc = ransac_circle(pts, threshold=2.0 * p, r_min=min_hole_radius_mm, r_max=max_hole_radius_mm)
        if arc.sum() < 12:
            continue
        try:
            # (a seed for the 2-D stage's region of interest: converged to 1 nm, not 1 pm)
            cf = fit_circle(pts[arc], robust=True, scale_floor=p, tol=1e-6)
        except EstimationError:
            continue
        sel = sel.copy()
        sel[np.flatnonzero(sel)[~arc]] = False
        # Generous: shadows and drop-outs cut arcs out of 3-D rims; the 2-D stage confirms or rejects.
        if not (min_hole_radius_mm <= cf.radius <= max_hole_radius_mm) or cf.coverage_deg < 200:
            continue
        used |= sel
        holes.append(CoarseHole(cf.center, cf.radius, cf.rms, cf.n_points, cf.coverage_deg, empty))
    lines = []
    top_cells = np.flatnonzero(seg.top_mask & grid.occupied)
    top_ab = frame.to_2d(grid.xyz_mm.reshape(-1, 3).take(top_cells[:: max(1, len(top_cells) // 20000)], axis=0))
    rest_idx = np.flatnonzero(~used)
    for k in range(4):
        if len(rest_idx) < 12:
            break
        inl = ransac_line(ab[rest_idx], threshold=2.5 * p, rng=k)
        if inl.sum() < 12:
            break
        lf = fit_line(ab[rest_idx[inl]], robust=True, scale_floor=p)
        # A boundary is long and dense (about one edge point per cell along it).
        if lf.length < min_line_length_mm or lf.n_points < 0.3 * lf.length / p:
            break
        side = _object_side(lf, top_ab)
        lf_point = _outer_envelope(lf, side, ab[rest_idx], reach_mm=max(0.6, 6 * p))
        lines.append(CoarseLine(lf_point, lf.direction, side, lf.rms, lf.n_points, lf.length))
        rest_idx = rest_idx[~inl]
    return holes, lines


def _outer_envelope(lf, side: float, pts_ab: np.ndarray, *, reach_mm: float, bin_mm: float = 1.0) -> np.ndarray:
    """The line moved out to where the top surface ends: the median over 1 mm stretches of the
    outermost edge point within ``reach_mm`` of the fitted line. Drop-outs and mixed points in the
    sensor's diffraction band eat into the border of the top surface, so the fit through all border
    cells lies inside the edge; the outermost surviving cells of each stretch lie within about a
    cell of it."""
    out_dir = -float(side) * lf.normal
    rel = pts_ab - lf.point
    off = rel @ out_dir
    along = rel @ lf.direction
    near = np.abs(off) < reach_mm
    if near.sum() < 12:
        return lf.point
    b = np.floor((along[near] - along[near].min()) / bin_mm).astype(int)
    o = off[near]
    order = np.lexsort((o, b))
    last = np.r_[b[order][1:] != b[order][:-1], True]
    maxima = o[order][last]
    if len(maxima) < 3:
        return lf.point
    return lf.point + float(median(maxima)) * out_dir


def _object_side(lf, top_ab: np.ndarray) -> float:
    """+1 if the part's top surface lies on the +normal side of the line (cells within 5 mm decide)."""
    if len(top_ab) == 0:
        return 1.0
    s = (top_ab - lf.point) @ lf.normal
    near = np.abs(s) < 5.0
    s = s[near] if near.sum() > 100 else s
    return 1.0 if np.mean(s > 0) >= 0.5 else -1.0
