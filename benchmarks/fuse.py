"""Benchmark of `fusedge fuse`: simulated block scenes with the variety of real captures, the real
RGB-D pairs of ../shared/data, unrelated pairs, and Middlebury motorcycle.

Block scenes (`fusedge.sim.block.block_variety`: pitch 0.5-1 mm, scale 1.2-2.0 per axis, rotation
+-15 deg, shear +-0.05, light from any side, pockets painted and/or cut, grain) are written to files
in five ways and read back as the CLI reads them (`read_range_image`):

    depth, float TIFF                       | height, float TIFF, read with --height
    height, 16-bit PNG (0.01 mm), --height  | height, 16-bit PNG, read WITHOUT --height (0 = no data)
    depth, 16-bit PNG (0.01 mm)

For each scene the truth corners are pushed through the final affine (max / median error, px) and
the verdict is checked: solved = ok and max corner error <= 1.5 px; silently wrong = ok and > 3 px.
Every hypothesis tried on every scene (with its own corner error, trust score and null score) goes
into the calibration table of the verdict thresholds.

    .venv/bin/python benchmarks/fuse.py [--scenes 60] [--first-seed 1000] [--no-real] [--out benchmarks/results/fuse.md]

Speed: each fusion's time, and its ratio to OpenCV's Canny on the same intensity image timed in
the same process just before (the ratio is what to compare between machines and loads).
"""

from __future__ import annotations

import argparse
import datetime
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fusedge.fuse.affine import map_points
from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps
from fusedge.fuse.quality import NULL_SHIFTS, OK_NULL_RATIO, OK_SUPPORT_EXTENT, OK_WITHIN_1PX, edge_agreement, null_edges
from fusedge.io import read_image, read_range_image
from fusedge.sim.block import block_variety, render_block_scene, write_block_scene

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)

REPO = Path(__file__).resolve().parents[1]
DATA = next((p for p in (REPO / ".." / "shared" / "data", Path("/work/shared/data")) if p.is_dir()), None)
MODES = [("depth", "tiff", False), ("height", "tiff", True), ("height", "png", True),
         ("height", "png", False), ("depth", "png", False)]


def canny_time(img) -> float:
    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    g = np.ascontiguousarray(g, dtype=np.uint8)
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        cv2.Canny(cv2.GaussianBlur(g, (0, 0), 1.0), 50, 100, L2gradient=True)
        best = min(best, time.perf_counter() - t)
    return best


def null_score(h, res) -> float:
    """Null score of any hypothesis (the pipeline computes it only where the verdict needs it)."""
    ei = res.intensity_edges
    best = 0.0
    for kind in NULL_SHIFTS:
        p, n = null_edges(ei.points_px, ei.normals, res.intensity_shape, kind)
        best = max(best, edge_agreement(h.affine, h.range_edges.points_px, h.range_edges.normals, p, n).within_1px)
    return best


def block_rows(n_scenes: int, first_seed: int, tmp: Path):
    rows, hyps = [], []
    for k in range(n_scenes):
        seed = first_seed + k
        fmt, ff, flag = MODES[k % len(MODES)]
        g, kw = block_variety(seed)
        s = render_block_scene(g, seed=seed, range_format=fmt, **kw)
        files = write_block_scene(s, tmp / str(seed), range_file=ff)
        z = read_range_image(files["range"], depth_scale_mm_per_count=None if ff == "tiff" else 0.01,
                             zero_is_valid=flag)
        img = read_image(files["intensity"])
        base = canny_time(img)
        t0 = time.perf_counter()
        try:
            r = fuse_edge_maps(z, img, options=FusionOptions(range_is_height=flag))
        except Exception as e:  # noqa: BLE001 - a scene with no answer is a row of the table
            dt = time.perf_counter() - t0
            rows.append(dict(seed=seed, fmt=fmt, file=ff, flag=flag, verdict="error", note=str(e)[:60],
                             err_max=np.nan, err_med=np.nan, errs=np.array([]), t=dt, ratio=dt / base,
                             pitch=s.look["range_px_mm"]))
            continue
        dt = time.perf_counter() - t0
        err = np.linalg.norm(map_points(r.affine, s.corners_range_px) - s.corners_intensity_px, axis=1)
        q = r.quality
        ru = r.runner_up
        rows.append(dict(seed=seed, fmt=fmt, file=ff, flag=flag, verdict=r.verdict, path=r.path,
                         reading=r.range_reading, s1=q.within_1px, s3=q.within_3px, ie=q.intensity_explained,
                         rms=q.residual_rms_px, null=r.null_score, ru=None if ru is None else ru.score,
                         err_max=float(err.max()), err_med=float(np.median(err)), errs=err, t=dt,
                         ratio=dt / base, pitch=s.look["range_px_mm"], n_hyp=len(r.hypotheses)))
        for h in r.hypotheses:
            e = np.linalg.norm(map_points(h.affine, s.corners_range_px) - s.corners_intensity_px, axis=1)
            hyps.append(dict(s1=h.score, null=null_score(h, r), extent=h.agreement.support_extent,
                             err_max=float(e.max()), chosen=h is r.hypotheses[0]))
        print(f"{seed:>5} {fmt:>6} {ff:>4} {'--height' if flag else '':>8} {rows[-1]['verdict']:>8} {r.path:>11} "
              f"{q.within_1px:5.3f} {r.null_score:5.3f} {err.max():8.3f} {np.median(err):7.3f} {dt:6.2f} s", flush=True)
    return rows, hyps


