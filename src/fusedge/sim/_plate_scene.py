"""Drawing a plate scene: parameter overrides, the layout (rejection sampling), the 3-D probe's
point cloud, and the truth record. Used by :func:`fusedge.sim.plate.simulate_plate`."""

from __future__ import annotations

import numpy as np

from fusedge.errors import InputError
from fusedge.sim.render import back_project_to_plane, rowdot

_OVERRIDES = {  # name: (low, high) accepted for an override (inclusive)
    "n_holes": (1, 3), "mm_per_px": (0.002, 0.2), "camera_tilt_deg": (0.0, 30.0),
    "blur_sigma_px": (0.0, 5.0), "noise_sigma_gl": (0.0, 20.0), "shot_gain_gl": (0.0, 1.0),
    "cloud_pitch_mm": (0.005, 1.0), "depth_noise_mm": (0.0, 1.0), "outlier_fraction": (0.0, 0.2),
    "edge_band_mm": (0.0, 2.0), "edge_dropout": (0.0, 1.0), "edge_mix_fraction": (0.0, 1.0),
    "thickness_mm": (0.2, 20.0), "plate_tilt_deg": (0.0, 5.0), "top_depth_mm": (20.0, 2000.0),
    "focal_px": (500.0, 100000.0), "supersample": (1, 32), "max_cloud_points": (1000, 20_000_000),
    "background_level": (0.0, 1.6), "albedo_side": (0.0, 5.0),
}
_LIST_OVERRIDES = ("diameters_mm", "dist")


def rng_for(seed: int, stream: int) -> np.random.Generator:
    """An independent random stream per part of the scene: ``default_rng([seed, stream])``."""
    return np.random.default_rng([int(seed), stream])


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def check_overrides(ov: dict) -> dict:
    """Validate keyword overrides (names and ranges); returns them with numbers as float / int."""
    out = {}
    for k, v in ov.items():
        if v is None:
            continue
        if k in _LIST_OVERRIDES:
            arr = np.asarray(v, float).ravel()
            if not np.all(np.isfinite(arr)):
                raise InputError(f"{k} must be finite", path=k)
            if k == "diameters_mm" and (arr.size < 1 or arr.size > 3 or np.any(arr <= 0.2)):
                raise InputError("diameters_mm must hold 1-3 diameters > 0.2 mm", path=k)
            if k == "dist" and arr.size != 5:
                raise InputError("dist must be [k1, k2, p1, p2, k3]", path=k)
            out[k] = arr
            continue
        if k not in _OVERRIDES:
            raise InputError(f"unknown parameter {k!r} (known: {', '.join(sorted([*_OVERRIDES, *_LIST_OVERRIDES]))})",
                             path="simulate_plate")
        lo, hi = _OVERRIDES[k]
        try:
            fv = float(v)
        except (TypeError, ValueError):
            raise InputError(f"{k} must be a number, got {v!r}", path=k) from None
        if not (lo <= fv <= hi):
            raise InputError(f"{k} = {v} is outside [{lo}, {hi}]", path=k)
        out[k] = int(fv) if isinstance(lo, int) else fv
    return out


def pick(ov, key, drawn):
    """The override if given, else the drawn value (always drawn first, so that overriding one
    parameter never changes the others)."""
    return ov[key] if key in ov else drawn


def face_strip_mm(camera, frame, m, c, thickness_mm) -> float:
    """Width (mm, in the top plane, along the outward normal ``m``) of the side face as the camera
    sees it beyond the top edge: the bottom edge of the face back-projected through the camera onto
    the top plane. Negative when the camera looks at the face from behind (face hidden)."""
    n, d = frame.normal, frame.d_mm
    C = camera.centre_mm
    x_top = frame.to_mm((c * np.asarray(m, float))[None])[0]
    m3 = frame.basis @ np.asarray(m, float)
    s = thickness_mm / (C @ n - d + thickness_mm)
    return float(s * (C - x_top) @ m3)


