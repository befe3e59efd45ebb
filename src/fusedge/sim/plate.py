"""Plate scene: a machined plate with drilled through-holes on a table, seen by a 3-D sensor
(orthographic structured-light probe -> point cloud) and a tilted, distorted 2-D camera.

Frames and units: everything is in the 3-D sensor frame, mm (x right, y down, z depth away from
the sensor). The camera's calibration maps it to the image: ``X_cam = R @ X_sensor + t``.

Geometry (:class:`PlateGeometry`): the plate's top surface is the plane ``n . X = d`` (``n`` unit,
pointing toward the sensor); the plate, ``thickness_mm`` thick, rests on the table, so the table is
the plane ``n . X = d - thickness``. In-plane coordinates ``uv`` (mm) use an origin on the top plane
and two unit vectors ``e_u, e_v`` (``e_v = e_u x n``). The plate covers ``m . uv <= c`` (``m`` the
unit outward normal of the straight boundary in the plane); its side face is the plane through the
boundary perpendicular to the top. Holes are circles ``|uv - c_i| = r_i`` with cylindrical walls
along ``n`` down to the table.

Truth is exact by construction: hole centres lie on the top plane at the rim circles' centres, the
boundary line is the top edge, and the critical dimension is ``c - m . c_i`` (in the plate plane).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fusedge.errors import InputError
from fusedge.sim.render import SimCamera, back_project_to_plane, rowdot
from fusedge.sim.textures import TextureRaster

TOP, WALL, SIDE, TABLE = 0, 1, 2, 3
LABELS = ("top", "wall", "side", "table")


class Hit(NamedTuple):
    """First surface hit by each ray (``label`` -1 and ``t_mm`` inf where nothing is hit)."""

    t_mm: np.ndarray  # (N,) distance along the (unit) ray, mm
    label: np.ndarray  # (N,) int8: TOP, WALL, SIDE, TABLE
    normal: np.ndarray  # (N, 3) unit surface normal, facing the open side
    plate_uv_mm: np.ndarray  # (N, 2) hit point in plate coordinates (projected along n)


@dataclass(frozen=True)
class PlateGeometry:
    """The plate, its holes and the table; ray intersection and surface albedo.

    Attributes
    ----------
    normal : ndarray (3,)
        Unit normal of the top plane, toward the sensor (``normal[2] < 0``).
    d_mm : float
        Top plane ``normal . X = d_mm``.
    thickness_mm : float
    origin_mm, e_u, e_v : ndarray (3,)
        Plate coordinate frame on the top plane.
    edge_normal_uv : ndarray (2,)
        Unit outward normal ``m`` of the boundary in plate coordinates.
    edge_offset_mm : float
        ``c``: the plate covers ``m . uv <= c``.
    hole_centres_uv_mm : ndarray (k, 2)
    hole_radii_mm : ndarray (k,)
    albedo_levels : dict
        Albedo of ``top`` (times the texture), ``wall``, ``side`` and ``table``.
    texture : TextureRaster or None
        Top-surface texture (None: uniform).
    table_waves : tuple of (kx, ky, phase, amp)
        Faint low-frequency albedo variation of the table, in sensor (x, y) mm.
    """

    normal: np.ndarray
    d_mm: float
    thickness_mm: float
    origin_mm: np.ndarray
    e_u: np.ndarray
    e_v: np.ndarray
    edge_normal_uv: np.ndarray
    edge_offset_mm: float
    hole_centres_uv_mm: np.ndarray
    hole_radii_mm: np.ndarray
    albedo_levels: dict
    texture: TextureRaster | None = None
    table_waves: tuple = ()

    # -- frames ---------------------------------------------------------------------------------

    @property
    def basis(self) -> np.ndarray:
        """(3, 2) matrix ``[e_u e_v]``."""
        return np.stack([self.e_u, self.e_v], axis=1)

    def to_uv(self, points_mm: np.ndarray) -> np.ndarray:
        """Sensor-frame points (N, 3) -> plate coordinates (N, 2), projecting along the normal."""
        return rowdot(np.asarray(points_mm, float).reshape(-1, 3) - self.origin_mm, self.basis)

    def to_mm(self, uv_mm: np.ndarray, depth_below_top_mm: float = 0.0) -> np.ndarray:
        """Plate coordinates (N, 2) at a depth below the top surface -> sensor-frame points (N, 3)."""
        uv = np.asarray(uv_mm, float).reshape(-1, 2)
        return self.origin_mm + rowdot(uv, self.basis.T) - depth_below_top_mm * self.normal

    @property
    def edge_normal_mm(self) -> np.ndarray:
        """Outward normal of the side face (3,), in the top plane."""
        return self.basis @ self.edge_normal_uv

    def boundary_line(self) -> tuple[np.ndarray, np.ndarray]:
        """Top edge of the plate: (point (3,) mm, unit direction (3,)); the point is the foot of
        the plate origin on the line."""
        m = self.edge_normal_uv
        p = self.to_mm((self.edge_offset_mm * m)[None])[0]
        return p, self.basis @ np.array([-m[1], m[0]])

    def top_depth_mm(self, xy_mm: np.ndarray) -> np.ndarray:
        """z of the top plane at sensor (x, y) (N, 2) -> (N,)."""
        n = self.normal
        return (self.d_mm - xy_mm[:, 0] * n[0] - xy_mm[:, 1] * n[1]) / n[2]

    def table_depth_mm(self, xy_mm: np.ndarray) -> np.ndarray:
        """z of the table plane at sensor (x, y) (N, 2) -> (N,)."""
        n = self.normal
        return (self.d_mm - self.thickness_mm - xy_mm[:, 0] * n[0] - xy_mm[:, 1] * n[1]) / n[2]

    def edge_distance_uv_mm(self, uv_mm: np.ndarray) -> np.ndarray:
        """Distance (N,) in the plate plane from plate coordinates to the nearest depth step
        (boundary line or hole rim)."""
        d = np.abs(rowdot(uv_mm, self.edge_normal_uv) - self.edge_offset_mm)
        for c, r in zip(self.hole_centres_uv_mm, self.hole_radii_mm):
            d = np.minimum(d, np.abs(np.hypot(uv_mm[:, 0] - c[0], uv_mm[:, 1] - c[1]) - r))
        return d

    # -- rays -----------------------------------------------------------------------------------

    def intersect(self, origins_mm: np.ndarray, dirs: np.ndarray) -> Hit:
        """First intersection of rays with the scene (plate top with holes, hole walls, side face,
        table).

        Parameters
        ----------
        origins_mm : ndarray (3,) or (N, 3)
            Ray origins, sensor frame, mm (outside the plate material).
        dirs : ndarray (N, 3)
            Unit ray directions.

        Returns
        -------
        Hit
        """
        dirs = np.asarray(dirs, float).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins_mm, float), dirs.shape)
        n, m, c_edge = self.normal, self.edge_normal_uv, self.edge_offset_mm
        nr = dirs.shape[0]
        g0 = self.d_mm - rowdot(o, n)  # depth of the origin below the top plane (negative above it), mm
        dn = rowdot(dirs, n)
        ou = rowdot(o - self.origin_mm, self.basis)
        du = rowdot(dirs, self.basis)
        hole = np.full(nr, -1, dtype=np.int64)
        thick = self.thickness_mm
        with np.errstate(divide="ignore", invalid="ignore"):
            # top plane: valid on the plate, outside the holes
            t = g0 / dn
            uu, vv = ou[:, 0] + t * du[:, 0], ou[:, 1] + t * du[:, 1]
            off_plate = uu * m[0] + vv * m[1] > c_edge
            in_hole = np.full(nr, -1, dtype=np.int64)
            for i, (c, r) in enumerate(zip(self.hole_centres_uv_mm, self.hole_radii_mm)):
                in_hole[(uu - c[0]) ** 2 + (vv - c[1]) ** 2 < r * r] = i
            top = (t > 0) & ~off_plate & (in_hole < 0)
            best = np.where(top, t, np.inf)
            label = np.where(top, TOP, -1).astype(np.int8)
            # A ray from above the top plane can only meet hole i's wall if it crosses the top
            # plane inside that hole, and the side face (from outside) if it crosses it off the
            # plate; rays from below the top plane are tested against everything.
            below = g0 >= 0
            # hole walls: far root of |ou + t du - c|^2 = r^2 (the wall seen from inside the hole)
            for i, (c, r) in enumerate(zip(self.hole_centres_uv_mm, self.hole_radii_mm)):
                k = np.flatnonzero((in_hole == i) | below)
                duk = du[k]
                a = duk[:, 0] ** 2 + duk[:, 1] ** 2
                w0, w1 = ou[k, 0] - c[0], ou[k, 1] - c[1]
                b = 2 * (w0 * duk[:, 0] + w1 * duk[:, 1])
                cc = w0 * w0 + w1 * w1 - r * r
                disc = b * b - 4 * a * cc
                q = -0.5 * (b + np.copysign(np.sqrt(np.maximum(disc, 0)), b))
                tk = np.maximum(q / a, cc / q)
                depth = g0[k] - tk * dn[k]  # depth of the hit below the top plane
                upd = (disc > 0) & (a > 1e-18) & (tk > 0) & (depth >= 0) & (depth <= thick) & (tk < best[k])
                ku = k[upd]
                best[ku], label[ku], hole[ku] = tk[upd], WALL, i
            # side face, seen from outside only
            k = np.flatnonzero(off_plate | below)
            mdu = rowdot(du[k], m)
            tk = (c_edge - rowdot(ou[k], m)) / mdu
            depth = g0[k] - tk * dn[k]
            upd = (mdu < 0) & (tk > 0) & (depth >= 0) & (depth <= thick) & (tk < best[k])
            best[k[upd]], label[k[upd]] = tk[upd], SIDE
            # table plane: deeper than any other surface, so it is seen where nothing else is hit
            t = (g0 - thick) / dn
            upd = (label < 0) & (t > 0)
            best[upd], label[upd] = t[upd], TABLE
        tt = np.where(np.isfinite(best), best, np.nan)
        uv = ou + tt[:, None] * du
        normal = np.empty_like(dirs)
        normal[:] = n
        side = label == SIDE
        normal[side] = self.edge_normal_mm
        wall = label == WALL
        if np.any(wall):
            k = hole[wall]
            radial = (self.hole_centres_uv_mm[k] - uv[wall]) / self.hole_radii_mm[k][:, None]
            normal[wall] = rowdot(radial, self.basis.T)  # inward: toward the hole axis
        normal[label < 0] = np.nan
        return Hit(t_mm=best, label=label, normal=normal, plate_uv_mm=uv)

    def albedo(self, label: np.ndarray, plate_uv_mm: np.ndarray, points_mm: np.ndarray, *,
               filtered: bool = True) -> np.ndarray:
        """Albedo (N,) of the surface at hit points.

        Parameters
        ----------
        label : ndarray (N,)
            Surface labels from :meth:`intersect`.
        plate_uv_mm : ndarray (N, 2)
            Plate coordinates of the hits (texture lookup on the top).
        points_mm : ndarray (N, 3)
            Hit points in the sensor frame (table variation).
        filtered : bool
            Top texture pre-filtered to one camera pixel's footprint (True, for one sample per
            pixel) or raw (False, for sub-pixel samples).
        """
        lv = self.albedo_levels
        out = np.zeros(label.shape[0])
        top = label == TOP
        if self.texture is not None and np.any(top):
            out[top] = lv["top"] * self.texture.sample(plate_uv_mm[top], filtered=filtered)
        else:
            out[top] = lv["top"]
        out[label == WALL] = lv["wall"]
        out[label == SIDE] = lv["side"]
        tab = label == TABLE
        if np.any(tab):
            p = points_mm[tab]
            var = np.zeros(p.shape[0])
            for kx, ky, ph, amp in self.table_waves:
                var += amp * np.cos(kx * p[:, 0] + ky * p[:, 1] + ph)
            out[tab] = lv["table"] * (1 + var)
        return out


@dataclass(frozen=True)
class PlateScene:
    """One simulated capture of a plate.

    Attributes
    ----------
    image : ndarray (H, W) uint8
        The camera image.
    cloud_mm : ndarray (N, 3) float64
        Unorganised point cloud, sensor frame, mm.
    calib : dict
        Camera calibration (``image_size``, ``K``, ``dist``, ``R``, ``t``; ``X_cam = R X + t``).
    truth : dict
        Ground truth and every drawn parameter (see the README, stage reference: simulated plate).
    geometry : PlateGeometry
    camera : SimCamera
    label : ndarray (H, W) int8
        Surface label (TOP, WALL, SIDE, TABLE) at each pixel centre.
    radiance : ndarray (H, W) float64
        Anti-aliased radiance before PSF, noise and quantisation (grey levels).
    """

    image: np.ndarray
    cloud_mm: np.ndarray
    calib: dict
    truth: dict
    geometry: PlateGeometry
    camera: SimCamera
    label: np.ndarray
    radiance: np.ndarray


BACKGROUNDS = ("table", "void")
SIDE_FACES = ("auto", "visible", "hidden")


def simulate_plate(seed: int, *, texture: str = "fibre", image_size=(1600, 1200), noise_seed: int | None = None,
                   background: str = "table", backlight: bool = False, side_face: str = "auto",
                   **overrides) -> PlateScene:
    """Simulate one capture of a drilled plate: camera image, point cloud, calibration, truth.

    Parameters
    ----------
    seed : int >= 0
        Draws the geometry, camera, texture layout and noise *levels*.
    texture : {"fibre", "plain", "shiny"}
        Plate-top texture.
    image_size : (W, H)
        Image size in px (the cloud covers the image's field of view).
    noise_seed : int >= 0, optional
        Draws every noise *realisation* (image noise, cloud noise, edge dropout/mixing, outliers,
        point order); default ``seed``. Same ``seed``, other ``noise_seed``: same part, new capture.
    background : {"table", "void"}
        What lies behind the plate: a table it rests on (seen through the holes, returns 3-D points)
        or nothing (a fixture over a void or an absorbing mat: no 3-D point off the part, no floor in
        the through-holes; the camera sees a uniform background level there).
    backlight : bool
        A bright background (a back-light panel, or a white table): through-holes and the region
        beyond the boundary are brighter than the plate top.
    side_face : {"auto", "visible", "hidden"}
        Whether the camera sees the plate's side face beyond the boundary as a strip ("visible": at
        least 2 px wide, its brightness drawn from darker than the table to brighter than the top),
        cannot see it ("hidden"), or as the drawn boundary direction falls ("auto").
    **overrides
        Fixed values instead of drawn ones: ``diameters_mm`` (1-3 values), ``n_holes``, ``mm_per_px``,
        ``focal_px``, ``camera_tilt_deg``, ``dist`` (k1, k2, p1, p2, k3), ``thickness_mm``,
        ``plate_tilt_deg``, ``top_depth_mm``, ``blur_sigma_px``, ``noise_sigma_gl``, ``shot_gain_gl``,
        ``cloud_pitch_mm``, ``depth_noise_mm``, ``outlier_fraction``, ``edge_band_mm``,
        ``edge_dropout``, ``edge_mix_fraction``, ``supersample`` (edge pixels get s x s rays; 16),
        ``max_cloud_points`` (the pitch grows to stay below it; 1e6), ``background_level`` (the table's
        albedo, or the void's level, relative to the exposure), ``albedo_side``.

    Returns
    -------
    PlateScene

    Raises
    ------
    InputError
        Unknown texture or parameter, value out of range, or holes that cannot fit the image.
    """
    from fusedge.sim import _plate_scene as P
    from fusedge.sim.render import expose, look_at_camera, plane_scale_mm_per_px, render_radiance
    from fusedge.sim.textures import SUPER, TEXTURES, make_texture

    if texture not in TEXTURES:
        raise InputError(f"unknown texture {texture!r} (choose {', '.join(TEXTURES)})", path="--texture")
    if background not in BACKGROUNDS:
        raise InputError(f"unknown background {background!r} (choose {', '.join(BACKGROUNDS)})", path="--background")
    if side_face not in SIDE_FACES:
        raise InputError(f"unknown side-face choice {side_face!r} (choose {', '.join(SIDE_FACES)})",
                         path="--side-face")
    for name, v in (("seed", seed), ("noise_seed", seed if noise_seed is None else noise_seed)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InputError(f"{name} must be an integer >= 0, got {v!r}", path=f"--{name.replace('_', '-')}")
    noise_seed = int(seed if noise_seed is None else noise_seed)
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise InputError(f"image_size must be (W, H), got {image_size!r}", path="--image-size") from None
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise InputError(f"image size {w} x {h} is outside 64 - 4096 px", path="--image-size")
    ov = P.check_overrides(overrides)

    # plate
    rp = P.rng_for(seed, 1)
    top_depth = P.pick(ov, "top_depth_mm", rp.uniform(150.0, 250.0))
    thickness = P.pick(ov, "thickness_mm", rp.uniform(1.5, 4.0))
    tilt = np.deg2rad(P.pick(ov, "plate_tilt_deg", rp.uniform(0.1, 0.9)))
    tilt_az = rp.uniform(0, 2 * np.pi)
    origin = np.array([*rp.uniform(-1.0, 1.0, 2), top_depth])
    n = np.array([np.sin(tilt) * np.cos(tilt_az), np.sin(tilt) * np.sin(tilt_az), -np.cos(tilt)])
    e_u = P.unit(np.array([1.0, 0, 0]) - n[0] * n)
    e_v = np.cross(e_u, n)
    frame = PlateGeometry(normal=n, d_mm=float(n @ origin), thickness_mm=thickness, origin_mm=origin, e_u=e_u,
                          e_v=e_v, edge_normal_uv=np.array([1.0, 0]), edge_offset_mm=np.inf,
                          hole_centres_uv_mm=np.zeros((0, 2)), hole_radii_mm=np.zeros(0), albedo_levels={})

    # camera
    rc = P.rng_for(seed, 2)
    mpp = P.pick(ov, "mm_per_px", rc.uniform(0.012, 0.025))
    focal = P.pick(ov, "focal_px", rc.uniform(6000.0, 12000.0))
    cam_tilt = P.pick(ov, "camera_tilt_deg", rc.uniform(3.0, 12.0))
    cam_az, roll = rc.uniform(0, 360.0), rc.uniform(-8.0, 8.0)
    pp_off = rc.uniform(-0.015, 0.015, 2) * np.array([w, h])
    aspect = 1 + rc.uniform(-5e-4, 5e-4)
    dist = np.array([rc.uniform(-0.15, 0.15), rc.uniform(-0.05, 0.05), *rc.uniform(-3e-4, 3e-4, 2), 0.0])
    dist = ov.get("dist", dist)
    centre_px = np.array([(w - 1) / 2, (h - 1) / 2])
    corners_px = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    f = focal
    for _ in range(4):  # refine fx so that the top plane's scale at the image centre is exactly mpp
        camera = look_at_camera(origin, distance_mm=mpp * focal, tilt_deg=cam_tilt, azimuth_deg=cam_az,
                                roll_deg=roll, focal_px=f, image_size=(w, h), principal_offset_px=pp_off,
                                aspect=aspect, dist=dist)
        f *= plane_scale_mm_per_px(camera, centre_px, n, frame.d_mm, frame.basis)[0] / mpp
    xy_d = camera.pixel_to_normalised(corners_px)
    if np.max(np.abs(camera.distort(camera.undistort(xy_d)) - xy_d)) * f > 1e-9:
        raise InputError(f"distortion {list(dist)} cannot be inverted over the image", path="dist")

    # layout: boundary line and holes
    rl = P.rng_for(seed, 3)
    n_drawn = int(rl.integers(1, 4))
    diam = rl.uniform(1.5, 8.0, 3)
    fixed_d = "diameters_mm" in ov
    if fixed_d:
        diam = ov["diameters_mm"]
        if "n_holes" in ov and ov["n_holes"] != diam.size:
            raise InputError("n_holes disagrees with diameters_mm", path="n_holes")
    n_holes = diam.size if fixed_d else P.pick(ov, "n_holes", n_drawn)
    diam = np.sort(diam[:n_holes])[::-1] if not fixed_d else diam
    face_ok = None
    if side_face != "auto":
        def face_ok(m_uv, c_uv):
            strip = P.face_strip_mm(camera, frame, m_uv, c_uv, thickness)
            return strip >= 2.0 * mpp if side_face == "visible" else strip < 0
    m, c, centres, radii = P.layout(rl, camera, frame, diam, n_holes, fixed_d, fixed_d or "n_holes" in ov,
                                    face_ok=face_ok)

    # levels and noise parameters
    rv = P.rng_for(seed, 5)
    prm = {
        "exposure_gl": rv.uniform(190.0, 215.0), "ambient": 0.3,
        "albedo_top": rv.uniform(0.85, 1.0), "albedo_wall": rv.uniform(0.9, 1.3),
        "albedo_side": rv.uniform(0.8, 1.2), "albedo_table": rv.uniform(0.12, 0.25),
        "blur_sigma_px": rv.uniform(0.6, 1.2), "noise_sigma_gl": rv.uniform(0.5, 2.0),
        "shot_gain_gl": rv.uniform(0.0, 0.01),
        # pitch in [0.03, 0.08] mm and 1.6 - 3.2 camera pixels: 0.2 - 0.7 M points at 1600 x 1200
        "cloud_pitch_mm": float(np.interp(rv.random(), [0, 1],
                                          [max(0.03, 1.6 * mpp), min(0.08, max(0.03, 3.2 * mpp))])),
        "depth_noise_mm": rv.uniform(0.005, 0.03), "outlier_fraction": rv.uniform(0.001, 0.01),
        "edge_band_mm": rv.uniform(0.1, 0.4), "edge_dropout": rv.uniform(0.3, 0.7),
        "edge_mix_fraction": rv.uniform(0.3, 0.7), "supersample": 16, "max_cloud_points": 1_000_000,
    }
    table_waves = tuple((k * np.cos(a), k * np.sin(a), ph, amp) for k, a, ph, amp in zip(
        2 * np.pi / rv.uniform(5.0, 30.0, 2), rv.uniform(0, np.pi, 2), rv.uniform(0, 2 * np.pi, 2),
        rv.uniform(0.02, 0.05, 2)))
    # What lies behind the part and how the side face looks: a stream of its own, so that the
    # default scene (a dark table, side face as drawn) keeps its draws.
    rb = P.rng_for(seed, 6)
    bg_dark, bg_bright, side_vis = rb.uniform(0.0, 0.08), rb.uniform(1.12, 1.22), rb.uniform(0.3, 3.5)
    if backlight:
        prm["albedo_table"] = bg_bright
    elif background == "void":
        prm["albedo_table"] = bg_dark
    if side_face == "visible":
        prm["albedo_side"] = side_vis
    if "background_level" in ov:
        prm["albedo_table"] = ov["background_level"]
    prm.update({k: v for k, v in ov.items() if k in prm})
    prm.update(background=background, backlight=bool(backlight), background_level=prm["albedo_table"],
               side_face=side_face, side_face_strip_mm=P.face_strip_mm(camera, frame, m, c, thickness))

    # texture over the visible plate top (raster 4x finer than a pixel's footprint)
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, 33), np.linspace(-0.5, h - 0.5, 25))
    fov_uv = frame.to_uv(back_project_to_plane(camera, np.stack([gx.ravel(), gy.ravel()], 1), n, frame.d_mm))
    fov_uv -= np.maximum(0.0, rowdot(fov_uv, m) - c)[:, None] * m  # clip to the plate side
    tex = make_texture(texture, P.rng_for(seed, 4), uv_min_mm=fov_uv.min(0), uv_max_mm=fov_uv.max(0),
                       texel_mm=mpp / SUPER, rims_uv=[(*cc, r) for cc, r in zip(centres, radii)], line_uv=(m, c))
    geom = PlateGeometry(
        normal=n, d_mm=frame.d_mm, thickness_mm=thickness, origin_mm=origin, e_u=e_u, e_v=e_v,
        edge_normal_uv=m, edge_offset_mm=c, hole_centres_uv_mm=centres, hole_radii_mm=radii,
        albedo_levels={k: prm["albedo_" + k] for k in LABELS}, texture=tex, table_waves=table_waves)

    # image
    emitted_background = background == "void"

    def cast(o, dirs, filtered):
        hit = geom.intersect(o, dirs)
        pts = o + np.where(np.isfinite(hit.t_mm), hit.t_mm, 0)[:, None] * dirs
        alb = geom.albedo(hit.label, hit.plate_uv_mm, pts, filtered=filtered)
        nrm = np.nan_to_num(hit.normal)
        cosv = np.abs(nrm[:, 0] * dirs[:, 0] + nrm[:, 1] * dirs[:, 1] + nrm[:, 2] * dirs[:, 2])
        rad = prm["exposure_gl"] * alb * (prm["ambient"] + (1 - prm["ambient"]) * cosv)
        if emitted_background:  # a void's level or a back-light panel: uniform, not shaded
            rad = np.where(hit.label == TABLE, prm["exposure_gl"] * prm["albedo_table"], rad)
        return np.where(hit.label >= 0, rad, 0.0), hit.label

    radiance, label, n_edge = render_radiance(cast, camera, supersample=int(prm["supersample"]))
    image = expose(radiance, blur_sigma_px=prm["blur_sigma_px"], noise_sigma_gl=prm["noise_sigma_gl"],
                   shot_gain_gl=prm["shot_gain_gl"], rng=P.rng_for(noise_seed, 101))

    # cloud over the camera's field of view (both the top and the table levels)
    bx, by = np.meshgrid(np.linspace(-0.5, w - 0.5, 17), np.linspace(-0.5, h - 0.5, 13))
    border = np.stack([bx.ravel(), by.ravel()], 1)  # a grid over the image, its border included
    fov = np.concatenate([back_project_to_plane(camera, border, n, frame.d_mm - dd) for dd in (0.0, thickness)])
    box = np.concatenate([fov[:, :2].min(0) - 0.2, fov[:, :2].max(0) + 0.2])
    n_grid = (box[2] - box[0]) * (box[3] - box[1]) / prm["cloud_pitch_mm"] ** 2
    prm["cloud_pitch_drawn_mm"] = prm["cloud_pitch_mm"]
    if n_grid > prm["max_cloud_points"]:
        prm["cloud_pitch_mm"] *= np.sqrt(n_grid / prm["max_cloud_points"]) * 1.001
    cloud, facts = P.make_cloud(geom, box, prm, P.rng_for(noise_seed, 102))

    drawn = {"top_depth_mm": top_depth, "plate_tilt_deg": float(np.rad2deg(tilt)), "mm_per_px": mpp,
             "focal_px_drawn": focal, "camera_tilt_deg": cam_tilt, "camera_azimuth_deg": cam_az,
             "camera_roll_deg": roll, "working_distance_mm": mpp * focal}
    scale = plane_scale_mm_per_px(camera, centre_px, n, frame.d_mm, geom.basis)
    truth = P.truth_record(geom, camera, prm, mpp_scale=scale, seed=seed, noise_seed=noise_seed, texture=texture,
                           drawn=drawn, cloud_facts=facts, n_edge_px=n_edge)
    return PlateScene(image=image, cloud_mm=cloud, calib=camera.to_calib_dict(), truth=truth, geometry=geom,
                      camera=camera, label=label, radiance=radiance)


def write_plate_scene(scene: PlateScene, out_dir) -> dict[str, Path]:
    """Write ``image.png``, ``cloud.ply``, ``calib.json`` and ``truth.json`` into ``out_dir``.

    Each file is written to a temporary name in ``out_dir`` and renamed (atomic per file).

    Returns
    -------
    dict
        ``{"image": path, "cloud": path, "calib": path, "truth": path}``.
    """
    import json

    import cv2

    from fusedge.sim._plate_scene import jsonable
    from fusedge.sim._ply import ply_bytes, write_bytes_atomic

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("output path exists and is not a folder", path=out)
    ok, png = cv2.imencode(".png", scene.image)
    if not ok:  # pragma: no cover - OpenCV failure
        raise RuntimeError("PNG encoding failed")
    paths = {"image": out / "image.png", "cloud": out / "cloud.ply", "calib": out / "calib.json",
             "truth": out / "truth.json"}
    write_bytes_atomic(paths["image"], png.tobytes())
    write_bytes_atomic(paths["cloud"], ply_bytes(scene.cloud_mm, comment="fusedge sim plate, sensor frame, mm"))
    for key in ("calib", "truth"):
        text = json.dumps(jsonable(getattr(scene, key)), indent=2) + "\n"
        write_bytes_atomic(paths[key], text.encode("utf-8"))
    return paths
