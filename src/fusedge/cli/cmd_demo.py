"""`fusedge demo`: simulate a fibre plate and measure it (the product in one command)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("demo_out"), "--out", help="Output folder."),
    seed: int = typer.Option(0, "--seed", help="Scene seed."),
) -> None:
    """Simulate a fibre-composite plate (image + cloud + calibration + truth), measure it, compare with truth."""
    from fusedge.jobs.demo import demo
    from fusedge.report.measure import summary_text, truth_comparison_text

    from fusedge.report.html import write_report

    d = demo(out, seed=seed, progress=typer.echo)
    report = write_report(out)  # OUT/report.html beside result.json
    typer.echo(summary_text(d["result"], out, [*d["files"], report]))
    typer.echo(truth_comparison_text(d["truth_comparison"]))
