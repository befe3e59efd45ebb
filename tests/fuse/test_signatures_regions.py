"""Shape signatures, corners and closed regions on rasterised polygons with known vertices."""

import cv2
import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.fuse.regions import segment_regions
from fusedge.fuse.signatures import shape_signature, snap_corners


def _outline_mask(poly, shape=(200, 220)):
    m = np.zeros(shape, np.uint8)
    cv2.polylines(m, [np.rint(poly).astype(np.int32)], True, 1, 1)
    return m > 0


@pytest.mark.parametrize("poly", [
    np.array([[30, 40], [170, 40], [170, 150], [30, 150]], float),             # rectangle
    np.array([[40, 160], [180, 150], [100, 30]], float),                        # triangle
    np.array([[30, 30], [190, 50], [160, 170], [60, 140]], float),              # convex quadrilateral
])
def test_signature_corners_of_known_polygon_exact_to_1px(poly):
    mask = _outline_mask(poly)
    regions = segment_regions(mask)
    assert len(regions) == 1
    sig = shape_signature(regions[0].boundary_px, regions[0].centroid_px)
    edge_px = np.column_stack(np.nonzero(mask)[::-1]).astype(float)
    c = snap_corners(sig.corners_px, sig.centroid_px, edge_px)
    assert len(c) == len(poly)
    # each true vertex has a detected corner within 1 px (the target), and vice versa
    d = np.linalg.norm(c[:, None] - poly[None], axis=2)
    assert d.min(axis=0).max() <= 1.0 and d.min(axis=1).max() <= 1.0


def test_region_moments_match_polygon():
    # the region boundary is traced on the drawn line: area and centroid of the polygon to within the
    # 1-px line width (area within 1 px x perimeter, centroid within 0.5 px)
    poly = np.array([[40, 160], [180, 150], [100, 30]], float)
    r = segment_regions(_outline_mask(poly))[0]
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    per = np.sum(np.linalg.norm(poly - np.roll(poly, -1, 0), axis=1))
    assert abs(r.area_px - area) < per * 1.0
    assert np.linalg.norm(r.centroid_px - poly.mean(axis=0)) < 0.5


def test_prominent_peaks_are_above_mean_of_peaks():
    poly = np.array([[30, 30], [190, 50], [160, 170], [60, 140]], float)
    r = segment_regions(_outline_mask(poly))[0]
    s = shape_signature(r.boundary_px, r.centroid_px)
    assert len(s.peak_index) >= len(s.prominent_index)
    h = shape_signature(r.boundary_px, r.centroid_px, rule="height")
    assert len(h.peak_index) >= len(h.prominent_index) >= 1
    # the paper's literal rule: prominent = distance above the mean of the peaks (0.5 px: ties)
    assert np.all(h.distance_px[h.prominent_index] >= h.distance_px[h.peak_index].mean() - 0.5)


def test_open_curve_is_not_a_region_and_bad_boundary():
    m = np.zeros((100, 100), bool)
    m[50, 10:90] = True
    assert segment_regions(m) == []
    with pytest.raises(InputError):
        shape_signature(np.zeros((3, 2)))
