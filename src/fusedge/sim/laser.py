"""Simulated laser-stripe scans of the paper's block (``fusedge sim laser``).

Scene (all mm): the platform frame W has z up and the platform at z = 0.  A static camera, tilted by
``tilt_deg`` about W's x axis and with OpenCV distortion, looks at W's origin, so that W is exactly
the issue's "platform frame": the optical axis meets the platform at W's origin and the camera's x
axis is W's x axis.  A collimated laser sheet containing W's x direction, inclined ``laser_elev_deg``
to the platform and coming from the +y side, is translated along y, one frame per position.  The
block (``fusedge.sim.block``) is placed by hand for every view: nominally rotated by 0, 90, 180,
270 degrees anticlockwise about the platform normal, with a random error of up to ``place_deg``
and ``place_mm``.

Rendering of one frame: for each of a dense set of positions x along the sheet, the sheet's ray
(collimated: one ray per x) is followed down to its first hit on the scene's height field (laser-side
occlusion: shadowed parts are never lit), the hit is refined by bisection to < 1 um; it is dropped
if the segment towards the camera passes below the height field (camera-side occlusion).  The hits
are projected with the simulator's own pinhole + distortion code and splatted as a line with a
Gaussian cross profile (sigma ``stripe_sigma_px``), brighter on bare wood than on black paint or
on the platform, clipped at 255 (saturation), modulated by speckle, plus a weak second reflection
``ghost_offset_px`` rows below, ambient light and noise.

This module imports nothing from fusedge but ``errors``/``types`` and ``fusedge.sim.block``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusedge.sim._ply import atomic_write
from fusedge.errors import InputError
from fusedge.sim.block import BlockGeometry, make_block


@dataclass(frozen=True)
class LaserRig:
    """Camera and laser of the simulated scanner.

    Attributes
    ----------
    K : (3, 3); dist : (5,); image_size : (W, H)
    R_cam_from_world : (3, 3); t_cam_from_world : (3,)
        ``X_cam = R X_world + t``.
    laser_elev_deg : float
        Inclination of the laser sheet to the platform.
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray
    laser_elev_deg: float

    @property
    def center_world(self) -> np.ndarray:
        return -self.R_cam_from_world.T @ self.t_cam_from_world

    def project(self, X_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 2) distorted pixels (own implementation)."""
        Xc = X_world @ self.R_cam_from_world.T + self.t_cam_from_world
        x = Xc[:, 0] / Xc[:, 2]
        y = Xc[:, 1] / Xc[:, 2]
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = self.K
        return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])

    def laser_plane_world(self, y0_mm: float) -> tuple[np.ndarray, float]:
        """Sheet through the line (y = y0, z = 0) along x, inclined ``laser_elev_deg``: (n, d)."""
        th = np.radians(self.laser_elev_deg)
        n = np.array([0.0, -np.sin(th), np.cos(th)])
        return n, float(n[1] * y0_mm)

    def plane_to_cam(self, n_w: np.ndarray, d_w: float) -> list[float]:
        n_c = self.R_cam_from_world @ n_w
        d_c = d_w + float(n_c @ self.t_cam_from_world)
        return [float(n_c[0]), float(n_c[1]), float(n_c[2]), d_c]


def make_rig(*, image_size=(640, 480), tilt_deg: float = 22.0, distance_mm: float = 520.0,
             field_mm: float = 230.0, laser_elev_deg: float = 55.0,
             dist=(-0.06, 0.015, 0.0004, -0.0003, 0.0)) -> LaserRig:
    """A rig whose camera, ``distance_mm`` from W's origin and tilted ``tilt_deg`` toward +y, sees
    about ``field_mm`` of platform across the image width."""
    w, h = int(image_size[0]), int(image_size[1])
    if w < 64 or h < 48:
        raise InputError(f"image_size too small: {image_size}")
    a = np.radians(tilt_deg)
    C = np.array([0.0, -distance_mm * np.sin(a), distance_mm * np.cos(a)])
    xc = np.array([1.0, 0.0, 0.0])
    zc = -C / np.linalg.norm(C)
    yc = np.cross(zc, xc)
    R = np.vstack([xc, yc, zc])
    t = -R @ C
    f = w * distance_mm / field_mm
    K = np.array([[f, 0.0, (w - 1) / 2 + 3.2], [0.0, f * 1.0005, (h - 1) / 2 - 2.7], [0, 0, 1.0]])
    return LaserRig(K, np.asarray(dist, dtype=np.float64), (w, h), R, t, float(laser_elev_deg))


def _rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def view_poses(block: BlockGeometry, nominal_deg=(0, 90, 180, 270), *, place_deg: float = 3.0,
               place_mm: float = 5.0, rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """4x4 ``T_world_from_block`` of each view: the block's centre near W's origin, rotated by the
    nominal angle (anticlockwise seen from above) plus a uniform error within +-place_deg / +-place_mm."""
    rng = np.random.default_rng(0) if rng is None else rng
    c = np.array([block.length_mm / 2, block.width_mm / 2, 0.0])
    out = []
    for nom in nominal_deg:
        ang = float(nom) + float(rng.uniform(-place_deg, place_deg))
        shift = np.r_[rng.uniform(-place_mm, place_mm, size=2), 0.0]
        T = np.eye(4)
        T[:3, :3] = _rot_z(ang)
        T[:3, 3] = shift - _rot_z(ang) @ c
        out.append(T)
    return out


class _Scene:
    """Height field of the block placed with ``T_world_from_block``."""

    def __init__(self, block: BlockGeometry, T_world_from_block: np.ndarray):
        self.block = block
        self.T_bw = np.linalg.inv(T_world_from_block)
        self.hmax = float(block.height_mm)
        corners = np.array([[0, 0], [block.length_mm, 0], [block.length_mm, block.width_mm], [0, block.width_mm]])
        T = T_world_from_block
        cw = corners @ T[:2, :2].T + T[:2, 3]
        self.bbox = (cw.min(0) - 1.0, cw.max(0) + 1.0)

    def to_block(self, xy_w: np.ndarray) -> np.ndarray:
        return xy_w @ self.T_bw[:2, :2].T + self.T_bw[:2, 3]

    def height(self, xy_w: np.ndarray) -> np.ndarray:
        return self.block.height_at(self.to_block(xy_w))

    def albedo(self, xy_w: np.ndarray) -> np.ndarray:
        b = self.to_block(xy_w)
        h = self.block.height_at(b)
        a = np.where(h > 0, 1.0, 0.55)
        a[self.block.painted_at(b)] = 0.4
        return a


def _hits(scene: _Scene, rig: LaserRig, y0: float, xs: np.ndarray) -> np.ndarray:
    """First hit of the sheet ray at every x (laser-side occlusion included): (N, 3) world points."""
    th = np.radians(rig.laser_elev_deg)
    cot = np.cos(th) / np.sin(th)
    (bx0, by0), (bx1, by1) = scene.bbox
    z = np.zeros(len(xs))
    # Off the block's bounding box the sheet meets the bare platform.
    near = (xs >= bx0) & (xs <= bx1)
    idx = np.flatnonzero(near)
    if idx.size:
        x = xs[idx]
        step = 2.0
        zs = np.arange(scene.hmax + step, -1e-9, -step)  # march down in z
        above_prev = np.ones(len(x), dtype=bool)
        z_hi = np.full(len(x), np.nan)
        for zk in zs:
            pts = np.column_stack([x, np.full_like(x, y0 + zk * cot)])
            below = zk <= scene.height(pts) + 1e-12
            newly = below & above_prev & np.isnan(z_hi)
            z_hi[newly] = zk + step
            above_prev &= ~below
        hit_found = ~np.isnan(z_hi)
        lo = np.where(hit_found, z_hi - step, 0.0)
        hi = np.where(hit_found, z_hi, 0.0)
        # Bisection on "above the surface": hi above, lo below.
        for _ in range(18):
            mid = 0.5 * (lo + hi)
            pts = np.column_stack([x, y0 + mid * cot])
            below = mid <= scene.height(pts) + 1e-12
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        zz = np.where(hit_found, lo, 0.0)
        # A hit on a horizontal face: snap to the face height (bisection converges onto it anyway).
        z[idx] = zz
    return np.column_stack([xs, y0 + z * cot, z])


def _face_end_pieces(scene: _Scene, P: np.ndarray, sample_mm: float) -> dict:
    """Where the lit line leaves (or joins) the part's top face between two samples, to 1e-5 mm:
    ``{sample index: (x of the middle of its piece, x0, x1)}`` for every sample next to such an
    end whose other neighbour lies on the face -- its piece of line runs from half a sample inward
    to the face's end.  (With every sample standing for ``sample_mm`` of line, a face's end
    lay anywhere within half a sample of the last one; where a rim moves by a whole number of
    samples from frame to frame that error is the same in every frame: a bias of up to 0.05 mm.)
    The top face only: nothing above it shades it from the laser, so a point of the sheet at its
    height is on it where the part is that high; the ends on lower faces keep the sampling's."""
    z = P[:, 2]
    if len(z) < 3:
        return {}
    top = np.abs(z - scene.hmax) < 1e-3
    flat = (np.abs(np.diff(z)) < 1e-3) & top[1:] & top[:-1]  # (i, i + 1) both on the top face
    brk = np.flatnonzero(~flat)
    left = brk[(brk >= 1)]
    left = left[flat[left - 1]]  # the face of sample i ends between i and i + 1
    right = brk[brk + 2 <= len(z) - 1]
    right = right[flat[right + 1]]  # the face of sample i + 1 begins between i and i + 1
    out = {}
    for face, other in ((left, left + 1), (right + 1, right)):
        if len(face) == 0:
            continue
        lo, hi = P[face, 0].copy(), P[other, 0].copy()
        y_top = P[face, 1]
        for _ in range(14):  # bisection: lo on the face, hi off it
            mid = 0.5 * (lo + hi)
            on = scene.height(np.column_stack([mid, y_top])) >= scene.hmax - 1e-3
            lo, hi = np.where(on, mid, lo), np.where(on, hi, mid)
        x_end = 0.5 * (lo + hi)
        x_in = P[face, 0] - 0.5 * sample_mm * np.sign(P[other, 0] - P[face, 0])
        for i, a, b in zip(face.tolist(), x_in.tolist(), x_end.tolist()):
            if i not in out:
                out[i] = (0.5 * (a + b), min(a, b), max(a, b))
    return out


