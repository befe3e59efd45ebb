"""Captures of calibration targets for one fixed rig, with the truth: ``fusedge sim calibration``.

camera
    A camera (OpenCV pinhole + k1, k2, p1, p2 distortion, the plate simulator's ranges) views a
    planar board (checkerboard, ChArUco or circle grid) from random poses: tilts 10-45 deg in all
    directions, the board over different parts of the image.  Each pixel is the mean of 4 x 4
    multi-jittered rays (:func:`fusedge.sim.render.subpixel_offsets`) cast onto the board plane and
    its albedo looked up exactly (squares, circles, or the ChArUco raster from ``cv2.aruco``); then
    the shared Gaussian PSF, read + shot noise and 8-bit quantisation (:func:`fusedge.sim.render.expose`).

Board frame: x, y in the board plane, z = 0, the features at :meth:`Board.object_points_mm`
positions (checkerboard inner corner (i, j) at (i s, j s)); ``X_cam = R X_board + t``.

The simulator uses its own camera model (:class:`fusedge.sim.render.SimCamera`) and never imports
the calibration code it tests (only the board description's data class, to write its TOML).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fusedge.errors import InputError
from fusedge.sim._plate_scene import jsonable, rng_for
from fusedge.sim._ply import write_bytes_atomic
from fusedge.sim.render import SimCamera, expose, subpixel_offsets

DARK, LIGHT, BACKGROUND = 0.12, 0.92, 0.35


@dataclass(frozen=True)
class BoardSpec:
    """The simulated board (its TOML is written beside the images).

    kind: checkerboard (``size`` inner corners), charuco (``size`` squares), circles (``size``
    circles per row x rows, ``pitch_mm``, ``diameter_mm``, ``asymmetric``).
    """

    kind: str = "checkerboard"
    size: tuple = (15, 11)
    square_mm: float = 8.0
    marker_mm: float = 7.5
    dictionary: str = "DICT_5X5_100"
    diameter_mm: float = 5.0
    asymmetric: bool = False

    def toml(self) -> str:
        nx, ny = self.size
        if self.kind == "checkerboard":
            body = f'inner_corners = [{nx}, {ny}]\nsquare_mm = {self.square_mm!r}\n'
        elif self.kind == "charuco":
            body = (f'squares = [{nx}, {ny}]\nsquare_mm = {self.square_mm!r}\nmarker_mm = {self.marker_mm!r}\n'
                    f'dictionary = "{self.dictionary}"\n')
        else:
            body = (f'grid = [{nx}, {ny}]\npitch_mm = {self.square_mm!r}\ndiameter_mm = {self.diameter_mm!r}\n'
                    f'asymmetric = {"true" if self.asymmetric else "false"}\n')
        return f'[board]\nkind = "{self.kind}"\n' + body

    def features_mm(self) -> np.ndarray:
        """(N, 3) feature positions on the board (its own enumeration, z = 0)."""
        nx, ny = self.size
        s = self.square_mm
        if self.kind == "charuco":
            return np.array([((i + 1) * s, (j + 1) * s, 0.0) for j in range(ny - 1) for i in range(nx - 1)])
        if self.kind == "circles" and self.asymmetric:
            return np.array([((2 * i + j % 2) * s, j * s, 0.0) for j in range(ny) for i in range(nx)])
        return np.array([(i * s, j * s, 0.0) for j in range(ny) for i in range(nx)])

    def extent_mm(self) -> tuple[float, float, float, float]:
        """Board outline (x0, y0, x1, y1) mm, margins included."""
        nx, ny = self.size
        s = self.square_mm
        if self.kind == "checkerboard":
            return (-2 * s, -2 * s, (nx + 1) * s, (ny + 1) * s)
        if self.kind == "charuco":
            return (-0.5 * s, -0.5 * s, (nx + 0.5) * s, (ny + 0.5) * s)
        f = self.features_mm()
        return (f[:, 0].min() - s, f[:, 1].min() - s, f[:, 0].max() + s, f[:, 1].max() + s)

    @functools.cached_property
    def _raster(self):
        """ChArUco board raster (px per mm, image) from cv2.aruco's own drawing."""
        nx, ny = self.size
        ppmm = 48.0 / self.square_mm
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard((nx, ny), self.square_mm, self.marker_mm, d)
        img = b.generateImage((int(round(nx * 48)), int(round(ny * 48))), marginSize=0, borderBits=1)
        return ppmm, img.astype(np.float64) / 255.0

    def albedo(self, xy: np.ndarray) -> np.ndarray:
        """Albedo (N,) at board points (N, 2) mm."""
        x, y = xy[:, 0], xy[:, 1]
        x0, y0, x1, y1 = self.extent_mm()
        on = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        s = self.square_mm
        nx, ny = self.size
        if self.kind == "checkerboard":
            i, j = np.floor(x / s).astype(np.int64), np.floor(y / s).astype(np.int64)
            inside = (i >= -1) & (i <= nx - 1) & (j >= -1) & (j <= ny - 1)
            val = np.where(inside & ((i + j) % 2 == 0), DARK, LIGHT)
        elif self.kind == "charuco":
            ppmm, img = self._raster
            c = np.clip(np.floor(x * ppmm).astype(np.int64), 0, img.shape[1] - 1)
            r = np.clip(np.floor(y * ppmm).astype(np.int64), 0, img.shape[0] - 1)
            inside = (x >= 0) & (x < nx * s) & (y >= 0) & (y < ny * s)
            val = np.where(inside, DARK + (LIGHT - DARK) * img[r, c], LIGHT)
        else:
            f = self.features_mm()
            val = np.full(x.shape, LIGHT)
            rr = (self.diameter_mm / 2) ** 2
            for cx, cy, _ in f:
                val[(x - cx) ** 2 + (y - cy) ** 2 <= rr] = DARK
        return np.where(on, val, BACKGROUND)


@dataclass(frozen=True)
class CameraCapture:
    """Simulated views of a board by one camera.

    Attributes
    ----------
    images : list of ndarray (H, W) uint8
    board : BoardSpec
    camera : SimCamera
        The true intrinsics (R = I, t = 0).
    poses : list of (R (3, 3), t (3,))
        Board pose in each view, ``X_cam = R X_board + t``.
    truth : dict
    """

    images: list
    board: BoardSpec
    camera: SimCamera
    poses: list
    truth: dict = field(repr=False)


def draw_camera(rng: np.random.Generator, image_size, *, focal_px=None, dist=None) -> SimCamera:
    """A rig camera: f 1.1-1.6 x the image width, principal point within 2 % of the centre, aspect
    within 5e-4, k1 in +-0.15, k2 in +-0.05, p1, p2 in +-3e-4 (the plate simulator's ranges)."""
    w, h = image_size
    f = rng.uniform(1.1, 1.6) * w if focal_px is None else float(focal_px)
    aspect = 1 + rng.uniform(-5e-4, 5e-4)
    pp = np.array([(w - 1) / 2, (h - 1) / 2]) + rng.uniform(-0.02, 0.02, 2) * np.array([w, h])
    d = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.05, 0.05), *rng.uniform(-3e-4, 3e-4, 2), 0.0])
    if dist is not None:
        d = np.asarray(dist, float)
    K = np.array([[f, 0, pp[0]], [0, f * aspect, pp[1]], [0, 0, 1.0]])
    return SimCamera(K=K, dist=d, R=np.eye(3), t=np.zeros(3), image_size=(int(w), int(h)))


@functools.lru_cache(maxsize=4)
def _camera_rays(K_bytes, dist_bytes, w, h):
    """Ideal normalised coordinates (H W, 2) of the pixel centres and their derivatives (H W, 2, 2)
    with respect to the pixel position (cached: the undistortion is shared by all views of one
    camera; sub-samples within a pixel are placed with the derivative, whose second-order error is
    ~1e-9 of the focal length)."""
    K = np.frombuffer(K_bytes).reshape(3, 3)
    cam = SimCamera(K=K, dist=np.frombuffer(dist_bytes), R=np.eye(3), t=np.zeros(3), image_size=(w, h))
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([cols.ravel(), rows.ravel()], 1)
    xy = cam.undistort(cam.pixel_to_normalised(uv))
    dx = cam.undistort(cam.pixel_to_normalised(uv + [0.25, 0.0]), init=xy) - xy
    dy = cam.undistort(cam.pixel_to_normalised(uv + [0.0, 0.25]), init=xy) - xy
    return xy, np.stack([dx, dy], axis=2) * 4.0


