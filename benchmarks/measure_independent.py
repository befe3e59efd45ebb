"""`fusedge measure` on plate scenes made by a renderer that shares nothing with `fusedge sim plate`.

`benchmarks/measure.py` and `measure_variety.py` score the pipeline on our own simulator, which was
written by the same hands and shares its assumptions (how a pixel integrates, how the cloud samples the
part, which frame the cloud is in). This script renders its own scenes from scratch, as a user's rig
would give them, and runs them through the command line as a user would (`fusedge measure --json`):

* geometry: a plate (top face z = 0 of the part frame, +z towards the cameras) with one straight edge
  crossing the view and 2-4 through-holes; the table (or nothing) under it; rays cast analytically per
  sub-pixel sample through OpenCV's distortion model (`cv2.undistortPoints` with its iteration criteria) against the top face,
  the holes' cylindrical walls, the plate's side face and the table;
* image: a ring-light Lambert shading of each face with its own albedo, a surface texture sampled in the
  part frame (machining grooves and band-limited noise), specular spots that saturate, vignetting and an
  illumination gradient; a Gaussian or a pill-box (defocus) point spread; shot noise in electrons, read
  noise, quantisation to 8 bits or 12 bits stored in a 16-bit PNG;
* cloud: a scanner of its own pose (not the camera's), sampling the visible top face and table on a
  jittered grid, noise along its axis, mixed points at depth steps, outliers; written in the scanner's
  frame with z along its view ("z away") or a profiler's z up, in mm or in metres (`--cloud-scale 1000`),
  as binary PLY, .npy or .xyz text;
* calibration JSON written from the renderer's own camera and scanner poses.

Scored like `measure.py`: holes found, diameter and CD errors against the renderer's truth, verdicts,
exit code, and the silently wrong count (exit 0, verdict ok, |error| > 10 um), with the subset beyond
twice the result's own stated uncertainty.

    .venv/bin/python benchmarks/measure_independent.py [--scenes 24] [--jobs 1] [--keep DIR]

Writes benchmarks/results/measure_independent.md (date and machine first).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from _machine import machine_line  # benchmarks/_machine.py

WRONG_MM = 0.010
ROOT = Path(__file__).resolve().parents[1]
FUSEDGE = ROOT / ".venv" / "bin" / "fusedge"


# ----------------------------------------------------------------------------- scene parameters

def draw_scene(k: int) -> dict:
    """Scene k's set-up, drawn by its own generator (seed 9000 + k)."""
    rng = np.random.default_rng(9000 + k)
    W, H = [(800, 600), (1280, 1024), (1600, 1200), (2048, 1536)][k % 4]
    p = dict(k=k, image_size=(W, H))
    p["mm_per_px"] = float(rng.uniform(0.010, 0.030))
    p["wd_mm"] = float(rng.uniform(80.0, 300.0))
    p["tilt_deg"] = float(rng.choice([0.0, rng.uniform(0.5, 4.0), rng.uniform(4.0, 15.0)]))
    p["azimuth_deg"] = float(rng.uniform(0, 360))
    p["roll_deg"] = float(rng.uniform(-180, 180))
    p["dist"] = [float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.1, 0.1)),
                 float(rng.uniform(-5e-4, 5e-4)), float(rng.uniform(-5e-4, 5e-4)), 0.0]
    p["thickness_mm"] = float(rng.uniform(1.0, 4.0))
    p["blur"] = (str(rng.choice(["gauss", "pillbox"])), float(rng.uniform(0.4, 2.0)))
    p["top_gl"] = float(rng.uniform(110, 235))
    p["wall_albedo"] = float(rng.uniform(0.15, 1.1))  # relative to the top's
    p["side_albedo"] = float(rng.uniform(0.2, 1.0))
    p["background"] = str(rng.choice(["table", "void"]))
    p["table_level"] = float(rng.choice([rng.uniform(0.05, 0.4), rng.uniform(0.7, 1.2)]))
    p["backlight"] = bool(rng.random() < 0.25)
    p["table_gap_mm"] = float(rng.choice([0.0, 0.0, rng.uniform(0.3, 3.0), rng.uniform(8.0, 30.0)]))
    p["table_slope"] = [float(v) for v in rng.uniform(-0.02, 0.02, 2)]
    p["dust"] = int(rng.choice([0, 0, int(rng.integers(5, 40))]))
    p["prnu"] = float(rng.uniform(0.0, 0.015))
    p["texture"] = str(rng.choice(["none", "grooves", "noise", "strong"]))
    p["specular"] = bool(rng.random() < 0.4)
    p["vignetting"] = float(rng.uniform(0.0, 0.3))
    p["gradient"] = float(rng.uniform(0.0, 0.25))
    p["full_well_e"] = float(rng.uniform(4000, 20000))
    p["read_noise_e"] = float(rng.uniform(2, 15))
    p["bits"] = int(rng.choice([8, 12]))
    p["cloud_pitch_mm"] = float(rng.uniform(0.02, 0.07))
    p["z_noise_mm"] = float(rng.uniform(0.003, 0.02))
    p["outliers"] = float(rng.uniform(0.0, 0.01))
    p["mixed_band_mm"] = float(rng.uniform(0.0, 0.1))
    p["cloud_frame"] = str(rng.choice(["z_away", "z_up"]))
    p["cloud_units"] = str(rng.choice(["mm", "m"]))
    p["cloud_format"] = str(rng.choice(["ply", "npy", "xyz"]))
    p["scanner_tilt_deg"] = float(rng.uniform(0, 10))
    p["rng"] = 9000 + k
    return p


