"""Fringe reconstruction's report: the result dict, the summary text and ``result.json``."""

from __future__ import annotations

from pathlib import Path

from fusedge.types import SCHEMA_VERSION

__all__ = ["fringe_result", "fringe_summary"]


def fringe_result(rec, cal, files: dict, out_dir=None, *, timing: dict) -> dict:
    """The result dict of a :class:`~fusedge.reconstruct.fringe.pipeline.FringeReconstruction`;
    with ``out_dir``, also written there as ``result.json`` (listed in ``files``)."""
    body = rec.to_dict()
    body["stats"] = {k: v for k, v in body["stats"].items() if k not in ("decode_s", "geometry_s")}  # -> timing_ms
    files = dict(files)
    if out_dir is not None:
        files["result"] = Path(out_dir) / "result.json"
    result = {"schema_version": SCHEMA_VERSION, "kind": cal.kind, "image_size": list(cal.camera.image_size),
              "periods_px": sorted(cal.periods()), **body,
              "files": {k: str(v) for k, v in files.items()}, "timing_ms": dict(timing)}
    if out_dir is not None:
        from fusedge.io import write_json_atomic

        write_json_atomic(files["result"], result)
    return result


def fringe_summary(r: dict) -> str:
    """The human summary `fusedge reconstruct fringe` prints."""
    s, t = r["stats"], r["timing_ms"]
    lines = [f"fringe reconstruction ({r['kind']}, {s['unwrap_method']} unwrapping, periods "
             f"{', '.join(f'{p:g}' for p in r['periods_px'])} px): {s['n_points']} points "
             f"({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]} px), "
             f"depth {r['depth_min_mm']:.3f} .. {r['depth_max_mm']:.3f} mm",
             f"saturated: {s['n_recovered']} recovered from their unsaturated frames, {s['n_saturated']} masked; "
             f"{s['n_discontinuity']} masked at depth steps; "
             f"time {t['total'] / 1e3:.2f} s (decode {t['decode'] / 1e3:.2f} s, geometry {t['geometry'] / 1e3:.2f} s)"]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)
