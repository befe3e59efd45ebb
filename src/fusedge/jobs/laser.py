"""The laser job: a laser-stripe scan folder + LASER.json -> the integrated model and its files."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from fusedge.errors import InputError, NothingFoundError

__all__ = ["reconstruct_laser_files"]


def reconstruct_laser_files(scan_dir, calib, out_dir: str | os.PathLike | None = None, **options):
    """Reconstruct the object of a laser-stripe scan from its files and (with ``out_dir``) write the outputs.

    Parameters
    ----------
    scan_dir : path-like
        Folder holding the view folders named in LASER.json.
    calib : path-like
        LASER.json.
    out_dir : path-like, optional
        Writes ``cloud.ply``, ``views/viewK.ply``, ``height.tiff``, ``mesh.ply``, ``mesh.stl``,
        ``edges.png`` and ``result.json``.
    **options
        Passed to :func:`fusedge.reconstruct.laser.pipeline.reconstruct_laser` (``stripe_method``,
        ``icp_method``, ``pitch_mm``, ``platform_threshold_mm``, ``workers``, ...).

    Returns
    -------
    LaserReconstruction
        The arrays, with ``result`` the result dict (as written to ``result.json`` with ``out_dir``).
    """
    from fusedge.io.frames import FrameFiles
    from fusedge.reconstruct.laser.calib import read_laser_calibration
    from fusedge.reconstruct.laser.pipeline import reconstruct_laser

    scan_dir = Path(scan_dir)
    if not scan_dir.is_dir():
        raise InputError("scan folder not found", scan_dir)
    cal = read_laser_calibration(calib, scan_dir)
    size = cal.camera.image_size if cal.camera is not None else None
    frames = [FrameFiles([f.path for f in v.frames], image_size=size, what="LASER.json") for v in cal.views]
    try:
        rec = reconstruct_laser(frames, cal, **options)
    except NothingFoundError as e:
        raise NothingFoundError(f"{scan_dir}: {e}") from None
    if out_dir is None:
        from fusedge.report.laser import laser_result

        return replace(rec, result=laser_result(rec))
    from fusedge.report.laser import write_laser_outputs

    names = [v.folder or f"view{k}" for k, v in enumerate(cal.views)]
    return replace(rec, result=write_laser_outputs(rec, out_dir, names))
