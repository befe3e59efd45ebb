"""A hole's 2-D fit (`refine.refine_hole`, issue 16), this tree against a baseline tree in the same process.

The calls are those `measure_part` makes on the 6 scenes of benchmarks/measure_speed.py (recorded while
measuring: the arguments of every `refine_hole` call); each is replayed in this tree and in the baseline,
alternating, ``--repeats`` times (CPU and wall medians per call), and the answers compared (the fit, its
edges, stats and choice: the largest difference, "identical" where every number is the same) and the hole's
answers (diameter, centre, stated u, verdict: how far each moved, in um and as a share of its stated u). Then this
tree's `refine_hole` split by step (each step's own time; "rest" is refine_hole's own code), so that a
slower hole names its step. The per-hole sub-target of benchmarks/measure_speed.py (`HOLE_MS`) is the
feature's share of the 2-D stage: this fit plus the hole's budget (`pipeline._hole_from_fit`, timed here too).

    git archive <commit> src | tar -x -C /tmp/base      # the baseline tree
    .venv/bin/python benchmarks/measure_holes.py --baseline-src /tmp/base/src [--repeats 9]

Prints markdown tables (machine and date first) and writes benchmarks/results/measure_holes.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

import fusedge.measure.pipeline as pipeline
import fusedge.measure.refine as refine
import fusedge.measure.rim_parallax as rim_parallax
from fusedge.io.calibration import camera_from_dict

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from measure import scene_setup  # benchmarks/measure.py: the benchmark's set-ups
from measure_lines import MOVE_U_MAX, MOVE_UM_MAX, alternate, largest_difference  # the line replay's timing, comparison, gate
from measure_speed import sim_scene  # benchmarks/measure_speed.py: its scenes (1600 x 1200, ~0.6 M points)

# (module, name) of the steps timed on their own
STEPS = ((refine, "_roi_edges"), (refine, "_ransac_rim"), (refine, "_fit_rim_window"),
         (refine, "_wall_rim_thickness"), (refine, "_rim_wall_profile"), (refine, "_rim_wall_correction"),
         (rim_parallax, "top_rim_outside"), (rim_parallax, "dark_wall_pull"), (refine, "_saturated_fraction"))


def record(n_scenes: int = 6) -> list:
    """``(label, args, kwargs, budget)`` of every refine_hole call `measure_part` makes on the speed benchmark's
    first ``n_scenes`` scenes; ``budget``: ``(args, kwargs)`` of the `_hole_from_fit` call that followed it, or None."""
    calls = []
    orig_hole, orig_budget = pipeline.refine_hole, pipeline._hole_from_fit
    label = [None]

    def rec_hole(*a, **k):
        calls.append([f"{label[0]} H{sum(1 for c in calls if c[0].startswith(label[0]))}", a, k, None])
        return orig_hole(*a, **k)

    def rec_budget(*a, **k):
        calls[-1][3] = (a, k)
        return orig_budget(*a, **k)

    pipeline.refine_hole, pipeline._hole_from_fit = rec_hole, rec_budget
    try:
        for i in range(n_scenes):
            seed, kw = scene_setup(("table", "void", "back-lit")[i % 3], i // 3)
            label[0] = f"{seed} {kw.get('background', 'table')}{' back-lit' if kw.get('backlight') else ''} {kw['texture']}"
            s = sim_scene(seed, kw)
            pipeline.measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    finally:
        pipeline.refine_hole, pipeline._hole_from_fit = orig_hole, orig_budget
    return [tuple(c) for c in calls]


def step_split(calls: list, repeats: int) -> list:
    """This tree's refine_hole by step: per call, each step's median CPU ms (its own calls summed) and the rest."""
    acc = {}
    saved = {(m, n): getattr(m, n) for m, n in STEPS}

    def wrap(n, f):
        def g(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[n] = acc.get(n, 0.0) + time.process_time() - c0
        return g

    names = [n for _, n in STEPS]
    rows = []
    try:
        for (m, n), f in saved.items():
            setattr(m, n, wrap(n, f))
        for label, a, k, _ in calls:
            per = {n: [] for n in names + ["total"]}
            for _ in range(repeats):
                acc.clear()
                c0 = time.process_time()
                try:
                    refine.refine_hole(*a, **k)
                except refine.EstimationError:
                    pass
                per["total"].append(time.process_time() - c0)
                for n in names:
                    per[n].append(acc.get(n, 0.0))
            med = {n: 1e3 * float(np.median(v)) for n, v in per.items()}
            med["rest"] = max(med["total"] - sum(med[n] for n in names), 0.0)
            rows.append((label, med))
    finally:
        for (m, n), f in saved.items():
            setattr(m, n, f)
    return rows


def answer_deltas(h_new, h_base) -> dict:
    """How far a hole's answers moved between two trees' `Hole`s: diameter and centre (um, and as a share of
    the baseline's stated u), the stated u_diameter itself (um), and whether the verdict is the same."""
    dd = abs(h_new.diameter_mm - h_base.diameter_mm) * 1e3
    dc = float(np.hypot(*(np.asarray(h_new.center_ab_mm) - np.asarray(h_base.center_ab_mm)))) * 1e3
    ud, uc = h_base.u_diameter_mm, h_base.u_center_mm
    return {"diameter_um": dd, "diameter_u": dd / (1e3 * ud) if ud else float("inf"),
            "center_um": dc, "center_u": dc / (1e3 * uc) if uc else float("inf"),
            "u_um": 1e3 * ud if ud else float("nan"),
            "du_um": abs(h_new.u_diameter_mm - ud) * 1e3 if ud else float("nan"),
            "verdict_same": h_new.verdict == h_base.verdict}


def _or_error(fn):
    """``fn``'s answer, or its EstimationError's message (a refusal is an answer too)."""
    def g(*a, **k):
        try:
            return fn(*a, **k)
        except Exception as err:  # noqa: BLE001 (the baseline's EstimationError is another class)
            if type(err).__name__ != "EstimationError":
                raise
            return f"EstimationError: {err}"
    return g


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", type=Path, required=True, help="another tree's src folder (the baseline)")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "measure_holes.md"))
    a = ap.parse_args(argv)
    from fuse import load_baseline  # benchmarks/fuse.py: a tree as package fusedge_baseline

    load_baseline(a.baseline_src.resolve(), Path(tempfile.mkdtemp()))
    from fusedge_baseline.measure import pipeline as base_pipeline
    from fusedge_baseline.measure import refine as base

    t0 = time.perf_counter()
    calls = record()
    out = ["# A hole's 2-D fit: this tree against a baseline, same process", "",
           f"machine: {machine_line()}; {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC", "",
           f"baseline: `{a.baseline_src}`; the refine_hole calls `measure_part` makes on the 6 scenes of "
           f"benchmarks/measure_speed.py, each replayed {a.repeats} times alternating with the baseline (medians; "
           "`budget` the hole's `_hole_from_fit` after it). Under load compare the ratios, not the times.", "",
           "| scene | hole | this CPU ms | baseline CPU ms | ratio | this wall ms | baseline wall ms | ratio | "
           "budget CPU ms (this / baseline) | largest difference |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    tot = [0.0, 0.0, 0]
    new_fn, base_fn = _or_error(refine.refine_hole), _or_error(base.refine_hole)
    moved = []  # (scene, hole, answers: this tree's hole against the baseline's, from their budgets)
    for label, args, kw, budget in calls:
        t, (new, old) = alternate(new_fn, base_fn, args, kw, a.repeats)
        d = largest_difference(new, old) if not isinstance(new, str) else (0.0 if new == old else float("inf"))
        diff = "identical" if d == 0 else f"{d:.1e}"
        bud = ""
        scene, hole = label.rsplit(" ", 1)
        if budget is not None and not isinstance(new, str) and not isinstance(old, str):
            bt, holes = [], []
            for fn, ref in ((pipeline._hole_from_fit, new), (base_pipeline._hole_from_fit, old)):
                c = []
                for _ in range(a.repeats):
                    c0 = time.process_time()
                    h = fn(ref, *budget[0][1:], **budget[1])
                    c.append(time.process_time() - c0)
                bt.append(1e3 * float(np.median(c)))
                holes.append(h)
            bud = f"{bt[0]:.2f} / {bt[1]:.2f}"
            moved.append((scene, hole, answer_deltas(*holes)))
        tot[0], tot[1], tot[2] = tot[0] + t["cpu"][0], tot[1] + t["cpu"][1], tot[2] + (d == 0)
        out.append(f"| {scene} | {hole} | {t['cpu'][0]:.2f} | {t['cpu'][1]:.2f} | {t['cpu'][0] / t['cpu'][1]:.3f} | "
                   f"{t['wall'][0]:.2f} | {t['wall'][1]:.2f} | {t['wall'][0] / t['wall'][1]:.3f} | {bud} | {diff} |")
        print(out[-1], file=sys.stderr, flush=True)
    out += ["", f"- refine_hole: {len(calls)} calls, CPU summed {tot[0]:.1f} ms against {tot[1]:.1f} ms "
            f"({tot[0] / tot[1]:.3f}); {tot[2]} of {len(calls)} the same answer"]
    out += ["", "The answers, this tree's hole (`_hole_from_fit`) against the baseline's: how far each moved, in um and "
            "as a share of the baseline's stated uncertainty u (a change that moves numbers is kept only under "
            f"{1e3 * MOVE_UM_MAX:.2f} um and {100 * MOVE_U_MAX:.0f} % of u, whichever is smaller); the stated u's own "
            "move; the verdict.", "",
            "| scene | hole | diameter moved um (share of u) | centre moved um (share of u) | u_diameter um: moved | "
            "verdict |", "|---|---|---:|---:|---:|---|"]
    for scene, hole, m in moved:
        out.append(f"| {scene} | {hole} | {m['diameter_um']:.2g} ({100 * m['diameter_u']:.2f} %) | "
                   f"{m['center_um']:.2g} ({100 * m['center_u']:.2f} %) | {m['u_um']:.3f}: {m['du_um']:.2g} | "
                   f"{'same' if m['verdict_same'] else 'CHANGED'} |")
    if moved:
        worst = max(max(m["diameter_um"], m["center_um"]) for _, _, m in moved)
        worst_u = max(max(m["diameter_u"], m["center_u"]) for _, _, m in moved)
        ok = worst <= 1e3 * MOVE_UM_MAX and worst_u <= MOVE_U_MAX and all(m["verdict_same"] for _, _, m in moved)
        out += ["", f"- largest move {worst:.2g} um ({100 * worst_u:.2f} % of u); verdicts "
                f"{'all the same' if all(m['verdict_same'] for _, _, m in moved) else 'CHANGED'}: "
                f"{'within' if ok else 'BEYOND'} the gate"]
    names = [n for _, n in STEPS]
    out += ["", "This tree's refine_hole by step (median CPU ms of each step's own time per call):", "",
            "| scene | " + " | ".join(n.lstrip("_") for n in names) + " | rest | total |",
            "|---|" + "---:|" * (len(names) + 2)]
    for label, med in step_split(calls, a.repeats):
        out.append(f"| {label} | " + " | ".join(f"{med[n]:.2f}" for n in names + ["rest", "total"]) + " |")
    out += ["", f"benchmark wall time {time.perf_counter() - t0:.0f} s"]
    path = Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")
    print(path.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
