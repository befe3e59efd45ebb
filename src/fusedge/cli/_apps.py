"""The Typer application objects. Command modules import these and register themselves."""

import typer

app = typer.Typer(
    name="fusedge",
    help="Fuse 3-D data with 2-D images: reconstruct parts, fuse edge maps, measure critical dimensions.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
sim_app = typer.Typer(help="Simulated scenes with exact ground truth.", no_args_is_help=True)
reconstruct_app = typer.Typer(help="3-D reconstruction from raw captures.", no_args_is_help=True)
calibrate_app = typer.Typer(help="Calibration of cameras and sensors.", no_args_is_help=True)

app.add_typer(sim_app, name="sim")
app.add_typer(reconstruct_app, name="reconstruct")
app.add_typer(calibrate_app, name="calibrate")