def _visible(scene: _Scene, rig: LaserRig, P: np.ndarray) -> np.ndarray:
    """(N,) bool: the segment from P toward the camera stays above the height field."""
    C = rig.center_world
    ok = np.ones(len(P), dtype=bool)
    (bx0, by0), (bx1, by1) = scene.bbox
    reach = 1.5 * scene.hmax  # a ray toward the camera (elevation > 34 deg) leaves z <= hmax within this
    low = np.flatnonzero((P[:, 2] < scene.hmax - 1e-6) & (P[:, 0] > bx0 - reach) & (P[:, 0] < bx1 + reach)
                         & (P[:, 1] > by0 - reach) & (P[:, 1] < by1 + reach))
    if low.size == 0:
        return ok
    Q = P[low]
    D = C - Q
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    s_max = (scene.hmax - Q[:, 2]) / D[:, 2]
    alive = np.arange(len(Q))
    s = np.full(len(Q), 0.02)
    blocked = np.zeros(len(Q), dtype=bool)
    step = 0.5
    while alive.size:
        R = Q[alive] + s[alive, None] * D[alive]
        under = R[:, 2] < scene.height(R[:, :2]) - 1e-9
        blocked[alive[under]] = True
        s[alive] += step
        alive = alive[~under & (s[alive] <= s_max[alive] + step)]
    ok[low[blocked]] = False
    return ok


