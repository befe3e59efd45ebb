"""`fusedge sim plate`: simulate a drilled plate (camera image, point cloud, calibration, truth)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import sim_app
from fusedge.cli._common import JSON_OPTION, emit


def _human(r: dict) -> str:
    strip = r["side_face_strip_px"]
    face = f"side face seen as a {strip:.1f} px strip" if strip > 0 else "side face hidden"
    lines = [f"plate scene, seed {r['seed']} (noise seed {r['noise_seed']}), texture {r['texture']}, "
             f"{r['image_size'][0]} x {r['image_size'][1]} px at {r['mm_per_px']:.5f} mm/px, "
             f"{r['n_points']} cloud points"]
    if r["setup_options"]:  # the set-up line when a set-up option was given
        lines.append(f"  background {r['background']}{' (back-lit)' if r['backlight'] else ''}, {face}")
    for h, cd in zip(r["holes"], r["critical_dimensions"]):
        lines.append(f"  hole {h['index']}: diameter {h['diameter_mm']:.4f} mm at ({h['center_px'][0]:.2f}, "
                     f"{h['center_px'][1]:.2f}) px, CD to the boundary {cd['distance_mm']:.4f} mm")
    lines += [f"  wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


@sim_app.command("plate")
def sim_plate_cmd(
    seed: int = typer.Option(0, "--seed", help="Draws the part, the camera and the noise levels."),
    texture: str = typer.Option("fibre", "--texture", help="Plate-top texture: fibre, plain or shiny."),
    out: Path = typer.Option(..., "--out", help="Output folder (image.png, cloud.ply, calib.json, truth.json)."),
    image_size: tuple[int, int] = typer.Option((1600, 1200), "--image-size", help="Image width and height, px."),
    noise_seed: int = typer.Option(None, "--noise-seed", help="Draws the noise only (default: the seed): "
                                   "the same part captured again."),
    background: str = typer.Option("table", "--background", help="table (the plate rests on a table that "
                                   "returns 3-D points) or void (nothing behind the part: no 3-D point off it)."),
    backlight: bool = typer.Option(False, "--backlight", help="Bright background (back-light or white table): "
                                   "holes brighter than the plate."),
    background_level: float = typer.Option(None, "--background-level", help="Background albedo / level relative "
                                           "to the exposure, 0 - 1.6 (default: drawn; dark, or bright with --backlight)."),
    side_face: str = typer.Option("auto", "--side-face", help="visible (the camera sees the side face as a strip "
                                  "beyond the boundary), hidden, or auto (as drawn)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Simulate a machined plate with drilled holes seen by a 3-D sensor and a tilted camera."""
    from fusedge.jobs.sim import sim_plate_files

    result = sim_plate_files(out, seed=seed, texture=texture, image_size=image_size, noise_seed=noise_seed,
                             background=background, backlight=backlight, side_face=side_face,
                             background_level=background_level)
    setup = (background != "table" or backlight or side_face != "auto" or background_level is not None)
    emit(result, as_json, lambda r: _human({**r, "setup_options": setup}))
