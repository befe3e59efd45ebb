"""`fusedge measure`: critical dimensions by 3-D-guided 2-D edge fusion."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.cli._common import CLOUD_SCALE_OPTION, emit


@app.command("measure")
def measure_cmd(
    image: Path = typer.Option(..., "--image", help="2-D image (PNG/TIFF/BMP/JPEG, 8/16-bit)."),
    cloud: Path = typer.Option(..., "--cloud", help="Point cloud in the 3-D sensor frame, mm (PLY/PCD/XYZ/NPY/TIFF)."),
    calib: Path = typer.Option(..., "--calib", help="Calibration JSON (image_size, K, dist, R, t: X_cam = R X_cloud + t)."),
    out: Path = typer.Option(..., "--out", help="Output folder for result.json and overlay.png."),
    mode: str = typer.Option("fused", "--mode", help="fused (3-D-guided 2-D), 2d (Canny + Hough on the whole image) or 3d."),
    edges3d: str = typer.Option("step", "--edges3d", help="3-D edge detector: step (Algorithm 1) or laplacian."),
    recipe: Path = typer.Option(None, "--recipe", help="TOML recipe with expected features and tolerances (exit 1 on FAIL)."),
    cloud_scale: float = CLOUD_SCALE_OPTION,
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (self-contained inspection report)."),
    as_json: bool = typer.Option(False, "--json", help="Print result.json instead of the summary."),
    no_overlay: bool = typer.Option(False, "--no-overlay", help="Do not draw OUT/overlay.png (saves its drawing and PNG encoding on a line)."),
    point_quality: str = typer.Option("auto", "--point-quality", help="auto: reject cloud points whose PLY sigma_mm / residual_mm is far beyond the cloud's typical one, before the fits; off: use every point."),
) -> None:
    """Measure hole diameters, boundary lines and hole-to-boundary distances (mm, in the part plane)."""
    from fusedge.jobs.measure import measure_job
    from fusedge.measure.config import MeasureConfig
    from fusedge.report.measure import summary_text

    result, files = measure_job(image, cloud, calib, out, config=MeasureConfig(mode=mode, edges3d=edges3d, point_quality=point_quality),
                                recipe=recipe, cloud_scale=cloud_scale, write_overlay=not no_overlay)
    written = [files["result"], *(f for k, f in files.items() if k != "result")]  # result.json first
    if report:
        from fusedge.report.html import write_report

        written.append(write_report(out))
    emit(result, as_json, lambda r: summary_text(r, out, written))
    if "recipe" in result and not result["recipe"]["pass"]:
        raise typer.Exit(1)
