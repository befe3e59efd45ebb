"""The laser rim check's verdicts against the truth on every benchmark scan (issue 17: verdicts that
say "ok" when the pose is right), and the pose graph's standard deviation at the TRUE poses.

    .venv/bin/python benchmarks/laser_verdicts.py --sim DIR [--independent DIR] [--set pl.NAME=VALUE ...]
                                                  [--save JSON] [--base JSON]

``--sim DIR`` holds ``benchmarks/laser.py``'s scans (``seedN/``) and ``--independent DIR``
``benchmarks/laser_independent.py``'s (``sceneN/``), each with its stage-1 points cached
(``stage1.npz``: ``laser.py``'s ``stage1_points``, written by its runs); scans without them are
skipped. Per scan: the height-image registration (``register_points``), the rim check and the pose
graph (``check_registration``), and every view's final pose against the truth (rotation deg,
translation mm at the part's centre, mid-height): the confusion table of its verdicts ("right":
within 0.05 deg / 0.1 mm; a view of a refused scan counts apart) and, at the TRUE poses, the pose
graph's correction (its error there) over its standard deviation, with the pairs' shared error
sources (``rotation_sigma_deg``) and taken as independent (``rotation_sigma_independent_deg``): an
honest standard deviation gives a normal sample (median 0.67, rms 1, 90th percentile 1.64).
``--set pl.GRAPH_BOUND_SIGMAS=2.0`` (``pl.`` the pipeline, ``ft.`` the features module) runs a
variant; ``--base`` a saved run to list every view whose pose, verdict or reason differs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import laser as L  # noqa: E402
import laser_independent as LI  # noqa: E402

import fusedge.reconstruct.laser.features as ft  # noqa: E402
import fusedge.reconstruct.laser.pipeline as pl  # noqa: E402
from fusedge.errors import NothingFoundError  # noqa: E402
from fusedge.reconstruct.laser.calib import read_laser_calibration  # noqa: E402
from fusedge.sim.block import make_block  # noqa: E402

TOL_DEG, TOL_MM = 0.05, 0.1


def scans(sim: Path | None, independent: Path | None):
    """(name, folder, the part's centre at mid-height per view from the truth) of every scan there."""
    for _, seed, _ in L.SCENES if sim else ():
        d = sim / f"seed{seed}"
        if (d / "stage1.npz").is_file():
            yield f"sim{seed}", d, lambda truth, s=seed: [np.array([0, 0, make_block(s).height_mm / 2])] * len(
                truth["views"])
    for sc in LI.SCENES if independent else ():
        d = independent / f"scene{sc.seed}"
        if (d / "stage1.npz").is_file():
            def centres(truth, sc=sc):
                part = LI.PARTS[sc.part](np.random.default_rng(sc.rng_seed), sc.look.dark)
                return [(np.asarray(v["T_platform_from_part"]) @ np.r_[part.centre, part.top_mm / 2, 1.0])[:3]
                        for v in truth["views"]]
            yield f"li{sc.seed}", d, centres


def graph_at_truth(feats, centre, T_true) -> list:
    """Per view 1..: the pose graph's rotation correction at the true poses (deg) and its sigmas."""
    g = ft.pose_graph(feats, T_true, centre_xy=centre)
    if g is None:
        return []
    return [{"rot": g["rotation_deg"][k], "sr": g["rotation_sigma_deg"][k],
             "sr_independent": g["rotation_sigma_independent_deg"][k],
             "tmm": float(np.linalg.norm(g["translation_mm"][k])), "st": g["translation_sigma_mm"][k],
             "st_independent": g["translation_sigma_independent_mm"][k], "chi2": g["chi2"], "view": k}
            for k in range(1, len(T_true))]


def run_scan(d: Path, centres) -> dict:
    calib = read_laser_calibration(d / "laser.json", d)
    z = np.load(d / "stage1.npz")
    raw, fr = [z[f"points{k}"] for k in range(len(calib.views))], [z[f"frames{k}"] for k in range(len(calib.views))]
    try:
        _, obj, of, _, steps, regs = pl.register_points(raw, fr, calib)
    except NothingFoundError as e:
        return {"error": str(e)}
    truth = json.loads((d / "truth.json").read_text())
    T_true = [np.asarray(v["T_view0_from_view"]) for v in truth["views"]]
    T = [r.T_view0_from_view for r in regs]
    top_masks, found = [r.top_mask for r in regs], [r.top_result for r in regs]
    checks = pl.check_registration(obj, of, steps, T, top=regs[0].top_face, top_masks=top_masks, features=found)
    checks = [pl._with_top_face_check(c, r, regs[0]) for c, r in zip(checks, regs)]
    at = centres(truth)
    views = []
    for k in range(1, len(T)):
        c = checks[k]
        Tk = np.asarray(c["T_view0_from_view"]) if c.get("refined") else T[k]
        deg, mm = LI.pose_error(Tk, T_true[k], at[k])
        views.append({"T": Tk.tolist(), "deg": deg, "mm": mm, "verdict": c["verdict"], "reason": c["reason"],
                      "refuse": bool(c["refuse"]), "source": L.pose_source(c)})
    feats, centre = pl.view_rim_features(obj, of, steps, top=regs[0].top_face, top_masks=top_masks, found=found)
    return {"views": views, "refused": any(v["refuse"] for v in views),
            "graph_at_truth": graph_at_truth(feats, centre, T_true) if len(T) > 2 else []}


def confusion(rows: dict) -> dict:
    c = {"ok, right": 0, "ok, wrong (silently wrong)": 0, "doubtful, right": 0, "doubtful, wrong": 0,
         "in refused scans": 0, "registration failed (scans)": 0}
    for r in rows.values():
        if "error" in r:
            c["registration failed (scans)"] += 1
            continue
        for v in r["views"]:
            right = v["deg"] <= TOL_DEG and v["mm"] <= TOL_MM
            key = ("in refused scans" if r["refused"] else
                   f"{'ok' if v['verdict'] == 'ok' else 'doubtful'}, {'right' if right else 'wrong'}")
            c[key if key in c else "ok, wrong (silently wrong)"] += 1
    return c


def z_line(z) -> str:
    z = np.abs(np.asarray(z, dtype=float))
    if not z.size:
        return "none"
    return (f"median {np.median(z):.2f}, rms {np.sqrt(np.mean(z * z)):.2f}, p90 {np.quantile(z, 0.9):.2f}, "
            f"worst {z.max():.2f}, beyond 2: {int((z > 2).sum())}, beyond 3: {int((z > 3).sum())}")


def report(rows: dict) -> list[str]:
    g = [x for r in rows.values() if "error" not in r for x in r["graph_at_truth"]]
    shared = [2.0 * abs(math.sin(math.radians(45.0 * x["view"]))) * pl.SHARED_END_OFFSET_MM for x in g]
    out = [f"{len(rows)} scans, {sum(len(r.get('views', [])) for r in rows.values())} views 1..:"]
    out += [f"  {k}: {n}" for k, n in confusion(rows).items()]
    out.append(f"pose graph at the true poses ({len(g)} graph poses), rotation error / sigma:")
    out.append("  shared error sources:  " + z_line([x["rot"] / x["sr"] for x in g]))
    out.append("  pairs independent:     " + z_line([x["rot"] / x["sr_independent"] for x in g]))
    out.append("  translation (with the shared end offset), shared: "
               + z_line([x["tmm"] / math.hypot(x["st"], s) for x, s in zip(g, shared)]))
    return out


def compare(base: dict, rows: dict) -> list[str]:
    out = []
    for name, r in rows.items():
        b = base.get(name)
        if b is None or "error" in r or "error" in b:
            continue
        for k, (vb, v) in enumerate(zip(b["views"], r["views"]), 1):
            if vb["T"] != v["T"] or vb["verdict"] != v["verdict"] or vb["refuse"] != v["refuse"] or vb["reason"] != v["reason"]:
                out.append(f"  {name} view {k}: {vb['deg']:.3f} / {vb['mm']:.3f} {vb['verdict']} -> "
                           f"{v['deg']:.3f} / {v['mm']:.3f} {v['verdict']}{' (pose moved)' if vb['T'] != v['T'] else ''}"
                           f"\n      {vb['reason']}\n   -> {v['reason']}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim", type=Path, default=None, help="benchmarks/laser.py's scans (seedN/)")
    ap.add_argument("--independent", type=Path, default=None, help="benchmarks/laser_independent.py's (sceneN/)")
    ap.add_argument("--set", nargs="*", default=[], metavar="pl.NAME=VALUE", help="module constants of a variant")
    ap.add_argument("--save", type=Path, default=None)
    ap.add_argument("--base", type=Path, default=None, help="a saved run: list every view that differs")
    args = ap.parse_args()
    mods = {"pl": pl, "ft": ft}
    for kv in args.set:
        key, value = kv.split("=", 1)
        m, name = key.split(".")
        if not hasattr(mods[m], name):
            raise SystemExit(f"laser_verdicts.py: no constant {key}")
        setattr(mods[m], name, json.loads(value))
    rows = {name: run_scan(d, centres) for name, d, centres in scans(args.sim, args.independent)}
    if args.save:
        args.save.write_text(json.dumps(rows, default=float))
    print("\n".join(report(rows)))
    if args.base:
        diff = compare(json.loads(args.base.read_text()), rows)
        print(f"against {args.base}: {len(diff)} views differ")
        print("\n".join(diff))


if __name__ == "__main__":
    main()
