"""Benchmark of the per-feature uncertainty ``u_*_mm`` (measure/uncertainty.py) and of the decisions made with it.

1. Coverage: simulated plates over image sizes (320 x 240 .. 1600 x 1200), set-ups (table, void,
   back-lit), textures (plain, fibre, shiny) and side faces (visible, hidden). For every found feature
   (hole diameter, hole-to-boundary CD) the error against the truth and its ``u``: the share with
   ``|error| <= 2 u`` (target >= 95 %), by size, set-up, texture and kind; the same share for the fit's
   KCR sigma alone; the dominant terms.
2. Decisions: small parts (320 x 240, fibre, 0.02 mm/px, D 2.0 +- 0.02 mm, true diameters spread over
   and around the limits) judged by a recipe through ``evaluate_recipe``: wrong decisions (PASS with the
   true value outside the limits, FAIL with it inside; goal 0), indeterminate and doubtful counts, and
   the same parts under a plain comparison (no guard band) for reference.

    .venv/bin/python benchmarks/measure_uncertainty.py [--per-cell 3] [--parts 200] [--sizes 320x240,...]

Writes benchmarks/results/measure_uncertainty.md (machine and date first) and the raw features as
benchmarks/results/measure_uncertainty.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part
from fusedge.measure.recipe import evaluate_recipe, parse_recipe
from fusedge.sim.plate import simulate_plate

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from measure import hole_found  # benchmarks/measure.py: the same truth-to-found matching

TEXTURES = ("plain", "fibre", "shiny")
SETUPS = {"table": {"background": "table"}, "void": {"background": "void"}, "back-lit": {"backlight": True}}
SIZES = ((320, 240), (640, 480), (1024, 768), (1600, 1200))
NOMINAL_MM, TOL_MM = 2.0, 0.02


def scenes(sizes, per_cell: int):
    """(size, setup, k, seed, kwargs) for per_cell scenes per size x set-up; textures and faces in turn."""
    for si, size in enumerate(sizes):
        for gi, (setup, kw) in enumerate(SETUPS.items()):
            for k in range(per_cell):
                seed = 7000 + 1000 * si + 100 * gi + k
                j = k + gi  # textures and faces turn over set-ups too
                yield size, setup, seed, dict(kw, texture=TEXTURES[j % 3], side_face=("visible", "hidden")[(j // 3) % 2])


def features(scene, m) -> list[dict]:
    """Found features of one scene: kind, error, u, KCR sigma, verdict, dominant term."""
    tr = scene.truth
    out = []
    for i, th in enumerate(tr["holes"]):
        k = hole_found(th, m.holes)
        if k is None:
            continue
        h = m.holes[k]
        out.append({"kind": "diameter", "err_mm": h.diameter_mm - th["diameter_mm"], "u_mm": h.u_diameter_mm,
                    "sigma_mm": h.sigma_diameter_mm, "verdict": h.verdict,
                    "dominant": h.uncertainty["diameter"]["dominant"] if h.uncertainty else None,
                    "terms_mm": h.uncertainty["diameter"]["terms_mm"] if h.uncertainty else {},
                    "blur_px": h.uncertainty["blur_px"] if h.uncertainty else None,
                    "radius_px": h.diameter_mm / 2 / h.uncertainty["mm_per_px"] if h.uncertainty else None,
                    "blur_source": h.uncertainty["blur_source"] if h.uncertainty else None,
                    "fit_rms_px": h.quality.get("fit_rms_px"), "why": h.quality.get("doubtful_because"),
                    "true_blur_px": tr["params"]["image"].get("blur_sigma_px")})
        tcd = [x for x in tr["critical_dimensions"] if x["hole"] == i]
        for cd in m.critical_dimensions:
            if cd["hole"] != k or not tcd or cd.get("u_mm") is None:
                continue
            err = cd["distance_mm"] - tcd[0]["distance_mm"]
            if abs(err) > 0.5:  # another boundary than the truth's
                continue
            out.append({"kind": "cd", "err_mm": err, "u_mm": cd["u_mm"], "sigma_mm": cd["sigma_mm"],
                        "verdict": cd["verdict"], "dominant": cd["uncertainty"]["dominant"],
                        "why": m.lines[cd["line"]].quality.get("doubtful_because"),
                        "fit_rms_px": m.lines[cd["line"]].quality.get("fit_rms_px"),
                        "blur_source": m.lines[cd["line"]].uncertainty["blur_source"],
                        "terms_mm": cd["uncertainty"]["terms_mm"]})
    return out


def run_coverage(sizes, per_cell: int) -> list[dict]:
    rows = []
    for size, setup, seed, kw in scenes(sizes, per_cell):
        s = None
        for attempt in range(8):  # small images cannot hold every drawn layout: the next seed
            try:
                s = simulate_plate(seed + 37 * attempt, image_size=tuple(size), **kw)
                break
            except InputError:
                continue
        if s is None:
            continue
        t0 = time.perf_counter()
        m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
        fs = features(s, m)
        for f in fs:
            f.update(size=f"{size[0]}x{size[1]}", setup=setup, seed=seed, **kw)
        rows += fs
        print(f"{size} {setup} {seed} {kw['texture']} {kw['side_face']}: "
              + " ".join(f"{f['kind'][0]}{1e3 * f['err_mm']:+.2f}/{1e3 * f['u_mm']:.2f}" for f in fs)
              + f" ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return rows


def coverage(rows, key="u_mm", k=2.0) -> tuple[int, int]:
    ok = [abs(r["err_mm"]) <= k * r[key] for r in rows if r.get(key) is not None]
    return sum(ok), len(ok)


def recipe_text(nominal, tol) -> str:
    return f'[[holes]]\nid = "H1"\ndiameter_mm = {nominal}\ntolerance_mm = {tol}\n'


def run_decisions(n_parts: int) -> dict:
    """Parts 320 x 240, fibre, 0.02 mm/px, true D spread over nominal +- 1.6 T/2 (many near a limit)."""
    rec = parse_recipe(recipe_text(NOMINAL_MM, TOL_MM), "bench.toml")
    rng = np.random.default_rng(11)
    counts = {"pass": 0, "fail": 0, "indeterminate": 0, "doubtful": 0, "error": 0}
    wrong, wrong_plain, near, max_err, feats = [], [], 0, 0.0, []
    for k in range(n_parts):
        d_true = NOMINAL_MM + float(rng.uniform(-1.6, 1.6)) * TOL_MM
        s = simulate_plate(20000 + k, texture="fibre", image_size=(320, 240), mm_per_px=0.02, diameters_mm=[d_true])
        m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
        d_true = s.truth["holes"][0]["diameter_mm"]
        inside = abs(d_true - NOMINAL_MM) <= TOL_MM
        near += abs(abs(d_true - NOMINAL_MM) - TOL_MM) < 0.005
        row = evaluate_recipe(rec, m.to_dict())["holes"][0]
        if m.holes:
            h = m.holes[0]
            feats.append({"kind": "diameter", "err_mm": h.diameter_mm - d_true, "u_mm": h.u_diameter_mm,
                          "sigma_mm": h.sigma_diameter_mm, "verdict": h.verdict,
                          "terms_mm": h.uncertainty["diameter"]["terms_mm"], "fit_rms_px": h.quality["fit_rms_px"]})
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        if row["measured_mm"] is not None:
            max_err = max(max_err, abs(row["measured_mm"] - d_true))
            plain_inside = rec.holes[0].lsl_mm <= row["measured_mm"] <= rec.holes[0].usl_mm
            if plain_inside != inside:
                wrong_plain.append(k)
        if (row["status"] == "pass" and not inside) or (row["status"] == "fail" and inside):
            wrong.append({"part": k, "true_mm": d_true, "measured_mm": row["measured_mm"],
                          "u_mm": row["uncertainty_mm"], "status": row["status"]})
        print(f"part {k}: true {d_true:.4f} {'in' if inside else 'out'} -> {row['status']} "
              f"(m {row['measured_mm']}, u {row['uncertainty_mm']})", file=sys.stderr)
    return {"n": n_parts, "counts": counts, "wrong": wrong, "wrong_plain": len(wrong_plain), "near": near,
            "max_err_um": 1e3 * max_err, "features": feats}


def table(rows, group_key, lines):
    lines += [f"| {group_key} | ok features | ok: abs error <= 2 u | ok: with the KCR sigma alone | ok: median u um | "
              "ok: p95 abs error um | doubtful | all verdicts: abs error <= 2 u | silently wrong | most dominant term |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for g in sorted({str(r[group_key]) for r in rows}, key=lambda v: (len(v), v)):
        ra = [r for r in rows if str(r[group_key]) == g]
        rr = [r for r in ra if r["verdict"] == "ok"]
        c, n = coverage(rr)
        cs, ns = coverage(rr, "sigma_mm")
        ca, na = coverage(ra)
        doms = [r["dominant"] for r in rr if r["dominant"]]
        dom = max(sorted(set(doms)), key=doms.count) if doms else "-"  # (ties: the first by name, every run)
        med = f"{1e3 * np.median([r['u_mm'] for r in rr]):.2f}" if rr else "-"
        p95 = f"{1e3 * np.percentile(np.abs([r['err_mm'] for r in rr]), 95):.2f}" if rr else "-"
        lines.append(f"| {g} | {n} | {c}/{n} ({100 * c / max(n, 1):.1f} %) | {100 * cs / max(ns, 1):.1f} % | {med} | "
                     f"{p95} | {na - n} | {ca}/{na} ({100 * ca / max(na, 1):.1f} %) | {silently_wrong(ra)} | {dom} |")
    lines.append("")


def silently_wrong(rows) -> int:
    """Features with verdict ok and |error| > 10 um (the measure benchmark's definition)."""
    return sum(r["verdict"] == "ok" and abs(r["err_mm"]) > 0.010 for r in rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-cell", type=int, default=3, help="scenes per image size x set-up")
    ap.add_argument("--parts", type=int, default=200, help="parts of the decision check (0: skip)")
    ap.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES))
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "measure_uncertainty.md"))
    ap.add_argument("--tables-only", action="store_true",
                    help="rewrite the tables from the raw features of the last run (the .json beside --out)")
    a = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    raw = out.with_suffix(".json")
    if a.tables_only:
        d = json.loads(raw.read_text())
        head, rows, dec, run_s = d["machine"], d["features"], d["decisions"], d.get("run_s")
        a.per_cell = d.get("per_cell", a.per_cell)
    else:
        head = machine_line()
        t0 = time.perf_counter()
        rows = run_coverage(sizes, a.per_cell)
        raw.write_text(json.dumps({"machine": head, "features": rows, "decisions": None}, indent=1, default=float))
        dec = run_decisions(a.parts) if a.parts else None
        run_s = time.perf_counter() - t0
    lines = ["# Uncertainty of measured features: coverage and decisions", "", head, "",
             f"Run time {run_s:.0f} s." if run_s else "", "",
             "## Coverage: |error| <= 2 u (target >= 95 % of the features)", "",
             f"{a.per_cell} scenes per image size x set-up (table, void, back-lit), textures plain / fibre / shiny and "
             "side faces visible / hidden in turn; every found hole diameter and hole-to-boundary CD. The target "
             "concerns the features the tool vouches for (verdict ok); a doubtful feature states that its value is "
             "not trustworthy, and its coverage is shown for reference. 'KCR sigma alone': the same check with the "
             "fit's statistical sigma (the `sigma_*` keys). Silently wrong: verdict ok, |error| > 10 um.", ""]
    ok = [r for r in rows if r["verdict"] == "ok"]
    c, n = coverage(ok)
    cs, _ = coverage(ok, "sigma_mm")
    ca, na = coverage(rows)
    ratio = np.abs([r["err_mm"] / r["u_mm"] for r in ok]) if ok else np.zeros(1)
    lines += [f"Verdict ok: {c}/{n} features ({100 * c / max(n, 1):.1f} %) within 2 u (with the KCR sigma alone "
              f"{100 * cs / max(n, 1):.1f} %); |error| / u median {np.median(ratio):.2f}, p95 "
              f"{np.percentile(ratio, 95):.2f}, max {ratio.max():.2f}. All verdicts: {ca}/{na} "
              f"({100 * ca / max(na, 1):.1f} %); {na - n} doubtful. Silently wrong: {silently_wrong(rows)}.", ""]
    for key in ("size", "setup", "texture", "kind", "side_face"):
        table(rows, key, lines)
    if dec:
        cnt = dec["counts"]
        lines += ["## Decisions with the uncertainty (ISO 14253-1 guard band, k = 2)", "",
                  f"{dec['n']} parts 320 x 240 px, fibre, 0.02 mm/px, recipe D {NOMINAL_MM} +- {TOL_MM} mm, true "
                  f"diameters uniform over nominal +- {1.6 * TOL_MM:.3f} mm ({dec['near']} within 5 um of a limit); "
                  "API loop (`measure_part` -> `evaluate_recipe`). Wrong: PASS with the true value outside the "
                  "limits, or FAIL with it inside.", "",
                  "| pass | fail | indeterminate | doubtful | error | wrong decisions | wrong with a plain comparison "
                  "(no guard band) | max abs dD um |", "|---|---|---|---|---|---|---|---|",
                  f"| {cnt.get('pass', 0)} | {cnt.get('fail', 0)} | {cnt.get('indeterminate', 0)} | "
                  f"{cnt.get('doubtful', 0)} | {cnt.get('error', 0)} | {len(dec['wrong'])} | {dec['wrong_plain']} | "
                  f"{dec['max_err_um']:.2f} |", ""]
        cd_, nd_ = coverage(dec["features"])
        lines += [f"Diameters of these parts within 2 u: {cd_}/{nd_} ({100 * cd_ / max(nd_, 1):.1f} %); with the KCR sigma "
                  f"alone {100 * coverage(dec['features'], 'sigma_mm')[0] / max(nd_, 1):.1f} %.", ""]
        for w in dec["wrong"]:
            lines.append(f"- wrong: part {w['part']} true {w['true_mm']:.4f} measured {w['measured_mm']:.4f} "
                         f"u {1e3 * w['u_mm']:.2f} um -> {w['status']}")
    text = "\n".join(lines) + "\n"
    print(text)
    out.write_text(text)
    raw.write_text(json.dumps({"machine": head, "features": rows, "decisions": dec, "run_s": run_s,
                               "per_cell": a.per_cell}, indent=1,
                                                   default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
