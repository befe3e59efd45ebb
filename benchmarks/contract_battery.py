"""The contract battery as the user meets it (issue 14): every bad-input case of tests/contract/battery.py
run as a fresh `fusedge` process, the heavy ones included, plus a full disk for every command that writes.

Counts what breaks the contract (targets 0): tracebacks, partial outputs (the output folder, a changed
file or a temporary file left behind), slow failures (a refusal before the work that takes more than
3 s beyond the start-up of a bare interpreter, ``python -c pass``, measured in the same run), wrong exit
codes and messages that are not one line naming the file or the option. A full disk is simulated with
a file-size limit (``RLIMIT_FSIZE``: writes fail with "File too large") at several sizes, first into a
new folder (nothing may be left) and then over a complete previous result (it must stay untouched).

    .venv/bin/python benchmarks/contract_battery.py [--out benchmarks/results/contract.md] [--only SUB[,SUB...]]
        [--no-disk] [--times]
"""

from __future__ import annotations

import argparse
import os
import datetime
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "contract"))
from _machine import machine_line  # noqa: E402
from battery import CASES, make_inputs, snapshot, violations  # noqa: E402

PY = sys.executable
FUSEDGE = str(Path(PY).with_name("fusedge"))
SLOW_S = 3.0
#: Commands that write an output folder, each with a small valid command line (``{in}`` inputs).
WRITERS = {
    "sim plate": ["sim", "plate", "--image-size", "400", "300"],
    "sim block": ["sim", "block"],
    "sim fringe": ["sim", "fringe", "--image-size", "160", "120"],
    "sim laser": ["sim", "laser", "--views", "1", "--frames", "4", "--width", "160", "--height", "120"],
    "sim calibration camera": ["sim", "calibration", "camera", "--views", "3"],
    "sim calibration fringe": ["sim", "calibration", "fringe", "--views", "3", "--image-size", "320", "240"],
    "measure": ["measure", "--image", "{in}/plate/image.png", "--cloud", "{in}/plate/cloud.ply", "--calib",
                "{in}/plate/calib.json"],
    "fuse": ["fuse", "--range", "{in}/block/range.tiff", "--intensity", "{in}/block/intensity.png"],
    "repeat": ["repeat", "--manifest", "{in}/two"],
    "reconstruct laser": ["reconstruct", "laser", "{in}/laser", "--calib", "{in}/laser/laser.json"],
    "reconstruct fringe": ["reconstruct", "fringe", "{in}/fringe", "--calib", "{in}/fringe/FRINGE.json"],
    "reconstruct fringe --frames": ["reconstruct", "fringe", "{in}/fringe", "--frames", "p0016_s*.png"],
    "demo": ["demo"],
}
LIMITS = (1_000, 20_000, 200_000, 2_000_000)


def run(argv, *, fsize=None) -> tuple[int, str, float]:
    pre = (lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))) if fsize else None
    tic = time.perf_counter()
    p = subprocess.run([FUSEDGE, *argv], capture_output=True, text=True, preexec_fn=pre)
    return p.returncode, p.stderr, time.perf_counter() - tic


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "results" / "contract.md")
    ap.add_argument("--only", default="", help="Run only the cases whose id contains one of these "
                    "(comma separated; also filters the full-disk commands).")
    ap.add_argument("--no-disk", action="store_true", help="Skip the full-disk runs.")
    ap.add_argument("--times", action="store_true", help="List every case's exit code and time in the result file.")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="Start no further case after this many seconds (the table then says how many ran).")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()

    def over(share: float = 1.0) -> bool:  # the bad-input cases get 60 % of a budget, the full disk the rest
        return args.budget_s is not None and time.perf_counter() - t0 > share * args.budget_s

    from fusedge.cli.app import run as run_in_process

    def quiet(a):
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):
            return run_in_process([str(x) for x in a])

    root = Path(tempfile.mkdtemp(prefix="contract-"))
    try:
        inputs = make_inputs(root / "in", quiet)
        shutil.copytree(inputs / "plate", inputs / "two" / "c0")
        assert quiet(["sim", "plate", "--seed", "3", "--texture", "plain", "--image-size", "800", "600",
                      "--noise-seed", "7", "--out", inputs / "two" / "c1"]) == 0
        base = statistics.median([_bare() for _ in range(5)])
        rows, bad_cases = [], []
        stats = {k: 0 for k in ("cases", "kept", "tracebacks", "partial", "slow", "other")}
        worst = (0.0, "")
        only = [w for w in args.only.split(",") if w]
        todo = [c for c in CASES if not only or any(w in c.id for w in only)]
        if args.budget_s is not None:  # every kind of case early on: a stride through the list
            todo = [todo[i] for s in range(5) for i in range(s, len(todo), 5)]
        for case in todo:
            if over(0.6):
                break
            tmp = root / "t" / case.id.replace("/", "_")
            tmp.mkdir(parents=True)
            before = snapshot(inputs, tmp)
            code, err, wall = run(case.argv(inputs, tmp))
            bad = violations(case, code, err, case.out_path(inputs, tmp), before, snapshot(inputs, tmp))
            net = wall - base
            if case.before_work and net > SLOW_S:
                bad.append(f"slow: {net:.1f} s after start-up")
            if case.before_work and net > worst[0]:
                worst = (net, case.id)
            _count(stats, bad)
            rows.append((case.id, code, net, bad))
            if bad:
                bad_cases.append((case.id, bad, err.strip().splitlines()[-1:] or [""]))
        disk = {k: 0 for k in ("runs", "kept", "tracebacks", "partial", "other")}
        writers = {} if args.no_disk else {k: v for k, v in WRITERS.items() if not only or any(w in k for w in only)}
        n_disk = len(writers) * len(LIMITS) * 2
        for name, cmd in writers.items():
            cmd = [a.replace("{in}", str(inputs)) for a in cmd]
            for fsize in LIMITS:
                for previous in (False, True):
                    if over():
                        break
                    tmp = root / "disk" / f"{name.replace(' ', '_')}-{fsize}-{int(previous)}"
                    tmp.mkdir(parents=True)
                    out = tmp / "out"
                    if previous:
                        c0, e0, _ = run([*cmd, "--out", str(out)])
                        if c0 not in (0, 1):  # no previous result to keep: say so, go on with the others
                            disk["runs"] += 1
                            disk["other"] += 1
                            bad_cases.append((f"full disk {fsize} B: {name} (over a previous result)",
                                              [f"the valid run that makes the previous result exited {c0}"],
                                              e0.strip().splitlines()[-1:] or [""]))
                            continue
                    before = snapshot(tmp)
                    code, err, _ = run([*cmd, "--out", str(out)], fsize=fsize)
                    disk["runs"] += 1
                    bad = []
                    if "Traceback" in err:
                        bad.append("traceback")
                    if code in (0, 1):
                        pass  # it all fitted
                    elif code != 2 or len(err.strip().splitlines()) != 1:
                        bad.append(f"exit {code}, {len(err.strip().splitlines())} lines")
                    elif previous and snapshot(tmp) != before:
                        bad.append("partial output: the previous result changed")
                    elif not previous and (out.exists() or any(tmp.iterdir())):
                        bad.append("partial output: something was left")
                    key = ("tracebacks" if "traceback" in bad else "partial" if any("partial" in b for b in bad)
                           else "other" if bad else "kept")
                    disk[key] += 1
                    if bad:
                        bad_cases.append((f"full disk {fsize} B: {name}{' (over a previous result)' if previous else ''}",
                                          bad, err.strip().splitlines()[-1:] or [""]))
        ran = (stats["cases"], len(todo), disk["runs"], n_disk)
        _write(args.out, stats, disk, rows if args.times else None, bad_cases, base, worst, ran,
               selection=(args.only, args.no_disk), nets=sorted(r[2] for r in rows))
        print(args.out.read_text())
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


