"""Writing of triangle meshes: binary PLY and binary STL, in the layouts trimesh writes, with NumPy."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fusedge.io._atomic import atomic_path


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals of the triangles ``faces`` (vertex indices) of ``vertices`` (V, 3); zero for
    a degenerate face."""
    v = np.asarray(vertices, np.float64)[faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a triangle mesh atomically, by the suffix: ``.ply`` binary little-endian (float32 x y z,
    uchar/int face lists) or ``.stl`` binary (float32, with the face normals).

    Parameters
    ----------
    path : path-like
        Output file, ``.ply`` or ``.stl``.
    vertices : ndarray (V, 3)
        Vertex coordinates, mm.
    faces : ndarray (F, 3) int
        Vertex indices of each triangle.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    ext = path.suffix.lower()
    v32 = np.asarray(vertices).astype("<f4")
    if ext == ".ply":
        head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v32)}\nproperty float x\n"
                f"property float y\nproperty float z\nelement face {len(faces)}\n"
                "property list uchar int vertex_indices\nend_header\n").encode("ascii")
        f = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        f["n"], f["v"] = 3, faces
        body = [v32.tobytes(), f.tobytes()]
    elif ext == ".stl":
        head = bytes(80) + np.uint32(len(faces)).astype("<u4").tobytes()
        t = np.zeros(len(faces), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        t["n"], t["v"] = face_normals(vertices, faces), np.asarray(vertices)[faces]
        body = [t.tobytes()]
    else:
        raise ValueError(f"unknown mesh file type {ext!r}: ply or stl")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(head)
            for part in body:
                fh.write(part)
    return path
