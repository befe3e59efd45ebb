"""`fusedge batch`: inspect the parts of a manifest on Dask (embedded or a running cluster)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.cli._common import JSON_OPTION, emit


def _human(s: dict, out: Path) -> str:
    p, r = s["parts"], s["run"]
    head = f"yield {100 * s['yield']:.1f} %, " if s["yield"] is not None else ""
    lines = [f"fusedge batch: {head}{p['total']} parts: {p['passed']} passed, {p['failed']} out of tolerance, "
             f"{p['doubtful']} doubtful, {p['measured']} measured, {p['errored']} errored ({r['computed']} run, {r['skipped']} done before)"]
    lines += [f"  error {f['part_id']}: {f['kind']}: {f['message']}" for f in s["failures"]]
    for c in s["characteristics"]:
        k = c.get("capability") or {}
        cap = "" if k.get("cpk") is None else f"  Cpk {k['cpk']:.2f}  Ppk {k['ppk']:.2f}"
        mean = "-" if c["mean"] is None else f"{c['mean']:.4f}"
        std = "" if c["std"] is None else f" std {1e3 * c['std']:.2f} um" if c["unit"] == "mm" else f" std {c['std']:.3g}"
        lines.append(f"  {c['char_id']:<8} n {c['n']:<5} mean {mean} {c['unit']}{std}{cap}")
    lines.append(f"wrote {out / 'results.csv'}, results.parquet, summary.json, report.html and parts/")
    return "\n".join(lines)


@app.command("batch")
def batch_cmd(
    manifest: Path = typer.Argument(..., help="CSV (part_id,image,cloud,calib[,kind]; paths relative to it) "
                                    "or a folder of part folders."),
    out: Path = typer.Option(..., "--out", help="Batch folder: parts/, results.csv/.parquet, summary.json, "
                             "report.html. A re-run resumes in it."),
    recipe: Path = typer.Option(None, "--recipe", help="TOML recipe (pass/fail; exit 1 when a part is out of tolerance)."),
    workers: int = typer.Option(None, "--workers", help="Local worker processes (default: the CPUs)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler (tcp://HOST:8786) "
                                  "instead of the local cluster."),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="Run again the parts that errored last time."),
    memory_limit: str = typer.Option("auto", "--memory-limit", help="Memory limit per local worker (2GiB, auto)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Inspect many parts: resumable, a failed part is an error row, the line's statistics.

    Exit codes: 0 every part ran and passed, 1 a part is out of tolerance or doubtful, 4 a part errored.
    """
    import sys

    from fusedge.validate import memory_size, out_folder

    out_folder(out, "out")  # before the cluster starts (a resumed batch folder is an existing folder)
    if memory_limit != "auto":
        memory_size(memory_limit, "--memory-limit")
    from fusedge.batch import run  # (Dask's distributed: imported once the options are checked)

    try:
        summary = run(manifest, recipe, out, workers=workers, scheduler=scheduler, retry_failed=retry_failed,
                      memory_limit=memory_limit)
    except KeyboardInterrupt:
        sys.stderr.write("fusedge batch: interrupted; finished parts are kept, run again to resume\n")
        raise typer.Exit(130) from None
    emit(summary, as_json, lambda s: _human(s, out))
    raise typer.Exit(summary["exit_code"])
