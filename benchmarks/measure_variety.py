"""Benchmark of `fusedge measure` over the set-ups the 1600 x 1200 benchmark holds fixed.

`benchmarks/measure.py` varies the background, back-light, texture and side face with the rest drawn
by the simulator in its default ranges. This one draws, per scene, one level of every factor in
`FACTORS`, most beyond those ranges: image size (640 x 480 to 2448 x 2048), pixel size, blur, image
noise, camera tilt (0 - 20 deg: a camera looking along the holes' axes), lens distortion k1 +-0.25,
a coarse cloud, the background's level (as bright as the plate top, or brighter), texture,
background, back-light and side face. Per factor and level: holes and boundaries found, |diameter|
and |CD| errors against the truth, doubtful features, refusals and the silently wrong count (exit 0,
verdict ok, error > 10 um; `measure.py`'s `score`).

    .venv/bin/python benchmarks/measure_variety.py [--scenes 48] [--jobs 2]

Writes benchmarks/results/measure_variety.md (date and machine first). With `--tilt-sweep`: seeds
(`--sweep-seeds`, 702 711 725) x {void, table} x camera tilts 0, 1.5, 3, 5, 8 deg x {back-lit, not}, plain
plates, 1600 x 1200 (`--size`): per scene the errors, verdicts and reasons, per back-light and tilt the
silently wrong count; writes benchmarks/results/measure_tilt_sweep.md.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)
from measure import WRONG_MM, hole_found, line_found, pct, score  # benchmarks/measure.py: truth matching, the rule

#: The set-up factors and their levels; each scene draws one level of each (its own seeded generator).
#: None: the simulator's own draw. The fixed levels reach beyond the simulator's drawn ranges (its
#: defaults: 0.019 - 0.022 mm/px, blur 0.7 - 1.2 px, noise 0.5 - 1.2 gl, tilt 6 - 10 deg, |k1| < 0.1).
FACTORS = {
    "image_size": [(640, 480), (800, 600), (1280, 1024), (2448, 2048)],
    "mm_per_px": [None, 0.012, 0.03],
    "blur_sigma_px": [None, 0.4, 2.5],
    "noise_sigma_gl": [None, 3.0],
    "camera_tilt_deg": [None, 0.0, 1.5, 3.0, 5.0, 20.0],
    "k1": [None, -0.25, 0.25],
    "cloud_pitch_mm": [None, 0.07],
    "background_level": [None, 0.8, 1.0, 1.2],
    "texture": ["plain", "fibre", "shiny"],
    "background": ["table", "void"],
    "backlight": [False, False, True],
    "side_face": ["visible", "hidden"],  # "auto" where the camera cannot see the face (tilt near 0)
}


def scene_setup(k: int) -> tuple[int, dict, dict]:
    """Scene k: seed 700 + k, one level of every factor drawn by ``default_rng(k)``; returns the seed,
    the simulator's keywords and the levels (None where the simulator draws)."""
    rng = np.random.default_rng(k)
    lv = {f: levels[int(rng.integers(len(levels)))] for f, levels in FACTORS.items()}
    kw = {f: lv[f] for f in ("image_size", "texture", "background", "backlight", "side_face")}
    for f in ("mm_per_px", "blur_sigma_px", "noise_sigma_gl", "camera_tilt_deg", "cloud_pitch_mm", "background_level"):
        if lv[f] is not None:
            kw[f] = lv[f]
    if lv["k1"] is not None:
        kw["dist"] = (lv["k1"], 0.0, 0.0, 0.0, 0.0)
    return 700 + k, kw, lv


