"""`fusedge reconstruct fringe` on fringe captures NOT made by `fusedge sim fringe` (issue 17).

    .venv/bin/python benchmarks/fringe_independent.py [--scenes N] [--names a,b] [--keep DIR]
                                                      [--write benchmarks/results/fringe_independent.md]

An independent capture renderer (its own code: it imports nothing of fusedge for rendering; fusedge
is called only as the pipeline under test, through its command line, and the files it reads are
written in the documented formats, docs/reconstruct.md). Where it differs from our simulator:

* **scene**: a height map in a part frame (table z = 0, a plate of thickness T with through holes,
  a spherical dome on it, a straight plate edge), the camera mounted tilted over it; camera rays
  and the projector's shadow rays are **ray-cast over the height map** (marching, then bisection);
* **projector**: a pinhole with its own lens distortion (radial k1, k2) and an offset principal
  point (a DLP's throw offset); the patterns are 8-bit images of projector pixels (box pixels with
  a fill factor and a black level), sent through a **gamma curve that is not a pure power** (an
  sRGB curve, a measured-looking LUT with a toe and a shoulder, or a pure power as a control),
  then blurred by a **defocus disk** (a pillbox PSF, not a Gaussian) whose radius grows with the
  distance from the projector's focus plane, and falls off toward the projector's corners;
* **surface**: textured albedo (fine speckle, printed marks with sharp edges, turned grooves),
  specular spots (a Blinn lobe of the projector's light: the dome's highlight, polished patches),
  cast shadows, ambient light and inter-reflection (a blurred copy of the direct light, stronger
  inside holes);
* **camera**: OpenCV-convention distortion (the format's), a PSF with a core and a halo, pixel
  integration (3 x 3 sub-samples), electrons with Poisson shot noise, a black offset, Gaussian read
  noise, 8-bit quantisation, saturation at 255.

The truth: camera-frame depth at pixel centres, surface labels, the lit mask, and the per-pixel
phase-noise limit of THOSE captures from the renderer's own noise model: ``sigma_I^2 = read^2 +
1/12 + (A - offset) / g`` (g electrons per grey level, A the noise-free mean of the finest period's
frames), ``B`` the noise-free modulation, ``sigma_Z = sqrt(2/N) sigma_I / B * p / (2 pi) * |dZ/du|``
(``dZ/du`` from the renderer's own projector along the pixel's ray).

Per scene and option (defaults with the calibration's nominal gamma 2.2; gamma left out so that it
is estimated; ``--joint-fit``), on the lit plate top (all 9 sub-samples of the pixel on the lit flat
top): depth rms vs the limit, the result's own noise estimate, coverage, unwrapping errors (a
uniform pixel whose error exceeds half a fine fringe), and **silently wrong** (exit 0 and either
more than 0.1 % of the accepted uniform pixels beyond 5 x their stated sigma, an unwrapping
error, or a plate-top rms beyond 1.3 x the limit with no warning). Each run is decoded again, in
process, from the renderer's noise-free frames: the rms splits into the decoder's deterministic
error on this capture and the part the noise adds (against the frames' Cramer-Rao bound).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

TABLE, TOP, DOME, HOLE, WALL = 0, 1, 2, 3, 4
LABEL_NAMES = ["table", "top", "dome", "hole_bottom", "wall"]


# ----------------------------------------------------------------------------------------------
# small geometry helpers (own code)

def _rot(axis, angle):
    """Rodrigues: rotation matrix about ``axis`` by ``angle`` (rad)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _look(centre, target, up):
    """World -> device rotation for a device at ``centre`` looking at ``target`` (rows x, y, z)."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _distort(xn, yn, k1, k2):
    """Radial distortion of normalised coordinates (the format's OpenCV k1, k2; p = k3 = 0)."""
    r2 = xn * xn + yn * yn
    f = 1 + k1 * r2 + k2 * r2 * r2
    return xn * f, yn * f


def _undistort(xd, yd, k1, k2, iters=10):
    """Inverse of :func:`_distort` by fixed-point iteration (converges for the small k used here)."""
    x, y = xd.copy(), yd.copy()
    for _ in range(iters):
        r2 = x * x + y * y
        f = 1 + k1 * r2 + k2 * r2 * r2
        x, y = xd / f, yd / f
    return x, y


@dataclass
class Device:
    """A pinhole (camera or projector): world -> device ``X_d = R (X_w - C)``."""

    K: np.ndarray
    k1: float
    k2: float
    R: np.ndarray
    C: np.ndarray
    size: tuple

    def project(self, X):
        Xd = (X - self.C) @ self.R.T
        xn, yn = Xd[..., 0] / Xd[..., 2], Xd[..., 1] / Xd[..., 2]
        xd, yd = _distort(xn, yn, self.k1, self.k2)
        return self.K[0, 0] * xd + self.K[0, 1] * yd + self.K[0, 2], self.K[1, 1] * yd + self.K[1, 2], Xd[..., 2]

    def rays(self, u, v):
        """Unit world directions of pixels (u, v) (distorted pixel coordinates)."""
        yd = (v - self.K[1, 2]) / self.K[1, 1]
        xd = (u - self.K[0, 2] - self.K[0, 1] * yd) / self.K[0, 0]
        xn, yn = _undistort(xd, yd, self.k1, self.k2)
        d = np.stack([xn, yn, np.ones_like(xn)], axis=-1) @ self.R  # device -> world
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


# ----------------------------------------------------------------------------------------------
# scene: height map, labels, albedo, specular map

@dataclass
class Scene:
    name: str
    seed: int
    image_size: tuple = (640, 480)
    mm_per_px: float = 0.05
    distance_mm: float = 200.0
    tilt_deg: float | None = None          # camera mounting tilt (None: drawn 2 .. 8 deg)
    triangulation_deg: float = 20.0
    periods: tuple = ((16, 4), (128, 4), (1200, 4))   # (period projector px, steps)
    projector_size: tuple = (1024, 768)
    projector_k: tuple = (0.08, -0.02)
    camera_k: tuple = (-0.25, 0.3)
    curve: str = "srgb"                     # srgb, lut, power2.2, power1.8, linear
    gamma_in_calib: float | None = 2.2      # what the user writes into FRINGE.json (None: left out)
    black: float = 0.015                    # projector black level (fraction of white)
    fill: float = 0.92                      # projector pixel fill factor
    defocus_px: float = 0.8                 # pillbox radius at the focus plane (projector px)
    defocus_slope: float = 0.15             # + px per mm away from the focus plane
    texture: str = "speckle"                # plain, speckle, print, grooves, mixed
    specular: float = 0.6                   # dome / polished patch specular weight
    ambient: float = 0.05
    interreflection: float = 0.03
    full_well: float = 9000.0               # electrons at 255 - offset
    read_noise: float = 1.2                 # grey levels
    offset: float = 6.0                     # black offset, grey levels
    exposure: float = 1.0
    psf_sigma: float = 0.6
    halo: float = 0.02
    dome: bool = True
    holes: int | None = None
    # the projector lights only this window of its image (u0, u1, v0, v1 as fractions; black level
    # elsewhere), as a user masks the patterns to the part: None, the whole image
    window: tuple | None = None
    options: tuple = ("default", "gamma_estimated")  # ("joint_fit" where a scene names it)
    extra: dict = field(default_factory=dict)


def _texture(kind, rng, shape, g):
    """Albedo on the height-map grid (spacing g mm): mean about 0.7, strong fine contrast."""
    ny, nx = shape
    a = np.full(shape, 0.72, np.float32)
    low = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 40)
    a *= 1 + 0.4 * low / (low.std() + 1e-9) * 0.15
    if kind in ("speckle", "mixed"):
        n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 0.8)
        n /= n.std() + 1e-9
        a *= np.exp(0.45 * n).astype(np.float32)
    if kind in ("print", "mixed"):
        m = np.zeros(shape, np.uint8)
        for _ in range(int(rng.integers(40, 80))):
            x0, y0 = int(rng.integers(0, nx)), int(rng.integers(0, ny))
            ln, ang = rng.uniform(1.0, 5.0) / g, rng.uniform(0, np.pi)
            th = max(1, int(round(rng.uniform(0.08, 0.3) / g)))
            cv2.line(m, (x0, y0), (int(x0 + ln * np.cos(ang)), int(y0 + ln * np.sin(ang))), 1, th)
        a = np.where(m > 0, 0.06, a).astype(np.float32)
    if kind == "grooves":
        yy, xx = np.mgrid[0:ny, 0:nx].astype(np.float32)
        r = np.hypot(xx - nx * rng.uniform(0.3, 0.7), yy - ny * rng.uniform(0.3, 0.7)) * g
        per = rng.uniform(0.08, 0.15)
        a *= (1 + 0.35 * np.cos(2 * np.pi * r / per)).astype(np.float32)
    return np.clip(a, 0.02, 1.2).astype(np.float32)


