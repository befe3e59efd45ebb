"""Template context of the measure and repeat reports (renders what result.json / repeat.json hold)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusedge.report.exports import characteristics
from fusedge.report.html._assets import (COLOURS, crop, figure, file_sha256, png_data_uri, read_display_image,
                                         shrink, status_key, svg_of)

_ORDER = {"above": 0, "below": 0, "indeterminate": 1, "doubtful": 1, "error": 2, "pass": 3, "measured": 3}


def _quality_items(q) -> list[str]:
    """``key value`` texts of a feature's quality block (nested blocks and lists left out)."""
    if not isinstance(q, dict):
        return []
    return [f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in q.items()
            if not isinstance(v, (dict, list))]


def _inputs(result: dict) -> list[dict]:
    out = []
    for role, path in (result.get("inputs") or {}).items():
        out.append({"role": role, "path": str(path), "sha256": file_sha256(path)})
    return out


def _verdict(rows: list[dict], has_recipe: bool) -> dict:
    keys = [status_key(r) for r in rows]
    n_out = sum(k in ("above", "below") for k in keys)
    n_doubt, n_err, n_ind = keys.count("doubtful"), keys.count("error"), keys.count("indeterminate")
    parts = []
    if n_out:
        parts.append(f"{n_out} of {len(rows)} out of tolerance ({keys.count('above')} above, "
                     f"{keys.count('below')} below)")
    if n_ind:
        parts.append(f"{n_ind} indeterminate (within the expanded uncertainty of a limit: not passed)")
    if n_doubt:
        parts.append(f"{n_doubt} doubtful")
    if n_err:
        parts.append(f"{n_err} not measured")
    if not has_recipe:
        word, key = ("DOUBTFUL", "doubtful") if n_doubt else ("MEASURED", "measured")
        parts.insert(0, "no recipe: no tolerances to judge against")
    elif n_out:
        word, key = "FAIL", "above"
    elif n_doubt or n_err:
        word, key = "NOT TRUSTED", "doubtful"
    elif n_ind:
        word, key = "INDETERMINATE", "indeterminate"
    else:
        word, key = "PASS", "pass"
        parts.append(f"all {len(rows)} characteristics in tolerance")
    fg, bg = COLOURS[key]
    return {"word": word, "detail": "; ".join(parts), "fg": fg, "bg": bg, "n_out": n_out}


def _foot_px(result, cd_row, camera):
    """Pixel position of the foot of a hole-to-line distance on the line (None without a calibration)."""
    if camera is None:
        return None
    try:
        h = result["holes"][cd_row["measured_hole_of_cd"]]
        ln = result["lines"][cd_row["line"]]
    except (KeyError, IndexError, TypeError):
        return None
    c, p, d = (np.asarray(x, float) for x in (h["center_mm"], ln["point_mm"], ln["direction"]))
    foot = p + ((c - p) @ d) * d
    uv = camera.project(foot[None])[0]
    return uv if np.all(np.isfinite(uv)) else None


def _camera(result):
    calib = (result.get("inputs") or {}).get("calib")
    if not calib or not Path(calib).is_file():
        return None
    try:
        from fusedge.io.calibration import read_calibration

        return read_calibration(calib)
    except Exception:  # noqa: BLE001 - without a readable calibration the callouts sit beside the hole
        return None


