"""Readers and writers: images, range images, point clouds, calibration, atomic output."""

from fusedge.io._atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic

__all__ = ["atomic_path", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]
