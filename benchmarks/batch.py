"""Benchmark of `fusedge batch` (issue 15): throughput, scheduler overhead, worker memory, 1000 parts.

1. Throughput: N simulated parts (default 40: 8 captures at --size, each listed 5 times, hole
   diameters around the recipe's nominal, some out of tolerance by truth), a sequential
   single-process loop of the API (``fusedge.jobs.measure.measure_files``, OpenCV's default threads)
   against ``fusedge.batch.run`` on a LocalCluster with 2 workers, in the same process. Parts per
   minute, with and without the cluster's start.
2. Scheduler overhead per part: ``(compute wall x workers - sum of the tasks' own time) / parts``
   (everything a part costs outside its task: submit, schedule, result transfer, the client loop).
3. Memory per worker measuring 1600 x 1200 + ~0.6 M-point parts (peak RSS of each worker process).
4. A 1000-part manifest of small parts (320 x 240, 20 captures each listed 50 times): the batch is
   killed (SIGKILL) after a third of the parts, restarted, completes; its summary is compared with a
   sequential loop of the API over the same parts (counts, n, mean, std, Cpk).

Silently wrong: a part whose verdict (pass/fail) differs from the verdict of its true diameter
(the simulator's truth) against the same limits.

    .venv/bin/python benchmarks/batch.py [--parts 40] [--size 800 600] [--big 2] [--many 1000]

Prints markdown and writes benchmarks/results/batch.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from fusedge.batch.task import part_status

NOMINAL_MM, TOL_MM = 3.0, 0.02
SMALL_NOMINAL_MM = 2.0
# true diameters - nominal (mm): 4 in, 4 out of tolerance, none within 5 um of a limit
OFFSETS_MM = (-0.03, -0.025, -0.012, -0.004, 0.004, 0.012, 0.025, 0.03)


def make_captures(root: Path, n: int, size, nominal: float, offsets, **over) -> list[dict]:
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    caps = []
    for k in range(n):
        d = nominal + offsets[k % len(offsets)]
        folder = root / f"cap{k:02d}"
        if not (folder / "truth.json").exists():
            write_plate_scene(simulate_plate(100 + k, texture="fibre", image_size=tuple(size), diameters_mm=[d], **over),
                              folder)
        truth = json.loads((folder / "truth.json").read_text())
        caps.append({"folder": folder, "diameter_mm": truth["holes"][0]["diameter_mm"]})
    return caps


def write_manifest(path: Path, caps: list[dict], n_parts: int) -> list[dict]:
    rows, parts = ["part_id,image,cloud,calib"], []
    for k in range(n_parts):
        c = caps[k % len(caps)]
        f = c["folder"]
        rows.append(f"P{k:04d},{f}/image.png,{f}/cloud.ply,{f}/calib.json")
        parts.append({"part_id": f"P{k:04d}", **c})
    path.write_text("\n".join(rows) + "\n")
    return parts


def write_recipe(path: Path, nominal: float) -> Path:
    path.write_text(f'[[holes]]\nname = "H1"\ndiameter_mm = {nominal}\ntolerance_mm = {TOL_MM}\n')
    return path


def truth_verdicts(parts, nominal) -> dict:
    return {p["part_id"]: "pass" if abs(p["diameter_mm"] - nominal) <= TOL_MM else "fail" for p in parts}


def silently_wrong(out: Path, parts, nominal) -> tuple[int, float]:
    """(parts whose verdict differs from the truth's, max |measured - true| diameter in um)."""
    truth = truth_verdicts(parts, nominal)
    wrong, worst = 0, 0.0
    for p in parts:
        rec = json.loads((out / "parts" / p["part_id"] / "result.json").read_text())
        st = rec["batch"]["status"]
        if st in ("pass", "fail"):
            wrong += st != truth[p["part_id"]]
            m = rec["recipe"]["holes"][0]["diameter_mm_measured"]
            worst = max(worst, abs(m - p["diameter_mm"]) * 1e3)
    return wrong, worst


def records(out: Path, ids) -> list[dict]:
    return [json.loads((out / "parts" / i / "result.json").read_text())["batch"] for i in ids]


def overhead_ms(summary: dict, recs: list[dict]) -> float:
    r = summary["run"]
    busy_s = sum(b["elapsed_ms"] for b in recs) / 1e3
    return 1e3 * (r["compute_s"] * r["workers"] - busy_s) / len(recs)


def _measure_parts(jobs: list[tuple]) -> float:
    """One plain process of the ceiling baseline: measure its share of the parts, return its wall time."""
    from fusedge.jobs.measure import measure_files

    tic = time.perf_counter()
    for image, cloud, calib, out, recipe in jobs:
        measure_files(image, cloud, calib, out, recipe=recipe)
    return time.perf_counter() - tic


def two_processes(parts, root: Path, recipe: Path) -> float:
    """The machine's parallel ceiling now: 2 plain processes (no Dask), each measuring half the parts."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    jobs = [(str(p["folder"] / "image.png"), str(p["folder"] / "cloud.ply"), str(p["folder"] / "calib.json"),
             str(root / "two" / p["part_id"]), str(recipe)) for p in parts]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as ex:
        list(ex.map(_measure_parts, [jobs[:1], jobs[1:2]]))  # start and warm both processes
        tic = time.perf_counter()
        list(ex.map(_measure_parts, [jobs[0::2], jobs[1::2]]))
        return time.perf_counter() - tic


def throughput(root: Path, n_parts: int, size) -> dict:
    from fusedge.batch import run
    from fusedge.jobs.measure import measure_files

    caps = make_captures(root / "captures", 8, size, NOMINAL_MM, OFFSETS_MM, mm_per_px=16.0 / size[0])
    manifest = root / "manifest.csv"
    parts = write_manifest(manifest, caps, n_parts)
    recipe = write_recipe(root / "recipe.toml", NOMINAL_MM)
    f = caps[0]["folder"]
    measure_files(f / "image.png", f / "cloud.ply", f / "calib.json", root / "warmup", recipe=recipe)
    load0 = os.getloadavg()[0]
    tic = time.perf_counter()
    seq_status = {}
    for p in parts:
        f = p["folder"]
        r = measure_files(f / "image.png", f / "cloud.ply", f / "calib.json", root / "seq" / p["part_id"], recipe=recipe)
        seq_status[p["part_id"]] = part_status(r)  # the batch's own rule (pass / fail / doubtful)
    seq_s = time.perf_counter() - tic
    two_s = two_processes(parts, root, recipe)
    tic = time.perf_counter()
    s = run(manifest, recipe, root / "batch", workers=2)
    batch_s = time.perf_counter() - tic
    load1 = os.getloadavg()[0]
    wrong, worst = silently_wrong(root / "batch", parts, NOMINAL_MM)
    recs = records(root / "batch", [p["part_id"] for p in parts])
    same = all(seq_status[b["part_id"]] == b["status"] for b in recs)
    return {"n": n_parts, "size": size, "seq_s": seq_s, "two_s": two_s, "batch_s": batch_s, "compute_s": s["run"]["compute_s"],
            "load": (load0, load1), "wrong": wrong, "worst_um": worst, "same_verdicts": same,
            "overhead_ms": overhead_ms(s, recs), "passed": s["parts"]["passed"], "failed": s["parts"]["failed"],
            "errored": s["parts"]["errored"]}


def memory(root: Path, n_big: int) -> dict:
    from fusedge.batch import run

    caps = make_captures(root / "captures", n_big, (1600, 1200), NOMINAL_MM, OFFSETS_MM[3:5],
                         cloud_pitch_mm=0.03, max_cloud_points=600_000)
    manifest = root / "manifest.csv"
    parts = write_manifest(manifest, caps, 2 * n_big)
    recipe = write_recipe(root / "recipe.toml", NOMINAL_MM)
    s = run(manifest, recipe, root / "batch", workers=2)
    recs = records(root / "batch", [p["part_id"] for p in parts])
    per_worker: dict[str, float] = {}
    for b in recs:
        per_worker[b["worker"]] = max(per_worker.get(b["worker"], 0.0), b["peak_rss_mib"])
    from fusedge.io import read_cloud

    n_pts = [read_cloud(c["folder"] / "cloud.ply").n_points for c in caps]
    wrong, worst = silently_wrong(root / "batch", parts, NOMINAL_MM)
    return {"n": len(parts), "points": n_pts, "peak_mib": per_worker, "errored": s["parts"]["errored"],
            "wrong": wrong, "worst_um": worst}


def _done(out: Path) -> set:
    d = out / "parts"
    return {p.name for p in d.iterdir() if not p.name.startswith(".") and (p / "result.json").exists()} \
        if d.is_dir() else set()


def many(root: Path, n_parts: int) -> dict:
    from fusedge.batch.stats import capability
    from fusedge.jobs.measure import measure_files

    offsets = np.linspace(-0.03, 0.03, 20)
    offsets = offsets[np.abs(np.abs(offsets) - TOL_MM) > 0.005]  # none within 5 um of a limit
    caps = make_captures(root / "captures", len(offsets), (320, 240), SMALL_NOMINAL_MM, offsets, mm_per_px=0.02)
    manifest = root / "manifest.csv"
    parts = write_manifest(manifest, caps, n_parts)
    recipe = write_recipe(root / "recipe.toml", SMALL_NOMINAL_MM)
    out = root / "batch"
    cmd = [sys.executable, "-m", "fusedge.cli.app", "batch", str(manifest), "--out", str(out), "--recipe", str(recipe),
           "--workers", "2", "--json"]
    tic = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    while len(_done(out)) < n_parts // 3 and p.poll() is None:
        time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    first_s = time.perf_counter() - tic
    done_at_kill = _done(out)  # read after the kill: exact
    tic = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    resume_s = time.perf_counter() - tic
    s = json.loads(r.stdout)
    ids = [q["part_id"] for q in parts]
    ran = [b for b in records(out, ids) if b["part_id"] not in done_at_kill]
    # sequential loop of the API over the same parts
    tic = time.perf_counter()
    values, status = [], []
    for q in parts:
        f = q["folder"]
        res = measure_files(f / "image.png", f / "cloud.ply", f / "calib.json", recipe=recipe)
        values.append(res["recipe"]["holes"][0]["diameter_mm_measured"])
        status.append(part_status(res))
    seq_s = time.perf_counter() - tic
    c = s["characteristics"][0]
    v = np.array(values)
    cap = capability(v, SMALL_NOMINAL_MM - TOL_MM, SMALL_NOMINAL_MM + TOL_MM)
    match = {
        "counts": (s["parts"]["passed"], s["parts"]["failed"]) == (status.count("pass"), status.count("fail")),
        "n": c["n"] == v.size,
        "mean": abs(c["mean"] - v.mean()) <= 1e-12 * abs(v.mean()),
        "std": abs(c["std"] - v.std(ddof=1)) <= 1e-9 * v.std(ddof=1),
        "cpk": abs(c["capability"]["cpk"] - cap["cpk"]) <= 1e-9 * abs(cap["cpk"]),
        "ppk": abs(c["capability"]["ppk"] - cap["ppk"]) <= 1e-9 * abs(cap["ppk"]),
    }
    wrong, worst = silently_wrong(out, parts, SMALL_NOMINAL_MM)
    return {"n": n_parts, "first_s": first_s, "done_at_kill": len(done_at_kill), "resume_s": resume_s,
            "exit": r.returncode, "skipped": s["run"]["skipped"], "computed": s["run"]["computed"],
            "complete": s["parts"]["total"] == n_parts and s["parts"]["errored"] == 0,
            "seq_s": seq_s, "match": match, "wrong": wrong, "worst_um": worst,
            "resumed_as_planned": s["run"]["skipped"] == len(done_at_kill) and len(ran) == s["run"]["computed"],
            "overhead_ms": overhead_ms(s, ran) if ran else float("nan"),
            "passed": s["parts"]["passed"], "failed": s["parts"]["failed"], "cpk": c["capability"]["cpk"],
            "ppk": c["capability"]["ppk"]}


def main(argv=None) -> int:
    import tempfile

    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", type=int, default=40)
    ap.add_argument("--size", type=int, nargs=2, default=(800, 600))
    ap.add_argument("--big", type=int, default=2, help="distinct 1600 x 1200 captures (each run twice)")
    ap.add_argument("--many", type=int, default=1000)
    ap.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "batch.md")
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="fusedge_batch_bench_"))
    lines = ["# fusedge batch benchmark", "",
             f"machine: {machine_line()} | {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC", ""]

    def emit(*ls):
        for ln in ls:
            print(ln, flush=True)
            lines.append(ln)

    t = throughput(work / "throughput", a.parts, a.size)
    seq_ppm, two_ppm, b_ppm, c_ppm = (60 * t["n"] / t[k] for k in ("seq_s", "two_s", "batch_s", "compute_s"))
    emit("## Throughput (target: batch with 2 workers >= 1.8 x the sequential API loop)", "",
         f"{t['n']} parts, {t['size'][0]} x {t['size'][1]} px (8 captures, each listed {t['n'] // 8} times), "
         f"recipe D {NOMINAL_MM} +- {TOL_MM} mm; load avg {t['load'][0]:.1f} before, {t['load'][1]:.1f} after.", "",
         "| run | wall s | parts/min | vs sequential |", "|---|---|---|---|",
         f"| sequential API loop (1 process) | {t['seq_s']:.1f} | {seq_ppm:.1f} | 1.00 x |",
         f"| ceiling: 2 plain processes, half the parts each (no Dask) | {t['two_s']:.1f} | {two_ppm:.1f} | "
         f"{two_ppm / seq_ppm:.2f} x |",
         f"| batch, 2 workers, with the cluster's start | {t['batch_s']:.1f} | {b_ppm:.1f} | {b_ppm / seq_ppm:.2f} x |",
         f"| batch, 2 workers, parts only | {t['compute_s']:.1f} | {c_ppm:.1f} | {c_ppm / seq_ppm:.2f} x |", "",
         f"verdicts: {t['passed']} pass, {t['failed']} fail, {t['errored']} errored; same as the sequential loop: "
         f"{t['same_verdicts']}; silently wrong {t['wrong']}; max |dD| vs truth {t['worst_um']:.2f} um.", "",
         f"batch / ceiling: {c_ppm / two_ppm:.2f} (parts only). Scheduler overhead per part (this run, includes "
         f"the idle tail of the last parts): {t['overhead_ms']:.1f} ms.",
         "")
    if a.big:
        m = memory(work / "memory", a.big)
        emit("## Memory per worker (target <= 1.5 GiB)", "",
             f"{m['n']} parts of 1600 x 1200 px, clouds of {', '.join(str(n) for n in m['points'])} points; "
             "peak RSS of each worker process (getrusage):", "",
             "| worker | peak RSS MiB |", "|---|---|",
             *[f"| {w} | {v:.0f} |" for w, v in sorted(m["peak_mib"].items())], "",
             f"errored {m['errored']}; silently wrong {m['wrong']}; max |dD| vs truth {m['worst_um']:.2f} um.", "")
    if a.many:
        r = many(work / "many", a.many)
        emit(f"## {r['n']} parts: kill, resume, summary against a sequential run", "",
             f"320 x 240 px parts (20 captures); the batch (2 workers) was killed (SIGKILL, with its cluster) after "
             f"{r['first_s']:.0f} s with {r['done_at_kill']} parts done; the restart skipped {r['skipped']} and "
             f"computed {r['computed']} in {r['resume_s']:.0f} s (exit {r['exit']}); finished parts not recomputed: "
             f"{r['resumed_as_planned']}; complete: {r['complete']}.", "",
             f"Summary vs a sequential API loop ({r['seq_s']:.0f} s): "
             + ", ".join(f"{k} {'equal' if v else 'DIFFERENT'}" for k, v in r["match"].items())
             + f" (pass {r['passed']}, fail {r['failed']}, Cpk {r['cpk']:.3f}, Ppk {r['ppk']:.3f}).", "",
             f"Silently wrong {r['wrong']} of {r['n']}; max |dD| vs truth {r['worst_um']:.2f} um.", "",
             f"Scheduler overhead per part (target <= 20 ms; the resumed run): {r['overhead_ms']:.1f} ms.", "")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out} (work folder {work})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
