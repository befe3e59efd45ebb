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
        az = fixed_axis if parallel else rng.uniform(0, 2 * np.pi)
        tilt = np.deg2rad(np.mean(tilt_deg) if parallel else rng.uniform(*tilt_deg))
        Rt = _rot([np.cos(az), np.sin(az), 0.0], tilt)
        Rr = _rot([0, 0, 1.0], 0.0 if parallel else rng.uniform(-np.pi, np.pi))
        R = Rt @ Rr
        z = f * span / (rng.uniform(*fill) * w)
        target = np.array([rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h])
        ray = np.array([(target[0] - camera.K[0, 2]) / f, (target[1] - camera.K[1, 2]) / camera.K[1, 1], 1.0])
        t = ray * z - R @ centre
        pc = feats @ R.T + t
        if np.any(pc[:, 2] <= 0.2 * z):
            continue
        cam_v = SimCamera(K=camera.K, dist=camera.dist, R=R, t=t, image_size=camera.image_size)
        uv = cam_v.project(feats)
        margin = 0.03 * w
        if np.all((uv[:, 0] > margin) & (uv[:, 0] < w - margin) & (uv[:, 1] > margin) & (uv[:, 1] < h - margin)):
            poses.append((R, t))
    return poses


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