def render_board(camera: SimCamera, board: BoardSpec, R, t, *, ss: int = 4, exposure_gl: float = 230.0,
                 blur_sigma_px: float = 0.8, noise_sigma_gl: float = 1.0, shot_gain_gl: float = 0.005,
                 rng: np.random.Generator) -> np.ndarray:
    """One view of ``board`` at pose (R, t) (``X_cam = R X_board + t``): one ray per pixel, and
    ``ss x ss`` multi-jittered rays in the pixels whose 8-neighbourhood's albedo is not uniform."""
    w, h = camera.image_size
    xy, J = _camera_rays(np.ascontiguousarray(camera.K).tobytes(), np.ascontiguousarray(camera.dist).tobytes(), w, h)
    R = np.asarray(R, float)
    o = -R.T @ np.asarray(t, float)  # camera centre in the board frame

    def cast(xy_n):
        x, y = xy_n[:, 0], xy_n[:, 1]  # ray directions in the board frame: R^T [x, y, 1]
        dz = R[0, 2] * x + R[1, 2] * y + R[2, 2]
        s = -o[2] / dz
        hit = np.stack([o[0] + s * (R[0, 0] * x + R[1, 0] * y + R[2, 0]),
                        o[1] + s * (R[0, 1] * x + R[1, 1] * y + R[2, 1])], axis=1)
        return np.where(s > 0, board.albedo(hit), BACKGROUND)

    val = cast(xy).reshape(h, w)
    edge = (cv2.dilate(val, np.ones((3, 3))) != cv2.erode(val, np.ones((3, 3)))).ravel()
    idx = np.flatnonzero(edge)
    offs = subpixel_offsets(ss)
    fine = np.empty(idx.size)
    for k in range(0, idx.size, 1 << 15):
        sl = idx[k:k + (1 << 15)]
        Js = J[sl]
        sub = np.stack([xy[sl, None, 0] + Js[:, None, 0, 0] * offs[:, 0] + Js[:, None, 0, 1] * offs[:, 1],
                        xy[sl, None, 1] + Js[:, None, 1, 0] * offs[:, 0] + Js[:, None, 1, 1] * offs[:, 1]], axis=2)
        fine[k:k + sl.size] = cast(sub.reshape(-1, 2)).reshape(sl.size, -1).mean(axis=1)
    val = val.ravel()
    val[idx] = fine
    return expose(exposure_gl * val.reshape(h, w), blur_sigma_px=blur_sigma_px, noise_sigma_gl=noise_sigma_gl,
                  shot_gain_gl=shot_gain_gl, rng=rng)


def _rot(axis, angle):
    a = np.asarray(axis, float)
    return cv2.Rodrigues(a / np.linalg.norm(a) * angle)[0]


def draw_board_poses(rng, camera: SimCamera, board: BoardSpec, n_views: int, *, fill=(0.5, 0.8),
                     tilt_deg=(15.0, 50.0), parallel: bool = False) -> list:
    """Board poses seeing the whole board: tilted ``tilt_deg`` about a random in-plane axis (all
    the same with ``parallel``), rolled at random, at a distance where the board spans ``fill`` of
    the image width, its centre spread over the image."""
    w, h = camera.image_size
    f = camera.K[0, 0]
    x0, y0, x1, y1 = board.extent_mm()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    span = max(x1 - x0, y1 - y0)
    feats = board.features_mm()
    poses, tries = [], 0
    fixed_axis = rng.uniform(0, 2 * np.pi)
    while len(poses) < n_views:
        tries += 1
        if tries > 200 * n_views:
            raise InputError(f"cannot place {n_views} board views in a {w} x {h} image", path="--views")
        R = _tilted_rotation(rng, fixed_axis, parallel, tilt_deg)
        z = f * span / (rng.uniform(*fill) * w)
        target = np.array([rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h])
        ray = np.array([(target[0] - camera.K[0, 2]) / f, (target[1] - camera.K[1, 2]) / camera.K[1, 1], 1.0])
        t = ray * z - R @ centre
        pc = feats @ R.T + t
        if np.any(pc[:, 2] <= 0.2 * z):
            continue
        if _inside_image(camera, feats @ R.T + t, 0.03):
            poses.append((R, t))
    return poses


def _tilted_rotation(rng, fixed_axis: float, parallel: bool, tilt_deg) -> np.ndarray:
    """A board rotation: tilted ``tilt_deg`` about a random in-plane axis (``fixed_axis`` and the mean tilt
    with ``parallel``), rolled at random (not with ``parallel``)."""
    az = fixed_axis if parallel else rng.uniform(0, 2 * np.pi)
    tilt = np.deg2rad(np.mean(tilt_deg) if parallel else rng.uniform(*tilt_deg))
    Rt = _rot([np.cos(az), np.sin(az), 0.0], tilt)
    Rr = _rot([0, 0, 1.0], 0.0 if parallel else rng.uniform(-np.pi, np.pi))
    return Rt @ Rr


def _inside_image(camera: SimCamera, X_cam: np.ndarray, margin_frac: float) -> bool:
    """Every camera-frame point projects inside ``camera``'s image (a margin of ``margin_frac`` of its width)."""
    uv = camera.project(X_cam)
    w, h = camera.image_size
    m = margin_frac * w
    return bool(np.all((uv[:, 0] > m) & (uv[:, 0] < w - m) & (uv[:, 1] > m) & (uv[:, 1] < h - m)))


def simulate_camera_views(seed: int, *, board: BoardSpec | None = None, n_views: int = 25,
                          image_size=(960, 720), noise_sigma_gl: float | None = None,
                          parallel: bool = False, camera: SimCamera | None = None) -> CameraCapture:
    """Views of a board by one drawn camera.

    Parameters
    ----------
    seed : int >= 0
        Draws the camera (stream 1), the poses (2), the image levels (3) and the noise (4).
    board : BoardSpec, optional
        Default a 15 x 11 inner-corner checkerboard of 8 mm squares.
    n_views : int
    image_size : (W, H)
    noise_sigma_gl : float, optional
        Read noise (default drawn in 0.5-2 GL).
    parallel : bool
        All boards in parallel planes (a degenerate capture).
    camera : SimCamera, optional
        Use this camera instead of a drawn one.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be an integer >= 0, got {seed!r}", path="--seed")
    if not 1 <= int(n_views) <= 100:
        raise InputError(f"views must be 1-100, got {n_views}", path="--views")
    board = board or BoardSpec()
    cam = camera or draw_camera(rng_for(seed, 1), image_size)
    poses = draw_board_poses(rng_for(seed, 2), cam, board, int(n_views), parallel=parallel)
    rl = rng_for(seed, 3)
    blur = rl.uniform(0.6, 1.2)
    noise = rl.uniform(0.5, 2.0) if noise_sigma_gl is None else float(noise_sigma_gl)
    exposure = rl.uniform(190.0, 240.0)
    rn = rng_for(seed, 4)
    images = [render_board(cam, board, R, t, exposure_gl=exposure, blur_sigma_px=blur, noise_sigma_gl=noise,
                           rng=rn) for R, t in poses]
    truth = {"schema_version": 1, "generator": "fusedge.sim.calibration camera", "seed": int(seed),
             "camera": {"image_size": list(cam.image_size), "K": cam.K, "dist": cam.dist},
             "board": {"kind": board.kind, "size": list(board.size), "square_mm": board.square_mm},
             "views": [{"file": f"view_{i:02d}.png", "R": R, "t": t} for i, (R, t) in enumerate(poses)],
             "image": {"blur_sigma_px": blur, "noise_sigma_gl": noise, "exposure_gl": exposure,
                       "supersample": 4, "shot_gain_gl": 0.005},
             "frame": "X_cam = R X_board + t, mm; board features at (i s, j s, 0)"}
    return CameraCapture(images=images, board=board, camera=cam, poses=poses, truth=truth)


def write_camera_capture(cap: CameraCapture, out_dir) -> dict:
    """``view_NN.png``, ``board.toml``, ``truth.json`` into ``out_dir`` (each file atomically)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("output path exists and is not a folder", path=out)
    files = {}
    for i, img in enumerate(cap.images):
        ok, png = cv2.imencode(".png", img)
        files[f"view_{i:02d}"] = write_bytes_atomic(out / f"view_{i:02d}.png", png.tobytes())
    files["board"] = write_bytes_atomic(out / "board.toml", cap.board.toml().encode())
    files["truth"] = write_bytes_atomic(out / "truth.json", (json.dumps(jsonable(cap.truth), indent=2) + "\n").encode())
    return files