def real_rows():
    """Real RGB-D pairs (registered: identity within a few px), unrelated and rotated pairs, Middlebury."""
    if DATA is None:
        return [], None
    k = DATA / "pcl_kinect_rgbd"
    frames = ["frame_20121214T142255.814212", "frame_20121214T142256.068683", "frame_20121214T142256.332395"]
    pairs = [(f"Kinect {f[-13:]}", k / f"{f}_depth.tiff", 1.0, k / f"{f}_rgb.tiff", "registered") for f in frames]
    tum = (DATA / "tum_rgbd_open3d" / "TUM_depth.png", 0.2, DATA / "tum_rgbd_open3d" / "TUM_color.png")
    coins = DATA / "skimage_coins" / "coins.png"
    pairs += [("TUM fr3 office", *tum, "registered"),
              ("TUM depth vs coins photo", tum[0], 0.2, coins, "unrelated"),
              ("Kinect depth vs coins photo", pairs[0][1], 1.0, coins, "unrelated"),
              ("Kinect depth vs TUM photo", pairs[0][1], 1.0, tum[2], "unrelated"),
              ("TUM, photo rotated 180 deg", *tum, "rotated"),
              ("Kinect 142255, photo rotated 180 deg", pairs[0][1], 1.0, pairs[0][3], "rotated")]
    out = []
    for name, rp, sc, ip, kind in pairs:
        z = read_range_image(rp, depth_scale_mm_per_count=sc)
        img = read_image(ip)
        if kind == "rotated":
            img = np.ascontiguousarray(img[::-1, ::-1])
        base = canny_time(img)
        t0 = time.perf_counter()
        try:
            r = fuse_edge_maps(z, img)
            v, q, rn = r.verdict, r.quality, r.null_score
        except Exception as e:  # noqa: BLE001
            r, v, q, rn = None, f"error: {e}", None, np.nan
        dt = time.perf_counter() - t0
        h, w = img.shape[:2]
        P = np.array([[(w - 1) / 2, (h - 1) / 2], [0.15 * (w - 1), 0.15 * (h - 1)], [0.85 * (w - 1), 0.15 * (h - 1)],
                      [0.85 * (w - 1), 0.85 * (h - 1)], [0.15 * (w - 1), 0.85 * (h - 1)]])
        dev = float(np.linalg.norm(map_points(r.affine, P) - P, axis=1).max()) if r is not None else np.nan
        if kind == "registered":
            passed = v != "ok" or dev <= 4.0
        else:
            passed = v != "ok"
        out.append(dict(name=name, kind=kind, verdict=v, path=None if r is None else f"{r.range_reading}/{r.path}",
                        s1=np.nan if q is None else q.within_1px, null=rn, dev=dev, t=dt, ratio=dt / base,
                        passed=passed))
        print(f"{name:>38} {kind:>10} {v:>8} dev {dev:7.2f} px  {dt:6.2f} s", flush=True)
    # Middlebury motorcycle: the depth is the left view's ground-truth disparity (identity map)
    d = DATA / "middlebury_motorcycle_quarter"
    disp = np.load(d / "motorcycle_disp.npz")["arr_0"].astype(np.float64)
    with np.errstate(invalid="ignore"):
        depth = np.where(np.isfinite(disp), 193.001 * 994.978 / (disp + 31.086), np.nan)
    img = read_image(d / "motorcycle_left.png")
    base = canny_time(img)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        r = fuse_edge_maps(depth, img, options=FusionOptions(min_step_mm=40.0))
        times.append(time.perf_counter() - t0)
    from scipy.spatial import cKDTree

    gt = np.zeros(depth.shape, bool)
    with np.errstate(invalid="ignore"):
        gt[:, 1:-1] |= np.nan_to_num(np.abs(depth[:, 2:] - depth[:, :-2])) >= 40.0
        gt[1:-1, :] |= np.nan_to_num(np.abs(depth[2:, :] - depth[:-2, :])) >= 40.0
    gp = np.column_stack(np.nonzero(gt)[::-1]).astype(float)
    both = r.fused_points_px[r.fused_labels == 2]
    prec = float(np.mean(cKDTree(gp).query(both)[0] <= 2.0))
    rec = float(np.mean(cKDTree(both).query(gp)[0] <= 2.0))
    mid = dict(verdict=r.verdict, path=f"{r.range_reading}/{r.path}", precision=prec, recall=rec,
               t=float(np.median(times)), ratio=float(np.median(times)) / base, s1=r.quality.within_1px)
    print(f"middlebury: {mid}", flush=True)
    return out, mid


