"""Fringe-projection simulator: the plate scene under phase-shifted sinusoidal fringes.

The output frame is the camera frame (mm, x right, y down, z depth): the plate scene of
:mod:`fusedge.sim.plate` is placed in front of the camera, and a projector (an inverse camera
with its own OpenCV distortion, ``X_proj = R X_cam + t``) lights it with the patterns of the
calibration: frame ``k`` of period ``p`` shows ``v = (1 + cos(2 pi u_p / p - 2 pi k / N)) / 2``,
``u_p`` the projector pixel coordinate along the coded axis (pixel centres at integers), and the
projector emits ``v ** gamma``.

Each camera pixel (anti-aliased: ``n x n`` sub-samples where the surface label or the shadow
changes) receives ``255 * albedo * (ambient + gain * cos(incidence) * lit * v ** gamma)``:
``lit`` is 0 where the projector's ray to the point is blocked (shadows in holes and behind the
boundary step) or outside the projector's image. Then the camera's Gaussian PSF, Gaussian noise,
8-bit quantisation and saturation (:func:`fusedge.sim.render.expose`).

The simulator has its own projection (:class:`fusedge.sim.render.SimCamera`) and never imports
the reconstruction code it tests.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from fusedge.errors import InputError
from fusedge.sim._ply import write_bytes_atomic
from fusedge.sim.plate import LABELS, TOP, PlateGeometry
from fusedge.sim.render import SimCamera, edge_pixel_mask, expose, subpixel_offsets
from fusedge.sim.textures import TEXTURES, make_texture

ALBEDO = {"top": 0.8, "wall": 0.45, "side": 0.5, "table": 0.4}


@dataclass(frozen=True)
class FringeSimulation:
    """A simulated fringe capture.

    Attributes
    ----------
    frames : dict {file name: ndarray (H, W) uint8}
        The fringe frames (and, for the reference-plane kind, the reference frames ``ref_*``).
    calibration : dict
        FRINGE.json content.
    depth_mm : ndarray (H, W) float32
        Truth camera-frame depth Z at pixel centres (NaN where nothing is hit).
    label : ndarray (H, W) int8
        Surface at pixel centres (see ``fusedge.sim.plate.LABELS``; -1 none).
    lit : ndarray (H, W) bool
        Pixel centre lit by the projector (not shadowed, inside its image).
    truth : dict
        Geometry and the drawn parameters (truth.json).
    """

    frames: dict
    calibration: dict
    depth_mm: np.ndarray
    label: np.ndarray
    lit: np.ndarray
    truth: dict = field(repr=False)


def _look_at(centre, target, up=(0.0, 1.0, 0.0)):
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


def _first_harmonic(gamma: float) -> float:
    th = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    return float(2 * np.mean(((1 + np.cos(th)) / 2) ** gamma * np.cos(th)))


def _make_plate(rng, *, fov_half_mm, distance_mm, tilt_deg, thickness_mm, n_holes, diameters_mm, texture, mm_per_px):
    ax = rng.uniform(0, 2 * np.pi)
    tilt = np.deg2rad(tilt_deg)
    n = np.array([np.sin(tilt) * np.cos(ax), np.sin(tilt) * np.sin(ax), -np.cos(tilt)])
    origin = np.array([0.0, 0.0, distance_mm])
    d = float(n @ origin)
    e_u = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e_u /= np.linalg.norm(e_u)
    e_v = np.cross(e_u, n)
    hw, hh = fov_half_mm
    ang = rng.uniform(0, 2 * np.pi)
    m = np.array([np.cos(ang), np.sin(ang)])
    reach = abs(m[0]) * hw + abs(m[1]) * hh  # support of the field of view along m
    c = rng.uniform(0.35, 0.6) * reach
    k = int(rng.integers(1, 3)) if n_holes is None else int(n_holes)
    if diameters_mm is None:
        dmax = min(8.0, 0.35 * min(hw, hh))
        diameters = rng.uniform(min(1.5, dmax), dmax, size=k)
    else:
        diameters = np.asarray(diameters_mm, float).ravel()
        k = diameters.size
    centres = []
    for r in diameters / 2:
        for _ in range(2000):
            p = rng.uniform([-0.8 * hw + r, -0.8 * hh + r], [0.8 * hw - r, 0.8 * hh - r])
            if p @ m > c - r - 1.0:
                continue
            if all(np.hypot(*(p - q)) > r + rq + 1.0 for q, rq in centres):
                centres.append((p, r))
                break
        else:
            raise InputError(f"cannot place {k} holes of diameter {2 * r:g} mm in the field of view", path="holes")
    cuv = np.array([p for p, _ in centres]).reshape(-1, 2)
    radii = np.array([r for _, r in centres])
    tex = make_texture(texture, rng, uv_min_mm=(-1.2 * hw, -1.2 * hh), uv_max_mm=(1.2 * hw, 1.2 * hh),
                       texel_mm=mm_per_px / 4, rims_uv=[(u, v, r) for (u, v), r in zip(cuv, radii)],
                       line_uv=(m, c))
    return PlateGeometry(normal=n, d_mm=d, thickness_mm=float(thickness_mm), origin_mm=origin, e_u=e_u, e_v=e_v,
                         edge_normal_uv=m, edge_offset_mm=float(c), hole_centres_uv_mm=cuv, hole_radii_mm=radii,
                         albedo_levels=dict(ALBEDO), texture=tex)


def _parse_calibration(c) -> dict:
    """The simulator's own minimal reading of a triangulation FRINGE.json (InputError on problems)."""
    try:
        cam, pr, pat = c["camera"], c["projector"], c.get("pattern", {})
        out = {"image_size": (int(cam["image_size"][0]), int(cam["image_size"][1])),
               "K": np.asarray(cam["K"], float).reshape(3, 3),
               "dist": np.pad(np.asarray(cam.get("dist") or [], float).ravel(), (0, 5))[:5],
               "resolution": (int(pr["resolution"][0]), int(pr["resolution"][1])),
               "Kp": np.asarray(pr["K"], float).reshape(3, 3),
               "distp": np.pad(np.asarray(pr.get("dist") or [], float).ravel(), (0, 5))[:5],
               "R": np.asarray(pr["R"], float).reshape(3, 3), "t": np.asarray(pr["t"], float).reshape(3),
               "axis": pat.get("axis", "x"), "gamma": pat.get("gamma"),
               "frames": [(str(f["file"]), float(f["period_px"]), int(f["steps"]), int(f["shift_index"]))
                          for f in c["frames"]]}
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise InputError(f"not a usable triangulation fringe calibration ({type(e).__name__}: {e})",
                         path="calibration") from None
    if c.get("kind", "triangulation") != "triangulation" or not out["frames"]:
        raise InputError("the simulator renders triangulation calibrations with at least one frame", path="calibration")
    return out