def rot(axis, deg):
    a = np.deg2rad(deg)
    return cv2.Rodrigues(np.asarray(axis, float) * a)[0]


def footprint(p: dict, cam) -> np.ndarray:
    """Where rays through pixels land on the top face's plane z = 0 (part frame, mm): (N, 2) for the
    pixel grid `uv` given, or the image's border sampled when none is."""
    W, H = p["image_size"]
    K, dist, R, t, C = cam
    e = np.linspace(0, 1, 25)
    uv = np.concatenate([np.column_stack([e * (W - 1), 0 * e]), np.column_stack([e * (W - 1), 0 * e + H - 1]),
                         np.column_stack([0 * e, e * (H - 1)]), np.column_stack([0 * e + W - 1, e * (H - 1)])])
    nrm = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    D = np.column_stack([nrm, np.ones(len(nrm))]) @ R
    return (C + (-C[2] / D[:, 2])[:, None] * D)[:, :2]


def layout(p: dict, rng, cam) -> dict:
    """Holes and the edge in the part frame (mm), inside the camera's view of the top face."""
    W, H = p["image_size"]
    K, dist, R, t, C = cam
    border = footprint(p, cam)
    ang = rng.uniform(0, 2 * np.pi)
    n_e = np.array([np.cos(ang), np.sin(ang)])  # outward normal of the plate's edge (in xy)
    s = border @ n_e
    e_off = float(s.min() + rng.uniform(0.62, 0.82) * (s.max() - s.min()))  # the edge crosses the view
    half = 0.5 * min(W, H) * p["mm_per_px"]
    rvec = cv2.Rodrigues(R)[0]
    phi = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    holes, n_want = [], int(rng.integers(2, 5))
    for _ in range(400):
        if len(holes) >= n_want:
            break
        r = float(np.clip(rng.uniform(0.16, 0.4) * half, 0.6, 5.0))
        c = rng.uniform(border.min(0), border.max(0))
        if c @ n_e + r + 0.8 > e_off:  # inside the plate, 0.8 mm from its edge
            continue
        if any(np.linalg.norm(c - h["c"]) < r + h["r"] + 1.0 for h in holes):
            continue
        rim = np.column_stack([c[0] + 1.3 * r * np.cos(phi), c[1] + 1.3 * r * np.sin(phi), 0 * phi])
        uv = cv2.projectPoints(rim, rvec, t, K, dist)[0].reshape(-1, 2)
        if (uv.min(0) < 10).any() or uv[:, 0].max() > W - 11 or uv[:, 1].max() > H - 11:
            continue
        holes.append(dict(c=c, r=r))
    return dict(n_e=n_e, e_off=e_off, holes=holes)


