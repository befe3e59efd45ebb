"""Calibration stage: camera intrinsics, camera-to-3-D-sensor extrinsics, fringe and laser heads,
from captures of calibration targets (boards, drilled plates)."""
