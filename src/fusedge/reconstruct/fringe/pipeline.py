"""Fringe frames -> projector coordinate -> cloud, depth, texture, quality, calibration.

``decode_fringes`` turns the frame stacks into an absolute projector coordinate per camera pixel
with a quality mask; ``reconstruct_fringe`` adds the geometry (triangulation or reference plane);
``write_fringe_outputs`` writes ``cloud.ply``, ``depth.tiff``, ``texture.png``, ``quality.png``
and ``calib.json`` atomically.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fusedge.errors import InputError, NothingFoundError
from fusedge.io._atomic import atomic_path, write_json_atomic
from fusedge.reconstruct.fringe.calib import FrameSpec, FringeCalibration
from fusedge.reconstruct.fringe.phase import gamma_phase_error, quality_mask, temporal_unwrap, wrapped_phase
from fusedge.reconstruct.fringe.triangulation import camera_ray_grid, depth_from_reference, triangulate_fast


@dataclass(frozen=True)
class DecodedFringes:
    """Per-pixel decoding of a multi-period phase-shift set (all arrays (H, W)).

    Attributes
    ----------
    coordinate_px : float32, absolute projector coordinate along the coded axis (NaN outside mask)
    modulation : float32, fringe amplitude B of the finest period (grey levels)
    texture : float32, mean intensity A of the finest period's frames (the 2-D image)
    mask : bool, trustworthy pixels
    order_residual : float32, temporal-unwrapping consistency (fringe orders)
    saturated, discontinuity : bool
    method : str, unwrapping method
    recovered : bool, partly saturated pixels decoded from their unsaturated frames (any period)
    """

    coordinate_px: np.ndarray
    modulation: np.ndarray
    texture: np.ndarray
    mask: np.ndarray
    order_residual: np.ndarray
    saturated: np.ndarray
    discontinuity: np.ndarray
    method: str
    recovered: np.ndarray | None = None


@dataclass(frozen=True)
class FringeReconstruction:
    """Result of :func:`reconstruct_fringe`.

    Attributes
    ----------
    depth_mm : ndarray (H, W) float32
        Camera-frame depth Z (mm), NaN where masked.
    rays : ndarray (2, H, W) float32
        Undistorted normalised coordinates (x, y) of each pixel: the point is ``Z (x, y, 1)``.
    decoded : DecodedFringes
    stats : dict
        Counts and timings (s).
    """

    depth_mm: np.ndarray
    rays: np.ndarray
    decoded: DecodedFringes
    stats: dict = field(default_factory=dict)

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.depth_mm)

    @property
    def points_mm(self) -> np.ndarray:
        """(H, W, 3) float64 camera-frame points (mm), NaN where masked."""
        z = self.depth_mm.astype(np.float64)
        return np.stack([self.rays[0] * z, self.rays[1] * z, z], axis=-1)

    def to_dict(self) -> dict:
        """The counts and timings (``stats``) and the depth range of the valid pixels (mm)."""
        d = self.depth_mm[np.isfinite(self.depth_mm)]
        return {"stats": dict(self.stats), "depth_min_mm": float(d.min()), "depth_max_mm": float(d.max())}

    def cloud_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid points only: ((N, 3) float64 mm in row-major pixel order, (N,) flat pixel index)."""
        idx = np.flatnonzero(self.mask)
        z = self.depth_mm.ravel()[idx].astype(np.float64)
        pts = np.column_stack([self.rays[0].ravel()[idx] * z, self.rays[1].ravel()[idx] * z, z])
        return pts, idx


def _discontinuities(coord: np.ndarray, valid: np.ndarray, *, jump_factor: float, edge_px: int,
                     ignore: np.ndarray | None = None) -> np.ndarray:
    """Pixels within ``edge_px`` of a jump of the coordinate or of a masked pixel (mixed 'flying'
    pixels at depth steps and shadow edges)."""
    # ``ignore`` (saturated pixels): neither compared with their neighbours nor eroded around
    use = valid if ignore is None else valid & ~ignore
    c = np.where(use, coord, np.float32(np.nan))
    g = np.zeros(c.shape, np.float32)
    for axis in (0, 1):
        d = np.abs(np.diff(c, axis=axis))
        d = np.nan_to_num(d, nan=0.0)
        if axis == 0:
            g[1:] = np.maximum(g[1:], d)
            g[:-1] = np.maximum(g[:-1], d)
        else:
            g[:, 1:] = np.maximum(g[:, 1:], d)
            g[:, :-1] = np.maximum(g[:, :-1], d)
    typical = np.median(g[use]) if use.any() else 0.0
    # a jump, or a masked neighbour (the other side of a step is often shadowed or inconsistent)
    jump = (g > jump_factor * max(typical, 0.05)) | ~valid
    k = 2 * edge_px + 1
    jump = cv2.dilate(jump.astype(np.uint8), np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0) > 0
    return jump & use


