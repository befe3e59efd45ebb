"""Laser-stripe scans NOT made by ``fusedge sim laser``, through ``fusedge reconstruct laser`` (issue 17).

    nice .venv/bin/python benchmarks/laser_independent.py [--scenes N | --only NAME ...] [--out DIR] [--reuse]
                                                         [--write benchmarks/results/laser_independent.md]
    .venv/bin/python benchmarks/laser_independent.py --render-only --only NAME --out DIR

Every laser benchmark before this one rendered its scans with our own simulator, which shares its
assumptions with the pipeline (a collimated sheet translated along y and containing the camera's
x axis, a per-column Gaussian splat of sheet samples, a ghost copied a fixed number of rows below,
Gaussian-blurred speckle, placements within +-3 deg / +-5 mm).  This renderer is its own code: it
imports nothing of fusedge (the pipeline under test is run as the ``fusedge`` command, as a user
would, and its files are read with tifffile / json).  It differs from the simulator where real
rigs differ:

* **Parts** (own height-field geometry, part frame: origin at a corner on the platform, z up):
  ``pockets`` -- a block with a triangle, a rectangle and a round pocket, a step down along one
  corner and a notch through the front side; ``boss`` -- a block with 45 degree chamfers on its
  top edges, a slanted face (a ramp) at one end, a cylinder boss standing on the top face and a
  rectangular pocket.
* **Camera**: a perspective camera with OpenCV's radial-tangential distortion (stronger than the
  simulator's, one scene strongly distorted), rolled and yawed off the platform's axes; every
  pixel is 2 x 2 supersampled and each sample's ray is undistorted (own Newton iteration) and cast
  into the part's height field (marching + bisection): camera-side occlusion, mixed pixels at
  walls, vignetting (cos^4).
* **Laser**: a fan from a line generator (a point source, irradiance falling as 1 / r and with a
  Powell-lens flat-top profile along the fan), yawed off the camera's x axis, moved by a linear
  stage along the platform's y or swept by a galvo mirror (planes through one axis, not parallel);
  the sheet's thickness a Gaussian whose width grows away from its focus (a Gaussian beam's
  Rayleigh range: defocus along the sheet), Lambertian reflection with the incidence cosine, laser-
  side occlusion by a ray cast from every lit sample to its source.
* **Camera PSF**: a pillbox (defocus) convolved with a Gaussian (pixel, diffraction), on the
  area-integrated image.
* **Speckle**: multiplicative, gamma-distributed intensity (contrast C: shape 1 / C^2) with the
  correlation of a circular pupil's coherent image (an Airy-like grain of ``speckle_px``), a new
  pattern every frame.
* **Secondary reflection**: a polished face of the part (a wall, or the slanted face) reflects the
  sheet specularly (mirror-image source, a slight roughness widening the reflected sheet); the
  reflected light lands on the platform or the part where the camera sees it.
* **Surfaces**: wood-like texture, a painted (dark) pocket, a dark textured platform; ambient light
  with a gradient and a 100 Hz flicker between frames; shot noise (electrons per DN), read noise,
  pixel gain non-uniformity, saturation and quantisation (8 bit, or 12 bit in 16-bit PNGs).
* **Hand placement**: rotation and translation errors per view up to +-10 deg / +-20 mm.

Each scan is written in the format ``reconstruct laser`` reads (docs/formats.md, LASER.json sheet
kind) with the calibration from this renderer's own geometry, plus ``truth.json`` (the true
``T_view0_from_view`` in view 0's platform frame as docs/reconstruct.md defines it) and
``truth_height.tiff``.  Then ``fusedge reconstruct laser SCAN --calib SCAN/laser.json --out
SCAN/rec`` (defaults) runs on it, and per view the rotation / translation error against the truth
(target 0.05 deg / 0.1 mm), the verdicts, the surface RMS against the true height map (flat faces
1 mm and more from a step: target 0.05 mm; and every face, chamfers and the ramp included), the
top face covered (99 %) and the **silently wrong** count (exit 0, verdict ok, beyond a bound) are
reported.  A refused scan (exit 3) is reconstructed again with the rim check's tolerances 0 to
find out how far off its views really were.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import tifffile
from scipy import ndimage, special

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_line  # noqa: E402  (benchmarks/_machine.py)

REPO = Path(__file__).resolve().parent.parent
FUSEDGE = REPO / ".venv" / "bin" / "fusedge"
ROT_TOL_DEG, TR_TOL_MM, RMS_TOL_MM, COVER_TOL = 0.05, 0.1, 0.05, 0.99


# ---------------------------------------------------------------------------------------------
# Parts: height fields in the part frame (mm), z up, 0 = the platform.
# ---------------------------------------------------------------------------------------------

def _in_convex(xy: np.ndarray, poly) -> np.ndarray:
    """Inside a convex polygon given anticlockwise: every edge's cross product >= 0."""
    poly = np.asarray(poly, dtype=np.float64)
    ok = np.ones(len(xy), dtype=bool)
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        ok &= (b[0] - a[0]) * (xy[:, 1] - a[1]) - (b[1] - a[1]) * (xy[:, 0] - a[0]) >= 0
    return ok


@dataclass
class ShinyFace:
    """A polished planar face of the part: a point, its outward normal (part frame) and whether a
    point Q (part frame, on the plane) lies on it."""

    point: np.ndarray
    normal: np.ndarray
    contains: object
    reflectance: float = 1.0
    roughness_rad: float = 0.004


@dataclass
class Part:
    name: str
    length_mm: float
    width_mm: float
    top_mm: float          # the main top face's height
    hmax_mm: float         # the highest point (a boss may stand above the top face)
    height: object = None  # (N, 2) -> (N,)
    albedo: object = None  # (N, 3) part-frame points -> (N,)
    shiny: list = field(default_factory=list)
    circle: tuple | None = None  # a round pocket's (centre (2,), radius) in the part frame

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.length_mm / 2, self.width_mm / 2])


def _wood(xy: np.ndarray, seed: float) -> np.ndarray:
    """A wood-like albedo: rings bent by a slow wave, plus fine grain."""
    x, y = xy[:, 0], xy[:, 1]
    ring = np.sin(2 * np.pi * (y + 4.0 * np.sin(x / 23.0 + seed)) / 3.1)
    grain = np.sin(2 * np.pi * (x * 0.9 + 1.7 * np.sin(y / 5.0 + 2 * seed)) / 0.7)
    return 0.78 + 0.12 * ring + 0.05 * grain


def part_pockets(rng: np.random.Generator, dark: float = 1.0) -> Part:
    L, W, H = 118.0 + rng.uniform(-3, 3), 124.0 + rng.uniform(-3, 3), 32.0 + rng.uniform(-2, 2)
    j = lambda a: float(rng.uniform(-a, a))  # noqa: E731
    tri = np.array([[15.0, 72.0], [52.0, 70.0], [30.0, 106.0]]) + [j(3), j(3)]
    rect = np.array([[72.0, 76.0], [104.0, 76.0], [104.0, 100.0], [72.0, 100.0]]) + [j(3), j(3)]
    cc, cr = np.array([36.0 + j(3), 36.0 + j(3)]), 13.0 + j(1)
    notch_x = 84.0 + j(3)
    notch = (notch_x - 11.0, notch_x + 11.0, 15.0)  # x0, x1, depth into the front side (y = 0)
    step = (0.0, 34.0, W - 20.0, W, H - 9.0)          # x0, x1, y0, y1, height: a step down at a back corner
    d_tri, d_rect, d_circ = 6.0, 7.0, 5.0

    def height(xy):
        x, y = xy[:, 0], xy[:, 1]
        inside = (x >= 0) & (x <= L) & (y >= 0) & (y <= W)
        inside &= ~((x > notch[0]) & (x < notch[1]) & (y < notch[2]))
        h = np.where(inside, H, 0.0)
        st = inside & (x >= step[0]) & (x < step[1]) & (y > step[2]) & (y <= step[3])
        h[st] = step[4]
        h[inside & _in_convex(xy, tri)] = H - d_tri
        h[inside & _in_convex(xy, rect)] = H - d_rect
        h[inside & (np.hypot(x - cc[0], y - cc[1]) < cr)] = H - d_circ
        return h

    def albedo(p):
        xy = p[:, :2]
        a = _wood(xy, 0.3) * dark
        painted = _in_convex(xy, tri) & (p[:, 2] > 0.5) & (p[:, 2] < H - 0.5)
        a[painted] = 0.22 * dark  # the triangle pocket painted black (walls and floor)
        rect_floor = _in_convex(xy, rect) & (np.abs(p[:, 2] - (H - d_rect)) < 0.05)
        a[rect_floor] = 0.5 * dark  # a metal insert in the rectangle pocket
        return a

    # the back wall (y = W, facing +y) is a polished metal plate
    back = ShinyFace(np.array([0.0, W, 0.0]), np.array([0.0, 1.0, 0.0]),
                     lambda q: (q[:, 0] > step[1]) & (q[:, 0] < L) & (q[:, 2] > 0.0) & (q[:, 2] < H))
    # the rectangle pocket's wall at its low-y side (facing +y, into the pocket) is polished: lit by
    # the sheet, it throws a second line onto the pocket's floor
    wall = ShinyFace(np.array([0.0, rect[0, 1], 0.0]), np.array([0.0, 1.0, 0.0]),
                     lambda q: (q[:, 0] > rect[0, 0]) & (q[:, 0] < rect[1, 0]) & (q[:, 2] > H - d_rect) & (q[:, 2] < H),
                     reflectance=1.0, roughness_rad=0.003)
    return Part("pockets", L, W, H, H, height, albedo, [back, wall], circle=(cc, cr))


