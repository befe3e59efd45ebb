"""The laser job: a laser-stripe scan folder + LASER.json -> the integrated model and its files."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from fusedge.errors import InputError, NothingFoundError

__all__ = ["reconstruct_laser_files", "MIN_PITCH_MM"]

#: The finest height-map pitch (mm): 1 um, far below a laser-stripe scanner's resolution.
MIN_PITCH_MM = 0.001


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
    from fusedge.geometry.icp import REFINE_METHODS_LASER  # = registration.REFINE_METHODS, without SciPy
    from fusedge.reconstruct.laser.stripes import METHODS
    from fusedge.validate import check_memory, choice, number, out_folder

    # every check before the reconstruction stage (and scipy) is imported: a refusal takes no time
    choice(options.get("stripe_method", "gaussian"), "stripe_method", METHODS)
    choice(options.get("icp_method", "auto"), "icp_method", REFINE_METHODS_LASER)
    for name, lo, hi in (("pitch_mm", MIN_PITCH_MM, 100.0), ("platform_threshold_mm", 0.0, 1000.0),
                         ("max_registration_rms_mm", 0.0, 100.0), ("max_translation_error_mm", 0.0, 100.0),
                         ("max_rotation_error_deg", 0.0, 180.0)):
        if name in options:
            number(options[name], name, ge=lo, le=hi, unit="deg" if name.endswith("_deg") else "mm")
    if options.get("workers") is not None:
        number(options["workers"], "workers", integer=True, ge=1, le=256)
    if out_dir is not None:
        out_folder(out_dir)
    scan_dir = Path(scan_dir)
    if not scan_dir.is_dir():
        raise InputError("scan folder not found", scan_dir)
    from fusedge.io.frames import FrameFiles
    from fusedge.reconstruct.laser.calib import read_laser_calibration

    cal = read_laser_calibration(calib, scan_dir)
    size = cal.camera.image_size if cal.camera is not None else None
    frames = [FrameFiles([f.path for f in v.frames], image_size=size, what="LASER.json") for v in cal.views]
    extent = _field_extent_mm(cal, frames)
    if extent is not None:  # the height map: about 80 bytes a cell (float64 grids, distance transforms)
        pitch = float(options.get("pitch_mm", 0.5))
        cells = (extent / pitch + 1) ** 2
        check_memory(80.0 * cells, f"a height map of the scanned field ({extent:.0f} mm) at a pitch of "
                     f"{pitch:g} mm ({cells:.2g} cells)", "pitch_mm")
    from fusedge.io._atomic import atomic_folder
    from fusedge.reconstruct.laser.pipeline import reconstruct_laser

    try:
        rec = reconstruct_laser(frames, cal, **options)
    except NothingFoundError as e:
        raise NothingFoundError(f"{scan_dir}: {e}") from None
    if out_dir is None:
        from fusedge.report.laser import laser_result

        return replace(rec, result=laser_result(rec))
    from fusedge.report.laser import write_laser_outputs

    names = [v.folder or f"view{k}" for k, v in enumerate(cal.views)]
    with atomic_folder(out_dir):
        return replace(rec, result=write_laser_outputs(rec, out_dir, names))


def _field_extent_mm(cal, frames) -> float | None:
    """The diagonal (mm) of what the scanner sees on the platform, before any frame is processed:
    the image corners on the platform plane (sheet kind), or the frame width and the scan's length
    (paper2009 kind); the views, rotated on the platform, keep the height map within it."""
    import numpy as np

    if cal.camera is not None and cal.platform_plane_cam is not None:
        w, h = cal.camera.image_size
        corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
        try:
            xyz = cal.camera.intersect_plane(corners, cal.platform_plane_cam)
        except Exception:  # a ray parallel to the platform: no estimate, the stage's own checks apply
            return None
        d = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)
        return float(d.max()) if np.all(np.isfinite(d)) else None
    paper = cal.paper or {}
    try:
        n_frames = max(len(f) for f in frames)
        w_mm = abs(float(paper["xcoeff_mm_per_px"])) * frames[0][0].shape[1]  # one frame read: its width
        l_mm = abs(float(paper["scan_step_mm"])) * n_frames
    except (KeyError, TypeError, ValueError):
        return None
    return float(np.hypot(w_mm, l_mm))
