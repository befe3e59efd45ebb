"""Group 3-D edge points into coarse features: hole rims (closed circles) and straight boundaries.

Works in 2-D coordinates of the part's top plane (:class:`fusedge.geometry.plane.PlaneFrame`).
These coarse features only place the 2-D regions of interest; the final geometry comes from the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from fusedge.edges3d.detectors import Edges3D
from fusedge.errors import EstimationError
from fusedge.geometry.plane import PlaneFrame
from fusedge.geometry.fit2d import fit_circle, fit_line, ransac_line


@dataclass(frozen=True)
class CoarseHole:
    center_ab_mm: np.ndarray  # (2,) in the plane frame
    radius_mm: float
    rms_mm: float
    n_points: int
    coverage_deg: float


@dataclass(frozen=True)
class CoarseLine:
    point_ab_mm: np.ndarray
    direction_ab: np.ndarray
    object_side: float        # +1 if the part lies on the +normal side of the line, -1 otherwise
    rms_mm: float
    n_points: int
    length_mm: float


def group_edges(edges: Edges3D, frame: PlaneFrame, top_points_mm: np.ndarray, grid_pitch_mm: float, *,
                min_hole_radius_mm: float = 0.4, max_hole_radius_mm: float = 12.0,
                min_line_length_mm: float = 3.0) -> tuple[list[CoarseHole], list[CoarseLine]]:
    """Split 3-D edge points into hole rims and straight boundaries.

    Connected groups of edge cells (8-connected after a 2-cell dilation that bridges drop-outs) that a
    circle fits (rms < 15 % of r, >= 300 degrees covered) are holes; the remaining groups give up to
    four straight lines each by sequential RANSAC (>= ``min_line_length_mm`` long).
    """
    if len(edges.points_mm) == 0:
        return [], []
    lab, n = ndimage.label(ndimage.binary_dilation(edges.mask, iterations=2), structure=np.ones((3, 3)))
    comp = lab[edges.cells[:, 0], edges.cells[:, 1]]
    ab = frame.to_2d(edges.points_mm)
    holes, lines = [], []
    top_ab = frame.to_2d(top_points_mm[:: max(1, len(top_points_mm) // 20000)])
    for k in range(1, n + 1):
        sel = comp == k
        pts = ab[sel]
        if len(pts) < 12:
            continue
        ext = np.ptp(pts, axis=0).max()
        if ext < 2 * min_hole_radius_mm:
            continue
        try:
            cf = fit_circle(pts, robust=True, scale_floor=grid_pitch_mm)
        except EstimationError:
            cf = None
        if (cf is not None and min_hole_radius_mm <= cf.radius <= max_hole_radius_mm
                and cf.rms < 0.15 * cf.radius and cf.coverage_deg >= 300 and cf.n_points >= 0.7 * len(pts)):
            holes.append(CoarseHole(cf.center, cf.radius, cf.rms, cf.n_points, cf.coverage_deg))
            continue
        rest = pts
        for _ in range(4):
            if len(rest) < 12:
                break
            inl = ransac_line(rest, threshold=2.5 * grid_pitch_mm, rng=k)
            if inl.sum() < 12:
                break
            lf = fit_line(rest[inl], robust=True, scale_floor=grid_pitch_mm)
            if lf.length < min_line_length_mm:
                break
            side = _object_side(lf, top_ab)
            lines.append(CoarseLine(lf.point, lf.direction, side, lf.rms, lf.n_points, lf.length))
            rest = rest[~inl]
    return holes, lines


def _object_side(lf, top_ab: np.ndarray) -> float:
    """+1 if the part's top surface lies on the +normal side of the line (cells within 5 mm decide)."""
    if len(top_ab) == 0:
        return 1.0
    s = (top_ab - lf.point) @ lf.normal
    near = np.abs(s) < 5.0
    s = s[near] if near.sum() > 100 else s
    return 1.0 if np.mean(s > 0) >= 0.5 else -1.0