BOARDS = {"checkerboard": BoardSpec(), "charuco": BoardSpec("charuco", (9, 7), 10.0, 7.5),
          "circles": BoardSpec("circles", (7, 6), 10.0, diameter_mm=5.0),
          "acircles": BoardSpec("circles", (4, 11), 8.0, diameter_mm=5.0, asymmetric=True)}


def sim_camera_files(out, *, seed=0, n_views=20, board="checkerboard", image_size=(960, 720), parallel=False) -> dict:
    """``fusedge sim calibration camera``: simulate and write; returns the summary dict."""
    if board not in BOARDS:
        raise InputError(f"unknown board {board!r} (choose {', '.join(BOARDS)})", path="--board")
    w, h = (int(v) for v in image_size)
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise InputError(f"image size {w} x {h} is outside 64 - 4096 px", path="--image-size")
    cap = simulate_camera_views(seed, board=BOARDS[board], n_views=n_views, image_size=(w, h), parallel=parallel)
    files = write_camera_capture(cap, out)
    K = cap.camera.K
    return {"schema_version": 1, "seed": seed, "board": board, "n_views": len(cap.images),
            "camera": cap.truth["camera"], "files": [str(p) for p in files.values()],
            "summary": f"{len(cap.images)} views of a {board} ({cap.board.size[0]} x {cap.board.size[1]}), "
                       f"{w} x {h} px, true fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px"}


# --- extrinsics: a fixed rig of a 2-D camera and an orthographic 3-D probe, drilled plates -----------

@dataclass(frozen=True)
class RigView:
    """One capture of a plate by the rig: image, cloud (sensor frame, mm) and the plate's truth."""

    image: np.ndarray
    cloud_mm: np.ndarray
    truth: dict = field(repr=False)


def draw_rig(seed: int, image_size=(1200, 900)) -> tuple[SimCamera, dict]:
    """The rig: a camera looking down at the probe's working distance, drawn as in
    ``fusedge sim plate`` (f 6000-12000 px, 0.012-0.025 mm/px, tilt 3-12 deg, distortion), with
    ``X_cam = R X_sensor + t``; returns (camera, drawn parameters)."""
    from fusedge.sim.render import look_at_camera

    rc = rng_for(seed, 11)
    w, h = image_size
    mpp = rc.uniform(0.012, 0.025)
    focal = rc.uniform(6000.0, 12000.0)
    tilt, az, roll = rc.uniform(3.0, 12.0), rc.uniform(0, 360.0), rc.uniform(-8.0, 8.0)
    pp = rc.uniform(-0.015, 0.015, 2) * np.array([w, h])
    aspect = 1 + rc.uniform(-5e-4, 5e-4)
    dist = np.array([rc.uniform(-0.15, 0.15), rc.uniform(-0.05, 0.05), *rc.uniform(-3e-4, 3e-4, 2), 0.0])
    depth = rc.uniform(150.0, 250.0)
    cam = look_at_camera(np.array([0.0, 0.0, depth]), distance_mm=mpp * focal, tilt_deg=tilt, azimuth_deg=az,
                         roll_deg=roll, focal_px=focal, image_size=(w, h), principal_offset_px=pp, aspect=aspect,
                         dist=dist)
    return cam, {"mm_per_px": mpp, "focal_px": focal, "camera_tilt_deg": tilt, "working_depth_mm": depth}


def _plate_frame(rng, depth_mm, tilt_deg):
    from fusedge.sim.plate import PlateGeometry

    tilt, az = np.deg2rad(tilt_deg), rng.uniform(0, 2 * np.pi)
    n = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    origin = np.array([*rng.uniform(-1.0, 1.0, 2), depth_mm])
    e_u = np.array([1.0, 0, 0]) - n[0] * n
    e_u /= np.linalg.norm(e_u)
    return PlateGeometry(normal=n, d_mm=float(n @ origin), thickness_mm=float(rng.uniform(1.5, 4.0)), origin_mm=origin,
                         e_u=e_u, e_v=np.cross(e_u, n), edge_normal_uv=np.array([1.0, 0]), edge_offset_mm=np.inf,
                         hole_centres_uv_mm=np.zeros((0, 2)), hole_radii_mm=np.zeros(0), albedo_levels={})


def _target_layout(rng, camera, frame, n_holes, mpp):
    """Holes of a calibration plate on a jittered grid over the image (10 % border), no boundary."""
    from fusedge.sim.render import back_project_to_plane

    w, h = camera.image_size
    gx, gy = {3: (3, 1), 4: (2, 2), 5: (3, 2), 6: (3, 2)}.get(n_holes, (3, 3))
    cells = [(i, j) for j in range(gy) for i in range(gx)]
    rng.shuffle(cells)
    px, radii = [], []
    for i, j in cells[:n_holes]:
        r = rng.uniform(0.035, 0.06) * min(w, h) * mpp
        cx = (0.1 + 0.8 * (i + 0.5 + rng.uniform(-0.2, 0.2)) / gx) * w
        cy = (0.1 + 0.8 * (j + 0.5 + rng.uniform(-0.2, 0.2)) / gy) * h
        px.append((cx, cy))
        radii.append(r)
    centres = frame.to_uv(back_project_to_plane(camera, np.array(px), frame.normal, frame.d_mm))
    return centres, np.array(radii)


def _stepped_geometry(flat, camera, step_mm: float, c2: float, level: np.ndarray):
    """The :class:`SteppedPlate` of a flat target geometry (its boundary the outer edge, its holes on
    ``level`` 0 / 1), without the holes whose rim the step hides from the camera or the probe; returns
    (plate, kept (k,) bool)."""
    from dataclasses import replace

    n = np.asarray(flat.normal, float)
    level = np.asarray(level, int)

    def build(keep):
        lower = replace(flat, hole_centres_uv_mm=flat.hole_centres_uv_mm[keep], hole_radii_mm=flat.hole_radii_mm[keep])
        up = keep & (level == 1)
        upper = replace(flat, d_mm=flat.d_mm + step_mm, thickness_mm=flat.thickness_mm + step_mm,
                        origin_mm=flat.origin_mm + step_mm * n, edge_offset_mm=c2,
                        hole_centres_uv_mm=flat.hole_centres_uv_mm[up], hole_radii_mm=flat.hole_radii_mm[up])
        return SteppedPlate(lower, upper, step_mm)

    keep = np.ones(len(level), bool)
    plate = build(keep)
    a = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    for i, (cuv, r, lv) in enumerate(zip(flat.hole_centres_uv_mm, flat.hole_radii_mm, level)):
        # points just outside the rim, on the hole's level: each must be the first surface its camera
        # ray and its probe ray (along +z) meet
        X = flat.to_mm(cuv + (r + 0.3) * ring) + lv * step_mm * n
        d = X - camera.centre_mm
        dist = np.linalg.norm(d, axis=1)
        cam_hit = plate.intersect(camera.centre_mm, d / dist[:, None])
        probe_hit = plate.intersect(np.c_[X[:, :2], np.zeros(len(X))], np.tile([0.0, 0.0, 1.0], (len(X), 1)))
        if not (np.all(np.abs(cam_hit.t_mm - dist) < 1e-3) and np.all(np.abs(probe_hit.t_mm - X[:, 2]) < 1e-3)):
            keep[i] = False
    return (build(keep) if not keep.all() else plate), keep


def render_plate(camera: SimCamera, geom, prm: dict, rng_noise) -> tuple[np.ndarray, np.ndarray, dict]:
    """Image and probe cloud of a plate (the plate simulator's shading, PSF, noise and probe)."""
    from fusedge.sim import _plate_scene as P
    from fusedge.sim.render import back_project_to_plane, render_radiance

    def cast(o, dirs, filtered):
        hit = geom.intersect(o, dirs)
        pts = o + np.where(np.isfinite(hit.t_mm), hit.t_mm, 0)[:, None] * dirs
        alb = geom.albedo(hit.label, hit.plate_uv_mm, pts, filtered=filtered)
        nrm = np.nan_to_num(hit.normal)
        cosv = np.abs(nrm[:, 0] * dirs[:, 0] + nrm[:, 1] * dirs[:, 1] + nrm[:, 2] * dirs[:, 2])
        rad = prm["exposure_gl"] * alb * (prm["ambient"] + (1 - prm["ambient"]) * cosv)
        return np.where(hit.label >= 0, rad, 0.0), hit.label

    radiance, _, _ = render_radiance(cast, camera, supersample=int(prm["supersample"]))
    image = expose(radiance, blur_sigma_px=prm["blur_sigma_px"], noise_sigma_gl=prm["noise_sigma_gl"],
                   shot_gain_gl=prm["shot_gain_gl"], rng=rng_noise)
    w, h = camera.image_size
    bx, by = np.meshgrid(np.linspace(-0.5, w - 0.5, 17), np.linspace(-0.5, h - 0.5, 13))
    border = np.stack([bx.ravel(), by.ravel()], 1)
    fov = np.concatenate([back_project_to_plane(camera, border, geom.normal, geom.d_mm - dd)
                          for dd in (0.0, geom.thickness_mm)])
    box = np.concatenate([fov[:, :2].min(0) - 0.2, fov[:, :2].max(0) + 0.2])
    cloud, facts = P.make_cloud(geom, box, prm, rng_noise)
    return image, cloud, facts


