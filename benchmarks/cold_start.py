"""Cold start of the command line (issue 16): `fusedge --help` <= 0.3 s, `fusedge measure` end to end <= 0.6 s.

Each command runs as a fresh process, ``--repeats`` times interleaved with two baselines measured in
the same run: a bare interpreter (``python -c pass``) and ``python -c "import numpy, cv2"`` (the least
any measuring command must import). The table gives the median wall time of each, the ratio of each
command to the interpreter baseline, and the import time of the measuring path alone (``-X importtime``
of the measure job). The machine line gives the load: on a shared machine the absolute times scale with it.
The package's bytecode is compiled first, as ``pip install`` does: with PYTHONDONTWRITEBYTECODE set (this
workplace sets it) a source checkout would otherwise recompile every fusedge module on every start.

    .venv/bin/python benchmarks/cold_start.py [--repeats 7] [--baseline-src ../main/src] [--out benchmarks/results/cold_start.md]

Every ``fusedge measure`` run is also given less its own stage time (read from the result.json it
wrote): the part of the end-to-end time that is the command's, not the measurement's. A 1600 x 1200
scene whose cloud carries a per-point ``sigma_mm`` with an injected band of biased points is measured
with ``--point-quality auto`` and ``off`` (time and the errors against the simulator's truth).

``--baseline-src`` also runs `fusedge --help` and `fusedge measure` (1600 x 1200) of another fusedge source
tree (on PYTHONPATH, byte-compiled the same way), interleaved with this tree's, both started by the same
one-line launcher, and adds the ratio of their medians: the figure to compare between loads.
"""

from __future__ import annotations

import argparse
import datetime
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_line  # noqa: E402

PY = sys.executable
FUSEDGE = str(Path(PY).with_name("fusedge"))


LAUNCH = "import sys; from fusedge.cli.app import main; sys.argv[0] = 'fusedge'; main()"


def wall(cmd: list[str], env=None, cpu: list | None = None) -> float:
    """Wall time of ``cmd`` (s); with ``cpu``, its CPU time (user + system, s) is appended there."""
    import resource

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    tic = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    t = time.perf_counter() - tic
    if cpu is not None:
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return t


def import_ms(module: str) -> tuple[float, list[tuple[str, float]]]:
    """Cumulative import time of ``module`` (ms) and its five costliest direct dependencies."""
    err = subprocess.run([PY, "-X", "importtime", "-c", f"import {module}"], capture_output=True, text=True,
                         check=True).stderr
    rows = []
    for line in err.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|(\s+)(\S+)", line)
        if m:
            rows.append((m.group(4), int(m.group(2)) / 1e3, len(m.group(3))))
    total = next(c for name, c, _ in reversed(rows) if name == module)
    top = sorted(((n, c) for n, c, depth in rows if depth == 3), key=lambda r: -r[1])[:5]
    return total, top


STAGES = ("preprocess", "edges3d", "edges2d_fit")  # the job's stage times (timing_ms), owned by the stages


def stage_s(out_dir: Path) -> dict:
    """The stage time (s, the sum of :data:`STAGES`) and the overlay's (s) of the run that wrote
    ``out_dir/result.json``."""
    t = __import__("json").loads((out_dir / "result.json").read_text())["timing_ms"]
    return {"stages": sum(t.get(k, 0.0) for k in STAGES) / 1e3, "overlay": t.get("overlay", 0.0) / 1e3,
            "load": t.get("load", 0.0) / 1e3}


def quality_scene(d: Path) -> tuple[Path, int]:
    """The 1600 x 1200 scene of seed 0 with a per-point ``sigma_mm`` (the simulator's depth noise, +-15 %)
    and a band over 30 % of the part raised by 0.3 +- 0.1 mm with a sigma 20 x the others' (a region of
    low modulation whose decoded depth is biased): ``d/cloud_q.ply``; returns it and the number of bad points."""
    import json

    import numpy as np

    from fusedge.io import read_cloud, write_cloud_ply

    truth = json.loads((d / "truth.json").read_text())
    P = read_cloud(d / "cloud.ply").points_mm.copy()
    rng = np.random.default_rng(100)
    sig = truth["params"]["cloud"]["depth_noise_mm"] * (1 + 0.3 * rng.random(len(P)))
    u = P[:, 0] - np.median(P[:, 0])
    bad = u > np.quantile(u, 0.7)
    P[bad, 2] += 0.3 + rng.normal(0, 0.1, bad.sum())
    sig[bad] *= 20
    write_cloud_ply(d / "cloud_q.ply", P, scalars={"sigma_mm": sig})
    return d / "cloud_q.ply", int(bad.sum())