def _flat(distance_mm: float) -> PlateGeometry:
    """A bare flat plane Z = distance (the reference plane): a 'plate' that covers nothing."""
    thick = 1.0
    return PlateGeometry(normal=np.array([0.0, 0.0, -1.0]), d_mm=thick - distance_mm, thickness_mm=thick,
                         origin_mm=np.array([0.0, 0.0, distance_mm - thick]), e_u=np.array([1.0, 0, 0]),
                         e_v=np.array([0.0, 1.0, 0]), edge_normal_uv=np.array([1.0, 0]), edge_offset_mm=-1e9,
                         hole_centres_uv_mm=np.zeros((0, 2)), hole_radii_mm=np.zeros(0),
                         albedo_levels={**ALBEDO, "table": ALBEDO["top"]})


def _shade(geom: PlateGeometry, camera: SimCamera, projector: SimCamera, uv_px, *, axis, filtered, ambient, gain):
    """Per sample: c0, c1 (intensity = c0 + c1 v^gamma, grey levels), projector coordinate, depth, label, lit."""
    dirs = camera.pixel_rays(uv_px)
    hit = geom.intersect(np.zeros(3), dirs)
    ok = hit.label >= 0
    t = np.where(ok, hit.t_mm, np.nan)
    X = dirs * t[:, None]
    alb = np.zeros(len(t))
    alb[ok] = geom.albedo(hit.label[ok], hit.plate_uv_mm[ok], X[ok], filtered=filtered)
    c0 = 255.0 * alb * ambient
    c1 = np.zeros(len(t))
    coord = np.full(len(t), np.nan)
    lit = np.zeros(len(t), bool)
    if np.any(ok):
        Pc = projector.centre_mm
        to_p = Pc - X[ok]
        dist = np.linalg.norm(to_p, axis=1)
        lp = to_p / dist[:, None]
        cosi = np.einsum("ij,ij->i", hit.normal[ok], lp)
        back = geom.intersect(Pc, -lp)  # first surface the projector's ray meets
        vis = (np.abs(back.t_mm - dist) < 1e-6 * dist + 1e-6) & (cosi > 0)
        Xp = X[ok] @ projector.R.T + projector.t
        inside = Xp[:, 2] > 0
        xy = Xp[:, :2] / np.where(inside, Xp[:, 2], 1.0)[:, None]
        pix = projector.normalised_to_pixel(projector.distort(xy))
        wp, hp = projector.image_size
        inside &= (pix[:, 0] >= -0.5) & (pix[:, 0] <= wp - 0.5) & (pix[:, 1] >= -0.5) & (pix[:, 1] <= hp - 0.5)
        lit_ok = vis & inside
        lit[ok] = lit_ok
        c1[ok] = np.where(lit_ok, 255.0 * alb[ok] * gain * np.maximum(cosi, 0), 0.0)
        coord[ok] = pix[:, 0 if axis == "x" else 1]
    return c0, c1, np.nan_to_num(coord), X[:, 2], hit.label, lit