def part_boss(rng: np.random.Generator, dark: float = 1.0, boss: bool = True) -> Part:
    L, W, H = 110.0 + rng.uniform(-3, 3), 96.0 + rng.uniform(-3, 3), 28.0 + rng.uniform(-2, 2)
    j = lambda a: float(rng.uniform(-a, a))  # noqa: E731
    ch = 4.0                               # 45 degree chamfer on the top edges
    ramp_x0, ramp_deg = L - 34.0 + j(2), 18.0 + j(2)
    boss_c, boss_r, boss_h = np.array([34.0 + j(3), 52.0 + j(3)]), 11.0 + j(1), 9.0
    pocket = (52.0 + j(2), 78.0 + j(2), 14.0 + j(2), 34.0 + j(2), 6.0)  # x0, x1, y0, y1, depth
    t = np.tan(np.radians(ramp_deg))

    def height(xy):
        x, y = xy[:, 0], xy[:, 1]
        inside = (x >= 0) & (x <= L) & (y >= 0) & (y <= W)
        e = np.minimum(np.minimum(x, L - x), np.minimum(y, W - y))
        h = H - np.clip(ch - e, 0.0, None)                      # chamfers
        h = np.minimum(h, H - np.clip(x - ramp_x0, 0.0, None) * t)  # the slanted face
        pk = (x > pocket[0]) & (x < pocket[1]) & (y > pocket[2]) & (y < pocket[3])
        h = np.where(pk, H - pocket[4], h)
        if boss:
            h = np.where(np.hypot(x - boss_c[0], y - boss_c[1]) < boss_r, H + boss_h, h)
        return np.where(inside, h, 0.0)

    def albedo(p):
        a = _wood(p[:, :2], 1.1) * 0.8 * dark  # a darker, machined-plastic look with the same grain
        x = p[:, 0]
        a[x > ramp_x0] = 0.45 * dark
        return a

    def on_ramp(q):
        return (q[:, 0] > ramp_x0 + 0.5) & (q[:, 0] < L - 0.5) & (q[:, 1] > ch) & (q[:, 1] < W - ch)

    nr = np.array([np.sin(np.radians(ramp_deg)), 0.0, np.cos(np.radians(ramp_deg))])
    ramp = ShinyFace(np.array([ramp_x0, 0.0, H]), nr, on_ramp, reflectance=1.0, roughness_rad=0.006)
    pwall = ShinyFace(np.array([0.0, pocket[2], 0.0]), np.array([0.0, 1.0, 0.0]),
                      lambda q: (q[:, 0] > pocket[0]) & (q[:, 0] < pocket[1]) & (q[:, 2] > H - pocket[4]) & (q[:, 2] < H))
    if not boss:
        return Part("chamfer", L, W, H, H, height, albedo, [ramp, pwall])
    return Part("boss", L, W, H, H + boss_h, height, albedo, [ramp, pwall])


PARTS = {"pockets": part_pockets, "boss": part_boss,
         "chamfer": lambda rng, dark=1.0: part_boss(rng, dark, boss=False)}  # the boss part less its boss


# ---------------------------------------------------------------------------------------------
# Camera and laser (world frame W: platform z = 0, z up)
# ---------------------------------------------------------------------------------------------