def _levels(rng, mpp) -> dict:
    return {"exposure_gl": rng.uniform(190.0, 215.0), "ambient": 0.3, "blur_sigma_px": rng.uniform(0.6, 1.2),
            "noise_sigma_gl": rng.uniform(0.5, 2.0), "shot_gain_gl": rng.uniform(0.0, 0.01),
            "cloud_pitch_mm": float(np.clip(rng.uniform(1.6, 3.2) * mpp, 0.03, 0.08)),
            "depth_noise_mm": rng.uniform(0.005, 0.03), "outlier_fraction": rng.uniform(0.001, 0.01),
            "edge_band_mm": rng.uniform(0.1, 0.4), "edge_dropout": rng.uniform(0.3, 0.7),
            "edge_mix_fraction": rng.uniform(0.3, 0.7), "supersample": 16}


TARGET_TILT_DEG = (8.0, 15.0)  # the odd calibration views' plate tilt (the even ones: 0.2 - 2 deg)
STEP_HEIGHT_MM = (4.0, 8.0)    # a stepped calibration plate's second level, above the first


@dataclass(frozen=True)
class SteppedPlate:
    """A stepped calibration plate: the ``lower`` plate (its straight outer boundary, the table beyond
    it) with an ``upper`` level ``step_mm`` higher over ``m2 . uv <= c2`` (a parallel slab through to the
    same bottom), through-holes on both levels.  Rays meet the nearer of the two slabs' surfaces (the
    union of two solids); the attributes ``render_plate`` and the probe read are the union's."""

    lower: object  # PlateGeometry: top at level 0, every hole
    upper: object  # PlateGeometry: top at step_mm, its own holes, edge (m2, c2) = the step
    step_mm: float

    @property
    def normal(self):
        return self.lower.normal

    @property
    def d_mm(self):
        return self.upper.d_mm

    @property
    def thickness_mm(self):
        return self.upper.thickness_mm

    def to_uv(self, points_mm):
        return self.lower.to_uv(points_mm)

    def _on_upper(self, xy_mm):
        up = self.upper
        uv = up.to_uv(np.concatenate([xy_mm, up.top_depth_mm(xy_mm)[:, None]], axis=1))
        return uv @ up.edge_normal_uv <= up.edge_offset_mm

    def top_depth_mm(self, xy_mm):
        return np.where(self._on_upper(xy_mm), self.upper.top_depth_mm(xy_mm), self.lower.top_depth_mm(xy_mm))

    def table_depth_mm(self, xy_mm):
        return self.lower.table_depth_mm(xy_mm)

    def edge_distance_uv_mm(self, uv_mm):
        up = self.upper
        return np.minimum(self.lower.edge_distance_uv_mm(uv_mm), np.abs(uv_mm @ up.edge_normal_uv - up.edge_offset_mm))

    def intersect(self, origins_mm, dirs):
        from fusedge.sim.plate import Hit

        a, b = self.lower.intersect(origins_mm, dirs), self.upper.intersect(origins_mm, dirs)
        up = (b.label >= 0) & ((a.label < 0) | (b.t_mm < a.t_mm))
        return Hit(np.where(up, b.t_mm, a.t_mm), np.where(up, b.label, a.label),
                   np.where(up[:, None], b.normal, a.normal), np.where(up[:, None], b.plate_uv_mm, a.plate_uv_mm))

    def albedo(self, label, plate_uv_mm, points_mm, *, filtered=True):
        return self.lower.albedo(label, plate_uv_mm, points_mm, filtered=filtered)


def _stepped_layout(rng, camera, frame, mpp, step_mm):
    """The holes and lines of a stepped calibration plate, laid out in the image along the image axis
    (+-x or +-y) that points most toward the camera's foot on the plate: the upper level over the first
    45 % of the image along it (two columns of holes), the step's top edge there (its wall faces the
    camera and hides none of the lower level), the lower level (two columns) and its outer boundary at 90 %,
    the table beyond.  Returns (m, c, c2, centres_uv (k, 2) on their level's plane, radii, level (k,) 0
    lower / 1 upper)."""
    from fusedge.sim.render import back_project_to_plane

    w, h = camera.image_size
    n = frame.normal
    centre_px = np.array([[0.5 * w, 0.5 * h]])

    def on(level, px):
        return frame.to_uv(back_project_to_plane(camera, np.asarray(px, float).reshape(-1, 2), n,
                                                 frame.d_mm + level * step_mm))

    basis = np.stack([frame.e_u, frame.e_v], 1)
    foot = (camera.centre_mm - frame.origin_mm) @ basis - on(0, centre_px)[0]
    axes = []
    for ax, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
        step = np.zeros(2)
        step[ax] = sign * 0.1 * (w, h)[ax]
        m = on(0, centre_px + step)[0] - on(0, centre_px)[0]
        axes.append((float(m @ foot / np.linalg.norm(m)), ax, sign, m / np.linalg.norm(m)))
    _, ax, sign, m = max(axes, key=lambda a: a[0])

    def px_at(f_along, f_across):  # image position at fractions along the chosen axis (+m) and across it
        p = np.empty(2)
        size = (w, h)
        p[ax] = (f_along if sign > 0 else 1 - f_along) * size[ax]
        p[1 - ax] = f_across * size[1 - ax]
        return p

    c2 = float(on(1, px_at(0.40, 0.5))[0] @ m)
    c = float(on(0, px_at(0.90, 0.5))[0] @ m)
    s_far = float(on(1, px_at(0.06, 0.5))[0] @ m)
    centres, radii, level = [], [], []
    # two columns per level (one where the strip is narrow), placed along m within the level's own strip of
    # the plate (its width in the image depends on the tilt and on the step's parallax), rows across it
    for lv, lo, hi in ((1, s_far, c2), (0, c2, c)):
        r = rng.uniform(0.045, 0.06, 6) * min(w, h) * mpp
        a, b = lo + r.max() + 0.5, hi - r.max() - 0.5
        two = 0.5 * (b - a) > 2 * r.max() + 0.5
        cols = (a + 0.2 * (b - a), a + 0.8 * (b - a)) if two else ((a + b) / 2,)
        cells = [(sc_, f) for sc_ in cols for f in ((0.2, 0.5, 0.8) if two else (0.15, 0.38, 0.62, 0.85))]
        pick = rng.permutation(len(cells))[: int(rng.integers(4, 6))]
        for k, rk in zip(pick, r):
            sc_, f = cells[k]
            base = on(lv, px_at(0.5, f + rng.uniform(-0.04, 0.04)))[0]
            uv = base + (sc_ + rng.uniform(-0.1, 0.1) * (b - a) / len(cols) - base @ m) * m
            X = frame.to_mm(uv[None])[0] + lv * step_mm * n
            px = camera.project(X[None])[0]
            inside = 0.05 * w + rk / mpp < px[0] < 0.95 * w - rk / mpp and 0.05 * h + rk / mpp < px[1] < 0.95 * h - rk / mpp
            s_m = uv @ m
            if inside and lo + rk + 0.5 <= s_m <= hi - rk - 0.5:
                centres.append(uv)
                radii.append(rk)
                level.append(lv)
    return m, c, c2, np.array(centres), np.array(radii), np.array(level, int)