def build_scene(sc: Scene):
    rng = np.random.default_rng(sc.seed)
    w, h = sc.image_size
    g = sc.mm_per_px / 2
    hw, hh = 0.75 * w * sc.mm_per_px, 0.75 * h * sc.mm_per_px
    xs = np.arange(-hw, hw, g)
    ys = np.arange(-hh, hh, g)
    X, Y = np.meshgrid(xs, ys)
    T = float(rng.uniform(1.5, 3.5))
    H = np.full(X.shape, T)
    lab = np.full(X.shape, TOP, np.int8)
    ang = rng.uniform(0, 2 * np.pi)
    m = np.array([np.cos(ang), np.sin(ang)])
    c = rng.uniform(0.3, 0.55) * (abs(m[0]) * w + abs(m[1]) * h) * sc.mm_per_px / 2
    off = X * m[0] + Y * m[1] > c
    H[off], lab[off] = 0.0, TABLE
    fh, fw = 0.4 * h * sc.mm_per_px, 0.4 * w * sc.mm_per_px
    placed = []
    if sc.dome:
        rd, hd = rng.uniform(2.5, 4.0), rng.uniform(0.8, 1.8)
        for _ in range(1000):
            p = rng.uniform([-fw + rd, -fh + rd], [fw - rd, fh - rd])
            if p @ m < c - rd - 1.5:
                break
        R = (rd ** 2 + hd ** 2) / (2 * hd)
        r2 = (X - p[0]) ** 2 + (Y - p[1]) ** 2
        d = (r2 < rd ** 2) & ~off
        H[d] += np.sqrt(R ** 2 - r2[d]) - (R - hd)
        lab[d] = DOME
        placed.append((p, rd))
    nh = int(rng.integers(1, 4)) if sc.holes is None else sc.holes
    holes = []
    for _ in range(nh):
        r = rng.uniform(1.0, 3.0)
        for _ in range(2000):
            p = rng.uniform([-fw + r, -fh + r], [fw - r, fh - r])
            if p @ m < c - r - 1.0 and all(np.hypot(*(p - q)) > r + rq + 1.0 for q, rq in placed):
                placed.append((p, r))
                holes.append((p, r))
                inside = (X - p[0]) ** 2 + (Y - p[1]) ** 2 < r ** 2
                H[inside], lab[inside] = 0.0, HOLE
                break
    alb = _texture(sc.texture, rng, X.shape, g)
    alb = np.where(lab == TABLE, 0.35 * alb / alb.mean(), alb).astype(np.float32)
    alb = np.where(lab == HOLE, 0.3, alb).astype(np.float32)
    spec = np.zeros(X.shape, np.float32)
    spec[lab == DOME] = sc.specular
    for _ in range(int(rng.integers(2, 5))):  # polished patches on the top
        p = rng.uniform([-fw, -fh], [fw, fh])
        rr = rng.uniform(1.0, 3.0)
        patch = ((X - p[0]) ** 2 + (Y - p[1]) ** 2 < rr ** 2) & (lab == TOP)
        spec[patch] = 0.5 * sc.specular
    # mounting: the camera tilted over the part, the projector beside it along the camera's x
    tilt = np.deg2rad(rng.uniform(2.0, 8.0) if sc.tilt_deg is None else sc.tilt_deg)
    axis = _rot([0, 0, 1], rng.uniform(0, 2 * np.pi)) @ [1.0, 0, 0]
    target = np.array([0.0, 0.0, T])
    Rt = _rot(axis, tilt)
    C = target + Rt @ [0, 0, sc.distance_mm]
    up = Rt @ [0.0, 1.0, 0.0]
    Rc = _look(C, target, up)
    f = sc.distance_mm / sc.mm_per_px
    Kc = np.array([[f, 0, (w - 1) / 2 + 4.1], [0, f, (h - 1) / 2 - 2.7], [0, 0, 1.0]])
    cam = Device(Kc, sc.camera_k[0], sc.camera_k[1], Rc, C, (w, h))
    tri = np.deg2rad(sc.triangulation_deg)
    dp = 1.05 * sc.distance_mm
    P = target + dp * (Rc.T @ [np.sin(tri), -0.05, -np.cos(tri)])  # beside the camera along its x
    wp, hp = sc.projector_size
    Rp0 = _look(P, target, Rc.T @ [0, -1.0, 0])
    fp = wp * dp / (1.3 * w * sc.mm_per_px)
    Kp = np.array([[fp, 0, (wp - 1) / 2 + 3.0], [0, fp, 0.85 * hp], [0, 0, 1.0]])  # throw offset
    q = np.linalg.solve(Kp, [(wp - 1) / 2, (hp - 1) / 2, 1.0])
    q /= np.linalg.norm(q)
    ax = np.cross([0, 0, 1.0], q)
    Rp = _rot(ax, np.arccos(q[2])) @ Rp0 if np.linalg.norm(ax) > 1e-12 else Rp0
    proj = Device(Kp, sc.projector_k[0], sc.projector_k[1], Rp, P, (wp, hp))
    return dict(H=H.astype(np.float32), lab=lab, alb=alb, spec=spec, g=g, x0=xs[0], y0=ys[0], T=T,
                cam=cam, proj=proj, holes=holes, edge=(m, c))


