"""Benchmark of `fusedge calibrate`: simulated captures against their truth, the LaserMat boards.

camera: N runs (default 40) of `fusedge sim calibration camera` (25 views of a 15 x 11 checkerboard,
960 x 720 px, a new camera per seed) -> `calibrate camera`; errors of f and the principal point,
and how often they fall inside 3 reported sigma.  Real boards: the LaserMat photos.
extrinsics: rigs of `fusedge sim calibration extrinsics` (drilled plates) -> `calibrate extrinsics`;
rotation / translation errors, and `measure` on parts of the same rig with the estimated against
the true calib.json; the same rigs with stepped plates (`--relief step`, 4-8 mm; --tall-step-rigs:
15-20 mm), calibrated from the top level's holes only and from both levels, with the Gauss-Newton
models (step height, edge lines, a known plate drawing).
fringe: heads of `fusedge sim calibration fringe` (640 x 480 camera, 0.05 mm/px, 1024 x 768 projector)
-> `calibrate fringe` (gamma from the fringes); the head against its truth, the corners of held-out
board views triangulated, and `reconstruct fringe` on plates of the same head with the estimated
against the true FRINGE.json.

Usage: python benchmarks/calibrate.py [--camera-runs 40] [--rigs 4] [--step-rigs 4] [--tall-step-rigs 0] [--views 8] [--parts 3]
                                      [--fringe-heads 3] [--fringe-views 10] [--fringe-parts 3]
The extrinsics section alone: python benchmarks/calibrate.py --keep --camera-runs 0 --fringe-heads 0 --laser-seeds 0
Writes benchmarks/results/calibrate.md (and .json).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _machine import machine_line  # noqa: E402


def camera_runs(n: int) -> dict:
    from fusedge.calibrate.boards import Board
    from fusedge.calibrate.camera import calibrate_camera
    from fusedge.calibrate.boards import detect_board
    from fusedge.errors import FusedgeError
    from fusedge.sim.calibration import simulate_camera_views

    rows = []
    for seed in range(n):
        t0 = time.perf_counter()
        cap = simulate_camera_views(1000 + seed)
        b = Board.checkerboard(cap.board.size, cap.board.square_mm)
        t1 = time.perf_counter()
        try:
            views = [detect_board(im, b) for im in cap.images]
            cal = calibrate_camera(views, cap.camera.image_size)
        except FusedgeError as e:
            rows.append({"seed": 1000 + seed, "refused": str(e)})
            continue
        t2 = time.perf_counter()
        K, Kt = cal.camera.K, cap.camera.K
        err = {"fx_rel": K[0, 0] / Kt[0, 0] - 1, "fy_rel": K[1, 1] / Kt[1, 1] - 1,
               "cx_px": K[0, 2] - Kt[0, 2], "cy_px": K[1, 2] - Kt[1, 2]}
        z = {"fx": (K[0, 0] - Kt[0, 0]) / cal.std["fx"], "fy": (K[1, 1] - Kt[1, 1]) / cal.std["fy"],
             "cx": err["cx_px"] / cal.std["cx"], "cy": err["cy_px"] / cal.std["cy"]}
        rows.append({"seed": 1000 + seed, **err, "z": z, "rms_px": cal.rms_px, "noise_px": cal.noise_px,
                     "std_fx_px": cal.std["fx"], "std_cx_px": cal.std["cx"], "warnings": cal.warnings,
                     "t_sim_s": t1 - t0, "t_calibrate_s": t2 - t1})
        print(f"camera seed {1000 + seed}: f {1e2 * err['fx_rel']:+.4f} % pp {err['cx_px']:+.3f} {err['cy_px']:+.3f} px "
              f"z {max(abs(v) for v in z.values()):.2f}", flush=True)
    return {"rows": rows}


def real_boards() -> list:
    import cv2

    from fusedge.calibrate.boards import find_board_corners
    from fusedge.calibrate.camera import calibrate_camera

    d = HERE.parent / ".." / "shared" / "data" / "lasermat_laser_triangulation"
    if not d.is_dir():
        d = Path("/work/shared/data/lasermat_laser_triangulation")
    out = []
    for name, pat, sq in (("checker29.jpg", (5, 6), 29.0), ("checker09.jpg", (10, 20), 9.0)):
        p = d / name
        if not p.is_file():
            continue
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        t0 = time.perf_counter()
        b = find_board_corners(img, pat, square_mm=sq)
        cal = calibrate_camera([b], (img.shape[1], img.shape[0]))
        out.append({"image": name, "grid": list(b.grid_shape), "scale": b.scale, "rms_px": cal.rms_px,
                    "noise_px": cal.noise_px, "f_px": cal.camera.K[0, 0], "std_f_px": cal.std["fx"],
                    "k1": cal.camera.dist[0], "rejected": list(b.notes), "t_s": time.perf_counter() - t0})
    return out


def extrinsics_runs(n_rigs: int, n_views: int, n_parts: int, work: Path) -> dict:
    import cv2

    from fusedge.cli.app import run
    from fusedge.sim.calibration import sim_extrinsics_files

    rows, parts = [], []
    for k in range(n_rigs):
        seed = 2000 + k
        d = work / f"rig{seed}"
        t0 = time.perf_counter()
        sim_extrinsics_files(d, seed=seed, n_views=n_views, n_parts=n_parts)
        t1 = time.perf_counter()
        truth = json.loads((d / "truth.json").read_text())["calibration"]
        code = run(["calibrate", "extrinsics", *[str(p) for p in sorted(d.glob("view_*"))], "--camera",
                    str(d / "cam.json"), "--out", str(d / "calib.json"), "--bootstrap", "50"])
        t2 = time.perf_counter()
        if code != 0:
            rows.append({"seed": seed, "exit": code})
            continue
        est = json.loads((d / "calib.json").read_text())
        R, Rt = np.array(est["R"]), np.array(truth["R"])
        t, tt = np.array(est["t"]), np.array(truth["t"])
        ang = float(np.degrees(np.linalg.norm(cv2.Rodrigues(R @ Rt.T)[0])))
        X = np.array([json.loads((p / "truth.json").read_text())["holes"][0]["center_mm"] for p in sorted(d.glob("view_*"))])
        Xm = X.mean(0)
        at_data = (R @ Xm + t) - (Rt @ Xm + tt)
        rows.append({"seed": seed, "rotation_err_deg": ang, "t_err_mm": (t - tt).tolist(),
                     "err_at_data_um": (1e3 * at_data).tolist(), "data_distance_mm": float((Rt @ Xm + tt)[2]), "rms_px": est["rms_px"], "std": est["std"],
                     "geometry": est.get("view_geometry"), "warnings": est.get("warnings", []),
                     "t_sim_s": t1 - t0, "t_calibrate_s": t2 - t1})
        print(f"rig {seed}: rotation {ang:.4f} deg, at data {np.round(1e3 * at_data, 1)} um", flush=True)
        for pdir in sorted(d.glob("part_*")):
            res = {}
            for which, cal in (("true", pdir / "calib.json"), ("est", d / "calib.json")):
                o = pdir / f"m_{which}"
                code = run(["measure", "--image", str(pdir / "image.png"), "--cloud", str(pdir / "cloud.ply"),
                            "--calib", str(cal), "--out", str(o)])
                res[which] = json.loads((o / "result.json").read_text()) if code in (0, 1) else None
            tr = json.loads((pdir / "truth.json").read_text())
            parts.append(_compare_parts(seed, pdir.name, res, tr))
    return {"rows": rows, "parts": parts}


def _measure_parts(d: Path, tag: str, calib: Path | None = None) -> dict:
    """`measure` on every ``part_*`` of a rig folder with ``calib`` (None: each part's true calib.json):
    {part: result.json or None when not measured}."""
    from fusedge.cli.app import run

    out = {}
    for pdir in sorted(d.glob("part_*")):
        o = pdir / f"m_{tag}"
        code = run(["measure", "--image", str(pdir / "image.png"), "--cloud", str(pdir / "cloud.ply"), "--calib",
                    str(calib if calib is not None else pdir / "calib.json"), "--out", str(o)])
        out[pdir.name] = json.loads((o / "result.json").read_text()) if code in (0, 1) else None
    return out


def stepped_runs(n_rigs: int, n_views: int, n_parts: int, work: Path, step_mm=(4.0, 8.0)) -> dict:
    """The rigs of :func:`extrinsics_runs` (same seeds, same parts) with stepped calibration plates
    (``--relief step``: a second level 4-8 mm higher, holes on both): calibrated from the top-most
    level's holes only and from both levels; the pose against the truth and `measure` on the parts with
    each estimate against `measure` with the true calib.json."""
    import cv2

    from fusedge.jobs.calibrate import calibrate_extrinsics_files
    from fusedge.sim.calibration import sim_extrinsics_files

    rows = []
    for k in range(n_rigs):
        seed = 2000 + k
        d = work / f"step{seed}"
        t0 = time.perf_counter()
        sim_extrinsics_files(d, seed=seed, n_views=n_views, n_parts=n_parts, relief="step", step_mm=step_mm)
        t_sim = time.perf_counter() - t0
        truth = json.loads((d / "truth.json").read_text())["calibration"]
        Rt, tt = np.array(truth["R"]), np.array(truth["t"])
        true_meas = _measure_parts(d, "true")
        views = sorted(d.glob("view_*"))
        X = np.vstack([[h["center_mm"] for h in json.loads((v / "truth.json").read_text())["holes"]] for v in views])
        Xm = X.mean(0)
        for levels in (1, 2):
            cal = d / f"calib_levels{levels}.json"
            tic = time.perf_counter()
            try:
                est = calibrate_extrinsics_files(views, d / "cam.json", out=cal, n_bootstrap=50, max_levels=levels)
            except Exception as e:  # a refusal is a row
                rows.append({"seed": seed, "levels": levels, "exit": type(e).__name__, "reason": str(e)})
                continue
            t_cal = time.perf_counter() - tic
            R, t = np.array(est["R"]), np.array(est["t"])
            at = 1e3 * ((R @ Xm + t) - (Rt @ Xm + tt))
            est_meas = _measure_parts(d, f"levels{levels}", cal)
            parts = [_compare_parts(seed, k, {"true": true_meas[k], "est": est_meas[k]}, None) for k in sorted(est_meas)]
            rows.append({"seed": seed, "levels": levels, "exit": 0,
                         "rotation_err_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(R @ Rt.T)[0]))),
                         "t_err_mm": (t - tt).tolist(), "err_at_data_um": at.tolist(),
                         "data_distance_mm": float((Rt @ Xm + tt)[2]), "rms_px": est["rms_px"], "std": est["std"],
                         "geometry": est.get("view_geometry"), "warnings": est.get("warnings", []),
                         "pairs": est["n_pairs"], "t_sim_s": t_sim, "t_calibrate_s": t_cal, "parts": parts})
            print(f"stepped rig {seed}, levels {levels}: rotation {rows[-1]['rotation_err_deg']:.4f} deg, at data "
                  f"{np.round(at, 1)} um", flush=True)
    return {"rows": rows, "models": stepped_models(rows, n_views, work), "step_mm": list(step_mm)}


def stepped_models(rows, n_views: int, work: Path) -> list:
    """The models of :func:`step_conditioning` and :func:`drawing_conditioning` on each stepped rig (the
    image residual per coordinate: the both-level fit's rms / sqrt(2))."""
    out = []
    for r in rows:
        if r.get("exit") != 0 or r["levels"] != 2:
            continue
        d = work / f"step{r['seed']}"
        out.append({"seed": r["seed"], "sigma_px": r["rms_px"] / np.sqrt(2),
                    "steps": step_conditioning(d, n_views, r["rms_px"] / np.sqrt(2)),
                    "drawing": drawing_conditioning(d, n_views)})
    return out


def _scale_cell(r) -> str:
    """'error / predicted std, bootstrap std' of the scale at the data, ppm (the camera's distance to the
    data's centre, relative), or '-' for rows written before it was recorded."""
    g = r.get("geometry") or {}
    if "data_distance_mm" not in r or "predicted_scale_std_ppm" not in g:
        return "-"
    err = 1e3 * r["err_at_data_um"][2] / r["data_distance_mm"]
    return f"{err:+.0f} / {g['predicted_scale_std_ppm']:.0f}, {g.get('bootstrap_scale_std_ppm', float('nan')):.0f}"


def line_conditioning(d: Path, n_views: int, sigma_px: float, line_um=(None, 1.0, 3.0, 10.0), length_mm: float = 20.0) -> list:
    """What a straight plate boundary per view would add to the pose (a model, not a measurement): the
    Gauss-Newton rotation std and scale std at the data (as `view_geometry` computes them, ``sigma_px`` on
    each coordinate of every hole centre) on the rig's true hole geometry, without and with one boundary line per view in the
    plate's plane (``length_mm`` long, 6 mm from the holes' centre, its offset known to ``line_um`` um
    and its direction to sqrt(12) x that over its length: a fitted line's)."""
    from fusedge.calibrate.extrinsics import _skew, scale_std_ppm

    tr = json.loads((d / "truth.json").read_text())["calibration"]
    K, R, t = np.array(tr["K"]), np.array(tr["R"]), np.array(tr["t"])

    def rows(X):  # d(u, v) / d(w, d) of the pinhole projection of X + w x X + d
        dX = np.hstack([-_skew(X), np.eye(3)])
        return np.array([K[0, 0] * (dX[0] / X[2] - X[0] * dX[2] / X[2] ** 2),
                         K[1, 1] * (dX[1] / X[2] - X[1] * dX[2] / X[2] ** 2)])

    views = []
    for i in range(n_views):
        v = json.loads((d / f"view_{i:02d}" / "truth.json").read_text())
        views.append((np.array([h["center_mm"] for h in v["holes"]]) @ R.T + t, np.array(v["top_plane"]["normal"]) @ R.T))
    Xm = np.vstack([X for X, _ in views]).mean(0)
    out = []
    for s_um in line_um:
        info = np.zeros((6, 6))
        for X, n in views:
            for x in X:
                J = rows(x)
                info += J.T @ J / sigma_px ** 2
            if s_um is None:
                continue
            e = np.cross(n, [0.0, 1.0, 0.0])
            e /= np.linalg.norm(e)
            c = X.mean(0) + 6.0 * np.cross(n, e)
            a, b = c - 0.5 * length_mm * e, c + 0.5 * length_mm * e
            ua, ub = (K @ a)[:2] / a[2], (K @ b)[:2] / b[2]
            L = float(np.linalg.norm(ub - ua))
            nrm = np.array([-(ub - ua)[1], (ub - ua)[0]]) / L
            s_off = 1e-3 * s_um * K[0, 0] / c[2]
            J = np.vstack([nrm @ (0.5 * (rows(a) + rows(b))), (nrm @ rows(b) - nrm @ rows(a)) / L])
            info += J.T @ np.diag([1 / s_off ** 2, L ** 2 / (12 * s_off ** 2)]) @ J
        cov = np.linalg.inv(info)
        out.append({"line_um": s_um, "rotation_std_deg": float(np.degrees(np.sqrt(np.max(np.diag(cov)[:3])))),
                    "scale_std_ppm": scale_std_ppm(cov, Xm)})
    return out


def _gn_pose_std(K, R, t, X_views, segments, sigma_px):
    """Gauss-Newton std of the rotation (deg, the largest about the camera axes) and of the scale at the
    data (ppm) of one pose over all views' hole centres ``X_views`` (sensor frame, ``sigma_px`` on each image
    coordinate) and line segments ``segments`` [(a (3,), b (3,), offset std um)] in the image (offset and
    direction of each: a fitted line's)."""
    from fusedge.calibrate.extrinsics import _skew, scale_std_ppm

    def rows(X):  # d(u, v) / d(w, d) of the pinhole projection of X + w x X + d (camera frame)
        dX = np.hstack([-_skew(X), np.eye(3)])
        return np.array([K[0, 0] * (dX[0] / X[2] - X[0] * dX[2] / X[2] ** 2),
                         K[1, 1] * (dX[1] / X[2] - X[1] * dX[2] / X[2] ** 2)])

    info = np.zeros((6, 6))
    Xc_all = [np.asarray(X) @ R.T + t for X in X_views]
    for Xc in Xc_all:
        for x in Xc:
            J = rows(x)
            info += J.T @ J / sigma_px ** 2
    for a, b, s_um in segments:
        a, b = R @ a + t, R @ b + t
        ua, ub = (K @ a)[:2] / a[2], (K @ b)[:2] / b[2]
        L = float(np.linalg.norm(ub - ua))
        nrm = np.array([-(ub - ua)[1], (ub - ua)[0]]) / L
        s_off = 1e-3 * s_um * K[0, 0] / (0.5 * (a[2] + b[2]))
        J = np.vstack([nrm @ (0.5 * (rows(a) + rows(b))), (nrm @ rows(b) - nrm @ rows(a)) / L])
        info += J.T @ np.diag([1 / s_off ** 2, L ** 2 / (12 * s_off ** 2)]) @ J
    cov = np.linalg.inv(info)
    return float(np.degrees(np.sqrt(np.max(np.diag(cov)[:3])))), scale_std_ppm(cov, np.vstack(Xc_all).mean(0))


def step_conditioning(d: Path, n_views: int, sigma_px: float, heights_mm=(0.0, None, 10.0, 15.0, 20.0),
                      line_um: float = 3.0, length_mm: float = 15.0) -> list:
    """A model on a stepped rig's true geometry (`--relief step`, ``sigma_px`` per coordinate on every hole
    centre): the Gauss-Newton rotation and scale std at the data with the upper level's holes moved along
    the plate normal to a step of ``heights_mm`` (0: every hole on one plane; None: the drawn steps), and,
    at the drawn steps, with each view's two straight edges (the outer boundary on the lower level, the
    step's top edge on the upper one, ``length_mm`` of each about the holes, known to ``line_um``) added."""
    tr = json.loads((d / "truth.json").read_text())["calibration"]
    K, R, t = np.array(tr["K"]), np.array(tr["R"]), np.array(tr["t"])
    views = [json.loads((d / f"view_{i:02d}" / "truth.json").read_text()) for i in range(n_views)]
    out = []
    for hgt in heights_mm:
        Xs = []
        for v in views:
            n = np.array(v["top_plane"]["normal"])
            h0 = v["relief"]["step_mm"]
            X = np.array([np.asarray(h["center_mm"]) + (h["level"] * ((hgt if hgt is not None else h0) - h0)) * n
                          for h in v["holes"]])
            Xs.append(X)
        rot, sc = _gn_pose_std(K, R, t, Xs, [], sigma_px)
        out.append({"step_mm": hgt, "lines": False, "rotation_std_deg": rot, "scale_std_ppm": sc})
    segs = []
    for v in views:
        c = np.mean([h["center_mm"] for h in v["holes"]], axis=0)
        for ln in v["lines"]:
            p, e = np.asarray(ln["point_mm"]), np.asarray(ln["direction"])
            q = p + ((c - p) @ e) * e  # the line's point nearest the holes' centre
            segs.append((q - 0.5 * length_mm * e, q + 0.5 * length_mm * e, line_um))
    rot, sc = _gn_pose_std(K, R, t, [np.array([h["center_mm"] for h in v["holes"]]) for v in views], segs, sigma_px)
    out.append({"step_mm": None, "lines": True, "line_um": line_um, "rotation_std_deg": rot, "scale_std_ppm": sc})
    return out


def drawing_conditioning(d: Path, n_views: int, sigma_cloud_um=(2.0, 4.0, 7.0), sigma_img_px: float = 0.02,
                         sigma_plane_um: float = 0.5) -> list:
    """What a known plate drawing would give (a model on the rig's true geometry): one pose and a rigid pose
    of the plate per view, fitted to the image centres (``sigma_img_px``) and to the cloud's hole centres
    (``sigma_cloud_um`` across, ``sigma_plane_um`` along the probe axis) of a drawing known exactly,
    against the fit without a drawing (every cloud centre a point of its own, the image residual's rms
    per coordinate ``sqrt(sigma_cloud^2 f^2 / Z^2 + sigma_img^2)``): the Gauss-Newton rotation std (deg) and
    scale std at the data (ppm) of the camera pose."""
    from fusedge.calibrate.extrinsics import _skew, scale_std_ppm

    tr = json.loads((d / "truth.json").read_text())["calibration"]
    K, R, t = np.array(tr["K"]), np.array(tr["R"]), np.array(tr["t"])
    views = [np.array([h["center_mm"] for h in json.loads((d / f"view_{i:02d}" / "truth.json").read_text())["holes"]])
             for i in range(n_views)]

    def proj_rows(Xc):
        x, y, z = Xc
        return np.array([[K[0, 0] / z, 0, -K[0, 0] * x / z ** 2], [0, K[1, 1] / z, -K[1, 1] * y / z ** 2]])

    Xc_all = np.vstack([X @ R.T + t for X in views])
    z_med = float(np.median(Xc_all[:, 2]))
    out = []
    for s_c in sigma_cloud_um:
        n = 6 + 6 * n_views
        info = np.zeros((n, n))
        for i, X in enumerate(views):
            ctr = X.mean(0)
            for x in X:
                xc = R @ x + t
                P = proj_rows(xc)
                # image: d u / d(w, d) of the camera pose, and d u / d(omega_i, tau_i) of the plate's pose
                # (sensor frame: x' = x + omega x (x - ctr) + tau)
                Jw = P @ np.hstack([-_skew(xc), np.eye(3)])
                Jp = P @ R @ np.hstack([-_skew(x - ctr), np.eye(3)])
                J = np.zeros((2, n))
                J[:, :6], J[:, 6 + 6 * i:12 + 6 * i] = Jw, Jp
                info += J.T @ J / sigma_img_px ** 2
                # cloud: the hole centre x' itself
                Jc = np.zeros((3, n))
                Jc[:, 6 + 6 * i:12 + 6 * i] = np.hstack([-_skew(x - ctr), np.eye(3)])
                W = np.diag([1 / (1e-3 * s_c) ** 2, 1 / (1e-3 * s_c) ** 2, 1 / (1e-3 * sigma_plane_um) ** 2])
                info += Jc.T @ W @ Jc
        cov = np.linalg.inv(info)[:6, :6]
        rot_d = float(np.degrees(np.sqrt(np.max(np.diag(cov)[:3]))))
        sc_d = scale_std_ppm(cov, Xc_all.mean(0))
        sig = float(np.hypot(1e-3 * s_c * K[0, 0] / z_med, sigma_img_px))
        rot_n, sc_n = _gn_pose_std(K, R, t, views, [], sig)
        out.append({"sigma_cloud_um": s_c, "without": [rot_n, sc_n], "with_drawing": [rot_d, sc_d]})
    return out


def views_study(seed: int, n_views: int, n_parts: int, work: Path) -> dict:
    """One rig with ``n_views`` plate views: calibrated from its first 8 (the main section's views of
    that seed) and from all of them; rotation error, the pose's error at the data, the predicted and
    bootstrap std, and `measure` with each estimate against `measure` with the true calib.json."""
    import cv2

    from fusedge.cli.app import run
    from fusedge.sim.calibration import sim_extrinsics_files

    d = work / f"views{seed}_{n_views}"
    sim_extrinsics_files(d, seed=seed, n_views=n_views, n_parts=n_parts)
    truth = json.loads((d / "truth.json").read_text())["calibration"]
    Rt, tt = np.array(truth["R"]), np.array(truth["t"])
    true_meas = _measure_parts(d, "true")
    rows = []
    for n in sorted({min(8, n_views), n_views}):
        cal = d / f"calib_{n}.json"
        tic = time.perf_counter()
        code = run(["calibrate", "extrinsics", *[str(d / f"view_{i:02d}") for i in range(n)], "--camera",
                    str(d / "cam.json"), "--out", str(cal), "--bootstrap", "50"])
        if code != 0:
            rows.append({"views": n, "exit": code})
            continue
        t_cal = time.perf_counter() - tic
        est = json.loads(cal.read_text())
        R, t = np.array(est["R"]), np.array(est["t"])
        X = np.array([json.loads((d / f"view_{i:02d}" / "truth.json").read_text())["holes"][0]["center_mm"]
                      for i in range(n)])
        at = 1e3 * ((R @ X.mean(0) + t) - (Rt @ X.mean(0) + tt))
        est_meas = _measure_parts(d, f"est_{n}", cal)
        parts = [_compare_parts(seed, k, {"true": true_meas[k], "est": est_meas[k]}, None) for k in sorted(est_meas)]
        rows.append({"views": n, "exit": 0, "rotation_err_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(R @ Rt.T)[0]))),
                     "err_at_data_um": at.tolist(), "data_distance_mm": float((Rt @ X.mean(0) + tt)[2]),
                     "std": est["std"], "geometry": est.get("view_geometry"),
                     "t_calibrate_s": t_cal, "parts": parts})
        rows[-1]["line_conditioning"] = line_conditioning(d, n, est["rms_px"] / np.sqrt(2))  # per coordinate
        print(f"views study rig {seed}, {n} views: rotation {rows[-1]['rotation_err_deg']:.4f} deg, at data "
              f"{np.round(at, 1)} um", flush=True)
    return {"seed": seed, "rows": rows}


def _compare_parts(seed, name, res, truth):
    if res["true"] is None or res["est"] is None:
        return {"seed": seed, "part": name, "measured": False}
    d_t = [h["diameter_mm"] for h in res["true"]["holes"]]
    d_e = [h["diameter_mm"] for h in res["est"]["holes"]]
    cd_t = [c["distance_mm"] for c in res["true"]["critical_dimensions"]]
    cd_e = [c["distance_mm"] for c in res["est"]["critical_dimensions"]]
    ok = len(d_t) == len(d_e) and len(cd_t) == len(cd_e)
    dd = [1e3 * (a - b) for a, b in zip(sorted(d_e), sorted(d_t))] if ok else []
    dcd = [1e3 * (a - b) for a, b in zip(sorted(cd_e), sorted(cd_t))] if ok else []

    def u_cal(f, key):  # the calibration term of the estimate's budget, um (0 when not stated)
        b = f.get("uncertainty") or {}
        b = b.get(key, b) if key else b
        return 1e3 * float((b.get("terms_mm") or {}).get("calibration", 0.0))

    hs = sorted(res["est"]["holes"], key=lambda h: h["diameter_mm"])
    cs = sorted(res["est"]["critical_dimensions"], key=lambda c: c["distance_mm"])

    def ok_both(key, field):  # per feature (sorted as above): verdict ok with both calibrations
        a = sorted(res["est"][key], key=lambda f: f[field])
        b = sorted(res["true"][key], key=lambda f: f[field])
        return [fa.get("verdict") == "ok" and fb.get("verdict") == "ok" for fa, fb in zip(a, b)]

    return {"seed": seed, "part": name, "measured": True, "same_features": ok, "d_diff_um": dd, "cd_diff_um": dcd,
            "d_ucal_um": [u_cal(h, "diameter") for h in hs] if ok else [],
            "cd_ucal_um": [u_cal(c, None) for c in cs] if ok else [],
            "d_ok_both": ok_both("holes", "diameter_mm") if ok else [],
            "cd_ok_both": ok_both("critical_dimensions", "distance_mm") if ok else []}


def _plane_thickness(points, top, table):
    c = points[top].mean(0)
    n = np.linalg.svd(points[top] - c, full_matrices=False)[2][2]
    return float(abs(np.median((points[table] - c) @ n)))


def fringe_runs(n_heads: int, n_views: int, n_check: int, n_parts: int, work: Path) -> dict:
    import cv2
    import tifffile

    from fusedge.calibrate.boards import read_board
    from fusedge.jobs.calibrate import fringe_corner_check
    from fusedge.cli.app import run
    from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
    from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe, write_fringe_outputs
    from fusedge.sim.calibration import sim_fringe_calibration_files
    from fusedge.sim.plate import LABELS, TOP

    rows = []
    for k in range(n_heads):
        seed = 3000 + k
        d = work / f"head{seed}"
        t0 = time.perf_counter()
        sim_fringe_calibration_files(d, seed=seed, n_views=n_views + n_check, n_parts=n_parts)
        t1 = time.perf_counter()
        views = [str(d / f"view_{i:02d}") for i in range(n_views)]
        out = d / "FRINGE.json"
        code = run(["calibrate", "fringe", *views, "--board", str(d / "board.toml"), "--out", str(out),
                    "--bootstrap", "30"])
        t2 = time.perf_counter()
        truth = json.loads((d / "truth.json").read_text())
        if code != 0:
            rows.append({"seed": seed, "exit": code})
            continue
        est = json.loads(out.read_text())
        tc, c = truth["calibration"], est["calibration"]
        Rt, tt = np.array(tc["projector"]["R"]), np.array(tc["projector"]["t"])
        R, t = np.array(est["projector"]["R"]), np.array(est["projector"]["t"])
        row = {"seed": seed, "exit": 0, "t_sim_s": t1 - t0, "t_calibrate_s": t2 - t1, "rms_px": c["rms_px"],
               "warnings": c["warnings"], "std": c["std"],
               "camera_f_err_rel": est["camera"]["K"][0][0] / tc["camera"]["K"][0][0] - 1,
               "projector_f_err_rel": est["projector"]["K"][0][0] / tc["projector"]["K"][0][0] - 1,
               "camera_f_z": (est["camera"]["K"][0][0] - tc["camera"]["K"][0][0]) / c["std"]["camera_f_px"],
               "projector_f_z": (est["projector"]["K"][0][0] - tc["projector"]["K"][0][0]) / c["std"]["projector_f_px"],
               "rotation_err_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(R @ Rt.T)[0]))),
               "centre_err_mm": float(np.linalg.norm(-R.T @ t + Rt.T @ tt)),
               "gamma_err": est["pattern"]["gamma"] - truth["rig"]["gamma"],
               "in_sample_corner_um": c["corner_distance_um"],
               "depth_std_um": c["std"]["depth_at_working_distance_um"]}
        board = read_board(d / "board.toml")
        checks = [d / f"view_{i:02d}" for i in range(n_views, n_views + n_check)]
        for name, cal in (("est", est), ("true", tc)):
            e = np.concatenate([r["distance_err_mm"] for r in fringe_corner_check(checks, board, cal)]) * 1e3
            row[f"held_out_{name}_um"] = {"rms": float(np.sqrt(np.mean(e ** 2))), "max": float(np.abs(e).max()),
                                          "pairs": int(e.size)}
        parts = []
        for pdir in sorted(d.glob("part_*")):
            depth_t = tifffile.imread(pdir / "truth_depth.tiff").astype(np.float64)
            lab = cv2.imread(str(pdir / "truth_label.png"), cv2.IMREAD_UNCHANGED).astype(int) - 1
            thick_t = json.loads((pdir / "truth.json").read_text())["thickness_mm"]
            pr = {"part": pdir.name}
            meas = {}
            for name, cal in (("true", tc), ("est", est)):
                fc = fringe_calibration_from_dict(cal)
                st, sat = load_stacks(pdir, fc.frames)
                rec = reconstruct_fringe(st, fc, saturation_level=sat)
                top = rec.mask & (lab == TOP)
                err = rec.depth_mm.astype(np.float64)[top] - depth_t[top]
                rr, cc = np.nonzero(top)
                A = np.column_stack([np.ones(rr.size), rr, cc]).astype(np.float64)
                shape = err - A @ np.linalg.lstsq(A, err, rcond=None)[0]  # the error about its best plane
                pr[name] = {"rms_um": float(1e3 * np.sqrt(np.mean(err ** 2))), "bias_um": float(1e3 * np.mean(err)),
                            "std_um": float(1e3 * np.std(err)), "shape_rms_um": float(1e3 * np.sqrt(np.mean(shape ** 2))),
                            "thickness_err_um": 1e3 * (_plane_thickness(rec.points_mm, top, rec.mask & (lab == LABELS.index("table"))) - thick_t)}
                write_fringe_outputs(rec, fc, pdir / f"rec_{name}")
                o = pdir / f"m_{name}"
                code = run(["measure", "--image", str(pdir / f"rec_{name}" / "texture.png"), "--cloud",
                            str(pdir / f"rec_{name}" / "cloud.ply"), "--calib", str(pdir / f"rec_{name}" / "calib.json"),
                            "--out", str(o)])
                meas[name] = json.loads((o / "result.json").read_text()) if code in (0, 1) else None
            pr["bias_from_f_um"] = float(1e3 * np.median(depth_t[lab == TOP]) * row["camera_f_err_rel"])
            pr["measure"] = _compare_parts(seed, pdir.name, meas, None)
            parts.append(pr)
        row["parts"] = parts
        rows.append(row)
        print(f"fringe head {seed}: f err {1e2 * row['camera_f_err_rel']:+.4f} % (z {row['camera_f_z']:+.1f}), held-out "
              f"corners est {row['held_out_est_um']['rms']:.1f} / true {row['held_out_true_um']['rms']:.1f} um rms, "
              f"parts std ratio {[round(p['est']['std_um'] / p['true']['std_um'], 2) for p in parts]}", flush=True)
    return {"rows": rows}


def _compare_height_maps(h_true, h_est, truth) -> dict:
    """Cell by cell: the height map with the estimated LASER.json against the one with the true, and
    both against the simulator's map (the maps share origin and pitch; the simulator's may be a row
    or column short)."""
    import cv2

    both = np.isfinite(h_true) & np.isfinite(h_est)
    diff = np.abs(h_est - h_true)[both]
    # cells away from a height step: the simulator's map spans < 1 mm over their 7 x 7 neighbourhood
    # (1.5 mm each side).  A cell on or beside a wall mixes the top, the wall and the floor, and a sheet
    # shifted by a few um moves which one it gets (the points on a vertical wall land on either side).
    h, w = min(truth.shape[0], h_true.shape[0]), min(truth.shape[1], h_true.shape[1])
    tz = np.full(h_true.shape, -1e3, np.float32)
    tz[:h, :w] = np.nan_to_num(truth[:h, :w], nan=-1e3)
    k7 = np.ones((7, 7))
    flat_map = cv2.dilate(tz, k7) - cv2.erode(tz, k7) < 1.0
    flat = flat_map[both]
    row = {"cells": int(both.sum()), "only_one": int(np.sum(np.isfinite(h_true) != np.isfinite(h_est))),
           "median_um": float(1e3 * np.median(diff)), "p99_um": float(1e3 * np.percentile(diff, 99)),
           "max_um": float(1e3 * diff.max()), "within_50um": float(np.mean(diff <= 0.05)),
           "flat_cells": int(flat.sum()), "flat_max_um": float(1e3 * diff[flat].max()),
           "flat_p99_um": float(1e3 * np.percentile(diff[flat], 99)),
           "flat_within_50um": float(np.mean(diff[flat] <= 0.05))}
    for name, hm in (("true", h_true), ("est", h_est)):
        m = np.isfinite(hm[:h, :w]) & np.isfinite(truth[:h, :w]) & flat_map[:h, :w]
        e = np.abs(hm[:h, :w] - truth[:h, :w])[m]
        row[f"vs_truth_median_{name}_um"] = float(1e3 * np.median(e))
        row[f"vs_truth_within_50um_{name}"] = float(np.mean(e <= 0.05))
    return row


def laser_runs(n_seeds: int, n_views: int, work: Path) -> dict:
    """`fusedge sim laser` scans and `fusedge sim calibration laser` boards of the same rig: the heights of
    `reconstruct laser` with the estimated against the true LASER.json, cell by cell."""
    import tifffile

    from fusedge.cli.app import run

    rows = []
    for k in range(n_seeds):
        seed = 4000 + k
        d = work / f"laser{seed}"
        t0 = time.perf_counter()
        run(["sim", "laser", "--out", str(d / "scan"), "--seed", str(seed), "--views", str(n_views)])
        run(["sim", "calibration", "laser", "--out", str(d / "cal"), "--seed", str(seed)])
        t1 = time.perf_counter()
        code = run(["calibrate", "laser", *[str(p) for p in sorted((d / "cal").glob("pose_*"))], "--camera",
                    str(d / "cal" / "cam.json"), "--board", str(d / "cal" / "board.toml"), "--scan", str(d / "scan"),
                    "--out", str(d / "LASER.json")])
        t2 = time.perf_counter()
        if code != 0:
            rows.append({"seed": seed, "exit": code})
            continue
        H = {}
        for name, cal in (("true", d / "scan" / "laser.json"), ("est", d / "LASER.json")):
            run(["reconstruct", "laser", str(d / "scan"), "--calib", str(cal), "--out", str(d / f"rec_{name}")])
            H[name] = tifffile.imread(d / f"rec_{name}" / "height.tiff").astype(np.float64)
        t3 = time.perf_counter()
        truth = tifffile.imread(d / "scan" / "truth_height.tiff").astype(np.float64)
        row = {"seed": seed, "exit": 0, "views": n_views, **_compare_height_maps(H["true"], H["est"], truth),
               "t_sim_s": t1 - t0, "t_calibrate_s": t2 - t1, "t_reconstruct_s": (t3 - t2) / 2}
        rows.append(row)
        print(f"laser seed {seed}: est vs true heights median {row['median_um']:.1f} um, p99 {row['p99_um']:.1f} um, "
              f"{100 * row['within_50um']:.2f} % within 0.05 mm", flush=True)
    return {"rows": rows}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--camera-runs", type=int, default=40)
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--parts", type=int, default=3)
    ap.add_argument("--step-rigs", type=int, default=4, help="Rigs calibrated from stepped plates (0: skip).")
    ap.add_argument("--tall-step-rigs", type=int, default=0, help="Rigs calibrated from stepped plates with a "
                    "15-20 mm step (0: skip, the default).")
    ap.add_argument("--step-models", action="store_true", help="With --keep --step-rigs 0: recompute the stepped "
                    "rigs' models from their captures in --work.")
    ap.add_argument("--views-study", default="", metavar="SEED:N",
                    help="Also calibrate rig SEED from N views and from its first 8 (e.g. 2001:16); off by default.")
    ap.add_argument("--fringe-heads", type=int, default=3)
    ap.add_argument("--fringe-views", type=int, default=10)
    ap.add_argument("--fringe-check-views", type=int, default=3)
    ap.add_argument("--fringe-parts", type=int, default=3)
    ap.add_argument("--laser-seeds", type=int, default=1)
    ap.add_argument("--laser-views", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("/tmp/fusedge_bench_calibrate"))
    ap.add_argument("--keep", action="store_true", help="Keep the sections of results/calibrate.json not re-run "
                    "(--camera-runs 0 or --rigs 0 skip a section).")
    a = ap.parse_args()
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    res = json.loads((out / "calibrate.json").read_text()) if a.keep and (out / "calibrate.json").is_file() else {}
    stamp = f"{machine_line()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    if a.camera_runs:
        res["camera"] = camera_runs(a.camera_runs)
        res["camera_machine"] = stamp
        res["real_boards"] = real_boards()
    if a.rigs:
        res["extrinsics"] = extrinsics_runs(a.rigs, a.views, a.parts, a.work)
        res["extrinsics_machine"] = stamp
        res["extrinsics_config"] = {"views": a.views, "parts": a.parts, "rigs": a.rigs}
    if a.step_models and res.get("extrinsics_step"):  # the models again, on the kept runs' captures in --work
        res["extrinsics_step"]["models"] = stepped_models(res["extrinsics_step"]["rows"], a.views, a.work)
    if a.step_rigs:
        res["extrinsics_step"] = stepped_runs(a.step_rigs, a.views, a.parts, a.work)
        res["extrinsics_step_machine"] = stamp
        res["extrinsics_step_config"] = {"views": a.views, "parts": a.parts, "rigs": a.step_rigs}
    if a.tall_step_rigs:
        res["extrinsics_tall_step"] = stepped_runs(a.tall_step_rigs, a.views, a.parts, a.work / "tall", step_mm=(15.0, 20.0))
        res["extrinsics_tall_step_machine"] = stamp
        res["extrinsics_tall_step_config"] = {"views": a.views, "parts": a.parts, "rigs": a.tall_step_rigs}
    if a.views_study:
        seed, n = (int(v) for v in a.views_study.split(":"))
        res["extrinsics_views"] = views_study(seed, n, a.parts, a.work)
        res["extrinsics_views_machine"] = stamp
    if a.fringe_heads:
        res["fringe"] = fringe_runs(a.fringe_heads, a.fringe_views, a.fringe_check_views, a.fringe_parts, a.work)
        res["fringe_machine"] = stamp
        res["fringe_config"] = {"views": a.fringe_views, "check_views": a.fringe_check_views, "parts": a.fringe_parts}
    if a.laser_seeds:
        res["laser"] = laser_runs(a.laser_seeds, a.laser_views, a.work)
        res["laser_machine"] = stamp
    (out / "calibrate.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    (out / "calibrate.md").write_text(report(res, a))
    print((out / "calibrate.md").read_text())


def report(res, a) -> str:
    L = ["# `fusedge calibrate` benchmark", "", "Written by `benchmarks/calibrate.py`.", ""]
    cam = res.get("camera", {"rows": []})
    rows = [r for r in cam["rows"] if "z" in r]
    refused = [r for r in cam["rows"] if "refused" in r]
    if rows:
        f = np.array([[r["fx_rel"], r["fy_rel"]] for r in rows]) * 100
        pp = np.array([[r["cx_px"], r["cy_px"]] for r in rows])
        z = np.array([[r["z"][k] for k in ("fx", "fy", "cx", "cy")] for r in rows])
        inside = np.all(np.abs(z) <= 3, axis=1)
        f_ok = np.all(np.abs(f) <= 0.05, axis=1)
        pp_ok = np.all(np.abs(pp) <= 0.3, axis=1)
        silently_wrong = int(np.sum(~(f_ok & pp_ok) & ~inside))
        L += ["## camera (simulated)", "", f"machine: {res['camera_machine']}", "",
              f"{len(rows)} runs ({len(refused)} refused), 25 views of a 15 x 11 checkerboard of 8 mm squares, "
              "960 x 720 px, camera, poses and noise drawn per seed (seeds 1000..); targets: f within 0.05 %, "
              "principal point within 0.3 px, truth inside 3 reported sigma in >= 95 % of the runs.", "",
              "| figure | value |", "|---|---|",
              f"| max abs f error (fx, fy) | {np.abs(f).max():.4f} % |",
              f"| 95th percentile abs f error | {np.percentile(np.abs(f), 95):.4f} % |",
              f"| runs with f within 0.05 % | {f_ok.sum()} / {len(rows)} |",
              f"| max abs principal point error | {np.abs(pp).max():.3f} px |",
              f"| 95th percentile abs principal point error | {np.percentile(np.abs(pp), 95):.3f} px |",
              f"| runs with the principal point within 0.3 px | {pp_ok.sum()} / {len(rows)} |",
              f"| runs with all four inside 3 sigma | {inside.sum()} / {len(rows)} ({100 * inside.mean():.0f} %) |",
              f"| single parameters inside 3 sigma | {(np.abs(z) <= 3).sum()} / {z.size} |",
              f"| median reported std fx / cx | {np.median([r['std_fx_px'] for r in rows]):.3f} / "
              f"{np.median([r['std_cx_px'] for r in rows]):.3f} px |",
              f"| median rms / grid corner noise | {np.median([r['rms_px'] for r in rows]):.4f} / "
              f"{np.median([r['noise_px'] for r in rows]):.4f} px |",
              f"| silently wrong (outside a target and outside 3 sigma, no refusal) | {silently_wrong} |",
              f"| median time: simulate / detect + calibrate | {np.median([r['t_sim_s'] for r in rows]):.1f} / "
              f"{np.median([r['t_calibrate_s'] for r in rows]):.1f} s |", ""]
    if res.get("real_boards"):
        L += ["## camera (real: LaserMat boards, one photo each: principal point held at the centre, k1 only)", "",
              "| photo | grid found | detect scale | rms px | corner noise px | f px | std f px | k1 | rejected |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in res["real_boards"]:
            L.append(f"| {r['image']} | {r['grid'][0]} x {r['grid'][1]} | {r['scale']:g} | {r['rms_px']:.3f} | "
                     f"{r['noise_px']:.3f} | {r['f_px']:.1f} | {r['std_f_px']:.1f} | {r['k1']:.4f} | "
                     f"{'; '.join(r['rejected']) or '-'} |")
        L.append("")
    ex = res.get("extrinsics")
    if ex:
        cfg = res["extrinsics_config"]
        L += ["## extrinsics (simulated rigs, drilled calibration plates)", "", f"machine: {res['extrinsics_machine']}", "",
              f"{cfg['views']} plate views per rig (7-9 holes each, plate tilt 0.2-2 deg, every other view 8-15 deg, "
              "heights +-10 mm), true intrinsics; "
              "targets: rotation within 0.005 deg, translation within 5 um (here: the pose's error at the centre of "
              "the calibration data, and the raw t); `measure` with the estimated calib.json within 1 um of "
              "`measure` with the true one. Tilt / depth spread: the largest angle between two views' plates and the "
              "rms distance of all hole centres from one plane; predicted std: the Gauss-Newton rotation std.", "",
              "| rig | rotation error deg | error at data um (x, y, z) | t error um | rms px | bootstrap std rot deg (x, y, z) | "
              "tilt / depth spread | predicted std deg | scale at data ppm: error / std predicted, bootstrap | warned |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for r in ex["rows"]:
            if "rotation_err_deg" not in r:
                L.append(f"| {r['seed']} | exit {r['exit']} | | | | | | | | |")
                continue
            s = r["std"]
            g = r.get("geometry") or {}
            L.append(f"| {r['seed']} | {r['rotation_err_deg']:.4f} | {', '.join(f'{v:.1f}' for v in r['err_at_data_um'])} | "
                     f"{', '.join(f'{1e3 * v:.0f}' for v in r['t_err_mm'])} | {r['rms_px']:.3f} | "
                     f"{s['rx_deg']:.4f}, {s['ry_deg']:.4f}, {s['rz_deg']:.4f} | "
                     f"{g.get('tilt_spread_deg', float('nan')):.1f} deg / {g.get('depth_spread_mm', float('nan')):.1f} mm | "
                     f"{g.get('predicted_rotation_std_deg', float('nan')):.4f} | {_scale_cell(r)} | "
                     f"{'yes' if r.get('warnings') else 'no'} |")
        pr = [p for p in ex["parts"] if p.get("same_features")]
        if pr:
            dd = np.concatenate([p["d_diff_um"] for p in pr])
            dc = np.concatenate([p["cd_diff_um"] for p in pr]) if any(p["cd_diff_um"] for p in pr) else np.zeros(0)
            L += ["", f"`measure` on {len(pr)} parts of the same rigs ({len(ex['parts']) - len(pr)} with a different "
                  "feature set or not measured), estimated minus true calib.json:", "",
                  "| figure | max abs | median abs | within 1 um |", "|---|---|---|---|",
                  f"| diameter | {np.abs(dd).max():.2f} um | {np.median(np.abs(dd)):.2f} um | {np.sum(np.abs(dd) <= 1)} / {dd.size} |"]
            if dc.size:
                L.append(f"| CD | {np.abs(dc).max():.2f} um | {np.median(np.abs(dc)):.2f} um | {np.sum(np.abs(dc) <= 1)} / {dc.size} |")
            if all("d_ok_both" in p for p in pr):  # verdicts recorded: the features ok with both calibrations
                okd = np.concatenate([p["d_ok_both"] for p in pr]).astype(bool)
                okc = np.concatenate([p["cd_ok_both"] for p in pr]).astype(bool) if dc.size else np.zeros(0, bool)
                for lab, v, m in (("diameter, ok with both", dd, okd), ("CD, ok with both", dc, okc)):
                    if m.any():
                        L.append(f"| {lab} | {np.abs(v[m]).max():.2f} um | {np.median(np.abs(v[m])):.2f} um | "
                                 f"{np.sum(np.abs(v[m]) <= 1)} / {m.sum()} |")
                bad = [f"{p['seed']}/{p['part']} {k} {x:+.2f} um" for p in pr
                       for k, vals, oks in (("D", p["d_diff_um"], p["d_ok_both"]), ("CD", p["cd_diff_um"], p["cd_ok_both"]))
                       for x, o in zip(vals, oks) if not o]
                L += ["", f"Features doubtful with either calibration (measure's own verdict; left out of the 'ok with "
                      f"both' rows): {', '.join(bad) or 'none'}."]
            if any(p.get("d_ucal_um") for p in pr):
                ud = np.concatenate([p["d_ucal_um"] for p in pr])
                uc = np.concatenate([p["cd_ucal_um"] for p in pr]) if dc.size else np.zeros(0)
                inside = int(np.sum(np.abs(dd) <= 2 * ud) + np.sum(np.abs(dc) <= 2 * uc))
                L += ["", f"The estimate's calibration term of u (the pose covariance of calib.json propagated by `measure`): "
                      f"median {np.median(ud):.2f} um on diameters, {np.median(uc) if uc.size else float('nan'):.2f} um on "
                      f"CDs; estimated minus true within 2 u_calibration: {inside} / {dd.size + dc.size}."]
            # a rig is honest when its rotation error lies within 3x the norm of its bootstrap std
            covered = {r["seed"]: r["rotation_err_deg"] <= 3 * np.linalg.norm([r["std"][k] for k in ("rx_deg", "ry_deg", "rz_deg")])
                       for r in ex["rows"] if "rotation_err_deg" in r}
            sw = sum(1 for p in pr if not covered.get(p["seed"], True)
                     and max(np.abs(p["d_diff_um"] + p["cd_diff_um"]), default=0) > 1)
            L += ["", f"Silently wrong (a part off by more than 1 um on a rig whose rotation error lies outside 3x its "
                  f"reported std): {sw}"]
            if all("d_ok_both" in p for p in pr) and any(p.get("d_ucal_um") for p in pr):
                sw2 = sum(1 for p in pr for v, u, o in zip(p["d_diff_um"] + p["cd_diff_um"], p["d_ucal_um"] + p["cd_ucal_um"],
                                                           p["d_ok_both"] + p["cd_ok_both"])
                          if o and abs(v) > 1 and abs(v) > 2 * u)
                L.append(f"Silently wrong features (ok with both calibrations, more than 1 um apart and outside 2 "
                         f"u_calibration of the estimate): {sw2}")
        L.append("")
    for key in ("extrinsics_step", "extrinsics_tall_step"):
        if res.get(key):
            L += _stepped_report(res[key], res[f"{key}_config"], res[f"{key}_machine"])
    vs = res.get("extrinsics_views")
    if vs:
        L += [f"### More views (rig {vs['seed']})", "", f"machine: {res['extrinsics_views_machine']}", "",
              "The same rig calibrated from its first 8 plate views and from all of them (same drawing of views 0-7 "
              "as above); `measure` on its parts, estimated minus true calib.json.", "",
              "| views | rotation error deg | error at data um (x, y, z) | bootstrap std rot deg (x, y, z) | predicted std deg "
              "| scale at data ppm: error / std predicted, bootstrap | max abs dD / dCD um (ok with both) | within 1 um D / CD "
              "| calibrate s |", "|---|---|---|---|---|---|---|---|---|"]
        for r in vs["rows"]:
            if r.get("exit"):
                L.append(f"| {r['views']} | exit {r['exit']} | | | | | | | |")
                continue
            s_ = r["std"]
            dd, dc = _ok_diffs(r["parts"])
            L.append(f"| {r['views']} | {r['rotation_err_deg']:.4f} | {', '.join(f'{v:.1f}' for v in r['err_at_data_um'])} | "
                     f"{s_['rx_deg']:.4f}, {s_['ry_deg']:.4f}, {s_['rz_deg']:.4f} | "
                     f"{(r.get('geometry') or {}).get('predicted_rotation_std_deg', float('nan')):.4f} | {_scale_cell(r)} | "
                     f"{_diff_cells(dd, dc)} | {r['t_calibrate_s']:.0f} |")
        lc = [r for r in vs["rows"] if r.get("line_conditioning")]
        if lc:
            L += ["", "What a straight plate boundary per view would add (a model on the rig's true hole geometry, the "
                  "fit's rms per coordinate on every hole centre; one 20 mm line per view in the plate's plane, its offset known to "
                  "the given um): the Gauss-Newton std of the rotation and of the scale at the data.", "",
                  "| views | holes only: rotation deg, scale ppm | + line 1 um | + line 3 um | + line 10 um |", "|---|---|---|---|---|"]
            for r in lc:
                L.append(f"| {r['views']} | " + " | ".join(f"{c['rotation_std_deg']:.4f}, {c['scale_std_ppm']:.0f}"
                                                          for c in r["line_conditioning"]) + " |")
        L.append("")
    fr = res.get("fringe")
    if fr:
        cfg = res["fringe_config"]
        ok = [r for r in fr["rows"] if r.get("exit") == 0]
        L += ["## fringe (simulated camera-projector heads)", "", f"machine: {res['fringe_machine']}", "",
              f"{len(fr['rows'])} heads of `fusedge sim calibration fringe` (640 x 480 camera at 0.05 mm/px, 1024 x 768 "
              f"projector, 20 deg triangulation, gamma 1.8-2.6), {cfg['views']} board views each (11 x 8 corners, "
              f"tilt 10-35 deg), gamma from the fringes; {cfg['check_views']} held-out board views per head; "
              f"{cfg['parts']} plates of `fusedge sim fringe` per head reconstructed with the true and the estimated "
              "FRINGE.json. Targets: plate-top depth rms within 1.3x of the true head's; 3-D distances between board "
              "corners within 10 um.", "",
              "| head | exit | f err camera / projector | z (reported std) | rotation err deg | centre err um | gamma err "
              "| held-out corner distances est / true: rms, max um | warnings |", "|---|---|---|---|---|---|---|---|---|"]
        for r in fr["rows"]:
            if r.get("exit") != 0:
                L.append(f"| {r['seed']} | {r['exit']} | | | | | | | |")
                continue
            he, ht = r["held_out_est_um"], r["held_out_true_um"]
            L.append(f"| {r['seed']} | 0 | {1e2 * r['camera_f_err_rel']:+.4f} % / {1e2 * r['projector_f_err_rel']:+.4f} % | "
                     f"{r['camera_f_z']:+.1f} / {r['projector_f_z']:+.1f} | {r['rotation_err_deg']:.4f} | "
                     f"{1e3 * r['centre_err_mm']:.0f} | {r['gamma_err']:+.4f} | {he['rms']:.1f}, {he['max']:.1f} / "
                     f"{ht['rms']:.1f}, {ht['max']:.1f} | {len(r['warnings'])} |")
        parts = [(r["seed"], p) for r in ok for p in r["parts"]]
        dstd = {r["seed"]: r["depth_std_um"] for r in ok}
        if parts:
            L += ["", "Plates reconstructed with the true / the estimated FRINGE.json (plate top, against the "
                  "simulator's depth):", "",
                  "| head | part | depth rms true / est um | ratio | bias est um (Z x f err; reported std) | std about the mean true / est um "
                  "| rms about the best plane true / est um | ratio | thickness err true / est um |",
                  "|---|---|---|---|---|---|---|---|---|"]
            for seed, p in parts:
                t, e = p["true"], p["est"]
                L.append(f"| {seed} | {p['part']} | {t['rms_um']:.2f} / {e['rms_um']:.2f} | {e['rms_um'] / t['rms_um']:.2f} | "
                         f"{e['bias_um']:+.1f} ({p['bias_from_f_um']:+.1f}; {dstd[seed]:.0f}) | {t['std_um']:.2f} / {e['std_um']:.2f} | "
                         f"{t['shape_rms_um']:.2f} / {e['shape_rms_um']:.2f} | {e['shape_rms_um'] / t['shape_rms_um']:.2f} | "
                         f"{t['thickness_err_um']:+.2f} / {e['thickness_err_um']:+.2f} |")
            he = [r["held_out_est_um"]["max"] for r in ok]
            sw = sum(1 for r in ok if not r["warnings"] and (r["held_out_est_um"]["rms"] > 10 or any(
                abs(p["est"]["thickness_err_um"]) > 10 or abs(p["est"]["bias_um"]) > 3 * r["depth_std_um"]
                for p in r["parts"])))
            ratio = [p["est"]["rms_um"] / p["true"]["rms_um"] for _, p in parts]
            sratio = [p["est"]["shape_rms_um"] / p["true"]["shape_rms_um"] for _, p in parts]
            pm = [p["measure"] for _, p in parts if p["measure"].get("same_features")]
            dd = np.concatenate([m["d_diff_um"] for m in pm] + [np.zeros(0)])
            dc = np.concatenate([m["cd_diff_um"] for m in pm] + [np.zeros(0)])
            L += ["", "| figure | value |", "|---|---|",
                  f"| heads calibrated / refused | {len(ok)} / {len(fr['rows']) - len(ok)} |",
                  f"| plates with depth rms within 1.3x of the true head's | {sum(x <= 1.3 for x in ratio)} / {len(ratio)} "
                  f"(median ratio {np.median(ratio):.2f}) |",
                  f"| plates whose depth offset lies within 3 reported sigma (the focal length's std x Z) | "
                  f"{sum(abs(p['est']['bias_um']) <= 3 * dstd[sd] for sd, p in parts)} / {len(parts)} |",
                  f"| plates with the depth rms about the best plane within 1.3x | {sum(x <= 1.3 for x in sratio)} / "
                  f"{len(sratio)} (median ratio {np.median(sratio):.2f}) |",
                  f"| `measure` on the reconstructions, estimated minus true head: diameters | "
                  f"{f'max {np.abs(dd).max():.2f} um, {np.sum(np.abs(dd) <= 1)} / {dd.size} within 1 um' if dd.size else '-'} "
                  f"({len(parts) - len(pm)} plates with another feature set or not measured) |",
                  f"| ... CDs | {f'max {np.abs(dc).max():.2f} um, {np.sum(np.abs(dc) <= 1)} / {dc.size} within 1 um' if dc.size else '-'} |",
                  f"| max abs thickness error with the estimate | {max(abs(p['est']['thickness_err_um']) for _, p in parts):.2f} um |",
                  f"| held-out corner distances, max abs error (est) | {max(he):.1f} um |",
                  f"| silently wrong (exit 0, no warning, held-out corner rms > 10 um, a thickness > 10 um off or a depth offset outside 3 reported sigma) | {sw} |",
                  f"| median time: simulate / calibrate | {np.median([r['t_sim_s'] for r in ok]):.0f} / "
                  f"{np.median([r['t_calibrate_s'] for r in ok]):.0f} s |", ""]
    la = res.get("laser")
    if la:
        L += ["## laser (the scanner of `fusedge sim laser`)", "", f"machine: {res['laser_machine']}", "",
              "`fusedge sim calibration laser` (3 board poses, stripe frames 95-140 of 250) -> `calibrate laser "
              "--scan` -> LASER.json; a block scan of `fusedge sim laser` of the same rig reconstructed with the "
              "estimated and with the true LASER.json; the height maps (0.5 mm cells) compared cell by cell. "
              "Target: heights within 0.05 mm of those with the true LASER.json.", "",
              "| seed | views | cells (in one map only) | median abs diff um | p99 um | max um | within 0.05 mm | "
              "cells away from steps: p99 um, max um, within 0.05 mm | against the simulator's map, away from steps: "
              "median abs um, within 0.05 mm (true / est LASER.json) |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in la["rows"]:
            if r.get("exit") != 0:
                L.append(f"| {r['seed']} | exit {r['exit']} | | | | | | | | |")
                continue
            vt = (f"{r['vs_truth_median_true_um']:.1f} / {r['vs_truth_median_est_um']:.1f}, "
                  f"{100 * r['vs_truth_within_50um_true']:.2f} / {100 * r['vs_truth_within_50um_est']:.2f} %"
                  if "vs_truth_median_true_um" in r else "-")
            L.append(f"| {r['seed']} | {r['views']} | {r['cells']} ({r['only_one']}) | {r['median_um']:.1f} | {r['p99_um']:.1f} | "
                     f"{r['max_um']:.0f} | {100 * r['within_50um']:.2f} % | {r.get('flat_p99_um', float('nan')):.1f}, "
                     f"{r['flat_max_um']:.0f}, {100 * r['flat_within_50um']:.2f} % of {r['flat_cells']} | {vt} |")
        sw = sum(1 for r in la["rows"] if r.get("exit") == 0 and r["flat_within_50um"] < 0.99)
        L += ["", f"Silently wrong (exit 0 and more than 1 % of the cells away from steps beyond 0.05 mm): {sw}"]
        L += ["", "Cells away from steps: the simulator's map spans < 1 mm within 1.5 mm of them. The largest "
              "differences are cells beside a wall or a pocket where the two reconstructions take a different "
              "surface (a wall's points land on either side of it); against the simulator's map both reconstructions "
              "have such cells, with the true LASER.json too.", ""]
    return "\n".join(L) + "\n"


def _ok_diffs(parts):
    """Estimated minus true calib.json (um) of the diameters and of the CDs ok with both, over ``parts``."""
    pr = [p for p in parts if p.get("same_features")]
    return (np.array([x for p in pr for x, o in zip(p["d_diff_um"], p["d_ok_both"]) if o]),
            np.array([x for p in pr for x, o in zip(p["cd_diff_um"], p["cd_ok_both"]) if o]))


def _diff_cells(dd, dc) -> str:
    """'max abs dD / dCD | within 1 um D / CD' table cells."""
    mx = [f"{np.abs(v).max():.2f}" if v.size else "nan" for v in (dd, dc)]
    return f"{mx[0]} / {mx[1]} | {np.sum(np.abs(dd) <= 1)} / {dd.size}, {np.sum(np.abs(dc) <= 1)} / {dc.size}"


def _stepped_report(st, cfg, machine) -> list:
    lo, hi = st.get("step_mm", (4.0, 8.0))
    L = [f"### Stepped calibration plates ({lo:g}-{hi:g} mm step)", "", f"machine: {machine}", "",
         f"The same rigs (seeds, cameras, parts) with {cfg['views']} stepped plate views each (`--relief step`: a second "
         f"level {lo:g}-{hi:g} mm above the first over ~40 % of the view, 4-5 holes on each, the step's wall facing the camera, the "
         "plate's outer boundary in view with the table beyond; tilts and heights as above), calibrated from the top-most "
         "level's holes only (1) and from both levels (2); `measure` on the parts, estimated minus true calib.json "
         "(features ok with both).", "",
         "| rig | levels | pairs | rotation error deg | error at data um (x, y, z) | t error um | bootstrap std rot deg (x, y, z) "
         "| depth spread | predicted std deg | scale at data ppm: error / std predicted, bootstrap | max abs dD / dCD um "
         "| within 1 um D / CD | calibrate s |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in st["rows"]:
        if r.get("exit") != 0:
            L.append(f"| {r['seed']} | {r['levels']} | refused: {r.get('reason', '')} | | | | | | | | | | |")
            continue
        s_, g = r["std"], r.get("geometry") or {}
        dd, dc = _ok_diffs(r["parts"])
        L.append(f"| {r['seed']} | {r['levels']} | {r['pairs']} | {r['rotation_err_deg']:.4f} | "
                 f"{', '.join(f'{v:.1f}' for v in r['err_at_data_um'])} | {', '.join(f'{1e3 * v:.0f}' for v in r['t_err_mm'])} | "
                 f"{s_['rx_deg']:.4f}, {s_['ry_deg']:.4f}, {s_['rz_deg']:.4f} | {g.get('depth_spread_mm', float('nan')):.1f} mm | "
                 f"{g.get('predicted_rotation_std_deg', float('nan')):.4f} | {_scale_cell(r)} | "
                 f"{_diff_cells(dd, dc)} | {r['t_calibrate_s']:.0f} |")
    ok = [r for r in st["rows"] if r.get("exit") == 0]
    L.append("")
    for lv in (1, 2):
        rr = [r for r in ok if r["levels"] == lv]
        if not rr:
            continue
        rot = np.array([r["rotation_err_deg"] for r in rr])
        at = np.array([r["err_at_data_um"] for r in rr])
        dd, dc = _ok_diffs([p for r in rr for p in r["parts"]])
        pred = np.array([(r.get("geometry") or {}).get("predicted_rotation_std_deg", np.nan) for r in rr])
        covered = sum(r["rotation_err_deg"] <= 3 * max(np.linalg.norm([r["std"][k] for k in ("rx_deg", "ry_deg", "rz_deg")]),
                                                      (r.get("geometry") or {}).get("predicted_rotation_std_deg", 0.0))
                      for r in rr)
        sw = sum(1 for r in rr for p in r["parts"] if p.get("same_features")
                 for v, u, o in zip(p["d_diff_um"] + p["cd_diff_um"], p["d_ucal_um"] + p["cd_ucal_um"], p["d_ok_both"] + p["cd_ok_both"])
                 if o and abs(v) > 1 and abs(v) > 2 * u)
        L.append(f"- levels {lv}: rotation error max {rot.max():.4f} deg, median {np.median(rot):.4f} (within 0.005: "
                 f"{np.sum(rot <= 0.005)} / {len(rot)}; within 3x the larger of the bootstrap and predicted std: {covered} / "
                 f"{len(rr)}; predicted std median {np.nanmedian(pred):.4f}); error at the data max |x, y| "
                 f"{np.abs(at[:, :2]).max():.1f} um, |z| {np.abs(at[:, 2]).max():.1f} um (within 5 um in all three: "
                 f"{np.sum(np.all(np.abs(at) <= 5, axis=1))} / {len(rr)}); `measure`: D {np.sum(np.abs(dd) <= 1)} / {dd.size} and CD "
                 f"{np.sum(np.abs(dc) <= 1)} / {dc.size} within 1 um (max {np.abs(dd).max() if dd.size else float('nan'):.2f} / "
                 f"{np.abs(dc).max() if dc.size else float('nan'):.2f} um); silently wrong features (ok with both, more "
                 f"than 1 um apart and outside 2 u_calibration): {sw}")
    L.append("")
    ms = st.get("models")
    if ms:
        hs = [c["step_mm"] for c in ms[0]["steps"] if not c["lines"]]
        L += ["Models on each stepped rig's true geometry (Gauss-Newton std of the rotation, deg, and of the scale at the "
              "data, ppm; the image residual per coordinate as measured with both levels): the upper level's holes moved "
              "along the plate normal to other step heights (0: one plane per view; 'drawn': the steps drawn), and the "
              "two straight edges of each view (outer boundary, step edge; 15 mm of each, known to 3 um) added to the "
              "holes at the drawn steps.", "",
              "| rig | sigma px | " + " | ".join("drawn step" if h is None else f"step {h:g} mm" for h in hs) +
              " | drawn + edge lines |", "|---|---|" + "---|" * (len(hs) + 1)]
        for m in ms:
            L.append(f"| {m['seed']} | {m['sigma_px']:.3f} | " + " | ".join(
                f"{c['rotation_std_deg']:.4f}, {c['scale_std_ppm']:.0f}" for c in m["steps"]) + " |")
        L += ["", "A known plate drawing (a model: one plate, its holes' positions known exactly, one rigid pose of it per "
              "view fitted with the camera pose to the image centres, 0.02 px, and to the cloud's centres, the given "
              "std across and 0.5 um along the probe axis), against the fit of today (every cloud centre a point of "
              "its own): rotation std deg, scale std ppm.", "",
              "| rig | cloud centre std um | without a drawing | with the drawing |", "|---|---|---|---|"]
        for m in ms:
            for c in m["drawing"]:
                L.append(f"| {m['seed']} | {c['sigma_cloud_um']:g} | {c['without'][0]:.4f}, {c['without'][1]:.0f} | "
                         f"{c['with_drawing'][0]:.4f}, {c['with_drawing'][1]:.1f} |")
        L.append("")
    return L


if __name__ == "__main__":
    main()
