"""Fusion of a 3-D model/cloud with an intensity image: project the cloud by the camera, then fuse."""

from __future__ import annotations

import numpy as np

from fusedge.fuse.pipeline import FusionOptions, FusionResult, fuse_edge_maps
from fusedge.fuse.projection import project_cloud_to_range


def fuse_cloud_edge_maps(points_mm: np.ndarray, camera, intensity: np.ndarray, *,
                         options: FusionOptions | None = None) -> FusionResult:
    """Project ``points_mm`` (N, 3) to a depth map on ``camera``'s pixel grid, then
    :func:`~fusedge.fuse.pipeline.fuse_edge_maps` it with ``intensity`` (pixels without a point are no data)."""
    rng_mm, valid = project_cloud_to_range(points_mm, camera, image_size=camera.image_size)
    return fuse_edge_maps(rng_mm, intensity, range_valid=valid, options=options)