def simulate_rig_plate(camera: SimCamera, seed: int, index: int, *, target: bool, texture: str = "plain",
                       rig: dict | None = None, relief: str = "flat", step_mm=STEP_HEIGHT_MM) -> RigView:
    """One plate under the rig: a calibration target (7-9 holes spread over the view, no boundary; tilted
    0.2 - 2 deg, every other one ``TARGET_TILT_DEG``, heights +-10 mm: the height and tilt spread
    constrain the pose) or a part to measure (1-3 holes near a
    straight boundary, as ``fusedge sim plate`` lays out).  ``relief="step"``: the calibration plate is
    stepped (:class:`SteppedPlate`: a second level ``step_mm`` (a range) higher, holes on both levels, its
    straight outer boundary in view with the table beyond)."""
    from fusedge.sim import _plate_scene as P
    from fusedge.sim.plate import LABELS, PlateGeometry
    from fusedge.sim.textures import SUPER, make_texture
    from fusedge.sim.render import back_project_to_plane

    rg = rng_for(seed, 1000 + 2 * index + (0 if target else 1))
    depth = (rig or {}).get("working_depth_mm", 200.0) + rg.uniform(-6.0, 6.0)
    if target:
        # every other calibration plate tilted TARGET_TILT_DEG (the others nearly flat), heights +-10 mm
        frame = _plate_frame(rg, depth + rg.uniform(-4.0, 4.0), rg.uniform(*(TARGET_TILT_DEG if index % 2 else (0.2, 2.0))))
    else:
        frame = _plate_frame(rg, depth, rg.uniform(0.1, 0.9))
    mpp = (rig or {}).get("mm_per_px", 0.02)
    step = None
    if target:
        if relief == "step":
            rs = rng_for(seed, 7000 + index)
            h_step = float(rs.uniform(*step_mm))
            m, c, c2, centres, radii, level = _stepped_layout(rs, camera, frame, mpp, h_step)
            step = (h_step, c2, level)
        else:
            centres, radii = _target_layout(rg, camera, frame, int(rg.integers(7, 10)), mpp)
            m, c = np.array([1.0, 0.0]), 1e6
    else:
        diam = np.sort(rg.uniform(1.5, 6.0, 3))[::-1]
        m, c, centres, radii = P.layout(rg, camera, frame, diam, int(rg.integers(1, 4)), False, False)
    w, h = camera.image_size
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, 33), np.linspace(-0.5, h - 0.5, 25))
    fov_uv = frame.to_uv(back_project_to_plane(camera, np.stack([gx.ravel(), gy.ravel()], 1), frame.normal, frame.d_mm))
    fov_uv -= np.maximum(0.0, fov_uv @ m - c)[:, None] * m
    prm = _levels(rg, mpp)
    alb = {"top": rg.uniform(0.85, 1.0), "wall": rg.uniform(0.9, 1.3), "side": rg.uniform(0.8, 1.2),
           "table": rg.uniform(0.12, 0.25)}
    tex = make_texture(texture, rg, uv_min_mm=fov_uv.min(0), uv_max_mm=fov_uv.max(0), texel_mm=mpp / SUPER,
                       rims_uv=[(*cc, r) for cc, r in zip(centres, radii)], line_uv=(m, min(c, 1e3)))
    geom = PlateGeometry(normal=frame.normal, d_mm=frame.d_mm, thickness_mm=frame.thickness_mm,
                         origin_mm=frame.origin_mm, e_u=frame.e_u, e_v=frame.e_v, edge_normal_uv=m, edge_offset_mm=c,
                         hole_centres_uv_mm=centres, hole_radii_mm=radii, albedo_levels={k: alb[k] for k in LABELS},
                         texture=tex)
    if step is not None:
        geom, keep = _stepped_geometry(geom, camera, *step)
        step = (step[0], step[1], step[2][keep])
    prm.update({"albedo_" + k: v for k, v in alb.items()}, cloud_pitch_drawn_mm=prm["cloud_pitch_mm"],
               max_cloud_points=2_000_000)
    image, cloud, facts = render_plate(camera, geom, prm, rng_for(seed, 5000 + 2 * index + (0 if target else 1)))
    truth = P.truth_record(geom if step is None else geom.lower, camera, prm, mpp_scale=np.array([mpp, mpp, mpp]),
                           seed=seed, noise_seed=seed,
                           texture=texture, drawn={"view": index, "target": target}, cloud_facts=facts, n_edge_px=0)
    if target:
        truth["lines"], truth["critical_dimensions"] = [], []
    if step is not None:
        h_step, c2, level = step
        n = np.asarray(geom.normal, float)
        for hole, lv in zip(truth["holes"], level):
            hole["level"] = int(lv)
            if lv:
                hole["center_mm"] = np.asarray(hole["center_mm"], float) + h_step * n
                hole["center_px"] = camera.project(hole["center_mm"][None])[0]
        truth["hole_centers_px"] = [h["center_px"] for h in truth["holes"]]
        p_b, d_b = geom.lower.boundary_line()
        p_s, d_s = geom.upper.boundary_line()
        truth["lines"] = [{"index": 0, "point_mm": p_b, "direction": d_b, "outward_normal": geom.lower.edge_normal_mm,
                           "description": "outer top edge of the lower level; the table beyond it"},
                          {"index": 1, "point_mm": p_s, "direction": d_s, "outward_normal": geom.upper.edge_normal_mm,
                           "description": "top edge of the step: the upper level on the side opposite outward_normal"}]
        truth["relief"] = {"kind": "step", "step_mm": h_step, "upper_plane": {"normal": n, "d_mm": geom.upper.d_mm}}
    truth["generator"] = "fusedge.sim.calibration extrinsics"
    return RigView(image=image, cloud_mm=cloud, truth=truth)


def write_rig_view(view: RigView, camera: SimCamera, out_dir) -> dict:
    """``image.png``, ``cloud.ply``, ``calib.json`` (the true rig calibration) and ``truth.json``."""
    from fusedge.sim._ply import ply_bytes

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("output path exists and is not a folder", path=out)
    ok, png = cv2.imencode(".png", view.image)
    files = {"image": write_bytes_atomic(out / "image.png", png.tobytes()),
             "cloud": write_bytes_atomic(out / "cloud.ply", ply_bytes(view.cloud_mm, comment="fusedge sim calibration, sensor frame, mm"))}
    for key, obj in (("calib", camera.to_calib_dict()), ("truth", view.truth)):
        files[key] = write_bytes_atomic(out / f"{key}.json", (json.dumps(jsonable(obj), indent=2) + "\n").encode())
    return files


def sim_extrinsics_files(out, *, seed=0, n_views=10, n_parts=0, image_size=(1200, 900), relief="flat",
                         step_mm=STEP_HEIGHT_MM) -> dict:
    """``fusedge sim calibration extrinsics``: ``view_NN/`` drilled calibration plates (``relief``:
    ``flat`` or ``step``, see :func:`simulate_rig_plate`) and ``part_NN/`` plates to measure, all seen by
    one rig; ``cam.json`` (the true intrinsics), ``truth.json`` (the true camera-to-sensor pose)."""
    if relief not in ("flat", "step"):
        raise InputError(f"relief must be flat or step, got {relief!r}", path="--relief")
    if not 1 <= int(n_views) <= 60 or not 0 <= int(n_parts) <= 60:
        raise InputError(f"views must be 1-60 and parts 0-60, got {n_views} and {n_parts}", path="--views")
    w, h = (int(v) for v in image_size)
    if not (320 <= w <= 4096 and 240 <= h <= 4096):
        raise InputError(f"image size {w} x {h} is outside 320 x 240 - 4096 px", path="--image-size")
    cam, rig = draw_rig(seed, (w, h))
    out = Path(out)
    files = []
    for i in range(int(n_views)):
        files += list(write_rig_view(simulate_rig_plate(cam, seed, i, target=True, rig=rig, relief=relief,
                                                                   step_mm=step_mm), cam, out / f"view_{i:02d}").values())
    for i in range(int(n_parts)):
        part = simulate_rig_plate(cam, seed, i, target=False, rig=rig, texture=("fibre", "plain", "shiny")[i % 3])
        files += list(write_rig_view(part, cam, out / f"part_{i:02d}").values())
    intr = {"image_size": [w, h], "K": cam.K, "dist": cam.dist}
    files.append(write_bytes_atomic(out / "cam.json", (json.dumps(jsonable(intr), indent=2) + "\n").encode()))
    truth = {"schema_version": 1, "generator": "fusedge.sim.calibration extrinsics", "seed": int(seed),
             "calibration": cam.to_calib_dict(), "rig": rig, "relief": relief, "frame": "X_cam = R X_sensor + t, mm"}
    files.append(write_bytes_atomic(out / "truth.json", (json.dumps(jsonable(truth), indent=2) + "\n").encode()))
    return {"schema_version": 1, "seed": seed, "n_views": int(n_views), "n_parts": int(n_parts),
            "calibration": truth["calibration"], "files": [str(p) for p in files],
            "summary": f"rig seed {seed}: {n_views} calibration plate view(s), {n_parts} part(s), {w} x {h} px, "
                       f"{rig['mm_per_px'] * 1000:.1f} um/px, camera tilt {rig['camera_tilt_deg']:.1f} deg"}


