"""`fusedge demo`: simulate a fibre plate and measure it (the product in one command)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.measure.run import run_measure, summary_text


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("demo_out"), "--out", help="Output folder."),
    seed: int = typer.Option(0, "--seed", help="Scene seed."),
) -> None:
    """Simulate a fibre-composite plate (image + cloud + calibration + truth), measure it, compare with truth."""
    import json

    from fusedge.sim.plate import simulate_plate, write_plate_scene

    tic = time.perf_counter()
    scene = simulate_plate(seed, texture="fibre")
    files = write_plate_scene(scene, out / "scene")
    t_sim = time.perf_counter() - tic
    typer.echo(f"simulated a fibre plate (seed {seed}) in {t_sim:.1f} s: {out / 'scene'}")
    result = run_measure(files["image"], files["cloud"], files["calib"], out)
    typer.echo(summary_text(result, out))
    from fusedge.report.html import write_report

    typer.echo(f"wrote {write_report(out, result)}")
    truth = json.loads(Path(files["truth"]).read_text())
    typer.echo("against the simulator's truth:")
    import numpy as np

    for i, h in enumerate(truth["holes"]):
        c = np.asarray(h["center_mm"], float)
        d = [np.linalg.norm(np.asarray(m["center_mm"]) - c) for m in result["holes"]]
        if not d or min(d) > 0.5:
            typer.echo(f"  truth hole {i}: not found")
            continue
        k = int(np.argmin(d))
        err = result["holes"][k]["diameter_mm"] - h["diameter_mm"]
        typer.echo(f"  H{k}: diameter error {1e3 * err:+.2f} um, centre error {1e3 * min(d):.2f} um")
        for cd in truth["critical_dimensions"]:
            if cd["hole"] != i:
                continue
            mc = [x for x in result["critical_dimensions"] if x["hole"] == k and x["line"] == 0]
            if mc:
                typer.echo(f"  CD H{k}-L0: error {1e3 * (mc[0]['distance_mm'] - cd['distance_mm']):+.2f} um")