def measure_context(result: dict, out_dir: Path) -> dict:
    rows = [dict(r) for r in characteristics(result)]
    has_recipe = "recipe" in result
    holes = result.get("holes", [])
    mm_per_px = float((result.get("cloud") or {}).get("mm_per_px_center") or 0) or None
    overlay = read_display_image(out_dir / "overlay.png")
    if overlay is None and result.get("inputs", {}).get("image"):
        overlay = read_display_image(result["inputs"]["image"])
    camera = _camera(result)
    # measured hole of each distance row (recipe rows name the recipe hole id; map to the measured index)
    hole_of_id = {r["id"]: r.get("measured_hole") for r in rows if r["char_type"] == "diameter"}
    for n, r in enumerate(rows, start=1):
        r["callout"] = n
        r["key"] = status_key(r)
        r["fg"], r["bg"] = COLOURS[r["key"]]
        if r["char_type"] == "distance":
            hi = r.get("hole")
            r["measured_hole_of_cd"] = hole_of_id.get(hi) if isinstance(hi, str) else hi
        else:
            r["measured_hole_of_cd"] = None
    H = W = 0
    callouts, crops = [], []
    if overlay is not None:
        H, W = overlay.shape[:2]
        rad = max(9.0, W / 70)
        for r in rows:
            hi = r.get("measured_hole") if r["char_type"] == "diameter" else r["measured_hole_of_cd"]
            if hi is None or hi >= len(holes):
                continue
            cx, cy = (float(v) for v in holes[hi]["center_px"])
            r_px = holes[hi]["diameter_mm"] / 2 / mm_per_px if mm_per_px else 40.0
            if r["char_type"] == "diameter":
                ax, ay, half = cx, cy, 1.35 * r_px + 12
                ang = -np.pi / 4
            else:
                foot = _foot_px(result, r, camera)
                ax, ay = ((cx + foot[0]) / 2, (cy + foot[1]) / 2) if foot is not None else (cx, cy + r_px)
                half = max(abs(ax - cx), abs(ay - cy)) + r_px * 0.6 + 12
                ang = np.pi / 4
            dist = (r_px if r["char_type"] == "diameter" else 0) + 3 * rad
            lx = float(np.clip(ax + dist * np.cos(ang), rad, W - rad))
            ly = float(np.clip(ay + dist * np.sin(ang), rad, H - rad))
            callouts.append({"n": r["callout"], "id": r["id"], "x": lx, "y": ly, "ax": ax, "ay": ay, "r": rad,
                             "fg": r["fg"], "bg": r["bg"], "font": rad * 1.25})
            img, _ = crop(overlay, ax, ay, half)
            crops.append({"n": r["callout"], "id": r["id"], "name": r["name"], "src": png_data_uri(img),
                          "measured": r["measured_mm"], "status": r["status"], "fg": r["fg"], "bg": r["bg"],
                          "n_points": holes[hi].get("n_edge_points"), "rms_um": 1e3 * holes[hi]["fit_rms_mm"],
                          "quality": _quality_items(holes[hi].get("quality"))})
    table = sorted(rows, key=lambda r: (_ORDER[r["key"]], r["callout"]))
    rec = result.get("recipe") or {}
    return {"kind": "measure", "title": "Inspection report", "rows": table, "verdict": _verdict(rows, has_recipe),
            "has_recipe": has_recipe, "part_number": rec.get("part_number", ""), "part_name": rec.get("part_name", ""),
            "recipe_path": rec.get("path", ""), "recipe_sha256": rec.get("sha256", ""), "inputs": _inputs(result),
            "overview": None if overlay is None else {"src": png_data_uri(shrink(overlay)), "w": W, "h": H},
            "callouts": callouts, "crops": crops, "mode": result.get("mode", ""),
            "notes": result.get("notes", []), "timing_ms": result.get("timing_ms", {}).get("total")}


def _run_chart(values, *, mean, reference=None, band=None, truth=None, std=None, title=""):
    fig, (ax,) = figure(7.2, 2.5)
    v = np.asarray(values, float)
    ax.plot(np.arange(1, len(v) + 1), v, "o-", ms=3, lw=0.8, color="#0969da", label="measured")
    ax.axhline(mean, color="k", lw=0.9, label=f"mean {mean:.5f}")
    if std is not None and band is None:
        ax.axhspan(mean - std, mean + std, color="0.88", label=f"±1 s ({1e3 * std:.2f} µm)")
    if reference is not None:
        ax.axhline(reference, color="#1a7f37", lw=1.0, ls="--", label=f"reference {reference:.5f}")
    if band is not None:
        for y in band:
            ax.axhline(y, color="#cf222e", lw=0.9)
        ax.plot([], [], color="#cf222e", lw=0.9, label="reference ± 0.1 T")
    if truth is not None and reference is None:
        ax.axhline(truth, color="#cf222e", ls="--", lw=0.8, label=f"truth {truth:.5f}")
    ax.set_xlabel("run", fontsize=8)
    ax.set_ylabel("mm", fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)
    ax.ticklabel_format(useOffset=False, axis="y")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return svg_of(fig)