def layout(rng, camera, frame, diam_mm, n_holes, fixed_diam, fixed_n, face_ok=None):
    """Boundary line and hole centres in plate coordinates, by rejection sampling.

    Constraints: the line crosses the image, with the image centre on the plate side; every rim
    projects inside the image with a 5 % border; hole edges >= 1 mm from the boundary and from
    each other; CD in
    [max(3, r + 1), 15] mm (after 30 failed lines, [r + 1, 15]: small fields of view). Drawn
    diameters shrink (x 0.75, at most 4 times) when they do not fit. Returns (m (2,), c,
    centres (k, 2), radii (k,)).
    ``face_ok(m, c)``, optional: the boundary is redrawn (up to 200 times) until it accepts it (the
    side face visible or hidden as asked).
    """
    n, d, to_uv = frame.normal, frame.d_mm, frame.to_uv
    w, h = camera.image_size
    lo = np.array([0.05 * w - 0.5, 0.05 * h - 0.5])
    hi = np.array([0.95 * w - 0.5, 0.95 * h - 0.5])
    theta = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    n_cand = 3000
    cand_px = lo + rng.random((n_cand, 2)) * (hi - lo)
    cand = to_uv(back_project_to_plane(camera, cand_px, n, d))
    corners = to_uv(back_project_to_plane(camera, np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5],
                                                             [w - 0.5, h - 0.5]]), n, d))
    c0 = corners.mean(axis=0)
    for attempt in range(60):
        for _ in range(200 if face_ok is not None else 1):
            phi = rng.uniform(0, 2 * np.pi)
            m = np.array([np.cos(phi), np.sin(phi)])
            reach = float(np.max((corners - c0) @ m))  # the plate side holds the image centre
            c = float(m @ c0 + rng.uniform(0.15, 0.65) * reach)
            if face_ok is None or face_ok(m, c):
                break
        else:
            raise InputError("no boundary direction gives the requested side-face visibility for this camera",
                             path="--side-face")
        cd = c - rowdot(cand, m)
        centres, radii = [], []
        for k in range(n_holes):
            r = diam_mm[k] / 2
            for _shrink in range(1 if fixed_diam else 5):
                cd_min = max(3.0, r + 1.0) if attempt < 30 else r + 1.0  # small views: relax CD >= 3
                ok = (cd >= cd_min) & (cd <= 15.0)
                for cj, rj in zip(centres, radii):
                    ok &= np.hypot(*(cand - cj).T) >= r + rj + 1.0
                idx = np.flatnonzero(ok)
                if idx.size:  # rim inside the image: check the candidates in order until one fits
                    for i0 in range(0, idx.size, 200):
                        sel = idx[i0:i0 + 200]
                        rim = (cand[sel][:, None, :] + r * ring[None]).reshape(-1, 2)
                        px = camera.project(frame.to_mm(rim)).reshape(sel.size, -1, 2)
                        inside = np.all((px >= lo) & (px <= hi), axis=(1, 2))
                        if np.any(inside):
                            break
                    if np.any(inside):
                        centres.append(cand[sel[np.argmax(inside)]])
                        radii.append(r)
                        break
                r = max(0.75, 0.75 * r)
            if len(centres) <= k:
                break
        if len(centres) == n_holes or (not fixed_n and centres and attempt >= 20):
            return m, c, np.array(centres), np.array(radii)
    diams = ", ".join(f"{v:.3g}" for v in diam_mm[:n_holes])
    raise InputError(f"cannot place {n_holes} hole(s) of diameter(s) {diams} mm "
                     f"with their margins in a {w} x {h} image; use a larger image or mm_per_px",
                     path="--image-size")


def make_cloud(geom, box_xy, prm: dict, rng: np.random.Generator):
    """The structured-light probe's cloud: lateral grid, orthographic +z rays, edge diffraction,
    depth noise, outliers, shuffled. Returns (points (N, 3), facts dict)."""
    p = prm["cloud_pitch_mm"]
    x = p * np.arange(np.floor(box_xy[0] / p), np.ceil(box_xy[2] / p) + 1)
    y = p * np.arange(np.floor(box_xy[1] / p), np.ceil(box_xy[3] / p) + 1)
    gx, gy = np.meshgrid(x, y)
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    origins = np.concatenate([xy, np.zeros((xy.shape[0], 1))], axis=1)
    dirs = np.broadcast_to(np.array([0.0, 0.0, 1.0]), origins.shape)
    hit = geom.intersect(origins, dirs)
    keep = hit.label >= 0
    if prm.get("background") == "void":  # nothing behind the part returns a point
        keep &= hit.label != 3
    xy, z = xy[keep], hit.t_mm[keep]
    z_top, z_tab = geom.top_depth_mm(xy), geom.table_depth_mm(xy)
    uv_top = geom.to_uv(np.concatenate([xy, z_top[:, None]], axis=1))
    band = geom.edge_distance_uv_mm(uv_top) < prm["edge_band_mm"]
    u = rng.random(xy.shape[0])
    drop = band & (u < prm["edge_dropout"])
    mix = band & ~drop & (u < prm["edge_dropout"] + (1 - prm["edge_dropout"]) * prm["edge_mix_fraction"])
    wmix = rng.random(xy.shape[0])
    z = np.where(mix, wmix * z_top + (1 - wmix) * z_tab, z)
    z = z + prm["depth_noise_mm"] * rng.standard_normal(z.shape[0])
    pts = np.concatenate([xy, z[:, None]], axis=1)[~drop]
    n_out = int(round(prm["outlier_fraction"] * pts.shape[0]))
    idx = rng.choice(pts.shape[0], size=n_out, replace=False)
    n_box = int(round(0.3 * n_out))
    shift = rng.uniform(0.2, 5.0, n_out - n_box) * rng.choice([-1.0, 1.0], n_out - n_box)
    pts[idx[n_box:], 2] += shift
    z_lo, z_hi = float(np.min(z_top)) - 2.0, float(np.max(z_tab)) + 5.0
    pts[idx[:n_box]] = np.stack([rng.uniform(box_xy[0], box_xy[2], n_box), rng.uniform(box_xy[1], box_xy[3], n_box),
                                 rng.uniform(z_lo, z_hi, n_box)], axis=1)
    perm = rng.permutation(pts.shape[0])
    facts = {"n_points": int(pts.shape[0]), "n_grid": int(keep.size), "n_outliers": n_out, "n_outliers_box": n_box,
             "n_band": int(band.sum()), "n_dropped": int(drop.sum()), "n_mixed": int(mix.sum()),
             "outlier_box_mm": [float(box_xy[0]), float(box_xy[1]), z_lo, float(box_xy[2]), float(box_xy[3]), z_hi]}
    return pts[perm], facts


