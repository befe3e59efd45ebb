"""`fusedge reconstruct laser`: 3-D model from laser-stripe scans (the 2009 paper's section II)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import reconstruct_app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.reconstruct.laser.pipeline import reconstruct_laser
from fusedge.reconstruct.laser.registration import REFINE_METHODS
from fusedge.reconstruct.laser.stripes import METHODS


def _human(r: dict) -> str:
    lines = [f"laser reconstruction ({r['kind']}, stripes: {r['stripe_method']}, ICP: {r['icp_method']})"]
    for v in r["views"]:
        rms = "-" if v["registration_rms_mm"] is None else (
            f"{v['registration_rms_mm']:.3f} mm over {100 * v['overlap_fraction']:.0f} %")
        lines.append(f"  {v['folder']:>8}: {v['n_frames']} frames, {v['n_object_points']} object points, "
                     f"rotation {v['rotation_deg']:+.3f} deg, fit to view 0 {rms}")
    hm = r["height_map"]
    lines.append(f"  cloud: {r['cloud']['n_points']} points ({r['cloud']['n_overlap_merged']} overlapping merged)")
    lines.append(f"  height map: {hm['shape'][1]} x {hm['shape'][0]} cells of {hm['pitch_mm']} mm, "
                 f"max height {hm['max_height_mm']:.3f} mm")
    lines.append(f"  time: {r['timing_s']['total_s']:.2f} s; files in {r.get('out_dir', '')}")
    return "\n".join(lines)


@reconstruct_app.command("laser")
def reconstruct_laser_cmd(
    scan_dir: Path = typer.Argument(..., help="Folder with the view folders named in LASER.json."),
    calib: Path = typer.Option(..., "--calib", help="LASER.json (sheet-of-light or paper2009 kind)."),
    out: Path = typer.Option(..., "--out", help="Output folder (cloud.ply, views/, height.tiff, mesh.*, result.json)."),
    stripe: str = typer.Option("gaussian", "--stripe", help=f"Stripe centre: {', '.join(METHODS)}."),
    icp: str = typer.Option("none", "--icp", help=f"Final ICP after the height-image alignment: {', '.join(REFINE_METHODS)}."),
    pitch: float = typer.Option(0.5, "--pitch", help="Height-map grid pitch (mm)."),
    platform_threshold: float = typer.Option(1.0, "--platform-threshold", help="Points lower than this (mm) are platform."),
    workers: int = typer.Option(2, "--workers", help="Threads for reading frames and stripe extraction."),
    max_registration_rms: float = typer.Option(0.15, "--max-registration-rms", help="Refuse (exit 3) when a registered view lies farther than this RMS (mm) from view 0 (0: off)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Reconstruct the object of a laser-stripe scan into the platform frame of the first view."""
    rec = reconstruct_laser(scan_dir, calib, out, stripe_method=stripe, icp_method=icp, pitch_mm=pitch,
                            platform_threshold_mm=platform_threshold, workers=workers,
                            max_registration_rms_mm=max_registration_rms)
    r = dict(rec.result)
    r["out_dir"] = str(out)
    emit(r, as_json, _human)