def run_scene(k: int) -> dict:
    from fusedge.errors import FusedgeError
    from fusedge.io.calibration import camera_from_dict
    from fusedge.measure.pipeline import measure_part
    from fusedge.sim.plate import simulate_plate

    seed, kw, lv = scene_setup(k)
    try:
        try:
            s = simulate_plate(seed, **kw)
        except FusedgeError as e:  # a camera along the axis sees no side face: the simulator draws it
            if "side-face" not in str(e):
                raise
            kw["side_face"] = lv["side_face"] = "auto"
            s = simulate_plate(seed, **kw)
    except FusedgeError as e:  # e.g. the holes do not fit the field of view: no scene
        print(f"seed {seed} {kw}: not simulated ({e})", file=sys.stderr, flush=True)
        return dict(seed=seed, levels=lv, simulated=False)
    p = s.truth["params"]
    draws = {"blur_px": p["image"]["blur_sigma_px"], "noise_gl": p["image"]["noise_sigma_gl"],
             "camera_tilt_deg": p["camera_tilt_deg"], "mm_per_px": s.truth["mm_per_px"],
             "k1": float(np.fromstring(str(p["dist"]).strip("[]"), sep=" ")[0]),
             "pitch_mm": p["cloud"]["cloud_pitch_mm"], "points": len(s.cloud_mm)}
    row = dict(seed=seed, levels=lv, simulated=True, draws=draws)
    t0 = time.perf_counter()
    try:
        m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    except FusedgeError as e:  # a refusal with its reason: never silently wrong
        row.update(refused=f"{type(e).__name__}: {str(e)[:100]}", wall=time.perf_counter() - t0)
        print(f"seed {seed} {kw}: refused ({row['refused']})", file=sys.stderr, flush=True)
        return row
    row.update(score(s, m), refused=None, wall=time.perf_counter() - t0)
    # every feature with verdict ok: its error and its own stated uncertainty (k = 1), to tell a wrong
    # number stated as sure from one whose stated uncertainty covers the error
    tr, ok_u = s.truth, []
    j = line_found(tr["lines"][0], m.lines)
    for i, h in enumerate(tr["holes"]):
        k = hole_found(h, m.holes)
        if k is None:
            continue
        hk = m.holes[k]
        if hk.verdict == "ok":
            ok_u.append((hk.diameter_mm - h["diameter_mm"], hk.u_diameter_mm))
        tcd = [cd for cd in tr["critical_dimensions"] if cd["hole"] == i][0]
        for cd in m.critical_dimensions:
            if cd["hole"] == k and cd["line"] == j and cd["verdict"] == "ok":
                ok_u.append((cd["distance_mm"] - tcd["distance_mm"], cd["u_mm"]))
    row["ok_u"] = ok_u
    print(f"seed {seed} {kw}: holes {row['holes']}/{row['n_holes']} line {row['line']} "
          f"dD {[round(1e3 * e, 2) for e, _ in row['D']]} dCD {[round(1e3 * e, 2) for e, _ in row['CD']]} "
          f"doubtful {row['doubtful']} wrong {row['wrong']}", file=sys.stderr, flush=True)
    return row


def beyond_2u(rows: list[dict]) -> int:
    """Features with verdict ok, |error| > 10 um and more than twice their own stated uncertainty (or none stated)."""
    return sum(abs(e) > WRONG_MM and not (u is not None and abs(e) <= 2 * u) for r in rows for e, u in r["ok_u"])


def factor_table(rows: list[dict], lines: list[str]) -> None:
    lines += ["", "By factor and level (every scene counts once under each factor; 'drawn': the simulator's own "
              "draw):", "",
              "| factor | level | scenes | refused | holes found | boundaries found | median abs dD | p90 abs dD | "
              "median abs dCD | p90 abs dCD | doubtful features | wrong but doubtful | silently wrong | "
              "of which beyond 2 u |",
              "|---|---|---:|---:|---|---|---:|---:|---:|---:|---|---:|---:|---:|"]

    def row(name, level, rr):
        ok = [r for r in rr if not r["refused"]]
        D = [e for r in ok for e, _ in r["D"]]
        CD = [e for r in ok for e, _ in r["CD"]]
        lines.append(f"| {name} | {level} | {len(rr)} | {len(rr) - len(ok)} | {sum(r['holes'] for r in ok)}/"
                     f"{sum(r['n_holes'] for r in ok)} | {sum(r['line'] for r in ok)}/{len(ok)} | "
                     f"{1e3 * pct(D, 50):.2f} | {1e3 * pct(D, 90):.2f} | {1e3 * pct(CD, 50):.2f} | "
                     f"{1e3 * pct(CD, 90):.2f} | {sum(r['doubtful'] for r in ok)}/{sum(r['n_features'] for r in ok)} | "
                     f"{sum(r['flagged_wrong'] for r in ok)} | {sum(r['wrong'] for r in ok)} | {beyond_2u(ok)} |")

    for f, levels in FACTORS.items():
        for level in dict.fromkeys(list(levels) + [r["levels"][f] for r in rows]):
            rr = [r for r in rows if r["levels"][f] == level]
            if rr:
                name = "drawn" if level is None else (f"{level[0]} x {level[1]}" if f == "image_size" else level)
                row(f, name, rr)
    row("all", "", rows)


