"""Fixtures of the reconstruction tests."""

import numpy as np
import pytest


@pytest.fixture
def chamfered_block():
    """A factory of a chamfered block's height (mm) over platform xy (N, 2): the block's corner at
    the origin, ``length_mm`` x ``width_mm`` x ``height_mm``, a 45 deg chamfer ``chamfer_mm`` wide
    round its top face, a ramp down at ``ramp_deg`` from ``ramp_x0_mm`` along x, and ``outside_mm``
    off the block (the stripe-end and the ICP tests' part)."""

    def make(length_mm, width_mm, height_mm, chamfer_mm, ramp_x0_mm, ramp_deg, outside_mm):
        def height(xy):
            x, y = xy[:, 0], xy[:, 1]
            e = np.minimum(np.minimum(x, length_mm - x), np.minimum(y, width_mm - y))
            h = height_mm - np.clip(chamfer_mm - e, 0.0, None)
            h = np.minimum(h, height_mm - np.clip(x - ramp_x0_mm, 0.0, None) * np.tan(np.radians(ramp_deg)))
            return np.where(e >= 0, h, outside_mm)

        return height

    return make
