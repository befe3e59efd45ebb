"""Benchmark of `fusedge fuse` on simulated block scenes (issue 4's targets).

For each seed: render a block scene (`fusedge sim block`), fuse it with no manual input, push the
truth range-image corners through the final affine and compare with the truth intensity corners.
Prints one row per scene and a summary table (markdown) with machine and date.

    .venv/bin/python benchmarks/fuse.py [--scenes 24] [--first-seed 100] [--correspondence invariant]

Targets: every scene solved; mapped-corner error median <= 0.5 px, max <= 1.5 px; coarse affine
median <= 3 px; under 2 s per scene.
"""

from __future__ import annotations

import argparse
import datetime
import time

import numpy as np

from fusedge.fuse.affine import map_points
from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps
from fusedge.sim.block import render_block_scene

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=24)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--correspondence", default="invariant", choices=["invariant", "paper"])
    ap.add_argument("--icp-model", default="affine", choices=["affine", "similarity", "rigid"])
    a = ap.parse_args()
    opts = FusionOptions(correspondence=a.correspondence, icp_model=a.icp_model)
    rows, fine_all, coarse_med, times, solved = [], [], [], [], 0
    print(f"{'seed':>5} {'path':>9} {'ctrl':>4} {'fine med':>8} {'fine max':>8} {'coarse med':>10} "
          f"{'icp rms':>7} {'time s':>6}")
    for seed in range(a.first_seed, a.first_seed + a.scenes):
        s = render_block_scene(seed=seed)
        t0 = time.perf_counter()
        try:
            r = fuse_edge_maps(s.range_mm, s.intensity, options=opts)
        except Exception as e:  # noqa: BLE001 - a failed scene is a row of the table
            print(f"{seed:>5} FAILED: {e}")
            continue
        dt = time.perf_counter() - t0
        fine = np.linalg.norm(map_points(r.affine, s.corners_range_px) - s.corners_intensity_px, axis=1)
        coarse = np.linalg.norm(map_points(r.affine_coarse, s.corners_range_px) - s.corners_intensity_px, axis=1)
        ok = np.median(fine) <= 0.5 and fine.max() <= 1.5
        solved += ok
        fine_all.append(fine)
        coarse_med.append(np.median(coarse))
        times.append(dt)
        print(f"{seed:>5} {r.path:>9} {len(r.control_range_px):>4} {np.median(fine):8.3f} {fine.max():8.3f} "
              f"{np.median(coarse):10.3f} {r.icp.rms_px:7.3f} {dt:6.2f}")
    f = np.concatenate(fine_all) if fine_all else np.array([np.nan])
    per_scene_med = [np.median(x) for x in fine_all]
    print()
    print(f"machine: {machine_line()} (shared); "
          f"date {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M UTC}")
    print(f"correspondence {a.correspondence}, ICP {a.icp_model}; {a.scenes} scenes, seeds "
          f"{a.first_seed}-{a.first_seed + a.scenes - 1}, range 1 mm/px, intensity scale 1.3-1.8")
    print()
    print("| metric | target | measured |")
    print("|---|---|---|")
    print(f"| scenes solved automatically | all | {solved} / {a.scenes} |")
    print(f"| mapped-corner error, median over all corners | <= 0.5 px | {np.median(f):.3f} px |")
    print(f"| mapped-corner error, worst scene median | | {max(per_scene_med, default=np.nan):.3f} px |")
    print(f"| mapped-corner error, max | <= 1.5 px | {f.max():.3f} px |")
    print(f"| coarse affine (control points) error, median | <= 3 px | {np.median(coarse_med):.3f} px |")
    print(f"| coarse affine error, worst scene median | | {max(coarse_med, default=np.nan):.3f} px |")
    print(f"| fusion time per scene, median / max | < 2 s | {np.median(times):.2f} / {max(times, default=np.nan):.2f} s |")


if __name__ == "__main__":
    main()
