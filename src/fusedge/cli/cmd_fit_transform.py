"""`fusedge fit-transform`: fit a transform to point pairs read from a CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from fusedge.cli._apps import app
from fusedge.cli._common import emit
from fusedge.errors import EstimationError, InputError
from fusedge.geometry.transforms import MODELS, fit_transform
from fusedge.io.pairs import read_point_pairs


def _human(r: dict) -> str:
    lines = [f"{r['model']} fit ({r['method']}) of {r['n_pairs']} pairs: rms {r['rms_px']:.4f}, "
             f"{len(r['inliers'])} inliers"]
    lines += ["  " + "  ".join(f"{v:12.4f}" for v in row) for row in r["matrix"]]
    return "\n".join(lines)


@app.command("fit-transform")
def fit_transform_cmd(
    pairs_csv: Path = typer.Argument(..., help="CSV with header x,y,x_prime,y_prime (or x,y,z,x_prime,y_prime,z_prime)."),
    model: str = typer.Option("affine", "--model", help=f"One of {', '.join(MODELS)}."),
    robust: bool = typer.Option(False, "--robust", help="Robust fit (RANSAC or LMedS, see --method); reports inliers."),
    method: str = typer.Option("lmeds", "--method", help="Robust estimator with --robust: ransac or lmeds."),
    threshold: float = typer.Option(None, "--threshold", help="Inlier threshold (points' units, px); default 2 for RANSAC, 2.5 robust sigma for LMedS."),
    rigid_method: str = typer.Option("svd", "--rigid-method", help="Closed form for --model rigid: svd or horn."),
    text: bool = typer.Option(False, "--text", help="Human text instead of the default JSON."),
) -> None:
    """Fit a 2-D (or 3-D) transform mapping (x, y) onto (x_prime, y_prime); prints JSON."""
    if model not in MODELS:
        raise InputError(f"--model must be one of {', '.join(MODELS)}, got {model!r}")
    if method not in ("ransac", "lmeds"):
        raise InputError(f"--method must be ransac or lmeds, got {method!r}")
    if rigid_method not in ("svd", "horn"):
        raise InputError(f"--rigid-method must be svd or horn, got {rigid_method!r}")
    src, dst = read_point_pairs(pairs_csv)
    try:
        fit = fit_transform(src, dst, model=model, robust=method if robust else None,
                            threshold=threshold, rigid_method=rigid_method)
    except EstimationError as e:
        raise InputError(str(e), pairs_csv) from None
    result = {
        "schema_version": 1,
        "model": model,
        "method": fit.method,
        "n_pairs": int(len(src)),
        "matrix": np.round(fit.matrix, 10),
        "rms_px": fit.rms,
        "inliers": np.flatnonzero(fit.inliers).tolist(),
        "residuals_px": fit.residuals,
    }
    emit(result, as_json=not text, human=_human)
