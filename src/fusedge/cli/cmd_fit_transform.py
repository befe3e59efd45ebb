"""`fusedge fit-transform`: fit a transform to point pairs read from a CSV."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import app
from fusedge.cli._common import emit

MODELS_HELP = "rigid, similarity, affine, projective"   # geometry.transforms.MODELS (a test keeps them equal)


def _human(r: dict) -> str:
    lines = [f"{r['model']} fit ({r['method']}) of {r['n_pairs']} pairs: rms {r['rms_px']:.4f}, "
             f"{len(r['inliers'])} inliers"]
    lines += ["  " + "  ".join(f"{v:12.4f}" for v in row) for row in r["matrix"]]
    return "\n".join(lines)


@app.command("fit-transform")
def fit_transform_cmd(
    pairs_csv: Path = typer.Argument(..., help="CSV with header x,y,x_prime,y_prime (or x,y,z,x_prime,y_prime,z_prime)."),
    model: str = typer.Option("affine", "--model", help=f"One of {MODELS_HELP}."),
    robust: bool = typer.Option(False, "--robust", help="Robust fit (RANSAC or LMedS, see --method); reports inliers."),
    method: str = typer.Option("lmeds", "--method", help="Robust estimator with --robust: ransac or lmeds."),
    threshold: float = typer.Option(None, "--threshold", help="Inlier threshold (points' units, px); default 2 for RANSAC, 2.5 robust sigma for LMedS."),
    rigid_method: str = typer.Option("svd", "--rigid-method", help="Closed form for --model rigid: svd or horn."),
    text: bool = typer.Option(False, "--text", help="Human text instead of the default JSON."),
) -> None:
    """Fit a 2-D (or 3-D) transform mapping (x, y) onto (x_prime, y_prime); prints JSON."""
    from fusedge.jobs.fit_transform import fit_transform_file

    result = fit_transform_file(pairs_csv, model=model, robust=robust, method=method, threshold=threshold,
                                rigid_method=rigid_method)
    emit(result, as_json=not text, human=_human)
