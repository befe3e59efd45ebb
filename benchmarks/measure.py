"""Benchmark of `fusedge measure` against the plate simulator's truth (issue: CD measurement).

Accuracy over N scenes per texture in fused / 2d / 3d mode, a 30-run repeatability study of one
geometry, and speed per stage (fused vs 2d on the same scenes, in the same process).

    .venv/bin/python benchmarks/measure.py [--per-texture 10] [--repeat-runs 30] [--size 1600 1200]

Prints markdown tables (machine and date first) and writes them to benchmarks/results/measure.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from pathlib import Path

import numpy as np

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part
from fusedge.measure.repeat import repeat_stats, sim_crb, simulated_runs
from fusedge.sim.plate import simulate_plate

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)


machine = machine_line


def errors(scene, m):
    tr = scene.truth
    out = {"found": 0, "n": len(tr["holes"]), "dD": [], "dCD": []}
    for i, h in enumerate(tr["holes"]):
        c = np.asarray(h["center_mm"], float)
        dist = [np.linalg.norm(np.asarray(x.center_mm) - c) for x in m.holes]
        # Found: a measured hole centred within 0.3 mm (or a quarter radius) of the true centre.
        if not dist or min(dist) > max(0.3, 0.25 * h["diameter_mm"] / 2):
            continue
        k = int(np.argmin(dist))
        out["found"] += 1
        out["dD"].append(m.holes[k].diameter_mm - h["diameter_mm"])
        for cd in tr["critical_dimensions"]:
            if cd["hole"] == i:
                mc = [x for x in m.critical_dimensions if x["hole"] == k]
                if mc:
                    out["dCD"].append(min(abs(x["distance_mm"] - cd["distance_mm"]) for x in mc))
    return out


def pct(a, q):
    return float(np.percentile(np.abs(a), q)) if len(a) else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-texture", type=int, default=10)
    ap.add_argument("--repeat-runs", type=int, default=30)
    ap.add_argument("--size", type=int, nargs=2, default=(1600, 1200))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "measure.md"))
    ap.add_argument("--speed-only", action="store_true", help="only the speed table (fused vs 2d), wall and CPU time")
    a = ap.parse_args(argv)
    lines = [f"# fusedge measure benchmark", "", f"machine: {machine()}", "",
             f"{a.per_texture} scenes per texture, {a.size[0]} x {a.size[1]} px, seeds 100.., truth from `fusedge sim plate`.", ""]
    modes = ("fused", "2d", "3d")
    acc = {m: {"found": 0, "n": 0, "dD": [], "dCD": []} for m in modes}
    per_tex = {}
    times = {m: [] for m in modes}
    cpu = {m: [] for m in modes}
    if a.speed_only:
        modes = ("fused", "2d")
    stages = []
    npts = []
    for tex in ("plain", "fibre", "shiny"):
        per_tex[tex] = {"found": 0, "n": 0, "dD": [], "dCD": []}
        for k in range(a.per_texture):
            seed = 100 + k + {"plain": 0, "fibre": 1000, "shiny": 2000}[tex]
            s = simulate_plate(seed, texture=tex, image_size=tuple(a.size))
            cam = camera_from_dict(s.calib)
            npts.append(len(s.cloud_mm))
            for mode in modes:
                t0, c0 = time.perf_counter(), time.process_time()
                m = measure_part(s.image, s.cloud_mm, cam, config=MeasureConfig(mode=mode))
                times[mode].append(time.perf_counter() - t0)
                cpu[mode].append(time.process_time() - c0)
                if mode == "fused":
                    stages.append(m.timing_ms)
                e = errors(s, m)
                for key in ("found", "n"):
                    acc[mode][key] += e[key]
                acc[mode]["dD"] += e["dD"]
                acc[mode]["dCD"] += e["dCD"]
                if mode == "fused":
                    for key in ("found", "n"):
                        per_tex[tex][key] += e[key]
                    per_tex[tex]["dD"] += e["dD"]
                    per_tex[tex]["dCD"] += e["dCD"]
            print(f"{tex} seed {seed} done", file=sys.stderr)
    if a.speed_only:
        lines += ["| mode | median wall ms | median CPU ms | wall ratio to 2d |", "|---|---|---|---|"]
        for mode in modes:
            lines.append(f"| {mode} | {1e3 * np.median(times[mode]):.0f} | {1e3 * np.median(cpu[mode]):.0f} | "
                         f"{np.median(times[mode]) / np.median(times['2d']):.2f} |")
        st = {k: np.median([t[k] for t in stages if k in t]) for k in stages[0]}
        lines += ["", f"fused stages (median ms, {len(stages)} scenes, cloud median {int(np.median(npts))} points, "
                  f"max {max(npts)}): " + ", ".join(f"{k} {v:.0f}" for k, v in st.items())]
        text = "\n".join(lines) + "\n"
        print(text)
        return 0
    lines += ["## Accuracy against truth (um)", "",
              "| mode | holes found | median abs dD | 90th pct abs dD | max abs dD | median abs dCD | 90th pct abs dCD |",
              "|---|---|---|---|---|---|---|"]
    for mode in modes:
        r = acc[mode]
        lines.append(f"| {mode} | {r['found']}/{r['n']} ({100 * r['found'] / max(r['n'], 1):.0f} %) | "
                     f"{1e3 * pct(r['dD'], 50):.2f} | {1e3 * pct(r['dD'], 90):.2f} | {1e3 * pct(r['dD'], 100):.2f} | "
                     f"{1e3 * pct(r['dCD'], 50):.2f} | {1e3 * pct(r['dCD'], 90):.2f} |")
    lines += ["", "fused mode by texture:", "", "| texture | holes found | median abs dD | 90th pct abs dD | median abs dCD |",
              "|---|---|---|---|---|"]
    for tex, r in per_tex.items():
        lines.append(f"| {tex} | {r['found']}/{r['n']} | {1e3 * pct(r['dD'], 50):.2f} | {1e3 * pct(r['dD'], 90):.2f} | "
                     f"{1e3 * pct(r['dCD'], 50):.2f} |")
    st = {k: np.median([t[k] for t in stages if k in t]) for k in stages[0]}
    lines += ["", f"## Speed (median over {len(stages)} scenes, cloud {int(np.median(npts))} points median, "
              f"max {max(npts)})", "",
              "| fused stage | ms |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in st.items()]
    tf, t2, t3 = (np.median(times[m]) * 1e3 for m in modes)
    cf, c2, c3 = (np.median(cpu[m]) * 1e3 for m in modes)
    lines += ["", "| mode | median wall ms per scene | median CPU ms | wall ratio to 2d |", "|---|---|---|---|",
              f"| fused | {tf:.0f} | {cf:.0f} | {tf / t2:.2f} |", f"| 2d | {t2:.0f} | {c2:.0f} | 1.00 |",
              f"| 3d | {t3:.0f} | {c3:.0f} | {t3 / t2:.2f} |"]
    if a.repeat_runs >= 2:
        seed, tex = 2, "fibre"
        results, truth = simulated_runs(seed, a.repeat_runs, texture=tex, image_size=a.size, config=MeasureConfig())
        stats = repeat_stats([r for r in results if r["holes"]], truth=truth, crb=sim_crb(truth, results[0]))
        lines += ["", f"## Repeatability: {a.repeat_runs} captures of one {tex} plate (seed {seed}), fresh noise", "",
                  "| feature | mean mm | std um | repeatability % | bias um | CRB um | std / CRB |", "|---|---|---|---|---|---|---|"]
        for f in stats["features"]:
            lines.append(f"| {f['name']} | {f['mean_mm']:.5f} | {1e3 * f['std_mm']:.3f} | {f['repeatability_pct']:.4f} | "
                         f"{1e3 * f.get('bias_mm', float('nan')):+.2f} | {1e3 * f.get('crb_mm', float('nan')):.3f} | "
                         f"{f.get('std_over_crb', float('nan')):.2f} |")
        lines.append(f"\nmissed detections: {stats['missed_detections']} (paper: std 18 um on D, 137 um on CD)")
    text = "\n".join(lines) + "\n"
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
