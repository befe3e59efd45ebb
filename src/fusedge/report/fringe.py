"""Fringe reconstruction's report: the result dict, the summary text and ``result.json``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["fringe_result", "fringe_summary"]


def fringe_result(rec, cal, files: dict, out_dir=None, *, time_s: float) -> dict:
    """The result dict of a :class:`~fusedge.reconstruct.fringe.pipeline.FringeReconstruction`;
    with ``out_dir``, also written there as ``result.json`` (listed in ``files``)."""
    d = rec.depth_mm[np.isfinite(rec.depth_mm)]
    files = dict(files)
    if out_dir is not None:
        files["result"] = Path(out_dir) / "result.json"
    result = {"schema_version": 1, "kind": cal.kind, "image_size": list(cal.camera.image_size),
              "periods_px": sorted(cal.periods()), "stats": rec.stats,
              "depth_min_mm": float(d.min()), "depth_max_mm": float(d.max()),
              "time_s": time_s, "files": {k: str(v) for k, v in files.items()}}
    if out_dir is not None:
        from fusedge.io import write_json_atomic

        write_json_atomic(files["result"], result)
    return result


def fringe_summary(r: dict) -> str:
    """The human summary `fusedge reconstruct fringe` prints."""
    s = r["stats"]
    lines = [f"fringe reconstruction ({r['kind']}, {s['unwrap_method']} unwrapping, periods "
             f"{', '.join(f'{p:g}' for p in r['periods_px'])} px): {s['n_points']} points "
             f"({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]} px), "
             f"depth {r['depth_min_mm']:.3f} .. {r['depth_max_mm']:.3f} mm",
             f"saturated: {s['n_recovered']} recovered from their unsaturated frames, {s['n_saturated']} masked; "
             f"{s['n_discontinuity']} masked at depth steps; "
             f"time {r['time_s']:.2f} s (decode {s['decode_s']:.2f} s, geometry {s['geometry_s']:.2f} s)"]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)
