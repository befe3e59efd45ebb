"""`fusedge sim calibration camera|extrinsics|fringe|laser`: captures of calibration targets for one
fixed rig, with the truth."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import sim_app
from fusedge.cli._common import JSON_OPTION, emit

calibration_app = typer.Typer(help="Captures of calibration targets for one fixed rig, with the truth.",
                              no_args_is_help=True)
sim_app.add_typer(calibration_app, name="calibration")


def _files_text(r: dict) -> str:
    return "\n".join([r["summary"], *[f"  wrote {p}" for p in r["files"]]])


@calibration_app.command("camera")
def sim_calibration_camera_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (view_NN.png, board.toml, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Draws the camera, the board poses and the noise."),
    views: int = typer.Option(20, "--views", help="Number of views."),
    board: str = typer.Option("checkerboard", "--board", help="checkerboard, charuco, circles or acircles."),
    image_size: tuple[int, int] = typer.Option((960, 720), "--image-size", help="Image width and height, px."),
    parallel: bool = typer.Option(False, "--parallel", help="All boards in parallel planes (a degenerate capture)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Views of a calibration board by one camera (pinhole + distortion, blur, noise)."""
    from fusedge.sim.calibration import sim_camera_files

    emit(sim_camera_files(out, seed=seed, n_views=views, board=board, image_size=image_size, parallel=parallel),
         as_json, _files_text)