def decode_fringes(stacks: dict, *, coordinate_range_px: float, gamma: float | None = None,
                   saturation_level: float | None = None, min_modulation: float = 6.0,
                   max_order_residual: float = 0.25, method: str = "auto", jump_factor: float = 4.0,
                   edge_px: int = 1) -> DecodedFringes:
    """Decode frame stacks ``{period_px: (N, H, W)}`` into an absolute projector coordinate.

    Parameters
    ----------
    stacks : dict
        Per period, the N frames in shift order (k = 0..N-1).
    coordinate_range_px : float
        Projector resolution along the coded axis.
    gamma : float or None
        Projector gamma, compensated in the wrapped phase (LUT inversion).
    saturation_level : float or None
        Grey level at which a frame counts as saturated (masked).
    min_modulation : float
        Minimum fringe amplitude (grey levels) of the finest period (shadows, dark spots).
    max_order_residual : float
        Temporal-unwrapping consistency limit (fringe orders).
    jump_factor, edge_px : float, int
        A coordinate jump larger than ``jump_factor`` x the median 4-neighbour difference marks a
        depth step; pixels within ``edge_px`` (chessboard distance) of a step or of a masked pixel
        are masked too, which removes the mixed pixels whose blur footprint straddles the step
        (0 disables).
    """
    if not stacks:
        raise InputError("no fringe frames")
    shapes = {np.asarray(s).shape[1:] for s in stacks.values()}
    if len(shapes) != 1:
        raise InputError(f"fringe frames differ in size: {sorted(shapes)}")
    phases = {}
    sat = None
    finest = min(stacks)
    for p, st in stacks.items():
        # coarse periods only fix fringe orders: their modulation is not needed (a shadow or a dark
        # spot shows in the finest period's modulation, a bad coarse phase in the order residual),
        # and their gamma error only when it is large (N = 3: 0.29 rad at gamma 2.2; N = 4: 0.01)
        fine = p == finest
        g = gamma if (fine or (gamma is not None and gamma_phase_error(gamma, st.shape[0]) > 0.02)) else None
        w = wrapped_phase(st, saturation_level=saturation_level, gamma=g, modulation=fine)
        phases[p] = w.phase
        sat = w.saturated if sat is None else sat | w.saturated
        recov = w.recovered if p == next(iter(stacks)) else recov | w.recovered
        if fine:
            mod, tex = w.modulation, w.mean
    un = temporal_unwrap(phases, coordinate_range_px=coordinate_range_px, method=method)
    # saturation is checked after the step/edge test: a saturated pixel (a specular spot, a bright
    # fibre) is not a depth step, so its neighbours are kept
    mask = quality_mask(mod, order_residual=un.order_residual, saturated=None, min_modulation=min_modulation,
                        max_order_residual=max_order_residual, coordinate_px=un.coordinate_px,
                        coordinate_range_px=coordinate_range_px)
    if edge_px > 0:
        disc = _discontinuities(un.coordinate_px, mask, jump_factor=jump_factor, edge_px=edge_px, ignore=sat)
        mask &= ~disc
    else:
        disc = np.zeros_like(mask)
    mask &= ~sat
    coord = np.where(mask, un.coordinate_px, np.float32(np.nan))
    return DecodedFringes(coordinate_px=coord, modulation=mod, texture=tex, mask=mask,
                          order_residual=un.order_residual, saturated=sat, discontinuity=disc, method=un.method,
                          recovered=recov & mask)


def _read_frame(path: Path) -> np.ndarray:
    from fusedge.io.images import read_image

    if not path.exists():
        raise InputError("fringe frame not found", path)
    img = read_image(path)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        raise InputError(f"unsupported pixel type {img.dtype}", path)
    return img


