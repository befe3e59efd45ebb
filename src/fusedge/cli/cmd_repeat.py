"""`fusedge repeat`: repeatability over N captures (the 2018 paper's 30-repeat test)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.cli._common import CLOUD_SCALE_OPTION, emit


@app.command("repeat")
def repeat_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder for repeat.json and repeat.png."),
    runs: int = typer.Option(30, "--runs", help="Number of captures (with --sim), or at most this many from --manifest."),
    sim: int = typer.Option(None, "--sim", help="Simulate one plate geometry (this seed) with fresh noise per run."),
    manifest: Path = typer.Option(None, "--manifest", help="Folder of capture folders, or CSV image,cloud,calib."),
    texture: str = typer.Option("fibre", "--texture", help="With --sim: plain, fibre or shiny."),
    image_size: tuple[int, int] = typer.Option((1600, 1200), "--image-size", help="With --sim: W H."),
    background: str = typer.Option("table", "--background", help="With --sim: table or void (nothing behind the part)."),
    backlight: bool = typer.Option(False, "--backlight", help="With --sim: bright background (back-light)."),
    side_face: str = typer.Option("auto", "--side-face", help="With --sim: visible, hidden or auto."),
    mode: str = typer.Option("fused", "--mode", help="fused, 2d or 3d."),
    cloud_scale: float = CLOUD_SCALE_OPTION,
    recipe: Path = typer.Option(None, "--recipe", help="TOML recipe: tolerances (and reference_mm) for a type-1 gauge study (Cg/Cgk)."),
    report: bool = typer.Option(False, "--report", help="Also write OUT/report.html (run charts, histograms, gauge study)."),
    as_json: bool = typer.Option(False, "--json", help="Print repeat.json."),
) -> None:
    """Measure N captures of one part; mean, std and repeatability per feature, plus a plot (Fig. 9)."""
    from fusedge.jobs.repeat import repeat_files
    from fusedge.report.repeat import repeat_summary

    stats = repeat_files(out, sim=sim, manifest=manifest, runs=runs, texture=texture, image_size=image_size,
                         mode=mode, cloud_scale=cloud_scale, recipe=recipe, background=background,
                         backlight=backlight, side_face=side_face)
    if report:
        from fusedge.report.html import write_report

        write_report(out)
    emit(stats, as_json, lambda s: repeat_summary(s) + f"\nwrote {out / 'repeat.json'} and {out / 'repeat.png'}"
         + (f"\nwrote {out / 'report.html'}" if report else ""))