def camera(p: dict):
    """K, distortion and the pose X_cam = R X_part + t (mm)."""
    W, H = p["image_size"]
    th, az = np.deg2rad(p["tilt_deg"]), np.deg2rad(p["azimuth_deg"])
    d = np.array([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.cos(th)])  # part -> camera
    C = d * p["wd_mm"]
    z = -d
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    R = rot([0, 0, 1], p["roll_deg"]) @ R
    t = -R @ C
    f = p["wd_mm"] / p["mm_per_px"]
    K = np.array([[f, 0, (W - 1) / 2 + 7.3], [0, f * 1.0004, (H - 1) / 2 - 4.1], [0, 0, 1.0]])
    return K, np.asarray(p["dist"], float), R, t, C


# ----------------------------------------------------------------------------- image rendering

def texture_map(p: dict, rng, half: float):
    """Texture in the part frame: an image covering [-half, half]^2 mm (at most 4096^2 texels)."""
    res = max(0.5 * p["mm_per_px"], 2 * half / 4096)
    n = int(2 * half / res) + 1
    kind = p["texture"]
    if kind == "none":
        return np.ones((2, 2), np.float32), 2 * half, half
    tex = np.ones((n, n), np.float32)
    if kind == "none":
        return tex, res, half
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32) * res - half
    if kind in ("grooves", "strong"):
        a = rng.uniform(0, np.pi)
        period = rng.uniform(max(0.05, 4 * res), 0.3 + 4 * res)
        tex += (0.06 if kind == "grooves" else 0.15) * np.sin(
            2 * np.pi * (np.cos(a) * xx + np.sin(a) * yy) / period + rng.uniform(0, 6.28)).astype(np.float32)
    if kind in ("noise", "strong"):
        g = rng.standard_normal((n, n)).astype(np.float32)
        g = cv2.GaussianBlur(g, (0, 0), rng.uniform(2, 15))
        g /= g.std() + 1e-9
        tex += (0.05 if kind == "noise" else 0.12) * g
    return np.clip(tex, 0.3, 2.0), res, half


