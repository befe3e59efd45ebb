"""`fusedge reconstruct fringe`: phase-shifted fringe frames -> cloud, depth, texture, quality, calib."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import reconstruct_app
from fusedge.cli._common import JSON_OPTION, emit


@reconstruct_app.command("fringe")
def reconstruct_fringe_cmd(
    frames_dir: Path = typer.Argument(..., help="Folder holding the fringe frames named in the calibration."),
    calib: Path = typer.Option(..., "--calib", help="FRINGE.json (camera, projector, pattern, frames)."),
    out: Path = typer.Option(..., "--out", help="Output folder (cloud.ply, depth.tiff, texture.png, quality.png, calib.json, result.json)."),
    min_modulation: float = typer.Option(6.0, "--min-modulation", help="Minimum fringe amplitude, grey levels (8-bit scale; x257 for 16-bit frames)."),
    max_order_residual: float = typer.Option(0.25, "--max-order-residual", help="Temporal-unwrapping consistency limit, fringe orders (0-0.5)."),
    edge_px: int = typer.Option(1, "--edge-px", help="Mask pixels within this distance of a depth step or a masked pixel (0: off)."),
    unwrap: str = typer.Option("auto", "--unwrap", help="auto, hierarchical or heterodyne."),
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (self-contained inspection report)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Reconstruct a phase-shift structured-light capture into a camera-frame cloud and a pixel-aligned 2-D image."""
    from fusedge.jobs.fringe import reconstruct_fringe_files
    from fusedge.report.fringe import fringe_summary

    result = reconstruct_fringe_files(frames_dir, calib, out, min_modulation=min_modulation,
                                      max_order_residual=max_order_residual, edge_px=edge_px, unwrap=unwrap)
    if report:
        from fusedge.report.html import write_report

        result["files"]["report"] = str(write_report(out))
    emit(result, as_json, fringe_summary)
