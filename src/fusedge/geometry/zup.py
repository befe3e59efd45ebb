"""A cloud's z convention: z away from the sensor (the 3-D stages' frame) or z up towards the camera.

A profiler's height map has its z axis pointing towards the camera; the 3-D stages assume z along the
sensor's view, away from it. :data:`Z_UP_TURN` takes one into the other (180 deg about x: sign flips,
exact, its own inverse), and :func:`camera_z_offset_mm` tells which one a cloud is in from a camera pose:
`measure` tells it from the calibration, `calibrate` from the pose its hole pairs give.
"""

from __future__ import annotations

import numpy as np

from fusedge.geometry.stats import median

#: The turn from a cloud whose z axis points towards the camera (z up) into the frame the 3-D stages
#: assume (z along the sensor's view, away from it): 180 deg about x, its own inverse.
Z_UP_TURN = np.diag([1.0, -1.0, -1.0])


def camera_z_offset_mm(R: np.ndarray, t: np.ndarray, z_mm: np.ndarray) -> float:
    """The camera centre's z (``-R^T t`` in the points' frame, for ``X_cam = R X + t``) minus the median of
    the points' finite ``z_mm``: > 0 with the camera on the points' +z side (z up, towards the camera),
    < 0 on their -z side (z away from it); NaN where no z is finite."""
    z = np.asarray(z_mm, float).ravel()
    z = z[np.isfinite(z)]
    if not len(z):
        return float("nan")
    return float(-(np.asarray(R)[:, 2] @ np.asarray(t))) - float(median(z))
