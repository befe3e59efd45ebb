"""Benchmark of `fusedge reconstruct laser` on simulated scans (issues 5, 16 and 17 targets).

    .venv/bin/python benchmarks/laser.py [--scenes 12 | --seeds 4 5 11] [--frames 250] [--views 4] [--icp auto]
                                         [--compare-icp point_to_plane] [--out DIR] [--reuse]
                                         [--write benchmarks/results/laser.md]
    .venv/bin/python benchmarks/laser.py --icp-compare point_to_plane [--seeds ...] [--out DIR] [--reuse]
                                         [--report-only] [--write benchmarks/results/laser.md]
    .venv/bin/python benchmarks/laser.py --speed-only [--out DIR] [--write benchmarks/results/laser.md]
    .venv/bin/python benchmarks/laser.py --graph-check [--seeds ...] [--out DIR] [--report-only]
                                         [--write benchmarks/results/laser.md]
    .venv/bin/python benchmarks/laser.py --speed-only --smoke
    .venv/bin/python benchmarks/laser.py --speed-only --compare-rev REV [--compare-runs 3]

``--speed-only``: one default scan (seed 4, 4 x 250 frames; simulated into --out once, reused),
reconstructed from its files with every output written, the per-stage timing, beside reading the
frames alone and the stripe extraction alone (one thread), with the load; with --write it
replaces only the speed section of the file. ``--smoke``: the same on a small scan (2 views x 80
frames of 320 x 240 px, the tests' block; about a minute with its simulation), printed only (a CI
smoke run that shows the per-stage profile and asserts nothing about time). ``--compare-rev REV``:
after it, the same scan reconstructed by REV's ``src/`` (``git archive``) and by this tree, one
process each, alternating, ``--compare-runs`` times (a baseline in the same session: the ratios
hold where the machine's speed or load moves between sessions).

Scenes (``SCENES``): the paper's block, four hand-placed views within +-3 deg / +-5 mm, 640 x 480
frames, each scene with its own seed and render settings: speckle 5-20 %, a second reflection
from 0.18 up to as bright as the stripe, stripe defocus (sigma 1.0-2.2 px), peak brightness up to
2x the sensor's top (saturated stripe cores), camera noise 2-4 GL. Each is reconstructed and
compared with the simulator's truth:

* each view's registration (rotation error in degrees, translation error in mm at mid-height of the
  block's centre) against the true ``T_view0_from_view``, and its registration residual (point to
  plane RMS against view 0 over their overlap, ``registration_rms_mm``);
* the height map against the truth height, RMS over the top face and pocket floors 1 mm and more
  away from any step, and the fraction of the top face covered;
* block length / width from the ends of the stripes on the top face (``block_dimensions_from_ends``),
  height from the median of the top face; the height map's outline against the truth's;
* wall-clock time of the reconstruction (library call, frames read from disk), beside the time to
  read the same frames alone in the same process (the I/O floor).

"Silently wrong": a scene that exits 0 with the verdict ok and a view beyond 0.05 deg / 0.1 mm, a
surface RMS above 0.05 mm or a top face covered < 99 %. A refusal (exit 3 with its reason) and a
doubtful verdict (exit 0, the summary's first line says why) are counted apart: "caught" when the
scene is wrong, "false alarm" when it is within every bound. Per view the same with the view's own
verdict (``views[k].verdict``, from the rims its stripes end on).
``--icp``: the final refinement, by default the product's (``reconstruct laser``'s default, ``auto``:
point-to-plane ICP only where both views' sloped faces fix the in-plane pose; the per-view lines
say what it chose and each view's ``slope_information``).
``--compare-icp`` reconstructs the same scans again with that final ICP and prints both tables.
``--icp-compare METHOD`` is the comparison alone, at less cost: each scan's stage-1 points computed
once and registered both ways (``reconstruct_from_points``), its own section of the results file.
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from fusedge.reconstruct.laser.calib import read_laser_calibration
from fusedge.jobs.laser import reconstruct_laser_files as reconstruct_laser
from fusedge.reconstruct.laser.pipeline import END_MODEL, reconstruct_laser as _pipeline_reconstruct, scan_step
from fusedge.sim.block import make_block
from fusedge.sim.laser import simulate_laser_scan

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)


#: The final refinement ``reconstruct laser`` runs by default (the benchmark's default too).
PRODUCT_ICP = inspect.signature(_pipeline_reconstruct).parameters["icp_method"].default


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


# (label, seed, render keywords of fusedge.sim.laser.render_frame)
SCENES = [  # the robustness cases first: a long run reported early (--report-only) covers them
    ("defaults (speckle 15 %, reflection 0.18)", 3, {}),
    ("reflection as bright as the stripe", 9, dict(ghost=1.0)),
    ("speckle 20 %, noise 4 GL", 7, dict(speckle=0.20, noise=4.0)),
    ("saturated cores (peak 600)", 12, dict(peak=600.0)),
    ("defocus sigma 2.2 px", 10, dict(stripe_sigma_px=2.2)),
    ("defocus 1.8, speckle 20 %, reflection 0.5, peak 450", 14, dict(stripe_sigma_px=1.8, speckle=0.2, ghost=0.5,
                                                                     peak=450.0)),
    ("defaults", 4, {}),
    ("speckle 5 %", 5, dict(speckle=0.05)),
    ("speckle 20 %", 6, dict(speckle=0.20)),
    ("reflection 0.5", 8, dict(ghost=0.5)),
    ("sharp stripe sigma 1.0 px", 11, dict(stripe_sigma_px=1.0)),
    ("dim stripe (peak 120), noise 3 GL", 13, dict(peak=120.0, noise=3.0)),
]


#: Further scans for the pose graph's consistency bound (``--graph-check``; label, seed, render
#: keywords, placement (deg, mm)): the robustness settings varied and combined, and wider placement.
GRAPH_SCENES = [
    ("defocus 2.0, speckle 18 %", 15, dict(stripe_sigma_px=2.0, speckle=0.18), (3.0, 5.0)),
    ("saturated cores (peak 550), defocus 1.6", 16, dict(peak=550.0, stripe_sigma_px=1.6), (3.0, 5.0)),
    ("reflection 0.8, speckle 20 %", 17, dict(ghost=0.8, speckle=0.20), (3.0, 5.0)),
    ("defaults, placement +-5 deg / +-8 mm", 18, {}, (5.0, 8.0)),
    ("defocus 2.4", 19, dict(stripe_sigma_px=2.4), (3.0, 5.0)),
    ("peak 500, speckle 20 %, noise 3 GL", 20, dict(peak=500.0, speckle=0.20, noise=3.0), (3.0, 5.0)),
    ("defocus 1.8, speckle 20 %, peak 450 (seed 14 without its reflection)", 21,
     dict(stripe_sigma_px=1.8, speckle=0.20, peak=450.0), (3.0, 5.0)),
    ("speckle 10 %, placement +-4 deg / +-6 mm", 22, dict(speckle=0.10), (4.0, 6.0)),
]


#: The block of the smoke scan (the tests' small scene: tests/reconstruct/test_laser_pipeline.py).
SMOKE_BLOCK = dict(length_mm=70, width_mm=70, height_mm=20, pocket_depth_mm=5, notch_width_mm=14, notch_depth_mm=10)


def read_floor(d: Path, calib, workers: int) -> float:
    """Seconds to read every frame of the scan (cv2.imread, ``workers`` threads): the I/O floor."""
    import cv2
    from concurrent.futures import ThreadPoolExecutor

    paths = [str(f.path) for v in calib.views for f in v.frames]
    t = time.perf_counter()
    with ThreadPoolExecutor(max_workers=workers) as ex:
        list(ex.map(lambda p: cv2.imread(p, cv2.IMREAD_UNCHANGED).shape, paths))
    return time.perf_counter() - t


def run_seed(seed, args, root: Path, render_kw=None, label="", icp=None) -> dict:
    from fusedge.errors import NothingFoundError

    d = root / f"seed{seed}"
    t = time.perf_counter()
    if (args.reuse or icp is not None) and (d / "truth.json").is_file():
        truth = json.loads((d / "truth.json").read_text())
    else:
        truth = simulate_laser_scan(d, seed=seed, n_views=args.views, n_frames=args.frames,
                                    place_deg=args.place_deg, place_mm=args.place_mm, **(render_kw or {}))
    t_sim = time.perf_counter() - t
    b = make_block(seed)
    t = time.perf_counter()
    try:
        rec = reconstruct_laser(d, d / "laser.json", d / "out", icp_method=icp or args.icp, workers=args.workers)
    except NothingFoundError as e:
        out = {"seed": seed, "label": label, "refused": str(e), "t_sim_s": t_sim, "refused_reg": None}
        if "by the rims" in str(e):  # refused by the rim check: how far off the views really were
            rec = reconstruct_laser(d, d / "laser.json", None, icp_method=icp or args.icp, workers=args.workers,
                                    max_rotation_error_deg=0, max_translation_error_mm=0)
            out["refused_reg"] = [pose_error(np.asarray(v["T_view0_from_view"]), np.asarray(tv["T_view0_from_view"]),
                                             at=(0, 0, b.height_mm / 2))
                                  for v, tv in zip(rec.result["views"][1:], truth["views"][1:])]
            out["stripe_columns"] = [v.get("stripe_columns") for v in rec.result["views"]]
        return out
    t_rec = time.perf_counter() - t
    t_read = read_floor(d, read_laser_calibration(d / "laser.json", d), args.workers)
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
        "seed": seed, "label": label, "refused": None, "t_read_s": t_read,
        "reg_rms_mm": [v["registration_rms_mm"] for v in rec.result["views"][1:]],
        "t_sim_s": t_sim, "t_rec_s": t_rec, "timing": {k: v / 1e3 for k, v in rec.result["timing_ms"].items()},
        "reg": regs, "height_rms_mm": float(np.sqrt(np.mean(e**2))), "height_p99_mm": float(np.percentile(np.abs(e), 99)),
        "coverage": cover, "outline_out_mm": outline, "dims_err_mm": [dims[1] - true_dims[1], dims[0] - true_dims[0], Hh - b.height_mm],
        "dims_mm": [dims[1], dims[0], Hh], "true_dims_mm": [true_dims[1], true_dims[0], b.height_mm],
        "n_points": rec.result["cloud"]["n_points"],
        "verdict": rec.result["verdict"], "view_verdicts": [v["verdict"] for v in rec.result["views"][1:]],
        "pose_from": [pose_source(v["registration_check"]) for v in rec.result["views"][1:]],
        "icp_used": [v.get("icp_method_used") for v in rec.result["views"][1:]],
        "slope_information": [v.get("slope_information") for v in rec.result["views"][1:]],
        "stripe_columns": [v.get("stripe_columns") for v in rec.result["views"]],
        "doubtful": rec.result["doubtful"],
    }


def pose_source(check: dict) -> str:
    """Where a view's pose came from: the height images, its rims against view 0's, the pose
    graph of every pair of views' rims, or its rims where they showed the height images' pose off
    and the pose graph confirmed them (``registration_check.refined_from``)."""
    if not check.get("refined"):
        return "height images"
    return {"pose graph": "pose graph", "rims and pose graph": "rims, confirmed by the pose graph"}.get(
        check.get("refined_from"), "rims")


def columns_note(r) -> str:
    """'' or, where the reflection model was learnt, each view's columns it told apart and the
    columns left ambiguous (dropped), in % of the lit columns."""
    sc = r.get("stripe_columns") or []
    if not any(c and c["reflection_model"] for c in sc):
        return ""
    return ("columns told by the reflection model / left ambiguous (% of the lit): "
            + ", ".join(f"view{k} {100 * c['n_told_by_reflection'] / max(c['n_lit'], 1):.1f} / "
                        f"{100 * c['n_ambiguous_dropped'] / max(c['n_lit'], 1):.1f}" for k, c in enumerate(sc) if c))


def wrong(r) -> bool:
    """Beyond a bound (an accepted scene)."""
    return (max(x[0] for x in r["reg"]) > 0.05 or max(x[1] for x in r["reg"]) > 0.1
            or r["height_rms_mm"] > 0.05 or r["coverage"] < 0.99)


def silently_wrong(r) -> bool:
    return r["refused"] is None and r.get("verdict", "ok") == "ok" and wrong(r)


def refused_falsely(r) -> bool:
    """Refused by the rim check although every view was within 0.05 deg / 0.1 mm."""
    rr = r.get("refused_reg")
    return bool(rr) and max(x[0] for x in rr) <= 0.05 and max(x[1] for x in rr) <= 0.1


def verdict_counts(rows) -> dict:
    """Scenes and views: silently wrong / caught (doubtful or refused, and wrong) / false alarm
    (doubtful, and within every bound) / ok and right."""
    sc = {"silent": 0, "caught": 0, "false_alarm": 0, "right": 0, "refused": 0, "false_refusal": 0}
    vw = {"silent": 0, "caught": 0, "false_alarm": 0, "right": 0}
    for r in rows:
        if r["refused"] is not None:
            sc["refused"] += 1
            sc["false_refusal"] += refused_falsely(r)
            continue
        bad, ok = wrong(r), r.get("verdict", "ok") == "ok"
        sc["silent" if bad and ok else "caught" if bad else "right" if ok else "false_alarm"] += 1
        for (a, m), v in zip(r["reg"], r.get("view_verdicts", ["ok"] * len(r["reg"]))):
            b = a > 0.05 or m > 0.1
            vw["silent" if b and v == "ok" else "caught" if b else "right" if v == "ok" else "false_alarm"] += 1
    return {"scenes": sc, "views": vw}


def table(rows, args, icp) -> list[str]:
    L = [f"scan: {args.views} views x {args.frames} frames of 640 x 480 px, hand placement +-{args.place_deg} deg "
         f"/ +-{args.place_mm} mm per view; --icp {icp}", "",
         "| scene | seed | max reg. error deg | max reg. error mm | registration residual mm (views 1-3) | height RMS mm "
         "| height p99 mm | top covered | outline out mm (min / max side) | length / width / height err mm "
         "| reconstruction s | frames read alone s | verdict (views 1-3) | silently wrong |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["refused"] is not None:
            rr = r.get("refused_reg")
            truth = "" if not rr else (f" (truly off: worst {max(x[0] for x in rr):.3f} deg / "
                                       f"{max(x[1] for x in rr):.3f} mm: "
                                       f"{'a false refusal' if refused_falsely(r) else 'rightly refused'})")
            L.append(f"| {r['label']} | {r['seed']} | refused (exit 3): {r['refused']}{truth} | | | | | | | | | | | 0 |")
            continue
        a = max(x[0] for x in r["reg"])
        m = max(x[1] for x in r["reg"])
        de = r["dims_err_mm"]
        L.append(f"| {r['label']} | {r['seed']} | {a:.3f} | {m:.3f} | "
                 + " / ".join(f"{x:.3f}" for x in r["reg_rms_mm"])
                 + f" | {r['height_rms_mm']:.3f} | {r['height_p99_mm']:.3f} | {100 * r['coverage']:.1f} % | "
                 f"{min(r['outline_out_mm']):+.3f} / {max(r['outline_out_mm']):+.3f} | "
                 f"{de[0]:+.3f} / {de[1]:+.3f} / {de[2]:+.3f} | {r['t_rec_s']:.1f} | {r['t_read_s']:.1f} | "
                 f"{r.get('verdict', '-')} ({' / '.join(r.get('view_verdicts', []))}) | {int(silently_wrong(r))} |")
    ok = [r for r in rows if r["refused"] is None]
    if ok:
        views = [x for r in ok for x in r["reg"]]
        L += ["", "per view (rotation deg / translation mm):"]
        for r in ok:
            src = r.get("pose_from") or [""] * len(r["reg"])
            L.append(f"  {r['label']} (seed {r['seed']}): "
                     + ", ".join(f"view{i + 1} {a:.3f} / {m:.3f}" + (f" ({s_})" if s_ else "")
                                 for i, ((a, m), s_) in enumerate(zip(r["reg"], src)))
                     + "; timing " + ", ".join(f"{k} {v:.2f}" for k, v in r["timing"].items())
                     + ("; ICP " + ", ".join(f"view{i + 1} {u} (slope information {si:.3g})" if si is not None else
                                             f"view{i + 1} {u}" for i, (u, si) in
                                             enumerate(zip(r["icp_used"], r["slope_information"])))
                        if r.get("icp_used") else ""))
        for r in rows:
            if columns_note(r):
                L.append(f"  seed {r['seed']}: {columns_note(r)}")
        n_rot = sum(a <= 0.05 for a, _ in views)
        n_tr = sum(m <= 0.1 for _, m in views)
        t_med = float(np.median([r["t_rec_s"] for r in ok]))
        f_med = float(np.median([r["t_read_s"] for r in ok]))
        L += ["", "| target | bound | measured | met |", "|---|---|---|---|",
              f"| every view's rotation | 0.05 deg | {n_rot} of {len(views)} views within, worst "
              f"{max(a for a, _ in views):.3f} deg | {'yes' if n_rot == len(views) else 'no'} |",
              f"| every view's translation | 0.1 mm | {n_tr} of {len(views)} views within, worst "
              f"{max(m for _, m in views):.3f} mm | {'yes' if n_tr == len(views) else 'no'} |",
              f"| surface (height) RMS | 0.05 mm | worst {max(r['height_rms_mm'] for r in ok):.3f} mm | "
              f"{'yes' if max(r['height_rms_mm'] for r in ok) <= 0.05 else 'no'} |",
              f"| top face covered | 99 % | worst {100 * min(r['coverage'] for r in ok):.1f} % | "
              f"{'yes' if min(r['coverage'] for r in ok) >= 0.99 else 'no'} |",
              f"| time per scan in this run (not the speed target: its 6 s is timed alone on a quiet machine, "
              f"Speed section) | - | median {t_med:.1f} s (reading the frames alone: {f_med:.1f} s, "
              f"ratio {t_med / f_med:.1f}) | - |",
              f"| silently wrong scenes | 0 | {sum(silently_wrong(r) for r in rows)} of {len(rows)} "
              f"({sum(r['refused'] is not None for r in rows)} refused with a reason) | "
              f"{'yes' if not any(silently_wrong(r) for r in rows) else 'no'} |"]
        c = verdict_counts(rows)
        sc, vw = c["scenes"], c["views"]
        L += [f"| silently wrong views (verdict ok, beyond 0.05 deg / 0.1 mm) | 0 | {vw['silent']} of "
              f"{sum(vw.values())} | {'yes' if not vw['silent'] else 'no'} |",
              "", f"verdicts: scenes {sc['right']} ok and right, {sc['caught']} wrong and flagged doubtful, "
              f"{sc['false_alarm']} doubtful but within every bound (false alarm), {sc['silent']} silently wrong, "
              f"{sc['refused']} refused ({sc['false_refusal']} of them within every bound); views 1-3: {vw['right']} ok and right, {vw['caught']} wrong and doubtful, "
              f"{vw['false_alarm']} doubtful but right, {vw['silent']} ok but wrong"]
        for r in ok:
            if r.get("doubtful"):
                L.append(f"  doubtful, {r['label']} (seed {r['seed']}): " + "; ".join(r["doubtful"]))
    return L


GRAPH_HEADING = "## The pose graph's consistency bound"


def stage1_points(d: Path, calib, workers: int) -> tuple[list, list]:
    """Each view's triangulated points and their frame ids (``triangulate_views``), cached in the
    scan's folder (``stage1.npz``, written once: a rerun of the rim check costs seconds)."""
    from fusedge.io.frames import FrameFiles
    from fusedge.reconstruct.laser.pipeline import triangulate_views

    cache = d / "stage1.npz"
    if cache.is_file():
        z = np.load(cache)
        n = len(calib.views)
        return [z[f"points{k}"] for k in range(n)], [z[f"frames{k}"] for k in range(n)]
    frames = [FrameFiles([f.path for f in v.frames], image_size=calib.camera.image_size) for v in calib.views]
    raw, _, raw_frames = (list(v) for v in zip(*triangulate_views(calib, frames, workers=workers)))
    tmp = d / "stage1.tmp.npz"
    np.savez(tmp, **{f"points{k}": P for k, P in enumerate(raw)}, **{f"frames{k}": f for k, f in enumerate(raw_frames)})
    tmp.replace(cache)
    return raw, raw_frames


