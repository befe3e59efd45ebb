"""Benchmark of `fusedge reconstruct fringe`: accuracy against the phase-noise limit, and speed.

    .venv/bin/python benchmarks/fringe.py [--scenes N] [--seeds 22,26] [--speed-runs 5] [--speed-only] [--out DIR]
                                          [--write benchmarks/results/fringe.md]

``--speed-only`` runs the speed section alone (about a minute: simulating the capture, then the
warm runs) and, with ``--write``, replaces only the speed section of the report file; an
accuracy-only run (``--speed-runs 0``) with ``--write`` keeps the file's speed section.

Accuracy: simulated plates (`fusedge.sim.fringe`, 640 x 480 px at 0.05 mm/px unless a scene says
otherwise) that vary texture, projector gamma (given, or left out of the calibration so that it is
estimated from the captures), projector defocus, camera noise (read and shot), saturation and the
number of steps. Per scene, on the lit plate top:

* measured depth rms against the simulator's truth depth;
* the **noise limit**: per pixel ``sigma_Z = sqrt(2/N) sigma_I / B * p / (2 pi) * |dZ/du_p|`` with
  ``sigma_I`` the simulator's camera noise (read noise, 8-bit rounding 1/sqrt(12) and shot noise at
  the pixel's mean level), ``B`` the fringe modulation, ``p`` the finest period and ``dZ/du_p``
  the triangulation's sensitivity; its rms over the same pixels. Target: rms <= 1.3 x the limit;
* the reconstruction's own noise estimate (``depth_sigma.tiff``, from the fit residuals);
* coverage of the lit plate top (target >= 97 %), unwrapping errors (pixels whose 3 x 3
  neighbourhood sees one lit surface and whose error exceeds half a fine fringe; target 0), mixed
  edge pixels (|err| > 0.05 mm where the neighbourhood straddles a step or a shadow edge);
* a plain NumPy decoder (arctan2 per period, a gamma look-up table with the *true* gamma, the same
  hierarchical unwrapping, modulation mask, the same triangulation) on the same captures.

* the partly saturated pixels fitted to the clean frames of all periods: their rms against their
  own noise estimate (target <= 1.3);
* a breakdown of the lit plate-top pixels left out, by the test that removed them.

"Silently wrong": the reconstruction returned a cloud (exit 0) but its plate-top rms exceeds
1.3 x both the noise limit and its own noise estimate (depth_sigma: a scene above 1.3 x the limit
whose own estimate says so is not silently wrong), it has an unwrapping error, or its fitted
saturated pixels (>= 50) exceed 1.3 x their own estimate.

Speed: 1280 x 1024 (1.3 MP), 14 PNG frames (period 16 px x 6 steps, 128 and 1200 px x 4 steps):
read + reconstruct + write all outputs, median of --speed-runs warm runs in this process, beside
the plain decoder (read + decode + triangulate + write cloud.ply) as the baseline, with the
per-step profile of the decoding (``stats["profile_s"]``) and the CPU seconds of the process
(all threads) beside the wall-clock seconds.
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict, read_fringe_calibration
from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe, write_fringe_outputs
from fusedge.reconstruct.fringe.triangulation import camera_ray_grid, triangulate_fast
from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation
from fusedge.sim.plate import TOP

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)

# (label, simulate_fringe keywords, calibration gamma: "given" or "estimated")
SCENES = [
    ("defaults", dict(seed=0), "given"),
    ("defaults", dict(seed=1), "given"),
    ("defaults", dict(seed=2), "given"),
    ("fibre", dict(seed=3, texture="fibre"), "given"),
    ("shiny", dict(seed=4, texture="shiny"), "given"),
    ("fibre", dict(seed=5, texture="fibre", phase_noise_mm=0.005), "given"),
    ("gamma 2.2 estimated", dict(seed=6), "estimated"),
    ("gamma 1.8 est., fibre", dict(seed=7, gamma=1.8, texture="fibre"), "estimated"),
    ("gamma 2.6 estimated", dict(seed=8, gamma=2.6), "estimated"),
    ("linear est., shiny", dict(seed=9, gamma=None, texture="shiny"), "estimated"),
    ("defocus 1 px", dict(seed=10, projector_defocus_px=1.0), "given"),
    ("defocus 2 px, fibre", dict(seed=11, projector_defocus_px=2.0, texture="fibre"), "estimated"),
    ("defocus 3 px", dict(seed=12, projector_defocus_px=3.0), "estimated"),
    ("noise 0.003 mm", dict(seed=13, phase_noise_mm=0.003), "given"),
    ("noise 0.008 mm, fibre", dict(seed=14, phase_noise_mm=0.008, texture="fibre"), "given"),
    ("read noise 3 GL", dict(seed=15, noise_gl=3.0), "estimated"),
    ("shot noise", dict(seed=16, noise_gl=0.5, shot_gain_gl=0.05), "estimated"),
    ("exposure 1.3 (saturation)", dict(seed=17, exposure=1.3), "given"),
    ("shiny, exposure 1.1", dict(seed=18, texture="shiny", exposure=1.1), "estimated"),
    ("fibre, gamma 2.4 est., defocus 1.5, noise 2", dict(seed=19, texture="fibre", gamma=2.4,
                                                       projector_defocus_px=1.5, noise_gl=2.0), "estimated"),
    ("shiny, defocus 2, gamma est.", dict(seed=20, texture="shiny", projector_defocus_px=2.0), "estimated"),
    ("6 steps, fibre", dict(seed=21, steps=6, texture="fibre"), "estimated"),
    ("3 steps", dict(seed=22, steps=3), "given"),
    ("3 steps, fibre", dict(seed=24, steps=3, texture="fibre"), "given"),
    ("3 steps, shot noise", dict(seed=25, steps=3, noise_gl=0.5, shot_gain_gl=0.05), "given"),
    ("3 steps, gamma 2.2 est.", dict(seed=26, steps=3), "estimated"),
    ("3 steps, gamma 1.0 est.", dict(seed=27, steps=3, gamma=1.0), "estimated"),
    ("1600 x 1200 at 0.02 mm/px, fibre", dict(seed=23, image_size=(1600, 1200), mm_per_px=0.02, texture="fibre",
                                              phase_noise_mm=0.005), "estimated"),
]


def _stacks(sim, cal):
    return {p: np.stack([sim.frames[f.file] for f in fs]) for p, fs in cal.periods().items()}


def _calibration(sim, gamma_mode):
    c = json.loads(json.dumps(sim.calibration))
    if gamma_mode == "estimated":
        c["pattern"].pop("gamma", None)
    return c


def plain_decoder(stacks, cal, true_gamma, rays, *, min_modulation=6.0):
    """Baseline: arctan2 per period, gamma LUT by np.interp (true gamma), hierarchical unwrapping,
    modulation mask, the same float32 triangulation. Returns depth (H, W) float32."""
    phases, mod = {}, None
    for p, st in stacks.items():
        n = st.shape[0]
        d = 2 * np.pi * np.arange(n) / n
        f = st.astype(np.float32)
        s = np.tensordot(np.sin(d).astype(np.float32), f, axes=1)
        c = np.tensordot(np.cos(d).astype(np.float32), f, axes=1)
        ph = np.arctan2(s, c)
        if true_gamma not in (None, 1.0):
            t = np.linspace(-np.pi, np.pi, 4097)
            v = ((1 + np.cos(t[:, None] - d[None])) / 2) ** true_gamma
            meas = np.arctan2(v @ np.sin(d), v @ np.cos(d))
            meas = t + np.angle(np.exp(1j * (meas - t)))
            ph = np.interp(ph, meas, t, period=2 * np.pi).astype(np.float32)
        phases[p] = ph
        if p == min(stacks):
            mod = 2.0 / n * np.hypot(s, c)
    ps = sorted(phases, reverse=True)
    u = np.mod(phases[ps[0]] * ps[0] / (2 * np.pi), ps[0])
    for p in ps[1:]:
        frac = phases[p] * p / (2 * np.pi)
        u = frac + np.round((u - frac) / p) * p
    u = np.where(mod >= min_modulation, u, np.nan).astype(np.float32)
    return triangulate_fast(rays[0], rays[1], u, projector=cal.projector, axis=cal.axis)


def _bound(sim, rec, cal):
    tr = sim.truth["params"]
    n = cal.periods()[min(cal.periods())][0].steps
    p = min(cal.periods())
    var_i = tr["noise_gl"] ** 2 + 1 / 12 + tr.get("shot_gain_gl", 0.0) * rec.decoded.texture
    d2 = triangulate_fast(rec.rays[0], rec.rays[1], rec.decoded.coordinate_px + np.float32(0.5),
                          projector=cal.projector, axis=cal.axis)
    dzdu = np.abs(d2 - rec.depth_mm) / 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(2 / n) * np.sqrt(var_i) / rec.decoded.modulation * p / (2 * np.pi) * dzdu


def _profile_bound(sim, rec, cal, bound):
    """The limit with the gamma profile, offset and gain known (Cramer-Rao): ``bound`` (the
    sinusoid's ``sqrt(2/N) sigma_I / B``) times ``sqrt((N/2) b1^2 / sum_k F'(theta_k)^2)``, ``F`` the
    emitted fringe ``((1 + cos) / 2) ** gamma`` (simulator truth) with its harmonic ``h`` attenuated
    by ``exp(-2 pi^2 h^2 (s_d^2 + s_c^2 |du/dx|^2) / p^2)`` (the simulator's projector defocus
    ``s_d`` and camera PSF ``s_c``, the fringe's camera period from the decoded coordinate),
    ``b1`` its first harmonic, ``theta_k`` the pixel's phase at frame k. Below the sinusoid's bound
    for N >= 4 (the harmonics carry phase too), above it for N = 3 at some phases."""
    tr = sim.truth["params"]
    p = min(cal.periods())
    n = cal.periods()[p][0].steps
    g = 1.0 if tr["gamma"] is None else float(tr["gamma"])
    t = 2 * np.pi * np.arange(4096) / 4096
    c = 2 * np.fft.rfft(((1 + np.cos(t)) / 2) ** g).real[:12] / 4096
    h = np.arange(c.size)
    u = rec.decoded.coordinate_px.astype(np.float64)
    gy, gx = np.gradient(u)
    slope2 = np.nan_to_num(gx ** 2 + gy ** 2, nan=float(np.nanmedian(gx ** 2 + gy ** 2)))
    kap = 2 * np.pi ** 2 * (tr["projector_defocus_px"] ** 2 + tr["blur_sigma_px"] ** 2 * slope2) / p ** 2
    theta = 2 * np.pi * np.nan_to_num(u) / p
    info = np.zeros(u.shape)
    for k in range(n):
        th = theta - 2 * np.pi * k / n
        d = sum(-hh * c[hh] * np.exp(-kap * hh ** 2) * np.sin(hh * th) for hh in h[1:])
        info += d ** 2
    b1 = c[1] * np.exp(-kap)
    with np.errstate(divide="ignore", invalid="ignore"):
        return bound * np.sqrt(n / 2 * b1 ** 2 / info)


LOSS = [("saturated", "saturated (too few clean frames, not fitted)"),
        ("low_modulation", "modulation below --min-modulation"),
        ("order", "fringe order inconsistent / outside the projector"),
        ("edge", "jump test: within --edge-px of a coordinate jump or a masked pixel"),
        ("mixed", "curvature (mixed-pixel) test")]


def loss_breakdown(rec, lit_top, sim) -> dict:
    """Lit plate-top pixels left out, by the first test that removed them (fractions of the lit
    top), and how many of those lie within 2 px of the lit top's edge (a shadow, a hole rim, the
    boundary) in the simulator's truth."""
    d = rec.decoded
    lost = lit_top & ~rec.mask
    n = max(int(lit_top.sum()), 1)
    sat = lost & d.saturated
    low = lost & ~sat & (d.modulation < 6.0)
    mixed = lost & ~sat & ~low & d.mixed
    edge = lost & ~sat & ~low & ~mixed & d.discontinuity
    order = lost & ~sat & ~low & ~mixed & ~edge
    k = np.ones((5, 5), np.uint8)
    near = cv2.dilate((~lit_top).astype(np.uint8), k) > 0
    out = {}
    for key, m in (("saturated", sat), ("low_modulation", low), ("order", order), ("edge", edge), ("mixed", mixed)):
        out[key] = float(m.sum() / n)
        out[key + "_at_edge"] = float((m & near).sum() / max(int(m.sum()), 1))
    return out