def render_frame(scene: _Scene, rig: LaserRig, y0: float, rng: np.random.Generator, *,
                 sample_mm: float = 0.1, stripe_sigma_px: float = 1.3, peak: float = 300.0,
                 speckle: float = 0.15, ghost: float = 0.18, ghost_offset_px: int = 14,
                 ambient: float = 12.0, noise: float = 2.0) -> tuple[np.ndarray, int]:
    """One uint8 frame for the sheet at ``y0``; returns (image, number of lit visible samples)."""
    w, h = rig.image_size
    half = 0.5 * w * rig.t_cam_from_world[2] / rig.K[0, 0] * 1.3  # the field of view at the platform, with margin
    xs = np.arange(-half, half, sample_mm)
    P = _hits(scene, rig, y0, xs)
    pieces = _face_end_pieces(scene, P, sample_mm)
    for i, (xc, _, _) in pieces.items():
        P[i, 0] = xc  # (a horizontal face: the same y and z along the line)
    vis = _visible(scene, rig, P)
    uv = rig.project(P)
    inside = (uv[:, 0] > -3) & (uv[:, 0] < w + 2) & (uv[:, 1] > -3) & (uv[:, 1] < h + 2)
    # Each sample stands for 0.1 mm of the lit line; its light is spread over the image length of
    # that piece: the mean of its distances to the previous and the next sample, leaving out a
    # jump (a wall, an occlusion, the edge of a face), which is no lit line.  (A one-sided length
    # capped at a jump made the last sample before every jump up to 2.5x too bright: a bright dot
    # at one end of every stripe segment, which moved that end outward by ~0.15 mm.)
    gap = np.linalg.norm(np.diff(uv, axis=0), axis=1)
    if len(gap) >= 2 and np.isfinite(gap).any():
        med = float(np.median(gap[np.isfinite(gap)]))
        gap = np.where(np.isfinite(gap) & (gap <= 2.5 * med), gap, np.nan)
        both = np.column_stack([np.r_[np.nan, gap], np.r_[gap, np.nan]])
        n_ok = np.isfinite(both).sum(axis=1)
        seg = np.where(n_ok > 0, np.nansum(both, axis=1) / np.maximum(n_ok, 1), med)
    else:
        seg = np.ones(len(uv))
    for i, (_, a, b) in pieces.items():  # the image length of a face's last piece, to the face's end
        ends = rig.project(np.array([[a, P[i, 1], P[i, 2]], [b, P[i, 1], P[i, 2]]]))
        seg[i] = float(np.linalg.norm(ends[1] - ends[0]))
    keep = vis & inside & np.isfinite(uv).all(1)
    uv, P, seg = uv[keep], P[keep], seg[keep]
    amp = peak * scene.albedo(P[:, :2]) if len(P) else np.zeros(0)
    r = int(np.ceil(3.5 * stripe_sigma_px))
    pad = r + 4
    img = np.zeros((h + 2 * pad, w + 2 * pad))
    if len(uv):
        cu = np.rint(uv[:, 0]).astype(int)
        cv = np.rint(uv[:, 1]).astype(int)
        norm = 1.0 / (np.sqrt(2 * np.pi) * stripe_sigma_px)
        d = np.arange(-r, r + 1)
        gu = np.exp(-((cu[:, None] + d[None, :] - uv[:, :1]) ** 2) / (2 * stripe_sigma_px**2))  # (N, 2r+1)
        gv = np.exp(-((cv[:, None] + d[None, :] - uv[:, 1:]) ** 2) / (2 * stripe_sigma_px**2))
        val = (amp * seg * norm)[:, None, None] * gv[:, :, None] * gu[:, None, :]  # (N, rows, cols)
        W2 = w + 2 * pad
        flat = ((cv[:, None, None] + d[None, :, None] + pad) * W2 + (cu[:, None, None] + d[None, None, :] + pad))
        img = np.bincount(flat.ravel(), weights=val.ravel(), minlength=img.size)[: img.size].reshape(img.shape)
    img = img[pad:-pad, pad:-pad]
    if speckle > 0:
        import cv2
        sp = cv2.GaussianBlur(rng.normal(0.0, 1.0, size=img.shape).astype(np.float32), (0, 0), 0.7)
        sp = sp / (sp.std() + 1e-12)
        img = img * np.clip(1.0 + speckle * sp, 0.2, None)
    if ghost > 0 and ghost_offset_px > 0:
        gh = np.zeros_like(img)
        gh[ghost_offset_px:] = img[:-ghost_offset_px]
        img = img + ghost * gh
    img = img + ambient + rng.normal(0.0, noise, size=img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), int(len(uv))