def load_baseline(src: Path, tmp: Path):
    """Another fusedge source tree (e.g. main's ``src``) as package ``fusedge_baseline``, importable
    next to this one: its ``fuse_edge_maps`` is the speed baseline timed in the same process."""
    import re
    import shutil
    import sys

    dst = tmp / "baseline" / "fusedge_baseline"
    shutil.copytree(src / "fusedge", dst)
    for f in dst.rglob("*.py"):
        t = f.read_text()
        t = re.sub(r"\bfusedge\.", "fusedge_baseline.", t)
        t = re.sub(r"\bfrom fusedge import\b", "from fusedge_baseline import", t)
        t = re.sub(r"^import fusedge$", "import fusedge_baseline", t, flags=re.M)
        f.write_text(t)
    sys.path.insert(0, str(dst.parent))
    from fusedge_baseline.fuse.pipeline import fuse_edge_maps as base

    return base


def baseline_rows(base, seeds, mid_inputs):
    """Alternating timings, this tree vs the baseline, on default ``sim block`` scenes (which both
    solve) and on Middlebury: (block ratios, middlebury (t_new, t_base))."""
    ratios = []
    for sd in seeds:
        s = render_block_scene(seed=sd)
        tt = {}
        for name, f in (("new", fuse_edge_maps), ("base", base), ("base", base), ("new", fuse_edge_maps)):
            t0 = time.perf_counter()
            f(s.range_mm, s.intensity)
            tt.setdefault(name, []).append(time.perf_counter() - t0)
        ratios.append((min(tt["new"]), min(tt["base"])))
        print(f"baseline seed {sd}: new {ratios[-1][0]:.3f} s, baseline {ratios[-1][1]:.3f} s", flush=True)
    mid = None
    if mid_inputs is not None:
        depth, img = mid_inputs
        from fusedge_baseline.fuse.pipeline import FusionOptions as BaseOptions

        t0 = time.perf_counter()
        fuse_edge_maps(depth, img, options=FusionOptions(min_step_mm=40.0))
        t1 = time.perf_counter()
        base(depth, img, options=BaseOptions(min_step_mm=40.0))
        t2 = time.perf_counter()
        mid = (t1 - t0, t2 - t1)
    return ratios, mid


