"""`fusedge report DIR`: the self-contained HTML inspection report of a result folder."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app


@app.command("report")
def report_cmd(
    folder: Path = typer.Argument(..., help="A result folder of measure, repeat, fuse or reconstruct (result.json or repeat.json)."),
) -> None:
    """Write FOLDER/report.html: verdict, characteristics table, images with callouts, plots; opens offline."""
    from fusedge.validate import in_folder

    in_folder(folder, "result folder")  # (before Jinja2 and the renderers load)
    from fusedge.report.html import write_report

    typer.echo(f"wrote {write_report(folder)}")
