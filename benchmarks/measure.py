"""Benchmark of `fusedge measure` against the simulators' truth (issue 10: the set-ups real lines use).

Three groups of plate scenes, each cycling the textures (plain, fibre, shiny) and alternating the side
face (visible, hidden): a table behind the plate, a void behind it, and back-lit (a bright background,
table and void alternating). Per group: holes and boundaries found, |diameter| and |CD| errors (all
found features, and those with verdict ok), doubtful features, and the silently wrong count (exit 0,
verdict ok, error > 10 um). Then a 30-capture repeatability study of one fibre plate with a visible
side face (std and bias against the truth), the fringe chain (`sim fringe` -> `reconstruct fringe` ->
`measure`, dark and bright table) and speed per stage (fused against 2d on the table scenes, in the
same process).

    .venv/bin/python benchmarks/measure.py [--per-group 20] [--repeat-runs 30] [--size 1600 1200] [--jobs 2]

Prints markdown tables (machine and date first) and writes them to benchmarks/results/measure.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fusedge.io.calibration import camera_from_dict
from fusedge.measure.config import MeasureConfig
from fusedge.measure.pipeline import measure_part
from fusedge.measure.repeat import repeat_stats, sim_crb, simulated_runs
from fusedge.sim.plate import simulate_plate

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)

TEXTURES = ("plain", "fibre", "shiny")
GROUPS = {"table": (100, {"background": "table"}), "void": (300, {"background": "void"}),
          "back-lit": (500, {"backlight": True})}
WRONG_MM = 0.010  # "silently wrong": exit 0, verdict ok, error beyond this


def scene_setup(group: str, k: int) -> tuple[int, dict]:
    base, kw = GROUPS[group]
    kw = dict(kw, texture=TEXTURES[k % 3], side_face=("visible", "hidden")[(k // 3) % 2])
    if group == "back-lit":
        kw["background"] = ("table", "void")[k % 2]
    return base + k, kw


def hole_found(truth_hole, holes):
    """Index of the measured hole whose centre lies near the truth hole's (within a quarter of its
    radius, at least 0.3 mm), or None."""
    c = np.asarray(truth_hole["center_mm"], float)
    dist = [np.linalg.norm(np.asarray(x.center_mm) - c) for x in holes]
    if not dist or min(dist) > max(0.3, 0.25 * truth_hole["diameter_mm"] / 2):
        return None
    return int(np.argmin(dist))


def line_found(truth_line, lines, frame_tol_mm=0.5, angle_tol_deg=2.0):
    """Index of the measured line near the truth line (angle and offset; errors are judged on the CDs), or None."""
    p = np.asarray(truth_line["point_mm"], float)
    d = np.asarray(truth_line["direction"], float)
    for j, ln in enumerate(lines):
        cosang = abs(float(np.asarray(ln.direction) @ d))
        rel = p - np.asarray(ln.point_mm)
        off = np.linalg.norm(rel - (rel @ ln.direction) * np.asarray(ln.direction))
        if cosang > np.cos(np.radians(angle_tol_deg)) and off < frame_tol_mm:
            return j
    return None


def score(scene, m) -> dict:
    """Features of one scene against the truth: found flags, errors (mm) and verdicts."""
    tr = scene.truth
    exit0 = bool(m.holes)  # `fusedge measure` exits 3 when no hole is found
    out = {"holes": 0, "n_holes": len(tr["holes"]), "line": False, "D": [], "CD": [], "wrong": 0,
           "flagged_wrong": 0, "doubtful": 0, "n_features": 0}
    j = line_found(tr["lines"][0], m.lines)
    out["line"] = j is not None
    for i, h in enumerate(tr["holes"]):
        k = hole_found(h, m.holes)
        if k is None:
            continue
        out["holes"] += 1
        hk = m.holes[k]
        out["D"].append((hk.diameter_mm - h["diameter_mm"], hk.verdict))
        tcd = [cd for cd in tr["critical_dimensions"] if cd["hole"] == i][0]
        mcd = [x for x in m.critical_dimensions if x["hole"] == k and x["line"] == j] if j is not None else []
        if mcd:
            out["CD"].append((mcd[0]["distance_mm"] - tcd["distance_mm"], mcd[0]["verdict"]))
    out["features"] = [{"kind": "hole", "err_mm": float(hk.diameter_mm - tr["holes"][i]["diameter_mm"]),
                        "verdict": hk.verdict, "quality": {k: v for k, v in hk.quality.items() if k != "edge_choice"}}
                       for i, h in enumerate(tr["holes"]) for hk in m.holes
                       if np.linalg.norm(np.asarray(hk.center_mm) - np.asarray(h["center_mm"])) < 0.3]
    if j is not None:
        q = m.lines[j].quality
        cds = [e for e, _ in out["CD"]]
        out["features"].append({"kind": "line", "err_mm": float(max(cds, key=abs)) if cds else None,
                                "verdict": m.lines[j].verdict,
                                "quality": {k: v for k, v in q.items() if k != "edge_choice"}})
    for err, verdict in out["D"] + out["CD"]:
        out["n_features"] += 1
        out["doubtful"] += verdict != "ok"
        if abs(err) > WRONG_MM:
            if exit0 and verdict == "ok":
                out["wrong"] += 1
            else:
                out["flagged_wrong"] += 1
    return out


def pct(vals, q):
    a = np.abs(np.asarray([v for v in vals], float))
    return float(np.percentile(a, q)) if len(a) else float("nan")


def run_scene(group: str, k: int, size) -> dict:
    """One scene of a group: measured (fused; on table scenes also the 2d mode, the speed baseline) and scored."""
    seed, kw = scene_setup(group, k)
    s = simulate_plate(seed, image_size=tuple(size), **kw)
    cam = camera_from_dict(s.calib)
    t0, c0 = time.perf_counter(), time.process_time()
    m = measure_part(s.image, s.cloud_mm, cam)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r = score(s, m)
    r.update(seed=seed, **kw, strip_px=s.truth["params"]["image"]["side_face_strip_mm"] / s.truth["mm_per_px"],
             n_points=len(s.cloud_mm), wall=wall, cpu=cpu, stages=m.timing_ms)
    if group == "table":  # the conventional method on the same scenes: the speed baseline
        t0, c0 = time.perf_counter(), time.process_time()
        measure_part(s.image, s.cloud_mm, cam, config=MeasureConfig(mode="2d"))
        r.update(wall_2d=time.perf_counter() - t0, cpu_2d=time.process_time() - c0)
    print(f"{group} seed {seed} {kw['texture']} {kw['side_face']} {kw.get('background')}: holes {r['holes']}/"
          f"{r['n_holes']} line {r['line']} dD {[round(1e3 * e, 1) for e, _ in r['D']]} "
          f"dCD {[round(1e3 * e, 1) for e, _ in r['CD']]} doubtful {r['doubtful']} wrong {r['wrong']}",
          file=sys.stderr, flush=True)
    return r


def run_groups(per_group: int, size, lines: list, jobs: int = 1) -> tuple[dict, list]:
    acc, timings = {}, []
    specs = [(g, k, tuple(size)) for g in GROUPS for k in range(per_group)]
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as ex:
            done = list(ex.map(run_scene, *zip(*specs)))
    else:
        done = [run_scene(*sp) for sp in specs]
    for group in GROUPS:
        rows = [r for sp, r in zip(specs, done) if sp[0] == group]
        acc[group] = rows
        timings += rows
    lines += ["## Accuracy against truth, by set-up (um)", "",
              f"{per_group} scenes per group, textures plain / fibre / shiny in turn, side face visible / hidden in "
              "turn (back-lit: table and void in turn). Errors over every found feature; 'ok only': features whose "
              "verdict is ok. Silently wrong: exit 0, verdict ok, |error| > 10 um.", "",
              "| group | holes found | boundaries found | median abs dD | p90 abs dD | median abs dCD | p90 abs dCD | "
              "ok only: p90 dD / dCD | doubtful features | wrong but doubtful | silently wrong |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for group, rows in list(acc.items()) + [("all", [r for rr in acc.values() for r in rr])]:
        nh = sum(r["n_holes"] for r in rows)
        fh = sum(r["holes"] for r in rows)
        fl = sum(r["line"] for r in rows)
        D = [e for r in rows for e, _ in r["D"]]
        CD = [e for r in rows for e, _ in r["CD"]]
        Dok = [e for r in rows for e, v in r["D"] if v == "ok"]
        CDok = [e for r in rows for e, v in r["CD"] if v == "ok"]
        nf = sum(r["n_features"] for r in rows)
        lines.append(f"| {group} | {fh}/{nh} ({100 * fh / max(nh, 1):.0f} %) | {fl}/{len(rows)} "
                     f"({100 * fl / max(len(rows), 1):.0f} %) | {1e3 * pct(D, 50):.2f} | {1e3 * pct(D, 90):.2f} | "
                     f"{1e3 * pct(CD, 50):.2f} | {1e3 * pct(CD, 90):.2f} | {1e3 * pct(Dok, 90):.2f} / "
                     f"{1e3 * pct(CDok, 90):.2f} | {sum(r['doubtful'] for r in rows)}/{nf} | "
                     f"{sum(r['flagged_wrong'] for r in rows)} | {sum(r['wrong'] for r in rows)} |")
    allrows = [r for rr in acc.values() for r in rr]
    lines += ["", "By side face (all groups):", "",
              "| side face | scenes | strip px (median, range) | p90 abs dD | p90 abs dCD | doubtful features | "
              "silently wrong |", "|---|---|---|---|---|---|---|"]
    for face in ("visible", "hidden"):
        rows = [r for r in allrows if r["side_face"] == face]
        st = [r["strip_px"] for r in rows]
        if not rows:
            continue
        lines.append(f"| {face} | {len(rows)} | {np.median(st):.1f} ({min(st):.1f} .. {max(st):.1f}) | "
                     f"{1e3 * pct([e for r in rows for e, _ in r['D']], 90):.2f} | "
                     f"{1e3 * pct([e for r in rows for e, _ in r['CD']], 90):.2f} | "
                     f"{sum(r['doubtful'] for r in rows)}/{sum(r['n_features'] for r in rows)} | "
                     f"{sum(r['wrong'] for r in rows)} |")
    lines += ["", "By texture (all groups):", "", "| texture | holes found | p90 abs dD | p90 abs dCD | doubtful features |",
              "|---|---|---|---|---|"]
    for tex in TEXTURES:
        rows = [r for r in allrows if r["texture"] == tex]
        lines.append(f"| {tex} | {sum(r['holes'] for r in rows)}/{sum(r['n_holes'] for r in rows)} | "
                     f"{1e3 * pct([e for r in rows for e, _ in r['D']], 90):.2f} | "
                     f"{1e3 * pct([e for r in rows for e, _ in r['CD']], 90):.2f} | "
                     f"{sum(r['doubtful'] for r in rows)}/{sum(r['n_features'] for r in rows)} |")
    return acc, timings


def speed_table(rows, lines):
    table = [r for r in rows if "wall_2d" in r]
    st = {k: np.median([r["stages"][k] for r in rows if k in r["stages"]]) for k in rows[0]["stages"]}
    lines += ["", f"## Speed (median over {len(rows)} scenes, cloud {int(np.median([r['n_points'] for r in rows]))} "
              f"points median, max {max(r['n_points'] for r in rows)})", "", "| fused stage | ms |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in st.items()]
    tf = 1e3 * np.median([r["wall"] for r in table])
    t2 = 1e3 * np.median([r["wall_2d"] for r in table])
    lines += ["", f"On the {len(table)} table scenes, same process:", "",
              "| mode | median wall ms per scene | median CPU ms | wall ratio to 2d |", "|---|---|---|---|",
              f"| fused | {tf:.0f} | {1e3 * np.median([r['cpu'] for r in table]):.0f} | {tf / t2:.2f} |",
              f"| 2d | {t2:.0f} | {1e3 * np.median([r['cpu_2d'] for r in table]):.0f} | 1.00 |"]


def repeat_section(runs, size, lines):
    # One fibre plate whose side face the camera sees as a strip 4 - 8 px wide (the first such seed).
    for seed in range(2, 200):
        s = simulate_plate(seed, texture="fibre", image_size=tuple(size), side_face="visible")
        strip = s.truth["params"]["image"]["side_face_strip_mm"] / s.truth["mm_per_px"]
        if 4.0 <= strip <= 8.0:
            break
    results, truth = simulated_runs(seed, runs, texture="fibre", image_size=size, config=MeasureConfig(),
                                    side_face="visible")
    kept = [r for r in results if r["holes"]]
    stats = repeat_stats(kept, truth=truth, crb=sim_crb(truth, kept[0]))
    n_doubt = sum(f.get("verdict") == "doubtful" for r in kept for f in r["holes"] + r["critical_dimensions"])
    lines += ["", f"## Repeatability: {runs} captures of one fibre plate (seed {seed}), side face visible as a "
              f"{strip:.1f} px strip, fresh noise", "",
              "| feature | mean mm | std um | repeatability % | bias (mean - truth) um | CRB um | std / CRB |",
              "|---|---|---|---|---|---|---|"]
    for f in stats["features"]:
        lines.append(f"| {f['name']} | {f['mean_mm']:.5f} | {1e3 * f['std_mm']:.3f} | {f['repeatability_pct']:.4f} | "
                     f"{1e3 * f.get('bias_mm', float('nan')):+.2f} | {1e3 * f.get('crb_mm', float('nan')):.3f} | "
                     f"{f.get('std_over_crb', float('nan')):.2f} |")
    lines.append(f"\nmissed detections: {stats['missed_detections']}; doubtful features over the runs: {n_doubt} "
                 f"(paper: std 18 um on D, 137 um on CD)")


def fringe_section(lines, seeds=(1, 2), size=(1280, 960), mm_per_px=0.025):
    """`sim fringe` -> `reconstruct fringe` -> `measure`, dark table (masked by the decoder) and bright, at
    ``size`` px of ``mm_per_px`` (the same 32 x 24 mm field at 0.025, 0.05 and 0.1 mm/px)."""
    from fusedge.cli.app import run
    import json

    lines += ["", f"## Fringe chain: sim fringe -> reconstruct fringe -> measure ({size[0]} x {size[1]} px, "
              f"{mm_per_px:g} mm/px)", "",
              "| seed | table | cloud points | holes found | dD um (u um) | dCD um (u um) | verdicts | exit |",
              "|---|---|---|---|---|---|---|---|"]
    feats = []  # (error um, u um, verdict) of every found diameter and CD
    holes = []  # (dD um, U um, dominant budget term, verdict, doubtful for the uncorrected wall) of every found hole
    n_corr = 0  # holes whose rim the wall profiles corrected
    for seed in seeds:
        for name, alb in (("dark (0.03)", 0.03), ("bright (0.4)", 0.4)):
            with tempfile.TemporaryDirectory() as tmp:
                t = Path(tmp)
                run(["sim", "fringe", "--seed", str(seed), "--out", str(t / "s"), "--table-albedo", str(alb),
                     "--image-size", str(size[0]), str(size[1]), "--mm-per-px", str(mm_per_px)])
                run(["reconstruct", "fringe", str(t / "s"), "--calib", str(t / "s" / "FRINGE.json"), "--out", str(t / "r")])
                code = run(["measure", "--image", str(t / "r" / "texture.png"), "--cloud", str(t / "r" / "cloud.ply"),
                            "--calib", str(t / "r" / "calib.json"), "--out", str(t / "m")])
                truth = json.loads((t / "s" / "truth.json").read_text())
                res = json.loads((t / "m" / "result.json").read_text()) if (t / "m" / "result.json").exists() else None
                dD, dCD, verd = [], [], []
                for i, h in enumerate(truth["holes"]):
                    c = np.asarray(h["centre_mm"], float)
                    cand = [(np.linalg.norm(np.asarray(x["center_mm"]) - c), k) for k, x in enumerate(res["holes"])] if res else []
                    if not cand or min(cand)[0] > 0.3:
                        continue
                    k = min(cand)[1]
                    hk = res["holes"][k]
                    dD.append((1e3 * (hk["diameter_mm"] - h["diameter_mm"]), 1e3 * (hk.get("u_diameter_mm") or np.nan)))
                    verd.append(hk["verdict"])
                    feats.append((*dD[-1], hk["verdict"]))
                    ud = hk["uncertainty"]["diameter"]
                    n_corr += hk["quality"].get("wall_profile") is not None
                    holes.append((dD[-1][0], 1e3 * ud["U_mm"], ud["dominant"], hk["verdict"],
                                  any("wall blurs into its rim" in w for w in hk["quality"]["doubtful_because"])))
                    cd = [x for x in res["critical_dimensions"] if x["hole"] == k]
                    if cd:
                        dCD.append((1e3 * (cd[0]["distance_mm"] - truth["critical_dimensions"][i]["distance_mm"]),
                                    1e3 * (cd[0].get("u_mm") or np.nan)))
                        feats.append((*dCD[-1], cd[0]["verdict"]))
                npts = res["cloud"]["n_points"] if res else 0
                lines.append(f"| {seed} | {name} | {npts} | {len(dD)}/{len(truth['holes'])} | "
                             f"{', '.join(f'{v:+.2f} ({u:.2f})' for v, u in dD)} | "
                             f"{', '.join(f'{v:+.2f} ({u:.2f})' for v, u in dCD)} | {', '.join(verd)} | {code} |")
            print(f"fringe seed {seed} {name} done: {lines[-1]}", file=sys.stderr)
    ok = [(e, u) for e, u, v in feats if v == "ok"]
    lines += ["", f"Verdict ok: {len(ok)} of {len(feats)} features; beyond 2 u: {sum(abs(e) > 2 * u for e, u in ok)}; "
              f"beyond 5 um: {sum(abs(e) > 5 for e, u in ok)}; silently wrong (ok, > 10 um): "
              f"{sum(abs(e) > 10 for e, u in ok)}. Doubtful features beyond 5 um: "
              f"{sum(abs(e) > 5 for e, u, v in feats if v != 'ok')}."]
    wall = [h for h in holes if h[4]]
    lines.append(f"Doubtful for the wall's pull not corrected (an uncorrected wall term above 8 um): {len(wall)} of "
                 f"{len(holes)} holes, {sum(abs(h[0]) > 10 for h in wall)} of them beyond 10 um; holes whose "
                 f"profiles corrected the pull: {n_corr}.")
    # verdict rules counted on the ok holes' diameters (no rule applied: what each would turn doubtful)
    okh = [h for h in holes if h[3] == "ok"]
    for name, hit in (("U > 10 um (expanded_u_rule \"all\")", lambda h: h[1] > 10),
                      ("U > 10 um where the wall's pull is the dominant term", lambda h: h[1] > 10 and h[2] == "wall")):
        turned = [h for h in okh if hit(h)]
        lines.append(f"Rule {name} on the {len(okh)} ok holes: {len(turned)} turned doubtful, "
                     f"{sum(abs(h[0]) <= 10 for h in turned)} of them right (within 10 um) and "
                     f"{sum(abs(h[0]) > 10 for h in turned)} wrong; left ok beyond 10 um: "
                     f"{sum(abs(h[0]) > 10 for h in okh if not hit(h))}.")


def fringe_sections(lines, a):
    fringe_section(lines, a.fringe_seeds)
    for size, mm_per_px in (((640, 480), 0.05), ((320, 240), 0.1)):
        fringe_section(lines, a.fringe_coarse_seeds, size=size, mm_per_px=mm_per_px)


def fringe_only(a) -> int:
    """The fringe chain tables alone, put in place of the ``## Fringe chain`` sections of ``--out``."""
    lines = []
    fringe_sections(lines, a)
    new = "\n".join(lines).strip("\n").split("\n") + [f"(fringe chain tables rerun alone with --fringe-only: "
                                                      f"{machine_line()})"]
    print("\n".join(new))
    out = Path(a.out)
    old = out.read_text().split("\n")
    heads = [i for i, ln in enumerate(old) if ln.startswith("## ")]
    first = next(i for i in heads if old[i].startswith("## Fringe chain"))
    end = next((i for i in heads if i > first and not old[i].startswith("## Fringe chain")), len(old))
    out.write_text("\n".join(old[:first] + new + [""] + old[end:]))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-group", type=int, default=20)
    ap.add_argument("--repeat-runs", type=int, default=30)
    ap.add_argument("--size", type=int, nargs=2, default=(1600, 1200))
    ap.add_argument("--no-fringe", action="store_true")
    ap.add_argument("--jobs", type=int, default=1, help="scenes measured in this many processes (timings per scene "
                    "then share the machine; the fused / 2d ratio is taken in one process either way)")
    ap.add_argument("--fringe-seeds", type=int, nargs="+", default=(1, 2, 3, 4),
                    help="plates of the fringe chain (each with a dark and a bright table)")
    ap.add_argument("--fringe-coarse-seeds", type=int, nargs="+", default=(2, 3, 4, 5, 6, 7),
                    help="plates of the fringe chain at 0.05 and 0.1 mm/px (the same field, 640 x 480 and 320 x 240)")
    ap.add_argument("--fringe-only", action="store_true",
                    help="run the fringe chain tables only and put them in place of the ones in --out")
    ap.add_argument("--dump", help="also write every feature's error, verdict and quality block to this JSON file")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "measure.md"))
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    if a.fringe_only:
        return fringe_only(a)
    lines = ["# fusedge measure benchmark", "", f"machine: {machine_line()}", "",
             f"{3 * a.per_group} plate scenes, {a.size[0]} x {a.size[1]} px, truth from `fusedge sim plate`.", ""]
    _, rows = run_groups(a.per_group, a.size, lines, a.jobs)
    if a.dump:
        import json

        Path(a.dump).write_text(json.dumps([{k: r[k] for k in ("seed", "texture", "side_face", "background",
                                                                "strip_px", "features")} for r in rows],
                                           default=lambda o: np.asarray(o).tolist()))
    if a.repeat_runs >= 2:
        repeat_section(a.repeat_runs, a.size, lines)
    if not a.no_fringe:
        fringe_sections(lines, a)
    speed_table(rows, lines)
    lines += ["", f"benchmark wall time {time.perf_counter() - t0:.0f} s"]
    text = "\n".join(lines) + "\n"
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