def _rz(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_axis(axis: np.ndarray, ang: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


@dataclass
class Camera:
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray   # X_cam = R X_w + t
    t: np.ndarray
    size: tuple

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t


def make_camera(distance_mm=540.0, tilt_deg=24.0, roll_deg=1.2, offset_x_mm=25.0, field_mm=240.0,
                dist=(-0.11, 0.06, 0.0007, -0.0009, -0.01), size=(640, 480)) -> Camera:
    a = np.radians(tilt_deg)
    C = np.array([offset_x_mm, -distance_mm * np.sin(a), distance_mm * np.cos(a)])
    target = np.array([3.0, 4.0, 0.0])
    zc = (target - C) / np.linalg.norm(target - C)
    xc = np.array([1.0, 0.0, 0.0]) - zc[0] * zc
    xc /= np.linalg.norm(xc)
    xc = _rot_axis(zc, np.radians(roll_deg)) @ xc
    yc = np.cross(zc, xc)
    R = np.vstack([xc, yc, zc])
    w, h = size
    f = w * distance_mm / field_mm
    K = np.array([[f, 0.0, (w - 1) / 2 + 4.1], [0.0, f * 1.0007, (h - 1) / 2 - 3.3], [0.0, 0.0, 1.0]])
    return Camera(K, np.asarray(dist, float), R, -R @ C, tuple(size))


def _distort(x, y, d):
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return (x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def pixel_rays(cam: Camera, ss: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """World ray directions (N, 3) of the ss x ss samples of every pixel, row-major on the
    supersampled grid, and the cos^4 vignetting of each."""
    w, h = cam.size
    off = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(w)[:, None] + off[None, :]).ravel()
    v = (np.arange(h)[:, None] + off[None, :]).ravel()
    uu, vv = np.meshgrid(u, v)
    K = cam.K
    yd = (vv.ravel() - K[1, 2]) / K[1, 1]
    xd = (uu.ravel() - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = xd.copy(), yd.copy()
    for _ in range(8):  # Newton on distort(x, y) = (xd, yd), numerical Jacobian
        fx, fy = _distort(x, y, cam.dist)
        e = 1e-7
        ax, ay = _distort(x + e, y, cam.dist)
        bx, by = _distort(x, y + e, cam.dist)
        j11, j21, j12, j22 = (ax - fx) / e, (ay - fy) / e, (bx - fx) / e, (by - fy) / e
        det = j11 * j22 - j12 * j21
        rx, ry = fx - xd, fy - yd
        x -= (j22 * rx - j12 * ry) / det
        y -= (-j21 * rx + j11 * ry) / det
    fx, fy = _distort(x, y, cam.dist)
    assert float(np.max(np.hypot(fx - xd, fy - yd))) < 1e-12, "undistortion did not converge"
    dc = np.column_stack([x, y, np.ones_like(x)])
    vign = (1.0 / np.linalg.norm(dc, axis=1)) ** 4
    dw = dc @ cam.R  # R^T d
    return dw / np.linalg.norm(dw, axis=1, keepdims=True), vign


@dataclass
class Laser:
    """A fan of light from a point source.  ``mode`` "stage": the source moves along ``travel`` (the
    sheet keeps its orientation); "galvo": the sheet turns about the fan axis through the fixed
    source.  The sheet's 1-sigma thickness is ``sigma0_mm sqrt(1 + ((r - focus_mm) / rayleigh_mm)^2)``
    at distance r from the source."""

    fan: np.ndarray       # unit direction along the fan's middle plane's width (near world x)
    prop: np.ndarray      # unit propagation direction of the fan's centre ray
    source0: np.ndarray
    travel: np.ndarray
    mode: str
    params: np.ndarray    # per frame: stage offset (mm) or galvo angle (rad)
    sigma0_mm: float
    focus_mm: float
    rayleigh_mm: float
    fan_half_deg: float = 30.0

    def plane(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(unit normal, source) of frame k's sheet in W."""
        n0 = np.cross(self.fan, self.prop)
        n0 /= np.linalg.norm(n0)
        if self.mode == "stage":
            return n0, self.source0 + self.params[k] * self.travel
        R = _rot_axis(self.fan, self.params[k])
        return R @ n0, self.source0

    def sigma(self, r):
        return self.sigma0_mm * np.sqrt(1.0 + ((r - self.focus_mm) / self.rayleigh_mm) ** 2)

    def fan_profile(self, D: np.ndarray) -> np.ndarray:
        """Relative irradiance along the fan (Powell lens: flat with soft ends) of the directions D
        (N, 3) from the source, per unit length at distance 1."""
        ang = np.degrees(np.arctan2(D @ self.fan, np.abs(D @ self.prop) + 1e-12))
        return 1.0 / (1.0 + (ang / self.fan_half_deg) ** 10) * (1.0 - 0.08 * (ang / self.fan_half_deg) ** 2)


def make_laser(n_frames: int, *, mode="stage", elev_deg=57.0, yaw_deg=1.5, source_mm=420.0,
               range_mm=(-108.0, 100.0), sigma0_mm=0.22, focus_mm=400.0, rayleigh_mm=60.0) -> Laser:
    Rz = _rz(yaw_deg)
    e = np.radians(elev_deg)
    prop = Rz @ np.array([0.0, -np.cos(e), -np.sin(e)])
    fan = Rz @ np.array([1.0, 0.0, 0.0])
    if mode == "stage":
        source0 = -prop * source_mm  # frame with offset 0 meets the platform at W's origin
        travel = np.array([0.0, 1.0, 0.0])
        params = np.linspace(range_mm[0], range_mm[1], n_frames)
        return Laser(fan, prop, source0, travel, mode, params, sigma0_mm, focus_mm, rayleigh_mm)
    # galvo: a fixed source above the +y side, the sheet turned about the fan axis through it so
    # that it meets the platform's y axis from range_mm[0] to range_mm[1]
    source0 = np.array([0.0, -8.0, 0.0]) - prop * source_mm
    n0 = np.cross(fan, prop)
    n0 /= np.linalg.norm(n0)
    V = np.column_stack([np.zeros(n_frames), np.linspace(range_mm[0], range_mm[1], n_frames),
                         np.zeros(n_frames)]) - source0
    angs = np.arctan2(V @ n0, V @ prop)  # n(a) = cos a n0 - sin a prop contains V
    las = Laser(fan, prop, source0, np.zeros(3), "galvo", angs, sigma0_mm, focus_mm, rayleigh_mm)
    n, S = las.plane(0)
    assert abs(n @ (V[0] + source0 - S)) < 1e-6
    return las


# ---------------------------------------------------------------------------------------------
# Ray casting into a placed part
# ---------------------------------------------------------------------------------------------

class Placed:
    """The part placed on the platform by ``T_w_part`` (4 x 4)."""

    def __init__(self, part: Part, T_w_part: np.ndarray):
        self.part, self.T = part, T_w_part
        self.Ti = np.linalg.inv(T_w_part)
        c = np.array([[0, 0], [part.length_mm, 0], [part.length_mm, part.width_mm], [0, part.width_mm]], float)
        cw = c @ T_w_part[:2, :2].T + T_w_part[:2, 3]
        self.lo, self.hi = cw.min(0) - 0.5, cw.max(0) + 0.5

    def _upper_raster(self, g: float = 0.2):
        """An upper bound of the height on a raster of ``g`` mm cells: the maximum of the 3 x 3
        samples around each cell (a wall or a slope inside a cell stays below it)."""
        if getattr(self, "_up", None) is None:
            xs = np.arange(self.lo[0] - 1, self.hi[0] + 1, g)
            ys = np.arange(self.lo[1] - 1, self.hi[1] + 1, g)
            gx, gy = np.meshgrid(xs + g / 2, ys + g / 2)
            hgt = self.h(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
            self._up = (ndimage.maximum_filter(hgt, size=3, mode="nearest"), (xs[0], ys[0]), g)
        return self._up

    def to_part(self, P: np.ndarray) -> np.ndarray:
        return P @ self.Ti[:3, :3].T + self.Ti[:3, 3]

    def h(self, xy: np.ndarray) -> np.ndarray:
        out = np.zeros(len(xy))
        near = (xy[:, 0] > self.lo[0]) & (xy[:, 0] < self.hi[0]) & (xy[:, 1] > self.lo[1]) & (xy[:, 1] < self.hi[1])
        if near.any():
            q = xy[near] @ self.Ti[:2, :2].T + self.Ti[:2, 3]
            out[near] = self.part.height(q)
        return out

    def cast(self, O: np.ndarray, D: np.ndarray, dz: float = 0.6, fine_dz: float = 0.01) -> np.ndarray:
        """First hit of the rays O + s D (D pointing down) on the height field: (N, 3).

        The exact march (phase 2) steps ``fine_dz`` in height, not ``dz``: a ray that meets a face
        within one step of the face's edge and passes beyond it (the rims that face away from the
        camera: the part's far side, a pocket's near rim) was missed with 0.6 mm steps, which ate a
        sliver of up to ~0.4 mm (0.2 mm on average) off the top face at every such rim -- a bias
        fixed in the platform frame, along the camera's view (the scan direction), which every view's
        stripe ends shared (ends11: the pocket block's rims 0.1-0.25 mm short on their +y side, the
        registration's (I - R_k) b)."""
        top = self.part.hmax_mm + 0.05
        s0 = (top - O[:, 2]) / D[:, 2]
        s1 = (0.0 - O[:, 2]) / D[:, 2]
        P = O + s1[:, None] * D  # the platform, unless the part is met first
        A, B = O + s0[:, None] * D, P
        lo = np.minimum(A[:, :2], B[:, :2])
        hi = np.maximum(A[:, :2], B[:, :2])
        cand = np.flatnonzero((hi[:, 0] > self.lo[0]) & (lo[:, 0] < self.hi[0])
                              & (hi[:, 1] > self.lo[1]) & (lo[:, 1] < self.hi[1]))
        if cand.size == 0:
            return P
        Oc, Dc = O[cand], D[cand]
        sa, sb = s0[cand], s1[cand]
        ds = dz / np.abs(Dc[:, 2])
        n = int(np.ceil(top / dz)) + 1
        # phase 1: march on a raster bound of the height (>= the height anywhere in its cell), cheap;
        # phase 2: from the last step the bound calls clear, march on the exact height field
        up, (gx0, gy0), g = self._upper_raster()
        start = sa.copy()
        alive = np.arange(len(cand))
        for i in range(1, n + 1):
            s = np.minimum(sa[alive] + i * ds[alive], sb[alive])
            X = Oc[alive] + s[:, None] * Dc[alive]
            ci = np.clip(((X[:, 0] - gx0) / g).astype(np.int64), 0, up.shape[1] - 1)
            ri = np.clip(((X[:, 1] - gy0) / g).astype(np.int64), 0, up.shape[0] - 1)
            maybe = X[:, 2] <= up[ri, ci] + 1e-9
            start[alive[maybe]] = s[maybe] - ds[alive[maybe]]
            alive = alive[~maybe & (s < sb[alive])]
            if alive.size == 0:
                break
        start = np.maximum(start, sa)
        ds = fine_dz / np.abs(Dc[:, 2])
        hit_s = np.full(len(cand), np.nan)
        alive = np.arange(len(cand))
        i = 0
        while alive.size:
            i += 1
            s = np.minimum(start[alive] + i * ds[alive], sb[alive])
            X = Oc[alive] + s[:, None] * Dc[alive]
            under = X[:, 2] <= self.h(X[:, :2]) + 1e-9
            hit_s[alive[under]] = s[under]
            alive = alive[~under & (s < sb[alive])]
        got = np.flatnonzero(np.isfinite(hit_s))
        hi_s = hit_s[got]            # under the surface
        lo_s = hi_s - ds[got]        # above it
        lo_s = np.maximum(lo_s, sa[got])
        Og, Dg = Oc[got], Dc[got]
        for _ in range(21):
            m = 0.5 * (lo_s + hi_s)
            X = Og + m[:, None] * Dg
            under = X[:, 2] <= self.h(X[:, :2]) + 1e-9
            hi_s = np.where(under, m, hi_s)
            lo_s = np.where(under, lo_s, m)
        X = Og + hi_s[:, None] * Dg
        P[cand[got]] = X
        return P

    def blocked(self, P: np.ndarray, toward: np.ndarray, step: float = 0.5) -> np.ndarray:
        """(N,) True where the segment from P toward the points ``toward`` passes under the surface
        (laser-side occlusion); only the part below its top can block."""
        D = toward - P
        L = np.linalg.norm(D, axis=1)
        D = D / L[:, None]
        top = self.part.hmax_mm + 0.05
        s_max = np.where(D[:, 2] > 1e-6, (top - P[:, 2]) / np.maximum(D[:, 2], 1e-6), 0.0)
        s_max = np.minimum(s_max, L)
        out = np.zeros(len(P), dtype=bool)
        E = P + s_max[:, None] * D  # the segment's end where it rises above the part
        lo, hi = np.minimum(P[:, :2], E[:, :2]), np.maximum(P[:, :2], E[:, :2])
        alive = np.flatnonzero((s_max > 0.05) & (hi[:, 0] > self.lo[0]) & (lo[:, 0] < self.hi[0])
                               & (hi[:, 1] > self.lo[1]) & (lo[:, 1] < self.hi[1]))
        s = np.full(len(P), 0.05)
        up, (gx0, gy0), g = self._upper_raster()
        while alive.size:
            X = P[alive] + s[alive, None] * D[alive]
            ci = np.clip(((X[:, 0] - gx0) / g).astype(np.int64), 0, up.shape[1] - 1)
            ri = np.clip(((X[:, 1] - gy0) / g).astype(np.int64), 0, up.shape[0] - 1)
            maybe = np.flatnonzero(X[:, 2] < up[ri, ci] - 1e-6)  # above the bound: not under
            under = np.zeros(len(alive), dtype=bool)
            if maybe.size:
                under[maybe] = X[maybe, 2] < self.h(X[maybe, :2]) - 1e-6
            out[alive[under]] = True
            s[alive] += step
            alive = alive[~under & (s[alive] <= s_max[alive])]
        return out

    def march(self, O: np.ndarray, D: np.ndarray, step: float = 0.3, reach: float = 300.0):
        """First hit of rays in any direction (a ray reflected upward by a polished face): the
        points and whether the ray met the surface before leaving the part's height or ``reach``."""
        top = self.part.hmax_mm + 0.05
        hit_s = np.full(len(O), np.nan)
        alive = np.arange(len(O))
        s = 0.0
        while alive.size and s < reach:
            s += step
            X = O[alive] + s * D[alive]
            under = X[:, 2] <= self.h(X[:, :2]) + 1e-9
            hit_s[alive[under]] = s
            alive = alive[~under & ~((X[:, 2] > top) & (D[alive, 2] > 0))]
        got = np.flatnonzero(np.isfinite(hit_s))
        hi, lo = hit_s[got], hit_s[got] - step
        for _ in range(20):
            m = 0.5 * (lo + hi)
            X = O[got] + m[:, None] * D[got]
            under = X[:, 2] <= self.h(X[:, :2]) + 1e-9
            hi, lo = np.where(under, m, hi), np.where(under, lo, m)
        P = O.copy()
        P[got] = O[got] + hi[:, None] * D[got]
        ok = np.zeros(len(O), dtype=bool)
        ok[got] = True
        return P, ok

    def normals(self, P: np.ndarray, eps: float = 0.002) -> np.ndarray:
        """Surface normals: of the height field's gradient, or horizontal (toward the lower side)
        where P sits at a wall.  (``eps`` was 0.04 mm: every hit within 0.04 mm of a face's edge
        took the wall's normal, a dark or dim strip along every rim; the hits are exact to ~1e-6 mm.)"""
        xy = P[:, :2]
        ex, ey = np.array([eps, 0.0]), np.array([0.0, eps])
        gx = (self.h(xy + ex) - self.h(xy - ex)) / (2 * eps)
        gy = (self.h(xy + ey) - self.h(xy - ey)) / (2 * eps)
        n = np.column_stack([-gx, -gy, np.ones(len(P))])
        wall = np.hypot(gx, gy) > 20.0
        n[wall, 2] = 0.0
        return n / np.linalg.norm(n, axis=1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------

@dataclass
class Look:
    peak: float = 200.0          # DN of an unblurred top-face stripe core of mean albedo
    speckle: float = 0.15        # speckle contrast (std / mean)
    speckle_px: float = 2.2      # speckle grain (px)
    ghost: float = 0.5           # reflectance of the polished face (0: none)
    defocus_px: float = 0.9      # camera defocus pillbox radius
    psf_sigma_px: float = 0.45
    ambient: float = 18.0        # DN on a mean-albedo face
    flicker: float = 0.03
    dark: float = 1.0            # albedo scale (a darker surface)
    e_per_dn: float = 18.0
    read_dn: float = 1.6
    prnu: float = 0.01
    bits: int = 8


@dataclass
class Scene:
    name: str
    part: str
    seed: int
    frames: int = 200
    place_deg: float = 8.0
    place_mm: float = 15.0
    laser: dict = field(default_factory=dict)
    camera: dict = field(default_factory=dict)
    look: Look = field(default_factory=Look)
    draw_seed: int | None = None  # the part's and the placements' draws (default: ``seed``): a control scene

    @property
    def rng_seed(self) -> int:
        return 10_000 + (self.seed if self.draw_seed is None else self.draw_seed)


def _psf_kernel(radius: float, sigma: float) -> np.ndarray:
    r = int(np.ceil(radius + 3 * sigma)) + 1
    g = np.arange(-r, r + 1)
    sub = (np.arange(8) + 0.5) / 8 - 0.5  # supersampled pillbox
    X, Y = np.meshgrid(g, g)
    disk = np.zeros(X.shape)
    for a in sub:
        for b in sub:
            disk += (np.hypot(X + a, Y + b) <= max(radius, 1e-6)).astype(float)
    if radius < 0.3:
        disk = np.zeros(X.shape)
        disk[r, r] = 1.0
    disk /= disk.sum()
    k = cv2.GaussianBlur(disk, (0, 0), sigma) if sigma > 0 else disk
    return (k / k.sum()).astype(np.float32)


def speckle_bank(rng, shape, contrast: float, grain_px: float, n: int = 8, pad: int = 48) -> list:
    """Gamma-distributed (mean 1, std ``contrast``) speckle patterns with a circular pupil's
    coherent correlation: the intensity of filtered complex white noise (exponential), mapped to
    the gamma law of shape 1 / contrast^2 through its quantiles (Wilson-Hilferty)."""
    H, W = shape[0] + pad, shape[1] + pad
    fy = np.fft.fftfreq(H)[:, None]
    fx = np.fft.fftfreq(W)[None, :]
    pupil = np.hypot(fx, fy) <= 1.0 / (2.0 * grain_px)
    k = 1.0 / max(contrast, 1e-3) ** 2
    out = []
    for _ in range(n):
        f = np.fft.ifft2(np.fft.fft2(rng.normal(size=(H, W)) + 1j * rng.normal(size=(H, W))) * pupil)
        inten = np.abs(f) ** 2
        inten /= inten.mean()
        z = special.ndtri(np.clip(1.0 - np.exp(-inten), 1e-12, 1 - 1e-12))  # exponential -> normal quantile
        g = np.clip(1.0 - 1.0 / (9 * k) + z * np.sqrt(1.0 / (9 * k)), 0.0, None) ** 3  # gamma(k) / k
        out.append((g / g.mean()).astype(np.float32))
    return out


class ViewRenderer:
    """Everything of one view that does not change between frames, then ``frame(k)``."""

    def __init__(self, scene: Scene, part: Part, placed: Placed, cam: Camera, rays, las: Laser, rng,
                 speckles=None, prnu=None):
        self.sc, self.part, self.pl, self.cam, self.las, self.rng = scene, part, placed, cam, las, rng
        D, self.vign = rays
        w, h = cam.size
        self.ss = 2
        C = cam.centre
        O = np.broadcast_to(C, D.shape)
        P = placed.cast(O, D)
        self.P = P
        s_ = self.ss
        rr, cc = np.divmod(np.arange(len(P)), w * s_)
        self.pix = (rr // s_) * w + cc // s_  # the pixel of every sample
        n = placed.normals(P)
        Pp = placed.to_part(P)
        on_part = (placed.h(P[:, :2]) > 0.01) | (P[:, 2] > 0.01)
        # the platform: dark anodised plate with blotches
        self.alb = (0.32 + 0.05 * np.sin(P[:, 0] / 7.0) * np.sin(P[:, 1] / 11.0)) * scene.look.dark
        self.alb[on_part] = part.albedo(Pp[on_part])
        # where each sample is lit from: its own sheet's source
        q, S = self._sheet_coord(P)
        self.q = q
        Ls = S - P
        r = np.linalg.norm(Ls, axis=1)
        Ld = Ls / r[:, None]
        cos_i = np.einsum("ij,ij->i", n, Ld)
        lit = cos_i > 0.02
        lit[lit] &= ~placed.blocked(P[lit], S[lit])
        amp = self.alb * np.clip(cos_i, 0, None) * las.fan_profile(-Ld) / r * self.vign
        self.sig = las.sigma(r)
        sel = np.flatnonzero(lit & (amp > 0))
        self._direct = self._index(sel, q[sel], amp[sel], self.sig[sel], P[sel])
        # each polished face: the sheet it reflects onto what the camera sees, and the stripes the
        # camera sees in it (its mirror image of the scene)
        self._ghosts = []
        if scene.look.ghost > 0:
            for face in part.shiny:
                for g in (self._ghost_setup(face, P, n, scene.look.ghost),
                          self._mirror_setup(face, P, D, scene.look.ghost)):
                    if g is not None:
                        self._ghosts.append(g)
        # ambient: a window on the -x side, diffuse from above
        l_amb = np.array([-0.5, -0.2, 0.85])
        l_amb /= np.linalg.norm(l_amb)
        shade = 0.55 + 0.45 * np.clip(n @ l_amb, 0, None)
        grad = 1.0 + 0.25 * (P[:, 0] / 120.0)
        amb2 = scene.look.ambient * self.alb / 0.78 * shade * grad
        self.ambient = self._down(amb2)
        self.vign1 = self._down(self.vign)
        self.kernel = _psf_kernel(scene.look.defocus_px, scene.look.psf_sigma_px)
        self.speckles, self._prnu = speckles, (1.0 if prnu is None else prnu)
        top = sel[np.abs(P[sel, 2] - part.top_mm) < 0.05] if sel.size else sel
        self.amp_ref = float(np.median(amp[top] / (self.sig[top] * np.sqrt(2 * np.pi)))) if top.size else 1.0

    def _sheet_coord(self, P):
        """Per point: the sheet coordinate (stage offset or galvo angle) of the sheet through it,
        and that sheet's source."""
        las = self.las
        n0 = np.cross(las.fan, las.prop)
        n0 /= np.linalg.norm(n0)
        if las.mode == "stage":
            # n0 . (P - S0 - t travel) = 0
            t = ((P - las.source0) @ n0) / (las.travel @ n0)
            return t, las.source0 + t[:, None] * las.travel
        V = P - las.source0
        # the rotation about fan taking n0 to n(a): n(a) = cos a n0 + sin a (fan x n0)
        # n(a) = R(fan, a) n0 = cos a n0 + sin a (fan x n0) = cos a n0 - sin a prop; n(a) . V = 0
        a = np.arctan2(V @ n0, V @ las.prop)
        return a, np.broadcast_to(las.source0, P.shape)

    def _index(self, idx, q, amp, sig, X):
        """A band of samples sorted by sheet coordinate: the image sample ``idx`` receives
        ``amp`` times the sheet's profile (width ``sig``) at the point ``X``."""
        o = np.argsort(q)
        return {"idx": idx[o], "q": q[o], "amp": amp[o], "sig": sig[o], "X": X[o]}

    def _mirror_setup(self, face: ShinyFace, P, D, refl):
        """The camera sees, in the polished face, the mirror image of the scene: each sample on the
        face takes the light of the point its reflected ray meets."""
        T = self.pl.T
        q0 = T[:3, :3] @ face.point + T[:3, 3]
        nf = T[:3, :3] @ face.normal
        on = np.abs((P - q0) @ nf) < 0.02
        cand = np.flatnonzero(on)
        if cand.size:
            cand = cand[face.contains(self.pl.to_part(P[cand]))]
        if cand.size == 0:
            return None
        Dc = D[cand]
        D2 = Dc - 2.0 * (Dc @ nf)[:, None] * nf
        P2, hit = self.pl.march(P[cand] + 0.02 * nf, D2)
        cand, P2 = cand[hit], P2[hit]
        if cand.size == 0:
            return None
        n2 = self.pl.normals(P2)
        on_part = (self.pl.h(P2[:, :2]) > 0.01) | (P2[:, 2] > 0.01)
        alb = (0.32 + 0.05 * np.sin(P2[:, 0] / 7.0) * np.sin(P2[:, 1] / 11.0)) * self.sc.look.dark
        if on_part.any():
            alb[on_part] = self.part.albedo(self.pl.to_part(P2[on_part]))
        q2, S2 = self._sheet_coord(P2)
        Ls = S2 - P2
        r = np.linalg.norm(Ls, axis=1)
        Ld = Ls / r[:, None]
        cos_i = np.einsum("ij,ij->i", n2, Ld)
        lit = cos_i > 0.02
        lit[lit] &= ~self.pl.blocked(P2[lit], S2[lit])
        k = np.flatnonzero(lit)
        if k.size == 0:
            return None
        amp = (refl * face.reflectance * alb[k] * cos_i[k] * self.las.fan_profile(-Ld[k]) / r[k]
               * self.vign[cand[k]])
        return self._index(cand[k], q2[k], amp, self.las.sigma(r[k]), P2[k])

    def _ghost_setup(self, face: ShinyFace, P, n, refl):
        T = self.pl.T
        q0 = T[:3, :3] @ face.point + T[:3, 3]
        nf = T[:3, :3] @ face.normal
        front = (P - q0) @ nf > 0.05
        cand = np.flatnonzero(front & (np.linalg.norm(P[:, :2] - q0[:2], axis=1) < 200))
        if cand.size == 0:
            return None
        Pc = P[cand]
        Pm = Pc - 2.0 * ((Pc - q0) @ nf)[:, None] * nf  # the mirror image of P
        qm, Sm = self._sheet_coord(Pm)
        Sv = Sm - 2.0 * ((Sm - q0) @ nf)[:, None] * nf  # its source's mirror image: the virtual source
        dv = Pc - Sv
        lam = ((q0 - Sv) @ nf) / (dv @ nf)
        Q = Sv + lam[:, None] * dv
        ok = (lam > 0) & (lam < 1) & face.contains(self.pl.to_part(Q))
        ok &= (Sm - Q) @ nf > 0  # the face's lit side
        to_q = Q - Pc
        dq = np.linalg.norm(to_q, axis=1)
        cos_p = np.einsum("ij,ij->i", n[cand], to_q / np.maximum(dq, 1e-9)[:, None])
        ok &= cos_p > 0.02
        if not ok.any():
            return None
        k = np.flatnonzero(ok)
        ok[k] &= ~self.pl.blocked(Pc[k], Q[k] + 0.05 * nf)  # the reflected light must reach P
        ok[k] &= ~self.pl.blocked(Q[k] + 0.05 * nf, Sm[k])  # and the laser the face
        k = np.flatnonzero(ok)
        if k.size == 0:
            return None
        r = np.linalg.norm(Pc[k] - Sv[k], axis=1)
        rq = np.linalg.norm(Q[k] - Sm[k], axis=1)
        sig = np.sqrt(self.las.sigma(rq) ** 2 + (face.roughness_rad * dq[k]) ** 2)
        Ld = (Sm[k] - Q[k]) / rq[:, None]
        amp = (refl * face.reflectance * self.alb[cand[k]] * cos_p[k] * self.las.fan_profile(-Ld) / r
               * self.vign[cand[k]])
        return self._index(cand[k], qm[k], amp, sig, Pm[k])

    def _down(self, a2):
        w, h = self.cam.size
        s = self.ss
        return a2.reshape(h, s, w, s).mean(axis=(1, 3))

    def _accumulate(self, buf, band, k):
        las = self.las
        n_k, S_k = las.plane(k)
        c = las.params[k]
        sig_max = float(band["sig"].max()) if band["sig"].size else 1.0
        if las.mode == "stage":
            m = 6.0 * sig_max / abs(las.travel @ n_k)
        else:
            m = 6.0 * sig_max / 150.0  # radians at >= 150 mm from the source
        lo, hi = np.searchsorted(band["q"], [c - m, c + m])
        if hi <= lo:
            return
        idx = band["idx"][lo:hi]
        d = (band["X"][lo:hi] - S_k) @ n_k
        s = band["sig"][lo:hi]
        val = band["amp"][lo:hi] * np.exp(-0.5 * (d / s) ** 2) / (s * np.sqrt(2 * np.pi))
        buf += np.bincount(self.pix[idx], weights=val, minlength=len(buf))

    def frame(self, k: int) -> np.ndarray:
        lk = self.sc.look
        w, h = self.cam.size
        buf = np.zeros(w * h)
        self._accumulate(buf, self._direct, k)
        for g in self._ghosts:
            self._accumulate(buf, g, k)
        laser = buf.reshape(h, w) * (lk.peak / self.amp_ref / self.ss ** 2)
        laser = cv2.filter2D(laser.astype(np.float32), -1, self.kernel, borderType=cv2.BORDER_REPLICATE)
        if self.speckles is not None:
            sp = self.speckles[int(self.rng.integers(len(self.speckles)))]
            oy, ox = (int(v) for v in self.rng.integers(0, 48, size=2))
            laser = laser * sp[oy:oy + h, ox:ox + w]
        amb = self.ambient * self.vign1 * (1.0 + lk.flicker * np.sin(2 * np.pi * 0.37 * k + 0.4))
        dn = (laser + amb) * self._prnu
        scale = 16.0 if lk.bits == 12 else 1.0
        # shot noise (Gaussian with the Poisson variance: >= 10 electrons everywhere) and read noise
        sd = np.sqrt(np.clip(dn, 0, None) / lk.e_per_dn + lk.read_dn ** 2)
        out = (dn + sd * self.rng.standard_normal(size=dn.shape, dtype=np.float32)) * scale
        top = 4095 if lk.bits == 12 else 255
        img = np.clip(np.floor(out + 0.5), 0, top)
        return img.astype(np.uint16 if lk.bits == 12 else np.uint8)


def platform_frame_from_world(cam: Camera) -> np.ndarray:
    """T_platform_from_world, the platform frame as docs/reconstruct.md defines it: origin where
    the optical axis meets the platform, z the platform normal toward the camera, x the camera's x
    axis projected onto the platform."""
    C = cam.centre
    zc = cam.R[2]
    s = -C[2] / zc[2]
    origin = C + s * zc
    ez = np.array([0.0, 0.0, 1.0])
    ex = cam.R[0] - (cam.R[0] @ ez) * ez
    ex /= np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    Rpw = np.vstack([ex, ey, ez])
    T = np.eye(4)
    T[:3, :3] = Rpw
    T[:3, 3] = -Rpw @ origin
    return T


def _placements(part: Part, scene: Scene, rng) -> list:
    out = []
    for nom in (0.0, 90.0, 180.0, 270.0):
        a = nom + float(rng.uniform(-scene.place_deg, scene.place_deg))
        shift = np.r_[rng.uniform(-scene.place_mm, scene.place_mm, size=2), 0.0]
        T = np.eye(4)
        T[:3, :3] = _rz(a)
        T[:3, 3] = shift - _rz(a) @ np.r_[part.centre, 0.0]
        out.append((nom, T))
    return out


def _write_png(path: Path, img: np.ndarray) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"{tmp}: could not write")
    os.replace(tmp, path)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def render_scan(scene: Scene, out: Path) -> dict:
    """Render the scan into ``out`` (view0..3, laser.json, truth.json, truth_height.tiff)."""
    rng = np.random.default_rng(scene.rng_seed)
    part = PARTS[scene.part](rng, scene.look.dark)
    cam = make_camera(**scene.camera)
    las = make_laser(scene.frames, **scene.laser)
    rays = pixel_rays(cam)
    T_pw = platform_frame_from_world(cam)
    poses = _placements(part, scene, rng)
    w, h = cam.size
    prnu = (1.0 + scene.look.prnu * rng.normal(size=(h, w))).astype(np.float32)
    lk = scene.look
    speckles = speckle_bank(rng, (h, w), lk.speckle, lk.speckle_px) if lk.speckle > 0 else None
    views = []
    t0 = time.perf_counter()
    for iv, (nom, T) in enumerate(poses):
        folder = f"view{iv}"
        (out / folder).mkdir(parents=True, exist_ok=True)
        vr = ViewRenderer(scene, part, Placed(part, T), cam, rays, las, rng, speckles, prnu)
        if iv == 0:
            amp_ref = vr.amp_ref  # one laser power for the scan: view 0's top-face stripe sets it
        vr.amp_ref = amp_ref
        frames = []
        for k in range(scene.frames):
            name = f"img_{k:04d}.png"
            _write_png(out / folder / name, vr.frame(k))
            n_w, S = las.plane(k)
            n_c = cam.R @ n_w
            d_c = float(n_w @ S) + float(n_c @ cam.t)
            frames.append({"file": name, "laser_plane_cam": [*n_c.tolist(), d_c]})
        views.append({"folder": folder, "nominal_rotation_deg": nom, "frames": frames})
    n_p = cam.R @ np.array([0.0, 0.0, 1.0])
    laser_json = {"image_size": list(cam.size), "K": cam.K.tolist(), "dist": cam.dist.tolist(),
                  "platform_plane_cam": [*n_p.tolist(), float(n_p @ cam.t)], "views": views}
    _write_text(out / "laser.json", json.dumps(laser_json, indent=1) + "\n")
    T_p_part = [T_pw @ T for _, T in poses]
    truth = {
        "schema_version": 1, "renderer": "benchmarks/laser_independent.py", "scene": scene.name,
        "part": part.name, "seed": scene.seed,
        "part_mm": {"length_mm": part.length_mm, "width_mm": part.width_mm, "top_mm": part.top_mm,
                    "hmax_mm": part.hmax_mm},
        "views": [{"folder": v["folder"], "T_platform_from_part": Tp.tolist(),
                   "T_view0_from_view": (T_p_part[0] @ np.linalg.inv(Tp)).tolist()}
                  for v, Tp in zip(views, T_p_part)],
        "T_platform_from_world": T_pw.tolist(),
        "camera": {"K": cam.K.tolist(), "dist": cam.dist.tolist(), "R": cam.R.tolist(), "t": cam.t.tolist()},
        "laser": {"mode": las.mode, "fan": las.fan.tolist(), "prop": las.prop.tolist(),
                  "sigma0_mm": las.sigma0_mm, "focus_mm": las.focus_mm, "rayleigh_mm": las.rayleigh_mm},
        "placements": [{"nominal_deg": nom, "T_world_from_part": T.tolist()} for nom, T in poses],
        "render_s": time.perf_counter() - t0,
    }
    hm, origin = truth_height(part, T_p_part[0], pitch=0.5)
    tmp = out / "truth_height.tmp.tiff"
    tifffile.imwrite(tmp, hm.astype(np.float32))
    os.replace(tmp, out / "truth_height.tiff")
    truth["truth_height"] = {"file": "truth_height.tiff", "origin_xy_mm": origin, "pitch_mm": 0.5,
                             "cell": "north-up: (row r, col c) at (x0 + c pitch, y0 - r pitch), view 0's platform frame"}
    _write_text(out / "truth.json", json.dumps(truth, indent=1) + "\n")
    return truth


def truth_height(part: Part, T_p_part: np.ndarray, *, pitch: float, gx=None, gy=None):
    """The true height on a grid of view 0's platform frame (cell centres gx, gy; or a grid
    around the part)."""
    if gx is None:
        c = np.array([[0, 0], [part.length_mm, 0], [part.length_mm, part.width_mm], [0, part.width_mm]], float)
        cw = c @ T_p_part[:2, :2].T + T_p_part[:2, 3]
        lo, hi = np.floor(cw.min(0) - 5), np.ceil(cw.max(0) + 5)
        xs = np.arange(lo[0], hi[0] + 1e-9, pitch)
        ys = np.arange(hi[1], lo[1] - 1e-9, -pitch)
        gx, gy = np.meshgrid(xs, ys)
        origin = [float(xs[0]), float(ys[0])]
    else:
        origin = None
    Ti = np.linalg.inv(T_p_part)
    xy = np.column_stack([gx.ravel(), gy.ravel()]) @ Ti[:2, :2].T + Ti[:2, 3]
    return part.height(xy).reshape(gx.shape), origin


# ---------------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------------

SCENES = [
    Scene("pockets, no reflection", "pockets", 1, look=Look(ghost=0.0)),
    Scene("boss, no reflection", "boss", 2, look=Look(ghost=0.0)),
    Scene("pockets, reflection as bright as the stripe", "pockets", 3, look=Look(ghost=1.6)),
    Scene("boss, speckle 20 %, no reflection", "boss", 4, look=Look(ghost=0.0, speckle=0.20)),
    # controls: scene 1's part and placements with one thing changed
    Scene("control: scene 1 with a thin sheet (sigma 0.05 mm, no defocus)", "pockets", 101, draw_seed=1,
          laser=dict(sigma0_mm=0.05, rayleigh_mm=5000.0), look=Look(ghost=0.0)),
    Scene("control: scene 1 with 260 frames (scan step 0.80 mm)", "pockets", 102, draw_seed=1, frames=260,
          look=Look(ghost=0.0)),
    Scene("control: scene 1 with the stripes along the platform's x (laser yaw 0, camera roll 0, no x offset)",
          "pockets", 103, draw_seed=1, laser=dict(yaw_deg=0.0), camera=dict(roll_deg=0.0, offset_x_mm=0.0),
          look=Look(ghost=0.0)),
    Scene("control: scene 1's part placed within +-3 deg / +-5 mm (the sim's placement)", "pockets", 104,
          draw_seed=1, place_deg=3.0, place_mm=5.0, look=Look(ghost=0.0)),
    Scene("chamfer, defaults (the boss part less its boss)", "chamfer", 15),
    Scene("pockets, speckle 25 %, coarse grain 3.5 px", "pockets", 5, look=Look(speckle=0.25, speckle_px=3.5)),
    Scene("chamfer, galvo sweep", "chamfer", 6, laser=dict(mode="galvo")),
    Scene("pockets, galvo sweep, yaw 4 deg", "pockets", 7, laser=dict(mode="galvo", yaw_deg=4.0)),
    Scene("pockets, saturated cores (peak 480), 12-bit", "pockets", 8, look=Look(peak=480.0 * 1.0, bits=12)),
    Scene("chamfer, defocused camera (pillbox 2 px) and thick sheet", "chamfer", 9,
          laser=dict(sigma0_mm=0.35, rayleigh_mm=40.0), look=Look(defocus_px=2.0)),
    Scene("pockets, dark surface, ambient 40 DN, noise 3 DN", "pockets", 10,
          look=Look(dark=0.45, ambient=40.0, read_dn=3.0, peak=160.0)),
    Scene("chamfer, strong distortion k1 -0.22, 150 frames", "chamfer", 11, frames=150,
          camera=dict(dist=(-0.22, 0.10, 0.0012, -0.0015, -0.02))),
    Scene("pockets, placement +-12 deg / +-20 mm, 250 frames", "pockets", 12, frames=250, place_deg=12.0,
          place_mm=20.0),
    Scene("chamfer, dim stripe (peak 90), speckle 20 %", "chamfer", 13, look=Look(peak=90.0, speckle=0.20)),
    Scene("pockets, 120 frames, sheet focus off the part", "pockets", 14, frames=120,
          laser=dict(focus_mm=300.0, rayleigh_mm=45.0)),
]


# ---------------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------------

def pose_error(T, T_true, at) -> tuple[float, float]:
    E = np.linalg.inv(T_true) @ T
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    c = np.asarray(at, dtype=float)
    return float(ang), float(np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c))


#: A refused scan's poses: ``reconstruct_laser_files`` with the rim check's and the registration
#: residual's tolerances 0 and the height map's median-residual refusal off (for the benchmark's
#: diagnosis only: the result of such a run is not trustworthy, which is why it was refused).
_NO_REFUSAL = """
import sys
import fusedge.reconstruct.laser.pipeline as pl
from fusedge.jobs.laser import reconstruct_laser_files
pl.MAX_MEDIAN_RESIDUAL_MM = float("inf")
reconstruct_laser_files(sys.argv[1], sys.argv[1] + "/laser.json", sys.argv[2], max_rotation_error_deg=0,
                        max_translation_error_mm=0, max_registration_rms_mm=0)
"""


def run_pipeline(d: Path, out: Path, extra=()) -> tuple[int, str, float]:
    t = time.perf_counter()
    p = subprocess.run(["nice", str(FUSEDGE), "reconstruct", "laser", str(d), "--calib", str(d / "laser.json"),
                        "--out", str(out), *extra], capture_output=True, text=True)
    return p.returncode, (p.stdout + p.stderr).strip(), time.perf_counter() - t


def evaluate(scene: Scene, d: Path) -> dict:
    truth = json.loads((d / "truth.json").read_text())
    rng = np.random.default_rng(scene.rng_seed)
    part = PARTS[scene.part](rng, scene.look.dark)  # the same draws as the rendering
    rc, text, t_rec = run_pipeline(d, d / "rec")
    row = {"scene": scene.name, "seed": scene.seed, "part": scene.part, "rc": rc, "t_rec_s": t_rec,
           "first_line": text.splitlines()[0] if text else "", "render_s": truth.get("render_s")}
    res_dir = d / "rec"
    if rc != 0:
        row["message"] = text[-600:]
        if rc != 3:
            return row
        rc2, text2, _ = run_pipeline(d, d / "rec_tol0", ("--max-rotation-error", "0", "--max-translation-error", "0",
                                                         "--max-registration-rms", "0"))
        row["rerun_rc"] = rc2
        res_dir = d / "rec_tol0"
        if rc2 != 0:
            row["rerun_message"] = text2[-400:]
            # the integration's own refusal too: the library call with it off, for the poses only
            p = subprocess.run(["nice", sys.executable, "-c", _NO_REFUSAL, str(d), str(d / "rec_norefusal")],
                               capture_output=True, text=True)
            if p.returncode != 0:
                row["norefusal_message"] = (p.stdout + p.stderr)[-400:]
                return row
            res_dir = d / "rec_norefusal"
        row["poses_from"] = res_dir.name
    res = json.loads((res_dir / "result.json").read_text())
    row["verdict"] = res.get("verdict")
    row["doubtful"] = res.get("doubtful", [])
    views = res["views"]
    regs, vv = [], []
    for k in range(1, len(views)):
        Tp = np.asarray(truth["views"][k]["T_platform_from_part"])
        at = Tp @ np.r_[part.centre, part.top_mm / 2, 1.0]
        regs.append(pose_error(np.asarray(views[k]["T_view0_from_view"]),
                               np.asarray(truth["views"][k]["T_view0_from_view"]), at[:3]))
        vv.append(views[k].get("verdict"))
    row["reg"], row["view_verdicts"] = regs, vv
    row["circle_ends"] = circle_end_check(part, truth, res_dir)
    row["reg_rms_mm"] = [v.get("registration_rms_mm") for v in views[1:]]
    row["stripe_columns"] = [v.get("stripe_columns") for v in views]
    hmi = res["height_map"]
    H = tifffile.imread(res_dir / "height.tiff").astype(np.float64)
    x0, y0 = hmi["origin_xy_mm"]
    p = float(hmi["pitch_mm"])
    gx, gy = np.meshgrid(x0 + p * np.arange(H.shape[1]), y0 - p * np.arange(H.shape[0]))
    ht, _ = truth_height(part, np.asarray(truth["views"][0]["T_platform_from_part"]), pitch=p, gx=gx, gy=gy)
    k = int(round(1.0 / p)) * 2 + 1
    flat = (ndimage.maximum_filter(ht, size=k) == ndimage.minimum_filter(ht, size=k)) & (ht > 0)
    jump = np.zeros(ht.shape, dtype=bool)
    jump[:, 1:] |= np.abs(np.diff(ht, axis=1)) > 1.0
    jump[:, :-1] |= np.abs(np.diff(ht, axis=1)) > 1.0
    jump[1:] |= np.abs(np.diff(ht, axis=0)) > 1.0
    jump[:-1] |= np.abs(np.diff(ht, axis=0)) > 1.0
    smooth = ~ndimage.binary_dilation(jump, iterations=k // 2) & (ht > 0)
    fin = np.isfinite(H)
    e_flat = (H - ht)[flat & fin]
    e_all = (H - ht)[smooth & fin]
    row["height_rms_mm"] = float(np.sqrt(np.mean(e_flat ** 2))) if e_flat.size else float("nan")
    row["height_p99_mm"] = float(np.percentile(np.abs(e_flat), 99)) if e_flat.size else float("nan")
    row["height_rms_all_mm"] = float(np.sqrt(np.mean(e_all ** 2))) if e_all.size else float("nan")
    row["smooth_covered"] = float(fin[smooth].mean()) if smooth.any() else float("nan")
    topm = np.abs(ht - part.top_mm) < 1e-9
    row["coverage"] = float(fin[topm].mean()) if topm.any() else float("nan")
    # heights beyond 1 mm where the truth is the platform or nothing of the part (phantom points)
    off = fin & (ht == 0) & ~ndimage.binary_dilation(ht > 0, iterations=4) & (H > 1.0)
    row["phantom_cells"] = int(off.sum())
    return row


def self_check(scene: Scene, d: Path, frames=range(0, 400, 8)) -> dict:
    """The renderer's own consistency, with OpenCV as the oracle: in each view, the brightest row of
    every column (parabola peak) of every 8th frame, undistorted by ``cv2.undistortPoints`` with the
    written K / dist, intersected with the frame's written laser plane, taken into the platform frame
    and into the part by the true pose: the height minus the part's true height there (median, share
    within 0.05 mm), and the share of points whose height is more than 1 mm off (fallen across a
    rim) at the true pose and with the pose shifted by up to 0.2 mm in x and y (per view, the shift
    with the fewest such points: 0 where the truth and the written calibration agree)."""
    truth = json.loads((d / "truth.json").read_text())
    calib = json.loads((d / "laser.json").read_text())
    rng = np.random.default_rng(scene.rng_seed)
    part = PARTS[scene.part](rng, scene.look.dark)
    K, dist = np.asarray(calib["K"]), np.asarray(calib["dist"])
    cam = make_camera(**scene.camera)
    T_pw = np.asarray(truth["T_platform_from_world"])
    errs, best = [], []
    grid = np.arange(-0.2, 0.201, 0.1)
    for iv, view in enumerate(calib["views"]):
        Ti = np.linalg.inv(np.asarray(truth["views"][iv]["T_platform_from_part"]))
        pts = []
        for k in frames:
            if k >= len(view["frames"]):
                break
            fr = view["frames"][k]
            img = cv2.imread(str(d / view["folder"] / fr["file"]), cv2.IMREAD_UNCHANGED).astype(np.float64)
            r = np.argmax(img, axis=0)
            thr = 60 * (16 if scene.look.bits == 12 else 1)
            cols = np.flatnonzero((img.max(axis=0) > thr) & (r > 0) & (r < img.shape[0] - 1))
            rr = r[cols]
            a, b, c = img[rr - 1, cols], img[rr, cols], img[rr + 1, cols]
            den = a - 2 * b + c
            ok = den < 0
            uv = np.column_stack([cols[ok], rr[ok] + 0.5 * (a[ok] - c[ok]) / den[ok]]).astype(np.float64)
            if len(uv) == 0:
                continue
            x = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist,
                                    criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
            ray = np.column_stack([x, np.ones(len(x))])
            pl = np.asarray(fr["laser_plane_cam"])
            X = ray * (pl[3] / (ray @ pl[:3]))[:, None]
            Xw = (X - cam.t) @ cam.R  # camera -> world (the renderer's camera) -> platform
            pts.append(Xw @ T_pw[:3, :3].T + T_pw[:3, 3])
        P = np.vstack(pts)
        out = np.zeros((len(grid), len(grid)))
        for i, dx in enumerate(grid):
            for j, dy in enumerate(grid):
                Q = (P - [dx, dy, 0.0]) @ Ti[:3, :3].T + Ti[:3, 3]
                hz = part.height(Q[:, :2])
                on = Q[:, 2] > 1.0
                out[i, j] = np.mean(np.abs(Q[on, 2] - hz[on]) > 1.0)
                if dx == 0 and dy == 0:
                    e0 = Q[on, 2] - hz[on]
                    errs.append(e0[np.abs(e0) < 1.0])
                    across0 = out[i, j]
        i, j = np.unravel_index(np.argmin(out), out.shape)
        best.append((float(grid[i]), float(grid[j]), float(across0), float(out[i, j])))
    e = np.concatenate(errs)
    return {"n": int(e.size), "median_mm": float(np.median(e)), "within_0.05": float(np.mean(np.abs(e) < 0.05)),
            "best_shift_mm": [(b[0], b[1]) for b in best], "across_rim_at_truth": [b[2] for b in best],
            "across_rim_at_best": [b[3] for b in best]}


def circle_end_check(part: Part, truth: dict, res_dir: Path) -> list | None:
    """Where the pipeline's own stripe ends put the round pocket, per view at the TRUE pose: the
    view's points (``views/viewK.ply``, its registration undone) on the top face near the pocket,
    per stripe (the stripes run along the platform's x) the end nearest the circle on either side
    (grazing stripes left out), an algebraic circle fit.  Per view: the centre's offset from the true
    centre (platform x, y, mm), the radius's, and the median distance of the ends short of the true
    rim on the circle's +y and -y halves."""
    from fusedge.io.ply import read_ply_xyz  # reading the documented file format only

    if part.circle is None or not (res_dir / "views").is_dir():
        return None
    res = json.loads((res_dir / "result.json").read_text())
    cc, cr = part.circle
    out = []
    for k, v in enumerate(res["views"]):
        p = res_dir / "views" / f"{v['folder']}.ply"
        V = read_ply_xyz(p.read_bytes(), p).xyz
        Ti = np.linalg.inv(np.asarray(v["T_view0_from_view"]))
        P = V @ Ti[:3, :3].T + Ti[:3, 3]
        c = (np.asarray(truth["views"][k]["T_platform_from_part"]) @ np.r_[cc, part.top_mm, 1.0])[:2]
        top = P[np.abs(P[:, 2] - part.top_mm) < 0.5]
        r = np.hypot(top[:, 0] - c[0], top[:, 1] - c[1])
        near = top[(r > cr - 1.0) & (r < cr + 2.0)]
        o = np.argsort(near[:, 1])
        ends = []
        for g in np.split(o, np.flatnonzero(np.diff(near[o, 1]) > 0.4) + 1):
            seg = near[g]
            if abs(float(np.median(seg[:, 1])) - c[1]) > 0.8 * cr:
                continue
            left, right = seg[seg[:, 0] < c[0]], seg[seg[:, 0] > c[0]]
            if len(left):
                ends.append(left[np.argmax(left[:, 0]), :2])
            if len(right):
                ends.append(right[np.argmin(right[:, 0]), :2])
        E = np.asarray(ends)
        if len(E) < 8:
            out.append(None)
            continue
        A = np.column_stack([2 * E, np.ones(len(E))])
        sol = np.linalg.lstsq(A, (E ** 2).sum(1), rcond=None)[0]
        short = np.hypot(E[:, 0] - c[0], E[:, 1] - c[1]) - cr
        up = E[:, 1] > c[1]
        out.append({"n_ends": int(len(E)), "centre_offset_mm": (sol[:2] - c).tolist(),
                    "radius_offset_mm": float(np.sqrt(sol[2] + sol[:2] @ sol[:2]) - cr),
                    "short_plus_y_mm": float(np.median(short[up])), "short_minus_y_mm": float(np.median(short[~up]))})
    return out


def wrong(r) -> bool:
    return (max(a for a, _ in r["reg"]) > ROT_TOL_DEG or max(m for _, m in r["reg"]) > TR_TOL_MM
            or not r["height_rms_mm"] <= RMS_TOL_MM or not r["coverage"] >= COVER_TOL)


def silently_wrong(r) -> bool:
    return r["rc"] == 0 and r.get("verdict") == "ok" and wrong(r)


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------

def report(rows: list, n_scenes: int, checks: dict | None = None) -> str:
    now = datetime.datetime.now(datetime.timezone.utc)
    L = [f"# Laser scans from an independent renderer through `reconstruct laser` -- {now:%Y-%m-%d %H:%M} UTC", "",
         f"machine: {machine_line()}", "",
         "Renderer: `benchmarks/laser_independent.py` (its own part geometry, camera, laser and noise models; "
         "no fusedge code: see its docstring). Each scan: 4 hand-placed views (nominal 0 / 90 / 180 / 270 deg), "
         "640 x 480 px, reconstructed by `fusedge reconstruct laser SCAN --calib SCAN/laser.json --out SCAN/rec` "
         "with the defaults, one process, `nice`. Errors against the renderer's truth: rotation and translation of "
         "views 1-3 (at the part's centre, mid-height), surface RMS on flat faces 1 mm and more from a step "
         "(and, 'all faces', including chamfers, the ramp and the boss top), the main top face covered.", ""]
    if len(rows) < n_scenes:
        L += [f"**{len(rows)} of {n_scenes} scenes** (the rest had not run).", ""]
    L += ["| scene | seed | exit | verdict (views 1-3) | worst view deg / mm | height RMS flat mm | p99 mm | RMS all faces mm "
          "| top covered | phantom cells | reconstruction s | silently wrong |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "reg" not in r:
            L.append(f"| {r['scene']} | {r['seed']} | {r['rc']} | {r.get('first_line', '')[:160]} | | | | | | | "
                     f"{r['t_rec_s']:.0f} | 0 |")
            continue
        a, m = max(x for x, _ in r["reg"]), max(y for _, y in r["reg"])
        ver = "refused" if r["rc"] == 3 else r["verdict"]
        ver += f" ({' / '.join(str(v) for v in r['view_verdicts'])})"
        if r["rc"] == 3:
            ver += (" [poses of the library call with every refusal off]" if r.get("poses_from") == "rec_norefusal"
                    else " [poses of the rerun with tolerances 0]")
        L.append(f"| {r['scene']} | {r['seed']} | {r['rc']} | {ver} | {a:.3f} / {m:.3f} | {r['height_rms_mm']:.3f} | "
                 f"{r['height_p99_mm']:.3f} | {r['height_rms_all_mm']:.3f} | {100 * r['coverage']:.1f} % | "
                 f"{r['phantom_cells']} | {r['t_rec_s']:.0f} | {int(silently_wrong(r))} |")
    acc = [r for r in rows if r["rc"] == 0 and "reg" in r]
    allv = [r for r in rows if "reg" in r]
    L += ["", "Per view (rotation deg / translation mm, verdict):", ""]
    for r in allv:
        L.append(f"* {r['scene']} (seed {r['seed']}): " + ", ".join(
            f"view{i + 1} {a:.3f} / {m:.3f} {v}" for i, ((a, m), v) in enumerate(zip(r["reg"], r["view_verdicts"]))))
    views = [(x, v) for r in acc for x, v in zip(r["reg"], r["view_verdicts"])]
    n_silent_v = sum(v == "ok" and (a > ROT_TOL_DEG or m > TR_TOL_MM) for (a, m), v in views)
    n_ok_right = sum(v == "ok" and a <= ROT_TOL_DEG and m <= TR_TOL_MM for (a, m), v in views)
    n_within = sum(a <= ROT_TOL_DEG and m <= TR_TOL_MM for (a, m), _ in views)
    n_sw = sum(silently_wrong(r) for r in rows)
    refused = [r for r in rows if r["rc"] == 3]
    false_ref = [r for r in refused if "reg" in r and not wrong(r)]
    other = [r for r in rows if r["rc"] not in (0, 3)]
    L += ["", "| target | bound | measured |", "|---|---|---|"]
    if acc:
        L += [f"| views of accepted scans within 0.05 deg / 0.1 mm | all | {n_within} of {len(views)} (worst "
              f"{max(a for (a, _), _ in views):.3f} deg, {max(m for (_, m), _ in views):.3f} mm) |",
              f"| views `ok` and right | all | {n_ok_right} of {len(views)} |",
              f"| surface RMS, flat faces | 0.05 mm | worst {max(r['height_rms_mm'] for r in acc):.3f} mm, median "
              f"{np.median([r['height_rms_mm'] for r in acc]):.3f} mm |",
              f"| surface RMS, all faces (chamfers, ramp, boss) | - | worst {max(r['height_rms_all_mm'] for r in acc):.3f} mm |",
              f"| top face covered | 99 % | worst {100 * min(r['coverage'] for r in acc):.1f} % |"]
    L += [f"| **silently wrong scenes** (exit 0, verdict ok, beyond a bound) | 0 | **{n_sw} of {len(rows)}** |",
          f"| silently wrong views (verdict ok, beyond 0.05 deg / 0.1 mm) | 0 | {n_silent_v} of {len(views)} |",
          f"| refused (exit 3) | - | {len(refused)} ({len(false_ref)} within every bound: false refusals) |",
          f"| other exits (crash / bad input) | 0 | {len(other)} |"]
    L += ["", "Verdicts' reasons and refusals:", ""]
    for r in rows:
        if r.get("doubtful") and r["rc"] == 0:
            L.append(f"* doubtful, {r['scene']} (seed {r['seed']}): " + "; ".join(r["doubtful"]))
        if r["rc"] != 0:
            msg = r.get("message", "").splitlines()
            L.append(f"* exit {r['rc']}, {r['scene']} (seed {r['seed']}): " + (msg[0][:400] if msg else ""))
    circ = [r for r in rows if r.get("circle_ends")]
    if circ:
        L += ["", "Where the pipeline's own stripe ends put the round pocket, each view at its TRUE pose (`circle_end_check`: "
              "per stripe the end nearest the circle, a circle fit): the centre's offset from the truth along the "
              "platform's x (the stripes' direction, which the ends measure) and y (the scan direction), and how far the "
              "ends stop short of the true rim on the circle's +y and -y halves. A shift along y that every view shares "
              "is registered as (I - R) b: invisible to any check between the views.", "",
              "| scene | seed | centre offset x / y mm, views 0-3 | radius offset mm | ends short of the rim, +y half / -y half mm |",
              "|---|---|---|---|---|"]
        for r in circ:
            c = [v for v in r["circle_ends"] if v]
            L.append(f"| {r['scene']} | {r['seed']} | "
                     + ", ".join(f"{v['centre_offset_mm'][0]:+.3f} / {v['centre_offset_mm'][1]:+.3f}" for v in c) + " | "
                     + ", ".join(f"{v['radius_offset_mm']:+.3f}" for v in c) + " | "
                     + ", ".join(f"{v['short_plus_y_mm']:+.3f} / {v['short_minus_y_mm']:+.3f}" for v in c) + " |")
    if checks:
        L += ["", "The renderer's self-check (`--self-check`): the stripes of every 8th frame of each view found by "
              "the brightest row of each column (parabola peak), undistorted by `cv2.undistortPoints` with the written "
              "K / dist, cut with the written laser plane and taken into the part by the TRUE pose: height minus the "
              "part's true height; and the share of points fallen across a rim (> 1 mm off) at the true pose and at "
              "the best pose shifted by up to 0.2 mm (step 0.1) in x / y. A wrong truth pose or calibration would "
              "show as a median off 0 or a best shift away from 0 (the crude extractor's rows are coarse along "
              "the scan, so y is flat to about 0.1 mm).", "",
              "| seed | points | median height error mm | within 0.05 mm | across a rim at the truth (per mille, views 0-3) "
              "| best shift x / y mm (views 0-3) |", "|---|---|---|---|---|---|"]
        for seed, c in sorted(checks.items()):
            L.append(f"| {seed} | {c['n']} | {c['median_mm']:+.4f} | {100 * c['within_0.05']:.0f} % | "
                     + " / ".join(f"{1e3 * v:.2f}" for v in c["across_rim_at_truth"]) + " | "
                     + ", ".join(f"{a:+.1f} / {b:+.1f}" for a, b in c["best_shift_mm"]) + " |")
    return "\n".join(L) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=len(SCENES))
    ap.add_argument("--only", nargs="+", type=int, default=None, help="scene seeds")
    ap.add_argument("--out", type=Path, default=Path("/tmp/laser_independent"))
    ap.add_argument("--reuse", action="store_true", help="reuse rendered scans (and rows) in --out")
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--refill", action="store_true", help="with --reuse: evaluate again the rows that have no poses")
    ap.add_argument("--self-check", action="store_true",
                    help="check the rendered scans in --out against their truth with OpenCV (selfcheck.jsonl)")
    ap.add_argument("--write", type=Path, default=None)
    args = ap.parse_args()
    scenes = SCENES[: args.scenes] if args.only is None else [s for s in SCENES if s.seed in args.only]
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "rows.jsonl"
    done = {}
    if log.is_file():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[r["seed"]] = r
    if args.self_check:
        with open(args.out / "selfcheck.jsonl", "a") as f:
            for sc in scenes:
                if (args.out / f"scene{sc.seed}" / "truth.json").is_file():
                    c = {"seed": sc.seed, **self_check(sc, args.out / f"scene{sc.seed}")}
                    print(json.dumps(c), flush=True)
                    f.write(json.dumps(c) + "\n")
        return
    rows = []
    for sc in scenes:
        d = args.out / f"scene{sc.seed}"
        if args.report_only:
            if sc.seed in done:
                rows.append(done[sc.seed])
            continue
        if not (args.reuse and (d / "truth.json").is_file()):
            t = time.perf_counter()
            render_scan(sc, d)
            print(f"rendered {sc.name} in {time.perf_counter() - t:.0f} s", flush=True)
        if args.render_only:
            continue
        if args.reuse and sc.seed in done and not (args.refill and "reg" not in done[sc.seed]):
            rows.append(done[sc.seed])
            continue
        r = evaluate(sc, d)
        rows.append(r)
        with open(log, "a") as f:
            f.write(json.dumps(r, default=float) + "\n")
        print(json.dumps({k: r.get(k) for k in ("scene", "rc", "verdict", "reg", "height_rms_mm", "coverage",
                                                 "view_verdicts")}, default=float), flush=True)
    if args.render_only:
        return
    for r in rows:  # rows evaluated before circle_end_check existed
        if "circle_ends" not in r and "reg" in r and r.get("part") == "pockets":
            sc = next(s_ for s_ in scenes if s_.seed == r["seed"])
            d = args.out / f"scene{sc.seed}"
            res_dir = d / r.get("poses_from", "rec_tol0" if r["rc"] == 3 else "rec")
            r["circle_ends"] = circle_end_check(PARTS[sc.part](np.random.default_rng(sc.rng_seed), sc.look.dark),
                                                json.loads((d / "truth.json").read_text()), res_dir)
    checks = {}
    if (args.out / "selfcheck.jsonl").is_file():
        for line in (args.out / "selfcheck.jsonl").read_text().splitlines():
            c = json.loads(line)
            checks[c["seed"]] = c
    text = report(rows, len(scenes), {k: v for k, v in checks.items() if k in {s.seed for s in scenes}})
    print(text)
    if args.write:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text)


if __name__ == "__main__":
    main()
