"""File-level measurement job shared by `fusedge measure`, `fusedge repeat` and `fusedge demo`.

Loads and validates the three inputs, measures, evaluates a recipe, and writes ``result.json`` and
``overlay.png`` atomically (nothing is written when the inputs are bad or nothing is found).
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2

from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.io import atomic_path, read_cloud, read_image, write_json_atomic
from fusedge.io.calibration import check_cloud_projects, check_image_fits, read_calibration
from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part
from fusedge.measure.recipe import evaluate_recipe, read_recipe


def load_inputs(image_path, cloud_path, calib_path):
    """Read and cross-check image, cloud and calibration; returns (image, points_mm, camera, load_ms)."""
    tic = time.perf_counter()
    image = read_image(image_path)
    cloud = read_cloud(cloud_path)
    camera = read_calibration(calib_path)
    check_image_fits(camera, image.shape, calib_path)
    check_cloud_projects(camera, cloud.points_mm, calib_path)
    return image, cloud.points_mm, camera, 1e3 * (time.perf_counter() - tic)


def run_measure(image_path, cloud_path, calib_path, out_dir=None, *, config: MeasureConfig | None = None,
                recipe_path=None, write_overlay: bool = True) -> dict:
    """Measure one capture; returns the result dict (as written to ``result.json``).

    Raises InputError (bad inputs) or NothingFoundError (no hole found).
    """
    recipe = read_recipe(recipe_path) if recipe_path else None
    cfg = config or MeasureConfig()
    if recipe and recipe.settings:
        cfg = cfg.with_updates(**recipe.settings)
    image, points, camera, load_ms = load_inputs(image_path, cloud_path, calib_path)
    try:
        m = measure_part(image, points, camera, config=cfg, timing_ms={"load": load_ms})
    except InputError as e:
        raise InputError(str(e), cloud_path) from None
    except EstimationError as e:  # e.g. no plane in the cloud
        raise NothingFoundError(f"{cloud_path}: {e}") from None
    if not m.holes:
        why = "; ".join(m.notes) if m.notes else f"{m.cloud['coarse_holes']} hole candidates in the 3-D edges"
        raise NothingFoundError(f"{image_path}: no hole found ({m.mode} mode; {why})")
    result = m.to_dict()
    result["inputs"] = {"image": str(image_path), "cloud": str(cloud_path), "calib": str(calib_path)}
    if recipe is not None:
        result["recipe"] = {"path": recipe.path, **_doubtful_fails(evaluate_recipe(recipe, result), result)}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if write_overlay:
            from fusedge.report.overlay import draw_overlay

            tic = time.perf_counter()
            ov = draw_overlay(image, m, camera, m.plane["normal"], m.plane["d_mm"])
            with atomic_path(out / "overlay.png") as tmp:
                if not cv2.imwrite(str(tmp), ov):
                    raise InputError("could not write overlay", out / "overlay.png")
            result["timing_ms"]["overlay"] = 1e3 * (time.perf_counter() - tic)
        write_json_atomic(out / "result.json", result)
    return result


def _doubtful_fails(rec: dict, result: dict) -> dict:
    """Under a recipe a doubtful feature counts as a failure (its value is not trusted)."""
    for h in rec["holes"]:
        k = h.get("measured_hole")
        if k is not None and result["holes"][k].get("verdict") == "doubtful":
            h["pass"], h["reason"] = False, "doubtful: " + "; ".join(result["holes"][k]["quality"]["doubtful_because"])
    for c in rec["critical_dimensions"]:
        match = [cd for cd in result["critical_dimensions"] if c.get("distance_mm_measured") == cd["distance_mm"]]
        if match and match[0].get("verdict") == "doubtful":
            c["pass"], c["reason"] = False, "doubtful: " + "; ".join(match[0]["doubtful_because"])
    rec["pass"] = all(x["pass"] for x in rec["holes"]) and all(x["pass"] for x in rec["critical_dimensions"])
    return rec


def _flag(feature: dict) -> str:
    if feature.get("verdict") != "doubtful":
        return ""
    why = feature.get("quality", {}).get("doubtful_because") or feature.get("doubtful_because") or []
    return "  DOUBTFUL: " + "; ".join(why)


def summary_text(result: dict, out_dir=None) -> str:
    t = result["timing_ms"]
    lines = [f"fusedge measure: {len(result['holes'])} hole(s), {len(result['lines'])} boundary line(s) "
             f"({result['mode']} mode, {t['total']:.0f} ms)"]
    for i, h in enumerate(result["holes"]):
        c = h["center_mm"]
        lines.append(f"  H{i}  D = {h['diameter_mm']:.4f} mm (+-{1e3 * h['sigma_diameter_mm']:.2f} um)  centre "
                     f"({c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}) mm  rms {1e3 * h['fit_rms_mm']:.2f} um  "
                     f"n = {h['n_edge_points']}{_flag(h)}")
    for j, ln in enumerate(result["lines"]):
        lines.append(f"  L{j}  boundary, rms {1e3 * ln['fit_rms_mm']:.2f} um, n = {ln['n_edge_points']}, "
                     f"length {ln['length_mm']:.1f} mm{_flag(ln)}")
    for k, cd in enumerate(result["critical_dimensions"]):
        lines.append(f"  CD{k} H{cd['hole']} -> L{cd['line']} = {cd['distance_mm']:.4f} mm "
                     f"(+-{1e3 * cd['sigma_mm']:.2f} um){_flag(cd)}")
    n_doubt = sum(f.get("verdict") == "doubtful" for f in result["holes"] + result["lines"])
    if n_doubt:
        lines.append(f"  {n_doubt} feature(s) DOUBTFUL: their values are not trustworthy (see quality in result.json)")
    if "recipe" in result:
        r = result["recipe"]
        for h in r["holes"]:
            m = "not found" if h["diameter_mm_measured"] is None else f"{h['diameter_mm_measured']:.4f} mm"
            lines.append(f"  recipe {h['name']}: D {h['diameter_mm']} +- {h['tolerance_mm']} mm -> {m} "
                         f"{'PASS' if h['pass'] else 'FAIL'}{' (doubtful)' if str(h.get('reason', '')).startswith('doubtful') else ''}")
        for c in r["critical_dimensions"]:
            m = "not found" if c["distance_mm_measured"] is None else f"{c['distance_mm_measured']:.4f} mm"
            lines.append(f"  recipe {c['name']}: {c['distance_mm']} +- {c['tolerance_mm']} mm -> {m} "
                         f"{'PASS' if c['pass'] else 'FAIL'}{' (doubtful)' if str(c.get('reason', '')).startswith('doubtful') else ''}")
        lines.append(f"  recipe: {'PASS' if r['pass'] else 'FAIL'}")
    if out_dir is not None:
        lines.append(f"wrote {Path(out_dir) / 'result.json'} and {Path(out_dir) / 'overlay.png'}")
    return "\n".join(lines)
