"""The fringe job: phase-shifted fringe frames + FRINGE.json -> cloud, depth, texture, quality, calib, result.json."""

from __future__ import annotations

import os
import time
from contextlib import contextmanager

import numpy as np

from fusedge.errors import InputError, NothingFoundError

__all__ = ["reconstruct_fringe_files", "relative_fringe_files", "UNWRAP_METHODS"]

UNWRAP_METHODS = ("auto", "hierarchical", "heterodyne", "spatial")


@contextmanager
def _names(frames_dir, frames=(), min_modulation: float = 6.0):
    """A capture with nothing to decode is refused with its folder's name (``fusedge: nothing
    measurable: FOLDER: reason``), as the laser job names its scan; where its ``frames`` are 16-bit
    files whose values all stay under 4096 (a camera's 12- or 10-bit data, not shifted up), the reason
    says so: ``--min-modulation`` is on the 8-bit scale and was taken x 257 for them."""
    try:
        yield
    except NothingFoundError as e:
        from fusedge.reconstruct.fringe.pipeline import file_levels

        hint = ""
        if frames and all(f.dtype == np.uint16 for f in frames) and max(int(f.max()) for f in frames) < 4096:
            top, scale = file_levels(np.uint16)
            hint = (f"; the frames are 16-bit files whose values stay under 4096 (12-bit data?), and "
                    f"--min-modulation {min_modulation:g} (on the 8-bit scale) was taken as "
                    f"{scale * min_modulation:g} grey levels for them: for 12-bit data give --min-modulation "
                    f"{min_modulation * 4095 / top:.2g}")
        raise NothingFoundError(f"{frames_dir}: {e}{hint}") from None


def reconstruct_fringe_files(frames_dir, calib, out_dir: str | os.PathLike | None = None, *,
                             min_modulation: float = 6.0, max_order_residual: float = 0.25, edge_px: int = 1,
                             unwrap: str = "auto", joint_fit: bool = False) -> dict:
    """Reconstruct a phase-shift capture into a camera-frame cloud and a pixel-aligned 2-D image.

    Parameters
    ----------
    frames_dir : path-like
        Folder holding the frames named in the calibration.
    calib : path-like
        FRINGE.json (camera, projector, pattern, frames).
    out_dir : path-like, optional
        Writes ``cloud.ply``, ``depth.tiff``, ``texture.png``, ``quality.png``, ``recovered.png``, ``calib.json`` (the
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
    joint_fit : bool
        N = 4 under a gamma: every pixel's coordinate fitted to all periods' frames (about 10 % less
        depth noise, 6-12 x the decoding time); False (default): the gamma table. N = 3 is always
        fitted.

    Returns
    -------
    dict
        ``result.json``'s content (with ``files``: name -> path).
    """
    from fusedge.io.calibration import read_json_file
    from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
    from fusedge.reconstruct.fringe.pipeline import file_levels, load_stacks, reconstruct_fringe, write_fringe_outputs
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
        obj, path = read_json_file(calib, "fringe calibration")
        cal = fringe_calibration_from_dict(obj, path)
        # what `fusedge calibrate fringe` writes beside the model: its uncertainty
        block = obj.get("calibration") if isinstance(obj.get("calibration"), dict) else None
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
    scale = file_levels(dtype)[1]  # (--min-modulation is on the 8-bit scale)
    if unwrap == "spatial":
        from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe_relative

        fine = min(stacks)
        with timer.stage("unwrap"), _names(frames_dir, [stacks[fine]], min_modulation):
            rel = reconstruct_fringe_relative(stacks[fine], gamma=cal.gamma, saturation_level=sat,
                                              min_modulation=min_modulation * scale, edge_px=edge_px)
        return _relative_outputs(rel, [f.file for f in cal.periods()[fine]], out_dir, dtype, timer)
    try:
        with _names(frames_dir, list(stacks.values()), min_modulation):
            rec = reconstruct_fringe(stacks, cal, reference_stacks=ref, saturation_level=sat,
                                     min_modulation=min_modulation * scale, max_order_residual=max_order_residual,
                                     method=unwrap, edge_px=edge_px, joint_fit=joint_fit)
    except InputError as e:
        raise InputError(str(e), calib) from None
    timer.add_ms({"decode": 1e3 * rec.stats["decode_s"], "geometry": 1e3 * rec.stats["geometry_s"]})
    timing = timer.ms()
    if out_dir is None:
        return fringe_result(rec, cal, {}, None, timing=timing, calibration=block)
    tic = time.perf_counter()
    with atomic_folder(out_dir):  # the folder appears whole, result.json with it
        files = write_fringe_outputs(rec, cal, out_dir, dtype=dtype)
        timing["write"] = 1e3 * (time.perf_counter() - tic)
        return fringe_result(rec, cal, files, out_dir, timing=timing, calibration=block)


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
        Projector gamma; default estimated from the frames (N >= 4; with N = 3 a linear projector
        is assumed and the result warns).
    min_modulation, edge_px : as for :func:`reconstruct_fringe_files`.
    """
    from fusedge.reconstruct.fringe.pipeline import file_levels, load_relative_frames, reconstruct_fringe_relative
    from fusedge.report.schema import Timer

    from fusedge.validate import check_memory, in_folder, number, out_folder

    number(gamma, "gamma", gt=0, le=10, optional=True)
    number(min_modulation, "min_modulation", ge=0, le=255, unit="grey levels")
    number(edge_px, "edge_px", integer=True, ge=0, le=100, unit="px")
    in_folder(frames_dir, "frames folder")
    if out_dir is not None:
        out_folder(out_dir)
    timer = Timer()
    with timer.stage("read"):
        st, sat, names = load_relative_frames(frames_dir, pattern)
        check_memory(8.0 * st.size * 4, f"unwrapping {len(names)} frames of {st.shape[-1]} x {st.shape[-2]} px",
                     frames_dir)
    scale = file_levels(st.dtype)[1]
    with timer.stage("unwrap"), _names(frames_dir, [st], min_modulation):
        rel = reconstruct_fringe_relative(st, gamma=gamma, saturation_level=sat,
                                          min_modulation=min_modulation * scale, edge_px=edge_px)
    return _relative_outputs(rel, names, out_dir, st.dtype, timer)


def _relative_outputs(rel, frames: list[str], out_dir, dtype, timer) -> dict:
    """The relative result's files (with ``out_dir``) and result dict, timed in the one convention."""
    from fusedge.reconstruct.fringe.pipeline import write_relative_outputs
    from fusedge.report.fringe import relative_result

    from fusedge.io._atomic import atomic_folder

    timing = timer.ms()
    if out_dir is None:
        return relative_result(rel, frames, {}, out_dir, timing=timing)
    tic = time.perf_counter()
    with atomic_folder(out_dir):  # the folder appears whole, result.json with it
        files = write_relative_outputs(rel, out_dir, dtype=dtype)
        timing["write"] = 1e3 * (time.perf_counter() - tic)
        return relative_result(rel, frames, files, out_dir, timing=timing)
