"""Benchmark of `fusedge reconstruct fringe` on simulated plates (issue 6 targets).

    .venv/bin/python benchmarks/fringe.py [--scenes 6] [--size 1600 1200] [--mm-per-px 0.02]
                                          [--speed-runs 5] [--no-measure] [--out DIR]

For each scene (seeds 0.., textures plain/fibre/shiny in turn): `fusedge sim fringe` with a phase
noise equivalent to 0.005 mm on the plate top, reconstruction, and (unless --no-measure)
`fusedge measure` on the reconstructed texture.png / cloud.ply / calib.json against the simulator's
truth. Then the speed of a 1600 x 1200 four-step three-frequency set (warm library calls, median of
--speed-runs; and the cold CLI). Prints markdown tables with the machine and the date.

Targets: depth rms <= 0.01 mm on the plate top; no unwrapping errors outside masked pixels;
<= 1.5 s for the 1600 x 1200 set; measure meets issue 3's accuracy (|diameter error| median <= 2 um,
|CD error| median <= 4 um).
"""

from __future__ import annotations

import argparse
import datetime
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fusedge.reconstruct.fringe.calib import read_fringe_calibration
from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe, write_fringe_outputs
from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation
from fusedge.sim.plate import TOP

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)

TEXTURES = ("plain", "fibre", "shiny")


machine = machine_line


def accuracy(args, root: Path) -> list[dict]:
    rows = []
    for i in range(args.scenes):
        tex = TEXTURES[i % 3]
        d = root / f"scene{i}"
        t0 = time.perf_counter()
        sim = simulate_fringe(i, image_size=tuple(args.size), mm_per_px=args.mm_per_px, texture=tex,
                              phase_noise_mm=0.005)
        write_fringe_simulation(sim, d / "sim")
        t_sim = time.perf_counter() - t0
        cal = read_fringe_calibration(d / "sim" / "FRINGE.json")
        stacks, sat = load_stacks(d / "sim", cal.frames, image_size=cal.camera.image_size)
        rec = reconstruct_fringe(stacks, cal, saturation_level=sat)
        write_fringe_outputs(rec, cal, d / "rec")
        err = rec.depth_mm.astype(np.float64) - sim.depth_mm
        m = rec.mask
        top = m & (sim.label == TOP)
        half_order = 0.5 * min(sim.truth["params"]["periods_px"]) / sim.truth["sensitivity_px_per_mm"]
        # an unwrapping (fringe-order) error is >= one period of the finest fringe; count it at pixels
        # that see one lit surface over their 3 x 3 neighbourhood. Pixels straddling a depth step or a
        # shadow edge ("mixed") legitimately carry the depth of their lit part, not of their centre:
        # they are counted separately (|err| > 0.05 mm)
        code = ((sim.label.astype(np.int16) + 1) * 2 + sim.lit).astype(np.uint8)
        k = np.ones((3, 3), np.uint8)
        uniform = cv2.dilate(code, k) == cv2.erode(code, k)
        big = np.abs(err) > half_order
        row = {"seed": i, "texture": tex, "equiv_mm": sim.truth["phase_noise_equiv_mm"],
               "rms_top_mm": float(np.sqrt(np.mean(err[top] ** 2))), "bias_top_mm": float(np.mean(err[top])),
               "p99_top_mm": float(np.percentile(np.abs(err[top]), 99)),
               "unwrap_errors": int(np.sum(big & m & uniform)),
               "mixed_outliers": int(np.sum((np.abs(err) > 0.05) & m & ~uniform)),
               "valid": float(m.mean()), "lit": float(sim.lit.mean()), "sim_s": t_sim}
        if args.measure:
            from fusedge.errors import NothingFoundError
            from fusedge.measure.config import MeasureConfig
            from fusedge.jobs.measure import measure_files as run_measure

            for mode in ("fused", "2d"):
                try:
                    res = run_measure(d / "rec" / "texture.png", d / "rec" / "cloud.ply", d / "rec" / "calib.json",
                                      d / f"meas_{mode}", config=MeasureConfig(mode=mode))
                except NothingFoundError as e:
                    res = {"holes": [], "critical_dimensions": [], "error": str(e)}
                dd, dc = [], []
                for k, h in enumerate(sim.truth["holes"]):
                    found = [j for j, x in enumerate(res["holes"])
                             if np.linalg.norm(np.subtract(x["center_mm"], h["centre_mm"])) < 0.5]
                    if found:
                        j = found[0]
                        dd.append(1000 * (res["holes"][j]["diameter_mm"] - h["diameter_mm"]))
                        cds = [c for c in res["critical_dimensions"] if c["hole"] == j]
                        if cds:
                            dc.append(1000 * (cds[0]["distance_mm"]
                                              - sim.truth["critical_dimensions"][k]["distance_mm"]))
                sfx = "" if mode == "fused" else "_2d"
                row.update({"n_holes": len(sim.truth["holes"]), "found" + sfx: len(dd), "d_err_um" + sfx: dd,
                            "cd_err_um" + sfx: dc})
        rows.append(row)
        print(f"scene {i} ({tex}): rms {row['rms_top_mm']:.4f} mm, unwrap errors {row['unwrap_errors']}, "
              f"mixed {row['mixed_outliers']}"
              + (f", D err {np.round(row['d_err_um'], 2)} um, CD err {np.round(row['cd_err_um'], 2)} um, "
                 f"2d found {row['found_2d']}" if args.measure else ""), file=sys.stderr)
    return rows