def calibration_table(hyps) -> list[str]:
    """Max corner error of every hypothesis by trust score bin (all hypotheses of all scenes)."""
    from fusedge.fuse.quality import verdict

    edges = [0.0, 0.25, 0.5, 0.6, 0.7, 0.8, 0.9, 1.01]
    lines = ["| within_1px | hypotheses | max corner error <= 1.5 px | 1.5-3 px | > 3 px | "
             f"with null ratio >= {OK_NULL_RATIO}: n, worst error | ok by the verdict rule: n, worst error |",
             "|---|---|---|---|---|---|---|"]
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [h for h in hyps if lo <= h["s1"] < hi]
        e = np.array([h["err_max"] for h in sel])
        okr = [h["err_max"] for h in sel if h["s1"] >= OK_NULL_RATIO * max(h["null"], 0.01)]
        okv = [h["err_max"] for h in sel if verdict(h["s1"], h["null"], h["extent"])[0] == "ok"]
        lines.append(f"| {lo:.2f}-{min(hi, 1.0):.2f} | {len(sel)} | {int(np.sum(e <= 1.5))} | "
                     f"{int(np.sum((e > 1.5) & (e <= 3)))} | {int(np.sum(e > 3))} | "
                     f"{len(okr)}, {(f'{max(okr):.2f} px' if okr else '-')} | "
                     f"{len(okv)}, {(f'{max(okv):.2f} px' if okv else '-')} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=60)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--no-real", action="store_true", help="skip the real pairs and Middlebury")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "fuse.md")
    ap.add_argument("--baseline-src", type=Path, default=None,
                    help="a fusedge source tree (e.g. ../main/src) timed against this one in the same process")
    a = ap.parse_args()
    started = datetime.datetime.now(datetime.timezone.utc)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        rows, hyps = block_rows(a.scenes, a.first_seed, Path(tmp))
    real, mid = ([], None) if a.no_real else real_rows()
    base_blocks = base_mid = None
    if a.baseline_src is not None:
        with tempfile.TemporaryDirectory() as tmp:
            base = load_baseline(a.baseline_src.resolve(), Path(tmp))
            mid_in = None
            if DATA is not None and not a.no_real:
                d = DATA / "middlebury_motorcycle_quarter"
                disp = np.load(d / "motorcycle_disp.npz")["arr_0"].astype(np.float64)
                with np.errstate(invalid="ignore"):
                    mid_in = (np.where(np.isfinite(disp), 193.001 * 994.978 / (disp + 31.086), np.nan),
                              read_image(d / "motorcycle_left.png"))
            base_blocks, base_mid = baseline_rows(base, range(100, 112), mid_in)
    n = len(rows)
    ok = [r for r in rows if r["verdict"] == "ok"]
    solved = [r for r in ok if r["err_max"] <= 1.5]
    silent = [r for r in ok if r["err_max"] > 3.0]
    ok_mid = [r for r in ok if 1.5 < r["err_max"] <= 3.0]
    all_err = np.concatenate([r["errs"] for r in rows if len(r["errs"])]) if rows else np.array([np.nan])
    ok_err = np.concatenate([r["errs"] for r in ok]) if ok else np.array([np.nan])
    t = np.array([r["t"] for r in rows])
    ratio = np.array([r["ratio"] for r in rows])
    L = ["# benchmarks/fuse.py output", "",
         f"`.venv/bin/python benchmarks/fuse.py --scenes {a.scenes} --first-seed {a.first_seed}"
         f"{' --no-real' if a.no_real else ''}"
         f"{f' --baseline-src {a.baseline_src}' if a.baseline_src else ''}`", "",
         f"machine: {machine_line()} (shared; load avg at start {load0:.1f}); "
         f"date {started:%Y-%m-%d %H:%M} UTC", "",
         f"## Block scenes ({n}, seeds {a.first_seed}-{a.first_seed + n - 1}, `block_variety`, five range files)", "",
         "| metric | target | measured |", "|---|---|---|",
         f"| solved (verdict ok and max corner error <= 1.5 px) | >= 95 % | {len(solved)} / {n} ({len(solved) / max(n, 1):.1%}) |",
         f"| silently wrong (verdict ok and max corner error > 3 px) | 0 | {len(silent)} |",
         f"| ok with max corner error 1.5-3 px | | {len(ok_mid)} |",
         f"| doubtful / failed / no answer | the rest | {sum(r['verdict'] == 'doubtful' for r in rows)} / "
         f"{sum(r['verdict'] == 'failed' for r in rows)} / {sum(r['verdict'] == 'error' for r in rows)} |",
         f"| corner error, median over all corners of all scenes | <= 0.3 px | {np.median(all_err):.3f} px |",
         f"| corner error, median over the ok scenes' corners / max | | {np.median(ok_err):.3f} / {np.max(ok_err):.3f} px |",
         f"| fusion time per scene, median / max | <= 0.3 s median | {np.median(t):.2f} / {t.max():.2f} s |",
         f"| time / OpenCV Canny on the same image, median | | {np.median(ratio):.0f}x |", "",
         "By range file (solved / scenes, median corner error, median time):", "",
         "| range file | solved | median corner error px | median time s |", "|---|---|---|---|"]
    for fmt, ff, flag in MODES:
        sel = [r for r in rows if (r["fmt"], r["file"], r["flag"]) == (fmt, ff, flag)]
        if not sel:
            continue
        e = np.concatenate([r["errs"] for r in sel if len(r["errs"])])
        L.append(f"| {fmt}, {'16-bit PNG' if ff == 'png' else 'float TIFF'}{', --height' if flag else ''} | "
                 f"{sum(r in solved for r in sel)} / {len(sel)} | {np.median(e):.3f} | "
                 f"{np.median([r['t'] for r in sel]):.2f} |")
    L += ["", "### Verdict calibration: every hypothesis tried on every scene", "",
          f"{len(hyps)} hypotheses (the chosen one and every alternative: corner path, fallback, identity, "
          f"the 180-degree turn, each reading of the range map), each with its own max corner error. "
          f"Thresholds in use: ok needs within_1px >= {OK_WITHIN_1PX}, >= {OK_NULL_RATIO} x the null "
          f"hypothesis and a support extent >= {OK_SUPPORT_EXTENT}.", ""] + calibration_table(hyps)
    if real:
        L += ["", "## Real and unrelated pairs (`../shared/data`)", "",
              "Registered pairs pass when every test point (centre and four points inset 15 %) is within "
              "4 px of the identity, or the verdict is doubtful/failed; unrelated and rotated pairs pass when "
              "the verdict is not ok.", "",
              "| pair | kind | verdict | hypothesis | within_1px | null | test points moved (max) | time s | passed |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in real:
            L.append(f"| {r['name']} | {r['kind']} | {r['verdict']} | {r['path']} | {r['s1']:.3f} | {r['null']:.3f} | "
                     f"{r['dev']:.2f} px | {r['t']:.2f} | {'yes' if r['passed'] else 'NO'} |")
    if mid:
        L += ["", "## Middlebury motorcycle (741 x 500, depth from the ground-truth disparity)", "",
              "| metric | target | measured |", "|---|---|---|",
              f"| verdict / hypothesis | | {mid['verdict']} / {mid['path']} |",
              f"| precision / recall of the 'both' edges vs the >= 40 mm depth steps | >= 0.89 | "
              f"{mid['precision']:.3f} / {mid['recall']:.3f} |",
              f"| time, median of 3 | <= 2 s | {mid['t']:.2f} s ({mid['ratio']:.0f}x OpenCV Canny on the image) |"]
    if base_blocks:
        r = np.array([n / b for n, b in base_blocks])
        L += ["", f"## Speed against a baseline in the same process (`--baseline-src {a.baseline_src}`)", "",
              "Default `sim block` scenes (seeds 100-111, 1 mm pitch, which the baseline solves too), best of "
              "two alternating runs each:", "",
              "| | this tree | baseline | ratio this / baseline |", "|---|---|---|---|",
              f"| block scene, median | {np.median([n for n, _ in base_blocks]):.3f} s | "
              f"{np.median([b for _, b in base_blocks]):.3f} s | {np.median(r):.2f} (range {r.min():.2f}-{r.max():.2f}) |"]
        if base_mid:
            L.append(f"| Middlebury motorcycle | {base_mid[0]:.2f} s | {base_mid[1]:.2f} s | {base_mid[0] / base_mid[1]:.2f} |")
    L += ["", "## Scenes", "", "| seed | range | file | flag | verdict | hypothesis | within_1px | null | "
          "max corner err px | median px | time s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['seed']} | {r['fmt']} | {r['file']} | {'--height' if r['flag'] else ''} | {r['verdict']} | "
                 f"{r.get('reading', '')}/{r.get('path', '')} | {r.get('s1', np.nan):.3f} | {r.get('null', np.nan):.3f} | "
                 f"{r['err_max']:.3f} | {r['err_med']:.3f} | {r['t']:.2f} |")
    L += ["", f"finished {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, load avg at end "
          f"{os.getloadavg()[0]:.1f}"]
    text = "\n".join(L) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = a.out.with_suffix(".md.tmp")
    tmp_out.write_text(text)
    os.replace(tmp_out, a.out)
    print(text)


if __name__ == "__main__":
    main()