def render_image(p: dict, lay: dict, cam, rng, ss: int = 3) -> np.ndarray:
    W, H = p["image_size"]
    K, dist, R, t, C = cam
    T = p["thickness_mm"]
    half = 0.75 * max(W, H) * p["mm_per_px"] + 2
    tex, res, th = texture_map(p, rng, half)
    light = np.array([0.15, -0.1, 1.0])
    light /= np.linalg.norm(light)
    out = np.empty((H * ss, W * ss), np.float32)
    off = (np.arange(ss) + 0.5) / ss - 0.5
    n_e, e_off = lay["n_e"], lay["e_off"]
    band = 64  # image rows per chunk
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    us = (np.arange(W)[:, None] + off[None, :]).ravel()
    for r0 in range(0, H, band):
        rows = (np.arange(r0, min(H, r0 + band))[:, None] + off[None, :]).ravel()
        uu, vv = np.meshgrid(us, rows)
        pts = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64).reshape(-1, 1, 2)
        nrm = cv2.undistortPoints(pts, K, dist, R=None, P=None, criteria=crit).reshape(-1, 2)
        d_cam = np.column_stack([nrm, np.ones(len(nrm))])
        D = d_cam @ R  # R.T @ d for each row: direction in the part frame
        O = C
        t0 = -O[2] / D[:, 2]
        P0 = O + t0[:, None] * D
        s_e = P0[:, :2] @ n_e - e_off
        val = np.zeros(len(D), np.float32)
        inplate = s_e <= 0
        inhole = np.zeros(len(D), bool)
        # top face
        top = inplate.copy()
        for h in lay["holes"]:
            q = P0[:, :2] - h["c"]
            ih = (q[:, 0] ** 2 + q[:, 1] ** 2) < h["r"] ** 2
            top &= ~ih
            inhole |= ih & inplate
            # inside this hole: the wall or the bottom opening
            idx = np.flatnonzero(ih & inplate)
            if len(idx):
                o = O[:2] - h["c"]
                dd = D[idx, :2]
                a = (dd ** 2).sum(1)
                b = 2 * (dd @ o)
                c = o @ o - h["r"] ** 2
                t1 = (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0))) / (2 * a)
                z1 = O[2] + t1 * D[idx, 2]
                wall = z1 >= -T
                Pw = O + t1[:, None] * D[idx]
                nw = -(Pw[:, :2] - h["c"]) / h["r"]  # the wall's normal, into the hole
                lam = np.clip(nw @ light[:2] + 0.35, 0.05, 1.0)  # grazing ring light on a bore
                val[idx[wall]] = p["wall_albedo"] * lam[wall]
                val[idx[~wall]] = below(p, lay, O, D[idx[~wall]], True)
        tp = np.flatnonzero(top)
        if len(tp):
            ix = ((P0[tp, 0] + th) / res).astype(np.float32)
            iy = ((P0[tp, 1] + th) / res).astype(np.float32)
            tv = map_coordinates(tex, [iy, ix], order=1, mode="nearest")
            val[tp] = light[2] * tv
        # outside the plate: the side face or what lies below
        op = np.flatnonzero(~inplate)
        if len(op):
            dn = D[op, :2] @ n_e
            ts = np.where(dn < 0, (e_off - O[:2] @ n_e) / np.where(dn < 0, dn, -1), np.inf)
            zs = O[2] + ts * D[op, 2]
            side = (dn < 0) & (zs >= -T)
            val[op[side]] = p["side_albedo"] * max(0.05, float(np.dot(np.r_[n_e, 0.0], light)) + 0.3)
            rest = op[~side]
            val[rest] = below(p, lay, O, D[rest], False)
        out[(r0 - 0) * ss: (r0 * ss + len(rows)), :] = val.reshape(len(rows), W * ss)
    return out


def table_z(p: dict, xy: np.ndarray) -> np.ndarray:
    """The table under the plate: z = -T - gap + slope . xy (a fixture's standoffs leave a gap, tilted)."""
    return -p["thickness_mm"] - p["table_gap_mm"] + xy @ np.asarray(p["table_slope"])


def below(p: dict, lay: dict, O: np.ndarray, D: np.ndarray, through_hole: bool) -> np.ndarray:
    """What a ray that passed the plate meets below it: the table, or the void (back-lit or dark)."""
    if p["background"] == "table":
        g = np.asarray(p["table_slope"])
        t = (-p["thickness_mm"] - p["table_gap_mm"] + O[:2] @ g - O[2]) / (D[:, 2] - D[:, :2] @ g)
        xy = O[:2] + t[:, None] * D[:, :2]
        lvl = np.full(len(D), p["table_level"], np.float32)
        if through_hole:
            lvl *= 0.6  # the bore shades its bottom
        else:
            lvl[xy @ lay["n_e"] - lay["e_off"] < 0] *= 0.25  # under the plate's overhang: in its shadow
        return lvl
    if p["backlight"]:
        return np.full(len(D), 1.5, np.float32)  # a back-light panel: brighter than the top, saturating
    return np.full(len(D), 0.02, np.float32)


