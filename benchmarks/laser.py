"""Benchmark of `fusedge reconstruct laser` on simulated scans (issue 5 targets).

    .venv/bin/python benchmarks/laser.py [--seeds 3 4] [--frames 250] [--views 4]
                                         [--place-deg 3] [--place-mm 5] [--icp none] [--out DIR]

For every seed: `fusedge sim laser` (the paper's block, four hand-placed views within +-place-deg
and +-place-mm, 640 x 480 frames), then the reconstruction, compared with the simulator's truth:

* each view's registration (rotation error in degrees, translation error in mm at mid-height of the
  block's centre) against the true ``T_view0_from_view``;
* the height map against the truth height, RMS over the top face and pocket floors 1 mm and more
  away from any step, and the fraction of the top face covered;
* block length / width from the ends of the stripes on the top face (per stripe its outermost
  point on each side it crosses, median per side over stripes and views:
  ``block_dimensions_from_ends``), height from the median of the top face;
* the height map's outline against the truth's: per side, the area between the two within 3 mm
  of the side over its length (how far the side lies outside);
* wall-clock time of the reconstruction (library call, frames read from disk).

Targets: height RMS <= 0.1 mm; length/width/height within 0.2 mm; registration within 0.1 deg
and 0.2 mm; >= 98 % of the top face covered; four views of ~250 frames in <= 20 s.
"""

from __future__ import annotations

import argparse
import datetime
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from fusedge.reconstruct.laser.calib import read_laser_calibration
from fusedge.jobs.laser import reconstruct_laser_files as reconstruct_laser
from fusedge.reconstruct.laser.pipeline import scan_step
from fusedge.sim.block import make_block
from fusedge.sim.laser import simulate_laser_scan

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)


def pose_error(T, T_true, at):
    E = np.linalg.inv(T_true) @ T
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    c = np.asarray(at, dtype=float)
    return float(ang), float(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))


def block_dimensions_from_ends(views_mm: list, regs: list, steps: list, height_guess: float,
                               near_mm: float = 3.0) -> tuple[float, float]:
    """Length and width of a box-like part from the ends of the stripes on its top face, mm.

    A stripe ends on the two sides it crosses; the end is an unbiased sample of the side's place
    (sub-pixel), while the outermost point of a merged cloud is biased outward by the ends' noise
    (~0.17 mm each, measured) and inward on the sides parallel to the stripes (the last stripe
    on the face lies up to one scan step inside).  So: per view, the top-face points grouped by
    stripe (their position along the scan direction); per stripe, its outermost point along
    each side's normal for the sides it crosses; per side, the median over stripes and views."""
    import cv2

    tops = [V[V[:, 2] > height_guess - 1.0] for V in views_mm]
    allt = np.vstack(tops)
    rect = cv2.minAreaRect(allt[:, :2].astype(np.float32))
    ang = np.radians(rect[2])
    axes = np.array([[np.cos(ang), np.sin(ang)], [-np.sin(ang), np.cos(ang)]])  # rows: the sides' normals
    c = np.asarray(rect[0])
    side_samples = {(ax, sgn): [] for ax in (0, 1) for sgn in (-1, 1)}
    for top, T, st in zip(tops, regs, steps):
        d = np.asarray(T)[:2, :2] @ np.asarray(st[0])[:2]  # the scan direction, registered
        v = top[:, :2] @ d
        o = np.argsort(v)
        cut = np.flatnonzero(np.diff(v[o]) > 0.5 * st[1]) + 1
        q = (top[:, :2] - c) @ axes.T
        for ax in (0, 1):
            if abs(axes[ax] @ d) > 0.5:  # this side's normal is along the scan: parallel to the stripes
                continue
            ext = q[:, ax].max() - q[:, ax].min()
            for grp in np.split(o, cut):
                if len(grp) < 10:
                    continue
                for sgn in (-1, 1):
                    val = sgn * q[grp, ax]
                    e = val.max()
                    if e > 0.5 * ext - near_mm:  # this stripe reaches the outer side (not the notch)
                        side_samples[(ax, sgn)].append(sgn * e)
    dims = []
    for ax in (0, 1):
        dims.append(float(np.median(side_samples[(ax, 1)]) - np.median(side_samples[(ax, -1)])))
    return dims[0], dims[1]


