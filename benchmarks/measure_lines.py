"""A boundary line's 2-D fit (`refine.refine_line`, issue 16) and the two-step Levenberg-Marquardt the lines and
the holes share (`refine._two_step_lm`), this tree against a baseline tree in the same process.

The calls are those `measure_part` makes on the 6 scenes of benchmarks/measure_speed.py (recorded while
measuring: the arguments of every `refine_line` and `_two_step_lm` call); each is replayed in this tree and in
the baseline, alternating, ``--repeats`` times (CPU and wall medians per call), and the answers compared
(refine_line: the fit, its edges, stats and choice, largest difference; the LM: p and sse bit for bit), and a
boundary's answers (offset, direction, stated u, verdict: how far each moved, in um / urad and as a share of its
stated u). Then
this tree's `refine_line` split by step (each step's own time; "rest" is refine_line's own code), so that a
slower line names its step.

    git archive <commit> src | tar -x -C /tmp/base      # the baseline tree
    .venv/bin/python benchmarks/measure_lines.py --baseline-src /tmp/base/src [--repeats 9]

Prints markdown tables (machine and date first) and writes benchmarks/results/measure_lines.md.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

import fusedge.measure.pipeline as pipeline
import fusedge.measure.refine as refine
from fusedge.io.calibration import camera_from_dict

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from measure import scene_setup  # benchmarks/measure.py: the benchmark's set-ups
from measure_speed import sim_scene  # benchmarks/measure_speed.py: its scenes (1600 x 1200, ~0.6 M points)

STEPS = ("_roi_edges", "_top_side_scores", "fit_line", "_two_step_top_offsets", "_image_direction", "_line_extent",
         "_saturated_fraction", "_edge_candidates")


def record(n_scenes: int = 6) -> tuple[list, list]:
    """``(lines, lms)``: ``(label, args, kwargs)`` of every refine_line and _two_step_lm call `measure_part`
    makes on the speed benchmark's first ``n_scenes`` scenes; a line's also ``budget``, the ``(args, kwargs)`` of
    the `_line_from_fit` call that followed it (or None)."""
    lines, lms = [], []
    orig_line, orig_lm, orig_budget = pipeline.refine_line, refine._two_step_lm, pipeline._line_from_fit
    label = [None]

    def rec_line(*a, **k):
        lines.append([label[0], a, k, None])
        return orig_line(*a, **k)

    def rec_budget(*a, **k):
        lines[-1][3] = (a, k)
        return orig_budget(*a, **k)

    def rec_lm(*a, **k):
        lms.append((label[0], copy.deepcopy(a), copy.deepcopy(k)))
        return orig_lm(*a, **k)

    pipeline.refine_line, refine._two_step_lm, pipeline._line_from_fit = rec_line, rec_lm, rec_budget
    try:
        for i in range(n_scenes):
            seed, kw = scene_setup(("table", "void", "back-lit")[i % 3], i // 3)
            label[0] = f"{seed} {kw.get('background', 'table')}{' back-lit' if kw.get('backlight') else ''} {kw['texture']}"
            s = sim_scene(seed, kw)
            pipeline.measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    finally:
        pipeline.refine_line, refine._two_step_lm, pipeline._line_from_fit = orig_line, orig_lm, orig_budget
    return [tuple(c) for c in lines], lms


def _numbers(x, key="") -> dict:
    """Every number of a result (dataclasses, dicts, lists, arrays) by its path."""
    if hasattr(x, "__dataclass_fields__"):
        return {k: v for f in x.__dataclass_fields__ for k, v in _numbers(getattr(x, f), f"{key}.{f}").items()}
    if isinstance(x, dict):
        return {k: v for f, y in x.items() for k, v in _numbers(y, f"{key}.{f}").items()}
    if isinstance(x, (list, tuple)):
        return {k: v for i, y in enumerate(x) for k, v in _numbers(y, f"{key}[{i}]").items()}
    return {key: x}


def largest_difference(a, b) -> float:
    """The largest absolute difference between two results' numbers (inf where their structure or a
    non-number differs)."""
    na, nb = _numbers(a), _numbers(b)
    if set(na) != set(nb):
        return float("inf")
    worst = 0.0
    for k, u in na.items():
        v = nb[k]
        if isinstance(u, (np.ndarray, float, int, np.floating, np.integer)) and not isinstance(u, bool):
            u, v = np.asarray(u, float), np.asarray(v, float)
            if u.shape != v.shape or not np.array_equal(np.isnan(u), np.isnan(v)):
                return float("inf")
            if u.size:
                worst = max(worst, float(np.nanmax(np.abs(u - v), initial=0.0)))
        elif u != v:
            return float("inf")
    return worst


MOVE_UM_MAX, MOVE_U_MAX = 0.05e-3, 0.05  # the gate on moved answers: 0.05 um (mm here) and 5 % of the stated u


def line_deltas(ln_new, ln_base) -> dict:
    """How far a boundary's answers moved between two trees' `Line`s: its offset along the baseline's normal at
    the baseline's point (um) and its direction (urad), each also as a share of the baseline's stated u, the
    stated u_offset itself (um), and whether the verdict is the same."""
    d = np.asarray(ln_base.direction_ab, float)
    n = np.array([-d[1], d[0]])
    off = abs(float((np.asarray(ln_new.point_ab_mm) - np.asarray(ln_base.point_ab_mm)) @ n)) * 1e3
    dn = np.asarray(ln_new.direction_ab, float)
    ang = abs(float(np.arctan2(dn[0] * d[1] - dn[1] * d[0], dn @ d)))
    ang = min(ang, np.pi - ang)  # (a direction and its opposite are one line)
    uo, ua = ln_base.u_offset_mm, ln_base.u_angle_rad
    return {"offset_um": off, "offset_u": off / (1e3 * uo) if uo else float("inf"), "angle_urad": 1e6 * ang,
            "angle_u": ang / ua if ua else float("inf"), "u_um": 1e3 * uo if uo else float("nan"),
            "du_um": abs(ln_new.u_offset_mm - uo) * 1e3 if uo else float("nan"),
            "verdict_same": ln_new.verdict == ln_base.verdict}


def alternate(fn_new, fn_base, a, k, repeats: int):
    """Medians (ms) of CPU and wall time of both functions on one call, alternating, and their last answers."""
    t = {"cpu": ([], []), "wall": ([], [])}
    out = [None, None]
    for r in range(repeats):
        for which in ((0, 1) if r % 2 == 0 else (1, 0)):
            fn = (fn_new, fn_base)[which]
            w0, c0 = time.perf_counter(), time.process_time()
            out[which] = fn(*a, **k)
            t["cpu"][which].append(time.process_time() - c0)
            t["wall"][which].append(time.perf_counter() - w0)
    return {m: (1e3 * np.median(v[0]), 1e3 * np.median(v[1])) for m, v in t.items()}, out


def step_split(calls: list, repeats: int) -> list:
    """This tree's refine_line by step: per call, each step's median CPU ms (its own calls summed) and the rest."""
    acc = {}
    saved = {n: getattr(refine, n) for n in STEPS}

    def wrap(n, f):
        def g(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[n] = acc.get(n, 0.0) + time.process_time() - c0
        return g

    rows = []
    try:
        for n, f in saved.items():
            setattr(refine, n, wrap(n, f))
        for label, a, k, _ in calls:
            per = {n: [] for n in STEPS + ("total",)}
            for _ in range(repeats):
                acc.clear()
                c0 = time.process_time()
                refine.refine_line(*a, **k)
                per["total"].append(time.process_time() - c0)
                for n in STEPS:
                    per[n].append(acc.get(n, 0.0))
            med = {n: 1e3 * float(np.median(v)) for n, v in per.items()}
            med["rest"] = max(med["total"] - sum(med[n] for n in STEPS), 0.0)
            rows.append((label, med))
    finally:
        for n, f in saved.items():
            setattr(refine, n, f)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", type=Path, required=True, help="another tree's src folder (the baseline)")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "measure_lines.md"))
    a = ap.parse_args(argv)
    from fuse import load_baseline  # benchmarks/fuse.py: a tree as package fusedge_baseline

    load_baseline(a.baseline_src.resolve(), Path(tempfile.mkdtemp()))
    from fusedge_baseline.measure import pipeline as base_pipeline
    from fusedge_baseline.measure import refine as base

    t0 = time.perf_counter()
    lines_calls, lm_calls = record()
    out = ["# A boundary line's 2-D fit: this tree against a baseline, same process", "",
           f"machine: {machine_line()}; {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC", "",
           f"baseline: `{a.baseline_src}`; the calls `measure_part` makes on the 6 scenes of "
           f"benchmarks/measure_speed.py, each replayed {a.repeats} times alternating with the baseline (medians). "
           "Under load compare the ratios, not the times.", "",
           "| scene | call | this CPU ms | baseline CPU ms | ratio | this wall ms | baseline wall ms | ratio | "
           "largest difference |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    sums = {}
    moved = []  # (scene, answers: this tree's boundary against the baseline's, from their budgets)
    for what, calls, fn_new, fn_base in (("refine_line", lines_calls, refine.refine_line, base.refine_line),
                                         ("_two_step_lm", lm_calls, refine._two_step_lm, base._two_step_lm)):
        for label, args, kw, *budget in calls:
            t, (new, old) = alternate(fn_new, fn_base, args, kw, a.repeats)
            if what == "refine_line" and budget[0] is not None:
                ba, bk = budget[0]
                moved.append((label, line_deltas(pipeline._line_from_fit(new, *ba[1:], **bk),
                                                 base_pipeline._line_from_fit(old, *ba[1:], **bk))))
            if what == "_two_step_lm":
                diff = "bit for bit" if all(np.array_equal(x, y) for x, y in zip(new, old)) else "differs"
            else:
                d = largest_difference(new, old)
                diff = "identical" if d == 0 else f"{d:.1e}"
            s = sums.setdefault(what, [0.0, 0.0, 0])
            s[0], s[1], s[2] = s[0] + t["cpu"][0], s[1] + t["cpu"][1], s[2] + (diff in ("identical", "bit for bit"))
            out.append(f"| {label} | {what} | {t['cpu'][0]:.2f} | {t['cpu'][1]:.2f} | {t['cpu'][0] / t['cpu'][1]:.3f} | "
                       f"{t['wall'][0]:.2f} | {t['wall'][1]:.2f} | {t['wall'][0] / t['wall'][1]:.3f} | {diff} |")
            print(out[-1], file=sys.stderr, flush=True)
    out += [""] + [f"- {w}: {n} calls, CPU summed {s[0]:.1f} ms against {s[1]:.1f} ms ({s[0] / s[1]:.3f}); "
                   f"{s[2]} of {n} the same answer" for w, s, n in ((w, s, len(lines_calls if w == 'refine_line' else lm_calls))
                                                                    for w, s in sums.items())]
    out += ["", "The answers, this tree's boundary (`_line_from_fit`) against the baseline's: how far each moved (the offset "
            "along the baseline's normal at its point, in um, and the direction, in urad), as a share of the baseline's "
            f"stated uncertainty u (a change that moves numbers is kept only under {1e3 * MOVE_UM_MAX:.2f} um and "
            f"{100 * MOVE_U_MAX:.0f} % of u, whichever is smaller); the stated u's own move; the verdict.", "",
            "| scene | offset moved um (share of u) | direction moved urad (share of u) | u_offset um: moved | verdict |",
            "|---|---:|---:|---:|---|"]
    for label, m in moved:
        out.append(f"| {label} | {m['offset_um']:.2g} ({100 * m['offset_u']:.2f} %) | {m['angle_urad']:.2g} "
                   f"({100 * m['angle_u']:.2f} %) | {m['u_um']:.3f}: {m['du_um']:.2g} | "
                   f"{'same' if m['verdict_same'] else 'CHANGED'} |")
    if moved:
        worst, worst_u = max(m["offset_um"] for _, m in moved), max(max(m["offset_u"], m["angle_u"]) for _, m in moved)
        same = all(m["verdict_same"] for _, m in moved)
        ok = worst <= 1e3 * MOVE_UM_MAX and worst_u <= MOVE_U_MAX and same
        out += ["", f"- largest offset move {worst:.2g} um, largest share of u {100 * worst_u:.2f} %; verdicts "
                f"{'all the same' if same else 'CHANGED'}: {'within' if ok else 'BEYOND'} the gate"]
    out += ["", "This tree's refine_line by step (median CPU ms of each step's own time per call; `fit_line` the three "
            "robust fits; `_two_step_top_offsets` the narrow side-face strip's profile fit, where the side face is "
            "1 - 6 px wide):", "",
            "| scene | " + " | ".join(s.lstrip("_") for s in STEPS) + " | rest | total |",
            "|---|" + "---:|" * (len(STEPS) + 2)]
    for label, med in step_split(lines_calls, a.repeats):
        out.append(f"| {label} | " + " | ".join(f"{med[n]:.2f}" for n in STEPS + ("rest", "total")) + " |")
    out += ["", f"benchmark wall time {time.perf_counter() - t0:.0f} s"]
    path = Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")
    print(path.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
