"""`fusedge reconstruct fringe`: phase-shifted fringe frames -> cloud, depth, texture, quality, calib
(or, for one uncalibrated period, the wrapped / unwrapped phase and a relative height map)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from fusedge.cli._apps import reconstruct_app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.errors import InputError
from fusedge.reconstruct.fringe.calib import read_fringe_calibration
from fusedge.reconstruct.fringe.pipeline import (load_relative_frames, load_stacks, reconstruct_fringe,
                                                reconstruct_fringe_relative, write_fringe_outputs,
                                                write_relative_outputs)


def _human(r: dict) -> str:
    s = r["stats"]
    lines = [f"fringe reconstruction ({r['kind']}, {s['unwrap_method']} unwrapping, periods "
             f"{', '.join(f'{p:g}' for p in r['periods_px'])} px): {s['n_points']} points "
             f"({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]} px), "
             f"depth {r['depth_min_mm']:.3f} .. {r['depth_max_mm']:.3f} mm",
             f"saturated: {s['n_recovered']} recovered from their unsaturated frames, {s['n_saturated']} masked; "
             f"{s['n_discontinuity']} masked at depth steps; "
             f"time {r['time_s']:.2f} s (decode {s['decode_s']:.2f} s, geometry {s['geometry_s']:.2f} s)"]
    g = s.get("gamma")
    lines.append(f"gamma {'linear' if g is None else f'{g:g}'}{' (estimated from the captures)' if s.get('gamma_estimated') else ''}; "
                 f"camera noise {s['noise_gl']:.2f} GL; depth noise median {1000 * s['depth_sigma_median_mm']:.2f} um "
                 f"(depth_sigma.tiff)")
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


METRIC_NEEDS = ("a metric cloud needs a FRINGE.json (--calib: camera and projector calibration, frames) and "
                "absolute phase: a period >= the projector's range, or two or more periods")


def _human_relative(r: dict) -> str:
    s = r["stats"]
    g = s.get("gamma")
    lines = [f"fringe phase, one period, {r['steps']} steps, spatially unwrapped (relative, no metric model): "
             f"{s['n_pixels']} px ({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]}) "
             f"in {s['n_regions']} region(s), {s['unwrap_jumps']} 2-pi jump(s) left inside regions",
             f"relative height {r['relative_min_rad']:.2f} .. {r['relative_max_rad']:.2f} rad (phase minus its best "
             f"plane; scale and sign need a calibration); gamma {'linear' if g is None else f'{g:g}'}"
             f"{' (estimated)' if s['gamma_estimated'] else ''}; phase noise median {s['phase_sigma_median_rad']:.4f} rad",
             f"relative result only: {METRIC_NEEDS}"]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


def _relative(frames_dir: Path, pattern: str, out: Path, *, gamma, min_modulation: float, edge_px: int,
              as_json: bool, t0: float) -> None:
    import numpy as np

    st, sat, names = load_relative_frames(frames_dir, pattern)
    scale = 257.0 if st.dtype.itemsize == 2 else 1.0
    rel = reconstruct_fringe_relative(st, gamma=gamma, saturation_level=sat, min_modulation=min_modulation * scale,
                                      edge_px=edge_px)
    files = write_relative_outputs(rel, out, dtype=st.dtype)
    v = rel.relative[rel.mask]
    result = {"schema_version": 1, "kind": "relative", "steps": int(st.shape[0]), "frames": names,
              "image_size": [int(st.shape[2]), int(st.shape[1])], "stats": rel.stats,
              "relative_min_rad": float(v.min()), "relative_max_rad": float(v.max()), "metric_needs": METRIC_NEEDS,
              "time_s": time.perf_counter() - t0, "files": {k: str(p) for k, p in files.items()}}
    emit(result, as_json, _human_relative)


@reconstruct_app.command("fringe")
def reconstruct_fringe_cmd(
    frames_dir: Path = typer.Argument(..., help="Folder holding the fringe frames named in the calibration."),
    calib: Path = typer.Option(None, "--calib", help="FRINGE.json (camera, projector, pattern, frames); without it, --frames gives one uncalibrated period (relative result)."),
    out: Path = typer.Option(..., "--out", help="Output folder (cloud.ply, depth.tiff, depth_sigma.tiff, texture.png, quality.png, calib.json; relative: phase_*.tiff, relative_height.tiff)."),
    frames: str = typer.Option(None, "--frames", help="Without --calib: file pattern in FRAMES_DIR (e.g. 'lens_crop_*.jpg'); sorted by name they are shifts 2 pi k / N, k = 0..N-1, of one period."),
    gamma: float = typer.Option(None, "--gamma", help="Without --calib: projector gamma (default: estimated from the frames, N >= 4)."),
    min_modulation: float = typer.Option(6.0, "--min-modulation", help="Minimum fringe amplitude, grey levels (8-bit scale; x257 for 16-bit frames)."),
    max_order_residual: float = typer.Option(0.25, "--max-order-residual", help="Temporal-unwrapping consistency limit, fringe orders (0-0.5)."),
    edge_px: int = typer.Option(1, "--edge-px", help="Mask pixels within this distance of a depth step or a masked pixel (0: off)."),
    unwrap: str = typer.Option("auto", "--unwrap", help="auto, hierarchical, heterodyne or spatial (one period, relative result)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Reconstruct a phase-shift structured-light capture into a camera-frame cloud and a pixel-aligned 2-D image."""
    if unwrap not in ("auto", "hierarchical", "heterodyne", "spatial"):
        raise InputError(f"--unwrap must be auto, hierarchical, heterodyne or spatial, got {unwrap!r}")
    if gamma is not None and not gamma > 0:
        raise InputError(f"--gamma must be a positive number, got {gamma}")
    if not 0 < max_order_residual <= 0.5:
        raise InputError(f"--max-order-residual must be in (0, 0.5], got {max_order_residual}")
    if min_modulation < 0 or edge_px < 0:
        raise InputError("--min-modulation and --edge-px must be >= 0")
    t0 = time.perf_counter()
    if calib is None:
        if frames is None:
            raise InputError(f"give --calib FRINGE.json (metric cloud) or --frames PATTERN (one period, relative "
                             f"phase and height)", frames_dir)
        if unwrap not in ("auto", "spatial"):
            raise InputError(f"--unwrap {unwrap} needs --calib (several periods and the projector's range)")
        _relative(frames_dir, frames, out, gamma=gamma, min_modulation=min_modulation, edge_px=edge_px,
                  as_json=as_json, t0=t0)
        return
    if frames is not None or gamma is not None:
        raise InputError("--frames and --gamma are for captures without --calib (FRINGE.json names the frames "
                         "and gives the gamma)", calib)
    cal = read_fringe_calibration(calib)
    stacks, sat = load_stacks(frames_dir, cal.frames, image_size=cal.camera.image_size)
    ref = None
    if cal.kind == "reference_plane":
        ref, _ = load_stacks(cal.reference.base_dir, cal.reference.frames, image_size=cal.camera.image_size)
    dtype = next(iter(stacks.values())).dtype
    scale = 257.0 if dtype.itemsize == 2 else 1.0
    if unwrap == "spatial":
        fine = min(stacks)
        rel = reconstruct_fringe_relative(stacks[fine], gamma=cal.gamma, saturation_level=sat,
                                          min_modulation=min_modulation * scale, edge_px=edge_px)
        files = write_relative_outputs(rel, out, dtype=dtype)
        v = rel.relative[rel.mask]
        emit({"schema_version": 1, "kind": "relative", "steps": int(stacks[fine].shape[0]),
              "frames": [f.file for f in cal.periods()[fine]], "image_size": list(cal.camera.image_size),
              "stats": rel.stats, "relative_min_rad": float(v.min()), "relative_max_rad": float(v.max()),
              "metric_needs": METRIC_NEEDS, "time_s": time.perf_counter() - t0,
              "files": {k: str(p) for k, p in files.items()}}, as_json, _human_relative)
        return
    try:
        rec = reconstruct_fringe(stacks, cal, reference_stacks=ref, saturation_level=sat,
                                 min_modulation=min_modulation * scale, max_order_residual=max_order_residual,
                                 method=unwrap, edge_px=edge_px)
    except InputError as e:
        raise InputError(str(e), calib) from None
    files = write_fringe_outputs(rec, cal, out, dtype=dtype)
    import numpy as np

    d = rec.depth_mm[np.isfinite(rec.depth_mm)]
    result = {"schema_version": 1, "kind": cal.kind, "image_size": list(cal.camera.image_size),
              "periods_px": sorted(cal.periods()), "stats": rec.stats,
              "depth_min_mm": float(d.min()), "depth_max_mm": float(d.max()),
              "time_s": time.perf_counter() - t0, "files": {k: str(v) for k, v in files.items()}}
    emit(result, as_json, _human)
