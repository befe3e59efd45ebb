"""Speed and answers of the narrow side-face strip fit (`refine._two_step_top_offset`, issue 10) against a
baseline tree, in the same process.

The calls are those `measure_part` makes on the scenes whose boundary shows a side-face strip of 1 - 6 px
(recorded while measuring); each call is timed in this tree and in the baseline (alternating, median of
``--repeats``), and both answers are compared with an independent minimiser of the same least-squares
problem (SciPy Nelder-Mead on (x, blur), the levels by linear least squares, from this tree's answer).

    git archive <commit> src | tar -x -C /tmp/base      # the baseline tree
    .venv/bin/python benchmarks/measure_narrow_strip.py --baseline-src /tmp/base/src [--repeats 7]

Prints a markdown table (machine and date first) and writes benchmarks/results/measure_narrow_strip.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

import fusedge.measure.refine as refine
from fusedge.io.calibration import camera_from_dict
from fusedge.measure.pipeline import measure_part
from fusedge.sim.plate import simulate_plate

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from measure import scene_setup  # benchmarks/measure.py: the benchmark's scenes

# (label, seed, simulate_plate keywords): the 1600 x 1200 benchmark scenes whose strip the fit reads,
# and the 800 x 600 test scene (3.9 px strip) in two set-ups
SCENES = [(f"{g} {scene_setup(g, k)[0]}", scene_setup(g, k)[0], dict(scene_setup(g, k)[1], image_size=(1600, 1200)))
          for g, k in (("void", 0), ("table", 7), ("table", 13), ("table", 18), ("back-lit", 1))]
SCENES += [("table 626 plain 800x600", 626, dict(texture="plain", image_size=(800, 600), side_face="visible")),
           ("back-lit 626 shiny 800x600", 626, dict(texture="shiny", backlight=True, image_size=(800, 600),
                                                    side_face="visible"))]


def record_calls(seed: int, kw: dict) -> list:
    """The (args, kwargs) of every `_two_step_top_offset` call `measure_part` makes on one scene (where
    refine_line fits both halves at once, `_two_step_top_offsets`: one call per half, as the
    one-point function takes it)."""
    name = "_two_step_top_offsets" if hasattr(refine, "_two_step_top_offsets") else "_two_step_top_offset"
    calls, orig = [], getattr(refine, name)

    def rec(*a, **k):
        if name == "_two_step_top_offset":
            calls.append((a, k))
        else:
            image, cam, frame, points, d_ab, toward, length, strips, scale = a
            calls.extend(((image, cam, frame, p_, d_ab, toward, length, w_, scale), k) for p_, w_ in zip(points, strips))
        return orig(*a, **k)

    s = simulate_plate(seed, **kw)
    setattr(refine, name, rec)
    try:
        measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    finally:
        setattr(refine, name, orig)
    return calls


def oracle_offset_mm(args, answer: dict) -> float:
    """The least-squares minimum by SciPy's Nelder-Mead on (x, blur), started at ``answer``: the same profile
    as the tree samples (its own sampling step, recomputed here with the answer's levels left free)."""
    from scipy.optimize import minimize

    image, cam, frame, point_ab, dir_ab, toward_ab, length_mm, strip_mm, scale = args
    P0, D, N = (np.asarray(v, float) for v in (point_ab, dir_ab, toward_ab))
    reach = strip_mm + 6 * scale
    o = np.arange(-reach, reach + 1e-12, 0.25 * scale)
    t = np.linspace(-0.45 * length_mm, 0.45 * length_mm, 240)
    ab = P0 + t[:, None, None] * D + o[None, :, None] * N
    uv = refine._project_ab(cam, frame, ab.reshape(-1, 2))
    H, W = image.shape[:2]
    inside = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    rows = inside.reshape(len(t), len(o)).all(axis=1)
    img = np.pad(image.astype(np.float64), ((0, 1), (0, 1)), mode="edge")
    uv = uv.reshape(len(t), len(o), 2)[rows].reshape(-1, 2)
    x, y = uv[:, 0], uv[:, 1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    v = ((img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx) * (1 - fy)
         + (img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx) * fy)
    prof = v.reshape(-1, len(o)).mean(axis=0)
    from scipy.special import ndtr

    def sse(p):
        xx, ss = p
        if ss <= 0:
            return np.inf
        A = np.column_stack([np.ones_like(o), ndtr((o - xx + strip_mm) / ss), ndtr((o - xx) / ss)])
        coef, *_ = np.linalg.lstsq(A, prof, rcond=None)
        r = A @ coef - prof
        return float(r @ r)

    p0 = [answer["offset_mm"], answer["blur_px"] * scale]
    res = minimize(sse, p0, method="Nelder-Mead", options={"xatol": 1e-8 * scale, "fatol": 1e-12, "maxiter": 4000})
    return float(res.x[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline-src", type=Path, required=True, help="another tree's src folder (the baseline)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "measure_narrow_strip.md"))
    a = ap.parse_args(argv)
    from fuse import load_baseline  # benchmarks/fuse.py: a tree as package fusedge_baseline

    load_baseline(a.baseline_src, Path(tempfile.mkdtemp()))
    from fusedge_baseline.measure import refine as base

    t0 = time.perf_counter()
    lines = ["# Narrow side-face strip fit: this tree against a baseline, same process", "",
             f"machine: {machine_line()}; {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC", "",
             f"baseline: `{a.baseline_src}`; median of {a.repeats} alternating calls each. Offsets in um from "
             "the call's point (toward the part); 'minimum': SciPy Nelder-Mead on the same least-squares problem.", "",
             "| scene | call | strip px | baseline ms | this ms | ratio | baseline offset um | this offset um | "
             "this - baseline um | this - minimum um | baseline - minimum um |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    diffs, ratios, t_new_all = [], [], []
    for label, seed, kw in SCENES:
        for i, (args, kwargs) in enumerate(record_calls(seed, kw)):
            tn, tb = [], []
            for r in range(a.repeats):
                for which in ((0, 1) if r % 2 == 0 else (1, 0)):
                    fn = refine._two_step_top_offset if which == 0 else base._two_step_top_offset
                    c = time.perf_counter()
                    out = fn(*args, **kwargs)
                    (tn if which == 0 else tb).append(time.perf_counter() - c)
                    if which == 0:
                        new = out
                    else:
                        old = out
            scale, strip = args[8], args[7]
            ref = oracle_offset_mm(args, new)
            mn, mb = 1e3 * np.median(tn), 1e3 * np.median(tb)
            diffs.append(1e3 * (new["offset_mm"] - old["offset_mm"]))
            ratios.append(mn / mb)
            t_new_all.append(mn)
            lines.append(f"| {label} | {i} | {strip / scale:.2f} | {mb:.1f} | {mn:.1f} | {mn / mb:.3f} | "
                         f"{1e3 * old['offset_mm']:+.3f} | {1e3 * new['offset_mm']:+.3f} | {diffs[-1]:+.3f} | "
                         f"{1e3 * (new['offset_mm'] - ref):+.4f} | {1e3 * (old['offset_mm'] - ref):+.4f} |")
            print(lines[-1], file=sys.stderr, flush=True)
    lines += ["", f"{len(diffs)} calls: this tree's median {np.median(t_new_all):.1f} ms per call (max "
              f"{max(t_new_all):.1f}), median ratio to the baseline {np.median(ratios):.3f}; largest |this - baseline| "
              f"{max(abs(d) for d in diffs):.3f} um.", "", f"benchmark wall time {time.perf_counter() - t0:.0f} s"]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print(out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
