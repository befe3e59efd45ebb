"""Readers and writers: images, range images, point clouds, calibration, atomic output."""

from fusedge.io._atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic
from fusedge.io.clouds import read_cloud, write_cloud_npy
from fusedge.io.images import IMAGE_SUFFIXES, read_image, write_image
from fusedge.io.pcd import write_cloud_pcd
from fusedge.io.ply import write_cloud_ply
from fusedge.io.range_images import RANGE_IMAGE_SUFFIXES, read_range_image

__all__ = [
    "atomic_path",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
    "read_image",
    "write_image",
    "IMAGE_SUFFIXES",
    "read_range_image",
    "RANGE_IMAGE_SUFFIXES",
    "read_cloud",
    "write_cloud_ply",
    "write_cloud_npy",
    "write_cloud_pcd",
]