def accuracy(scenes) -> list[dict]:
    rows = []
    for label, kw, gmode in scenes:
        kw = dict(kw)
        seed = kw.pop("seed")
        t0 = time.perf_counter()
        sim = simulate_fringe(seed, **kw)
        t_sim = time.perf_counter() - t0
        cal = fringe_calibration_from_dict(_calibration(sim, gmode))
        st = _stacks(sim, cal)
        t0 = time.perf_counter()
        rec = reconstruct_fringe(st, cal, saturation_level=255.0)
        t_rec = time.perf_counter() - t0
        err = rec.depth_mm.astype(np.float64) - sim.depth_mm
        lit_top = (sim.label == TOP) & sim.lit
        top = lit_top & rec.mask
        bound = _bound(sim, rec, cal)
        half_order = 0.5 * min(cal.periods()) / sim.truth["sensitivity_px_per_mm"]
        code = ((sim.label.astype(np.int16) + 1) * 2 + sim.lit).astype(np.uint8)
        k = np.ones((3, 3), np.uint8)
        uniform = cv2.dilate(code, k) == cv2.erode(code, k)
        plain = plain_decoder(st, cal, sim.truth["params"]["gamma"], rec.rays)
        ptop = lit_top & np.isfinite(plain)
        perr = plain.astype(np.float64) - sim.depth_mm
        rms = float(np.sqrt(np.mean(err[top] ** 2)))
        lim = float(np.sqrt(np.nanmean(bound[top] ** 2)))
        lim_profile = float(np.sqrt(np.nanmean(_profile_bound(sim, rec, cal, bound)[top] ** 2)))
        row = {"label": label, "seed": seed, "texture": kw.get("texture", "plain"),
               "gamma_true": sim.truth["params"]["gamma"], "gamma_mode": gmode, "gamma_used": rec.stats["gamma"],
               "gamma_fitted": rec.stats.get("gamma_fitted"), "gamma_std": rec.stats.get("gamma_std"),
               "gamma_check": rec.stats.get("gamma_check"), "warnings": rec.stats.get("warnings", []),
               "rms_um": 1000 * rms, "bound_um": 1000 * lim, "ratio": rms / lim,
               "bound_profile_um": 1000 * lim_profile,
               "est_um": 1000 * float(np.sqrt(np.nanmean(rec.depth_sigma_mm[top] ** 2))),
               "bias_um": 1000 * float(np.mean(err[top])), "p99_um": 1000 * float(np.percentile(np.abs(err[top]), 99)),
               "coverage": float(top.sum() / max(lit_top.sum(), 1)),
               "unwrap_errors": int(np.sum((np.abs(err) > half_order) & rec.mask & uniform)),
               "mixed": int(np.sum((np.abs(err) > 0.05) & rec.mask & ~uniform)),
               "plain_rms_um": 1000 * float(np.sqrt(np.mean(perr[ptop] ** 2))),
               "plain_coverage": float(ptop.sum() / max(lit_top.sum(), 1)),
               "plain_unwrap_errors": int(np.sum((np.abs(perr) > half_order) & np.isfinite(plain) & uniform)),
               "psf_s2": rec.stats["psf_variance_px2"], "sim_s": t_sim, "rec_s": t_rec}
        # partly saturated pixels fitted to the clean frames of all periods: their error against
        # their own noise estimate (the benchmark's per-pixel limit assumes all N frames)
        ft = top & rec.decoded.fitted
        row["fitted"] = int(ft.sum())
        row["fitted_rms_um"] = 1000 * float(np.sqrt(np.mean(err[ft] ** 2))) if ft.any() else float("nan")
        row["fitted_est_um"] = 1000 * float(np.sqrt(np.mean(rec.depth_sigma_mm[ft] ** 2))) if ft.any() else float("nan")
        row["fitted_ratio"] = row["fitted_rms_um"] / row["fitted_est_um"] if ft.sum() >= 50 else float("nan")
        row["loss"] = loss_breakdown(rec, lit_top, sim)
        # silently wrong: an error beyond 1.3 x both the noise limit and the cloud's own estimate
        # (depth_sigma: what it tells the user), an unwrapping error, or fitted pixels beyond 1.3 x
        # their own estimate
        row["silently_wrong"] = int(row["rms_um"] > 1.3 * max(row["bound_um"], row["est_um"])
                                    or row["unwrap_errors"] > 0 or (ft.sum() >= 50 and row["fitted_ratio"] > 1.3))
        rows.append(row)
        print(f"{label} (seed {seed}): rms {row['rms_um']:.2f} um, limit {row['bound_um']:.2f} um "
              f"(x{row['ratio']:.2f}), covered {100 * row['coverage']:.1f} %, plain {row['plain_rms_um']:.2f} um",
              file=sys.stderr)
    return rows


