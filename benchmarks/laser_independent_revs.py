"""The independent renderer's laser scans through several revisions of the pipeline, per view (ends11).

    nice .venv/bin/python benchmarks/laser_independent_revs.py --scans DIR --seeds 1 3 5 ... \\
        --rev aa586f5 --rev 7ef4138 --rev HEAD [--out DIR] [--report-only] [--write FILE]

The scans are rendered once (``benchmarks/laser_independent.py --render-only --only SEEDS --out
SCANS``); each revision's ``src/`` is taken by ``git archive`` into ``OUT/<rev>/src`` (``HEAD``: this
working tree) and ``benchmarks/laser_independent.py --reuse`` of THIS tree evaluates the same scans
with it first on ``PYTHONPATH`` (the scans linked into ``OUT/<rev>/sceneN``, the reconstructions and
``rows.jsonl`` there), one process at a time.  The report: per scene and view the rotation /
translation error against the renderer's truth with the view's verdict, for every revision, and per
revision the silently wrong scenes and views (verdict ok, beyond 0.05 deg / 0.1 mm).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_line  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
ROT, TR = 0.05, 0.1
FILES = ("laser.json", "truth.json", "truth_height.tiff", "view0", "view1", "view2", "view3")


def evaluate(rev: str, seeds: list, scans: Path, out: Path) -> None:
    d = out / rev
    src = REPO / "src"
    if rev != "HEAD":
        src = d / "src"
        if not src.is_dir():
            d.mkdir(parents=True, exist_ok=True)
            arc = subprocess.run(["git", "-C", str(REPO), "archive", rev, "src"], check=True, capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", str(d)], input=arc, check=True)
    for s in seeds:
        sd = d / f"scene{s}"
        sd.mkdir(parents=True, exist_ok=True)
        for f in FILES:
            if not (sd / f).exists():
                os.symlink(scans / f"scene{s}" / f, sd / f)
        env = dict(os.environ, PYTHONPATH=str(src))
        subprocess.run(["nice", "-n", "10", sys.executable, str(REPO / "benchmarks" / "laser_independent.py"), "--reuse",
                        "--only", str(s), "--out", str(d)], env=env, check=False, capture_output=True)


def rows_of(d: Path) -> dict:
    log = d / "rows.jsonl"
    if not log.is_file():
        return {}
    return {r["seed"]: r for r in map(json.loads, log.read_text().splitlines())}


def cell(r) -> str:
    if r is None:
        return "-"
    if "reg" not in r:
        return f"exit {r['rc']}"
    vs = r.get("view_verdicts") or ["?"] * len(r["reg"])
    tag = " (refused; poses with the tolerances 0)" if r["rc"] == 3 else ""
    return "<br>".join(f"{a:.3f} / {m:.3f} {'**' + v + '**' if v == 'ok' and (a > ROT or m > TR) else v}"
                       for (a, m), v in zip(r["reg"], vs)) + tag


def counts(rows: list) -> str:
    acc = [r for r in rows if r["rc"] == 0 and "reg" in r]
    views = [(x, v) for r in acc for x, v in zip(r["reg"], r["view_verdicts"])]
    sw_v = sum(v == "ok" and (a > ROT or m > TR) for (a, m), v in views)
    within = sum(a <= ROT and m <= TR for (a, m), _ in views)
    ok_right = sum(v == "ok" and a <= ROT and m <= TR for (a, m), v in views)
    sw_s = sum(any(v == "ok" and (a > ROT or m > TR) for (a, m), v in zip(r["reg"], r["view_verdicts"]))
               and r.get("verdict") == "ok" for r in acc)
    ref = [r for r in rows if r["rc"] == 3]
    ref_right = sum("reg" in r and max(a for a, _ in r["reg"]) <= ROT and max(m for _, m in r["reg"]) <= TR for r in ref)
    return (f"{len(rows)} scans: refused {len(ref)} ({ref_right} of them within 0.05 deg / 0.1 mm), accepted {len(acc)}; "
            f"accepted views within 0.05 deg / 0.1 mm {within} of {len(views)}, ok and right {ok_right}, "
            f"**silently wrong views {sw_v}**, silently wrong scans (verdict ok) {sw_s}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--rev", action="append", required=True)
    ap.add_argument("--out", type=Path, default=Path("/tmp/laser_independent_revs"))
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--write", type=Path, default=None)
    args = ap.parse_args()
    if not args.report_only:
        for rev in args.rev:
            evaluate(rev, args.seeds, args.scans.resolve(), args.out)
    rows = {rev: rows_of(args.out / rev) for rev in args.rev}
    now = datetime.datetime.now(datetime.timezone.utc)
    L = [f"# Independent laser scans through several revisions -- {now:%Y-%m-%d %H:%M} UTC", "",
         f"machine: {machine_line()}", "",
         f"Scans: `benchmarks/laser_independent.py --render-only --only {' '.join(map(str, args.seeds))}` (the "
         "renderer's scenes of those seeds), each reconstructed with the defaults by every revision "
         f"({', '.join(f'`{r}`' for r in args.rev)}; `benchmarks/laser_independent_revs.py`). Per view 1-3: rotation deg / "
         "translation mm against the renderer's truth, the view's verdict (**ok** in bold where beyond 0.05 deg / 0.1 mm: "
         "silently wrong).", "",
         "| scene | seed | " + " | ".join(args.rev) + " |", "|---|---|" + "---|" * len(args.rev)]
    for s in args.seeds:
        name = next((rows[r][s]["scene"] for r in args.rev if s in rows[r]), "?")
        L.append(f"| {name} | {s} | " + " | ".join(cell(rows[r].get(s)) for r in args.rev) + " |")
    L += [""] + [f"* `{r}`: " + counts([rows[r][s] for s in args.seeds if s in rows[r]]) for r in args.rev]
    text = "\n".join(L) + "\n"
    print(text)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