def _histogram(values, *, reference=None, band=None):
    fig, (ax,) = figure(3.2, 2.5)
    v = np.asarray(values, float)
    ax.hist(v, bins=min(15, max(5, len(v) // 3)), color="#54aeff", edgecolor="#0969da")
    if reference is not None:
        ax.axvline(reference, color="#1a7f37", ls="--", lw=1.0)
    for x in band or ():
        ax.axvline(x, color="#cf222e", lw=0.9)
    ax.set_xlabel("mm", fontsize=8)
    ax.set_ylabel("count", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.ticklabel_format(useOffset=False, axis="x")
    for lab in ax.get_xticklabels():
        lab.set_rotation(30)
    return svg_of(fig)


def repeat_context(stats: dict, out_dir: Path) -> dict:
    gauge = stats.get("gauge_study") or {}
    studies = []
    for g in gauge.get("characteristics", []):
        T = g["tolerance_mm"]
        ref = g["reference_mm"]
        band = None if ref is None else (ref - g["k_pct"] / 200 * T, ref + g["k_pct"] / 200 * T)
        ok = g["capable"]
        key = "measured" if ok is None else ("pass" if ok else "above")
        fg, bg = COLOURS[key]
        vals = g["values_mm"]
        studies.append({**g, "fg": fg, "bg": bg,
                        "chart": _run_chart(vals, mean=g["mean_mm"], reference=ref, band=band,
                                            title=f"{g['id']} {g['name']}") if len(vals) > 1 else None,
                        "hist": _histogram(vals, reference=ref, band=band) if len(vals) > 1 else None})
    feats = []
    for f in stats.get("features", []):
        feats.append({**f, "chart": _run_chart(f["values_mm"], mean=f["mean_mm"], std=f["std_mm"],
                                               truth=f.get("truth_mm"), title=f["name"]),
                      "hist": _histogram(f["values_mm"], reference=f.get("truth_mm"))})
    if studies:
        done = [s for s in studies if s["capable"] is not None]
        if not done:
            word, key, detail = "NO GAUGE VERDICT", "doubtful", "; ".join(f"{s['id']}: {s['refused']}" for s in studies)
        elif all(s["capable"] for s in done) and len(done) == len(studies):
            word, key, detail = "GAUGE CAPABLE", "pass", f"Cg and Cgk >= 1.33 for all {len(done)} characteristics"
        else:
            bad = [s["id"] for s in studies if not s["capable"]]
            word, key, detail = "GAUGE NOT CAPABLE", "above", f"Cg or Cgk < 1.33 (or refused): {', '.join(bad)}"
    else:
        word, key = "REPEATABILITY", "measured"
        detail = gauge.get("refused") or ("no gauge study: it needs a tolerance (--recipe) and a reference "
                                          "value (--sim truth or reference_mm in the recipe)")
    fg, bg = COLOURS[key]
    src = stats.get("source", {})
    rec = stats.get("recipe") or {}
    return {"kind": "repeat", "title": "Repeatability and gauge study", "features": feats, "studies": studies,
            "gauge": gauge, "verdict": {"word": word, "detail": detail, "fg": fg, "bg": bg},
            "part_number": rec.get("part_number", ""), "part_name": rec.get("part_name", ""),
            "recipe_path": rec.get("path", ""), "recipe_sha256": rec.get("sha256", ""),
            "inputs": [{"role": k, "path": str(v), "sha256": None} for k, v in src.items() if v is not None and k != "mode"],
            "n_runs": stats.get("n_runs"), "missed": stats.get("missed_detections"), "mode": src.get("mode", "")}