def errors_um(result: dict, truth: dict) -> tuple[list, list]:
    """(dD, dCD) in um of every found hole and its CD against the simulator's truth (matched by centre)."""
    import numpy as np

    th = truth["holes"]
    dd, dcd = [], []
    for h in result["holes"]:
        k = min(range(len(th)), key=lambda i: np.hypot(*(np.subtract(th[i]["center_mm"][:2], h["center_mm"][:2]))))
        dd.append(1e3 * (h["diameter_mm"] - th[k]["diameter_mm"]))
    for cd in result["critical_dimensions"]:
        h = result["holes"][cd["hole"]]
        k = min(range(len(th)), key=lambda i: np.hypot(*(np.subtract(th[i]["center_mm"][:2], h["center_mm"][:2]))))
        t = next(c for c in truth["critical_dimensions"] if c["hole"] == k)
        dcd.append(1e3 * (cd["distance_mm"] - t["distance_mm"]))
    return dd, dcd


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "cold_start.md")
    ap.add_argument("--baseline-src", type=Path, default=None,
                    help="another fusedge source tree (e.g. ../main/src) started against this one in the same run")
    args = ap.parse_args(argv)

    import json
    import os

    import fusedge

    subprocess.run([PY, "-m", "compileall", "-q", str(Path(fusedge.__file__).parent)], stdout=subprocess.DEVNULL,
                   check=True)
    envs = {"this code": None}
    if args.baseline_src is not None:
        base = args.baseline_src.resolve()
        subprocess.run([PY, "-m", "compileall", "-q", str(base / "fusedge")], stdout=subprocess.DEVNULL, check=True)
        envs = {"this code": dict(os.environ, PYTHONPATH=str(Path(fusedge.__file__).parent.parent)),
                f"`{args.baseline_src}`": dict(os.environ, PYTHONPATH=str(base))}
    with tempfile.TemporaryDirectory() as tmp:
        scenes = {}
        for name, size in (("800 x 600", (800, 600)), ("1600 x 1200", (1600, 1200))):
            d = Path(tmp) / name.replace(" ", "")
            subprocess.run([FUSEDGE, "sim", "plate", "--seed", "0", "--image-size", *map(str, size), "--out",
                            str(d)], stdout=subprocess.DEVNULL, check=True)
            scenes[name] = d
        big = scenes["1600 x 1200"]
        cloud_q, n_bad = quality_scene(big)
        cases = {"python -c pass (baseline)": [PY, "-c", "pass"],
                 "python -c 'import numpy, cv2' (baseline)": [PY, "-c", "import numpy, cv2"],
                 "fusedge --help": [FUSEDGE, "--help"],
                 "fusedge measure --help": [FUSEDGE, "measure", "--help"]}
        outs = {}  # case -> the folder its result.json is in
        for name, d in scenes.items():
            k = f"fusedge measure, {name}"
            outs[k] = d / "out"
            cases[k] = [FUSEDGE, "measure", "--image", str(d / "image.png"), "--cloud", str(d / "cloud.ply"),
                        "--calib", str(d / "calib.json"), "--out", str(outs[k])]
        for pq in ("auto", "off"):
            k = f"fusedge measure, 1600 x 1200, cloud with sigma_mm, --point-quality {pq}"
            outs[k] = big / f"out-q-{pq}"
            cases[k] = [FUSEDGE, "measure", "--image", str(big / "image.png"), "--cloud", str(cloud_q), "--calib",
                        str(big / "calib.json"), "--out", str(outs[k]), "--point-quality", pq]
        pair = {}  # (what, code) -> command line, started by the same launcher for both trees
        pouts = {}
        if len(envs) > 1:
            for i, code in enumerate(envs):
                pair[("fusedge --help", code)] = [PY, "-c", LAUNCH, "--help"]
                pouts[("fusedge measure, 1600 x 1200", code)] = big / f"out-pair-{i}"
                pair[("fusedge measure, 1600 x 1200", code)] = [
                    PY, "-c", LAUNCH, "measure", "--image", str(big / "image.png"), "--cloud", str(big / "cloud.ply"),
                    "--calib", str(big / "calib.json"), "--out", str(pouts[("fusedge measure, 1600 x 1200", code)])]
        for cmd in cases.values():  # warm the file cache
            wall(cmd)
        for (_, code), cmd in pair.items():
            wall(cmd, envs[code])
        times = {k: [] for k in cases}
        job = {k: [] for k in outs}  # the job's own stage / overlay / load times of every run
        ptimes = {k: [] for k in pair}
        pcpu = {k: [] for k in pair}
        pjob = {k: [] for k in pouts}
        for _ in range(args.repeats):
            for k, cmd in cases.items():
                times[k].append(wall(cmd))
                if k in outs:
                    job[k].append(stage_s(outs[k]))
            for k, cmd in pair.items():
                ptimes[k].append(wall(cmd, envs[k[1]], pcpu[k]))
                if k in pouts:
                    pjob[k].append(stage_s(pouts[k]))
        in_process = {}
        for name, d in scenes.items():
            out = subprocess.run([PY, "-c", (
                "import json, sys; from fusedge.jobs.measure import measure_files; "
                f"r = measure_files(r'{d / 'image.png'}', r'{d / 'cloud.ply'}', r'{d / 'calib.json'}', r'{d / 'out2'}');"
                "print(json.dumps(r['timing_ms']))")], capture_output=True, text=True, check=True).stdout
            in_process[name] = json.loads(out)
        truth = json.loads((big / "truth.json").read_text())
        quality = {}
        for pq in ("auto", "off"):
            r = json.loads((outs[f"fusedge measure, 1600 x 1200, cloud with sigma_mm, --point-quality {pq}"]
                            / "result.json").read_text())
            quality[pq] = (*errors_um(r, truth), r)
        mask_ms = subprocess.run([PY, "-c", (
            "import time; from fusedge.io import read_cloud; from fusedge.measure.point_quality import point_quality_mask; "
            f"pc = read_cloud(r'{cloud_q}'); b = []\n"
            "for _ in range(5):\n    t = time.perf_counter(); k, _ = point_quality_mask(pc.quality); P = pc.points_mm[k]; "
            "b.append(time.perf_counter() - t)\nprint(1e3 * min(b))")], capture_output=True, text=True,
            check=True).stdout
    imp_job, top_job = import_ms("fusedge.jobs.measure")
    imp_cli, _ = import_ms("fusedge.cli.cmd_measure")

    med = statistics.median
    base = med(times["python -c pass (baseline)"])
    targets = {"fusedge --help": 0.3, "fusedge measure, 800 x 600": 0.6, "fusedge measure, 1600 x 1200": 0.6}
    lines = ["# Cold start of the command line", "",
             f"{datetime.date.today().isoformat()}; {machine_line()}; {args.repeats} runs each, interleaved.", "",
             "Each `fusedge measure` writes result.json, overlay.png, results.csv and results.dfq. \"Less stages\": "
             "the run's wall time less its own stage time (`timing_ms` preprocess + edges3d + edges2d_fit of the "
             "result.json it wrote), i.e. the start, the imports, the reading, the overlay, the exports and the exit: "
             "what the command adds to the measurement.", "",
             "| command (fresh process) | median s | min s | / python -c pass | less stages, median s | overlay ms | target s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for k, v in times.items():
        t = targets.get(k)
        rest = f"{med([w - j['stages'] for w, j in zip(v, job[k])]):.3f}" if k in job else ""
        ov = f"{1e3 * med([j['overlay'] for j in job[k]]):.0f}" if k in job else ""
        lines.append(f"| {k} | {med(v):.3f} | {min(v):.3f} | {med(v) / base:.1f} | {rest} | {ov} | "
                     f"{'' if t is None else f'{t:.1f}'} |")
    if ptimes:
        this, that = list(envs)
        lines += ["", f"This code against the code in {that}, same run, interleaved, both started as "
                  "`python -c \"from fusedge.cli.app import main; main()\" ...` (medians, s; CPU: the process's user + "
                  "system time, less sensitive to the load than the wall time; less stages: the wall time less the "
                  "run's own stage time, the part this benchmark's changes own):", "",
                  "| command | this code wall | that code wall | ratio | this code less stages | that code less stages | ratio | this code CPU | that code CPU | CPU ratio | overlay ms this / that |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for what in dict.fromkeys(w for w, c in ptimes if c == that):
            a, b = med(ptimes[(what, this)]), med(ptimes[(what, that)])
            ca, cb = med(pcpu[(what, this)]), med(pcpu[(what, that)])
            if (what, this) in pjob:
                ra = med([w - j["stages"] for w, j in zip(ptimes[(what, this)], pjob[(what, this)])])
                rb = med([w - j["stages"] for w, j in zip(ptimes[(what, that)], pjob[(what, that)])])
                oa = 1e3 * med([j["overlay"] for j in pjob[(what, this)]])
                ob = 1e3 * med([j["overlay"] for j in pjob[(what, that)]])
                extra = f"{ra:.3f} | {rb:.3f} | {ra / rb:.2f} |"
                ovs = f"{oa:.0f} / {ob:.0f} ({oa / ob:.2f})"
            else:
                extra, ovs = " |  |  |", ""
            lines.append(f"| {what} | {a:.3f} | {b:.3f} | {a / b:.2f} | {extra} {ca:.3f} | {cb:.3f} | {ca / cb:.2f} | {ovs} |")
    lines += ["", f"Import time (`-X importtime`, one run): the measure command's module `fusedge.cli.cmd_measure` "
              f"(typer and the CLI) {imp_cli:.0f} ms; the measure job "
              f"`fusedge.jobs.measure` {imp_job:.0f} ms, of which "
              + ", ".join(f"`{n}` {c:.0f} ms" for n, c in top_job) + ".", "",
              "Inside `fusedge measure` (the job's own `timing_ms`, one in-process run, ms): "
              + "; ".join(f"{name}: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()) for name, t in in_process.items())
              + ".", ""]
    # Where the end-to-end time goes (1600 x 1200): numpy + cv2, the job's own stages and overlay, the rest
    # (the interpreter, the CLI and stage imports, reading the files' headers, the exports, result.json, exit).
    bk = "fusedge measure, 1600 x 1200"
    e2e = med(times[bk])
    npcv = med(times["python -c 'import numpy, cv2' (baseline)"])
    st = med([j["stages"] for j in job[bk]])
    ov = med([j["overlay"] for j in job[bk]])
    ld = med([j["load"] for j in job[bk]])
    lines += [f"Budget of `{bk}` (s, medians of the timed runs): end to end {e2e:.3f} = import numpy, cv2 {npcv:.3f} "
              f"+ the job's stages {st:.3f} + its overlay {ov:.3f} + the reading {ld:.3f} + the rest "
              f"{e2e - npcv - st - ov - ld:.3f} (the interpreter, the other imports, the exports, result.json, exit). "
              f"Bytecode compiled first{' (PYTHONDONTWRITEBYTECODE is set here)' if os.environ.get('PYTHONDONTWRITEBYTECODE') else ''}.", ""]
    qa, qo = quality["auto"], quality["off"]
    fmt = lambda v: ", ".join(f"{x:+.2f}" for x in v) or "none measured"  # noqa: E731
    pqb = qa[2]["cloud"].get("point_quality", {})
    lines += ["Point quality (issue 17), the 1600 x 1200 scene with a per-point `sigma_mm` and a band over 30 % of the "
              f"part raised by 0.3 +- 0.1 mm with a sigma 20 x the others' ({n_bad} points): `--point-quality auto` "
              f"rejected {pqb.get('n_rejected')} points ({pqb.get('rule')}), dD um {fmt(qa[0])}, dCD um {fmt(qa[1])}, "
              f"verdicts {', '.join(f['verdict'] for f in qa[2]['holes'] + qa[2]['critical_dimensions'])}; "
              f"`off`: dD um {fmt(qo[0])}, dCD um {fmt(qo[1])}, verdicts "
              f"{', '.join(f['verdict'] for f in qo[2]['holes'] + qo[2]['critical_dimensions'])}. The rejection "
              f"itself (the mask and the copy of the kept points, in process): {float(mask_ms):.1f} ms.", ""]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