# --- laser: the sheet-of-light scanner of `fusedge sim laser`, a flat board at several poses ------------

LASER_BOARD = BoardSpec("checkerboard", (13, 9), 10.0)


def _stripe_on_plane(rig, n_board_w, d_board_w, y0, board_w_from, albedo_fn, rng, *, sigma_px=1.3, peak=300.0,
                     ambient=12.0, noise=2.0, speckle=0.15):
    """A stripe frame of the sheet at ``y0`` on the plane ``n . X = d`` (world), lit only on the board."""
    import cv2 as _cv2

    w, h = rig.image_size
    n_l, d_l = rig.laser_plane_world(y0)
    # the line where the sheet meets the board plane: direction n_l x n_b through a point of both
    u = np.cross(n_l, n_board_w)
    u /= np.linalg.norm(u)
    A = np.stack([n_l, n_board_w, u])
    p0 = np.linalg.solve(A, np.array([d_l, d_board_w, 0.0]))
    s = np.arange(-200.0, 200.0, 0.05)
    P = p0 + s[:, None] * u
    xy_b = board_w_from(P)  # board-frame coordinates of the lit points
    alb = albedo_fn(xy_b)
    on = alb != BACKGROUND
    P, alb = P[on], alb[on]
    img = np.zeros((h, w))
    if len(P):
        uv = rig.project(P)
        ok = (uv[:, 0] > -3) & (uv[:, 0] < w + 2) & (uv[:, 1] > -3) & (uv[:, 1] < h + 2)
        uv, alb = uv[ok], alb[ok]
        seg = np.r_[np.linalg.norm(np.diff(uv, axis=0), axis=1), 0.0] if len(uv) > 1 else np.ones(len(uv))
        seg[-1] = seg[-2] if len(seg) > 1 else 1.0
        r = int(np.ceil(3.5 * sigma_px))
        d = np.arange(-r, r + 1)
        cu, cv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        gu = np.exp(-((cu[:, None] + d - uv[:, :1]) ** 2) / (2 * sigma_px ** 2))
        gv = np.exp(-((cv[:, None] + d - uv[:, 1:]) ** 2) / (2 * sigma_px ** 2))
        val = (peak * alb * seg / (np.sqrt(2 * np.pi) * sigma_px))[:, None, None] * gv[:, :, None] * gu[:, None, :]
        rr = cv[:, None, None] + d[None, :, None]
        cc = cu[:, None, None] + d[None, None, :]
        rr, cc = np.broadcast_to(rr, val.shape), np.broadcast_to(cc, val.shape)
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        img = np.bincount((rr * w + cc)[inside], weights=val[inside], minlength=w * h).reshape(h, w)
    if speckle > 0:
        sp = _cv2.GaussianBlur(rng.normal(0.0, 1.0, size=img.shape).astype(np.float32), (0, 0), 0.7)
        img = img * np.clip(1.0 + speckle * sp / (sp.std() + 1e-12), 0.2, None)
    img = img + ambient + rng.normal(0.0, noise, size=img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def laser_board_poses(rng, n_poses: int) -> list:
    """World-from-board poses (R, t) of the flat board: first lying on the platform, then raised
    15-45 mm and tilted 6-15 deg about a random horizontal axis (all parallel with n_poses = 1)."""
    x0, y0, x1, y1 = LASER_BOARD.extent_mm()
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    out = []
    for k in range(n_poses):
        yaw = _rot([0, 0, 1.0], np.radians(rng.uniform(-10, 10)))
        if k == 0:
            R, z = yaw, 0.0
        else:
            a = rng.uniform(0, 2 * np.pi)
            R = _rot([np.cos(a), np.sin(a), 0.0], np.radians(rng.uniform(6, 15))) @ yaw
            z = rng.uniform(15.0, 45.0)
        t = np.array([*rng.uniform(-8, 8, 2), z]) - R @ c
        out.append((R, t))
    return out


def sim_laser_calibration_files(out, *, seed=0, n_poses=3, n_frames=250, frame_indices=(95, 110, 125, 140),
                                y_range_mm=(-105.0, 95.0), image_size=(640, 480), field_mm=230.0) -> dict:
    """``fusedge sim calibration laser``: ``pose_NN/`` folders (``board.png`` under ambient light,
    stripe frames ``frame_KKK.png`` of the sheet at scan positions ``frame_indices`` of a
    ``n_frames`` scan, ``scan.json``), ``board.toml``, ``cam.json`` (the true intrinsics) and
    ``truth.json`` (the rig's true laser planes), for the rig of ``fusedge sim laser``."""
    from fusedge.sim.laser import make_rig

    if not 1 <= int(n_poses) <= 12:
        raise InputError(f"poses must be 1-12, got {n_poses}", path="--poses")
    if not all(0 <= int(k) < n_frames for k in frame_indices) or len(set(frame_indices)) < 1:
        raise InputError(f"frame indices must lie in 0..{n_frames - 1}", path="--frame-indices")
    rig = make_rig(image_size=image_size, field_mm=field_mm)
    ys = np.linspace(y_range_mm[0], y_range_mm[1], n_frames)
    cam = SimCamera(K=rig.K, dist=rig.dist, R=np.eye(3), t=np.zeros(3), image_size=rig.image_size)
    rng = rng_for(seed, 21)
    poses = laser_board_poses(rng, int(n_poses))
    out = Path(out)
    files = []
    for j, (Rwb, twb) in enumerate(poses):
        Rcb = rig.R_cam_from_world @ Rwb
        tcb = rig.R_cam_from_world @ twb + rig.t_cam_from_world
        img = render_board(cam, LASER_BOARD, Rcb, tcb, exposure_gl=200.0, blur_sigma_px=0.8, noise_sigma_gl=1.5,
                           rng=rng_for(seed, 100 + j))
        d = out / f"pose_{j:02d}"
        ok, png = cv2.imencode(".png", img)
        files.append(write_bytes_atomic(d / "board.png", png.tobytes()))
        n_b = Rwb[:, 2]
        frames = []
        for k in frame_indices:
            fr = _stripe_on_plane(rig, n_b, float(n_b @ twb), float(ys[k]), lambda P: ((P - twb) @ Rwb)[:, :2],
                                  LASER_BOARD.albedo, rng_for(seed, 1000 + 100 * j + int(k)))
            ok, png = cv2.imencode(".png", fr)
            files.append(write_bytes_atomic(d / f"frame_{int(k):03d}.png", png.tobytes()))
            frames.append({"file": f"frame_{int(k):03d}.png", "index": int(k)})
        scan = {"schema_version": 1, "board_image": "board.png", "frames": frames}
        files.append(write_bytes_atomic(d / "scan.json", (json.dumps(scan, indent=1) + "\n").encode()))
    files.append(write_bytes_atomic(out / "board.toml", LASER_BOARD.toml().encode()))
    intr = {"image_size": list(rig.image_size), "K": rig.K, "dist": rig.dist}
    files.append(write_bytes_atomic(out / "cam.json", (json.dumps(jsonable(intr), indent=2) + "\n").encode()))
    n_p = rig.R_cam_from_world @ np.array([0.0, 0.0, 1.0])
    planes = [rig.plane_to_cam(*rig.laser_plane_world(float(y))) for y in ys]
    truth = {"schema_version": 1, "generator": "fusedge.sim.calibration laser", "seed": int(seed),
             "n_frames": int(n_frames), "platform_plane_cam": [*n_p.tolist(), float(n_p @ rig.t_cam_from_world)],
             "laser_plane_cam": planes, "board_poses_world": [{"R": R, "t": t} for R, t in poses],
             "frame": "planes n . X_cam = d, mm; board pose X_world = R X_board + t"}
    files.append(write_bytes_atomic(out / "truth.json", (json.dumps(jsonable(truth), indent=1) + "\n").encode()))
    return {"schema_version": 1, "seed": seed, "n_poses": len(poses), "files": [str(p) for p in files],
            "summary": f"laser rig of `fusedge sim laser`: {len(poses)} board pose(s), stripe frames "
                       f"{', '.join(str(k) for k in frame_indices)} of {n_frames}"}


# --- fringe: a camera-projector head (the rig of `fusedge sim fringe`), a board under both axes' fringes ---

FRINGE_PERIODS_PX = (16.0, 128.0, 1200.0)


def draw_fringe_rig(seed: int, image_size=(640, 480), *, mm_per_px: float = 0.05, distance_mm: float = 200.0,
                    projector_resolution=(1024, 768), triangulation_deg: float = 20.0) -> tuple:
    """The head of ``fusedge sim fringe`` with drawn lens and projector parameters.

    The camera sits at the origin looking along +z, ``f = distance / mm_per_px``, the principal point
    within 1 % of the image centre, k1 in +-0.08, k2 in +-0.03, p1, p2 in +-2e-4; the projector's
    centre is displaced by ``distance tan(triangulation)`` along x (and a tenth of that along -y), it
    looks at the camera's axis at ``distance`` and lights 1.25 x the camera's field (as
    ``fusedge sim fringe`` places it), its k1 in +-0.04; the projector's gamma in 1.8-2.6.
    Returns (camera SimCamera, projector SimCamera with ``X_proj = R X_cam + t``, drawn parameters).
    """
    from fusedge.sim.fringe import _look_at

    rc = rng_for(seed, 31)
    w, h = (int(v) for v in image_size)
    f = distance_mm / mm_per_px
    pp = np.array([(w - 1) / 2, (h - 1) / 2]) + rc.uniform(-0.01, 0.01, 2) * np.array([w, h])
    K = np.array([[f, 0, pp[0]], [0, f * (1 + rc.uniform(-3e-4, 3e-4)), pp[1]], [0, 0, 1.0]])
    dist = np.array([rc.uniform(-0.08, 0.08), rc.uniform(-0.03, 0.03), *rc.uniform(-2e-4, 2e-4, 2), 0.0])
    camera = SimCamera(K=K, dist=dist, R=np.eye(3), t=np.zeros(3), image_size=(w, h))
    wp, hp = (int(v) for v in projector_resolution)
    base = distance_mm * np.tan(np.deg2rad(triangulation_deg))
    centre = np.array([base, -0.1 * base, 0.0])
    Rp, tp = _look_at(centre, np.array([0.0, 0.0, distance_mm]))
    fov = 1.25 * max(w, h) * mm_per_px
    fp = min(wp, hp) * np.linalg.norm(centre - [0, 0, distance_mm]) / fov
    Kp = np.array([[fp, 0, (wp - 1) / 2 + rc.uniform(-8, 8)], [0, fp, (hp - 1) / 2 + rc.uniform(-8, 8)], [0, 0, 1.0]])
    pdist = np.array([rc.uniform(-0.04, 0.04), 0.0, 0.0, 0.0, 0.0])
    projector = SimCamera(K=Kp, dist=pdist, R=Rp, t=tp, image_size=(wp, hp))
    prm = {"mm_per_px": mm_per_px, "distance_mm": distance_mm, "triangulation_deg": triangulation_deg,
           "gamma": float(rc.uniform(1.8, 2.6))}
    return camera, projector, prm


def fringe_frame_list(axis: str, periods=FRINGE_PERIODS_PX, steps: int = 4, prefix: str = "") -> list[dict]:
    """The frames of one coded axis: ``{file, axis, period_px, steps, shift_index}`` (FRINGE.json schema)."""
    return [{"file": f"{prefix}p{int(p):04d}_s{k}.png", "axis": axis, "period_px": float(p), "steps": int(steps),
             "shift_index": k} for p in periods for k in range(steps)]


def fringe_board_poses(rng, camera: SimCamera, projector: SimCamera, board: BoardSpec, n_views: int, *,
                       distance_mm: float, depth_mm: float = 8.0, tilt_deg=(10.0, 35.0), parallel: bool = False) -> list:
    """Board poses around the working distance (+-``depth_mm``), tilted ``tilt_deg`` about a random
    in-plane axis (all the same with ``parallel``), rolled at random, every corner inside the camera's
    and the projector's images (3 % margin) and the board facing both."""
    w, h = camera.image_size
    x0, y0, x1, y1 = board.extent_mm()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    feats = board.features_mm()
    fixed = rng.uniform(0, 2 * np.pi)
    poses, tries = [], 0
    pc_centre = projector.centre_mm
    while len(poses) < n_views:
        tries += 1
        if tries > 500 * n_views:
            raise InputError(f"cannot place {n_views} board views seen by camera and projector", path="--views")
        R = _tilted_rotation(rng, fixed, parallel, tilt_deg)
        z = distance_mm + (0.0 if parallel else rng.uniform(-depth_mm, depth_mm))
        target = np.array([rng.uniform(0.35, 0.65) * w, rng.uniform(0.35, 0.65) * h])
        ray = np.array([(target[0] - camera.K[0, 2]) / camera.K[0, 0], (target[1] - camera.K[1, 2]) / camera.K[1, 1], 1.0])
        t = ray * z - R @ centre
        n = R[:, 2]
        if (n @ (-t)) * (n @ (pc_centre - t)) <= 0:  # camera and projector on the same side of the board
            continue
        X = feats @ R.T + t
        if _inside_image(camera, X, 0.03) and _inside_image(projector, X, 0.03):
            poses.append((R, t))
    return poses


def _fringe_board_terms(camera: SimCamera, projector: SimCamera, board: BoardSpec, R, t, *, ss: int, ambient: float,
                        gain: float):
    """Per pixel centre and per sub-sample of the pixels at an albedo or shadow edge: ``c0, c1`` (the
    intensity is ``c0 + c1 v ** gamma``, as in :mod:`fusedge.sim.fringe`) and the projector pixel
    ``(u_p, v_p)`` of the board point seen. Returns (centre terms (H W, 4), edge pixel indices,
    sub-sample terms (n_edge, ss^2, 4))."""
    w, h = camera.image_size
    xy, J = _camera_rays(np.ascontiguousarray(camera.K).tobytes(), np.ascontiguousarray(camera.dist).tobytes(), w, h)
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    o = -R.T @ t
    n_cam = R[:, 2] if R[:, 2] @ t < 0 else -R[:, 2]  # board normal toward the camera
    pc = projector.centre_mm
    wp, hp = projector.image_size

    def terms(xy_n):
        x, y = xy_n[:, 0], xy_n[:, 1]
        dz = R[0, 2] * x + R[1, 2] * y + R[2, 2]
        s = -o[2] / dz
        hit = np.stack([o[0] + s * (R[0, 0] * x + R[1, 0] * y + R[2, 0]),
                        o[1] + s * (R[0, 1] * x + R[1, 1] * y + R[2, 1])], axis=1)
        front = s > 0
        alb = np.where(front, board.albedo(hit), 0.0)
        X = np.stack([x, y, np.ones_like(x)], axis=1) * np.where(front, s, 1.0)[:, None]
        to_p = pc - X
        cosi = (to_p @ n_cam) / np.linalg.norm(to_p, axis=1)
        Xp = X @ projector.R.T + projector.t
        inside = Xp[:, 2] > 0
        uvp = projector.normalised_to_pixel(projector.distort(Xp[:, :2] / np.where(inside, Xp[:, 2], 1.0)[:, None]))
        inside &= (uvp[:, 0] >= -0.5) & (uvp[:, 0] <= wp - 0.5) & (uvp[:, 1] >= -0.5) & (uvp[:, 1] <= hp - 0.5)
        lit = front & inside & (cosi > 0)
        c0 = 255.0 * alb * ambient
        c1 = np.where(lit, 255.0 * alb * gain * np.maximum(cosi, 0.0), 0.0)
        return np.stack([c0, c1, np.where(lit, uvp[:, 0], 0.0), np.where(lit, uvp[:, 1], 0.0)], axis=1)

    centre = terms(xy)
    code = (centre[:, 0] * 1000 + (centre[:, 1] > 0)).reshape(h, w).astype(np.float32)
    edge = (cv2.dilate(code, np.ones((3, 3))) != cv2.erode(code, np.ones((3, 3)))).ravel()
    idx = np.flatnonzero(edge)
    offs = subpixel_offsets(ss)
    Js = J[idx]
    sub = np.stack([xy[idx, None, 0] + Js[:, None, 0, 0] * offs[:, 0] + Js[:, None, 0, 1] * offs[:, 1],
                    xy[idx, None, 1] + Js[:, None, 1, 0] * offs[:, 0] + Js[:, None, 1, 1] * offs[:, 1]], axis=2)
    return centre, idx, terms(sub.reshape(-1, 2)).reshape(idx.size, ss * ss, 4)


def render_fringe_board(camera: SimCamera, projector: SimCamera, board: BoardSpec, R, t, patterns, *, gamma: float,
                        rng: np.random.Generator, ss: int = 4, ambient: float = 0.08, gain: float = 0.9,
                        blur_sigma_px: float = 0.6, noise_sigma_gl: float = 1.0) -> list:
    """Images of the board at pose (R, t) under ``patterns``: ``("white",)`` (the projector fully on),
    ``("level", v)`` (a uniform grey level v in [0, 1]) or ``(axis, period_px, shift_index, steps)``
    (frame ``k`` shows ``v = (1 + cos(2 pi u / p - 2 pi k / N)) / 2`` along projector axis ``u``); the
    projector emits ``v ** gamma``; the fringe simulator's camera PSF, noise and 8-bit quantisation."""
    w, h = camera.image_size
    centre, idx, sub = _fringe_board_terms(camera, projector, board, R, t, ss=ss, ambient=ambient, gain=gain)

    def radiance(T, pat):
        if pat[0] == "white":
            v = np.ones(len(T))
        elif pat[0] == "level":
            v = np.full(len(T), float(pat[1]))
        else:
            axis, p, k, n = pat
            u = T[:, 2] if axis == "x" else T[:, 3]
            v = 0.5 * (1.0 + np.cos(2 * np.pi * u / p - 2 * np.pi * k / n))
        return T[:, 0] + T[:, 1] * v ** gamma

    out = []
    for pat in patterns:
        img = radiance(centre, pat)
        img[idx] = radiance(sub.reshape(-1, 4), pat).reshape(idx.size, -1).mean(axis=1)
        out.append(expose(img.reshape(h, w), blur_sigma_px=blur_sigma_px, noise_sigma_gl=noise_sigma_gl,
                          shot_gain_gl=0.0, rng=rng))
    return out


def fringe_rig_calibration(camera: SimCamera, projector: SimCamera, gamma, frames) -> dict:
    """The rig's true FRINGE.json (triangulation kind) for ``frames`` (one axis's frame list)."""
    axis = frames[0]["axis"]
    return {"kind": "triangulation",
            "camera": {"image_size": list(camera.image_size), "K": camera.K.tolist(), "dist": camera.dist.tolist()},
            "projector": {"resolution": list(projector.image_size), "K": projector.K.tolist(),
                          "dist": projector.dist.tolist(), "R": projector.R.tolist(), "t": projector.t.tolist()},
            "pattern": {"axis": axis, "gamma": gamma},
            "frames": [{k: f[k] for k in ("file", "period_px", "steps", "shift_index")} for f in frames]}


def fringe_board_for(camera: SimCamera, distance_mm: float) -> BoardSpec:
    """An 11 x 8 inner-corner checkerboard whose corners span about 65 % of the camera's field width at
    the working distance (squares to 0.25 mm)."""
    fov_mm = camera.image_size[0] * distance_mm / camera.K[0, 0]
    return BoardSpec("checkerboard", (11, 8), float(max(0.5, round(0.65 * fov_mm / 10 * 4) / 4)))


def sim_fringe_calibration_files(out, *, seed=0, n_views=8, n_parts=0, image_size=(640, 480), mm_per_px=0.05,
                                 steps=4, periods=FRINGE_PERIODS_PX, ramp_levels=0, parallel=False,
                                 noise_sigma_gl=1.0, phase_noise_mm=None) -> dict:
    """``fusedge sim calibration fringe``: ``view_NN/`` folders, each a board pose of one camera-projector
    head with ``board.png`` (projector white), the fringe frames of both projector axes
    (``x_pPPPP_sK.png``, ``y_pPPPP_sK.png``), optionally a grey ramp (``ramp_LL.png``) and
    ``capture.json``; ``part_NN/`` plates of ``fusedge sim fringe`` rendered with the same head (and
    their true FRINGE.json); ``board.toml``; ``truth.json`` (the head's true FRINGE.json, board poses)."""
    if not 1 <= int(n_views) <= 40 or not 0 <= int(n_parts) <= 40:
        raise InputError(f"views must be 1-40 and parts 0-40, got {n_views} and {n_parts}", path="--views")
    w, h = (int(v) for v in image_size)
    if not (160 <= w <= 4096 and 120 <= h <= 4096):
        raise InputError(f"image size {w} x {h} is outside 160 x 120 - 4096 px", path="--image-size")
    if not 0 <= int(ramp_levels) <= 64 or int(ramp_levels) == 1:
        raise InputError(f"ramp levels must be 0 (none) or 2-64, got {ramp_levels}", path="--ramp")
    camera, projector, rig = draw_fringe_rig(seed, (w, h), mm_per_px=mm_per_px)
    gamma = rig["gamma"]
    board = fringe_board_for(camera, rig["distance_mm"])
    poses = fringe_board_poses(rng_for(seed, 32), camera, projector, board, int(n_views),
                               distance_mm=rig["distance_mm"], parallel=parallel)
    frames = fringe_frame_list("x", periods, steps, "x_") + fringe_frame_list("y", periods, steps, "y_")
    levels = np.linspace(0.0, 1.0, int(ramp_levels)) if ramp_levels else []
    ramp = [{"file": f"ramp_{i:02d}.png", "level": float(v)} for i, v in enumerate(levels)]
    patterns = [("white",)] + [(f["axis"], f["period_px"], f["shift_index"], f["steps"]) for f in frames] + \
        [("level", r["level"]) for r in ramp]
    names = ["board.png"] + [f["file"] for f in frames] + [r["file"] for r in ramp]
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError("output path exists and is not a folder", path=out)
    files = []
    for j, (R, t) in enumerate(poses):
        imgs = render_fringe_board(camera, projector, board, R, t, patterns, gamma=gamma, rng=rng_for(seed, 3300 + j),
                                   noise_sigma_gl=noise_sigma_gl)
        d = out / f"view_{j:02d}"
        for name, img in zip(names, imgs):
            ok, png = cv2.imencode(".png", img)
            files.append(write_bytes_atomic(d / name, png.tobytes()))
        cap = {"schema_version": 1, "board_image": "board.png", "projector_resolution": list(projector.image_size),
               "frames": frames, **({"ramp": ramp} if ramp else {})}
        files.append(write_bytes_atomic(d / "capture.json", (json.dumps(cap, indent=1) + "\n").encode()))
    true_cal = fringe_rig_calibration(camera, projector, gamma, fringe_frame_list("x", periods, steps, "x_"))
    for i in range(int(n_parts)):
        from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation

        sim = simulate_fringe(seed * 100 + i, texture=("plain", "fibre", "shiny")[i % 3], calibration=true_cal,
                              distance_mm=rig["distance_mm"], noise_gl=noise_sigma_gl, phase_noise_mm=phase_noise_mm)
        files += list(write_fringe_simulation(sim, out / f"part_{i:02d}").values())
    files.append(write_bytes_atomic(out / "board.toml", board.toml().encode()))
    truth = {"schema_version": 1, "generator": "fusedge.sim.calibration fringe", "seed": int(seed),
             "calibration": true_cal, "rig": rig, "board": {"size": list(board.size), "square_mm": board.square_mm},
             "views": [{"folder": f"view_{j:02d}", "R": R, "t": t} for j, (R, t) in enumerate(poses)],
             "frame": "camera frame, mm; X_proj = R X_cam + t; board pose X_cam = R X_board + t"}
    files.append(write_bytes_atomic(out / "truth.json", (json.dumps(jsonable(truth), indent=1) + "\n").encode()))
    base = np.linalg.norm(projector.centre_mm)
    return {"schema_version": 1, "seed": seed, "n_views": len(poses), "n_parts": int(n_parts),
            "calibration": true_cal, "files": [str(p) for p in files],
            "summary": f"fringe head seed {seed}: {len(poses)} board view(s) ({board.size[0]} x {board.size[1]} corners, "
                       f"{board.square_mm:g} mm), {n_parts} part(s), {w} x {h} px camera, projector "
                       f"{projector.image_size[0]} x {projector.image_size[1]}, baseline {base:.1f} mm, gamma {gamma:.3f}"}