def _bare() -> float:
    tic = time.perf_counter()
    subprocess.run([PY, "-c", "pass"], check=True)
    return time.perf_counter() - tic


def _count(stats, bad):
    stats["cases"] += 1
    if not bad:
        stats["kept"] += 1
    stats["tracebacks"] += any(b == "traceback" for b in bad)
    stats["partial"] += any(b.startswith("partial") for b in bad)
    stats["slow"] += any(b.startswith("slow") for b in bad)
    stats["other"] += any(not (b == "traceback" or b.startswith(("partial", "slow"))) for b in bad)


def _write(path: Path, stats, disk, rows, bad_cases, base, worst, ran, *, selection=("", False), nets=()):
    lines = [
        "# The contract battery: bad input never crashes, never half-writes, fails in seconds",
        "",
        f"{datetime.date.today().isoformat()}; {machine_line()}; a bare interpreter starts in {base:.2f} s "
        "(subtracted from every time below).",
        "",
        "Every case is a fresh `fusedge` process (`benchmarks/contract_battery.py`; the cases: "
        "`tests/contract/battery.py`).",
        "",
        *([f"Partial run (time budget): {ran[0]} of {ran[1]} bad-input cases, {ran[2]} of {ran[3]} full-disk runs.", ""]
          if ran[0] < ran[1] or ran[2] < ran[3] else []),
        *([f"Selection: {f'the cases whose id contains one of `{selection[0]}`' if selection[0] else 'every case'}"
           f"{'; no full-disk run' if selection[1] else ''} (`{' '.join(filter(None, [f'--only {selection[0]}' if selection[0] else '', '--no-disk' if selection[1] else '']))}`).", ""]
          if selection[0] or selection[1] else []),
        "| bad-input cases | kept the contract | tracebacks | partial outputs | slow failures (> 3 s) | other |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {stats['cases']} | {stats['kept']} | {stats['tracebacks']} | {stats['partial']} | {stats['slow']} | "
        f"{stats['other']} |",
        "",
        f"Time to the refusal beyond start-up: median {statistics.median(nets) if nets else 0:.2f} s, "
        f"slowest {worst[0]:.2f} s ({worst[1]}).",
        "",
    ]
    if not selection[1]:
        lines += [
            f"Full disk (a file-size limit of {', '.join(f'{n:,} B' for n in LIMITS)}; each into a new folder and over "
            "a complete previous result):",
            "",
            "| runs | kept the contract | tracebacks | partial outputs | other |",
            "|---:|---:|---:|---:|---:|",
            f"| {disk['runs']} | {disk['kept']} | {disk['tracebacks']} | {disk['partial']} | {disk['other']} |",
            "",
        ]
    if rows:
        lines += ["| case | exit | s beyond start-up |", "|---|---:|---:|"]
        lines += [f"| `{cid}` | {code} | {net:.2f} |" for cid, code, net, _ in rows]
        lines.append(f"\n(load at the end: {os.getloadavg()[0]:.1f})\n")
    if bad_cases:
        lines += ["Cases that broke the contract:", ""]
        lines += [f"- `{cid}`: {'; '.join(b)} (`{e[0][:160]}`)" for cid, b, e in bad_cases]
    else:
        lines.append("No case broke the contract.")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
