"""`fusedge reconstruct laser`: 3-D model from laser-stripe scans (the 2009 paper's section II)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import reconstruct_app
from fusedge.cli._common import JSON_OPTION, emit

# the stage's reconstruct.laser.stripes.METHODS and registration.REFINE_METHODS (a test keeps them equal):
# named here so that `fusedge --help` does not import the stage
STRIPE_METHODS_HELP = "gaussian, centroid, skeleton"
ICP_METHODS_HELP = "none, point_to_point, point_to_plane, auto"


@reconstruct_app.command("laser")
def reconstruct_laser_cmd(
    scan_dir: Path = typer.Argument(..., help="Folder with the view folders named in LASER.json."),
    calib: Path = typer.Option(..., "--calib", help="LASER.json (sheet-of-light or paper2009 kind)."),
    out: Path = typer.Option(..., "--out", help="Output folder (cloud.ply, views/, height.tiff, mesh.*, result.json)."),
    stripe: str = typer.Option("gaussian", "--stripe", help=f"Stripe centre: {STRIPE_METHODS_HELP}."),
    icp: str = typer.Option("auto", "--icp", help=f"Final ICP after the height-image alignment: {ICP_METHODS_HELP} "
                            "(auto: point-to-plane where sloped faces fix the views' in-plane pose, else none)."),
    pitch: float = typer.Option(0.5, "--pitch", help="Height-map grid pitch (mm)."),
    platform_threshold: float = typer.Option(1.0, "--platform-threshold", help="Points lower than this (mm) are platform."),
    workers: int = typer.Option(2, "--workers", help="Workers reading the frames and extracting the stripes "
                                "(processes on Linux, else threads)."),
    max_registration_rms: float = typer.Option(0.15, "--max-registration-rms", help="Refuse (exit 3) when a registered view lies farther than this RMS (mm) from view 0 (0: off)."),
    max_rotation_error: float = typer.Option(0.05, "--max-rotation-error", help="Rotation (deg) each view's registration must be verified to by the rims its stripes end on; a view shown off by more is refused (exit 3), one not verified is doubtful (0: no refusal)."),
    max_translation_error: float = typer.Option(0.1, "--max-translation-error", help="The same for the translation (mm, at the centre of view 0's top face)."),
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (self-contained inspection report)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Reconstruct the object of a laser-stripe scan into the platform frame of the first view."""
    from fusedge.jobs.laser import reconstruct_laser_files
    from fusedge.report.laser import laser_summary

    rec = reconstruct_laser_files(scan_dir, calib, out, stripe_method=stripe, icp_method=icp, pitch_mm=pitch,
                                  platform_threshold_mm=platform_threshold, workers=workers,
                                  max_registration_rms_mm=max_registration_rms, max_rotation_error_deg=max_rotation_error,
                                  max_translation_error_mm=max_translation_error)
    if report:
        from fusedge.report.html import write_report

        write_report(out)
    emit({**rec.result, "out_dir": str(out)}, as_json, laser_summary)