def _emitted_profile(gamma: float, period_px: float, defocus_px: float, n: int = 4096) -> np.ndarray | None:
    """One period of the emitted fringe ``((1 + cos t) / 2) ** gamma`` seen through a Gaussian
    projector defocus of ``defocus_px`` projector pixels, tabulated at ``t = 2 pi j / n`` (each
    harmonic h attenuated by ``exp(-2 pi^2 s^2 h^2 / p^2)``); None when there is no defocus."""
    if defocus_px <= 0:
        return None
    t = 2 * np.pi * np.arange(n) / n
    spec = np.fft.rfft(((1.0 + np.cos(t)) / 2.0) ** gamma)
    h = np.arange(spec.size)
    spec *= np.exp(-2 * np.pi ** 2 * defocus_px ** 2 * h ** 2 / period_px ** 2)
    return np.fft.irfft(spec, n)


def _render_frames(geom, camera, projector, patterns, *, axis, gamma, ambient, gain, supersample,
                   defocus_px: float = 0.0):
    """Anti-aliased noise-free radiance of every pattern; returns (radiance list, depth, label, lit, c1)."""
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([cols.ravel(), rows.ravel()], axis=1)
    c0, c1, coord, depth, label, lit = _shade(geom, camera, projector, uv, axis=axis, filtered=True,
                                              ambient=ambient, gain=gain)
    g = 1.0 if gamma is None else gamma
    profiles = {p: _emitted_profile(g, p, defocus_px) for p in {pp for pp, _, _ in patterns}}

    def intensity(c0, c1, coord, period, k, n):
        t = 2 * np.pi * coord / period - 2 * np.pi * k / n
        prof = profiles[period]
        if prof is None:
            return c0 + c1 * (0.5 * (1.0 + np.cos(t))) ** g
        x = np.mod(t, 2 * np.pi) * (prof.size / (2 * np.pi))
        i0 = np.floor(x).astype(np.int64)
        f = x - i0
        return c0 + c1 * ((1 - f) * prof[i0 % prof.size] + f * prof[(i0 + 1) % prof.size])

    rad = [intensity(c0, c1, coord, p, k, n).reshape(h, w) for p, k, n in patterns]
    code = ((label.astype(np.int16) + 1) * 2 + lit).reshape(h, w)
    if supersample > 1:
        r_idx, c_idx = np.nonzero(edge_pixel_mask(code))
        offs = subpixel_offsets(supersample)
        ns = len(offs)
        centres = np.stack([c_idx, r_idx], axis=1).astype(np.float64)
        for s in range(0, len(centres), 8192):
            cen = centres[s:s + 8192]
            samples = (cen[:, None, :] + offs[None]).reshape(-1, 2)
            s0, s1, sc, _, _, _ = _shade(geom, camera, projector, samples, axis=axis, filtered=False,
                                         ambient=ambient, gain=gain)
            rr, cc = r_idx[s:s + 8192], c_idx[s:s + 8192]
            for img, (p, k, n) in zip(rad, patterns):
                img[rr, cc] = intensity(s0, s1, sc, p, k, n).reshape(-1, ns).mean(axis=1)
    depth = np.where(label >= 0, depth, np.nan).reshape(h, w)
    return rad, depth.astype(np.float32), label.reshape(h, w), lit.reshape(h, w), c1.reshape(h, w), uv


