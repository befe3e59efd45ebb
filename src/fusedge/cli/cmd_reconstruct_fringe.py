"""`fusedge reconstruct fringe`: phase-shifted fringe frames -> cloud, depth, texture, quality, calib
(or, for one uncalibrated period, the wrapped / unwrapped phase and a relative height map)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import reconstruct_app
from fusedge.cli._common import JSON_OPTION, emit


@reconstruct_app.command("fringe")
def reconstruct_fringe_cmd(
    frames_dir: Path = typer.Argument(..., help="Folder holding the fringe frames named in the calibration."),
    calib: Path = typer.Option(None, "--calib", help="FRINGE.json (camera, projector, pattern, frames); without it, --frames gives one uncalibrated period (relative result)."),
    out: Path = typer.Option(..., "--out", help="Output folder (cloud.ply, depth.tiff, depth_sigma.tiff, texture.png, quality.png, recovered.png, calib.json, result.json; relative: phase_*.tiff, relative_height.tiff)."),
    frames: str = typer.Option(None, "--frames", help="Without --calib: file pattern in FRAMES_DIR (e.g. 'lens_crop_*.jpg'); sorted by name they are shifts 2 pi k / N, k = 0..N-1, of one period."),
    gamma: float = typer.Option(None, "--gamma", help="Without --calib: projector gamma (default: estimated from the frames with N >= 4; with 3 frames a linear projector is assumed, with a warning)."),
    min_modulation: float = typer.Option(6.0, "--min-modulation", help="Minimum fringe amplitude, grey levels (8-bit scale; x257 for 16-bit frames)."),
    max_order_residual: float = typer.Option(0.25, "--max-order-residual", help="Temporal-unwrapping consistency limit, fringe orders (0-0.5)."),
    edge_px: int = typer.Option(1, "--edge-px", help="Mask pixels within this distance of a depth step or a masked pixel (0: off)."),
    unwrap: str = typer.Option("auto", "--unwrap", help="auto, hierarchical, heterodyne or spatial (one period, relative result)."),
    joint_fit: bool = typer.Option(False, "--joint-fit", help="4-step periods under a projector gamma: fit every pixel's coordinate to all periods' frames instead of decoding by the gamma table (about 10 % less depth noise, 6-12 x the decoding time; 3-step periods are always fitted)."),
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (self-contained inspection report of a metric result)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Reconstruct a phase-shift structured-light capture into a camera-frame cloud and a pixel-aligned 2-D image."""
    from fusedge.errors import InputError
    from fusedge.jobs.fringe import reconstruct_fringe_files, relative_fringe_files
    from fusedge.report.fringe import fringe_summary, relative_summary

    if calib is None:
        if frames is None:
            raise InputError("give --calib FRINGE.json (metric cloud) or --frames PATTERN (one period, relative "
                             "phase and height)", frames_dir)
        if unwrap not in ("auto", "spatial"):
            raise InputError(f"--unwrap {unwrap} needs --calib (several periods and the projector's range)")
        result = relative_fringe_files(frames_dir, frames, out, gamma=gamma, min_modulation=min_modulation,
                                       edge_px=edge_px)
    elif frames is not None or gamma is not None:
        raise InputError("--frames and --gamma are for captures without --calib (FRINGE.json names the frames "
                         "and gives the gamma)", calib)
    else:
        result = reconstruct_fringe_files(frames_dir, calib, out, min_modulation=min_modulation,
                                          max_order_residual=max_order_residual, edge_px=edge_px, unwrap=unwrap,
                                          joint_fit=joint_fit)
    if report and result["kind"] != "relative":
        from fusedge.report.html import write_report

        result["files"]["report"] = str(write_report(out))
    emit(result, as_json, relative_summary if result["kind"] == "relative" else fringe_summary)