def finish_image(p: dict, hi: np.ndarray, rng, ss: int) -> np.ndarray:
    """Specular spots, shading falloff, the lens's PSF, pixel integration, noise, quantisation."""
    Hs, Ws = hi.shape
    W, H = p["image_size"]
    if p["specular"]:
        for _ in range(int(rng.integers(3, 12))):
            cx, cy, rr = rng.uniform(0, Ws), rng.uniform(0, Hs), rng.uniform(2, 12) * ss
            cv2.circle(hi, (int(cx), int(cy)), int(rr), 2.0, -1)
    for _ in range(p["dust"]):  # dust and chips: small dark specks anywhere
        cx, cy, rr = rng.uniform(0, Ws), rng.uniform(0, Hs), rng.uniform(1, 4) * ss
        cv2.circle(hi, (int(cx), int(cy)), int(rr), float(rng.uniform(0.05, 0.4)), -1)
    yy, xx = np.mgrid[0:Hs, 0:Ws].astype(np.float32)
    rr2 = ((xx - Ws / 2) ** 2 + (yy - Hs / 2) ** 2) / (0.25 * (Ws ** 2 + Hs ** 2))
    g = rng.uniform(0, 2 * np.pi)
    hi *= (1 - p["vignetting"] * rr2) * (1 + p["gradient"] * ((xx / Ws - 0.5) * np.cos(g) + (yy / Hs - 0.5) * np.sin(g)))
    kind, s = p["blur"]
    if kind == "gauss":
        hi = cv2.GaussianBlur(hi, (0, 0), s * ss)
    else:
        rad = s * ss
        n = int(np.ceil(rad))
        yk, xk = np.mgrid[-n:n + 1, -n:n + 1]
        ker = (xk ** 2 + yk ** 2 <= rad ** 2).astype(np.float32)
        hi = cv2.filter2D(hi, -1, ker / ker.sum(), borderType=cv2.BORDER_REFLECT)
    img = cv2.resize(hi, (W, H), interpolation=cv2.INTER_AREA)
    dn_max = 255.0 if p["bits"] == 8 else 4095.0
    signal = img * p["top_gl"] * dn_max / 255.0 * (1 + p["prnu"] * rng.standard_normal(img.shape))
    e_per_dn = p["full_well_e"] / dn_max
    e = rng.poisson(np.clip(signal * e_per_dn, 0, None)).astype(np.float64)
    e += rng.normal(0, p["read_noise_e"], e.shape)
    dn = np.clip(np.round(e / e_per_dn + 0.3), 0, dn_max)
    hot = rng.random(dn.shape) < 1e-4
    dn[hot] = dn_max  # hot pixels
    if p["bits"] == 8:
        return dn.astype(np.uint8)
    return (dn * 16).astype(np.uint16)  # 12 bits in the high bits of a 16-bit PNG


# ----------------------------------------------------------------------------- cloud