def simulate_fringe(seed: int = 0, *, image_size=(640, 480), mm_per_px: float = 0.05, distance_mm: float = 200.0,
                    periods_px=(16, 128, 1200), steps: int = 4, gamma: float | None = 2.2,
                    projector_resolution=(1024, 768), triangulation_deg: float = 20.0, axis: str = "x",
                    camera_dist=(-0.05, 0.02, 0.0, 0.0, 0.0), projector_dist=(0.03, 0.0, 0.0, 0.0, 0.0),
                    texture: str = "plain", n_holes: int | None = None, diameters_mm=None,
                    thickness_mm: float | None = None, tilt_deg: float | None = None,
                    noise_gl: float = 1.0, phase_noise_mm: float | None = None, blur_sigma_px: float = 0.6,
                    ambient: float = 0.08, gain: float = 0.9, supersample: int = 4,
                    reference_plane: bool = False, noise_seed: int | None = None,
                    calibration: dict | None = None, projector_defocus_px: float = 0.0,
                    shot_gain_gl: float = 0.0, exposure: float = 1.0,
                    table_albedo: float | None = None) -> FringeSimulation:
    """Render the plate scene under phase-shifted fringes.

    Parameters
    ----------
    seed : int
        Draws the geometry (plate tilt, thickness, boundary, holes, texture).
    image_size : (W, H)
    mm_per_px : float
        Camera pixel footprint on the plate top (mm); the focal length is ``distance / mm_per_px``.
    distance_mm : float
        Depth of the plate top at the optical axis.
    periods_px, steps : fringe periods (projector px) and phase steps N per period.
    gamma : float or None
        Projector gamma (None: linear).
    projector_resolution : (Wp, Hp)
    triangulation_deg : float
        Angle between the camera axis and the projector's (its centre is displaced along x).
    camera_dist, projector_dist : OpenCV k1, k2, p1, p2, k3 of each.
    texture : "plain", "fibre" or "shiny"
    noise_gl : float
        Camera noise per frame (grey levels), unless ``phase_noise_mm`` is given: then the noise is
        chosen so that the N-step phase noise of the finest period equals that depth on the plate
        top (median over the top's pixels, ``sigma_phi = sqrt(2/N) sigma_I / B``).
    blur_sigma_px : float
        Camera PSF.
    reference_plane : bool
        Parallel-axis geometry without distortion, plus frames of a flat reference plane at the
        table's depth, and a ``reference_plane`` calibration (Takeda's model is exact for it).
    noise_seed : int, optional
        Seed of the camera noise (default derived from ``seed``).
    projector_defocus_px : float
        Gaussian blur of the projected patterns (projector px): attenuates the fringe and, more,
        its gamma harmonics (fine periods most).
    shot_gain_gl : float
        Shot noise: variance ``noise_gl^2 + shot_gain_gl * signal`` (grey levels).
    exposure : float
        Scales the whole image before clipping at 255 (> 1 saturates bright parts).
    table_albedo : float, optional
        Albedo of the table behind the plate (default 0.4). A dark table (about 0.03) gives fringes
        too faint to decode there: the cloud then holds the part only.
    calibration : dict, optional
        A triangulation FRINGE.json: render with its camera (image size, K, dist), projector
        (resolution, K, dist, R, t), pattern (axis, gamma) and exactly the frames it names (periods,
        steps, shift indices, file names). ``mm_per_px`` is then ``distance_mm / fx``.
    """
    cal = _parse_calibration(calibration) if calibration is not None else None
    if cal is not None:
        if reference_plane:
            raise InputError("a given calibration is rendered as triangulation, not reference_plane", path="calibration")
        image_size, axis, gamma = cal["image_size"], cal["axis"], cal["gamma"]
        mm_per_px = distance_mm / cal["K"][0, 0]
        periods_px = sorted({f[1] for f in cal["frames"]})
        steps = next(f[2] for f in cal["frames"] if f[1] == periods_px[0])  # the finest period's N (noise)
    if texture not in TEXTURES:
        raise InputError(f"unknown texture {texture!r} (choose {', '.join(TEXTURES)})", path="--texture")
    if axis not in ("x", "y"):
        raise InputError(f"axis must be x or y, got {axis!r}", path="--axis")
    if steps < 3:
        raise InputError(f"steps must be >= 3, got {steps}", path="--steps")
    periods = [float(p) for p in periods_px]
    if not periods or min(periods) <= 0:
        raise InputError("periods must be positive", path="--periods")
    w, h = int(image_size[0]), int(image_size[1])
    if w < 16 or h < 16:
        raise InputError(f"image size {w} x {h} is too small", path="--image-size")
    rng = np.random.default_rng(seed)
    tilt = rng.uniform(0.2, 0.9) if tilt_deg is None else float(tilt_deg)
    thick = rng.uniform(1.5, 4.0) if thickness_mm is None else float(thickness_mm)
    f = distance_mm / mm_per_px
    K = np.array([[f, 0.0, (w - 1) / 2 + 3.3], [0.0, f, (h - 1) / 2 - 2.1], [0.0, 0.0, 1.0]])
    cam_dist = np.zeros(5) if reference_plane else np.asarray(camera_dist, float)
    if cal is not None:
        K, cam_dist = cal["K"], cal["dist"]
    camera = SimCamera(K=K, dist=cam_dist, R=np.eye(3), t=np.zeros(3), image_size=(w, h))
    geom = _make_plate(rng, fov_half_mm=(w * mm_per_px / 2, h * mm_per_px / 2), distance_mm=distance_mm,
                       tilt_deg=tilt, thickness_mm=thick, n_holes=n_holes, diameters_mm=diameters_mm,
                       texture=texture, mm_per_px=mm_per_px)
    if table_albedo is not None:
        if not 0.0 <= float(table_albedo) <= 2.0:
            raise InputError(f"table albedo must be in [0, 2], got {table_albedo}", path="--table-albedo")
        geom = replace(geom, albedo_levels={**geom.albedo_levels, "table": float(table_albedo)})
    wp, hp = int(projector_resolution[0]), int(projector_resolution[1])
    table_z = distance_mm + thick
    base = distance_mm * np.tan(np.deg2rad(triangulation_deg))
    fov = 1.25 * max(w, h) * mm_per_px  # the projector lights 1.25 x the camera's field
    # the projector is displaced along the coded axis (x: right of the camera, y: below it)
    ax_vec = np.array([1.0, 0.0, 0.0]) if axis == "x" else np.array([0.0, 1.0, 0.0])
    if reference_plane:
        Rp, centre = np.eye(3), base * ax_vec
        tp = -centre
        fp = min(wp, hp) * table_z / fov
        Kp = np.array([[fp, 0, (wp - 1) / 2], [0, fp, (hp - 1) / 2], [0, 0, 1.0]])
        Kp[0 if axis == "x" else 1, 2] += fp * base / table_z
        pdist = np.zeros(5)
    else:
        centre = np.array([base, -0.1 * base, 0.0]) if axis == "x" else np.array([0.1 * base, base, 0.0])
        Rp, tp = _look_at(centre, np.array([0.0, 0.0, distance_mm]))
        fp = min(wp, hp) * np.linalg.norm(centre - [0, 0, distance_mm]) / fov
        Kp = np.array([[fp, 0, (wp - 1) / 2], [0, fp, (hp - 1) / 2], [0, 0, 1.0]])
        pdist = np.asarray(projector_dist, float)
    if cal is not None:
        Kp, pdist, Rp, tp, (wp, hp) = cal["Kp"], cal["distp"], cal["R"], cal["t"], cal["resolution"]
    projector = SimCamera(K=Kp, dist=pdist, R=Rp, t=tp, image_size=(wp, hp))
    patterns = [(p, k, steps) for p in periods for k in range(steps)]
    names = [f"p{int(p):04d}_s{k}.png" if float(p).is_integer() else f"p{p:g}_s{k}.png" for p, k, _ in patterns]
    if cal is not None:
        patterns = [(p, k, n) for _, p, n, k in cal["frames"]]
        names = [f[0] for f in cal["frames"]]
    # render with a margin so that the PSF sees real scene beyond the image border, then crop
    mg = int(np.ceil(4 * blur_sigma_px)) + 1 if blur_sigma_px > 0 else 0
    Km = K.copy()
    Km[0, 2] += mg
    Km[1, 2] += mg
    rcam = SimCamera(K=Km, dist=cam_dist, R=np.eye(3), t=np.zeros(3), image_size=(w + 2 * mg, h + 2 * mg))
    crop = (slice(mg, mg + h), slice(mg, mg + w))
    if projector_defocus_px < 0 or shot_gain_gl < 0 or not exposure > 0:
        raise InputError("projector defocus and shot gain must be >= 0, exposure > 0", path="options")
    rad, depth, label, lit, c1, _ = _render_frames(geom, rcam, projector, patterns, axis=axis, gamma=gamma,
                                                   ambient=ambient * exposure, gain=gain * exposure,
                                                   supersample=supersample, defocus_px=projector_defocus_px)
    depth, label, lit, c1 = depth[crop], label[crop], lit[crop], c1[crop]
    # phase-noise <-> depth sensitivity on the plate top (median): du_p/dZ along the camera rays
    top = (label == TOP) & lit
    b1 = _first_harmonic(1.0 if gamma is None else gamma)
    b1 *= np.exp(-2 * np.pi ** 2 * projector_defocus_px ** 2 / min(periods) ** 2)
    z = depth[top].astype(float)
    rr, cc = np.nonzero(top)
    rays = camera.pixel_rays(np.stack([cc, rr], axis=1).astype(float))
    rays = rays / rays[:, 2:3]

    def pcoord(X):
        Xp = X @ projector.R.T + projector.t
        return projector.normalised_to_pixel(projector.distort(Xp[:, :2] / Xp[:, 2:3]))[:, 0 if axis == "x" else 1]

    du_dz = np.abs(pcoord(rays * (z + 0.01)[:, None]) - pcoord(rays * (z - 0.01)[:, None])) / 0.02
    sens = float(np.median(du_dz)) if du_dz.size else float("nan")
    b_top = float(np.median(c1[top])) * b1 if top.any() else float("nan")
    pmin = min(periods)
    if phase_noise_mm is not None:
        noise_gl = float(phase_noise_mm) * sens * (2 * np.pi / pmin) * b_top / np.sqrt(2.0 / steps)
    sigma_phi = np.sqrt(2.0 / steps) * np.hypot(noise_gl, 1 / np.sqrt(12)) / b_top
    equiv_mm = sigma_phi * pmin / (2 * np.pi) / sens
    nrng = np.random.default_rng(np.random.SeedSequence([seed, 7919]) if noise_seed is None else noise_seed)
    frames = {n: expose(r, blur_sigma_px=blur_sigma_px, noise_sigma_gl=noise_gl, shot_gain_gl=shot_gain_gl,
                        rng=nrng)[crop] for n, r in zip(names, rad)}
    fr_list = [{"file": n, "period_px": p, "steps": ns, "shift_index": k} for n, (p, k, ns) in zip(names, patterns)]
    calib = {
        "kind": "reference_plane" if reference_plane else "triangulation",
        "camera": {"image_size": [w, h], "K": K.tolist(), "dist": cam_dist.tolist()},
        "projector": {"resolution": [wp, hp], "K": Kp.tolist(), "dist": pdist.tolist(), "R": Rp.tolist(),
                      "t": tp.tolist()},
        "pattern": {"axis": axis, "gamma": gamma},
        "frames": fr_list,
    }
    if reference_plane:
        ref_geom = _flat(table_z)
        rrad, *_ = _render_frames(ref_geom, rcam, projector, patterns, axis=axis, gamma=gamma,
                                  ambient=ambient * exposure, gain=gain * exposure, supersample=1,
                                  defocus_px=projector_defocus_px)
        for n, r in zip(names, rrad):
            frames["ref_" + n] = expose(r, blur_sigma_px=blur_sigma_px, noise_sigma_gl=noise_gl, shot_gain_gl=0.0,
                                        rng=nrng)[crop]
        calib["reference"] = {"distance_mm": table_z, "baseline_mm": base, "projector_px_per_mm": fp / table_z,
                              "frames": [{**fr, "file": "ref_" + fr["file"]} for fr in fr_list]}
    m = geom.edge_normal_uv
    line_pt, line_dir = geom.boundary_line()
    holes = [{"centre_mm": geom.to_mm(c[None])[0].tolist(), "diameter_mm": 2 * float(r),
              "centre_px": camera.project(geom.to_mm(c[None]))[0].tolist()}
             for c, r in zip(geom.hole_centres_uv_mm, geom.hole_radii_mm)]
    truth = {
        "schema_version": 1,
        "frame": "camera",
        "holes": holes,
        "boundary": {"point_mm": line_pt.tolist(), "direction": line_dir.tolist()},
        "critical_dimensions": [{"hole": i, "line": 0, "distance_mm": float(geom.edge_offset_mm - m @ c)}
                                for i, c in enumerate(geom.hole_centres_uv_mm)],
        "top_plane": {"normal": geom.normal.tolist(), "d_mm": geom.d_mm},
        "table_plane": {"normal": geom.normal.tolist(), "d_mm": geom.d_mm - geom.thickness_mm},
        "thickness_mm": geom.thickness_mm,
        "mm_per_px": mm_per_px,
        "labels": list(LABELS),
        "params": {"seed": seed, "noise_seed": noise_seed, "texture": texture, "tilt_deg": tilt,
                   "noise_gl": noise_gl, "blur_sigma_px": blur_sigma_px, "gamma": gamma, "steps": steps,
                   "periods_px": periods, "triangulation_deg": triangulation_deg, "supersample": supersample,
                   "ambient": ambient, "gain": gain, "projector_defocus_px": projector_defocus_px,
                   "shot_gain_gl": shot_gain_gl, "exposure": exposure, "table_albedo": geom.albedo_levels["table"]},
        "sensitivity_px_per_mm": sens,
        "top_modulation_gl": b_top,
        "phase_noise_rad": float(sigma_phi),
        "phase_noise_equiv_mm": float(equiv_mm),
    }
    return FringeSimulation(frames=frames, calibration=calib, depth_mm=depth, label=label, lit=lit, truth=truth)


def write_fringe_simulation(sim: FringeSimulation, out_dir) -> dict[str, Path]:
    """Write frames (PNG), FRINGE.json, truth_depth.tiff (float32 mm), truth_label.png and truth.json.

    Every file is written atomically. Returns {name: path}.
    """
    import tifffile

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, img in sim.frames.items():
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise InputError("PNG encoding failed", out / name)
        paths[name] = write_bytes_atomic(out / name, buf.tobytes())
    paths["FRINGE.json"] = write_bytes_atomic(out / "FRINGE.json", (json.dumps(sim.calibration, indent=2) + "\n").encode())
    import io as _io

    bio = _io.BytesIO()
    tifffile.imwrite(bio, sim.depth_mm.astype(np.float32))
    paths["truth_depth.tiff"] = write_bytes_atomic(out / "truth_depth.tiff", bio.getvalue())
    ok, buf = cv2.imencode(".png", (sim.label.astype(np.int16) + 1).astype(np.uint8))
    paths["truth_label.png"] = write_bytes_atomic(out / "truth_label.png", buf.tobytes())
    paths["truth.json"] = write_bytes_atomic(out / "truth.json", (json.dumps(sim.truth, indent=2) + "\n").encode())
    return paths
