"""The fringe job: phase-shifted fringe frames + FRINGE.json -> cloud, depth, texture, quality, calib, result.json."""

from __future__ import annotations

import os
import time

from fusedge.errors import InputError

__all__ = ["reconstruct_fringe_files", "relative_fringe_files", "UNWRAP_METHODS"]

UNWRAP_METHODS = ("auto", "hierarchical", "heterodyne", "spatial")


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
    unwrap : {"auto", "hierarchical", "heterodyne", "spatial"}
        ``spatial``: the finest period alone, spatially unwrapped: the relative result of
        :func:`relative_fringe_files` (no cloud).

    Returns
    -------
    dict
        ``result.json``'s content (with ``files``: name -> path).
    """
    from fusedge.reconstruct.fringe.calib import read_fringe_calibration
    from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe, write_fringe_outputs
    from fusedge.report.fringe import fringe_result
    from fusedge.report.schema import Timer

    if unwrap not in UNWRAP_METHODS:
        raise InputError(f"`unwrap` must be {', '.join(UNWRAP_METHODS[:-1])} or {UNWRAP_METHODS[-1]}, got {unwrap!r}")
    if not 0 < max_order_residual <= 0.5:
        raise InputError(f"`max_order_residual` must be in (0, 0.5], got {max_order_residual}")
    if min_modulation < 0 or edge_px < 0:
        raise InputError("`min_modulation` and `edge_px` must be >= 0")
    timer = Timer()
    with timer.stage("read"):
        cal = read_fringe_calibration(calib)
        stacks, sat = load_stacks(frames_dir, cal.frames, image_size=cal.camera.image_size)
        ref = None
        if cal.kind == "reference_plane":
            ref, _ = load_stacks(cal.reference.base_dir, cal.reference.frames, image_size=cal.camera.image_size)
    dtype = next(iter(stacks.values())).dtype
    scale = 257.0 if dtype.itemsize == 2 else 1.0
    if unwrap == "spatial":
        from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe_relative

        fine = min(stacks)
        with timer.stage("unwrap"):
            rel = reconstruct_fringe_relative(stacks[fine], gamma=cal.gamma, saturation_level=sat,
                                              min_modulation=min_modulation * scale, edge_px=edge_px)
        return _relative_outputs(rel, [f.file for f in cal.periods()[fine]], out_dir, dtype, timer)
    try:
        rec = reconstruct_fringe(stacks, cal, reference_stacks=ref, saturation_level=sat,
                                 min_modulation=min_modulation * scale, max_order_residual=max_order_residual,
                                 method=unwrap, edge_px=edge_px)
    except InputError as e:
        raise InputError(str(e), calib) from None
    timer.add_ms({"decode": 1e3 * rec.stats["decode_s"], "geometry": 1e3 * rec.stats["geometry_s"]})
    timing = timer.ms()
    files = {}
    if out_dir is not None:
        tic = time.perf_counter()
        files = write_fringe_outputs(rec, cal, out_dir, dtype=dtype)
        timing["write"] = 1e3 * (time.perf_counter() - tic)
    return fringe_result(rec, cal, files, out_dir, timing=timing)


def relative_fringe_files(frames_dir, pattern: str, out_dir: str | os.PathLike | None = None, *,
                          gamma: float | None = None, min_modulation: float = 6.0, edge_px: int = 1) -> dict:
    """One uncalibrated fringe period -> wrapped and unwrapped phase, relative height, phase noise.

    Parameters
    ----------
    frames_dir : path-like
        Folder of the frames.
    pattern : str
        Glob pattern of the frames in ``frames_dir``; sorted by name they are the shifts
        ``2 pi k / N``, k = 0..N-1.
    out_dir : path-like, optional
        Writes ``phase_wrapped.tiff``, ``phase_unwrapped.tiff``, ``relative_height.tiff``,
        ``phase_sigma.tiff`` (float32 rad), their previews, ``texture.png``, ``quality.png`` and
        ``result.json``.
    gamma : float, optional
        Projector gamma; default estimated from the frames (N >= 4).
    min_modulation, edge_px : as for :func:`reconstruct_fringe_files`.
    """
    from fusedge.reconstruct.fringe.pipeline import load_relative_frames, reconstruct_fringe_relative
    from fusedge.report.schema import Timer

    if gamma is not None and not gamma > 0:
        raise InputError(f"`gamma` must be a positive number, got {gamma}")
    if min_modulation < 0 or edge_px < 0:
        raise InputError("`min_modulation` and `edge_px` must be >= 0")
    timer = Timer()
    with timer.stage("read"):
        st, sat, names = load_relative_frames(frames_dir, pattern)
    scale = 257.0 if st.dtype.itemsize == 2 else 1.0
    with timer.stage("unwrap"):
        rel = reconstruct_fringe_relative(st, gamma=gamma, saturation_level=sat,
                                          min_modulation=min_modulation * scale, edge_px=edge_px)
    return _relative_outputs(rel, names, out_dir, st.dtype, timer)


def _relative_outputs(rel, frames: list[str], out_dir, dtype, timer) -> dict:
    """The relative result's files (with ``out_dir``) and result dict, timed in the one convention."""
    from fusedge.reconstruct.fringe.pipeline import write_relative_outputs
    from fusedge.report.fringe import relative_result

    timing = timer.ms()
    files = {}
    if out_dir is not None:
        tic = time.perf_counter()
        files = write_relative_outputs(rel, out_dir, dtype=dtype)
        timing["write"] = 1e3 * (time.perf_counter() - tic)
    return relative_result(rel, frames, files, out_dir, timing=timing)
