"""Closed regions of an edge map (the 2009 paper, section III: the segmented shapes).

A closed region is a connected set of non-edge pixels that does not touch the image border,
after a small morphological closing of the edge map (so that one-pixel gaps do not open a
shape). Each region is returned filled (holes closed), with its outer boundary traced at the
edge centre line and its area moments, which are affine-covariant (centroid and second moments
map exactly under an affine), which the invariant correspondence uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class Region:
    """One closed region of an edge map.

    Attributes
    ----------
    label : int
        Index of the region (0 = largest).
    area_px : float
        Area of the filled region (px^2), boundary at the edge centre line.
    centroid_px : ndarray (2,)
        Area centroid (x, y).
    cov_px2 : ndarray (2, 2)
        Second central moments / area (px^2).
    boundary_px : ndarray (K, 2)
        Outer boundary, ordered along the contour (x, y), integer pixels.
    bbox : tuple (x0, y0, w, h)
    """

    label: int
    area_px: float
    centroid_px: np.ndarray
    cov_px2: np.ndarray
    boundary_px: np.ndarray
    bbox: tuple

    @property
    def n_boundary(self) -> int:
        return int(len(self.boundary_px))


def segment_regions(edge_mask: np.ndarray, *, close_px: int = 1, min_area_px: float = 40.0,
                    max_area_frac: float = 0.9, max_regions: int = 64) -> list[Region]:
    """Closed regions of an edge map, largest first.

    Parameters
    ----------
    edge_mask : ndarray (H, W) bool
        Edge pixels.
    close_px : int
        Radius (px) of the dilation that closes small gaps before segmentation; the regions are
        grown back by the same radius + 0.5 px so their boundary lies on the edge centre line.
    min_area_px : float
        Smaller regions are dropped (noise, texture specks).
    max_area_frac : float
        Regions larger than this fraction of the image are dropped (background).
    max_regions : int
        At most this many (largest) regions are returned.
    """
    e = np.asarray(edge_mask, dtype=bool)
    h, w = e.shape
    if close_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
        e = cv2.dilate(e.astype(np.uint8), k) > 0
    free = (~e).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=4)
    regions = []
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 3, 2 * close_px + 3))
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1 if n > 1 else []
    for i in order:
        x0, y0, bw, bh, area = stats[i]
        if area < min_area_px or area > max_area_frac * h * w:
            continue
        if x0 == 0 or y0 == 0 or x0 + bw >= w or y0 + bh >= h:
            continue   # touches the border: not closed
        pad = close_px + 3
        xa, ya = max(0, x0 - pad), max(0, y0 - pad)
        xb, yb = min(w, x0 + bw + pad), min(h, y0 + bh + pad)
        sub = (lab[ya:yb, xa:xb] == i)
        sub = ndimage.binary_fill_holes(sub)
        sub = cv2.dilate(sub.astype(np.uint8), grow) > 0
        cs, _ = cv2.findContours(sub.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not cs:
            continue
        c = max(cs, key=cv2.contourArea)
        m = cv2.moments(c)
        if m["m00"] <= 0:
            continue
        cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
        cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
        bnd = c[:, 0, :].astype(np.float64) + [xa, ya]
        regions.append(Region(len(regions), float(m["m00"]), np.array([cx + xa, cy + ya]), cov, bnd,
                              (int(x0), int(y0), int(bw), int(bh))))
        if len(regions) >= max_regions:
            break
    # cv2 contour moments treat the boundary pixel centres as the polygon: re-sort by area
    regions.sort(key=lambda r: -r.area_px)
    return [Region(k, r.area_px, r.centroid_px, r.cov_px2, r.boundary_px, r.bbox) for k, r in enumerate(regions)]
