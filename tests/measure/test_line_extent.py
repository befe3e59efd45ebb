"""The part of a boundary's seed line that projects into the image (refine._line_extent): the same first and
last of the 4001 positions as projecting every one of them, through a lens with barrel distortion, for
lines across the image, through a corner, along an edge, and outside it."""

import numpy as np
import pytest

from fusedge.geometry.plane import PlaneFrame
from fusedge.io.calibration import camera_from_dict
from fusedge.measure.refine import _line_extent, _project_ab
from fusedge.types import Plane

CAM = camera_from_dict({"image_size": [800, 600], "K": [[900.0, 0, 400], [0, 900.0, 300], [0, 0, 1]],
                        "dist": [-0.25, 0.08, 0.0, 0.0, 0.0],
                        "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0.0, 0.0, 60.0]})
FRAME = PlaneFrame(Plane(normal=np.array([0.02, -0.03, 1.0]) / np.linalg.norm([0.02, -0.03, 1.0]), d_mm=0.5))


def _every_position(p0, d, shape):
    t = np.linspace(-200, 200, 4001)
    uv = _project_ab(CAM, FRAME, p0 + t[:, None] * d)
    H, W = shape
    ok = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > 2) & (uv[:, 0] < W - 3) & (uv[:, 1] > 2) & (uv[:, 1] < H - 3)
    return (float(t[ok].min()), float(t[ok].max())) if ok.sum() >= 2 else None


@pytest.mark.parametrize("p0, angle_deg", [
    ((0.0, 0.0), 30.0),      # through the middle
    ((3.0, -2.0), 95.0),     # steep
    ((24.0, 17.5), 135.0),   # through a corner: a short piece
    ((28.066, 21.566), 135.0),  # grazing the corner: 1.3 mm inside
    ((28.243, 21.743), 135.0),  # 0.8 mm: at most one of every 10th position inside
    ((28.42, 21.92), 135.0),    # closer still
    ((0.0, 18.2), 0.4),      # along the lower edge, slightly tilted
    ((0.0, 60.0), 10.0),     # outside the image
])
def test_line_extent_is_that_of_every_position(p0, angle_deg):
    p0 = np.asarray(p0, float)
    d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    assert _line_extent(CAM, FRAME, p0, d, (600, 800)) == _every_position(p0, d, (600, 800))


def test_line_extent_of_a_line_inside_the_image_from_end_to_end():
    """A camera 5 m away: all 400 mm of positions project into the image (no neighbours beyond the run)."""
    far = camera_from_dict({"image_size": [800, 600], "K": [[900.0, 0, 400], [0, 900.0, 300], [0, 0, 1]],
                            "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0.0, 0.0, 5000.0]})
    p0, d = np.array([5.0, -3.0]), np.array([0.8, 0.6])
    t = np.linspace(-200, 200, 4001)
    uv = _project_ab(far, FRAME, p0 + t[:, None] * d)
    assert np.all((uv[:, 0] > 2) & (uv[:, 0] < 797) & (uv[:, 1] > 2) & (uv[:, 1] < 597))
    assert _line_extent(far, FRAME, p0, d, (600, 800)) == (-200.0, 200.0)