def speed(args, root: Path) -> dict:
    d = root / "speed"
    sim = simulate_fringe(100, image_size=(1600, 1200), mm_per_px=0.02, texture="fibre", phase_noise_mm=0.005)
    write_fringe_simulation(sim, d / "sim")
    cal = read_fringe_calibration(d / "sim" / "FRINGE.json")
    t_load, t_dec, t_geo, t_tot, t_write = [], [], [], [], []
    for _ in range(args.speed_runs):
        t0 = time.perf_counter()
        stacks, sat = load_stacks(d / "sim", cal.frames, image_size=cal.camera.image_size)
        t1 = time.perf_counter()
        rec = reconstruct_fringe(stacks, cal, saturation_level=sat)
        t2 = time.perf_counter()
        write_fringe_outputs(rec, cal, d / "rec")
        t3 = time.perf_counter()
        t_load.append(t1 - t0)
        t_dec.append(rec.stats["decode_s"])
        t_geo.append(rec.stats["geometry_s"])
        t_tot.append(t2 - t0)
        t_write.append(t3 - t2)
    exe = Path(sys.executable).with_name("fusedge")
    t0 = time.perf_counter()
    subprocess.run([str(exe), "reconstruct", "fringe", str(d / "sim"), "--calib", str(d / "sim" / "FRINGE.json"),
                    "--out", str(d / "cli")], check=True, capture_output=True)
    t_cli = time.perf_counter() - t0
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import fusedge.cli.app"], check=True)
    t_import = time.perf_counter() - t0
    med = statistics.median
    return {"load": med(t_load), "decode": med(t_dec), "geometry": med(t_geo), "total": med(t_tot),
            "min_total": min(t_tot), "write": med(t_write), "cli": t_cli, "import": t_import,
            "n_points": rec.stats["n_points"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--size", type=int, nargs=2, default=(1600, 1200))
    ap.add_argument("--mm-per-px", type=float, default=0.02)
    ap.add_argument("--speed-runs", type=int, default=5)
    ap.add_argument("--no-measure", dest="measure", action="store_false")
    ap.add_argument("--out", type=Path, default=None, help="keep the scenes here (default: a temp folder)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        rows = accuracy(args, root) if args.scenes > 0 else []
        sp = speed(args, root) if args.speed_runs > 0 else None
    print(f"fusedge benchmarks/fringe.py — {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC — {machine()}")
    print()
    if rows:
        w, h = args.size
        print(f"Accuracy: {len(rows)} simulated plates, {w} x {h} px at {args.mm_per_px} mm/px, 4 steps, periods "
              f"16/128/1200 px, gamma 2.2, PSF 0.6 px, noise set to 0.005 mm-equivalent phase noise.")
        print()
        head = ("| seed | texture | phase noise equiv (mm) | depth rms top (mm) | bias (um) | p99 |err| (mm) "
                "| unwrap errors | mixed edge px > 0.05 mm | valid px |")
        sep = "|---|---|---|---|---|---|---|---|---|"
        if args.measure:
            head += " holes found fused / 2d | D err fused (um) | CD err fused (um) | D err 2d (um) |"
            sep += "---|---|---|---|"
        print(head)
        print(sep)
        for r in rows:
            line = (f"| {r['seed']} | {r['texture']} | {r['equiv_mm']:.4f} | {r['rms_top_mm']:.4f} | "
                    f"{1000 * r['bias_top_mm']:+.2f} | {r['p99_top_mm']:.4f} | {r['unwrap_errors']} | "
                    f"{r['mixed_outliers']} | {100 * r['valid']:.1f} % |")
            if args.measure:
                line += (f" {r['found']}/{r['n_holes']} / {r['found_2d']}/{r['n_holes']} | "
                         f"{', '.join(f'{v:+.2f}' for v in r['d_err_um'])} | "
                         f"{', '.join(f'{v:+.2f}' for v in r['cd_err_um'])} | "
                         f"{', '.join(f'{v:+.2f}' for v in r['d_err_um_2d'])} |")
            print(line)
        rms = [r["rms_top_mm"] for r in rows]
        print()
        print(f"depth rms on the plate top: max {max(rms):.4f} mm (target <= 0.01); unwrapping errors: "
              f"{sum(r['unwrap_errors'] for r in rows)} (target 0); mixed edge pixels with |err| > 0.05 mm: "
              f"{sum(r['mixed_outliers'] for r in rows)} of {sum(int(r['valid'] * args.size[0] * args.size[1]) for r in rows)}")
        if args.measure:
            dd = np.abs([v for r in rows for v in r["d_err_um"]])
            dc = np.abs([v for r in rows for v in r["cd_err_um"]])
            found = sum(r["found"] for r in rows)
            total = sum(r["n_holes"] for r in rows)
            if dd.size:
                print(f"fusedge measure (fused) on the reconstruction: holes found {found}/{total} (2d mode: "
                      f"{sum(r['found_2d'] for r in rows)}/{total}); |diameter error| median "
                      f"{np.median(dd):.2f} um, p90 {np.percentile(dd, 90):.2f} um (targets 2 / 6); |CD error| median "
                      f"{np.median(dc):.2f} um (target 4)")
        print()
    if sp:
        print(f"Speed: 1600 x 1200, 4 steps x 3 periods (12 PNG frames), {sp['n_points']} points; median of "
              f"{args.speed_runs} warm runs.")
        print()
        print("| stage | time (s) |")
        print("|---|---|")
        for k, label in (("load", "read 12 PNG frames (4 threads)"), ("decode", "phase, gamma, unwrapping, mask"),
                         ("geometry", "triangulation (float32, cached ray grid)"),
                         ("total", "**reconstructed (read + decode + geometry)**"), ("min_total", "fastest run"),
                         ("write", "write cloud.ply, depth.tiff, texture/quality.png, calib.json"),
                         ("cli", "cold CLI command, everything incl. Python start-up"),
                         ("import", "of which Python start-up + imports")):
            print(f"| {label} | {sp[k]:.3f} |")


if __name__ == "__main__":
    main()
