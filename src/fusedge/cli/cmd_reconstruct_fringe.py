"""`fusedge reconstruct fringe`: phase-shifted fringe frames -> cloud, depth, texture, quality, calib."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from fusedge.cli._apps import reconstruct_app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.errors import InputError
from fusedge.reconstruct.fringe.calib import read_fringe_calibration
from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe, write_fringe_outputs


def _human(r: dict) -> str:
    s = r["stats"]
    lines = [f"fringe reconstruction ({r['kind']}, {s['unwrap_method']} unwrapping, periods "
             f"{', '.join(f'{p:g}' for p in r['periods_px'])} px): {s['n_points']} points "
             f"({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]} px), "
             f"depth {r['depth_min_mm']:.3f} .. {r['depth_max_mm']:.3f} mm",
             f"saturated: {s['n_recovered']} recovered from their unsaturated frames, {s['n_saturated']} masked; "
             f"{s['n_discontinuity']} masked at depth steps; "
             f"time {r['time_s']:.2f} s (decode {s['decode_s']:.2f} s, geometry {s['geometry_s']:.2f} s)"]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


@reconstruct_app.command("fringe")
def reconstruct_fringe_cmd(
    frames_dir: Path = typer.Argument(..., help="Folder holding the fringe frames named in the calibration."),
    calib: Path = typer.Option(..., "--calib", help="FRINGE.json (camera, projector, pattern, frames)."),
    out: Path = typer.Option(..., "--out", help="Output folder (cloud.ply, depth.tiff, texture.png, quality.png, calib.json)."),
    min_modulation: float = typer.Option(6.0, "--min-modulation", help="Minimum fringe amplitude, grey levels (8-bit scale; x257 for 16-bit frames)."),
    max_order_residual: float = typer.Option(0.25, "--max-order-residual", help="Temporal-unwrapping consistency limit, fringe orders (0-0.5)."),
    edge_px: int = typer.Option(1, "--edge-px", help="Mask pixels within this distance of a depth step or a masked pixel (0: off)."),
    unwrap: str = typer.Option("auto", "--unwrap", help="auto, hierarchical or heterodyne."),
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (self-contained inspection report)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Reconstruct a phase-shift structured-light capture into a camera-frame cloud and a pixel-aligned 2-D image."""
    if unwrap not in ("auto", "hierarchical", "heterodyne"):
        raise InputError(f"--unwrap must be auto, hierarchical or heterodyne, got {unwrap!r}")
    if not 0 < max_order_residual <= 0.5:
        raise InputError(f"--max-order-residual must be in (0, 0.5], got {max_order_residual}")
    if min_modulation < 0 or edge_px < 0:
        raise InputError("--min-modulation and --edge-px must be >= 0")
    t0 = time.perf_counter()
    cal = read_fringe_calibration(calib)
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
    files = write_fringe_outputs(rec, cal, out, dtype=dtype)
    import numpy as np

    d = rec.depth_mm[np.isfinite(rec.depth_mm)]
    result = {"schema_version": 1, "kind": cal.kind, "image_size": list(cal.camera.image_size),
              "periods_px": sorted(cal.periods()), "stats": rec.stats,
              "depth_min_mm": float(d.min()), "depth_max_mm": float(d.max()),
              "time_s": time.perf_counter() - t0, "files": {k: str(v) for k, v in files.items()}}
    if report:
        from fusedge.report.html import write_report

        result["files"]["report"] = str(write_report(out, result))
    emit(result, as_json, _human)
