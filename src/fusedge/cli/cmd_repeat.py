"""`fusedge repeat`: repeatability over N captures (the 2018 paper's 30-repeat test)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.cli._common import emit
from fusedge.errors import InputError, NothingFoundError
from fusedge.io import write_json_atomic
from fusedge.measure.config import MeasureConfig
from fusedge.measure.repeat import plot_repeat, read_manifest, repeat_stats, sim_crb, simulated_runs
from fusedge.measure.run import run_measure


def _human(s: dict) -> str:
    lines = [f"fusedge repeat: {s['n_runs']} runs, {s['missed_detections']} missed detections"]
    for f in s["features"]:
        extra = ""
        if "truth_mm" in f:
            extra += f"  bias {1e3 * f['bias_mm']:+.2f} um"
        if "std_over_crb" in f:
            extra += f"  std/CRB {f['std_over_crb']:.2f}"
        lines.append(f"  {f['name']:<14} mean {f['mean_mm']:.4f} mm  std {1e3 * f['std_mm']:.2f} um  "
                     f"repeatability {f['repeatability_pct']:.4f} %{extra}")
    return "\n".join(lines)


@app.command("repeat")
def repeat_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder for repeat.json and repeat.png."),
    runs: int = typer.Option(30, "--runs", help="Number of captures (with --sim), or at most this many from --manifest."),
    sim: int = typer.Option(None, "--sim", help="Simulate one plate geometry (this seed) with fresh noise per run."),
    manifest: Path = typer.Option(None, "--manifest", help="Folder of capture folders, or CSV image,cloud,calib."),
    texture: str = typer.Option("fibre", "--texture", help="With --sim: plain, fibre or shiny."),
    image_size: tuple[int, int] = typer.Option((1600, 1200), "--image-size", help="With --sim: W H."),
    background: str = typer.Option("table", "--background", help="With --sim: table or void."),
    backlight: bool = typer.Option(False, "--backlight", help="With --sim: bright background."),
    side_face: str = typer.Option("auto", "--side-face", help="With --sim: visible, hidden or auto."),
    mode: str = typer.Option("fused", "--mode", help="fused, 2d or 3d."),
    as_json: bool = typer.Option(False, "--json", help="Print repeat.json."),
) -> None:
    """Measure N captures of one part; mean, std and repeatability per feature, plus a plot (Fig. 9)."""
    if (sim is None) == (manifest is None):
        raise InputError("give exactly one of --sim SEED or --manifest PATH")
    if runs < 2:
        raise InputError(f"--runs must be >= 2, got {runs}")
    if texture not in ("plain", "fibre", "shiny"):
        raise InputError(f"--texture must be plain, fibre or shiny, got {texture!r}")
    cfg = MeasureConfig(mode=mode)
    crb = {}
    if sim is not None:
        results, truth = simulated_runs(sim, runs, texture=texture, image_size=image_size, config=cfg,
                                        background=background, backlight=backlight, side_face=side_face)
        results = [r for r in results if r["holes"]]
        if results:
            crb = sim_crb(truth, results[0])
    else:
        truth = None
        results = []
        for img, cld, cal in read_manifest(manifest)[:runs]:
            try:
                results.append(run_measure(img, cld, cal, None, config=cfg))
            except NothingFoundError:
                continue
    stats = repeat_stats(results, truth=truth, crb=crb)
    stats["source"] = {"sim_seed": sim, "texture": texture if sim is not None else None,
                       **({"background": background, "backlight": backlight, "side_face": side_face} if sim is not None else {}),
                       "manifest": str(manifest) if manifest else None, "mode": mode}
    out.mkdir(parents=True, exist_ok=True)
    plot_repeat(stats, out / "repeat.png")
    write_json_atomic(out / "repeat.json", stats)
    emit(stats, as_json, lambda s: _human(s) + f"\nwrote {out / 'repeat.json'} and {out / 'repeat.png'}")
