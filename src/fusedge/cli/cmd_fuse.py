"""`fusedge fuse`: automatic fusion of range and intensity edge maps (the 2009 method)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.cli._common import CLOUD_SCALE_OPTION, JSON_OPTION, emit


@app.command("fuse")
def fuse_cmd(
    range_path: Path = typer.Option(None, "--range", help="Range image: 16-bit PNG/TIFF (with --depth-scale), float TIFF or .npy (mm)."),
    intensity_path: Path = typer.Option(..., "--intensity", help="Intensity image (PNG, TIFF, JPEG, BMP; colour is converted to grey)."),
    out: Path = typer.Option(..., "--out", help="Output folder: result.json, fused.png, fused_edges.npz (and plots/)."),
    depth_scale: float = typer.Option(None, "--depth-scale", help="mm per count of an integer range image (0.2 for TUM, 1 for Kinect mm)."),
    height: bool = typer.Option(False, "--height", help="--range is a height map (reconstruct laser's height.tiff): 0 is the platform, NaN no data."),
    cloud: Path = typer.Option(None, "--cloud", help="3-D model/cloud instead of --range (PLY, PCD, XYZ, NPY), with --calib."),
    calib: Path = typer.Option(None, "--calib", help="Calibration JSON ({\"P\": 3x4} or K/dist/R/t) projecting --cloud to 2-D."),
    cloud_scale: float = CLOUD_SCALE_OPTION,
    plots: bool = typer.Option(False, "--plots", help="Write shape-signature plots (Fig. 8 style) into DIR/plots/."),
    correspondence: str = typer.Option("invariant", "--correspondence", help="invariant (moment-normalised, rotation search) or paper (steps 1-5 only)."),
    icp_model: str = typer.Option("affine", "--icp-model", help="ICP transform: affine, similarity or rigid (SVD)."),
    icp_metric: str = typer.Option("line", "--icp-metric", help="Affine ICP residual: line (point-to-line) or point."),
    min_step_mm: float = typer.Option(None, "--min-step-mm", help="Smallest depth step taken as a range edge (default from the noise)."),
    label_tol_px: float = typer.Option(2.0, "--label-tol-px", help="Distance within which a range and an intensity edge are 'both'."),
    fallback: bool = typer.Option(False, "--fallback", help="Skip the corner path; use chamfer / multi-start ICP directly."),
    model: str = typer.Option("affine", "--model", help="Prior on the map: affine (any), similarity, or identity-near (a registered RGB-D pair: only starts at the identity, stays near it)."),
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (self-contained inspection report)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Find the affine between a range map and an intensity image automatically, fuse and label their edges.

    Exit 0 with verdict ok or doubtful (doubtful says so on the first line), 3 when the alignment
    failed (result.json and the diagnostic fused.png are still written), 2 on bad input.
    """
    from fusedge.jobs.fuse import fuse_files

    options = dict(min_step_mm=min_step_mm, correspondence=correspondence, icp_model=icp_model,
                   icp_metric=icp_metric, label_tol_px=label_tol_px, force_fallback=fallback,
                   range_is_height=height, model=model)  # (checked by the job before the stage is imported)
    result = fuse_files(intensity_path, out, range_image=range_path, cloud=cloud, calib=calib,
                        depth_scale=depth_scale, cloud_scale=cloud_scale, options=options, plots=plots)
    if report:
        from fusedge.report.html import write_report

        result["files"].append(str(write_report(out)))
    from fusedge.report.fuse import fuse_summary

    emit(result, as_json, fuse_summary)
    if result["verdict"] == "failed":
        from fusedge.errors import NothingFoundError

        where = range_path if range_path is not None else cloud
        raise NothingFoundError(f"{where}: alignment failed: {result['quality']['reason']} "
                                f"(diagnostic picture {out / 'fused.png'})")
