"""Fuse's report: the result dict, the summary text, and the files (result.json, fused.png,
fused_edges.npz, plots/)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fusedge.report.schema import timing_ms

__all__ = ["fuse_result", "fuse_summary", "write_fuse_outputs"]


def fuse_summary(r: dict) -> str:
    """The human summary `fusedge fuse` prints: a verdict other than ok on the first line, and the
    alignment by its trust score over all range edges (never the ICP's trimmed-pair rms)."""
    e = r["edges"]
    q = r["quality"]
    lines = [f"{q['verdict'].upper()}: {q['reason']}"] if q["verdict"] != "ok" else []
    lines += [f"fusion path: {r['path']} ({q['range_reading']}; {r['regions']['range']} range / "
              f"{r['regions']['intensity']} intensity closed regions, {len(r['control_points'])} control points)",
              "affine range -> intensity (after ICP):"]
    lines += ["  " + "  ".join(f"{v:11.5f}" for v in row) for row in r["affine_range_to_intensity"]]
    lines.append(f"alignment ({q['verdict']}): {q['within_1px']:.1%} of all {q['n_range_edges']} range edges within "
                 f"1 px of an intensity edge of the same orientation, {q['within_3px']:.1%} within 3 px; "
                 f"residual over all range edges rms {q['residual_rms_px']:.2f} px (capped at 3 px)")
    nh, ru = q["null_hypothesis"], q["runner_up"]
    lines.append(f"null hypothesis ({nh['kind']} image): {nh['within_1px']:.1%} within 1 px (ratio {nh['ratio']:.1f}); "
                 + ("no distinct runner-up" if ru is None else
                    f"runner-up {ru['hypothesis']}: {ru['within_1px']:.1%} ({ru['max_distance_px']:.0f} px away)"))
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