def _speed_capture(root: Path) -> Path:
    """1280 x 1024, periods 16 (6 steps), 128 and 1200 (4 steps): 14 frames (kept in ``root/speed``
    and reused when it is there: the simulation is deterministic)."""
    d = root / "speed"
    if (d / "FRINGE.json").is_file() and len(list(d.glob("p*_s*.png"))) == 14:
        return d
    base = simulate_fringe(100, image_size=(1280, 1024), mm_per_px=0.025, texture="fibre", supersample=1)
    c = json.loads(json.dumps(base.calibration))
    fr = []
    for p, n in ((16, 6), (128, 4), (1200, 4)):
        fr += [{"file": f"p{p:04d}_s{k}.png", "period_px": p, "steps": n, "shift_index": k} for k in range(n)]
    c["frames"] = fr
    sim = simulate_fringe(100, calibration=c, texture="fibre", phase_noise_mm=0.005)
    write_fringe_simulation(sim, d)
    return d


SPEED_STEPS = [("gamma_check", "the calibration's gamma checked against the captures (2nd harmonic, <= 40000 px; "
                "beside the wrapped phase, on the thread that finishes first)"),
               ("gamma_estimate", "gamma estimated from the captures"),
               ("wrapped_phase", "wrapped phase, modulation, gamma table, saturated pixels (3 periods)"),
               ("unwrap_systematic", "temporal unwrapping, texture and fringe-profile correction"),
               ("noise_mask", "noise map, quality mask, jump and mixed-pixel tests"),
               ("triangulation", "triangulation"), ("depth_sigma", "depth noise map")]


