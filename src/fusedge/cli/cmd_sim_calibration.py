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
    from fusedge.jobs.sim import sim_calibration_files

    emit(sim_calibration_files("camera", out, seed=seed, n_views=views, board=board, image_size=image_size,
                               parallel=parallel), as_json, _files_text)


@calibration_app.command("extrinsics")
def sim_calibration_extrinsics_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (view_NN/, part_NN/, cam.json, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Draws the rig, the plates and the noise."),
    views: int = typer.Option(10, "--views", help="Drilled calibration plates (image.png + cloud.ply each)."),
    parts: int = typer.Option(0, "--parts", help="Plates to measure, seen by the same rig."),
    image_size: tuple[int, int] = typer.Option((1200, 900), "--image-size", help="Image width and height, px."),
    relief: str = typer.Option("flat", "--relief", help="Calibration plates: flat, or step (a second level 4-8 mm "
                               "higher, holes on both, the outer boundary in view)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Drilled plates seen by one fixed rig of a 2-D camera and a 3-D probe."""
    from fusedge.jobs.sim import sim_calibration_files

    emit(sim_calibration_files("extrinsics", out, seed=seed, n_views=views, n_parts=parts, image_size=image_size,
                               relief=relief),
         as_json, _files_text)


@calibration_app.command("laser")
def sim_calibration_laser_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (pose_NN/, board.toml, cam.json, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Draws the board poses and the noise."),
    poses: int = typer.Option(3, "--poses", help="Board poses (the first on the platform); 1 is degenerate."),
    frames: int = typer.Option(250, "--frames", help="Frames of the scan (the rig of `fusedge sim laser`)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """A flat board under the laser scanner of `fusedge sim laser`, with stripe frames."""
    from fusedge.jobs.sim import sim_calibration_files

    emit(sim_calibration_files("laser", out, seed=seed, n_poses=poses, n_frames=frames), as_json, _files_text)


@calibration_app.command("fringe")
def sim_calibration_fringe_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (view_NN/, part_NN/, board.toml, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Draws the head, the board poses and the noise."),
    views: int = typer.Option(10, "--views", help="Board poses (board.png, both axes' fringe frames, capture.json each)."),
    parts: int = typer.Option(0, "--parts", help="Plates of `fusedge sim fringe` captured by the same head."),
    image_size: tuple[int, int] = typer.Option((640, 480), "--image-size", help="Camera image width and height, px."),
    mm_per_px: float = typer.Option(0.05, "--mm-per-px", help="Camera pixel footprint at the working distance (mm)."),
    ramp: int = typer.Option(0, "--ramp", help="Also capture a grey ramp of this many projector levels (0: none)."),
    parallel: bool = typer.Option(False, "--parallel", help="All boards in parallel planes (a degenerate capture)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """A board under a camera-projector head's fringes (both projector axes), and plates seen by the same head."""
    from fusedge.jobs.sim import sim_calibration_files

    emit(sim_calibration_files("fringe", out, seed=seed, n_views=views, n_parts=parts, image_size=image_size,
                               mm_per_px=mm_per_px, ramp_levels=ramp, parallel=parallel), as_json, _files_text)
