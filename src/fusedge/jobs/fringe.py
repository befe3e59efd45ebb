"""The fringe job: phase-shifted fringe frames + FRINGE.json -> cloud, depth, texture, quality, calib, result.json."""

from __future__ import annotations

import os
import time

from fusedge.errors import InputError

__all__ = ["reconstruct_fringe_files", "UNWRAP_METHODS"]

UNWRAP_METHODS = ("auto", "hierarchical", "heterodyne")


def reconstruct_fringe_files(frames_dir, calib, out_dir: str | os.PathLike | None = None, *,
                             min_modulation: float = 6.0, max_order_residual: float = 0.25, edge_px: int = 1,
                             unwrap: str = "auto") -> dict:
    """Reconstruct a phase-shift capture into a camera-frame cloud and a pixel-aligned 2-D image.

    Parameters
    ----------
    frames_dir : path-like
        Folder holding the frames named in the calibration.
    calib : path-like
        FRINGE.json (camera, projector, pattern, frames).
    out_dir : path-like, optional
        Writes ``cloud.ply``, ``depth.tiff``, ``texture.png``, ``quality.png``, ``calib.json`` (the
        camera, for ``fusedge measure``) and ``result.json``.
    min_modulation : float
        Minimum fringe amplitude in grey levels of the 8-bit scale (x257 for 16-bit frames).
    max_order_residual : float
        Temporal-unwrapping consistency limit, fringe orders (0-0.5].
    edge_px : int
        Mask pixels within this distance of a depth step or a masked pixel (0: off).
    unwrap : {"auto", "hierarchical", "heterodyne"}

    Returns
    -------
    dict
        ``result.json``'s content (with ``files``: name -> path).
    """
    from fusedge.reconstruct.fringe.calib import read_fringe_calibration
    from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe, write_fringe_outputs
    from fusedge.report.fringe import fringe_result
    from fusedge.report.schema import Timer

    from fusedge.io._atomic import atomic_folder
    from fusedge.validate import check_disk, check_memory, number, out_folder

    if unwrap not in UNWRAP_METHODS:
        raise InputError(f"`unwrap` must be {', '.join(UNWRAP_METHODS[:-1])} or {UNWRAP_METHODS[-1]}, got {unwrap!r}")
    number(max_order_residual, "max_order_residual", gt=0, le=0.5, unit="fringe orders")
    number(min_modulation, "min_modulation", ge=0, le=255, unit="grey levels")
    number(edge_px, "edge_px", integer=True, ge=0, le=100, unit="px")
    if out_dir is not None:
        out_folder(out_dir)
    timer = Timer()
    with timer.stage("read"):
        cal = read_fringe_calibration(calib)
        w, h = cal.camera.image_size
        n = len(cal.frames) + (len(cal.reference.frames) if cal.kind == "reference_plane" else 0)
        # the frames as float64 stacks, the phase maps and the cloud: about 8 (n + 24) bytes a pixel
        check_memory(8.0 * w * h * (n + 24), f"decoding {n} frames of {w} x {h} px", calib)
        if out_dir is not None:  # cloud.ply (3 float64), depth.tiff (float32), texture, quality, calib
            check_disk(out_dir, w * h * (24 + 4 + 2 + 1) + 1e5, "the reconstruction's files")
        stacks, sat = load_stacks(frames_dir, cal.frames, image_size=cal.camera.image_size)
        ref = None
        if cal.kind == "reference_plane":
            ref, _ = load_stacks(cal.reference.base_dir, cal.reference.frames, image_size=cal.camera.image_size)
    dtype = next(iter(stacks.values())).dtype
    scale = 257.0 if dtype.itemsize == 2 else 1.0
    try:
        rec = reconstruct_fringe(stacks, cal, reference_stacks=ref, saturation_level=sat,
                                 min_modulation=min_modulation * scale, max_order_residual=max_order_residual,
                                 method=unwrap, edge_px=edge_px)
    except InputError as e:
        raise InputError(str(e), calib) from None
    timer.add_ms({"decode": 1e3 * rec.stats["decode_s"], "geometry": 1e3 * rec.stats["geometry_s"]})
    timing = timer.ms()
    if out_dir is None:
        return fringe_result(rec, cal, {}, None, timing=timing)
    tic = time.perf_counter()
    with atomic_folder(out_dir):  # the folder appears whole, result.json with it
        files = write_fringe_outputs(rec, cal, out_dir, dtype=dtype)
        timing["write"] = 1e3 * (time.perf_counter() - tic)
        return fringe_result(rec, cal, files, out_dir, timing=timing)
