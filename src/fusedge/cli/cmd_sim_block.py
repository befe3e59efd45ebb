"""`fusedge sim block`: the 2009 paper's wooden block as a range image + intensity image pair."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import sim_app
from fusedge.cli._common import JSON_OPTION, emit


def _human(r: dict) -> str:
    A = r["affine_range_to_intensity"]
    lines = [f"block scene (seed {r['seed']}): range {r['range_shape'][1]}x{r['range_shape'][0]} px, "
             f"intensity {r['intensity_shape'][1]}x{r['intensity_shape'][0]} px, {r['n_corners']} truth corners",
             "affine range -> intensity:"]
    lines += ["  " + "  ".join(f"{v:10.4f}" for v in row) for row in A]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


@sim_app.command("block")
def sim_block_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (range.tiff, intensity.png, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Random seed (block jitter, affine, light, noise)."),
    range_px_mm: float = typer.Option(1.0, "--range-px-mm", help="Range pixel size on the platform (mm)."),
    nominal: bool = typer.Option(False, "--nominal", help="The paper's nominal block (no jitter of dimensions)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Render the block: range image (float32 TIFF, depth mm) and intensity image related by a random affine."""
    from fusedge.jobs.sim import sim_block_files

    emit(sim_block_files(out, seed=seed, range_px_mm=range_px_mm, nominal=nominal), as_json, _human)