#: The tilt sweep (--tilt-sweep): plain plates at camera tilts where a camera looks nearly along the
#: holes' axes, with and without a back-light, a table or a void behind.
SWEEP_TILTS_DEG = (0.0, 1.5, 3.0, 5.0, 8.0)
SWEEP_SEEDS = (702, 711, 725)


def run_tilt_scene(job: tuple) -> dict:
    from fusedge.io.calibration import camera_from_dict
    from fusedge.measure.pipeline import measure_part
    from fusedge.sim.plate import simulate_plate

    seed, background, backlight, tilt, size = job
    s = simulate_plate(seed, texture="plain", image_size=size, background=background, backlight=backlight,
                       camera_tilt_deg=tilt)
    m = measure_part(s.image, s.cloud_mm, camera_from_dict(s.calib))
    row = dict(seed=seed, background=background, backlight=backlight, tilt=tilt, **score(s, m))
    why = sorted({w[:60] for h in m.holes for w in h.quality["doubtful_because"]})
    row["reasons"] = why
    print(f"seed {seed} {background} back-lit {backlight} tilt {tilt}: dD {[round(1e3 * e, 1) for e, _ in row['D']]} "
          f"dCD {[round(1e3 * e, 1) for e, _ in row['CD']]} {[v[0] for _, v in row['D'] + row['CD']]} "
          f"wrong {row['wrong']}", file=sys.stderr, flush=True)
    return row