def _timed_runs(d: Path, runs: int, out: Path) -> dict:
    """Median wall and CPU seconds of read + reconstruct + write (``runs`` runs after one warm-up)
    with whichever fusedge is imported: the ``--baseline-src`` child runs this with the baseline's."""
    cal = read_fringe_calibration(d / "FRINGE.json")
    tot, cpu = [], []
    for i in range(runs + 1):
        c0, t0 = time.process_time(), time.perf_counter()
        stacks, sat = load_stacks(d, cal.frames, image_size=cal.camera.image_size)
        rec = reconstruct_fringe(stacks, cal, saturation_level=sat)
        write_fringe_outputs(rec, cal, out)
        if i:
            tot.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return {"total": statistics.median(tot), "cpu": statistics.median(cpu), "runs": runs}


def _baseline_runs(src: Path, d: Path, runs: int, out: Path) -> dict:
    """:func:`_timed_runs` in a child process that imports fusedge from ``src`` (e.g. ``git archive
    <rev> src | tar -x -C DIR``, then DIR/src)."""
    import os
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(src)}
    code = (f"import sys, json; sys.path.insert(0, {str(Path(__file__).parent)!r}); import fringe; "
            f"print(json.dumps(fringe._timed_runs(fringe.Path({str(d)!r}), {runs}, fringe.Path({str(out)!r}))))")
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def speed(root: Path, runs: int, baseline_src: Path | None = None) -> dict:
    d = _speed_capture(root)
    base = [_baseline_runs(baseline_src, d, runs, root / "base_out")] if baseline_src else []
    cal = read_fringe_calibration(d / "FRINGE.json")
    rays = camera_ray_grid(cal.camera)
    t = {k: [] for k in ("read", "decode", "geometry", "write", "total", "cpu", "plain", "plain_read")}
    prof = {k: [] for k, _ in SPEED_STEPS}
    for _ in range(runs):
        c0 = time.process_time()
        t0 = time.perf_counter()
        stacks, sat = load_stacks(d, cal.frames, image_size=cal.camera.image_size)
        t1 = time.perf_counter()
        rec = reconstruct_fringe(stacks, cal, saturation_level=sat)
        t2 = time.perf_counter()
        write_fringe_outputs(rec, cal, root / "speed_out")
        t3 = time.perf_counter()
        t["cpu"].append(time.process_time() - c0)
        t["read"].append(t1 - t0)
        t["decode"].append(rec.stats["decode_s"])
        t["geometry"].append(rec.stats["geometry_s"])
        t["write"].append(t3 - t2)
        t["total"].append(t3 - t0)
        for k in prof:
            prof[k].append(rec.stats.get("profile_s", {}).get(k, 0.0))
        # baseline: read, plain decode, triangulate, write the cloud only
        t0 = time.perf_counter()
        stacks, sat = load_stacks(d, cal.frames, image_size=cal.camera.image_size)
        t1 = time.perf_counter()
        z = plain_decoder(stacks, cal, cal.gamma, rays)
        ok = np.isfinite(z)
        pts = np.column_stack([rays[0][ok] * z[ok], rays[1][ok] * z[ok], z[ok]]).astype("<f8")
        head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\nproperty double x\n"
                "property double y\nproperty double z\nend_header\n").encode()
        (root / "plain.ply").write_bytes(head + pts.tobytes())
        t["plain"].append(time.perf_counter() - t0)
        t["plain_read"].append(t1 - t0)
    out = {k: statistics.median(v) for k, v in t.items()}
    out["profile"] = {k: statistics.median(v) for k, v in prof.items()}
    if baseline_src:  # before and after this process's runs (the load drifts)
        base.append(_baseline_runs(baseline_src, d, runs, root / "base_out"))
        mine = _timed_runs(d, runs, root / "speed_out")  # the same loop as the baseline's child
        out["baseline"] = {"src": str(baseline_src), "total": statistics.median([b["total"] for b in base]),
                           "cpu": statistics.median([b["cpu"] for b in base]), "blocks": base,
                           "this_total": mine["total"], "this_cpu": mine["cpu"]}
    out["min_total"] = min(t["total"])
    out["n_points"] = rec.stats["n_points"]
    out["runs"] = runs
    out["machine"] = machine_line()  # the load while the runs ran
    return out