def render_cloud(p: dict, lay: dict, rng):
    """Points of the top face (and the table) in the part frame, then in the scanner's frame."""
    W, H = p["image_size"]
    half = 0.6 * max(W, H) * p["mm_per_px"]
    pitch = max(p["cloud_pitch_mm"], 2 * half / 1200)  # at most 1.44 M points, as a scanner's frame
    g = np.arange(-half, half, pitch)
    gx, gy = np.meshgrid(g, g)
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.15, 0.15, (gx.size, 2)) * pitch
    T = p["thickness_mm"]
    s_e = xy @ lay["n_e"] - lay["e_off"]
    z = np.zeros(len(xy))
    keep = np.ones(len(xy), bool)
    dist_step = np.abs(s_e)
    inhole = np.zeros(len(xy), bool)
    for h in lay["holes"]:
        rr = np.linalg.norm(xy - h["c"], axis=1)
        ih = rr < h["r"]
        inhole |= ih
        dist_step = np.minimum(dist_step, np.abs(rr - h["r"]))
    low = (s_e > 0) | inhole
    z[low] = table_z(p, xy[low])
    if p["background"] == "void":
        keep &= ~low
    elif p["background"] == "table":
        # the bore hides its bottom from a scanner off its axis: keep only the middle of each hole's bottom
        for h in lay["holes"]:
            rr = np.linalg.norm(xy - h["c"], axis=1)
            keep &= ~((rr < h["r"]) & (rr > (0.5 if p["table_gap_mm"] < T else 0.2) * h["r"]))
    band = dist_step < p["mixed_band_mm"]
    mix = band & keep & (rng.random(len(xy)) < 0.5)
    z[mix] = z[mix] * rng.random(mix.sum())  # a mixed point: between the top and what lies below
    drop = band & (rng.random(len(xy)) < 0.5)
    keep &= ~drop
    P = np.column_stack([xy, z])[keep]
    P[:, 2] += rng.normal(0, p["z_noise_mm"], len(P))
    n_out = int(p["outliers"] * len(P))
    if n_out:
        idx = rng.choice(len(P), n_out, replace=False)
        P[idx, 2] += rng.uniform(-3, 3, n_out)
    # the scanner: above the part, tilted, its own origin; its frame z along its view or up
    ax = rng.normal(size=3)
    R_sp = rot([1, 0, 0], 180.0) @ rot(ax / np.linalg.norm(ax), p["scanner_tilt_deg"])  # part -> scanner
    C_s = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(150, 400)])
    if p["cloud_frame"] == "z_up":  # a profiler: z is height above its reference plane, up
        R_sp = rot([1, 0, 0], 180.0) @ R_sp
        C_s[2] = rng.uniform(-5, 5)
    t_sp = -R_sp @ C_s
    Ps = P @ R_sp.T + t_sp
    return Ps, R_sp, t_sp


def write_cloud(path: Path, pts_mm: np.ndarray, units: str, fmt: str) -> tuple[Path, float]:
    scale = 1000.0 if units == "m" else 1.0
    pts = pts_mm / scale
    f = path.with_suffix("." + fmt)
    if fmt == "npy":
        np.save(f, pts)
    elif fmt == "xyz":
        np.savetxt(f, pts, fmt="%.7f")
    else:
        hdr = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\n"
               "property double x\nproperty double y\nproperty double z\nend_header\n").encode()
        f.write_bytes(hdr + np.ascontiguousarray(pts, "<f8").tobytes())
    return f, scale


# ----------------------------------------------------------------------------- one scene

def make_scene(k: int, folder: Path) -> dict:
    p = draw_scene(k)
    rng = np.random.default_rng(p["rng"])
    K, dist, R_cp, t_cp, C = camera(p)
    lay = layout(p, rng, (K, dist, R_cp, t_cp, C))
    ss = 3
    hi = render_image(p, lay, (K, dist, R_cp, t_cp, C), rng, ss)
    img = finish_image(p, hi, rng, ss)
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "image.png"), img)
    cloud, R_sp, t_sp = render_cloud(p, lay, rng)
    cloud_path, scale = write_cloud(folder / "cloud", cloud, p["cloud_units"], p["cloud_format"])
    # calibration: X_cam = R_cp X_part + t_cp and X_scan = R_sp X_part + t_sp  ->  X_cam = R X_scan + t
    R = R_cp @ R_sp.T
    t = t_cp - R @ t_sp
    calib = {"image_size": list(p["image_size"]), "K": K.tolist(), "dist": dist.tolist(), "R": R.tolist(),
             "t": t.tolist()}
    (folder / "calib.json").write_text(json.dumps(calib, indent=1))
    truth = {"holes": [], "thickness_mm": p["thickness_mm"]}
    for h in lay["holes"]:
        c_s = R_sp @ np.r_[h["c"], 0.0] + t_sp
        cd = lay["e_off"] - float(h["c"] @ lay["n_e"])
        truth["holes"].append({"center_mm": c_s.tolist(), "diameter_mm": 2 * h["r"], "cd_mm": cd})
    return dict(params=p, truth=truth, cloud=str(cloud_path), scale=scale, n_points=len(cloud))


