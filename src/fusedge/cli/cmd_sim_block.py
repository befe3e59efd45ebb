"""`fusedge sim block`: the 2009 paper's wooden block as a range image + intensity image pair."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import sim_app
from fusedge.cli._common import JSON_OPTION, emit


def _human(r: dict) -> str:
    A = r["affine_range_to_intensity"]
    lines = [f"block scene (seed {r['seed']}): range {r['range_shape'][1]}x{r['range_shape'][0]} px, "
             f"intensity {r['intensity_shape'][1]}x{r['intensity_shape'][0]} px, {r['n_corners']} truth corners"]
    if r.get("variety") or r["range_format"] != "depth":
        lk = r["look"]
        lines.append(f"range format {r['range_format']}, {lk['range_px_mm']:.3f} mm/px; light azimuth "
                     f"{lk['light_azimuth_deg']:.0f} deg, elevation {lk['light_elevation_deg']:.0f} deg; pockets "
                     + ", ".join(f"{k} {v}" for k, v in lk["pockets"].items()))
    lines += ["affine range -> intensity:"]
    lines += ["  " + "  ".join(f"{v:10.4f}" for v in row) for row in A]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


@sim_app.command("block")
def sim_block_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (range.tiff or range.png, intensity.png, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Random seed (block jitter, affine, light, noise)."),
    range_px_mm: float = typer.Option(None, "--range-px-mm", help="Range pixel size on the platform (mm); default 1, or drawn in 0.5-1 with --variety."),
    nominal: bool = typer.Option(False, "--nominal", help="The paper's nominal block (no jitter of dimensions)."),
    range_format: str = typer.Option("depth", "--range-format", help="depth (sensor stand-off minus height, smaller is nearer) or height (above the platform, 0 on the platform)."),
    range_file: str = typer.Option("tiff", "--range-file", help="tiff (float32 mm) or png (16-bit counts of --range-scale mm)."),
    range_scale: float = typer.Option(0.01, "--range-scale", help="mm per count of a --range-file png."),
    variety: bool = typer.Option(False, "--variety", help="Draw the variety of real captures from the seed: pitch 0.5-1 mm, scale 1.2-2.0 per axis, rotation +-15 deg, shear +-0.05, light from any side, pockets painted and/or cut, grain."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Render the block: a range image and an intensity image related by a random affine."""
    from fusedge.jobs.sim import sim_block_files

    emit(sim_block_files(out, seed=seed, range_px_mm=range_px_mm, nominal=nominal, range_format=range_format,
                         range_file=range_file, range_scale=range_scale, variety=variety), as_json, _human)