def speed_section(sp) -> list[str]:
    """The speed section of the report (from its heading line to the end)."""
    L = [SPEED_HEADING, "", f"machine (at the end of the runs): {sp['machine']}", "",
         f"1280 x 1024 px, 14 PNG frames (16 px x 6 steps, 128 and 1200 px x 4 steps), "
         f"{sp['n_points']} points; median of {sp['runs']} warm runs in this process. "
         f"Rerun alone: `.venv/bin/python benchmarks/fringe.py --speed-only --write benchmarks/results/fringe.md`.",
         "", "| stage | s |", "|---|---|",
         f"| read 14 PNG frames (threads) | {sp['read']:.3f} |",
         f"| decode: phase, gamma, unwrapping, texture correction, noise, mask | {sp['decode']:.3f} |"]
    L += [f"| &nbsp;&nbsp;{label} | {sp['profile'][k]:.3f} |" for k, label in SPEED_STEPS[:5]
          if sp["profile"].get(k, 0.0) > 0 or k not in ("gamma_estimate", "gamma_check")]
    L += [f"| geometry: triangulation and depth noise | {sp['geometry']:.3f} |"]
    L += [f"| &nbsp;&nbsp;{label} | {sp['profile'][k]:.3f} |" for k, label in SPEED_STEPS[5:]]
    L += [f"| write cloud.ply, depth.tiff, depth_sigma.tiff, texture/quality/recovered.png, calib.json | {sp['write']:.3f} |",
          f"| **total, read to files written** (target 0.5 s) | **{sp['total']:.3f}** (fastest {sp['min_total']:.3f}) |",
          f"| CPU seconds of the process over the same run (all threads) | {sp['cpu']:.3f} |",
          f"| baseline: read + plain decoder + triangulation + write cloud.ply | {sp['plain']:.3f} |",
          f"| ratio total / baseline | {sp['total'] / sp['plain']:.2f} |", ""]
    b = sp.get("baseline")
    if b:
        blocks = ", ".join(f"{x['total']:.3f}" for x in b["blocks"])
        L += [f"Against `{b['src']}` (the same read + reconstruct + write loop, {b['blocks'][0]['runs']} warm runs "
              f"in a child process before and after this process's runs; medians): this tree "
              f"{b['this_total']:.3f} s wall / {b['this_cpu']:.3f} s CPU, the baseline "
              f"{b['total']:.3f} s / {b['cpu']:.3f} s (blocks {blocks} s): "
              f"ratio **{b['this_total'] / b['total']:.2f}** wall, **{b['this_cpu'] / b['cpu']:.2f}** CPU.", ""]
    return L


