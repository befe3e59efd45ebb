"""Read-time benchmark of fusedge.io's point-cloud readers against trimesh, in one process.

Run:  .venv/bin/python benchmarks/io_bench.py [--points 600000] [--repeats 7]

Writes temporary files only (deleted afterwards) and prints a markdown table with machine and
date. Each loader is timed in its own block of runs (warm-up, then best and median of
``--repeats``), so that one loader's allocations do not disturb the other's timings.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from fusedge.io import read_cloud, write_cloud_pcd, write_cloud_ply

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)

REAL_PCD = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pcl_kinect_rgbd" / "milk_cartoon_all_small_clorox.pcd"


def _time(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up (page cache, imports)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=600_000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(args.points, 3)) * 100.0
    rows = []
    with tempfile.TemporaryDirectory() as d:
        b = write_cloud_ply(Path(d) / "b.ply", pts)
        a = write_cloud_ply(Path(d) / "a.ply", pts, binary=False)
        c = write_cloud_pcd(Path(d) / "c.pcd", pts, data="binary")
        assert np.array_equal(read_cloud(b).points_mm, np.asarray(trimesh.load(b, process=False).vertices))
        for label, path, reps, oracle in [
            (f"PLY binary_little_endian double, {args.points:,} pts ({b.stat().st_size / 1e6:.1f} MB)", b, args.repeats, True),
            (f"PLY ascii, {args.points:,} pts ({a.stat().st_size / 1e6:.1f} MB)", a, 3, True),
            (f"PCD binary double, {args.points:,} pts", c, args.repeats, False),
        ]:
            ours = _time(lambda p=path: read_cloud(p), reps)
            theirs = _time(lambda p=path: trimesh.load(p, process=False), reps) if oracle else None
            rows.append((label, ours, theirs))
    if REAL_PCD.exists():
        ours = _time(lambda: read_cloud(REAL_PCD), 3)
        rows.append(("PCD binary_compressed (LZF), real 640x480 PCL file", ours, None))

    print(f"machine: {machine_line()}")
    print(f"date: {_dt.datetime.now().isoformat(timespec='seconds')} | trimesh {trimesh.__version__}")
    print()
    print("| file | fusedge read_cloud best / median (ms) | trimesh.load best / median (ms) | ratio trimesh / fusedge (best) |")
    print("|---|---|---|---|")
    for label, ours, theirs in rows:
        t = f"{theirs[0] * 1e3:.1f} / {theirs[1] * 1e3:.1f}" if theirs else "-"
        r = f"{theirs[0] / ours[0]:.2f}" if theirs else "-"
        print(f"| {label} | {ours[0] * 1e3:.1f} / {ours[1] * 1e3:.1f} | {t} | {r} |")


if __name__ == "__main__":
    main()