def _sample(img, gx, gy):
    """Bilinear sample of a grid image at fractional grid coordinates (cv2, float32)."""
    return cv2.remap(img, gx.astype(np.float32), gy.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def _bilinear64(img, gx, gy):
    """Exact float64 bilinear sample (for the bisection and the truth)."""
    ny, nx = img.shape
    gx = np.clip(gx, 0, nx - 1.000001)
    gy = np.clip(gy, 0, ny - 1.000001)
    x0, y0 = np.floor(gx).astype(np.intp), np.floor(gy).astype(np.intp)
    fx, fy = gx - x0, gy - y0
    a = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return a * (1 - fy) + b * fy


def cast_camera(geo, u, v):
    """Ray-cast camera pixels (u, v) (arrays of one shape, < 32767 a side) over the height map:
    world points. Marching in half grid cells, then bisection (float32 bilinear), and for the
    pixel centres (``u``, ``v`` integral) a float64 bisection for the truth depth."""
    cam, g = geo["cam"], geo["g"]
    d = cam.rays(u, v)
    C = cam.C
    H32 = geo["H"]
    hmax = float(H32.max()) + 0.01
    t0 = (hmax - C[2]) / d[..., 2]
    t1 = (-0.01 - C[2]) / d[..., 2]
    horiz = float(np.max((t1 - t0) * np.hypot(d[..., 0], d[..., 1])))
    n = int(np.ceil(horiz / (0.5 * g))) + 2
    dt = ((t1 - t0) / n).astype(np.float32)
    gx0 = ((C[0] + t0 * d[..., 0] - geo["x0"]) / g).astype(np.float32)
    gy0 = ((C[1] + t0 * d[..., 1] - geo["y0"]) / g).astype(np.float32)
    z0 = (C[2] + t0 * d[..., 2]).astype(np.float32)
    dgx, dgy, dz = (dt * d[..., 0] / g).astype(np.float32), (dt * d[..., 1] / g).astype(np.float32), \
        (dt * d[..., 2]).astype(np.float32)
    idx = np.full(u.shape, n, np.int32)
    found = np.zeros(u.shape, bool)
    for i in range(1, n + 1):
        fi = np.float32(i)
        hh = cv2.remap(H32, gx0 + fi * dgx, gy0 + fi * dgy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        new = (z0 + fi * dz <= hh) & ~found
        idx[new] = i
        found |= new
    lo = (idx - 1).astype(np.float32)
    hi = idx.astype(np.float32)
    for _ in range(12):
        m = 0.5 * (lo + hi)
        hh = cv2.remap(H32, gx0 + m * dgx, gy0 + m * dgy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        below = z0 + m * dz <= hh
        hi = np.where(below, m, hi)
        lo = np.where(below, lo, m)
    t = t0 + 0.5 * (lo + hi).astype(np.float64) * dt
    centre = (u == np.round(u)) & (v == np.round(v))
    if centre.any():  # float64 refinement where the truth depth is taken
        H = H32.astype(np.float64)
        tl = t0[centre] + lo[centre].astype(np.float64) * dt[centre]
        th = t0[centre] + hi[centre].astype(np.float64) * dt[centre]
        dc = d[centre]
        for _ in range(16):
            tm = 0.5 * (tl + th)
            p = C + tm[:, None] * dc
            below = p[:, 2] <= _bilinear64(H, (p[:, 0] - geo["x0"]) / g, (p[:, 1] - geo["y0"]) / g)
            th = np.where(below, tm, th)
            tl = np.where(below, tl, tm)
        t[centre] = 0.5 * (tl + th)
    return C + t[..., None] * d


def shadow_map(geo):
    """1 where the grid point sees the projector's centre over the height map, else 0."""
    H, g, P = geo["H"], geo["g"], geo["proj"].C
    ny, nx = H.shape
    gy, gx = np.mgrid[0:ny, 0:nx].astype(np.float64)
    X = geo["x0"] + gx * g
    Y = geo["y0"] + gy * g
    Z = H.astype(np.float64)
    d = np.stack([P[0] - X, P[1] - Y, P[2] - Z], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    hmax = float(H.max())
    horiz = np.hypot(d[..., 0], d[..., 1])
    smax = float(np.max((hmax - Z) / d[..., 2]))
    step = 0.5 * g / max(float(horiz.max()), 1e-6)
    gxs, gys = gx.astype(np.float32), gy.astype(np.float32)
    dgx, dgy = (d[..., 0] / g).astype(np.float32), (d[..., 1] / g).astype(np.float32)
    z0, dz = (Z + 2e-3).astype(np.float32), d[..., 2].astype(np.float32)
    lit = np.ones(H.shape, bool)
    s = 0.75 * step
    while s <= smax + step:
        fs = np.float32(s)
        hh = cv2.remap(H, gxs + fs * dgx, gys + fs * dgy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        lit &= hh <= z0 + fs * dz
        s += step
    return lit.astype(np.float32)


def _lut(curve):
    """Projector response to 8-bit input levels 0..255 (0..1 out). Not a pure power unless asked."""
    x = np.arange(256) / 255.0
    if curve == "srgb":
        y = np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
    elif curve == "lut":  # measured-looking: toe, gamma about 2.0 in the middle, soft shoulder, ripple
        y = x ** 2.05 * (1 - 0.12 * x ** 6) / 0.88
        y = y + 0.004 * np.sin(2 * np.pi * x * 5) * x
        y = np.maximum.accumulate(np.clip(y, 0, None))
        y = np.convolve(np.pad(y, 3, mode="edge"), np.ones(7) / 7, mode="valid")
    elif curve.startswith("power"):
        y = x ** float(curve[5:])
    elif curve == "linear":
        y = x
    else:
        raise ValueError(curve)
    return (y / y[-1]).astype(np.float64)


def _profiles(sc, lut, radii, period, n, k, wp):
    """Emitted pattern along the coded axis on a 1/16-px grid, after the pillbox defocus of each radius."""
    os_ = 16
    uf = np.arange(-24 * os_, (wp + 24) * os_) / os_
    i = np.round(uf).astype(int)
    inside = (i >= 0) & (i < wp)
    level = np.round(255 * (0.5 + 0.5 * np.cos(2 * np.pi * np.arange(wp) / period - 2 * np.pi * k / n))).astype(int)
    val = np.where(inside, sc.black + (1 - sc.black) * lut[level[np.clip(i, 0, wp - 1)]], 0.0)
    val = np.where(inside & (np.abs(uf - i) > sc.fill / 2), sc.black, val)  # inter-pixel gap
    out = []
    for r in radii:
        rr = max(r, 0.3)  # lens aberration floor
        x = np.arange(-int(np.ceil(rr * os_)), int(np.ceil(rr * os_)) + 1) / os_
        ker = np.sqrt(np.clip(rr ** 2 - x ** 2, 0, None))  # pillbox's marginal: a semicircle
        ker /= ker.sum()
        out.append(np.convolve(val, ker, mode="same"))
    return np.array(out, np.float32), float(uf[0]), os_


def render(sc: Scene, ss: int = 3):
    """Render every frame: dict with frames, calibration, truth arrays and the per-pixel limit."""
    geo = build_scene(sc)
    cam, proj, g = geo["cam"], geo["proj"], geo["g"]
    w0, h0 = sc.image_size
    mg = 8  # rendered with a margin: the PSF and the halo see the scene beyond the image border
    w, h = w0 + 2 * mg, h0 + 2 * mg
    crop = (slice(mg, mg + h0), slice(mg, mg + w0))
    wp, hp = sc.projector_size
    rng = np.random.default_rng(np.random.SeedSequence([sc.seed, 4242]))
    off = (np.arange(ss) - (ss - 1) / 2) / ss
    vv, uu = np.meshgrid(np.arange(-mg, h0 + mg), np.arange(-mg, w0 + mg), indexing="ij")
    us = (uu[:, None, :, None] + off[None, None, None, :]) + 0 * off[None, :, None, None]
    vs = (vv[:, None, :, None] + off[None, :, None, None]) + 0 * off[None, None, None, :]
    us, vs = us.reshape(h * ss, w * ss), vs.reshape(h * ss, w * ss)
    Xw = cast_camera(geo, us, vs)
    gx, gy = (Xw[..., 0] - geo["x0"]) / g, (Xw[..., 1] - geo["y0"]) / g
    gxi = np.clip(np.round(gx).astype(int), 0, geo["H"].shape[1] - 1)
    gyi = np.clip(np.round(gy).astype(int), 0, geo["H"].shape[0] - 1)
    Hg = geo["H"].astype(np.float64)
    hy, hx = np.gradient(Hg, g)
    nrm = np.stack([-_bilinear64(hx, gx, gy), -_bilinear64(hy, gx, gy), np.ones(gx.shape)], axis=-1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    lab = geo["lab"][gyi, gxi].copy()
    lab[nrm[..., 2] < 0.5] = WALL
    alb = _bilinear64(geo["alb"].astype(np.float64), gx, gy)
    spec_w = _bilinear64(geo["spec"].astype(np.float64), gx, gy)
    lit = _sample(shadow_map(geo), gx, gy).astype(np.float64)
    up, vp, zp = proj.project(Xw)
    inside_v = (vp >= -0.5) & (vp <= hp - 0.5)
    lvec = proj.C - Xw
    dist = np.linalg.norm(lvec, axis=-1)
    lvec /= dist[..., None]
    cvec = cam.C - Xw
    cvec /= np.linalg.norm(cvec, axis=-1, keepdims=True)
    cos_i = np.clip(np.sum(nrm * lvec, axis=-1), 0, None)
    hv = lvec + cvec
    hv /= np.linalg.norm(hv, axis=-1, keepdims=True)
    blinn = np.clip(np.sum(nrm * hv, axis=-1), 0, None) ** 60
    rn2 = ((up - wp / 2) / wp) ** 2 + ((vp - hp / 2) / hp) ** 2
    irr = (1.05 * sc.distance_mm / dist) ** 2 * (1 - 0.25 * rn2) * lit * inside_v
    diffuse = alb * cos_i * irr
    specular = spec_w * blinn * irr * 8.0
    zf = float(np.median(zp))
    radius = sc.defocus_px + sc.defocus_slope * np.abs(zp - zf)
    radii = np.linspace(0, float(radius.max()) + 1e-6, 8)
    rix = np.clip(radius / (radii[1] - radii[0]), 0, len(radii) - 1)
    lut = _lut(sc.curve)
    dn_per_e = (255.0 - sc.offset) / sc.full_well
    amb = alb * sc.ambient
    frames, nf_fine, fr_list, nf_frames = {}, [], [], {}

    def camera(rad):
        """Radiance on the sub-samples -> electrons per pixel (noise-free; linear in ``rad``)."""
        # camera PSF core on the sub-samples, pixel integration, then the halo and inter-reflection
        img = cv2.GaussianBlur(rad.astype(np.float32), (0, 0), sc.psf_sigma * ss)
        img = img.reshape(h, ss, w, ss).mean(axis=(1, 3))
        glob = cv2.GaussianBlur(img, (0, 0), 25)
        img = (1 - sc.halo) * img + sc.halo * cv2.GaussianBlur(img, (0, 0), 8) + sc.interreflection * glob
        return img[crop].astype(np.float64) * 0.78 * sc.exposure * sc.full_well

    # the Cramer-Rao bound of the projector coordinate (see _crb): per pixel the sums of
    # w, w I, w I^2, w D, w I D, w D^2 over the frames (w = 1 / the frame's noise variance, I its
    # noise-free level, D = dI/du), of the finest period alone and of all periods
    fisher = {"fine": np.zeros((7, h0, w0)), "joint": np.zeros((7, h0, w0))}
    du = 0.25  # projector px: the central difference of the pattern's shift
    if sc.window is not None:
        w0_, w1_, v0_, v1_ = sc.window
        win = (up >= w0_ * wp) & (up <= w1_ * wp) & (vp >= v0_ * hp) & (vp <= v1_ * hp)
    for period, n in sc.periods:
        for k in range(n):
            prof, u0, os_ = _profiles(sc, lut, radii, period, n, k, wp)
            e = _sample(prof, (up - u0) * os_, rix).astype(np.float64)
            if sc.window is not None:
                e = np.where(win, e, sc.black)
            rad = (diffuse + specular) * e + amb
            electrons = np.clip(camera(rad), 0, None)
            mean_dn = sc.offset + electrons * dn_per_e
            de = (_sample(prof, (up + du - u0) * os_, rix).astype(np.float64)
                  - _sample(prof, (up - du - u0) * os_, rix).astype(np.float64)) / (2 * du)
            if sc.window is not None:
                de = np.where(win, de, 0.0)
            dI = camera((diffuse + specular) * de) * dn_per_e
            # a frame at or above the saturation level tells the decoder nothing (it drops it)
            wk = np.where(mean_dn < 254.5, 1.0 / (sc.read_noise ** 2 + 1 / 12 + electrons * dn_per_e ** 2), 0.0)
            terms = (wk, wk * mean_dn, wk * mean_dn ** 2, wk * dI, wk * mean_dn * dI, wk * dI ** 2, wk > 0)
            for key in ("fine", "joint") if period == sc.periods[0][0] else ("joint",):
                for j, t in enumerate(terms):
                    fisher[key][j] += t
            shot = rng.poisson(electrons)
            dn = sc.offset + shot * dn_per_e + rng.normal(0, sc.read_noise, electrons.shape)
            name = f"fr_{int(period):04d}_{k:02d}.png"
            frames[name] = np.clip(np.round(dn), 0, 255).astype(np.uint8)
            # the same frame without noise (no shot, read or quantisation noise; clipped where the
            # camera saturates): what the decoder leaves on it is its deterministic error
            nf_frames[name] = np.minimum(mean_dn, 255.0).astype(np.float32)
            fr_list.append({"file": name, "period_px": period, "steps": n, "shift_index": k})
            if period == sc.periods[0][0]:
                nf_fine.append(mean_dn)
    # truth at pixel centres (the middle sub-sample; ss is odd)
    c = (ss - 1) // 2
    Xc = Xw.reshape(h, ss, w, ss, 3)[:, c, :, c][crop]
    Zc = ((Xc - cam.C) @ cam.R.T)[..., 2]
    labs = lab.reshape(h, ss, w, ss)[mg:mg + h0, :, mg:mg + w0]
    inside = inside_v & (up >= -0.5) & (up <= wp - 0.5)
    if sc.window is not None:
        inside = inside & win
    lits = (lit * inside * (cos_i > 0.05)).reshape(h, ss, w, ss)[mg:mg + h0, :, mg:mg + w0]
    label = labs[:, c, :, c].astype(np.int8)
    uniform_px = (labs == label[:, None, :, None]).all(axis=(1, 3))
    lit_px = (lits > 0.999).all(axis=(1, 3))
    # the limit of these captures from the renderer's own noise
    p0, n0 = sc.periods[0]
    st = np.array(nf_fine)
    dl = 2 * np.pi * np.arange(n0) / n0
    S = np.tensordot(np.sin(dl), st, axes=1)
    Cc = np.tensordot(np.cos(dl), st, axes=1)
    B = 2 / n0 * np.hypot(S, Cc)
    A = st.mean(axis=0)
    var_i = sc.read_noise ** 2 + 1 / 12 + np.clip(A - sc.offset, 0, None) * dn_per_e
    ray = Xc - cam.C
    dir_ = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    # dZ/du along the pixel's ray: move the point by +-0.01 mm of camera depth
    dz_dt = np.sum(dir_ * cam.R[2], axis=-1)
    step = 0.01 / dz_dt
    ua = proj.project(Xc + step[..., None] * dir_)[0]
    ub = proj.project(Xc - step[..., None] * dir_)[0]
    dzdu = 0.02 / np.abs(ua - ub)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.sqrt(2 / n0) * np.sqrt(var_i) / B * p0 / (2 * np.pi) * dzdu
    crb_fine, crb_joint = _crb(fisher["fine"]) * dzdu, _crb(fisher["joint"]) * dzdu
    half_order = 0.5 * p0 * dzdu
    # calibration written from the renderer's own geometry (X_proj = R X_cam + t)
    Rcp = proj.R @ cam.R.T
    tcp = proj.R @ (cam.C - proj.C)
    calib = {"kind": "triangulation",
             "camera": {"image_size": [w0, h0], "K": cam.K.tolist(), "dist": [cam.k1, cam.k2, 0.0, 0.0, 0.0]},
             "projector": {"resolution": [wp, hp], "K": proj.K.tolist(),
                           "dist": [proj.k1, proj.k2, 0.0, 0.0, 0.0], "R": Rcp.tolist(), "t": tcp.tolist()},
             "pattern": {"axis": "x"}, "frames": fr_list}
    if sc.gamma_in_calib is not None:
        calib["pattern"]["gamma"] = sc.gamma_in_calib
    sat = np.mean([np.mean(f >= 255) for f in frames.values()])
    return dict(frames=frames, calib=calib, depth=Zc.astype(np.float64), label=label, uniform=uniform_px,
                lit=lit_px, bound=bound, half_order=half_order, B=B, A=A, sat_frac=float(sat), T=geo["T"],
                crb_fine=crb_fine, crb_joint=crb_joint, nf_frames=nf_frames)


def _crb(f):
    """Standard deviation (projector px) of the Cramer-Rao bound of the coordinate ``u`` per pixel.

    The model of a pixel's frames: ``I_k = a + b I_k^0(u)`` with ``I_k^0`` the renderer's
    noise-free frame (whatever its profile: the gamma curve's harmonics, the defocus, the PSF), a
    free offset ``a`` and gain ``b`` (ambient light, albedo), independent Gaussian noise of the
    frame's own variance ``sigma_k^2`` (read + quantisation + shot at its level). The Fisher matrix
    of ``(a, b, u)`` at ``a = 0, b = 1`` is ``J^T W J`` with the rows ``J_k = (1, I_k, D_k)``, ``D_k =
    dI_k/du`` and ``W = diag(1 / sigma_k^2)``; ``var(u) >= (F^-1)_uu`` = the 2 x 2 minor of
    ``(1, I)`` over ``det F``. ``f``: the six sums (w, wI, wI^2, wD, wID, wD^2) and the count of
    unsaturated frames, (7, H, W); NaN where fewer than 3 are left (a 3-step period with a
    saturated frame bounds nothing on its own: those pixels are the joint fit's).
    For a sinusoid ``I_k = A + B cos(phi - 2 pi k / N)`` under constant noise it is the issue's
    ``sqrt(2 / N) sigma / B`` (times ``p / 2 pi``); under a gamma with N = 3 the profile's 2nd and
    4th harmonics alias onto the fringe and make ``D_k`` vary with the phase: the bound is higher
    at some phases, and its rms over the plate exceeds the sinusoid's (the bound of
    ``bound`` of :func:`render` misses that term)."""
    s0, s1, s2, d0, d1, d2, cnt = f
    m = s0 * s2 - s1 * s1
    det = s0 * (s2 * d2 - d1 * d1) - s1 * (s1 * d2 - d1 * d0) + d0 * (s1 * d1 - s2 * d0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = m / det
    return np.sqrt(np.where((v > 0) & np.isfinite(v) & (cnt >= 3), v, np.nan))


TRUTH_KEYS = ("depth", "label", "uniform", "lit", "bound", "half_order", "B", "A", "crb_fine", "crb_joint")


def _key(sc: Scene | None) -> str:
    """What a capture depends on (the scene without its list of options)."""
    return repr(None if sc is None else dataclasses.replace(sc, options=()))


def write_capture(r, d: Path, sc: Scene | None = None):
    """Frames (PNG), FRINGE.json, truth_depth.tiff (float32 mm), truth_label.png, and truth.npz
    (every truth array; with the scene's parameters, so that ``--keep`` reuses it)."""
    d.mkdir(parents=True, exist_ok=True)
    for name, img in r["frames"].items():
        cv2.imwrite(str(d / name), img)
    (d / "FRINGE.json").write_text(json.dumps(r["calib"], indent=1) + "\n")
    cv2.imwrite(str(d / "truth_depth.tiff"), r["depth"].astype(np.float32))
    cv2.imwrite(str(d / "truth_label.png"), r["label"].astype(np.uint8))
    np.savez_compressed(d / "truth.npz", **{k: r[k] for k in TRUTH_KEYS}, sat_frac=r["sat_frac"],
                        scene=_key(sc), **{"nf_" + k: v for k, v in r["nf_frames"].items()})


def load_capture(d: Path, sc: Scene):
    """A capture written by :func:`write_capture` for this very scene, or None."""
    f = d / "truth.npz"
    if not f.is_file():
        return None
    z = np.load(f)
    if str(z["scene"]) != _key(sc) or any(k not in z for k in TRUTH_KEYS):
        return None
    r = {k: z[k] for k in TRUTH_KEYS}
    r["sat_frac"] = float(z["sat_frac"])
    r["calib"] = json.loads((d / "FRINGE.json").read_text())
    r["nf_frames"] = {k[3:]: z[k] for k in z.files if k.startswith("nf_")}
    if len(r["nf_frames"]) != len(r["calib"]["frames"]):  # kept by an older version of this script
        return None
    return r


# ----------------------------------------------------------------------------------------------
# scenes

SCENES = [
    Scene("srgb, speckle", 1, options=("default", "gamma_estimated", "joint_fit")),
    Scene("srgb, print", 2, texture="print", options=("default", "gamma_estimated", "joint_fit")),
    Scene("srgb, grooves", 3, texture="grooves", options=("default", "gamma_estimated", "joint_fit")),
    Scene("srgb, plain", 4, texture="plain"),
    Scene("lut, speckle", 5, curve="lut", options=("default", "gamma_estimated", "joint_fit")),
    Scene("lut, mixed texture", 6, curve="lut", texture="mixed"),
    Scene("power 2.2 control, speckle", 7, curve="power2.2"),
    Scene("power 1.8, calib says 2.2", 8, curve="power1.8"),
    Scene("linear projector, calib says 2.2", 9, curve="linear", texture="print",
          options=("default", "gamma_estimated", "joint_fit")),
    Scene("defocus 2 px + 0.3/mm", 10, defocus_px=2.0, defocus_slope=0.3),
    Scene("defocus 3 px, lut", 11, defocus_px=3.0, curve="lut"),
    Scene("strong shot noise (full well 3000)", 12, full_well=3000.0, read_noise=0.8),
    Scene("read noise 3 GL", 13, read_noise=3.0),
    Scene("exposure 1.35 (saturation)", 14, exposure=1.35, options=("default", "gamma_estimated", "joint_fit")),
    Scene("very shiny dome + patches", 15, specular=2.5),
    Scene("ambient 0.2, inter-reflection 0.1", 16, ambient=0.2, interreflection=0.1),
    Scene("tilt 12 deg, print", 17, tilt_deg=12.0, texture="print"),
    Scene("triangulation 28 deg", 18, triangulation_deg=28.0, texture="mixed"),
    Scene("6 steps fine, 4 coarse", 19, periods=((16, 6), (128, 4), (1200, 4))),
    Scene("3 steps", 20, periods=((16, 3), (128, 3), (1200, 3))),
    Scene("3 steps, lut, print", 21, periods=((16, 3), (128, 3), (1200, 3)), curve="lut", texture="print"),
    Scene("periods 20/160/1280, 1280 x 800 projector", 22, periods=((20, 4), (160, 4), (1280, 4)),
          projector_size=(1280, 800)),
    Scene("PSF 1.0 px, halo 5 %", 23, psf_sigma=1.0, halo=0.05, texture="mixed"),
    Scene("projector distortion 0.2", 24, projector_k=(0.2, 0.05), curve="lut"),
    # the patterns masked to a window around the part (the rest of the projector image black), the
    # calibration's nominal gamma wrong: the captures' 2nd harmonic checks it on strips of the lit
    # window; on the tiny one too few pixels are lit to tell its spread, the given gamma stays and
    # the result says it is unverified
    Scene("patterns masked to a window, linear, calib says 2.2", 33, curve="linear", window=(0.3, 0.38, 0.3, 0.42)),
    Scene("patterns masked to a tiny window, linear, calib says 2.2", 31, curve="linear",
          window=(0.3, 0.33, 0.3, 0.35)),
]

OPTIONS = {"default": [], "gamma_estimated": [], "joint_fit": ["--joint-fit"]}


def _fusedge():
    exe = Path(sys.executable).with_name("fusedge")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "fusedge"]


def run_option(sc: Scene, r, option: str, root: Path, reuse: bool = False) -> dict:
    d = root / f"s{sc.seed:03d}"
    calib = json.loads(json.dumps(r["calib"]))
    if option == "gamma_estimated":
        calib["pattern"].pop("gamma", None)
    cpath = d / f"FRINGE_{option}.json"
    cpath.write_text(json.dumps(calib, indent=1) + "\n")
    out = d / f"rec_{option}"
    t0 = time.perf_counter()
    if reuse and (out / "result.json").is_file():  # a reconstruction of this capture kept by --keep
        p = subprocess.CompletedProcess([], 0, "", "")
    else:
        p = subprocess.run(_fusedge() + ["reconstruct", "fringe", str(d), "--calib", str(cpath), "--out", str(out)]
                           + OPTIONS[option], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    row = {"scene": sc.name, "seed": sc.seed, "option": option, "exit": p.returncode, "time_s": dt,
           "stderr": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "",
           "sat_frac": r["sat_frac"], "curve": sc.curve}
    if p.returncode != 0:
        return row
    res = json.loads((out / "result.json").read_text())
    stats = res.get("stats", res)
    row["warnings"] = stats.get("warnings", [])
    row["gamma_used"] = stats.get("gamma")
    z = cv2.imread(str(out / "depth.tiff"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    s = cv2.imread(str(out / "depth_sigma.tiff"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    row.update(evaluate(r, z, s, noise_free(r, calib, option)))
    return row


def noise_free(r, calib: dict, option: str) -> np.ndarray:
    """Depth (mm) decoded by the API from the renderer's noise-free frames of this capture, with the
    option's calibration and flags; ``edge_px = 0`` (the jump and mixed-pixel tests divide by a
    noise estimate that is ~0 here: the noisy run's mask decides which pixels count)."""
    from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
    from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe

    cal = fringe_calibration_from_dict(calib)
    st = {p: np.stack([r["nf_frames"][f.file] for f in sorted(fs, key=lambda f: f.shift_index)])
          for p, fs in cal.periods().items()}
    rec = reconstruct_fringe(st, cal, saturation_level=255.0, edge_px=0, joint_fit=option == "joint_fit")
    return rec.depth_mm.astype(np.float64)


def evaluate(r, z, s, z_nf=None) -> dict:
    err = z - r["depth"]
    acc = np.isfinite(z)
    lit_top = (r["label"] == TOP) & r["uniform"] & r["lit"]
    top = lit_top & acc
    k = np.ones((3, 3), np.uint8)
    code = (r["label"].astype(np.int16) * 2 + r["lit"] + 2).astype(np.uint8)
    uni = (cv2.dilate(code, k) == cv2.erode(code, k)) & r["uniform"] & r["lit"]
    near_edge = cv2.dilate((~lit_top).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    good = (r["B"] >= 12) & (r["A"] + r["B"] <= 250)
    good &= cv2.erode(good.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    dome = (r["label"] == DOME) & uni & acc
    ua = uni & acc
    with np.errstate(invalid="ignore", divide="ignore"):
        beyond = (np.abs(err) > 5 * s) & ua
    out = {
        "rms_um": 1000 * float(np.sqrt(np.mean(err[top] ** 2))) if top.any() else float("nan"),
        "bias_um": 1000 * float(np.mean(err[top])) if top.any() else float("nan"),
        "limit_um": 1000 * float(np.sqrt(np.nanmean(r["bound"][top] ** 2))) if top.any() else float("nan"),
        "est_um": 1000 * float(np.sqrt(np.nanmean(s[top] ** 2))) if top.any() else float("nan"),
        # the Cramer-Rao bounds of the frames (_crb): the finest period alone with its own offset
        # and gain, and all periods' frames sharing them (the joint fit's model)
        "crb_um": 1000 * float(np.sqrt(np.nanmean(r["crb_fine"][top] ** 2))) if top.any() else float("nan"),
        "crb_joint_um": 1000 * float(np.sqrt(np.nanmean(r["crb_joint"][top] ** 2))) if top.any() else float("nan"),
        "coverage": float(top.sum() / max(lit_top.sum(), 1)),
        "coverage_edge": float((top & near_edge).sum() / max((lit_top & near_edge).sum(), 1)),
        # the lit top whose fringes are good: true modulation >= 12 GL (2 x --min-modulation) and no
        # frame of the finest period near saturation (noise-free mean + modulation <= 250 GL)
        "coverage_good": float((top & good).sum() / max((lit_top & good).sum(), 1)),
        # of those, the ones within 2 px of a shadow, a hole rim or the plate's edge (in the truth)
        "coverage_good_edge": float((top & good & near_edge).sum() / max((lit_top & good & near_edge).sum(), 1)),
        "good_frac": float((lit_top & good).sum() / max(lit_top.sum(), 1)),
        "unwrap_errors": int(np.sum((np.abs(err) > r["half_order"]) & ua)),
        "beyond5_frac": float(beyond.sum() / max(ua.sum(), 1)),
        "beyond5": int(beyond.sum()),
        "accepted_uniform": int(ua.sum()),
        "dome_rms_um": 1000 * float(np.sqrt(np.mean(err[dome] ** 2))) if dome.sum() > 50 else float("nan"),
        "dome_limit_um": 1000 * float(np.sqrt(np.nanmean(r["bound"][dome] ** 2))) if dome.sum() > 50 else float("nan"),
        "edge_px_bad": int(np.sum((np.abs(err) > 0.05) & acc & ~uni)),
    }
    out["ratio"] = out["rms_um"] / out["limit_um"]
    out["ratio_crb"] = out["rms_um"] / out["crb_joint_um"]
    if z_nf is not None:
        # the rms split: the decoder's error on the noise-free frames (deterministic: albedo texture
        # under the PSF and the pixel, fringe-profile model) and the rest (noise), on the top pixels
        # that both decodings give, against the CRB over the same pixels
        both = top & np.isfinite(z_nf)
        e0 = z_nf - r["depth"]
        if both.sum() > 100:
            out["nf_rms_um"] = 1000 * float(np.sqrt(np.mean(e0[both] ** 2)))
            out["noise_part_um"] = 1000 * float(np.sqrt(np.mean((err - e0)[both] ** 2)))
            out["noise_part_crb"] = out["noise_part_um"] / (1000 * float(np.sqrt(np.nanmean(r["crb_joint"][both] ** 2))))
    return out


def _warning_kinds(row) -> list[str]:
    """What the result's warnings say, in a word each: gamma (the calibration's replaced by the
    captures'), noise (the stated noise beyond 1.3 x the phase-noise limit), scatter (the depth
    scatters more than the residuals' noise), unchecked (the calibration's gamma kept, the captures
    could not check it: the depth may carry an error depth_sigma does not state), other."""
    out = []
    for w in row.get("warnings") or []:
        out.append("gamma" if "disagrees with the captures" in w else "noise" if "phase-noise limit" in w
                   else "scatter" if "scatters" in w else "unchecked" if "could not be checked" in w else "other")
    return out


def _good_edge(r):
    """(lit plate top, the good-fringe pixels of it within 2 px of its edge, their distance to
    the edge 1 or 2 px) from the truth, as :func:`evaluate` defines them."""
    lit_top = (r["label"] == TOP) & r["uniform"] & r["lit"]
    good = (r["B"] >= 12) & (r["A"] + r["B"] <= 250)
    good &= cv2.erode(good.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out = (~lit_top).astype(np.uint8)
    near1 = cv2.dilate(out, np.ones((3, 3), np.uint8)) > 0
    near2 = cv2.dilate(out, np.ones((5, 5), np.uint8)) > 0
    return lit_top, lit_top & good & near2, near1


EDGE_LOSS = ("saturated", "near_saturated", "low_modulation", "order", "mixed", "jump")


def edge_analysis(r, d: Path) -> dict:
    """The good-fringe lit-top pixels within 2 px of a shadow, a hole rim or the plate's edge that
    the default reconstruction leaves out, by the first test that removed them (the API on the
    same capture and calibration: ``DecodedFringes``' masks), and the same decoded with
    ``edge_px = 0`` (the jump and mixed-pixel tests off): how many it keeps and how their errors
    compare with their stated sigma."""
    from fusedge.reconstruct.fringe.calib import fringe_calibration_from_dict
    from fusedge.reconstruct.fringe.pipeline import load_stacks, reconstruct_fringe

    cal = fringe_calibration_from_dict(r["calib"])
    st, sat = load_stacks(d, cal.frames, image_size=cal.camera.image_size)
    _, ge, near1 = _good_edge(r)
    n = max(int(ge.sum()), 1)
    out = {"n_good_edge": int(ge.sum()), "at_1px": float((ge & near1).sum() / n)}
    rec = reconstruct_fringe(st, cal, saturation_level=sat)
    dec = rec.decoded
    lost = ge & ~rec.mask
    left = lost.copy()
    tests = {"saturated": dec.saturated, "near_saturated": dec.near_saturated, "low_modulation": dec.modulation < 6.0,
             "mixed": dec.mixed, "jump": dec.discontinuity, "order": np.ones_like(lost)}
    for k in ("saturated", "near_saturated", "low_modulation", "mixed", "jump", "order"):
        m = left & (tests[k] if tests[k] is not None else False)
        out["lost_" + k] = float(m.sum() / n)
        out["lost_" + k + "_1px"] = float((m & near1).sum() / max(int(m.sum()), 1))
        left &= ~m
    e0 = reconstruct_fringe(st, cal, saturation_level=sat, edge_px=0)
    acc = ge & e0.mask
    with np.errstate(invalid="ignore", divide="ignore"):
        z = (e0.depth_mm.astype(np.float64) - r["depth"]) / e0.depth_sigma_mm
    out["edge0_coverage"] = float(acc.sum() / n)
    out["edge0_z_rms"] = float(np.sqrt(np.mean(z[acc] ** 2))) if acc.any() else float("nan")
    out["edge0_beyond5"] = float(np.mean(np.abs(z[acc]) > 5)) if acc.any() else float("nan")
    added = acc & ~rec.mask
    out["edge0_added_z_rms"] = float(np.sqrt(np.mean(z[added] ** 2))) if added.any() else float("nan")
    out["edge0_added_beyond5"] = float(np.mean(np.abs(z[added]) > 5)) if added.any() else float("nan")
    # the ones next to a SHADOW on the top itself (within 2 px of unlit plate top, farther than 2 px
    # from any other surface: no depth step, no mixed depth), e.g. the dome's cast shadow
    k5 = np.ones((5, 5), np.uint8)
    top_l = r["label"] == TOP
    shadow = top_l & ~r["lit"]
    other = cv2.dilate((~top_l).astype(np.uint8), k5) > 0
    sh = ge & (cv2.dilate(shadow.astype(np.uint8), k5) > 0) & ~other
    ns = int(sh.sum())
    out["shadow_n"] = ns
    out["shadow_covered"] = float((sh & rec.mask).sum() / max(ns, 1))
    out["shadow_lost_jump"] = float((sh & ~rec.mask & dec.discontinuity & ~dec.mixed).sum() / max(ns, 1))
    sa = sh & e0.mask & ~rec.mask
    out["shadow_edge0_added"] = int(sa.sum())
    out["shadow_edge0_z_rms"] = float(np.sqrt(np.mean(z[sa] ** 2))) if sa.any() else float("nan")
    out["shadow_edge0_beyond5"] = int(np.sum(np.abs(z[sa]) > 5)) if sa.any() else 0
    return out


def silently_wrong(row) -> dict:
    if row["exit"] != 0:
        return {"sw": 0, "sw_strict": 0, "why": ""}
    why = []
    if row["beyond5_frac"] > 0.001:
        why.append(f"{100 * row['beyond5_frac']:.2f} % beyond 5 sigma")
    if row["unwrap_errors"] > 0:
        why.append(f"{row['unwrap_errors']} unwrap errors")
    # a warning counts when it says the depth noise is beyond what the limit allows (the gamma
    # replaced by the captures' says nothing of the noise)
    warned = any(k in ("noise", "scatter", "unchecked") for k in _warning_kinds(row))
    strict = list(why)
    if row["ratio"] > 1.3 and not warned:
        strict.append(f"rms {row['ratio']:.2f} x limit")
        if row["rms_um"] > 1.3 * row["est_um"]:
            why.append(f"rms {row['rms_um'] / row['est_um']:.2f} x own estimate")
    return {"sw": int(bool(why)), "sw_strict": int(bool(strict)), "why": "; ".join(strict)}


def report(rows, scenes, machine) -> str:
    L = [f"# reconstruct fringe on independently rendered captures -- "
         f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC", "", f"machine: {machine}", "",
         f"{len(scenes)} scenes of `benchmarks/fringe_independent.py` (its own renderer, not `fusedge sim`: "
         "ray-cast height map with a plate, holes, a dome and tilted mounting; pinhole projector with its own "
         "distortion, throw offset, 8-bit box-pixel patterns, a non-power gamma curve, a depth-dependent pillbox "
         "defocus; texture, specular spots, cast shadows, ambient and inter-reflection; camera with a PSF halo, "
         "shot + read noise, black offset, quantisation and saturation), 640 x 480 px at 0.05 mm/px, each run "
         "through `fusedge reconstruct fringe` with the options a user would try: `default` (FRINGE.json says "
         "gamma 2.2, the nominal value), `gamma_estimated` (no gamma in FRINGE.json), `joint_fit` "
         "(`--joint-fit`, nominal gamma). The limit is the per-pixel phase-noise bound of these captures from "
         "the renderer's own noise (sqrt(2/N) sigma_I / B, the finest period, |dZ/du| of the renderer's "
         "projector), rms over the same lit plate-top pixels.", "",
         "Silently wrong: exit 0 and (more than 0.1 % of the accepted uniform pixels beyond 5 x their stated "
         "sigma, or an unwrapping error, or the plate-top rms beyond 1.3 x the limit and 1.3 x the result's own "
         "estimate with no warning). `strict` also counts rms beyond 1.3 x the limit with no warning when the "
         "own estimate states it. A warning counts when it is about the noise (`noise`: the stated noise beyond "
         "1.3 x the phase-noise limit of the frames' own noise estimate; `scatter`: the depth scatters more than "
         "the residuals predict), not `gamma` (the calibration's gamma disagreed with the captures' and was "
         "replaced).", "",
         "The Cramer-Rao bound (CRB) of each capture's frames, beside the limit: the model `I_k = a + b I_k^0(u)` "
         "with `I_k^0` the renderer's noise-free frame (its gamma curve's harmonics, defocus, PSF), a free offset "
         "and gain, each frame's own noise (read + quantisation + shot at its level), saturated frames left out; "
         "`var(u) >= (F^-1)_uu` with `F = J^T W J`, rows `J_k = (1, I_k, dI_k/du)` (`dI/du` by rendering the "
         "pattern shifted by +-0.25 projector px), through `|dZ/du|`. `CRB`: all periods' frames sharing the "
         "offset and gain (the joint fit's model); in brackets the finest period's frames alone, each with their "
         "own (the gamma table's model; NaN-free pixels only: a 3-step period with a saturated frame bounds "
         "nothing alone). For a sinusoid under constant noise both are the limit itself; they show what the "
         "limit's formula misses: under a gamma the 3-step frames' 2nd and 4th harmonics alias onto the fringe "
         "(for a pure power 2.2 unblurred, the finest period's bound is 1.43 x the formula's; here the PSF and "
         "the defocus blur the harmonics: 1.11 x on seed 20).", "",
         "The rms split: each run's options are decoded again (the API, `edge_px = 0`) from the renderer's "
         "noise-free frames (no shot, read or quantisation noise; clipped at 255): the rms of that decoding's "
         "error (`noise-free frames' rms`) is the decoder's deterministic error on these captures, and the rms of "
         "the difference of the two decodings (`noise part`) is what the noise adds, compared with the CRB over "
         "the same pixels. The CRB bounds the noise part of an unbiased decoder; the deterministic part is what "
         "the frames cannot tell from a shifted surface: albedo texture finer than the PSF and the pixel moves "
         "the centroid of what a pixel integrates (1.1 um on seed 20 with a plain albedo, 5.6 um with speckle), "
         "and at N = 3 a gamma's 2nd and 4th harmonics alias onto the fringe with the texture's own per-pixel "
         "weights, which no profile model of the image has (seed 20 with a linear projector: 3.8 um).", "",
         "| scene | seed | option | exit | gamma used | rms um | limit um | rms / limit | CRB um (finest period alone) "
         "| rms / CRB | noise-free frames' rms um | noise part um / CRB "
         "| own est. um | bias um "
         "| covered | covered where the fringes are good (share of the top) | of those, <= 2 px of an edge "
         "| covered <= 2 px of an edge | unwrap err | beyond 5 sigma | dome rms / limit um "
         "| sat. % | silently wrong (strict) | why |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["exit"] != 0:
            L.append(f"| {r['scene']} | {r['seed']} | {r['option']} | {r['exit']} | - | - | - | - | - | - | - | - | - | - | "
                     f"- | - | - | - | - | - | - | {100 * r['sat_frac']:.2f} | 0 | refused: {r['stderr'][:160]} |")
            continue
        gu = r.get("gamma_used")
        L.append(f"| {r['scene']} | {r['seed']} | {r['option']} | 0 | "
                 f"{'lin' if gu is None else f'{gu:.3g}'} | {r['rms_um']:.2f} | {r['limit_um']:.2f} | "
                 f"{r['ratio']:.2f} | {r['crb_joint_um']:.2f} ({r['crb_um']:.2f}) | {r['ratio_crb']:.2f} | "
                 f"{r.get('nf_rms_um', float('nan')):.2f} | {r.get('noise_part_um', float('nan')):.2f} / "
                 f"{r.get('noise_part_crb', float('nan')):.2f} | "
                 f"{r['est_um']:.2f} | {r['bias_um']:+.2f} | {100 * r['coverage']:.1f} % | "
                 f"{100 * r['coverage_good']:.1f} % ({100 * r['good_frac']:.0f} %) | {100 * r['coverage_good_edge']:.1f} % | "
                 f"{100 * r['coverage_edge']:.1f} % | {r['unwrap_errors']} | {100 * r['beyond5_frac']:.3f} % | "
                 f"{r['dome_rms_um']:.1f} / {r['dome_limit_um']:.1f} | {100 * r['sat_frac']:.2f} | "
                 f"{r['sw']} ({r['sw_strict']}) | {r['why']}"
                 f"{' (warned: ' + ', '.join(_warning_kinds(r)) + ')' if r.get('warnings') else ''} |")
    ok = [r for r in rows if r["exit"] == 0]
    L += ["", "| target | bound | measured | met |", "|---|---|---|---|"]
    for opt in OPTIONS:
        o = [r for r in ok if r["option"] == opt]
        if not o:
            continue
        L += [f"| {opt}: rms within 1.3 x the limit | 1.30 | worst {max(r['ratio'] for r in o):.2f}, median "
              f"{np.median([r['ratio'] for r in o]):.2f}, {sum(r['ratio'] > 1.3 for r in o)} of {len(o)} above | "
              f"{'yes' if all(r['ratio'] <= 1.3 for r in o) else 'no'} |",
              f"| {opt}: rms within 1.3 x the frames' Cramer-Rao bound | 1.30 | worst "
              f"{max(r['ratio_crb'] for r in o):.2f}, median {np.median([r['ratio_crb'] for r in o]):.2f}, "
              f"{sum(r['ratio_crb'] > 1.3 for r in o)} of {len(o)} above | "
              f"{'yes' if all(r['ratio_crb'] <= 1.3 for r in o) else 'no'} |",
              f"| {opt}: the noise part (rms of noisy minus noise-free decoding) within 1.3 x the CRB | 1.30 | worst "
              f"{np.nanmax([r.get('noise_part_crb', np.nan) for r in o]):.2f}, median "
              f"{np.nanmedian([r.get('noise_part_crb', np.nan) for r in o]):.2f}; the noise-free frames' rms "
              f"{np.nanmin([r.get('nf_rms_um', np.nan) for r in o]):.2f}-{np.nanmax([r.get('nf_rms_um', np.nan) for r in o]):.2f} um | "
              f"{'yes' if np.nanmax([r.get('noise_part_crb', np.nan) for r in o]) <= 1.3 else 'no'} |",
              f"| {opt}: lit plate top covered | 97 % | worst {100 * min(r['coverage'] for r in o):.1f} % | "
              f"{'yes' if min(r['coverage'] for r in o) >= 0.97 else 'no'} |",
              f"| {opt}: lit plate top covered where the fringes are good (B >= 12 GL, unsaturated) | 97 % | worst "
              f"{100 * min(r['coverage_good'] for r in o):.1f} % | "
              f"{'yes' if min(r['coverage_good'] for r in o) >= 0.97 else 'no'} |",
              f"| {opt}: of those, the pixels <= 2 px of a shadow, a hole rim or the edge | 97 % | worst "
              f"{100 * min(r['coverage_good_edge'] for r in o):.1f} % "
              f"({sum(r['coverage_good_edge'] < 0.97 for r in o)} of {len(o)} below) | "
              f"{'yes' if min(r['coverage_good_edge'] for r in o) >= 0.97 else 'no'} |",
              f"| {opt}: unwrapping errors | 0 | {sum(r['unwrap_errors'] for r in o)} | "
              f"{'yes' if sum(r['unwrap_errors'] for r in o) == 0 else 'no'} |"]
    from fringe import _understated_row

    L += [_understated_row([r for r in rows if r["exit"] == 0], lambda r: f"{r['seed']} {r['option']}")]
    n_sw = sum(r.get("sw", 0) for r in rows)
    n_st = sum(r.get("sw_strict", 0) for r in rows)
    ref = sum(r["exit"] != 0 for r in rows)
    L += [f"| silently wrong runs | 0 | {n_sw} of {len(rows)} (strict {n_st}); {ref} refused | "
          f"{'yes' if n_sw == 0 else 'no'} |"]
    ed = [r for r in rows if r.get("edges")]
    if ed:
        L += ["", "Good-fringe lit-top pixels within 2 px of a shadow, a hole rim or the plate's edge (in the truth; "
              "the share of them 1 px from it in brackets): left out by the default run, by the first test that "
              "removed them (the API's masks on the same capture: saturated, beside a saturated pixel whose "
              "brightness no fit models, modulation below --min-modulation, the curvature (mixed-pixel) test, the "
              "jump test -- within --edge-px of a coordinate jump or of a masked pixel --, the fringe-order test), "
              "each with the share of it 1 px from the edge; and decoded with `--edge-px 0` (jump and "
              "mixed-pixel tests off): the share kept, the rms of error / stated sigma, and of the pixels it adds "
              "the same and the share beyond 5 sigma.", "",
              "| scene | seed | pixels (1 px) | covered | " + " | ".join(EDGE_LOSS) + " | --edge-px 0: covered | "
              "z rms | added: z rms | added beyond 5 sigma |",
              "|---|---|---|---|" + "---|" * len(EDGE_LOSS) + "---|---|---|---|"]
        for r in ed:
            e = r["edges"]
            L.append(f"| {r['scene']} | {r['seed']} | {e['n_good_edge']} ({100 * e['at_1px']:.0f} %) | "
                     f"{100 * r['coverage_good_edge']:.1f} % | "
                     + " | ".join(f"{100 * e['lost_' + k]:.1f} ({100 * e['lost_' + k + '_1px']:.0f} %)" for k in EDGE_LOSS)
                     + f" | {100 * e['edge0_coverage']:.1f} % | {e['edge0_z_rms']:.2f} | {e['edge0_added_z_rms']:.2f} | "
                     f"{100 * e['edge0_added_beyond5']:.1f} % |")
    if ed:
        L += ["", "Of those, the ones next to a shadow on the plate top itself (within 2 px of unlit top, more than "
              "2 px from any other surface: not mixed in depth; the dome's cast shadow): how many, covered by the "
              "default run, dropped by the jump test's ring, and the ones `--edge-px 0` adds: count, rms of error / "
              "stated sigma, count beyond 5 sigma.", "",
              "| scene | seed | pixels | covered | dropped by the jump ring | --edge-px 0 adds | z rms | beyond 5 sigma |",
              "|---|---|---|---|---|---|---|---|"]
        for r in ed:
            e = r["edges"]
            if e.get("shadow_n", 0) == 0:
                continue
            L.append(f"| {r['scene']} | {r['seed']} | {e['shadow_n']} | {100 * e['shadow_covered']:.1f} % | "
                     f"{100 * e['shadow_lost_jump']:.1f} % | {e['shadow_edge0_added']} | {e['shadow_edge0_z_rms']:.2f} | "
                     f"{e['shadow_edge0_beyond5']} |")
    L.append("")
    return "\n".join(L)


def main() -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from _machine import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=len(SCENES))
    ap.add_argument("--names", type=str, default=None, help="only these seeds (comma-separated)")
    ap.add_argument("--options", type=str, default=",".join(OPTIONS))
    ap.add_argument("--keep", type=Path, default=None, help="keep the captures and reconstructions here")
    ap.add_argument("--write", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    ap.add_argument("--no-edges", dest="edges", action="store_false",
                    help="skip the breakdown of the good-fringe pixels left out beside edges (two in-process "
                         "reconstructions of each scene's default run)")
    ap.add_argument("--reuse", action="store_true",
                    help="with --keep: reuse the reconstructions found there (after a change of the scenes' "
                         "list only; a change of the decoder needs them redone)")
    args = ap.parse_args()
    scenes = SCENES[: args.scenes]
    if args.names:
        keep = {int(x) for x in args.names.split(",")}
        scenes = [s for s in scenes if s.seed in keep]
    opts = args.options.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        for sc in scenes:
            t0 = time.perf_counter()
            r = load_capture(root / f"s{sc.seed:03d}", sc)
            if r is None:
                r = render(sc)
                write_capture(r, root / f"s{sc.seed:03d}", sc)
            t_r = time.perf_counter() - t0
            for opt in opts:
                if opt not in sc.options:
                    continue
                row = run_option(sc, r, opt, root, reuse=args.reuse)
                if row["exit"] == 0:
                    row.update(silently_wrong(row))
                if opt == "default" and row["exit"] == 0 and args.edges:
                    row["edges"] = edge_analysis(r, root / f"s{sc.seed:03d}")
                rows.append(row)
                msg = (f"rms {row['rms_um']:.2f} limit {row['limit_um']:.2f} (x{row['ratio']:.2f}) est "
                       f"{row['est_um']:.2f} cov {100 * row['coverage']:.1f} % unwrap {row['unwrap_errors']} "
                       f">5s {100 * row['beyond5_frac']:.3f} % sw {row['sw']}/{row['sw_strict']}"
                       if row["exit"] == 0 else f"exit {row['exit']}: {row['stderr'][:200]}")
                print(f"[{sc.seed}] {sc.name} / {opt}: {msg} (render {t_r:.1f} s, rec {row['time_s']:.1f} s)",
                      file=sys.stderr, flush=True)
            if args.write:  # after every scene: a long run leaves its rows so far
                done = [s_ for s_ in scenes if any(r_["seed"] == s_.seed for r_ in rows)]
                args.write.parent.mkdir(parents=True, exist_ok=True)
                args.write.write_text(report(rows, done, machine_line()) + "\n")
    text = report(rows, scenes, machine_line())
    print(text)
    if args.write:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text + "\n")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float) + "\n")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