def load_stacks(frames_dir, frames: tuple[FrameSpec, ...], *, image_size=None) -> tuple[dict, float | None]:
    """Read the frames of a calibration into ``{period: (N, H, W)}``; returns (stacks, saturation level)."""
    d = Path(frames_dir)
    if not d.is_dir():
        raise InputError("frames folder not found", d)
    groups: dict[float, list] = {}
    for f in frames:
        groups.setdefault(f.period_px, []).append(f)
    # PNG/TIFF decoding releases the GIL: read the frames in parallel
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=4) as ex:
        decoded = dict(zip([f.file for f in frames], ex.map(lambda f: _read_frame(d / f.file), frames)))
    stacks, dtype = {}, None
    for p, fs in groups.items():
        imgs = []
        for f in sorted(fs, key=lambda f: f.shift_index):
            img = decoded[f.file]
            if image_size is not None and (img.shape[1], img.shape[0]) != tuple(image_size):
                raise InputError(f"frame is {img.shape[1]} x {img.shape[0]}, the calibration's camera is "
                                 f"{image_size[0]} x {image_size[1]}", d / f.file)
            if dtype is not None and img.dtype != dtype:
                raise InputError(f"frame is {img.dtype}, the others are {dtype}", d / f.file)
            dtype = img.dtype
            imgs.append(img)
        stacks[p] = np.stack(imgs)
    sat = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(np.dtype(dtype))
    return stacks, sat


def reconstruct_fringe(stacks: dict, calib: FringeCalibration, *, reference_stacks: dict | None = None,
                       saturation_level: float | None = None, min_modulation: float = 6.0,
                       max_order_residual: float = 0.25, method: str = "auto", edge_px: int = 1) -> FringeReconstruction:
    """Frame stacks -> camera-frame points and depth (see :func:`decode_fringes` for the options).

    ``calib.kind == "reference_plane"`` needs ``reference_stacks`` (the reference plane's frames).
    Raises NothingFoundError when no pixel survives the quality mask.
    """
    t0 = time.perf_counter()
    kw = dict(coordinate_range_px=calib.coordinate_range_px, gamma=calib.gamma, saturation_level=saturation_level,
              min_modulation=min_modulation, max_order_residual=max_order_residual, method=method)
    dec = decode_fringes(stacks, edge_px=edge_px, **kw)
    t1 = time.perf_counter()
    h, w = dec.mask.shape
    rays = camera_ray_grid(calib.camera)
    if calib.kind == "triangulation":
        depth = triangulate_fast(rays[0], rays[1], dec.coordinate_px, projector=calib.projector, axis=calib.axis)
    else:
        if reference_stacks is None:
            raise InputError("the reference_plane calibration needs the reference frames")
        ref = decode_fringes(reference_stacks, edge_px=0, **kw)
        m = calib.reference
        depth = depth_from_reference(dec.coordinate_px, ref.coordinate_px, distance_mm=m.distance_mm,
                                     baseline_mm=m.baseline_mm,
                                     projector_px_per_mm=m.projector_px_per_mm).astype(np.float32)
    t2 = time.perf_counter()
    good = np.isfinite(depth)
    n = int(good.sum())
    if n == 0:
        raise NothingFoundError("no pixel has usable fringes (all masked: low modulation, saturation or "
                                "inconsistent phase)")
    stats = {"n_points": n, "valid_fraction": n / (h * w), "n_saturated": int(dec.saturated.sum()),
             "n_recovered": int(dec.recovered.sum()),
             "n_discontinuity": int(dec.discontinuity.sum()), "unwrap_method": dec.method,
             "decode_s": t1 - t0, "geometry_s": t2 - t1}
    return FringeReconstruction(depth_mm=depth, rays=rays, decoded=dec, stats=stats)


def _to_image(a: np.ndarray, dtype) -> np.ndarray:
    top = 65535 if dtype == np.uint16 else 255
    return np.clip(np.rint(np.nan_to_num(a)), 0, top).astype(np.uint16 if top == 65535 else np.uint8)


def write_fringe_outputs(rec: FringeReconstruction, calib: FringeCalibration, out_dir, *, dtype=np.uint8) -> dict:
    """Write cloud.ply, depth.tiff, texture.png, quality.png and calib.json into ``out_dir`` atomically."""
    import tifffile

    from fusedge.io import write_cloud_ply

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    pts, _ = rec.cloud_mm()
    paths["cloud"] = write_cloud_ply(out / "cloud.ply", pts, comment="fusedge reconstruct fringe, camera frame, mm")
    with atomic_path(out / "depth.tiff") as tmp:
        tifffile.imwrite(tmp, rec.depth_mm.astype(np.float32))
    paths["depth"] = out / "depth.tiff"
    for name, img in (("texture", rec.decoded.texture), ("quality", rec.decoded.modulation)):
        with atomic_path(out / f"{name}.png") as tmp:
            if not cv2.imwrite(str(tmp), _to_image(img, dtype)):
                raise InputError("could not write image", out / f"{name}.png")
        paths[name] = out / f"{name}.png"
    cam = calib.camera
    write_json_atomic(out / "calib.json", {"image_size": list(cam.image_size), "K": cam.K, "dist": cam.dist,
                                           "R": np.eye(3), "t": np.zeros(3)})
    paths["calib"] = out / "calib.json"
    return paths
