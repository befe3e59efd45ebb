"""The fit-transform job: point pairs from a CSV -> a fitted 2-D (or 3-D) transform."""

from __future__ import annotations

import numpy as np

from fusedge.errors import EstimationError, InputError
from fusedge.types import SCHEMA_VERSION

__all__ = ["fit_transform_file", "ROBUST_METHODS", "RIGID_METHODS", "MAX_ABS_COORD"]

ROBUST_METHODS = ("ransac", "lmeds")
RIGID_METHODS = ("svd", "horn")
#: The largest coordinate magnitude fitted (float64 keeps 1e-4 of a unit at 1e12).
MAX_ABS_COORD = 1e12


def fit_transform_file(pairs_csv, *, model: str = "affine", robust: bool = False, method: str = "lmeds",
                       threshold=None, rigid_method: str = "svd") -> dict:
    """Fit ``model`` mapping (x, y) onto (x_prime, y_prime) of ``pairs_csv`` (``robust``: by ``method``,
    ransac or lmeds, reporting inliers); returns the dict `fusedge fit-transform` prints."""
    from fusedge.geometry.transforms import MODELS, fit_transform
    from fusedge.io.pairs import read_point_pairs

    if model not in MODELS:
        raise InputError(f"`model` must be one of {', '.join(MODELS)}, got {model!r}")
    if method not in ROBUST_METHODS:
        raise InputError(f"`method` must be ransac or lmeds, got {method!r}")
    if rigid_method not in RIGID_METHODS:
        raise InputError(f"`rigid_method` must be svd or horn, got {rigid_method!r}")
    src, dst = read_point_pairs(pairs_csv)
    from fusedge.validate import number

    number(threshold, "threshold", gt=0, le=1e6, optional=True)
    big = max(float(np.abs(src).max()), float(np.abs(dst).max()))
    if big > MAX_ABS_COORD:  # squares and products of such values overflow: not a geometry question
        raise InputError(f"coordinates reach {big:.3g}: beyond +-{MAX_ABS_COORD:.0e} the fit's sums of squares "
                         "lose every digit or overflow; rescale the points", pairs_csv)
    try:
        fit = fit_transform(src, dst, model=model, robust=method if robust else None, threshold=threshold,
                            rigid_method=rigid_method)
    except EstimationError as e:
        raise InputError(str(e), pairs_csv) from None
    return {
        "schema_version": SCHEMA_VERSION,
        "model": model,
        "method": fit.method,
        "n_pairs": int(len(src)),
        "matrix": np.round(fit.matrix, 10),
        "rms_px": fit.rms,
        "inliers": np.flatnonzero(fit.inliers).tolist(),
        "residuals_px": fit.residuals,
    }