def graph_seed(seed, args, root: Path, label: str, kw: dict, place) -> dict:
    """One scan (simulated into ``root`` if not there) up to the rim check: its stage-1 points, the
    height-image registration, the rim check (``check_registration``) and the pose graph of every
    pair of views' rims; per view the errors against the simulator's truth of the height-image
    pose, of the graph's pose and of the pose the check left it at, its verdict, the refusal."""
    from fusedge.errors import NothingFoundError
    from fusedge.reconstruct.laser.features import pose_graph
    from fusedge.reconstruct.laser.pipeline import GRAPH_MAX_CHI2, check_registration, register_points, view_rim_features

    d = root / f"seed{seed}"
    if not (d / "truth.json").is_file():
        simulate_laser_scan(d, seed=seed, n_views=args.views, n_frames=args.frames, place_deg=place[0],
                            place_mm=place[1], **kw)
    truth = json.loads((d / "truth.json").read_text())
    at = (0, 0, make_block(seed).height_mm / 2)
    calib = read_laser_calibration(d / "laser.json", d)
    raw, raw_frames = stage1_points(d, calib, args.workers)
    out = {"seed": seed, "label": label, "place": list(place)}
    try:
        _, obj, of, _, steps, regs = register_points(raw, raw_frames, calib)
    except NothingFoundError as e:
        return {**out, "error": str(e)}
    T = [r.T_view0_from_view for r in regs]
    true = [np.asarray(v["T_view0_from_view"]) for v in truth["views"]]
    feats, centre = view_rim_features(obj, of, steps)
    g = pose_graph(feats, T, centre_xy=centre)
    checks = check_registration(obj, of, steps, T)
    final = [c["T_view0_from_view"] if c.get("refined") else Tk for c, Tk in zip(checks, T)]
    out.update(
        chi2=None if g is None else g["chi2"], n_pairs=None if g is None else g["n_pairs"],
        height=[pose_error(Tk, Tt, at) for Tk, Tt in zip(T[1:], true[1:])],
        graph=None if g is None else [pose_error(g["T_correction"][k] @ T[k], true[k], at) for k in range(1, len(T))],
        graph_sigma=None if g is None else [(g["rotation_sigma_deg"][k], g["translation_sigma_mm"][k])
                                            for k in range(1, len(T))],
        final=[pose_error(np.asarray(Tk), Tt, at) for Tk, Tt in zip(final[1:], true[1:])],
        verdicts=[c["verdict"] for c in checks[1:]], refused=any(c["refuse"] for c in checks),
        sources=[pose_source(c) for c in checks[1:]], bound=GRAPH_MAX_CHI2)
    return out


