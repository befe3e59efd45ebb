"""Rejecting 3-D points by the per-point quality their reconstruction wrote, before the fits.

``fusedge reconstruct fringe`` writes each point's depth standard deviation (PLY ``sigma_mm``: large
where the fringe modulation is low, in shadows, on dark or saturated pixels) and ``fusedge reconstruct
laser`` each point's residual against the integrated height map (``residual_mm``: the stripe noise on
a face, large on a wall's edge and on a stray reflection). A point far worse than the cloud's own
typical quality is rejected:

* ``sigma_mm``: ``sigma > point_sigma_ratio x median(sigma)`` (default 3);
* ``residual_mm``: ``|r - median(r)| > point_residual_sigmas x 1.4826 MAD(r)`` (default 4: a robust
  4-sigma bound, which Gaussian stripe noise exceeds on 0.006 % of the points).

Both bounds are relative to the cloud itself, so they hold in any unit and on any sensor; by their
construction (a median, a MAD) they reject fewer than half of the points. A point whose quality is
unknown (NaN: a laser point where the height map has no cell) is kept: it is no worse known than a
point of a cloud without a quality, and the measurement's own outlier filtering still sees it.
Settings of :class:`~fusedge.measure.config.MeasureConfig`: ``point_quality`` ("auto": apply when
the cloud has a quality; "off"), ``point_sigma_ratio``, ``point_residual_sigmas``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["point_quality_mask", "RULES"]

#: quality property -> how its bound is stated (``{k}`` the setting's value)
RULES = {"sigma_mm": "sigma_mm > {k:g} x its median",
         "residual_mm": "|residual_mm - its median| > {k:g} x its robust sigma (1.4826 MAD)"}


def point_quality_mask(quality: dict | None, *, sigma_ratio: float = 3.0, residual_sigmas: float = 4.0,
                       enabled: bool = True) -> tuple[np.ndarray | None, dict | None]:
    """Which points to keep, by the first per-point quality of ``quality`` ({name: (N,) mm}, as
    :class:`~fusedge.types.PointCloud` holds it) that :data:`RULES` knows.

    Returns
    -------
    keep : (N,) bool or None
        None when nothing is rejected (no known quality, ``enabled`` False, every point within the
        bound): the caller uses the cloud as it is, without a copy.
    block : dict or None
        None without a known quality; ``{"property", "applied": False}`` when not ``enabled``; else
        the ``point_quality`` block of the result's ``cloud``: ``property``, ``applied``, ``rule``,
        ``bound_mm`` (the largest sigma, or deviation from the median, kept), ``median_mm``,
        ``n_points``, ``n_rejected``, ``n_unknown`` (NaN: kept).
    """
    from fusedge.geometry.stats import median

    name = next((n for n in RULES if quality and n in quality), None)
    if name is None:
        return None, None
    if not enabled:
        return None, {"property": name, "applied": False}
    q = np.asarray(quality[name], dtype=np.float64)
    fin = np.isfinite(q)
    n_fin = int(np.count_nonzero(fin))
    k = float(sigma_ratio if name == "sigma_mm" else residual_sigmas)
    block = {"property": name, "applied": bool(enabled), "rule": RULES[name].format(k=k), "bound_mm": None,
             "median_mm": None, "n_points": int(q.size), "n_rejected": 0, "n_unknown": int(q.size - n_fin)}
    if n_fin == 0:
        return None, block
    v = q if n_fin == q.size else q[fin]
    med = float(median(v))
    block["median_mm"] = med
    if name == "sigma_mm":
        bound = k * med
        bad = q > bound  # (NaN compares False: kept)
    else:
        mad = float(median(np.abs(v - med)))
        bound = k * 1.4826 * mad
        bad = np.abs(q - med) > bound
    if bound <= 0:  # (a constant quality: nothing stands out)
        return None, block
    block["bound_mm"] = float(bound)
    n_bad = int(np.count_nonzero(bad))
    if n_bad == 0:
        return None, block
    block["n_rejected"] = n_bad
    return ~bad, block