SPEED_HEADING = "## Speed"


def _gamma_check_rows(rows) -> list[str]:
    """Target row of the scenes whose calibration gives the (true) gamma: the check against the
    captures agrees (no gamma replaced, no warning)."""
    c = [r for r in rows if r.get("gamma_check")]
    if not c:
        return []
    kept = sum(r["gamma_check"]["used"] == "given" for r in c)
    dev = max(abs(r["gamma_check"]["captures"] - r["gamma_check"]["given"]) / r["gamma_check"]["tolerance"]
              for r in c if r["gamma_check"]["captures"] is not None)
    return [f"| gamma given (the true one): the captures' estimate agrees, the given one kept | {len(c)} of {len(c)} | "
            f"{kept} of {len(c)} (largest difference {dev:.2f} x the tolerance) | {'yes' if kept == len(c) else 'no'} |",
            f"| runs with a warning | - | {sum(bool(r['warnings']) for r in rows)} of {len(rows)} | - |"]


def _three_step_gamma_rows(rows) -> list[str]:
    """Target rows of the all-3-step scenes without pattern.gamma (gamma by the joint fit)."""
    j = [r for r in rows if r.get("gamma_std") is not None]
    if not j:
        return []
    z = [(r["gamma_fitted"] - (1.0 if r["gamma_true"] is None else r["gamma_true"])) / r["gamma_std"] for r in j]
    q = [r["rms_um"] / r["bound_profile_um"] for r in j]
    return ["| 3-step scenes without pattern.gamma: gamma within 3 of its stated standard errors of the truth | 3 | "
            + ", ".join(f"{'lin' if r['gamma_true'] is None else r['gamma_true']:}: "
                        f"{r['gamma_fitted']:.4f} +- {r['gamma_std']:.4f} ({zz:+.2f})" for r, zz in zip(j, z))
            + f" | {'yes' if all(abs(zz) <= 3 for zz in z) else 'no'} |",
            "| 3-step scenes without pattern.gamma: rms within 1.3 x the limit with the gamma profile | 1.30 | "
            + ", ".join(f"{qq:.2f}" for qq in q) + f" | {'yes' if all(qq <= 1.3 for qq in q) else 'no'} |"]


