"""Geometry shared by every stage: camera model, planes, DLT, transform fitting."""

from fusedge.geometry.camera import Camera
from fusedge.geometry.plane import fit_plane
from fusedge.geometry.dlt import DLTResult, estimate_projection_dlt
from fusedge.geometry.transforms import (
    TransformFit,
    apply_transform,
    fit_affine,
    fit_projective,
    fit_rigid,
    fit_similarity,
    fit_transform,
    horn_quaternion,
)

__all__ = [
    "Camera", "fit_plane", "DLTResult", "estimate_projection_dlt", "TransformFit", "apply_transform",
    "fit_affine", "fit_projective", "fit_rigid", "fit_similarity", "fit_transform", "horn_quaternion",
]