def run_scene(k: int, base: Path) -> dict:
    folder = base / f"scene{k:02d}"
    t0 = time.perf_counter()
    sc = make_scene(k, folder)
    t_render = time.perf_counter() - t0
    cmd = [str(FUSEDGE), "measure", "--image", str(folder / "image.png"), "--cloud", sc["cloud"],
           "--calib", str(folder / "calib.json"), "--out", str(folder / "out"), "--json", "--no-overlay"]
    if sc["scale"] != 1.0:
        cmd += ["--cloud-scale", f"{sc['scale']:g}"]
    t0 = time.perf_counter()
    pr = subprocess.run(cmd, capture_output=True, text=True)
    row = dict(k=k, params=sc["params"], n_points=sc["n_points"], rc=pr.returncode,
               t_render=t_render, t_measure=time.perf_counter() - t0, n_holes=len(sc["truth"]["holes"]),
               found=0, D=[], CD=[], reason=None)
    if pr.returncode not in (0, 1):
        row["reason"] = (pr.stderr.strip().splitlines() or ["?"])[-1][:160]
        if "Traceback" in pr.stderr:
            row["reason"] = "TRACEBACK: " + row["reason"]
        return row
    res = json.loads((folder / "out" / "result.json").read_text())
    holes = res["holes"]
    lines = res.get("lines", [])
    for i, h in enumerate(sc["truth"]["holes"]):
        c = np.asarray(h["center_mm"])
        dd = [np.linalg.norm(np.asarray(x["center_mm"]) - c) for x in holes]
        if not dd or min(dd) > max(0.3, 0.125 * h["diameter_mm"]):
            continue
        j = int(np.argmin(dd))
        hk = holes[j]
        row["found"] += 1
        row["D"].append((hk["diameter_mm"] - h["diameter_mm"], hk["verdict"], hk.get("u_diameter_mm"),
                         "; ".join(hk.get("quality", {}).get("doubtful_because", []) or [])[:120]))
        cds = [x for x in res.get("critical_dimensions", []) if x["hole"] == j]
        if cds and lines:
            x = cds[0]
            row["CD"].append((x["distance_mm"] - h["cd_mm"], x.get("verdict", "ok"), x.get("u_mm"), ""))
    row["n_lines"] = len(lines)
    return row


def silently_wrong(r: dict) -> tuple[int, int]:
    ok = [(e, u) for e, v, u, _ in r["D"] + r["CD"] if v == "ok" and r["rc"] == 0]
    wrong = [(e, u) for e, u in ok if abs(e) > WRONG_MM]
    return len(wrong), sum(1 for e, u in wrong if not (u is not None and abs(e) <= 2 * u))