def _worst(v) -> str:
    return f"{max(x[0] for x in v):.3f} / {max(x[1] for x in v):.3f}"


def _within(v) -> bool:
    return all(a <= 0.05 and m <= 0.1 for a, m in v)


def graph_table(rows) -> list[str]:
    """The ``--graph-check`` table: per scan the graph's reduced chi-square, its poses' worst error
    against the truth, and what the rim check made of the scan."""
    L = ["| scene | seed | graph chi2 | graph poses: worst deg / mm | graph poses within 0.05 deg / 0.1 mm "
         "| height-image poses: worst deg / mm | after the rim check: worst deg / mm | verdicts (views 1-3) "
         "| silently wrong views |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("error") or r.get("graph") is None:
            L.append(f"| {r['label']} | {r['seed']} | - | {r.get('error') or 'no graph'} | | | | | 0 |")
            continue
        fin = "refused" if r["refused"] else " / ".join(f"{v} ({src})" for v, src in zip(r["verdicts"], r["sources"]))
        sil = 0 if r["refused"] else sum(v == "ok" and (a > 0.05 or m > 0.1) for v, (a, m) in zip(r["verdicts"], r["final"]))
        L.append(f"| {r['label']} | {r['seed']} | {r['chi2']:.2f} | {_worst(r['graph'])} | "
                 f"{'yes' if _within(r['graph']) else 'no'} | {_worst(r['height'])} | "
                 f"{'-' if r['refused'] else _worst(r['final'])} | {fin} | {sil} |")
    ok = [r for r in rows if r.get("graph") is not None]
    right = [r["chi2"] for r in ok if _within(r["graph"])]
    off = [r["chi2"] for r in ok if not _within(r["graph"])]
    acc = [r for r in ok if not r["refused"]]
    views = [(v, e) for r in acc for v, e in zip(r["verdicts"], r["final"])]
    rng = f"{min(right):.2f}-{max(right):.2f}" if right else "-"
    offs = ", ".join(f"{c:.2f}" for c in sorted(off)) if off else "-"
    L += ["", f"{len(ok)} scans with a graph: {len(right)} with every graph pose within the tolerance (chi2 {rng}), "
          f"{len(off)} with a graph pose off (chi2 {offs}); the bound in use {ok[0]['bound'] if ok else '-'}. "
          f"Accepted scans {len(acc)} of {len(ok)}; their views: "
          f"{sum(a <= 0.05 and m <= 0.1 for _, (a, m) in views)} of {len(views)} within 0.05 deg / 0.1 mm, "
          f"{sum(v == 'ok' for v, _ in views)} ok, silently wrong "
          f"{sum(v == 'ok' and (a > 0.05 or m > 0.1) for v, (a, m) in views)}."]
    return L


def graph_main(args, root: Path) -> None:
    """``--graph-check``: see its help."""
    scenes = [(lab, s_, kw, (args.place_deg, args.place_mm)) for lab, s_, kw in SCENES] + GRAPH_SCENES
    if args.seeds is not None:
        scenes = [sc for sc in scenes if sc[1] in args.seeds]
    log = root / "graph_rows.jsonl"
    done = {r["seed"]: r for r in map(json.loads, log.read_text().splitlines())} if log.is_file() else {}
    rows = []
    for label, seed, kw, place in scenes:
        if args.report_only or seed in done:
            if seed in done:
                rows.append(done[seed])
            continue
        rows.append(graph_seed(seed, args, root, label, kw, place))
        with open(log, "a") as f:
            f.write(json.dumps(rows[-1], default=float) + "\n")
    n_main = sum(r["seed"] in {sc[1] for sc in SCENES} for r in rows)
    L = [GRAPH_HEADING, "",
         f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, machine: {machine_line()}", "",
         f"{len(rows)} scans: {n_main} of the 12 scenes above and {len(rows) - n_main} of the {len(GRAPH_SCENES)} "
         "more in `GRAPH_SCENES` (defocus, speckle, saturated cores and reflections combined, placement up to "
         "+-5 deg / +-8 mm), each up to the rim check: the "
         "pose graph of every pair of views' rims at the height-image poses (its reduced chi-square, its poses' errors "
         "against the simulator's truth) and what the check made of the scan (`check_registration`). Run: "
         "`.venv/bin/python benchmarks/laser.py --graph-check --out DIR` (scans already in DIR are reused; rows "
         "appended to DIR/graph_rows.jsonl, `--report-only` reports them).", ""]
    L += graph_table(rows)
    text = "\n".join(L)
    print(text)
    if args.write:
        old = args.write.read_text() if args.write.is_file() else ""
        if "\n" + GRAPH_HEADING in old:
            head, _, rest = old.partition("\n" + GRAPH_HEADING)
            nxt = [rest.index("\n" + h) for h in (ICP_HEADING, SPEED_HEADING) if "\n" + h in rest]
            tail = rest[min(nxt):] if nxt else ""
        else:
            cut = [old.index("\n" + h) for h in (ICP_HEADING, SPEED_HEADING) if "\n" + h in old]
            head, tail = (old[:min(cut)], old[min(cut):]) if cut else (old, "")
        args.write.write_text(head.rstrip("\n") + "\n\n" + text + "\n" + tail)


ICP_HEADING = "## ICP after the top-face alignment"


def icp_compare_seed(seed, args, root: Path, label: str, icp: str) -> dict:
    """One scan (simulated into ``root`` already) registered both ways from the same stage-1
    points (``triangulate_views`` once, then ``reconstruct_from_points`` with ``icp_method`` "none"
    and ``icp``: registration, rim check, integration): per way the views' pose errors against the
    truth (for a refused scan, those of the same run with the rim check's tolerances 0), the
    verdicts, and whether it was refused."""
    from fusedge.errors import NothingFoundError
    from fusedge.io.frames import FrameFiles
    from fusedge.reconstruct.laser.pipeline import reconstruct_from_points, triangulate_views

    d = root / f"seed{seed}"
    truth = json.loads((d / "truth.json").read_text())
    b = make_block(seed)
    calib = read_laser_calibration(d / "laser.json", d)
    frames = [FrameFiles([f.path for f in v.frames], image_size=calib.camera.image_size) for v in calib.views]
    raw, n_centres, raw_frames = (list(v) for v in zip(*triangulate_views(calib, frames, workers=args.workers)))
    out = {"seed": seed, "label": label}
    for method in ("none", icp):
        kw = dict(n_centres=n_centres, icp_method=method)
        try:
            rec, refused = reconstruct_from_points(raw, raw_frames, calib, **kw), None
        except NothingFoundError as e:
            refused = str(e)
            try:
                rec = reconstruct_from_points(raw, raw_frames, calib, **kw, max_rotation_error_deg=0,
                                              max_translation_error_mm=0, max_registration_rms_mm=0)
            except NothingFoundError:
                out[method] = {"refused": refused, "reg": None, "verdicts": None}
                continue
        reg = [pose_error(np.asarray(v["T_view0_from_view"]), np.asarray(tv["T_view0_from_view"]), at=(0, 0, b.height_mm / 2))
               for v, tv in zip(rec.result["views"][1:], truth["views"][1:])]
        out[method] = {"refused": refused, "reg": reg, "verdicts": [v["verdict"] for v in rec.result["views"][1:]],
                       "rms_mm": [v["registration_rms_mm"] for v in rec.result["views"][1:]]}
    return out


def icp_table(rows, icp: str) -> list[str]:
    """The ICP comparison (``--icp-compare``): per scene, each way's worst view and verdict."""
    def cell(r):
        if r["reg"] is None:
            return "refused, no registration | | "
        a, m = max(x[0] for x in r["reg"]), max(x[1] for x in r["reg"])
        bad = sum(x[0] > 0.05 or x[1] > 0.1 for x in r["reg"])
        v = "refused" if r["refused"] else " / ".join(r["verdicts"])
        return f"{a:.3f} / {m:.3f} | {bad} | {v}"
    L = [f"| scene | seed | --icp none: worst view deg / mm | views off | verdict (views 1-3) | --icp {icp}: worst view "
         "deg / mm | views off | verdict (views 1-3) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['label']} | {r['seed']} | {cell(r['none'])} | {cell(r[icp])} |")
    tot = {}
    for m in ("none", icp):
        regs = [x for r in rows if r[m]["reg"] for x in r[m]["reg"]]
        tot[m] = (sum(x[0] <= 0.05 and x[1] <= 0.1 for x in regs), len(regs),
                  float(np.median([x[0] for x in regs])) if regs else float("nan"),
                  float(np.median([x[1] for x in regs])) if regs else float("nan"),
                  sum(r[m]["refused"] is not None for r in rows))
    L += ["", "| | views within 0.05 deg / 0.1 mm | median view error deg / mm | scenes refused |", "|---|---|---|---|"]
    L += [f"| --icp {m} | {t[0]} of {t[1]} | {t[2]:.3f} / {t[3]:.3f} | {t[4]} of {len(rows)} |" for m, t in tot.items()]
    return L


SPEED_HEADING = "## Speed"
SPEED_STAGES = [("stripes_triangulation", "read the frames, stripe centres, triangulation (forked workers)"),
                ("registration", "registration"), ("registration_check", "registration check (rims)"),
                ("integration", "integration: merge, height map"), ("edges", "edges"), ("write", "write the files")]


def cpu_s(who: str = "all") -> float:
    """CPU seconds, all threads, of this process (``who="self"``), of its children waited for (the
    forked frame workers of ``reconstruct laser``, ``"children"``), or of both."""
    import resource

    kinds = {"self": (resource.RUSAGE_SELF,), "children": (resource.RUSAGE_CHILDREN,)}
    return sum(getattr(resource.getrusage(w), a) for w in kinds.get(who, kinds["self"] + kinds["children"])
               for a in ("ru_utime", "ru_stime"))


def speed(args, root: Path) -> dict:
    """The speed run of ``--speed-only`` (see the module docstring)."""
    import os

    from fusedge.io.images import read_image
    from fusedge.reconstruct.laser.calib import platform_frame
    from fusedge.reconstruct.laser.stripes import extract_stripes
    from fusedge.reconstruct.laser.triangulation import triangulate_sheet_frames

    load0 = os.getloadavg()[0]
    seed = 4
    d = root / (f"smoke{seed}" if args.smoke else f"seed{seed}")
    if not (d / "truth.json").is_file():
        if args.smoke:  # the small scan of tests/reconstruct/test_laser_pipeline.py
            simulate_laser_scan(d, seed=seed, n_views=2, n_frames=80, image_size=(320, 240), y_range_mm=(-55, 50),
                                block=make_block(seed, **SMOKE_BLOCK), field_mm=125)
        else:
            simulate_laser_scan(d, seed=seed, n_views=args.views, n_frames=args.frames, place_deg=args.place_deg,
                                place_mm=args.place_mm)
    calib = read_laser_calibration(d / "laser.json", d)
    t_read = read_floor(d, calib, args.workers)
    sample = [f for v in calib.views for f in v.frames][::10]
    imgs = [read_image(f.path) for f in sample]
    c0 = time.thread_time()
    # as the pipeline does: the stripe-end model of 32 frames at once
    uvs = [st.all_uv_px for i in range(0, len(imgs), 32) for st in extract_stripes(imgs[i:i + 32], end_model=END_MODEL)]
    stripe_ms = 1e3 * (time.thread_time() - c0) / len(imgs)
    # the same frames' triangulation, in one batch (as a chunk of a view's frames is)
    c0 = time.thread_time()
    triangulate_sheet_frames(uvs, calib.camera, [f.laser_plane_cam for f in sample],
                             platform_frame(calib.platform_plane_cam))
    tri_ms = 1e3 * (time.thread_time() - c0) / len(imgs)
    c0, k0, t0 = cpu_s(), cpu_s("children"), time.perf_counter()
    # tolerances 0: no refusal by the rim check (nor, for the coarse smoke scan, by the residual
    # check), so that every stage runs and is timed
    extra = {"max_registration_rms_mm": 0} if args.smoke else {}
    options = {"max_rotation_error_deg": 0, "max_translation_error_mm": 0, **extra}
    rec = reconstruct_laser(d, d / "laser.json", root / "speed_out", workers=args.workers, **options)
    wall, cpu, cpu_workers = time.perf_counter() - t0, cpu_s() - c0, cpu_s("children") - k0
    hosted = None if args.smoke else hosted_runs(d, root, args.workers, options)
    compare = (compare_runs(d, root, args.compare_rev, args.compare_runs, args.workers, options)
               if args.compare_rev else None)
    return {"compare": compare, "timing_s": {k: v / 1e3 for k, v in rec.result["timing_ms"].items()}, "wall_s": wall, "cpu_s": cpu,
            "cpu_workers_s": cpu_workers, "cores": os.cpu_count() or 1,
            "read_s": t_read, "stripe_ms": stripe_ms, "tri_ms": tri_ms, "n_frames": sum(len(v.frames) for v in calib.views),
            "views": len(calib.views), "workers": args.workers, "machine": machine_line(), "smoke": args.smoke,
            "image_size": tuple(calib.camera.image_size), "seed": seed,
            "load_start": load0, "n_points": rec.result["cloud"]["n_points"], "hosted": hosted}


def hosted_runs(d: Path, root: Path, workers: int, options: dict) -> list:
    """Wall seconds of the same reconstruction called twice while another thread of this process
    is alive (an application's thread pool): stage 1's workers are then threads (a fork could copy
    a lock the other thread holds), not forked processes."""
    import threading

    from fusedge.reconstruct.laser import pipeline

    stop = threading.Event()
    host = threading.Thread(target=stop.wait)
    host.start()
    try:
        assert pipeline._process_start_method() is None
        out = []
        for _ in range(2):
            t0 = time.perf_counter()
            reconstruct_laser(d, d / "laser.json", root / "speed_out_hosted", workers=workers, **options)
            out.append(time.perf_counter() - t0)
        return out
    finally:
        stop.set()
        host.join()


#: One reconstruction of a scan in a fresh process (``sys.argv``: scan folder, output folder, workers,
#: the options as JSON): its
#: wall and CPU seconds and the per-stage timing, as one JSON line.
_ONE_RUN = """
import json, resource, sys, time
import scipy.special  # noqa: F401 - the imports before the clock (the stripe-end model's ndtri, the pipeline)
import fusedge.reconstruct.laser.pipeline  # noqa: F401
import fusedge.report.laser  # noqa: F401
from fusedge.jobs.laser import reconstruct_laser_files
def cpu_s(who=(resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)):  # this process's CPU and its (waited-for)
    return sum(getattr(resource.getrusage(w), a) for w in who for a in ("ru_utime", "ru_stime"))  # children's
c0, k0, t0 = cpu_s(), cpu_s((resource.RUSAGE_CHILDREN,)), time.perf_counter()
rec = reconstruct_laser_files(sys.argv[1], sys.argv[1] + "/laser.json", sys.argv[2], workers=int(sys.argv[3]),
                              **json.loads(sys.argv[4]))
print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": cpu_s() - c0,
                  "cpu_workers_s": cpu_s((resource.RUSAGE_CHILDREN,)) - k0,
                  **{k: v / 1e3 for k, v in rec.result["timing_ms"].items()}}))
"""


def compare_runs(d: Path, root: Path, rev: str, runs: int, workers: int, options: dict) -> dict:
    """The scan ``d`` reconstructed by ``rev``'s sources and by this tree's, alternating, one fresh
    process per run (imports included in neither time: the library call only)."""
    import os
    import shutil
    import statistics
    import subprocess
    import sys

    repo = Path(__file__).resolve().parent.parent
    base = root / f"src_{rev}"
    if not (base / "src" / "fusedge").is_dir():
        base.mkdir(parents=True, exist_ok=True)
        tar = subprocess.run(["git", "-C", str(repo), "archive", rev, "src"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=tar, check=True)
    srcs = {"baseline": base / "src", "this": repo / "src"}
    rows = {k: [] for k in srcs}
    load0 = os.getloadavg()[0]
    for i in range(runs):
        # baseline-this, this-baseline, ...: a load that rises or falls over the session favours neither
        for k in (("baseline", "this") if i % 2 == 0 else ("this", "baseline")):
            src = srcs[k]
            out = root / f"compare_{k}"
            shutil.rmtree(out, ignore_errors=True)
            env = dict(os.environ, PYTHONPATH=str(src))
            r = subprocess.run([sys.executable, "-c", _ONE_RUN, str(d), str(out), str(workers), json.dumps(options)], env=env,
                               check=True, capture_output=True, text=True)
            rows[k].append(json.loads(r.stdout.strip().splitlines()[-1]))
    med = {k: {m: statistics.median(x[m] for x in v) for m in v[0]} for k, v in rows.items()}
    best = {k: {m: min(x[m] for x in v) for m in v[0]} for k, v in rows.items()}
    return {"rev": rev, "runs": runs, "median": med, "min": best, "load_start": load0, "load_end": os.getloadavg()[0]}


def _bound_rows(sp) -> list[str]:
    """The honest bound of the run: its CPU split into the forked frame workers' (stage 1) and the
    main process's (the rest), and the wall time if every stage were perfectly parallel on this
    machine's cores."""
    cw, n = sp.get("cpu_workers_s", 0.0), sp.get("cores", 1)
    if cw <= 0:  # (no forked workers: threads)
        return [f"| floor on {n} cores, every stage perfectly parallel (CPU / {n}) | {sp['cpu_s'] / n:.2f} |"]
    cm = sp["cpu_s"] - cw
    return [f"| of it, the forked frame workers (reading, stripes, triangulation) | {cw:.2f} |",
            f"| of it, the main process (registration, rim check, integration, writing; stage 1's bookkeeping) | {cm:.2f} |",
            f"| floor on {n} cores, every stage perfectly parallel (CPU / {n}) | {sp['cpu_s'] / n:.2f} |",
            f"| bound with the main process's stages serial (workers' CPU / {n} + main CPU) | {cw / n + cm:.2f} |"]


def speed_section(sp) -> list[str]:
    t = sp["timing_s"]
    n = sp["n_frames"]
    L = [SPEED_HEADING, "", f"machine (at the end of the run): {sp['machine']}; load avg at the start "
         f"{sp['load_start']:.1f}", "",
         f"One {'small (smoke)' if sp['smoke'] else 'default'} scan (seed {sp['seed']}): {sp['views']} views, {n} frames "
         f"of {sp['image_size'][0]} x {sp['image_size'][1]} px, `reconstruct laser` from the "
         f"files with every output written, {sp['workers']} workers (forked processes on Linux); {sp['n_points']} points. Rerun alone: "
         + ("`.venv/bin/python benchmarks/laser.py --speed-only --smoke`." if sp["smoke"] else
            "`.venv/bin/python benchmarks/laser.py --speed-only --write benchmarks/results/laser.md"
            + (f" --compare-rev {sp['compare']['rev']}" if sp.get("compare") else "") + "`."), "",
         "| stage | s |", "|---|---|"]
    L += [f"| {label} | {t[k]:.2f} |" for k, label in SPEED_STAGES if k in t]
    total = sp["wall_s"]
    L += [f"| **total, files to files written**{'' if sp['smoke'] else ' (target 6 s)'} | **{total:.2f}** |",
          f"| CPU seconds of the process and its frame workers over the same run (all threads) | {sp['cpu_s']:.2f} |",
          *_bound_rows(sp),
          f"| baseline: reading the {n} frames alone ({sp['workers']} threads, cv2.imread) | {sp['read_s']:.2f} |",
          f"| ratio total / reading alone | {total / sp['read_s']:.1f} |",
          *([f"| the same, called with another thread of the process alive (stage 1 in worker threads): first / second call | {sp['hosted'][0]:.2f} / {sp['hosted'][1]:.2f} |"]
            if sp.get("hosted") else []),
          f"| stripe extraction alone (stripe-end model {'on' if END_MODEL else 'off'}, as the pipeline: its fits of 32 frames at once), one thread, CPU ms per frame (every 10th frame) | {sp['stripe_ms']:.2f} ms |",
          f"| triangulation alone, the same frames in one batch, CPU ms per frame | {sp['tri_ms']:.2f} ms |", ""]
    cmp = sp.get("compare")
    if cmp:
        b, t = cmp["median"]["baseline"], cmp["median"]["this"]
        bm, tm = cmp["min"]["baseline"], cmp["min"]["this"]
        L += [f"The same scan by `{cmp['rev']}` (baseline) and by this tree, one process each, alternating "
              f"(ABBA...), {cmp['runs']} runs each (load {cmp['load_start']:.1f} at the start, "
              f"{cmp['load_end']:.1f} at the end):", "",
              "| s | baseline median | this median | ratio | baseline min | this min | ratio |",
              "|---|---|---|---|---|---|---|"]
        names = [("wall_s", "wall, files to files written"), ("cpu_s", "CPU of the process and its frame workers"),
                 ("cpu_workers_s", "of it, the forked frame workers' (stage 1)")]
        names += [(k, label) for k, label in SPEED_STAGES if k in t]
        L += [f"| {label} | {b[k]:.2f} | {t[k]:.2f} | {t[k] / b[k]:.2f} | {bm[k]:.2f} | {tm[k]:.2f} | {tm[k] / bm[k]:.2f} |"
              for k, label in names if b.get(k) and bm.get(k)]
        L.append("")
    return L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=len(SCENES), help="the first N scenes of SCENES")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="only the scenes of these seeds (e.g. --seeds 4 5 11: three scans that are not refused, "
                         "a speed run of a few minutes)")
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--place-deg", type=float, default=3.0)
    ap.add_argument("--place-mm", type=float, default=5.0)
    ap.add_argument("--icp", default=PRODUCT_ICP,
                    help=f"the final refinement after the height-image alignment (default: the product's, {PRODUCT_ICP})")
    ap.add_argument("--compare-icp", default=None, help="also reconstruct every scan with this final ICP")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--reuse", action="store_true", help="Reuse scans already simulated in --out.")
    ap.add_argument("--write", type=Path, default=None, help="also write the report here (markdown)")
    ap.add_argument("--speed-only", action="store_true",
                    help="the speed section alone (one default scan); with --write it replaces that section of the file")
    ap.add_argument("--smoke", action="store_true",
                    help="with --speed-only: a small scan, printed only (a CI smoke run; no --write)")
    ap.add_argument("--compare-rev", default=None,
                    help="with --speed-only: also reconstruct the scan by this git revision's src/ and by this tree, "
                         "alternating (a baseline in the same session)")
    ap.add_argument("--compare-runs", type=int, default=3, help="runs of each with --compare-rev")
    ap.add_argument("--icp-compare", default=None, metavar="METHOD",
                    help="the ICP comparison alone: every scene's stage-1 points registered with --icp none and with "
                         "METHOD (rows appended to --out/icp_rows.jsonl; with --report-only, reported from it); with "
                         "--write it replaces only that section of the file")
    ap.add_argument("--graph-check", action="store_true",
                    help="the pose graph's consistency bound: every scene of SCENES and GRAPH_SCENES up to the rim "
                         "check (rows appended to --out/graph_rows.jsonl); with --write it replaces only that section")
    ap.add_argument("--report-only", action="store_true",
                    help="report the scenes already reconstructed into --out (rows.jsonl), run nothing")
    ap.add_argument("--before", type=Path, default=None, metavar="DIR",
                    help="a run of the same scans by another revision (its --out, rows.jsonl; e.g. `git archive REV "
                         "src | tar -x -C BASE` and PYTHONPATH=BASE/src): a per-view before / after table")
    args = ap.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="laser_bench_"))
    if args.compare_rev and not args.speed_only:
        ap.error("--compare-rev goes with --speed-only")
    if args.smoke and (not args.speed_only or args.write):
        ap.error("--smoke goes with --speed-only and without --write (it is not the benchmark's scan)")
    if args.speed_only:
        text = "\n".join(speed_section(speed(args, root)))
        print(text)
        if args.write:
            old = args.write.read_text() if args.write.is_file() else ""
            head = old.split("\n" + SPEED_HEADING)[0].rstrip("\n")
            args.write.parent.mkdir(parents=True, exist_ok=True)
            args.write.write_text((head + "\n\n" if head else "") + text + "\n")
        return
    scenes = SCENES[: args.scenes] if args.seeds is None else [sc for sc in SCENES if sc[1] in args.seeds]
    if args.seeds is not None and len(scenes) != len(set(args.seeds)) and not args.graph_check:
        ap.error(f"--seeds: unknown seed(s); the scenes' seeds are {', '.join(str(sc[1]) for sc in SCENES)}")
    if args.graph_check:
        graph_main(args, root)
        return
    if args.icp_compare:
        icp_main(args, root, scenes)
        return
    rows = []
    done = {}
    log = root / "rows.jsonl"
    if args.report_only and log.is_file():
        done = {r["seed"]: r for r in map(json.loads, log.read_text().splitlines())}
    for label, seed, kw in scenes:
        if args.report_only:
            if seed in done:
                rows.append(done[seed])
            continue
        rows.append(run_seed(seed, args, root, kw, label))
        with open(log, "a") as f:  # one line per scene as it finishes (a long run can be reported early)
            f.write(json.dumps(rows[-1], default=float) + "\n")
    L = [f"# fusedge reconstruct laser benchmark -- {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
         "", f"machine: {machine_line()}", ""]
    if len(rows) < len(scenes):
        L += [f"**{len(rows)} of the {len(scenes)} scenes** (the rest had not finished when this report was written: "
              f"--report-only)", ""]
    L += table(rows, args, args.icp)
    if args.before is not None:
        L += before_after(rows, args.before)
    if args.compare_icp and not args.report_only:
        rows2 = [run_seed(seed, args, root, kw, label, icp=args.compare_icp) for label, seed, kw in scenes]
        L += ["", f"## The same scans with the final ICP ({args.compare_icp}, trimmed)", ""]
        L += table(rows2, args, args.compare_icp)
        (root / "benchmark_icp.json").write_text(json.dumps(rows2, indent=1, default=float))
    text = "\n".join(L)
    print(text)
    (root / "benchmark.json").write_text(json.dumps(rows, indent=1, default=float))
    if args.write:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        old = args.write.read_text() if args.write.is_file() else ""
        # the ICP comparison (--icp-compare) and the speed section (--speed-only) stay
        kept = next(("\n" + h + old.split("\n" + h, 1)[1] for h in (GRAPH_HEADING, ICP_HEADING, SPEED_HEADING)
                     if "\n" + h in old), "")
        args.write.write_text(text + "\n" + kept)


