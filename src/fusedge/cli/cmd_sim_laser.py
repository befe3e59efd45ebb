"""`fusedge sim laser`: simulated laser-stripe scans of the paper's block with exact truth."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import sim_app
from fusedge.cli._common import JSON_OPTION, emit


def _human(r: dict) -> str:
    b = r["block_mm"]
    lines = [f"simulated laser scan in {r['out_dir']}: block {b['length_mm']:.3f} x {b['width_mm']:.3f} x "
             f"{b['height_mm']:.3f} mm, {len(r['views'])} views x {r['n_frames']} frames"]
    for v in r["views"]:
        lines.append(f"  {v['folder']}: nominal {v['nominal_rotation_deg']:g} deg, true {v['rotation_deg'] % 360:.3f} deg")
    lines.append("  files: viewK/frame_NNN.png, laser.json, truth.json, truth_height.tiff")
    return "\n".join(lines)


@sim_app.command("laser")
def sim_laser_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder."),
    seed: int = typer.Option(0, "--seed", help="Random seed (block jitter, placement, speckle, noise)."),
    views: int = typer.Option(4, "--views", help="Number of views (1-4; nominal 0, 90, 180, 270 deg)."),
    frames: int = typer.Option(250, "--frames", help="Frames (stripe positions) per view."),
    width: int = typer.Option(640, "--width", help="Image width (px)."),
    height: int = typer.Option(480, "--height", help="Image height (px)."),
    place_deg: float = typer.Option(3.0, "--place-deg", help="Hand-placement error bound (deg) per view."),
    place_mm: float = typer.Option(5.0, "--place-mm", help="Hand-placement error bound (mm) per view."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Render the frames of a laser sheet swept across the block, for each hand-placed view."""
    from fusedge.jobs.sim import sim_laser_files

    result = sim_laser_files(out, seed=seed, n_views=views, n_frames=frames, image_size=(width, height),
                             place_deg=place_deg, place_mm=place_mm)
    emit(result, as_json, _human)
