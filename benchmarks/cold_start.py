"""Cold start of the command line (issue 16): `fusedge --help` <= 0.3 s, `fusedge measure` end to end <= 0.6 s.

Each command runs as a fresh process, ``--repeats`` times interleaved with two baselines measured in
the same run: a bare interpreter (``python -c pass``) and ``python -c "import numpy, cv2"`` (the least
any measuring command must import). The table gives the median wall time of each, the ratio of each
command to the interpreter baseline, and the import time of the measuring path alone (``-X importtime``
of the measure job). The machine line gives the load: on a shared machine the absolute times scale with it.
The package's bytecode is compiled first, as ``pip install`` does: with PYTHONDONTWRITEBYTECODE set (this
workplace sets it) a source checkout would otherwise recompile every fusedge module on every start.

    .venv/bin/python benchmarks/cold_start.py [--repeats 7] [--baseline-src ../main/src] [--out benchmarks/results/cold_start.md]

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "cold_start.md")
    ap.add_argument("--baseline-src", type=Path, default=None,
                    help="another fusedge source tree (e.g. ../main/src) started against this one in the same run")
    args = ap.parse_args(argv)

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
        cases = {"python -c pass (baseline)": [PY, "-c", "pass"],
                 "python -c 'import numpy, cv2' (baseline)": [PY, "-c", "import numpy, cv2"],
                 "fusedge --help": [FUSEDGE, "--help"],
                 "fusedge measure --help": [FUSEDGE, "measure", "--help"]}
        for name, d in scenes.items():
            cases[f"fusedge measure, {name}"] = [FUSEDGE, "measure", "--image", str(d / "image.png"), "--cloud",
                                                 str(d / "cloud.ply"), "--calib", str(d / "calib.json"), "--out",
                                                 str(d / "out")]
        pair = {}  # (what, code) -> command line, started by the same launcher for both trees
        if len(envs) > 1:
            big = scenes["1600 x 1200"]
            for code in envs:
                pair[("fusedge --help", code)] = [PY, "-c", LAUNCH, "--help"]
                pair[("fusedge measure, 1600 x 1200", code)] = [
                    PY, "-c", LAUNCH, "measure", "--image", str(big / "image.png"), "--cloud", str(big / "cloud.ply"),
                    "--calib", str(big / "calib.json"), "--out", str(big / f"out-{len(code)}")]
        for cmd in cases.values():  # warm the file cache
            wall(cmd)
        for (_, code), cmd in pair.items():
            wall(cmd, envs[code])
        times = {k: [] for k in cases}
        ptimes = {k: [] for k in pair}
        pcpu = {k: [] for k in pair}
        for _ in range(args.repeats):
            for k, cmd in cases.items():
                times[k].append(wall(cmd))
            for k, cmd in pair.items():
                ptimes[k].append(wall(cmd, envs[k[1]], pcpu[k]))
        in_process = {}
        for name, d in scenes.items():
            out = subprocess.run([PY, "-c", (
                "import json, sys; from fusedge.jobs.measure import measure_files; "
                f"r = measure_files(r'{d / 'image.png'}', r'{d / 'cloud.ply'}', r'{d / 'calib.json'}', r'{d / 'out2'}');"
                "print(json.dumps(r['timing_ms']))")], capture_output=True, text=True, check=True).stdout
            in_process[name] = __import__("json").loads(out)
    imp_job, top_job = import_ms("fusedge.jobs.measure")
    imp_cli, _ = import_ms("fusedge.cli.app")

    base = statistics.median(times["python -c pass (baseline)"])
    targets = {"fusedge --help": 0.3, "fusedge measure, 800 x 600": 0.6, "fusedge measure, 1600 x 1200": 0.6}
    lines = [f"# Cold start of the command line", "",
             f"{datetime.date.today().isoformat()}; {machine_line()}; {args.repeats} runs each, interleaved.", "",
             "| command (fresh process) | median s | min s | / python -c pass | target s |",
             "|---|---:|---:|---:|---:|"]
    for k, v in times.items():
        t = targets.get(k)
        lines.append(f"| {k} | {statistics.median(v):.3f} | {min(v):.3f} | {statistics.median(v) / base:.1f} | "
                     f"{'' if t is None else f'{t:.1f}'} |")
    if ptimes:
        this, that = list(envs)
        lines += ["", f"This code against the code in {that}, same run, interleaved, both started as "
                  "`python -c \"from fusedge.cli.app import main; main()\" ...` (medians, s; CPU: the process's user + "
                  "system time, less sensitive to the load than the wall time):", "",
                  "| command | this code wall | that code wall | ratio | this code CPU | that code CPU | CPU ratio |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for what in dict.fromkeys(w for w, _ in ptimes):
            a, b = statistics.median(ptimes[(what, this)]), statistics.median(ptimes[(what, that)])
            ca, cb = statistics.median(pcpu[(what, this)]), statistics.median(pcpu[(what, that)])
            lines.append(f"| {what} | {a:.3f} | {b:.3f} | {a / b:.2f} | {ca:.3f} | {cb:.3f} | {ca / cb:.2f} |")
    lines += ["", f"Import time (`-X importtime`, one run): `fusedge.cli.app` {imp_cli:.0f} ms; the measure job "
              f"`fusedge.jobs.measure` {imp_job:.0f} ms, of which "
              + ", ".join(f"`{n}` {c:.0f} ms" for n, c in top_job) + ".", "",
              "Inside `fusedge measure` (the job's own `timing_ms`, one in-process run, ms): "
              + "; ".join(f"{name}: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()) for name, t in in_process.items())
              + ".", ""]
    # Where the end-to-end time goes (1600 x 1200): numpy + cv2, the job's own stages and overlay, the rest
    # (the interpreter, the CLI and stage imports, reading the files' headers, the exports, result.json, exit).
    big = "1600 x 1200"
    e2e = statistics.median(times[f"fusedge measure, {big}"])
    npcv = statistics.median(times["python -c 'import numpy, cv2' (baseline)"])
    job = in_process[big]["total"] / 1e3 + in_process[big].get("overlay", 0.0) / 1e3
    lines += [f"Budget of `fusedge measure`, {big} (s): end to end {e2e:.3f} = import numpy, cv2 {npcv:.3f} + the "
              f"job's load, stages and overlay {job:.3f} (one in-process run) + the rest {e2e - npcv - job:.3f} "
              "(the other imports, the exports, result.json, exit). Bytecode compiled first"
              f"{' (PYTHONDONTWRITEBYTECODE is set here)' if os.environ.get('PYTHONDONTWRITEBYTECODE') else ''}.", ""]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
