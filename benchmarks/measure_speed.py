"""Line speed of `fusedge measure` (issue 16): the API call in fused mode, against a baseline in the same run.

Scenes: `sim plate` at 1600 x 1200 px with a 0.5 - 0.7 M-point cloud (the cloud pitch set for ~0.6 M
points), the set-ups of benchmarks/measure.py (table, void, back-lit). Per scene, interleaved
``--repeats`` times in this process: ``measure_part`` (fused mode, no process start, no file I/O) and
the baseline, OpenCV ``HoughCircles(HOUGH_GRADIENT_ALT)`` on the same image (Gaussian sigma 1.5 px,
the radius range of the measure config's hole diameters, as the 2d mode's whole-image search needs).
Reported: median wall time and its ratio to the baseline, the per-stage and per-step profile (so a
regression names its stage), the overlay (drawing and PNG writing, separately), the silently-wrong count
against the truth, and the scaling of the time with the cloud size (0.1, 0.5, 1, 2 M points) and the
image size (1, 2, 5 MP, same field of view) as a table and a plot; the 3-D floor (the least the 3-D
stages must do on the cloud, what they do, against the baseline on the same image). With ``--workers N``
every scene is also timed with N worker processes taking a share of its holes
(``fusedge.measure.workers``), the runs alternating with those without them.

    .venv/bin/python benchmarks/measure_speed.py [--scenes 6] [--repeats 5] [--no-scaling] [--workers 1]
    .venv/bin/python benchmarks/measure_speed.py --smoke     # CI: one small scene, prints the profile

Writes benchmarks/results/measure_speed.md and measure_speed.png (not with --smoke, which writes
nothing and asserts nothing about time: the machine it runs on is unknown).
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fusedge.io.calibration import camera_from_dict
from fusedge.measure import workers
from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part
from fusedge.sim.plate import simulate_plate

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from measure import WRONG_MM, scene_setup, score  # the measure benchmark's set-ups and scoring

RESULTS = Path(__file__).resolve().parent / "results"
TARGET_MS, TARGET_RATIO, STAGE_MS, OVERLAY_MS, FEATURE_MS = 120.0, 1.0, 40.0, 30.0, 25.0
HOLE_MS, LINE_MS = 9.0, 10.0  # each hole's / boundary's share of edges2d_fit (4 features within STAGE_MS)
STAGES = ("preprocess", "edges3d", "edges2d_fit")


def sim_scene(seed: int, kw: dict, size=(1600, 1200), n_points: float | None = 0.6e6, mm_per_px=None):
    """A plate scene whose cloud has about ``n_points`` points (None: the simulator's own pitch)."""
    extra = {} if mm_per_px is None else {"mm_per_px": mm_per_px}
    s = simulate_plate(seed, image_size=tuple(size), **kw, **extra)
    if n_points is None:
        return s
    pitch = s.truth["params"]["cloud"]["cloud_pitch_mm"] * np.sqrt(len(s.cloud_mm) / n_points)
    return simulate_plate(seed, image_size=tuple(size), **kw, **extra, cloud_pitch_mm=pitch,
                          max_cloud_points=int(4 * n_points))


def hough_baseline(image: np.ndarray, mm_per_px: float, cfg: MeasureConfig):
    """The conventional whole-image circle search the measurement is compared with."""
    blur = cv2.GaussianBlur(image, (0, 0), 1.5)
    rmin = max(int(cfg.min_hole_diameter_mm / 2 / mm_per_px), 3)
    rmax = int(cfg.max_hole_diameter_mm / 2 / mm_per_px)
    return cv2.HoughCircles(blur, cv2.HOUGH_GRADIENT_ALT, dp=1.5, minDist=2 * rmin, param1=300, param2=0.9,
                            minRadius=rmin, maxRadius=rmax)


def load_code_baseline(src: Path):
    """Another fusedge source tree's ``(measure_part, camera_from_dict)``, importable next to this one
    (the package copied as ``fusedge_baseline``, as benchmarks/fuse.py does for its baseline)."""
    from fuse import load_baseline  # benchmarks/fuse.py

    load_baseline(src, Path(tempfile.mkdtemp()))
    from fusedge_baseline.io.calibration import camera_from_dict as base_camera
    from fusedge_baseline.measure.pipeline import measure_part as base_measure

    return base_measure, base_camera


def time_scene(s, repeats: int, *, baseline: bool = True, overlay: bool = True, code_baseline=None) -> dict:
    """Interleaved timings of one scene (ms): measurement wall/CPU, baseline, profile, overlay; with
    ``code_baseline`` (:func:`load_code_baseline`) also that code's measurement, alternating with this one."""
    from fusedge.io import write_image
    from fusedge.report.overlay import draw_overlay

    cam = camera_from_dict(s.calib)
    cfg = MeasureConfig()
    image = s.image
    measure_part(image, s.cloud_mm, cam)  # warm caches and lazy imports
    if baseline:
        hough_baseline(image, s.truth["mm_per_px"], cfg)
    out = {"wall": [], "cpu": [], "hough": [], "profile": [], "features": [], "stages": [], "draw": [], "png": [],
           "base_wall": [], "base_cpu": [], "base_stages": [], "base_profile": [], "base_features": [],
           "w_wall": [], "w_cpu": [], "w_stages": [], "w_features": []}
    if code_baseline is not None:
        base_measure, base_cam = code_baseline[0], code_baseline[1](s.calib)
        base_measure(image, s.cloud_mm, base_cam)
    m = None
    for i in range(repeats):
        if code_baseline is not None and i % 2 == 0:  # before this code on even runs, after it on odd ones
            out = _time_base(out, base_measure, image, s.cloud_mm, base_cam)
        if baseline:
            t0 = time.perf_counter()
            hough_baseline(image, s.truth["mm_per_px"], cfg)
            out["hough"].append(1e3 * (time.perf_counter() - t0))
        shared = workers.running() > 0  # (with --workers: runs with them too, alternating with those without)
        if shared and i % 2 == 1:
            out = _time_shared(out, image, s.cloud_mm, cam)
        t0, c0 = time.perf_counter(), time.process_time()
        with workers.suspended():
            m = measure_part(image, s.cloud_mm, cam)
        out["wall"].append(1e3 * (time.perf_counter() - t0))
        out["cpu"].append(1e3 * (time.process_time() - c0))
        out["profile"].append(m.profile_ms)
        out["features"].append(m.feature_ms)
        out["stages"].append({k: m.timing_ms.get(k, 0.0) for k in STAGES})
        if shared and i % 2 == 0:
            out = _time_shared(out, image, s.cloud_mm, cam)
        if code_baseline is not None and i % 2 == 1:
            out = _time_base(out, base_measure, image, s.cloud_mm, base_cam)
    if overlay:
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(max(1, repeats // 2)):
                t0 = time.perf_counter()
                ov = draw_overlay(image, m, cam, m.plane["normal"], m.plane["d_mm"])
                t1 = time.perf_counter()
                write_image(Path(tmp) / "overlay.png", ov[:, :, ::-1], compression="fast")
                out["draw"].append(1e3 * (t1 - t0))
                out["png"].append(1e3 * (time.perf_counter() - t1))
                out["png_bytes"] = (Path(tmp) / "overlay.png").stat().st_size
        out["overlay_rgb"] = ov[:, :, ::-1]
    out["score"] = score(s, m)
    out["n_points"] = len(s.cloud_mm)
    out["n_features"] = (len(m.holes), len(m.lines))
    out["thickness_known"] = m.cloud.get("plate_thickness_source") == "table plane in the cloud"
    return out


def png_levels(rgb: np.ndarray, repeats: int = 5) -> list:
    """The overlay PNG's deflate, encoder by encoder and level by level (one thread, the "up" filter,
    best of ``repeats``): table lines of time and size, and OpenCV's own PNG writer for reference."""
    import zlib

    from fusedge.io.images import _deflate_module, _png_fast

    z = _deflate_module()
    rows = [("OpenCV imencode (zlib, its default level)", lambda: cv2.imencode(".png", rgb[:, :, ::-1])[1].tobytes())]
    rows += [(f"zlib level {lv}", (lambda lv: lambda: _png_fast(rgb, 1, _Level(zlib, lv)))(lv)) for lv in (1, 2, 3)]
    if z is not zlib:
        rows += [(f"ISA-L level {lv}", (lambda lv: lambda: _png_fast(rgb, 1, _Level(z, lv)))(lv)) for lv in (0, 1, 2, 3)]
    rows.append((f"the overlay's encoder ({z.__name__}, level 1), two threads", lambda: _png_fast(rgb, 2)))
    out = ["| encoder | ms | MB |", "|---|---:|---:|"]
    for name, fn in rows:
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            b = fn()
            ts.append(1e3 * (time.perf_counter() - t0))
        out.append(f"| {name} | {min(ts):.1f} | {len(b) / 1e6:.2f} |")
    return out


class _Level:
    """A zlib-like module whose compressobj uses ``level`` (for :func:`png_levels`)."""

    def __init__(self, z, level):
        self.z, self.level = z, level
        self.DEFLATED, self.Z_FINISH, self.Z_FULL_FLUSH, self.adler32 = z.DEFLATED, z.Z_FINISH, z.Z_FULL_FLUSH, z.adler32

    def compressobj(self, _level, method, wbits):
        return self.z.compressobj(self.level, method, wbits)


def _time_base(out: dict, base_measure, image, cloud, cam) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    mb = base_measure(image, cloud, cam)
    out["base_wall"].append(1e3 * (time.perf_counter() - t0))
    out["base_cpu"].append(1e3 * (time.process_time() - c0))
    out["base_stages"].append({k: mb.timing_ms.get(k, 0.0) for k in STAGES})
    out["base_profile"].append(getattr(mb, "profile_ms", {}))
    out["base_features"].append(getattr(mb, "feature_ms", {}))
    return out


def _time_shared(out: dict, image, cloud, cam) -> dict:
    """One run of this code with the worker processes (``--workers``) taking a share of the holes."""
    t0, c0 = time.perf_counter(), time.process_time()
    m = measure_part(image, cloud, cam)
    out["w_wall"].append(1e3 * (time.perf_counter() - t0))
    out["w_cpu"].append(1e3 * (time.process_time() - c0))
    out["w_stages"].append({k: m.timing_ms.get(k, 0.0) for k in STAGES})
    out["w_features"].append(m.feature_ms)
    return out


def shared_model_ms(feat: dict, lines_first: bool, n: int = 1, start_ms: float = 0.5) -> float:
    """The 2-D stage with ``n`` workers on free cores, modelled from a run without them (``feat``: its
    ``feature_ms`` medians): each side takes the next hole nobody has when it is free (the caller from the
    first, the workers from the last, ``start_ms`` after the call), the caller measures the boundaries
    first where the plate thickness is known (``lines_first``), else after the holes; plus "other"."""
    holes = [v for k, v in feat.items() if k[:1] == "H" and k[1:].isdigit()]
    L = sum(v for k, v in feat.items() if k[:1] == "L" and k[1:].isdigit())
    rest = feat.get("other", 0.0) + feat.get("unconfirmed", 0.0)
    if not holes or (len(holes) < 2 and not lines_first) or n < 1:
        return sum(holes) + L + rest
    free = [L if lines_first else 0.0] + [start_ms] * n  # the caller, then the workers
    lo, hi = 0, len(holes) - 1
    while lo <= hi:
        k = min(range(len(free)), key=lambda j: (free[j], j))
        if k == 0:
            free[0] += holes[lo]
            lo += 1
        else:
            free[k] += holes[hi]
            hi -= 1
    return max(free) + (0.0 if lines_first else L) + rest


def workers_lines(runs: list, n: int) -> list:
    """Each scene alone and with ``n`` worker processes taking a share of its holes (medians, ms)."""
    out = [f"| scene | features | measure ms alone | with {n} worker(s) | ratio | with workers / HoughCircles | with "
           f"workers / baseline code | edges2d_fit ms alone | with {n} worker(s) | ratio | modelled on free cores | "
           "CPU ms of this process alone / with |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        nh, nl = r["n_features"]
        a, w = med(r["wall"]), med(r["w_wall"])
        e_a, e_w = med([st["edges2d_fit"] for st in r["stages"]]), med([st["edges2d_fit"] for st in r["w_stages"]])
        model = shared_model_ms(feature_medians(r), r["thickness_known"], n)
        vs_base = f"{w / med(r['base_wall']):.2f}" if r["base_wall"] else "-"
        out.append(f"| {r['seed']} | {nh} holes, {nl} boundaries | {a:.0f} | {w:.0f} | {w / a:.2f} | "
                   f"{w / med(r['hough']):.2f} | {vs_base} | {e_a:.1f} | {e_w:.1f} | {e_w / e_a:.2f} | {model:.1f} | "
                   f"{med(r['cpu']):.0f} / {med(r['w_cpu']):.0f} |")
    return out


def floor_lines(s, repeats: int) -> list:
    """What the 3-D stages cost at the least on this cloud, against the baseline on its image (best of
    ``repeats``, ms, in this process): one read of the cloud, the cell of every point by whole-array
    NumPy, the grid as built, the profile's 3-D steps; ``HoughCircles`` and its own Gaussian blur."""
    from fusedge.edges3d.preprocess import build_ortho_grid

    P = np.asarray(s.cloud_mm, float)
    image, cfg = s.image, MeasureConfig()

    def bare_cells():  # the cell of every point and one point per cell (last wins), whole columns
        lo = P[:, :2].min(axis=0)
        ij = np.rint((P[:, :2] - lo) / 0.1).astype(np.intp)
        w = int(ij[:, 0].max()) + 1
        pick = np.full(w * (int(ij[:, 1].max()) + 1), -1, np.intp)
        pick[ij[:, 1] * w + ij[:, 0]] = np.arange(len(P))
        return pick

    steps = [("one read of the cloud (the sum of its values, one contiguous pass)", lambda: P.reshape(-1).sum()),
             ("the cell of every point, one point per cell (whole-array NumPy)", bare_cells),
             ("the grid as built (`preprocess.grid`: both passes, the cloud's pitch, the pick)",
              lambda: build_ortho_grid(P, max_cells=cfg.max_grid_cells, reduce="pick")),
             ("HoughCircles ALT (its blur included)", lambda: hough_baseline(image, s.truth["mm_per_px"], cfg)),
             ("its Gaussian blur alone (sigma 1.5 px)", lambda: cv2.GaussianBlur(image, (0, 0), 1.5))]
    out = ["| step | best ms |", "|---|---:|"]
    for name, fn in steps:
        fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(1e3 * (time.perf_counter() - t0))
        out.append(f"| {name} | {min(ts):.1f} |")
    m = [measure_part(image, P, camera_from_dict(s.calib)) for _ in range(repeats)]
    for k in ("preprocess.grid", "preprocess.outliers", "preprocess.segment", "preprocess.frame", "edges3d.detect",
              "edges3d.group", "edges3d.project"):
        out.append(f"| `{k}` (the call's own step) | {min(x.profile_ms.get(k, 0.0) for x in m):.1f} |")
    out.append(f"| the 3-D stages (`preprocess` + `edges3d`) | "
               f"{min(x.timing_ms['preprocess'] + x.timing_ms['edges3d'] for x in m):.1f} |")
    out.append(f"| the 2-D stage (`edges2d_fit`) | {min(x.timing_ms['edges2d_fit'] for x in m):.1f} |")
    return out


def med(v) -> float:
    return float(np.median(v)) if len(v) else float("nan")


def feature_medians(r: dict) -> dict:
    """The 2-D stage's split by feature (``Measurement.feature_ms``): each key's median over the runs."""
    keys = list(dict.fromkeys(k for f in r["features"] for k in f))
    return {k: med([f.get(k, 0.0) for f in r["features"]]) for k in keys}


def largest_feature_ms(r: dict, prefix: str = "HL", key: str = "features") -> float:
    """The largest median share of the 2-D stage among the features whose name starts with ``prefix``
    (H: holes, L: boundaries); ``key`` "base_features" for the baseline code's."""
    f = feature_medians({"features": r[key]})
    return max((v for k, v in f.items() if k[:1] in prefix and k[1:].isdigit()), default=float("nan"))


def feature_lines(runs: list, baseline: bool) -> list:
    """Each scene's 2-D fit by feature (median ms), with the baseline code's and the ratio where it ran."""
    out = ["| scene | features | edges2d_fit ms | by feature: ms" + (" (ratio to that code)" if baseline else "") + " |",
           "|---|---|---:|---|"]
    for r in runs:
        f = feature_medians(r)
        fb = feature_medians({"features": r["base_features"]}) if baseline and r["base_features"] else {}
        parts = []
        for k, v in f.items():
            if k in ("other", "unconfirmed") and v < 0.5:
                continue
            parts.append(f"{k} {v:.1f}" + (f" ({v / fb[k]:.2f})" if fb.get(k) else ""))
        nh, nl = r["n_features"]
        out.append(f"| {r['seed']} | {nh} holes, {nl} boundaries | {med([st['edges2d_fit'] for st in r['stages']]):.1f} | "
                   f"{', '.join(parts)} |")
    return out


def profile_lines(runs: list) -> list:
    """Per-step profile: median and max over scenes of each scene's median (ms)."""
    keys = list(dict.fromkeys(k for r in runs for p in r["profile"] for k in p))
    lines = ["| stage.step | median ms | max ms |", "|---|---:|---:|"]
    for k in keys:
        per = [med([p.get(k, 0.0) for p in r["profile"]]) for r in runs]
        lines.append(f"| {k} | {med(per):.1f} | {max(per):.1f} |")
    for k in STAGES:
        per = [med([st[k] for st in r["stages"]]) for r in runs]
        lines.append(f"| **{k}** (stage) | {med(per):.1f} | {max(per):.1f} |")
    return lines


def scaling(lines: list, repeats: int, plot: Path | None) -> None:
    seed, kw = scene_setup("table", 1)
    cloud_rows, image_rows = [], []
    for n in (0.1e6, 0.5e6, 1e6, 2e6):
        r = time_scene(sim_scene(seed, kw, n_points=n), repeats, overlay=False)
        cloud_rows.append((r["n_points"], r))
        print(f"scaling cloud {r['n_points']}: {med(r['wall']):.0f} ms", file=sys.stderr, flush=True)
    mpp0 = simulate_plate(seed, image_size=(1600, 1200), **kw).truth["mm_per_px"]
    for W, H in ((1152, 864), (1632, 1224), (2592, 1944)):
        # The same field of view and cloud, seen by a camera of more pixels.
        r = time_scene(sim_scene(seed, kw, size=(W, H), n_points=0.5e6, mm_per_px=mpp0 * 1600 / W), repeats,
                       overlay=False)
        image_rows.append((W * H, r))
        print(f"scaling image {W} x {H}: {med(r['wall']):.0f} ms", file=sys.stderr, flush=True)

    def table(rows, what, unit, scale):
        x0, t0 = rows[0][0], med(rows[0][1]["wall"])
        out = [f"| {what} | median ms | CPU ms | HoughCircles ms | ratio to HoughCircles | time / time at "
               f"smallest | size / smallest |", "|---:|---:|---:|---:|---:|---:|---:|"]
        for x, r in rows:
            out.append(f"| {x / scale:.2f} {unit} | {med(r['wall']):.0f} | {med(r['cpu']):.0f} | {med(r['hough']):.0f} | "
                       f"{med(r['wall']) / med(r['hough']):.2f} | {med(r['wall']) / t0:.2f} | {x / x0:.1f} |")
        return out

    lines += ["", "## Scaling", "", f"Plate seed {seed} ({kw['texture']}, side face {kw['side_face']}), "
              f"{repeats} runs each. Cloud size at 1600 x 1200 px:", ""]
    lines += table(cloud_rows, "cloud points", "M", 1e6)
    lines += ["", "Image size, same field of view and a 0.5 M-point cloud:", ""]
    lines += table(image_rows, "image", "MP", 1e6)
    if plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
        for a, rows, xl in ((ax[0], cloud_rows, "cloud points (M)"), (ax[1], image_rows, "image size (MP)")):
            x = np.array([r[0] for r in rows]) / 1e6
            t = np.array([med(r[1]["wall"]) for r in rows])
            a.plot(x, t, "o-", label="measure (fused)")
            a.plot(x, [med(r[1]["hough"]) for r in rows], "s--", label="HoughCircles ALT")
            a.plot(x, t[0] * x / x[0], ":", color="grey", label="linear from smallest")
            a.set_xlabel(xl)
            a.set_ylabel("median wall ms")
            a.grid(alpha=0.3)
        ax[0].legend(fontsize=8)
        fig.suptitle(f"fusedge measure, API call; {machine_line().split(', Linux')[0]}", fontsize=8)
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
        lines += ["", f"Plot: `benchmarks/results/{plot.name}` (median wall time against cloud and image size, "
                  "with HoughCircles and a line through the smallest size)."]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="one 800 x 600 scene, one run: print the profile, write nothing")
    ap.add_argument("--out", type=Path, default=RESULTS / "measure_speed.md")
    ap.add_argument("--workers", type=int, default=0,
                    help="also time every scene with this many worker processes taking a share of its holes "
                         "(fusedge.measure.workers), alternating with the runs without them")
    ap.add_argument("--baseline-src", type=Path, default=None,
                    help="another fusedge source tree (e.g. ../main/src) timed against this one in the same process")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    if a.workers:
        workers.start(a.workers)
    if a.smoke:
        seed, kw = scene_setup("table", 1)
        r = time_scene(sim_scene(seed, kw, size=(800, 600), n_points=0.15e6), 1)
        print(f"measure_speed smoke ({machine_line()}): {r['n_points']} points, 800 x 600 px, "
              f"{med(r['wall']):.0f} ms, HoughCircles {med(r['hough']):.0f} ms, overlay draw "
              f"{med(r['draw']):.0f} ms + PNG {med(r['png']):.0f} ms, silently wrong {r['score']['wrong']}")
        print("\n".join(profile_lines([r])))
        print("edges2d_fit by feature (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in feature_medians(r).items()))
        return 0
    lines = ["# fusedge measure: line speed", "",
             f"{datetime.date.today().isoformat()}; {machine_line()}; OpenCV {cv2.__version__}, "
             f"{cv2.getNumThreads()} threads.", ""]
    groups = ("table", "void", "back-lit")
    code_base = None if a.baseline_src is None else load_code_baseline(a.baseline_src.resolve())
    runs = []
    for i in range(a.scenes):
        seed, kw = scene_setup(groups[i % 3], i // 3)
        r = time_scene(sim_scene(seed, kw), a.repeats, code_baseline=code_base)
        r.update(seed=seed, kw=kw)
        runs.append(r)
        print(f"seed {seed} {kw}: {r['n_points']} points, {med(r['wall']):.0f} ms, Hough {med(r['hough']):.0f} ms, "
              f"wrong {r['score']['wrong']}", file=sys.stderr, flush=True)
    walls = [med(r["wall"]) for r in runs]
    ratios = [med(r["wall"]) / med(r["hough"]) for r in runs]
    stage_max = max(med([st[k] for st in r["stages"]]) for r in runs for k in STAGES)
    feat_max = [v for v in (largest_feature_ms(r) for r in runs) if np.isfinite(v)]
    hole_max = [v for v in (largest_feature_ms(r, "H") for r in runs) if np.isfinite(v)]
    line_max = [v for v in (largest_feature_ms(r, "L") for r in runs) if np.isfinite(v)]
    ov = [med(r["draw"]) + med(r["png"]) for r in runs]
    wrong = sum(r["score"]["wrong"] for r in runs)
    lines += [f"{len(runs)} scenes, 1600 x 1200 px, clouds of {min(r['n_points'] for r in runs)} - "
              f"{max(r['n_points'] for r in runs)} points; {a.repeats} interleaved runs per scene; times are wall "
              "clock medians of the API call `measure_part` (fused mode, no process start, no file I/O).", "",
              "| scene | points | measure ms | CPU ms | HoughCircles ALT ms | ratio | holes found | silently wrong |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        k = r["kw"]
        lines.append(f"| {r['seed']} {k.get('background', 'table')}{' back-lit' if k.get('backlight') else ''} "
                     f"{k['texture']} {k['side_face']} | {r['n_points']} | {med(r['wall']):.0f} | {med(r['cpu']):.0f} "
                     f"| {med(r['hough']):.0f} | {med(r['wall']) / med(r['hough']):.2f} | "
                     f"{r['score']['holes']}/{r['score']['n_holes']} | {r['score']['wrong']} |")
    lines += ["", "| target | measured | met |", "|---|---|---|",
              f"| median <= {TARGET_MS:.0f} ms | {med(walls):.0f} ms (scenes {min(walls):.0f} - {max(walls):.0f}) | "
              f"{'yes' if med(walls) <= TARGET_MS else 'no'} |",
              f"| <= {TARGET_RATIO:.1f} x HoughCircles ALT, same image, same run | {med(ratios):.2f} x (scenes "
              f"{min(ratios):.2f} - {max(ratios):.2f}) | {'yes' if med(ratios) <= TARGET_RATIO else 'no'} |",
              f"| no stage > {STAGE_MS:.0f} ms | largest stage median {stage_max:.0f} ms | "
              f"{'yes' if stage_max <= STAGE_MS else 'no'} |",
              f"| every feature's 2-D fit <= {FEATURE_MS:.0f} ms (its share of edges2d_fit) | largest per scene "
              f"{min(feat_max):.0f} - {max(feat_max):.0f} ms (median {med(feat_max):.0f}) | "
              f"{'yes' if max(feat_max) <= FEATURE_MS else 'no'} |",
              f"| every hole's 2-D fit <= {HOLE_MS:.0f} ms | largest per scene {min(hole_max):.1f} - "
              f"{max(hole_max):.1f} ms (median {med(hole_max):.1f}) | {'yes' if max(hole_max) <= HOLE_MS else 'no'} |",
              f"| every boundary's 2-D fit <= {LINE_MS:.0f} ms | largest per scene {min(line_max):.1f} - "
              f"{max(line_max):.1f} ms (median {med(line_max):.1f}) | {'yes' if max(line_max) <= LINE_MS else 'no'} |",
              f"| overlay <= {OVERLAY_MS:.0f} ms | {med(ov):.0f} ms (drawing {med([med(r['draw']) for r in runs]):.0f} "
              f"+ PNG {med([med(r['png']) for r in runs]):.0f}, {med([r['png_bytes'] for r in runs]) / 1e6:.2f} MB) | "
              f"{'yes' if med(ov) <= OVERLAY_MS else 'no'} |",
              f"| silently wrong (verdict ok, error > {1e3 * WRONG_MM:.0f} um) = 0 | {wrong} | "
              f"{'yes' if wrong == 0 else 'no'} |"]
    if a.workers:  # the same targets with the workers started (the rows above: the default call, alone)
        w_walls = [med(r["w_wall"]) for r in runs]
        w_ratios = [med(r["w_wall"]) / med(r["hough"]) for r in runs]
        w_stage = max(med([st[k] for st in r["w_stages"]]) for r in runs for k in STAGES)
        lines += [f"| with {a.workers} worker(s) (`fusedge.measure.workers.start`): median <= {TARGET_MS:.0f} ms | "
                  f"{med(w_walls):.0f} ms (scenes {min(w_walls):.0f} - {max(w_walls):.0f}) | "
                  f"{'yes' if med(w_walls) <= TARGET_MS else 'no'} |",
                  f"| with {a.workers} worker(s): <= {TARGET_RATIO:.1f} x HoughCircles ALT | {med(w_ratios):.2f} x (scenes "
                  f"{min(w_ratios):.2f} - {max(w_ratios):.2f}) | {'yes' if med(w_ratios) <= TARGET_RATIO else 'no'} |",
                  f"| with {a.workers} worker(s): no stage > {STAGE_MS:.0f} ms | largest stage median {w_stage:.1f} ms | "
                  f"{'yes' if w_stage <= STAGE_MS else 'no'} |"]
    lines += ["", "The rows without a worker are the default call (the CLI's, a plain API user's); the rows \"with "
              "workers\" need `fusedge.measure.workers.start` at a line's set-up and a free core.", ""] if a.workers else [""]
    # HoughCircles' own time depends on the texture (clutter votes): the ratio per texture.
    lines += ["By texture (medians over its scenes; the baseline's time grows with the clutter it votes for, "
              "the measurement's much less):", "",
              "| texture | scenes | measure ms | HoughCircles ALT ms | ratio |", "|---|---:|---:|---:|---:|"]
    for tex in dict.fromkeys(r["kw"]["texture"] for r in runs):
        rs = [r for r in runs if r["kw"]["texture"] == tex]
        mw, mh = med([med(r["wall"]) for r in rs]), med([med(r["hough"]) for r in rs])
        lines.append(f"| {tex} | {len(rs)} | {mw:.0f} | {mh:.0f} | {mw / mh:.2f} |")
    lines += ["", f"The overlay PNG of scene {runs[0]['seed']} ({runs[0]['overlay_rgb'].shape[1]} x "
              f"{runs[0]['overlay_rgb'].shape[0]} RGB, lossless, \"up\" row filter), by deflate encoder and level "
              "(one thread unless said, best of 5):", ""]
    lines += png_levels(runs[0]["overlay_rgb"])
    lines += ["", "## Profile per stage and step (median and max over the scenes of each scene's median)", ""]
    lines += profile_lines(runs)
    lines += ["", f"Stages over {STAGE_MS:.0f} ms (each scene's median), with the features the stage measured "
              "and, for the 2-D stage, its split by feature (`Measurement.feature_ms`: each hole H and boundary "
              "L its own seed's refinement, fit and budget; \"other\" the rest of the stage; the parts add up to "
              "the stage):", "", "| scene | stage | ms | features | ms per feature |",
              "|---|---|---:|---|---|"]
    over = 0
    for r in runs:
        nh, nl = r["n_features"]
        for k in STAGES:
            t = med([st[k] for st in r["stages"]])
            if t <= STAGE_MS:
                continue
            over += 1
            if k == "edges2d_fit":
                feat = f"{nh} holes, {nl} boundaries"
                per = ", ".join(f"{name} {v:.1f}" for name, v in feature_medians(r).items())
            else:
                feat, per = "the cloud", ""
            lines.append(f"| {r['seed']} | {k} | {t:.1f} | {feat} | {per} |")
    if not over:
        lines.append("| (none) | | | | |")
    lines += ["", "The 2-D stage by feature, every scene (`Measurement.feature_ms`, each scene's median"
              + (f"; in brackets the ratio to the code in `{a.baseline_src}`, same run" if code_base is not None else "")
              + "):", ""]
    lines += feature_lines(runs, code_base is not None)
    if code_base is not None:
        lines += ["", f"## Against the code in `{a.baseline_src}`, same scenes, same process", "",
                  "Runs alternate (that code before this one on even runs, after it on odd ones); medians over "
                  "the scenes of each scene's median; ratio = this code / that code.", "",
                  "| what | this code ms | that code ms | ratio |", "|---|---:|---:|---:|"]
        for name, k_new, k_base in (("wall", "wall", "base_wall"), ("CPU", "cpu", "base_cpu")):
            n_, b_ = med([med(r[k_new]) for r in runs]), med([med(r[k_base]) for r in runs])
            lines.append(f"| measure_part {name} | {n_:.0f} | {b_:.0f} | {n_ / b_:.2f} |")
        for k in STAGES:
            n_ = med([med([st[k] for st in r["stages"]]) for r in runs])
            b_ = med([med([st[k] for st in r["base_stages"]]) for r in runs])
            lines.append(f"| {k} (wall) | {n_:.1f} | {b_:.1f} | {n_ / b_:.2f} |")
        # the steps both codes report (a step only one of them has is left out), and the largest hole's
        # and boundary's share of the 2-D stage (each scene's median, then the median over the scenes)
        keys = [k for k in dict.fromkeys(k for r in runs for p in r["profile"] for k in p)
                if all(k in p for r in runs for p in r["base_profile"])]
        for k in keys:
            n_ = med([med([p.get(k, 0.0) for p in r["profile"]]) for r in runs])
            b_ = med([med([p.get(k, 0.0) for p in r["base_profile"]]) for r in runs])
            lines.append(f"| {k} (wall) | {n_:.1f} | {b_:.1f} | {n_ / b_:.2f} |" if b_ > 0 else f"| {k} (wall) | {n_:.1f} | {b_:.1f} | |")
        for name, pre in (("largest hole's 2-D fit", "H"), ("largest boundary's 2-D fit", "L")):
            n_ = med([largest_feature_ms(r, pre) for r in runs])
            b_ = med([largest_feature_ms(r, pre, "base_features") for r in runs])
            if np.isfinite(b_):
                lines.append(f"| {name} (wall) | {n_:.1f} | {b_:.1f} | {n_ / b_:.2f} |")
    plain = next((r for r in runs if r["kw"]["texture"] == "plain"), runs[0])
    with workers.suspended():
        fl = floor_lines(sim_scene(plain["seed"], plain["kw"]), max(3, a.repeats))
    lines += ["", f"## The 3-D floor against HoughCircles (scene {plain['seed']}, {plain['kw']['texture']}; best of "
              f"{max(3, a.repeats)} runs each, this process)", "",
              "What the 3-D stages must do at the least on the 0.6 M-point cloud (read it, give every point its "
              "cell), what they do, and the baseline on the same image:", ""] + fl
    if a.workers:
        e_max = max(med([st[k] for st in r["w_stages"]]) for r in runs for k in STAGES)
        m_max = max(shared_model_ms(feature_medians(r), r["thickness_known"], a.workers) for r in runs)
        lines += ["", f"## With {a.workers} worker process(es) beside the call", "",
                  f"`fusedge.measure.workers.start({a.workers})` (once, at a line's set-up): the calls of this "
                  "process share their holes with the workers (each side takes the next hole nobody has; the "
                  "same answers bit for bit, `tests/measure/test_workers.py`). Runs alternate with the runs "
                  "above (without the workers) in this process; the CPU time is this process's only. Largest "
                  f"stage median with the workers {e_max:.1f} ms "
                  f"({'within' if e_max <= STAGE_MS else 'over'} {STAGE_MS:.0f} ms). The gain needs a free core "
                  "(on a loaded machine the worker waits for one): \"modelled on free cores\" is the 2-D stage "
                  "the run without workers gives when each side takes the next free hole as soon as it is free "
                  "(the worker 0.5 ms after the call; the boundaries first where the plate thickness is known, "
                  "else after the holes), from its own per-feature times (`shared_model_ms`); largest "
                  f"{m_max:.1f} ms.", ""]
        lines += workers_lines(runs, a.workers)
    if not a.no_scaling:
        with workers.suspended():
            scaling(lines, max(2, a.repeats - 2), a.out.with_suffix(".png"))
    lines += ["", f"benchmark wall time {time.perf_counter() - t_start:.0f} s"]
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