def tilt_sweep(a) -> int:
    """Seeds x {void, table} x tilts x {back-lit, not}: per scene the errors and verdicts, and per back-light
    and tilt the silently wrong count; writes benchmarks/results/measure_tilt_sweep.md."""
    t0 = time.perf_counter()
    size = tuple(a.size)
    jobs = [(sd, bg, bl, t, size) for bl in (True, False) for sd in a.sweep_seeds for bg in ("void", "table")
            for t in SWEEP_TILTS_DEG]
    if a.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=a.jobs) as ex:
            rows = list(ex.map(run_tilt_scene, jobs))
    else:
        rows = [run_tilt_scene(j) for j in jobs]
    lines = ["# fusedge measure at low camera tilt, back-lit and not (plain plates)", "",
             f"{datetime.date.today().isoformat()}; {machine_line()}", "",
             f"Seeds {', '.join(map(str, a.sweep_seeds))}, {size[0]} x {size[1]}, texture plain, a table or a void "
             f"behind, camera tilt {', '.join(f'{t:g}' for t in SWEEP_TILTS_DEG)} deg, with and without a back-light "
             "(`benchmarks/measure_variety.py --tilt-sweep`). Errors in um (hole diameters, then CDs), verdicts "
             "o(k) / d(oubtful); silently wrong: exit 0, verdict ok, |error| > 10 um.", "",
             "| back-lit | tilt deg | scenes | features | doubtful | wrong but doubtful | silently wrong | median abs dD | "
             "p90 abs dD |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for bl in (True, False):
        for t in SWEEP_TILTS_DEG:
            rr = [r for r in rows if r["backlight"] == bl and r["tilt"] == t]
            D = [e for r in rr for e, _ in r["D"]]
            lines.append(f"| {'yes' if bl else 'no'} | {t:g} | {len(rr)} | {sum(r['n_features'] for r in rr)} | "
                         f"{sum(r['doubtful'] for r in rr)} | {sum(r['flagged_wrong'] for r in rr)} | "
                         f"{sum(r['wrong'] for r in rr)} | {1e3 * pct(D, 50):.2f} | {1e3 * pct(D, 90):.2f} |")
    lines += ["", "| seed | behind | back-lit | tilt deg | dD um | dCD um | verdicts | silently wrong | doubtful because |",
              "|---:|---|---|---:|---|---|---|---:|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['background']} | {'yes' if r['backlight'] else 'no'} | {r['tilt']:g} | "
                     f"{', '.join(f'{1e3 * e:+.1f}' for e, _ in r['D'])} | {', '.join(f'{1e3 * e:+.1f}' for e, _ in r['CD'])} | "
                     f"{''.join(v[0] for _, v in r['D'] + r['CD'])} | {r['wrong']} | {'; '.join(r['reasons'])} |")
    lines += ["", f"Silently wrong over all scenes: **{sum(r['wrong'] for r in rows)}** "
              f"(back-lit {sum(r['wrong'] for r in rows if r['backlight'])}); wrong but doubtful: "
              f"{sum(r['flagged_wrong'] for r in rows)}.", "", f"benchmark wall time {time.perf_counter() - t0:.0f} s"]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(a.out) if a.out else Path(__file__).resolve().parent / "results" / "measure_tilt_sweep.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=48)
    ap.add_argument("--jobs", type=int, default=1, help="scenes simulated and measured in this many processes")
    ap.add_argument("--out", default=None, help="default benchmarks/results/measure_variety.md "
                                                "(measure_tilt_sweep.md with --tilt-sweep)")
    ap.add_argument("--tilt-sweep", action="store_true", help="the low-tilt sweep instead (SWEEP_TILTS_DEG)")
    ap.add_argument("--sweep-seeds", type=int, nargs="+", default=SWEEP_SEEDS)
    ap.add_argument("--size", type=int, nargs=2, default=(1600, 1200), help="the tilt sweep's image size")
    a = ap.parse_args(argv)
    if a.tilt_sweep:
        return tilt_sweep(a)
    a.out = a.out or str(Path(__file__).resolve().parent / "results" / "measure_variety.md")
    t0 = time.perf_counter()
    if a.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=a.jobs) as ex:
            rows = list(ex.map(run_scene, range(a.scenes)))
    else:
        rows = [run_scene(k) for k in range(a.scenes)]
    unsimulated = [r["seed"] for r in rows if not r["simulated"]]
    rows = [r for r in rows if r["simulated"]]
    lines = ["# fusedge measure over the set-ups a rig varies (size, pixel size, blur, noise, tilt, lens, density)", "",
             f"{datetime.date.today().isoformat()}; {machine_line()}", "",
             f"{len(rows)} plate scenes (seeds 700 - {699 + a.scenes}; not simulated: {unsimulated or 'none'}), truth from `fusedge sim plate`. Each scene draws one level of "
             "every factor below (`FACTORS` in the script; 'drawn' leaves it to the simulator). Silently wrong: "
             "exit 0, verdict ok, |error| > 10 um (as benchmarks/measure.py); 'of which beyond 2 u': those whose "
             "error is also more than twice the uncertainty the result states for it (u_diameter_mm, a CD's u_mm)."]
    factor_table(rows, lines)
    lines += ["", "What the simulator drew over these scenes (min - max):", "",
              "| draw | min | median | max |", "|---|---:|---:|---:|"]
    for name, fmt in [("mm_per_px", ".4f"), ("blur_px", ".2f"), ("noise_gl", ".2f"), ("camera_tilt_deg", ".1f"),
                      ("k1", ".3f"), ("pitch_mm", ".3f"), ("points", ".0f")]:
        v = np.array([r["draws"][name] for r in rows], float)
        lines.append(f"| {name} | {v.min():{fmt}} | {np.median(v):{fmt}} | {v.max():{fmt}} |")
    wrong = sum(r.get("wrong", 0) for r in rows)
    measured = [r for r in rows if not r["refused"]]
    lines += ["", f"Silently wrong over all scenes: **{wrong}** (beyond twice their stated u: {beyond_2u(measured)}); refused: {sum(bool(r['refused']) for r in rows)}; "
              f"largest |error| of a feature with verdict ok: "
              f"{1e3 * max((abs(e) for r in rows if not r['refused'] for e, v in r['D'] + r['CD'] if v == 'ok'), default=float('nan')):.2f} um.",
              "", f"benchmark wall time {time.perf_counter() - t0:.0f} s"]
    text = "\n".join(lines) + "\n"
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(a.out).with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