def describe(p: dict) -> str:
    W, H = p["image_size"]
    bg = p["background"] + (" back-lit" if p["backlight"] and p["background"] == "void" else "")
    if p["background"] == "table":
        bg += f" {p['table_level']:.2f}" + (f" gap {p['table_gap_mm']:.1f}" if p["table_gap_mm"] else "")
    return (f"{W}x{H} {p['mm_per_px']:.3f} mm/px, tilt {p['tilt_deg']:.1f}, k1 {p['dist'][0]:+.2f}, "
            f"{p['blur'][0]} {p['blur'][1]:.1f} px, {bg}, tex {p['texture']}{', spec' if p['specular'] else ''}, "
            f"wall {p['wall_albedo']:.2f}, {p['bits']} bit{', dust' if p['dust'] else ''}, T {p['thickness_mm']:.1f}, cloud {p['cloud_frame']} "
            f"{p['cloud_units']} .{p['cloud_format']} {p['cloud_pitch_mm']:.3f} mm")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=24)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--only", type=int, nargs="+", default=None, help="these scene numbers only")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--keep", type=Path, default=None, help="keep the scenes in this folder")
    ap.add_argument("--write", type=Path, default=ROOT / "benchmarks" / "results" / "measure_independent.md")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    base = a.keep or Path(tempfile.mkdtemp(prefix="fusedge_indep_"))
    ks = a.only or list(range(a.first, a.first + a.scenes))
    t0 = time.perf_counter()
    if a.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = list(ex.map(run_scene, ks, [base] * len(ks)))
    else:
        rows = [run_scene(k, base) for k in ks]
    wall = time.perf_counter() - t0
    lines = ["# fusedge measure on scenes from an independent renderer", "",
             f"{datetime.date.today().isoformat()}; {machine_line()}", "",
             f"{len(rows)} scenes (`benchmarks/measure_independent.py`, seeds 9000 - {9000 + ks[-1]}), rendered "
             "by the script's own ray caster (nothing shared with `fusedge sim`), measured by the command "
             "line (`fusedge measure --json --no-overlay`, `--cloud-scale 1000` for clouds in metres). "
             "Silently wrong: exit 0, verdict ok, |error| > 10 um; 'beyond 2u': also more than twice the "
             "uncertainty the result states.", "",
             "| scene | set-up | exit | holes found | dD um (verdict) | dCD um (verdict) | silently wrong | beyond 2u | reason / doubts |",
             "|---|---|---:|---|---|---|---:|---:|---|"]
    tot = dict(feat=0, ok=0, wrong=0, w2u=0, refused=0, found=0, holes=0, doubt_wrong=0, tb=0)
    for r in rows:
        w, w2 = silently_wrong(r)
        tot["wrong"] += w
        tot["w2u"] += w2
        tot["holes"] += r["n_holes"]
        tot["found"] += r["found"]
        tot["refused"] += r["rc"] not in (0, 1)
        tot["tb"] += bool(r["reason"] and r["reason"].startswith("TRACEBACK"))
        for e, v, u, _ in r["D"] + r["CD"]:
            tot["feat"] += 1
            tot["ok"] += v == "ok"
            tot["doubt_wrong"] += v != "ok" and abs(e) > WRONG_MM
        fD = ", ".join(f"{1e3 * e:+.1f} ({'ok' if v == 'ok' else 'd'})" for e, v, _, _ in r["D"])
        fC = ", ".join(f"{1e3 * e:+.1f} ({'ok' if v == 'ok' else 'd'})" for e, v, _, _ in r["CD"])
        why = r["reason"] or "; ".join(sorted({d for *_, d in r["D"] if d}))[:200]
        lines.append(f"| {r['k']} | {describe(r['params'])} | {r['rc']} | {r['found']}/{r['n_holes']} | {fD} | {fC} | "
                     f"{w} | {w2} | {why.replace('|', '/')} |")
        print(lines[-1], file=sys.stderr, flush=True)
    lines += ["", "| total | value |", "|---|---:|",
              f"| scenes | {len(rows)} |", f"| refused (exit 2 / 3) | {tot['refused']} |",
              f"| tracebacks | {tot['tb']} |",
              f"| holes found / rendered | {tot['found']}/{tot['holes']} |",
              f"| features measured (D and CD) | {tot['feat']} |", f"| of which verdict ok | {tot['ok']} |",
              f"| wrong (> 10 um) but doubtful | {tot['doubt_wrong']} |",
              f"| **silently wrong** | **{tot['wrong']}** |", f"| of which beyond twice their stated u | {tot['w2u']} |",
              "", f"Wall time {wall:.0f} s ({a.jobs} job(s)); scenes kept in {base if a.keep else '(temporary)'}."]
    text = "\n".join(lines) + "\n"
    print(text)
    if not a.no_write:
        tmp = a.write.with_suffix(".tmp")
        tmp.write_text(text)
        os.replace(tmp, a.write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