def run_seed(seed, args, root: Path) -> dict:
    d = root / f"seed{seed}"
    t = time.perf_counter()
    if args.reuse and (d / "truth.json").is_file():
        truth = json.loads((d / "truth.json").read_text())
    else:
        truth = simulate_laser_scan(d, seed=seed, n_views=args.views, n_frames=args.frames,
                                    place_deg=args.place_deg, place_mm=args.place_mm)
    t_sim = time.perf_counter() - t
    b = make_block(seed)
    t = time.perf_counter()
    rec = reconstruct_laser(d, d / "laser.json", d / "out", icp_method=args.icp, workers=args.workers)
    t_rec = time.perf_counter() - t
    regs = [pose_error(np.asarray(v["T_view0_from_view"]), np.asarray(tv["T_view0_from_view"]),
                       at=(0, 0, b.height_mm / 2))
            for v, tv in zip(rec.result["views"][1:], truth["views"][1:])]
    hm = rec.height_map
    gx, gy = hm.cell_centres_mm()
    Tb = np.asarray(truth["T_block_from_view0"])
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    ht = b.height_at(xy @ Tb[:2, :2].T + Tb[:2, 3]).reshape(gx.shape)
    k = int(round(1.0 / hm.pitch_mm)) * 2 + 1
    flat = (ndimage.maximum_filter(ht, size=k) == ndimage.minimum_filter(ht, size=k)) & (ht > 0)
    H = hm.height_mm
    e = (H - ht)[flat & np.isfinite(H)]
    cover = float(np.isfinite(H[ht == b.height_mm]).mean())
    # Outline of the height map (cells above half the height) against the truth's, per side of the
    # block: the area between them along the side / its length = how far the side lies outside.
    Xb = np.stack([gx, gy], -1) @ Tb[:2, :2].T + Tb[:2, 3]
    on_r, on_t = np.nan_to_num(H) > b.height_mm / 2, ht > b.height_mm / 2
    outline = []
    for ax, val in ((0, 0.0), (0, b.length_mm), (1, 0.0), (1, b.width_mm)):
        lim = b.width_mm if ax == 0 else b.length_mm
        near = (np.abs(Xb[..., ax] - val) < 3.0) & (Xb[..., 1 - ax] > 5.0) & (Xb[..., 1 - ax] < lim - 5.0)
        outline.append(float(((on_r & near).sum() - (on_t & near).sum()) * hm.pitch_mm**2 / (lim - 10.0)))
    # Dimensions in the block's own frame orientation: compare as sorted pairs.
    Hh = float(np.median(rec.cloud_mm[rec.cloud_mm[:, 2] > b.height_mm - 1.0, 2]))
    calib = read_laser_calibration(d / "laser.json", d)
    steps = [scan_step(calib, k) for k in range(len(calib.views))]
    L, W = block_dimensions_from_ends(rec.views_mm, [v["T_view0_from_view"] for v in rec.result["views"]],
                                      steps, b.height_mm)
    dims = sorted([L, W])
    true_dims = sorted([b.length_mm, b.width_mm])
    return {
        "seed": seed, "t_sim_s": t_sim, "t_rec_s": t_rec, "timing": {k: v / 1e3 for k, v in rec.result["timing_ms"].items()},
        "reg": regs, "height_rms_mm": float(np.sqrt(np.mean(e**2))), "height_p99_mm": float(np.percentile(np.abs(e), 99)),
        "coverage": cover, "outline_out_mm": outline, "dims_err_mm": [dims[1] - true_dims[1], dims[0] - true_dims[0], Hh - b.height_mm],
        "dims_mm": [dims[1], dims[0], Hh], "true_dims_mm": [true_dims[1], true_dims[0], b.height_mm],
        "n_points": rec.result["cloud"]["n_points"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--place-deg", type=float, default=3.0)
    ap.add_argument("--place-mm", type=float, default=5.0)
    ap.add_argument("--icp", default="none")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--reuse", action="store_true", help="Reuse scans already simulated in --out.")
    args = ap.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="laser_bench_"))
    rows = [run_seed(s, args, root) for s in args.seeds]
    print(f"# fusedge reconstruct laser benchmark -- {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {machine_line()}")
    print(f"scan: {args.views} views x {args.frames} frames of 640 x 480 px, hand placement +-{args.place_deg} deg "
          f"/ +-{args.place_mm} mm per view; --icp {args.icp}\n")
    print("| seed | max reg. error deg | max reg. error mm | height RMS mm | height p99 mm | top covered | "
          "outline out mm (min / max side) | length err mm | width err mm | height err mm | reconstruction s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        a = max(x[0] for x in r["reg"])
        m = max(x[1] for x in r["reg"])
        de = r["dims_err_mm"]
        print(f"| {r['seed']} | {a:.3f} | {m:.3f} | {r['height_rms_mm']:.3f} | {r['height_p99_mm']:.3f} | "
              f"{100 * r['coverage']:.1f} % | {min(r['outline_out_mm']):+.3f} / {max(r['outline_out_mm']):+.3f} | "
              f"{de[0]:+.3f} | {de[1]:+.3f} | {de[2]:+.3f} | {r['t_rec_s']:.1f} |")
    print("\nper view (rotation deg / translation mm):")
    for r in rows:
        print(f"  seed {r['seed']}: " + ", ".join(f"view{i + 1} {a:.3f} / {m:.3f}" for i, (a, m) in enumerate(r["reg"])))
        print(f"    timing: " + ", ".join(f"{k} {v:.2f}" for k, v in r["timing"].items()))
    print("\ntargets: reg <= 0.1 deg / 0.2 mm, height RMS <= 0.1 mm, dims within 0.2 mm, >= 98 % covered, <= 20 s")
    (root / "benchmark.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