def _understated_row(rows, name) -> str:
    """The target row 'own estimate >= the rms' (a user reads the stated sigma as how far off a
    pixel may be): how many runs state less, the smallest ratio, and which (``name(row)``)."""
    q = [(r["est_um"] / r["rms_um"], r) for r in rows if np.isfinite(r.get("est_um", np.nan))]
    low = sorted((x for x in q if x[0] < 1.0), key=lambda x: x[0])
    which = ", ".join(f"{name(r)} {v:.3f}" for v, r in low)
    return (f"| own noise estimate >= the rms (stated / measured >= 1.0) | 1.00 | below on {len(low)} of {len(q)}"
            f"{' (' + which + ')' if which else ''}; min {min(v for v, _ in q):.3f}, median "
            f"{float(np.median([v for v, _ in q])):.3f} | {'yes' if not low else 'no'} |")


def report(rows, sp) -> str:
    L = [f"# fusedge reconstruct fringe benchmark -- {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
         "", f"machine: {machine_line()}", ""]
    if rows:
        L += [f"Accuracy: {len(rows)} simulated plates (640 x 480 px at 0.05 mm/px, 4 steps, periods 16/128/1200 px, "
              "PSF 0.6 px, noise 1 GL unless the scene says otherwise). Depth errors on the lit plate top against the "
              "simulator's truth; the limit is the per-pixel phase-noise bound sqrt(2/N) sigma_I / B through the "
              "finest period and the triangulation (rms over the same pixels). The limit with the gamma profile is the "
              "Cramer-Rao bound of the same frames when the offset and gain are known and the fringe is the projector's "
              "((1 + cos) / 2)^gamma (simulator truth) with its harmonics attenuated by the simulator's PSF and "
              "defocus: the gamma table's gain at N = 3 (above the sinusoid's limit at some phases), and for N >= 4 "
              "the phase information of the harmonics (below it).", "",
              "| scene | seed | gamma true / used | rms um | noise limit um | rms / limit | limit with the gamma profile um "
              "| rms / that | own estimate um | own estimate / rms | bias um "
              "| p99 um | top covered | unwrap errors | mixed edge px | plain decoder rms um (covered) | silently wrong "
              "| warnings |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            gt = "linear" if r["gamma_true"] is None else f"{r['gamma_true']:g}"
            gu = "linear" if r["gamma_used"] is None else f"{r['gamma_used']:g}"
            if r.get("gamma_std") is not None:  # the joint fit of all-3-step captures: value and error
                gu = f"{r['gamma_fitted']:.4f} +- {r['gamma_std']:.4f} (joint fit{': linear' if r['gamma_used'] is None else ''})"
            else:
                gu += " (est.)" if r["gamma_mode"] == "estimated" else ""
            L.append(f"| {r['label']} | {r['seed']} | {gt} / {gu} | {r['rms_um']:.2f} | {r['bound_um']:.2f} | "
                     f"{r['ratio']:.2f} | {r['bound_profile_um']:.2f} | {r['rms_um'] / r['bound_profile_um']:.2f} | "
                     f"{r['est_um']:.2f} | {r['est_um'] / r['rms_um']:.2f} | {r['bias_um']:+.2f} | {r['p99_um']:.1f} | "
                     f"{100 * r['coverage']:.1f} % | {r['unwrap_errors']} | {r['mixed']} | "
                     f"{r['plain_rms_um']:.2f} ({100 * r['plain_coverage']:.1f} %) | {r['silently_wrong']} | "
                     + "; ".join(w[:70] + ("..." if len(w) > 70 else "") for w in r.get("warnings", [])) + " |")
        d = [r for r in rows if r["label"] == "defaults"]
        fr = [r["fitted_ratio"] for r in rows if np.isfinite(r["fitted_ratio"])]
        L += ["", "| target | bound | measured | met |", "|---|---|---|---|",
              f"| plate-top rms within 1.3 x the noise limit | 1.30 | worst {max(r['ratio'] for r in rows):.2f} "
              f"(median {statistics.median(r['ratio'] for r in rows):.2f}) | "
              f"{'yes' if all(r['ratio'] <= 1.3 for r in rows) else 'no'} |",
              f"| own noise estimate within 0.8 - 1.25 x the rms | 0.80 - 1.25 | "
              f"{min(r['est_um'] / r['rms_um'] for r in rows):.2f} - {max(r['est_um'] / r['rms_um'] for r in rows):.2f} | "
              f"{'yes' if all(0.8 <= r['est_um'] / r['rms_um'] <= 1.25 for r in rows) else 'no'} |",
              _understated_row(rows, lambda r: f"seed {r['seed']}"),
              f"| rms on the simulator's defaults | 7 um | {max(r['rms_um'] for r in d):.2f} um | "
              f"{'yes' if max(r['rms_um'] for r in d) <= 7 else 'no'} |",
              f"| lit plate top covered | 97 % | worst {100 * min(r['coverage'] for r in rows):.1f} % | "
              f"{'yes' if min(r['coverage'] for r in rows) >= 0.97 else 'no'} |",
              f"| unwrapping errors | 0 | {sum(r['unwrap_errors'] for r in rows)} | "
              f"{'yes' if sum(r['unwrap_errors'] for r in rows) == 0 else 'no'} |",
              "| gamma estimated from the captures | - | "
              + ", ".join(f"{'lin' if r['gamma_true'] is None else r['gamma_true']:}->"
                          f"{'lin' if r['gamma_used'] is None else r['gamma_used']}"
                          for r in rows if r["gamma_mode"] == "estimated") + " | - |",
              ] + _three_step_gamma_rows(rows) + _gamma_check_rows(rows) + [
              "| partly saturated pixels fitted: rms within 1.3 x their own estimate | 1.30 | "
              + (f"worst {max(fr):.2f} ({len(fr)} scenes with >= 50 fitted px) | {'yes' if max(fr) <= 1.3 else 'no'} |"
                 if fr else "- | - |"),
              f"| silently wrong scenes | 0 | {sum(r['silently_wrong'] for r in rows)} of {len(rows)} | "
              f"{'yes' if sum(r['silently_wrong'] for r in rows) == 0 else 'no'} |", ""]
        L += ["Partly saturated pixels (a frame of the finest period saturated, or fewer than 3 clean frames in "
              "another period): fitted to the clean frames of all periods (offset and gain shared); their rms against "
              "their own noise estimate (the ratio where >= 50 px).", "",
              "| scene | seed | fitted px on the lit top | rms um | own estimate um | rms / estimate |",
              "|---|---|---|---|---|---|"]
        L += [f"| {r['label']} | {r['seed']} | {r['fitted']} | {r['fitted_rms_um']:.2f} | {r['fitted_est_um']:.2f} | "
              + (f"{r['fitted_ratio']:.2f} |" if np.isfinite(r["fitted_ratio"]) else "- |") for r in rows if r["fitted"] > 0]
        L += ["", "Lit plate-top pixels left out, by the first test that removed them (% of the lit top; in brackets "
              "the share of them within 2 px of the lit top's edge in the truth: a shadow, a hole rim, the boundary).",
              "", "| scene | seed | covered | " + " | ".join(lbl for _, lbl in LOSS) + " |",
              "|---|---|---|" + "---|" * len(LOSS)]
        for r in rows:
            lo = r["loss"]
            L.append(f"| {r['label']} | {r['seed']} | {100 * r['coverage']:.1f} % | "
                     + " | ".join(f"{100 * lo[k]:.2f} ({100 * lo[k + '_at_edge']:.0f} %)" for k, _ in LOSS) + " |")
        L.append("")
    if sp:
        L += speed_section(sp)
    return "\n".join(L)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=len(SCENES), help="the first N scenes of the list")
    ap.add_argument("--seeds", type=str, default=None, help="only the scenes of these seeds (comma-separated)")
    ap.add_argument("--speed-runs", type=int, default=5)
    ap.add_argument("--speed-only", action="store_true",
                    help="the speed section alone; with --write it replaces that section of the file")
    ap.add_argument("--out", type=Path, default=None, help="keep the speed capture here (default: a temp folder)")
    ap.add_argument("--write", type=Path, default=None, help="also write the report here (markdown)")
    ap.add_argument("--baseline-src", type=Path, default=None,
                    help="speed: also time the fusedge of this src folder (a child process; e.g. after `git archive "
                         "aa586f5 src | tar -x -C /tmp/base`: /tmp/base/src) and give the ratio")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        scenes = SCENES[: args.scenes]
        if args.seeds:
            keep = {int(x) for x in args.seeds.split(",")}
            scenes = [sc for sc in scenes if sc[1]["seed"] in keep]
        rows = accuracy(scenes) if scenes and not args.speed_only else []
        sp = speed(root, max(args.speed_runs, 1) if args.speed_only else args.speed_runs, args.baseline_src) \
            if args.speed_runs > 0 or args.speed_only else None
    if args.speed_only:
        text = "\n".join(speed_section(sp))
        print(text)
        if args.write:
            old = args.write.read_text() if args.write.is_file() else ""
            head = old.split(SPEED_HEADING)[0].rstrip("\n") if SPEED_HEADING in old else old.split("\nSpeed: ")[0].rstrip("\n")
            args.write.parent.mkdir(parents=True, exist_ok=True)
            args.write.write_text((head + "\n\n" if head else "") + text + "\n")
        return
    text = report(rows, sp)
    print(text)
    if args.write:
        old = args.write.read_text() if args.write.is_file() else ""
        text += "\n"
        if sp is None and SPEED_HEADING in old:  # an accuracy-only write keeps the file's speed section
            text = text.rstrip("\n") + "\n\n" + SPEED_HEADING + old.split(SPEED_HEADING, 1)[1]
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text)


if __name__ == "__main__":
    main()