def _view_cells(r) -> list:
    """Per view 1-3 of a row: 'deg / mm verdict', or the refusal (with the poses of the rerun
    with the tolerances 0 where known)."""
    if r["refused"] is not None:
        rr = r.get("refused_reg") or []
        return [f"{a:.3f} / {m:.3f} refused" for a, m in rr] or ["refused"] * 3
    return [f"{a:.3f} / {m:.3f} {v}" for (a, m), v in zip(r["reg"], r.get("view_verdicts", ["?"] * 3))]


def before_after(rows, before_dir: Path) -> list[str]:
    """``--before``: each view of the scans both runs have, before -> after, and both runs' counts."""
    log = before_dir / "rows.jsonl"
    if not log.is_file():
        return ["", f"(--before {before_dir}: no rows.jsonl)"]
    old = {r["seed"]: r for r in map(json.loads, log.read_text().splitlines())}
    both = [r for r in rows if r["seed"] in old]
    L = ["", f"Before ({before_dir}) -> after (this run), per view: rotation deg / translation mm, verdict:", "",
         "| scene | seed | view1 | view2 | view3 |", "|---|---|---|---|---|"]
    for r in both:
        cells = [f"{b} -> {a}" for b, a in zip(_view_cells(old[r["seed"]]), _view_cells(r))]
        L.append(f"| {r['label']} | {r['seed']} | " + " | ".join(cells) + " |")
    for name, rs in (("before", [old[r["seed"]] for r in both]), ("after", both)):
        c = verdict_counts(rs)
        L.append(f"\n{name}: scenes silently wrong {c['scenes']['silent']} of {len(rs)} (refused {c['scenes']['refused']}, "
                 f"{c['scenes']['false_refusal']} falsely); views: ok and right {c['views']['right']}, ok but wrong "
                 f"(silently wrong) {c['views']['silent']}, wrong and doubtful {c['views']['caught']}, doubtful but "
                 f"right {c['views']['false_alarm']}")
    return L


