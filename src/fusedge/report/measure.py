"""Measure's report: the result dict, the summary text, and the files (``result.json``, ``overlay.png``)."""

from __future__ import annotations

import os
import time
from pathlib import Path

__all__ = ["measure_result", "summary_text", "write_measure_outputs"]


def measure_result(m, inputs: dict, recipe_eval: dict | None = None, *, recipe_path=None) -> dict:
    """The ``result.json`` content of a :class:`~fusedge.measure.pipeline.Measurement`.

    ``inputs`` names the files (``{"image", "cloud", "calib"}``); ``recipe_eval`` is
    :func:`fusedge.measure.recipe.evaluate_recipe`'s answer (added as ``recipe`` with its path).
    """
    result = m.to_dict()
    result["inputs"] = {k: str(inputs[k]) for k in ("image", "cloud", "calib")}
    if recipe_eval is not None:
        result["recipe"] = {"path": recipe_path, **recipe_eval}
    return result


def write_measure_outputs(out_dir: str | os.PathLike, result: dict, m, image, camera, *, overlay: bool = True) -> dict:
    """Write ``overlay.png`` (timed as ``timing_ms["overlay"]``), ``results.csv``, ``results.dfq`` and
    ``result.json`` atomically."""
    from fusedge.io import write_json_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    if overlay:
        from fusedge.io import write_image
        from fusedge.report.overlay import draw_overlay

        tic = time.perf_counter()
        ov = draw_overlay(image, m, camera, m.plane["normal"], m.plane["d_mm"])
        files["overlay"] = write_image(out / "overlay.png", ov[:, :, ::-1], compression="fast")  # BGR -> RGB
        result["timing_ms"]["overlay"] = 1e3 * (time.perf_counter() - tic)
    from fusedge.report.exports import write_measure_exports

    files["csv"], files["dfq"] = write_measure_exports(out, result, part_id=Path(result["inputs"]["image"]).parent.name)
    files["result"] = write_json_atomic(out / "result.json", result)
    return files


def _flag(feature: dict) -> str:
    """`  DOUBTFUL: reasons` for a feature whose verdict is doubtful, else nothing."""
    if feature.get("verdict") != "doubtful":
        return ""
    why = feature.get("quality", {}).get("doubtful_because") or feature.get("doubtful_because") or []
    return "  DOUBTFUL: " + "; ".join(why)


def _u_text(u, sigma) -> str:
    """`+-1.20 um`: the combined standard uncertainty u (the fit's sigma where a result has no u)."""
    return f"+-{1e3 * (sigma if u is None else u):.2f} um"


def summary_text(result: dict, out_dir=None, files=None) -> str:
    """The human summary `fusedge measure` prints; ``files``: every file the run wrote (the last line
    lists them; without it, result.json and overlay.png in ``out_dir``)."""
    t = result["timing_ms"]
    lines = [f"fusedge measure: {len(result['holes'])} hole(s), {len(result['lines'])} boundary line(s) "
             f"({result['mode']} mode, {t['total']:.0f} ms)"]
    for i, h in enumerate(result["holes"]):
        c = h["center_mm"]
        lines.append(f"  H{i}  D = {h['diameter_mm']:.4f} mm ({_u_text(h.get('u_diameter_mm'), h['sigma_diameter_mm'])})  centre "
                     f"({c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}) mm  rms {1e3 * h['fit_rms_mm']:.2f} um  "
                     f"n = {h['n_edge_points']}{_flag(h)}")
    for j, ln in enumerate(result["lines"]):
        lines.append(f"  L{j}  boundary, rms {1e3 * ln['fit_rms_mm']:.2f} um, n = {ln['n_edge_points']}, "
                     f"length {ln['length_mm']:.1f} mm{_flag(ln)}")
    for k, cd in enumerate(result["critical_dimensions"]):
        lines.append(f"  CD{k} H{cd['hole']} -> L{cd['line']} = {cd['distance_mm']:.4f} mm "
                     f"({_u_text(cd.get('u_mm'), cd['sigma_mm'])}){_flag(cd)}")
    n_doubt = sum(f.get("verdict") == "doubtful" for f in result["holes"] + result["lines"])
    if n_doubt:
        lines.append(f"  {n_doubt} feature(s) DOUBTFUL: their values are not trustworthy (quality in result.json)")
    if "recipe" in result:
        from fusedge.report.exports import recipe_lines

        lines += recipe_lines(result["recipe"])
    if files:
        lines.append("wrote " + ", ".join(str(f) for f in files))
    elif out_dir is not None:
        drawn = "overlay" in result.get("timing_ms", {})  # (not drawn with --no-overlay)
        lines.append(f"wrote {Path(out_dir) / 'result.json'}" + (f" and {Path(out_dir) / 'overlay.png'}" if drawn else ""))
    return "\n".join(lines)


def truth_comparison_text(rows: list[dict]) -> str:
    """The demo's lines "against the simulator's truth" (rows of :func:`fusedge.jobs.demo.truth_comparison`)."""
    lines = ["against the simulator's truth:"]
    for r in rows:
        if r["hole"] is None:
            lines.append(f"  truth hole {r['truth_hole']}: not found")
            continue
        k = r["hole"]
        lines.append(f"  H{k}: diameter error {1e3 * r['diameter_error_mm']:+.2f} um, centre error "
                     f"{1e3 * r['center_error_mm']:.2f} um")
        if r["cd_error_mm"] is not None:
            lines.append(f"  CD H{k}-L0: error {1e3 * r['cd_error_mm']:+.2f} um")
    return "\n".join(lines)
