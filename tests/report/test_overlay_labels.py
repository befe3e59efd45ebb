"""The overlay's labels: each beside its anchor, inside the image, none over another."""

import itertools

import numpy as np
import pytest

from fusedge.report.overlay import _overlap, place_labels


def _inside(box, W, H):
    return box[0] >= 0 and box[1] >= 0 and box[2] <= W and box[3] <= H


def test_labels_at_one_anchor_take_distinct_places():
    # Five labels anchored on the same point (a hole's centre, its CDs' midpoints nearby): the first
    # five of the eight places, no two overlapping.
    sizes = [(180, 30)] * 5
    boxes = place_labels(sizes, [(800, 600)] * 5, 1600, 1200, gap=10)
    for a, b in itertools.combinations(boxes, 2):
        assert _overlap(a, b) == 0
    assert all(_inside(b, 1600, 1200) for b in boxes)
    # each within its own size plus two gaps of the anchor
    for b in boxes:
        assert b[0] - 20 - 180 <= 800 <= b[2] + 20 + 180 and b[1] - 20 - 30 <= 600 <= b[3] + 20 + 30


def test_first_label_above_right_and_labels_at_the_border_stay_inside():
    (box,) = place_labels([(100, 20)], [(50, 50)], 640, 480, gap=10)
    assert box == pytest.approx((60, 20, 160, 40))
    boxes = place_labels([(100, 20), (100, 20)], [(635, 2), (635, 2)], 640, 480, gap=10)
    assert all(_inside(b, 640, 480) for b in boxes)
    assert _overlap(*boxes) == 0


def test_more_labels_than_places_go_further_out():
    # Twelve labels on one anchor: more than the eight places beside it, so the later ones take the
    # places one and two label heights further out; still none over another.
    rng = np.random.default_rng(0)
    sizes = [(int(w), 16) for w in rng.integers(60, 90, 12)]
    boxes = place_labels(sizes, [(400, 300)] * 12, 800, 600, gap=6)
    assert all(_inside(b, 800, 600) for b in boxes)
    for a, b in itertools.combinations(boxes, 2):
        assert _overlap(a, b) == 0


def test_crowded_small_image_least_overlap_inside():
    # Nine labels in a 200 x 120 image cannot all be apart: each still lies inside the image.
    boxes = place_labels([(80, 16)] * 9, [(100, 60)] * 9, 200, 120, gap=6)
    assert len(boxes) == 9 and all(_inside(b, 200, 120) for b in boxes)