def _write_png(path, image: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise InputError("could not write PNG", path)


def truth_height_map(block: BlockGeometry, T_world_from_block: np.ndarray, *, pitch_mm: float = 0.5,
                     margin_mm: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Truth height (H, W) float32 on a grid in W, north-up: cell (r, c) centre at
    (origin_x + c * pitch, origin_y - r * pitch).

    Returns (height, origin_xy_mm)."""
    corners = np.array([[0, 0], [block.length_mm, 0], [block.length_mm, block.width_mm], [0, block.width_mm]])
    cw = corners @ T_world_from_block[:2, :2].T + T_world_from_block[:2, 3]
    lo = np.floor((cw.min(0) - margin_mm) / pitch_mm) * pitch_mm
    hi = np.ceil((cw.max(0) + margin_mm) / pitch_mm) * pitch_mm
    nx = int(round((hi[0] - lo[0]) / pitch_mm)) + 1
    ny = int(round((hi[1] - lo[1]) / pitch_mm)) + 1
    top = lo[1] + pitch_mm * (ny - 1)  # north-up, as the reconstruction's height.tiff: row 0 = largest y
    gx, gy = np.meshgrid(lo[0] + pitch_mm * np.arange(nx), top - pitch_mm * np.arange(ny))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    Tbw = np.linalg.inv(T_world_from_block)
    hb = block.height_at(xy @ Tbw[:2, :2].T + Tbw[:2, 3]).reshape(ny, nx)
    return hb.astype(np.float32), np.array([lo[0], top])


def simulate_laser_scan(out_dir, *, seed: int = 0, n_views: int = 4, n_frames: int = 250,
                        image_size=(640, 480), place_deg: float = 3.0, place_mm: float = 5.0,
                        y_range_mm=(-105.0, 95.0), block: BlockGeometry | None = None,
                        field_mm: float = 230.0, **render_kw) -> dict:
    """Write a simulated scan: ``viewK/frame_NNN.png``, ``laser.json``, ``truth.json``,
    ``truth_height.tiff`` (view 0's platform frame).  Returns the truth mapping."""
    import tifffile

    if not 1 <= n_views <= 4:
        raise InputError(f"n_views must be 1-4, got {n_views}")
    if n_frames < 2:
        raise InputError(f"n_frames must be >= 2, got {n_frames}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    block = make_block(seed) if block is None else block
    rig = make_rig(image_size=image_size, field_mm=field_mm)
    nominal = [0, 90, 180, 270][:n_views]
    poses = view_poses(block, nominal, place_deg=place_deg, place_mm=place_mm, rng=rng)
    ys = np.linspace(y_range_mm[0], y_range_mm[1], n_frames)
    views = []
    for k, (nom, T) in enumerate(zip(nominal, poses)):
        scene = _Scene(block, T)
        folder = f"view{k}"
        frames = []
        for j, y0 in enumerate(ys):
            img, _ = render_frame(scene, rig, float(y0), rng, **render_kw)
            name = f"frame_{j:03d}.png"
            atomic_write(out / folder / name, lambda p, im=img: _write_png(p, im))
            n_w, d_w = rig.laser_plane_world(float(y0))
            frames.append({"file": name, "laser_plane_cam": rig.plane_to_cam(n_w, d_w)})
        views.append({"folder": folder, "nominal_rotation_deg": float(nom), "frames": frames})
    n_p = rig.R_cam_from_world @ np.array([0.0, 0.0, 1.0])
    laser = {"image_size": list(rig.image_size), "K": rig.K.tolist(), "dist": rig.dist.tolist(),
             "platform_plane_cam": [*n_p.tolist(), float(n_p @ rig.t_cam_from_world)], "views": views}
    atomic_write(out / "laser.json", lambda p: Path(p).write_text(json.dumps(laser, indent=1) + "\n"))
    T0inv = np.linalg.inv(poses[0])
    hmap, origin = truth_height_map(block, poses[0])
    atomic_write(out / "truth_height.tiff", lambda p: tifffile.imwrite(p, hmap))
    truth = {
        "schema_version": 1,
        "seed": seed,
        "block_mm": {"length_mm": block.length_mm, "width_mm": block.width_mm, "height_mm": block.height_mm},
        "features": [{"kind": f.kind, "polygon_mm": f.polygon_mm.tolist(), "depth_mm": f.depth_mm,
                      "painted": f.painted, "center_mm": None if f.center_mm is None else f.center_mm.tolist(),
                      "radius_mm": f.radius_mm} for f in block.features],
        "frame": "platform frame = W (optical axis meets the platform at the origin, x = camera x)",
        "views": [{"folder": v["folder"], "nominal_rotation_deg": v["nominal_rotation_deg"],
                   "T_world_from_block": T.tolist(),
                   "T_view0_from_view": (poses[0] @ np.linalg.inv(T)).tolist(),
                   "rotation_deg": float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))}
                  for v, T in zip(views, poses)],
        "T_block_from_view0": T0inv.tolist(),
        "truth_height": {"file": "truth_height.tiff", "origin_xy_mm": origin.tolist(), "pitch_mm": 0.5,
                         "cell": "north-up: value at cell (row r, col c) is the height at "
                                 "(origin_x + c * pitch, origin_y - r * pitch)"},
        "camera": {"K": rig.K.tolist(), "dist": rig.dist.tolist(), "R": rig.R_cam_from_world.tolist(),
                   "t": rig.t_cam_from_world.tolist(), "image_size": list(rig.image_size)},
        "laser_elev_deg": rig.laser_elev_deg,
        "n_frames": n_frames,
    }
    atomic_write(out / "truth.json", lambda p: Path(p).write_text(json.dumps(truth, indent=1) + "\n"))
    return truth