def truth_record(geom, camera, prm: dict, *, mpp_scale, seed, noise_seed, texture, drawn,
           cloud_facts, n_edge_px) -> dict:
    m, c = geom.edge_normal_uv, geom.edge_offset_mm
    centres_mm = geom.to_mm(geom.hole_centres_uv_mm)
    centres_px = camera.project(centres_mm)
    p_line, d_line = geom.boundary_line()
    holes = [{"index": i, "center_mm": centres_mm[i], "diameter_mm": 2 * float(r),
              "center_uv_mm": geom.hole_centres_uv_mm[i], "center_px": centres_px[i],
              "bottom_center_mm": geom.to_mm(geom.hole_centres_uv_mm[i:i + 1], geom.thickness_mm)[0]}
             for i, r in enumerate(geom.hole_radii_mm)]
    cds = [{"hole": i, "line": 0, "distance_mm": float(c - geom.hole_centres_uv_mm[i] @ m)} for i in range(len(holes))]
    cloud_keys = ("cloud_pitch_mm", "cloud_pitch_drawn_mm", "depth_noise_mm", "outlier_fraction", "edge_band_mm",
                  "edge_dropout", "edge_mix_fraction", "max_cloud_points")
    # The set-up keys (background ... side_face_strip_mm) are there for plate scenes; other scenes
    # that reuse this record may not draw them.
    image_keys = ("exposure_gl", "ambient", "albedo_top", "albedo_wall", "albedo_side", "albedo_table",
                  "background", "backlight", "background_level", "side_face", "side_face_strip_mm",
                  "blur_sigma_px", "noise_sigma_gl", "shot_gain_gl", "supersample")
    return {
        "schema_version": 1,
        "generator": "fusedge.sim.plate",
        "frame": "sensor: x right, y down, z depth away from the sensor; mm",
        "holes": holes,
        "lines": [{"index": 0, "point_mm": p_line, "direction": d_line, "outward_normal": geom.edge_normal_mm,
                   "description": "top edge of the plate; the plate lies on the side opposite outward_normal"}],
        "critical_dimensions": cds,
        "top_plane": {"normal": geom.normal, "d_mm": geom.d_mm},
        "table_plane": {"normal": geom.normal, "d_mm": geom.d_mm - geom.thickness_mm},
        "thickness_mm": geom.thickness_mm,
        "mm_per_px": float(mpp_scale[0]), "mm_per_px_x": float(mpp_scale[1]), "mm_per_px_y": float(mpp_scale[2]),
        "hole_centers_px": centres_px,
        "plate_frame": {"origin_mm": geom.origin_mm, "e_u": geom.e_u, "e_v": geom.e_v,
                        "edge_normal_uv": m, "edge_offset_mm": c},
        "params": {"seed": int(seed), "texture": texture, **drawn, "thickness_mm": geom.thickness_mm,
                   "image_size": list(camera.image_size), "dist": camera.dist,
                   "image": {k: prm[k] for k in image_keys if k in prm}, "cloud": {k: prm[k] for k in cloud_keys}},
        "capture": {"noise_seed": int(noise_seed), "n_supersampled_px": int(n_edge_px), **cloud_facts},
    }


def jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
