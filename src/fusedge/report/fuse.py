"""Fuse's report: the result dict, the summary text, and the files (result.json, fused.png,
fused_edges.npz, plots/)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fusedge.report.schema import timing_ms

__all__ = ["fuse_result", "fuse_summary", "write_fuse_outputs"]


def fuse_summary(r: dict) -> str:
    """The human summary `fusedge fuse` prints."""
    e = r["edges"]
    lines = [f"fusion path: {r['path']}  ({r['regions']['range']} range / {r['regions']['intensity']} "
             f"intensity closed regions, {len(r['control_points'])} control points)",
             "affine range -> intensity (after ICP):"]
    lines += ["  " + "  ".join(f"{v:11.5f}" for v in row) for row in r["affine_range_to_intensity"]]
    lines.append(f"ICP: {r['icp']['iterations']} iterations, rms {r['icp']['rms_px']:.3f} px, "
                 f"{r['icp']['n_matched']} pairs")
    lines.append(f"edges: both {e['both']}, range only {e['range_only']}, intensity only {e['intensity_only']}")
    if r.get("note"):
        lines.append(f"note: {r['note']}")
    lines.append(f"time {r['timing_ms']['total'] / 1e3:.2f} s; wrote {', '.join(r['files'])}")
    return "\n".join(lines)


def fuse_result(res, timing: dict) -> dict:
    """The result dict of a :class:`~fusedge.fuse.pipeline.FusionResult` with ``timing_ms`` (``timing``:
    the job's stages in ms; the stage's own are inserted before ``total``)."""
    result = res.to_dict()
    result.pop("time_s", None)
    stages = {k: v for k, v in timing_ms(res.timings_s).items() if k != "total"}
    result["timing_ms"] = {**{k: v for k, v in timing.items() if k != "total"}, **stages, "total": timing["total"]}
    return result


def write_fuse_outputs(out_dir: str | os.PathLike, res, intensity: np.ndarray, timing: dict, *,
                       plots: bool = False) -> dict:
    """Write fused.png, fused_edges.npz, (``plots``) the signature plots and, last, result.json.

    Returns the result dict (:func:`fuse_result`) with ``files`` (the paths written) added after
    ``result.json`` was written.
    """
    from fusedge.fuse.pipeline import LABELS, fused_image
    from fusedge.io import atomic_path, write_image, write_json_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = fuse_result(res, timing)
    files = [str(out / "result.json"), str(out / "fused.png"), str(out / "fused_edges.npz")]
    write_image(out / "fused.png", fused_image(res, intensity))
    with atomic_path(out / "fused_edges.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, points_px=res.fused_points_px, labels=res.fused_labels,
                                label_names=np.array(LABELS), range_px=res.fused_range_px,
                                affine_range_to_intensity=res.affine)
    if plots:
        from fusedge.fuse.signatures import plot_signature

        pdir = out / "plots"
        pdir.mkdir(exist_ok=True)
        for name, sigs in (("range", res.range_signatures), ("intensity", res.intensity_signatures)):
            for k, s in enumerate(sigs):
                path = pdir / f"signature_{name}_{k:02d}.png"
                with atomic_path(path) as tmp:
                    plot_signature(s, tmp, title=f"{name} region {k}: {len(s.peak_index)} peaks, "
                                                 f"{len(s.prominent_index)} prominent")
                files.append(str(path))
    write_json_atomic(out / "result.json", result)
    result["files"] = files
    return result