def icp_main(args, root: Path, scenes) -> None:
    """``--icp-compare``: see its help."""
    log = root / "icp_rows.jsonl"
    done = {r["seed"]: r for r in map(json.loads, log.read_text().splitlines())} if log.is_file() else {}
    rows = []
    for label, seed, kw in scenes:
        if args.report_only or seed in done:
            if seed in done:
                rows.append(done[seed])
            continue
        if not (root / f"seed{seed}" / "truth.json").is_file():
            simulate_laser_scan(root / f"seed{seed}", seed=seed, n_views=args.views, n_frames=args.frames,
                                place_deg=args.place_deg, place_mm=args.place_mm, **kw)
        rows.append(icp_compare_seed(seed, args, root, label, args.icp_compare))
        with open(log, "a") as f:
            f.write(json.dumps(rows[-1], default=float) + "\n")
    L = [ICP_HEADING, "",
         f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, machine: {machine_line()}", "",
         f"{len(rows)} scenes, each scan's stage-1 points (stripes, triangulation) registered twice: `--icp none` and "
         f"`--icp {args.icp_compare}` (trimmed) after the top-face alignment, then the rim check and the integration "
         "(`reconstruct_from_points`); pose errors against the simulator's truth (for a refused scan, those of the same "
         "registration with the rim check's tolerances 0). Run: `.venv/bin/python benchmarks/laser.py --icp-compare "
         f"{args.icp_compare} --out DIR [--reuse]`.", ""]
    L += icp_table(rows, args.icp_compare)
    text = "\n".join(L)
    print(text)
    if args.write:
        old = args.write.read_text() if args.write.is_file() else ""
        head, _, rest = old.partition("\n" + ICP_HEADING)
        tail = ("\n" + SPEED_HEADING + rest.split("\n" + SPEED_HEADING, 1)[1]) if "\n" + SPEED_HEADING in rest else ""
        if not rest and "\n" + SPEED_HEADING in head:
            head, tail = head.split("\n" + SPEED_HEADING, 1)[0], "\n" + SPEED_HEADING + head.split("\n" + SPEED_HEADING, 1)[1]
        args.write.write_text(head.rstrip("\n") + "\n\n" + text + "\n" + tail)


if __name__ == "__main__":
    main()
