"""Benchmark of the plate simulator: speed per image size and texture, and the anti-aliasing accuracy
of the rendered boundary edge against the projected truth line.

Run:  .venv/bin/python benchmarks/sim_plate_bench.py [--seeds 3] [--accuracy-seeds 6]

Prints markdown tables with machine and date. Speed: wall and CPU time of ``simulate_plate`` plus
``write_plate_scene`` (best / median over seeds), and of the whole ``fusedge sim plate`` command
(a fresh process, imports included). Accuracy: blur-free, noise-free radiance; in each image row
across the plate's top edge the integrated top-level fraction gives the edge position, compared
with the truth line projected by the camera model (as in tests/sim/test_plate.py).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fusedge.sim.plate import simulate_plate, write_plate_scene

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)


_machine = machine_line


def _edge_errors(sc) -> np.ndarray:
    g, cam = sc.geometry, sc.camera
    p, d = g.boundary_line()
    px = cam.project(p + np.linspace(-100, 100, 80001)[:, None] * d)
    w, h = cam.image_size
    px = px[(px[:, 0] > 0) & (px[:, 0] < w - 1) & (px[:, 1] > 0) & (px[:, 1] < h - 1)]
    steep = abs(px[-1, 1] - px[0, 1]) > abs(px[-1, 0] - px[0, 0])
    img = sc.radiance if steep else sc.radiance.T
    P = px if steep else px[:, ::-1]
    P = P[np.argsort(P[:, 1])]
    inside = cam.project(p - 0.5 * g.edge_normal_mm)[0]
    inside = inside if steep else inside[::-1]
    left = inside[0] < np.interp(inside[1], P[:, 1], P[:, 0])
    errs = []
    for v in range(int(np.ceil(P[0, 1])) + 15, int(P[-1, 1]) - 15):
        x0 = np.interp(v, P[:, 1], P[:, 0])
        k = np.arange(int(round(x0)) - 14, int(round(x0)) + 15)
        if k[0] < 0 or k[-1] >= img.shape[1]:
            continue
        prof, off = img[v, k], k - x0
        near, far = (off < -4) & (off > -13), (off > 4) & (off < 13)
        ts, os_ = (near, far) if left else (far, near)
        lt = np.polyval(np.polyfit(off[ts], prof[ts], 1), off)
        lo = np.polyval(np.polyfit(off[os_], prof[os_], 1), off)
        win = np.abs(off) <= 3.5
        frac = (prof[win] - lo[win]) / (lt[win] - lo[win])
        est = k[win][0] - 0.5 + frac.sum() if left else k[win][-1] + 0.5 - frac.sum()
        errs.append(est - x0)
    return np.array(errs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per speed row")
    ap.add_argument("--accuracy-seeds", type=int, default=6, help="seeds for the edge-accuracy table")
    args = ap.parse_args()
    print(f"# fusedge sim plate benchmark\n\n{_dt.datetime.now().isoformat(timespec='seconds')}; {_machine()}\n")
    print("| image | texture | wall s best / median | CPU s median | cloud points | supersampled px |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        simulate_plate(0, image_size=(320, 240), mm_per_px=0.04, diameters_mm=[2.0])  # warm-up (imports)
        for size in ((640, 480), (1600, 1200)):
            for texture in ("plain", "fibre", "shiny"):
                walls, cpus, npts, nedge = [], [], [], []
                for seed in range(args.seeds):
                    t0, c0 = time.perf_counter(), time.process_time()
                    sc = simulate_plate(seed, texture=texture, image_size=size)
                    write_plate_scene(sc, Path(tmp) / "s")
                    walls.append(time.perf_counter() - t0)
                    cpus.append(time.process_time() - c0)
                    npts.append(sc.cloud_mm.shape[0])
                    nedge.append(sc.truth["capture"]["n_supersampled_px"])
                print(f"| {size[0]} x {size[1]} | {texture} | {min(walls):.2f} / {statistics.median(walls):.2f} | "
                      f"{statistics.median(cpus):.2f} | {min(npts)} - {max(npts)} | {min(nedge)} - {max(nedge)} |")
        cmd = [str(Path(sys.executable).with_name("fusedge")), "sim", "plate", "--seed", "0", "--out",
               str(Path(tmp) / "cli")]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        print(f"\n`fusedge sim plate --seed 0` (1600 x 1200, fibre, new process): {time.perf_counter() - t0:.2f} s wall\n")
    print("| seed | image | rows | mean error px | rms px | max abs px |")
    print("|---|---|---|---|---|---|")
    done = 0
    for seed in range(100):
        if done >= args.accuracy_seeds:
            break
        sc = simulate_plate(seed, texture="plain", image_size=(1600, 1200), blur_sigma_px=0.0,
                            noise_sigma_gl=0.0, shot_gain_gl=0.0)
        g = sc.geometry
        if g.to_uv(sc.camera.centre_mm[None])[0] @ g.edge_normal_uv >= g.edge_offset_mm:
            continue  # side face next to the top edge: the two-level row model does not apply
        e = _edge_errors(sc)
        print(f"| {seed} | 1600 x 1200 | {e.size} | {e.mean():+.4f} | {np.sqrt(np.mean(e ** 2)):.4f} | "
              f"{np.max(np.abs(e)):.4f} |")
        done += 1


if __name__ == "__main__":
    main()
