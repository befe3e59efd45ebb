"""The paper's wooden test block (about 122 x 125 x 35 mm) and its `sim block` rendering.

Block frame: origin at the block's left-bottom corner on the platform, x along the length,
y along the width, z up (mm). Four features: triangle, rectangle and circle pockets cut into the
top face and painted black, and an unpainted notch cut through the full height into the front side
(y = 0) of the outline.

This module is the simulator: it imports nothing from fusedge except ``errors``/``types`` and has
its own point-in-polygon, projection and rendering code, so that it never shares code with what it
tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusedge.sim._ply import atomic_write
from fusedge.errors import InputError

FEATURE_KINDS = ("triangle", "rectangle", "circle", "notch")


def _points_in_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule point-in-polygon, vectorised over points. xy (N, 2), poly (K, 2) -> (N,) bool."""
    x = xy[:, 0][:, None]
    y = xy[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    p1 = np.roll(poly, -1, axis=0)
    x1, y1 = p1[:, 0][None, :], p1[:, 1][None, :]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_int = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    hit = crosses & (x < x_int)
    return (np.count_nonzero(hit, axis=1) % 2) == 1


def _in_polygon_chunked(xy: np.ndarray, poly: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    out = np.zeros(len(xy), dtype=bool)
    step = max(1, chunk // max(1, len(poly)))
    for i in range(0, len(xy), step):
        out[i:i + step] = _points_in_polygon(xy[i:i + step], poly)
    return out


@dataclass(frozen=True)
class BlockFeature:
    """One feature of the block.

    Attributes
    ----------
    kind : str
        "triangle" | "rectangle" | "circle" | "notch".
    polygon_mm : ndarray (K, 2)
        Boundary in the block frame (counter-clockwise); a circle is a 128-gon.
    depth_mm : float
        Depth below the top face (the notch goes through the full height).
    painted : bool
        Painted black (pockets) or bare wood (the notch).
    center_mm, radius_mm : circle only (exact geometry for ``height_at``).
    """

    kind: str
    polygon_mm: np.ndarray
    depth_mm: float
    painted: bool
    center_mm: np.ndarray | None = field(default=None, repr=False)
    radius_mm: float | None = None

    def contains(self, xy_mm: np.ndarray) -> np.ndarray:
        xy_mm = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        if self.kind == "circle" and self.center_mm is not None:
            return np.hypot(*(xy_mm - self.center_mm).T) < self.radius_mm
        return _in_polygon_chunked(xy_mm, self.polygon_mm)

    @property
    def corners_mm(self) -> np.ndarray:
        """(M, 2) true corners of the feature (none for a circle)."""
        if self.kind == "circle":
            return np.zeros((0, 2))
        return np.asarray(self.polygon_mm, dtype=np.float64).copy()


@dataclass(frozen=True)
class BlockGeometry:
    """The block: a box with pockets in the top and a notch in the front side (mm, block frame)."""

    length_mm: float
    width_mm: float
    height_mm: float
    features: tuple[BlockFeature, ...]

    def _feature(self, kind: str) -> BlockFeature | None:
        for f in self.features:
            if f.kind == kind:
                return f
        return None

    def in_outline(self, xy_mm) -> np.ndarray:
        """(N,) bool: inside the block's footprint (the notch excluded)."""
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        inside = ((xy[:, 0] >= 0) & (xy[:, 0] <= self.length_mm)
                  & (xy[:, 1] >= 0) & (xy[:, 1] <= self.width_mm))
        notch = self._feature("notch")
        if notch is not None and inside.any():
            idx = np.flatnonzero(inside)
            inside[idx[notch.contains(xy[idx])]] = False
        return inside

    def height_at(self, xy_mm) -> np.ndarray:
        """(N,) height above the platform in mm at block-frame points (N, 2); 0 off the block."""
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        h = np.where(self.in_outline(xy), self.height_mm, 0.0)
        on = np.flatnonzero(h > 0)
        for f in self.features:
            if f.kind == "notch" or on.size == 0:
                continue
            hit = on[f.contains(xy[on])]
            h[hit] = self.height_mm - f.depth_mm
        return h

    def painted_at(self, xy_mm) -> np.ndarray:
        """(N,) bool: inside a painted (black) pocket."""
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(len(xy), dtype=bool)
        on = np.flatnonzero(self.in_outline(xy))
        for f in self.features:
            if f.painted and on.size:
                out[on[f.contains(xy[on])]] = True
        return out

    def outline_mm(self) -> np.ndarray:
        """(K, 2) outer boundary polygon (counter-clockwise) including the notch."""
        L, W = self.length_mm, self.width_mm
        notch = self._feature("notch")
        if notch is None:
            return np.array([[0, 0], [L, 0], [L, W], [0, W]], dtype=np.float64)
        # notch polygon: (x0, 0-), (x1, 0-), (x1, y1), (x0, y1) -> boundary goes in and out of it
        p = notch.polygon_mm
        x0, x1 = float(p[:, 0].min()), float(p[:, 0].max())
        depth = float(p[:, 1].max())
        return np.array([[0, 0], [x0, 0], [x0, depth], [x1, depth], [x1, 0],
                         [L, 0], [L, W], [0, W]], dtype=np.float64)

    def corners_mm(self) -> np.ndarray:
        """(M, 2) truth corners: the outline's (incl. the notch) then the triangle's and rectangle's."""
        parts = [self.outline_mm()]
        for kind in ("triangle", "rectangle"):
            f = self._feature(kind)
            if f is not None:
                parts.append(f.corners_mm)
        return np.vstack(parts)

    def corner_labels(self) -> list[str]:
        """Feature kind of each row of :meth:`corners_mm` ("outline" for the outer boundary)."""
        labels = ["outline"] * len(self.outline_mm())
        for kind in ("triangle", "rectangle"):
            f = self._feature(kind)
            if f is not None:
                labels += [kind] * len(f.corners_mm)
        return labels


def _circle_polygon(c, r, n=128):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)])


def make_block(seed=None, **overrides) -> BlockGeometry:
    """The paper's block; ``seed`` jitters dimensions (+-2 mm) and feature positions (+-3 mm).

    Parameters
    ----------
    seed : int or None
        None gives the nominal block; a seed gives a deterministic jittered variant.
    **overrides
        ``length_mm``, ``width_mm``, ``height_mm``, ``pocket_depth_mm``, ``notch_width_mm``,
        ``notch_depth_mm`` replace the nominal values.
    """
    nominal = dict(length_mm=122.0, width_mm=125.0, height_mm=35.0, pocket_depth_mm=6.0,
                   notch_width_mm=22.0, notch_depth_mm=16.0)
    unknown = set(overrides) - set(nominal)
    if unknown:
        raise InputError(f"unknown block parameter(s): {', '.join(sorted(unknown))}")
    p = {**nominal, **{k: float(v) for k, v in overrides.items()}}
    rng = np.random.default_rng(seed) if seed is not None else None

    def j(v, amp):
        return v if rng is None else v + float(rng.uniform(-amp, amp))

    L = j(p["length_mm"], 2.0) if "length_mm" not in overrides else p["length_mm"]
    W = j(p["width_mm"], 2.0) if "width_mm" not in overrides else p["width_mm"]
    H = p["height_mm"]
    if min(L, W, H) <= 0 or L < 60 or W < 60:
        raise InputError(f"block too small: {L} x {W} x {H} mm (needs >= 60 x 60)")
    dp = p["pocket_depth_mm"]
    if not 0 < dp < H:
        raise InputError(f"pocket depth {dp} mm must be in (0, height {H})")
    sx, sy = L / 122.0, W / 125.0
    # triangle (upper left), rectangle (upper right), circle (lower left), notch in the front side
    tri = np.array([[14.0, 70.0], [50.0, 70.0], [28.0, 108.0]])
    rect_c = np.array([j(88.0, 3.0), j(88.0, 3.0)])
    rect = rect_c + np.array([[-16.0, -12.0], [16.0, -12.0], [16.0, 12.0], [-16.0, 12.0]])
    circ_c = np.array([j(34.0, 3.0), j(36.0, 3.0)])
    circ_r = j(14.0, 1.0)
    tri = tri + np.array([j(0.0, 3.0), j(0.0, 3.0)])
    scale = np.array([sx, sy])
    tri, rect, circ_c = tri * scale, rect * scale, circ_c * scale
    nx = j(84.0, 3.0) * sx
    nw, nd = p["notch_width_mm"], p["notch_depth_mm"]
    notch = np.array([[nx - nw / 2, -1.0], [nx + nw / 2, -1.0], [nx + nw / 2, nd], [nx - nw / 2, nd]])
    feats = (
        BlockFeature("triangle", tri, dp, True),
        BlockFeature("rectangle", rect, dp, True),
        BlockFeature("circle", _circle_polygon(circ_c, circ_r), dp, True, center_mm=circ_c, radius_mm=circ_r),
        BlockFeature("notch", notch, H, False),
    )
    return BlockGeometry(L, W, H, feats)


# ----------------------------------------------------------------------------------------------
# Rendering: a range image on its own pixel grid and an intensity image related to it by a random
# affine, with wood grain, black paint, cast shadows, blur and noise.
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BlockScene:
    """A rendered block scene with its truth.

    Attributes
    ----------
    range_mm : ndarray (H_r, W_r) float32
        ``range_format`` "depth": depth from the sensor (mm, smaller = nearer), ``standoff_mm -
        height``; "height": height above the platform (mm, larger = nearer), exactly 0 on the
        platform (noise on the block only, as a height map referenced to its platform).
    intensity : ndarray (H_i, W_i) uint8
        Grey-level image.
    affine_range_to_intensity : ndarray (3, 3)
        Maps homogeneous range pixels (x=col, y=row, 1) to intensity pixels.
    range_px_to_mm : ndarray (3, 3)
        Maps homogeneous range pixels to block-frame mm (x, y, 1).
    corners_mm, corners_range_px, corners_intensity_px : ndarray (M, 2)
        Truth corners (outline incl. notch, triangle, rectangle) in the block frame and both images.
    corner_labels : list of str
    shadow_direction : ndarray (2,)
        Unit direction (block frame) in which the shadows fall; ``shadow_length_mm`` their length
        for the full block height.
    geometry : BlockGeometry
    range_format : str
        "depth" or "height" (see ``range_mm``).
    look : dict
        The scene's drawn variety (pitch, light, pockets, grain), for the truth file.
    """

    range_mm: np.ndarray
    intensity: np.ndarray
    affine_range_to_intensity: np.ndarray
    range_px_to_mm: np.ndarray
    corners_mm: np.ndarray
    corners_range_px: np.ndarray
    corners_intensity_px: np.ndarray
    corner_labels: list
    shadow_direction: np.ndarray
    shadow_length_mm: float
    geometry: BlockGeometry
    seed: int | None = None
    range_format: str = "depth"
    look: dict = field(default_factory=dict)

    def truth_dict(self) -> dict:
        return {
            "schema_version": 1,
            "seed": self.seed,
            "range_format": self.range_format,
            "look": self.look,
            "affine_range_to_intensity": self.affine_range_to_intensity.tolist(),
            "range_px_to_mm": self.range_px_to_mm.tolist(),
            "block_mm": {"length_mm": self.geometry.length_mm, "width_mm": self.geometry.width_mm,
                         "height_mm": self.geometry.height_mm},
            "shadow_direction": self.shadow_direction.tolist(),
            "shadow_length_mm": self.shadow_length_mm,
            "range_shape": list(self.range_mm.shape),
            "intensity_shape": list(self.intensity.shape),
            "corners": [
                {"kind": k, "block_mm": m.tolist(), "range_px": r.tolist(), "intensity_px": i.tolist()}
                for k, m, r, i in zip(self.corner_labels, self.corners_mm, self.corners_range_px,
                                      self.corners_intensity_px)
            ],
        }


def random_affine(rng: np.random.Generator, *, scale=(1.3, 1.8), max_rotation_deg: float = 10.0,
                  max_shear: float = 0.05) -> np.ndarray:
    """Random 2x2 linear part: anisotropic scale in ``scale`` per axis (default 1.3-1.8), rotation
    +-``max_rotation_deg``, shear +-``max_shear``."""
    sx, sy = rng.uniform(scale[0], scale[1], size=2)
    th = np.deg2rad(rng.uniform(-max_rotation_deg, max_rotation_deg))
    sh = rng.uniform(-max_shear, max_shear)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    S = np.array([[1.0, sh], [0.0, 1.0]])
    return R @ S @ np.diag([sx, sy])


def _segments_hit_polygon(q: np.ndarray, v: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) bool: segment q -> q + v (v (2,)) intersects the polygon's boundary or ends inside it."""
    hit = _in_polygon_chunked(q + v, poly)
    a = poly
    b = np.roll(poly, -1, axis=0)
    for p0, p1 in zip(a, b):
        e = p1 - p0
        den = v[0] * e[1] - v[1] * e[0]
        if abs(den) < 1e-12:
            continue
        w = p0 - q
        t = (w[:, 0] * e[1] - w[:, 1] * e[0]) / den
        s = (w[:, 0] * v[1] - w[:, 1] * v[0]) / den
        hit |= (t > 1e-9) & (t <= 1) & (s >= 0) & (s <= 1)
    return hit


def _albedo(g: BlockGeometry, xy: np.ndarray, phase: float, grain_amp: float) -> np.ndarray:
    """Reflectance in [0, 1] at block-frame points: platform, wood grain, black paint."""
    h = g.height_at(xy)
    on_block = h > 0
    x, y = xy[:, 0], xy[:, 1]
    wood = 0.66 + grain_amp * np.sin(2 * np.pi * (y + 2.5 * np.sin(2 * np.pi * x / 47.0 + phase)) / 3.1)
    wood += 0.5 * grain_amp * np.sin(2 * np.pi * (y + 1.7 * np.sin(2 * np.pi * x / 19.0)) / 1.3 + phase)
    a = np.where(on_block, wood, 0.30)
    a[g.painted_at(xy)] = 0.07
    return a


def render_block_scene(geometry: BlockGeometry | None = None, *, seed: int | None = 0,
                       range_px_mm: float = 1.0, margin_mm: float = 20.0, standoff_mm: float = 500.0,
                       range_noise_mm: float = 0.05, intensity_noise: float = 1.5,
                       grain_amp: float = 0.02, supersample: int = 3, range_supersample: int = 6,
                       affine: np.ndarray | None = None, range_format: str = "depth",
                       scale_range=(1.3, 1.8), max_rotation_deg: float = 10.0, max_shear: float = 0.05,
                       light_azimuth_deg: float | None = None,
                       light_elevation_deg: float | None = None) -> BlockScene:
    """Render a block scene (range image + intensity image related by a random affine).

    Parameters
    ----------
    geometry : BlockGeometry, optional
        Default ``make_block(seed)``.
    seed : int or None
        Drives the block jitter, the affine, the light and the noise (deterministic).
    range_px_mm : float
        Size of a range pixel on the platform (mm).
    affine : ndarray (3, 3), optional
        Use this range-to-intensity affine instead of a random one.
    supersample, range_supersample : int
        Samples per pixel side (area averaging) of the intensity and range images.
    range_format : {"depth", "height"}
        Depth from the sensor (``standoff_mm - height``) or height above the platform (exactly 0
        on the platform).
    scale_range, max_rotation_deg, max_shear :
        Ranges of the random affine (per-axis scale, rotation, shear).
    light_azimuth_deg : float, optional
        Direction in which the shadows fall, degrees from the block's -y axis towards +x (default:
        drawn in +-35 deg, over the notch side).
    light_elevation_deg : float, optional
        Elevation of the light (default drawn in 60-70 deg).
    """
    if range_px_mm <= 0 or supersample < 1 or range_supersample < 1:
        raise InputError("range_px_mm must be > 0 and supersample >= 1")
    if range_format not in ("depth", "height"):
        raise InputError(f"range format must be 'depth' or 'height', got {range_format!r}")
    if light_elevation_deg is not None and not 10.0 <= light_elevation_deg <= 90.0:
        raise InputError(f"light elevation must be in [10, 90] deg, got {light_elevation_deg}")
    rng = np.random.default_rng(seed)
    g = geometry if geometry is not None else make_block(seed)
    s = float(range_px_mm)
    m = float(margin_mm)
    w_r = int(np.ceil((g.length_mm + 2 * m) / s)) + 1
    h_r = int(np.ceil((g.width_mm + 2 * m) / s)) + 1
    # range pixel (c, r) -> block (x, y): x = -m + c s, y = W + m - r s  (image rows go down)
    px2mm = np.array([[s, 0, -m], [0, -s, g.width_mm + m], [0, 0, 1.0]])
    mm2px = np.linalg.inv(px2mm)

    # --- range image: area-averaged height over each pixel (supersampled), depth = standoff - h
    k = int(range_supersample)
    off = (np.arange(k) + 0.5) / k - 0.5
    cc, rr = np.meshgrid(np.arange(w_r), np.arange(h_r))
    sub = np.stack(np.meshgrid(off, off), -1).reshape(-1, 2)
    pts = (np.stack([cc, rr], -1).reshape(-1, 1, 2) + sub[None]).reshape(-1, 2)
    xy = pts @ px2mm[:2, :2].T + px2mm[:2, 2]
    hgt = g.height_at(xy).reshape(h_r * w_r, -1).mean(axis=1).reshape(h_r, w_r)
    noise = rng.normal(0.0, range_noise_mm, size=hgt.shape)
    if range_format == "depth":
        rng_img = standoff_mm - hgt + noise
    else:   # a height map referenced to its platform: 0 there, noise on the block only
        rng_img = np.where(hgt > 0, np.maximum(hgt + noise, 0.0), 0.0)

    # --- the affine between the maps
    if affine is None:
        lin = random_affine(rng, scale=scale_range, max_rotation_deg=max_rotation_deg, max_shear=max_shear)
        frame = np.array([[0, 0], [w_r - 1, 0], [w_r - 1, h_r - 1], [0, h_r - 1]], dtype=float) @ lin.T
        shift = -frame.min(axis=0) + rng.uniform(6.0, 20.0, size=2)
        A = np.eye(3)
        A[:2, :2], A[:2, 2] = lin, shift
        size = np.ceil(frame.max(axis=0) + shift + rng.uniform(6.0, 20.0, size=2)).astype(int)
    else:
        A = np.asarray(affine, dtype=np.float64)
        frame = np.array([[0, 0, 1], [w_r - 1, 0, 1], [w_r - 1, h_r - 1, 1], [0, h_r - 1, 1]]) @ A.T
        size = np.ceil(frame[:, :2].max(axis=0) + 10).astype(int)
    w_i, h_i = int(size[0]), int(size[1])

    # --- light: by default shadows fall roughly towards -y (over the notch), elevation 60-70 deg
    az = np.deg2rad(rng.uniform(-35.0, 35.0) if light_azimuth_deg is None else light_azimuth_deg)
    elev = rng.uniform(60.0, 70.0)
    elev = np.deg2rad(elev if light_elevation_deg is None else light_elevation_deg)
    shadow_dir = np.array([np.sin(az), -np.cos(az)])
    shadow_len = g.height_mm / np.tan(elev)

    # --- intensity image, supersampled: intensity pixel -> range pixel -> block mm
    k = int(supersample)
    off = (np.arange(k) + 0.5) / k - 0.5
    sub = np.stack(np.meshgrid(off, off), -1).reshape(-1, 2)
    cc, rr = np.meshgrid(np.arange(w_i), np.arange(h_i))
    pts = (np.stack([cc, rr], -1).reshape(-1, 1, 2) + sub[None]).reshape(-1, 2)
    M = px2mm @ np.linalg.inv(A)
    xy = pts @ M[:2, :2].T + M[:2, 2]
    alb = _albedo(g, xy, phase=float(rng.uniform(0, 2 * np.pi)), grain_amp=grain_amp)
    on_ground = g.height_at(xy) <= 0
    shade = np.ones(len(xy))
    gi = np.flatnonzero(on_ground)
    # a ground point is in shadow if the segment towards the light crosses the block's footprint
    towards_light = -shadow_dir * shadow_len
    near = gi[(xy[gi, 0] > -shadow_len - 1) & (xy[gi, 0] < g.length_mm + shadow_len + 1)
              & (xy[gi, 1] > -shadow_len - 1) & (xy[gi, 1] < g.width_mm + shadow_len + 1)]
    shadowed = near[_segments_hit_polygon(xy[near], towards_light, g.outline_mm())]
    shade[shadowed] = 0.35
    # pocket walls shadow the pocket floor (the pockets are convex: a floor point is in shadow when
    # the point the light ray leaves the top face at is outside the pocket)
    on_block = np.flatnonzero(~on_ground)
    for f in g.features:
        if f.kind == "notch" or f.depth_mm <= 0:
            continue
        cand = on_block[f.contains(xy[on_block])]
        back = xy[cand] - shadow_dir * shadow_len * f.depth_mm / g.height_mm
        shade[cand[~f.contains(back)]] = 0.35
    img = (alb * shade * 235.0).reshape(h_i * w_i, -1).mean(axis=1).reshape(h_i, w_i)
    import cv2  # library blur (optics PSF)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.6)
    img = img + rng.normal(0.0, intensity_noise, size=img.shape)
    intensity = np.clip(np.rint(img), 0, 255).astype(np.uint8)

    corners_mm = g.corners_mm()
    c_r = corners_mm @ mm2px[:2, :2].T + mm2px[:2, 2]
    c_i = c_r @ A[:2, :2].T + A[:2, 2]
    look = {"range_px_mm": s, "light_azimuth_deg": float(np.rad2deg(az)),
            "light_elevation_deg": float(np.rad2deg(elev)), "grain_amp": float(grain_amp),
            "pockets": {f.kind: pocket_style(f) for f in g.features if f.kind != "notch"}}
    return BlockScene(rng_img.astype(np.float32), intensity, A, px2mm, corners_mm, c_r, c_i,
                      g.corner_labels(), shadow_dir, float(shadow_len), g, seed, range_format, look)


POCKET_STYLES = ("cut+painted", "cut", "painted")


def pocket_style(f: BlockFeature) -> str:
    """"cut+painted" (the paper's pockets), "cut" (bare wood) or "painted" (flat, paint only)."""
    if f.depth_mm <= 0:
        return "painted"
    return "cut+painted" if f.painted else "cut"


def with_pocket_styles(g: BlockGeometry, styles: dict) -> BlockGeometry:
    """The block with each pocket (triangle/rectangle/circle) cut and painted as ``styles`` says."""
    from dataclasses import replace

    depth = next(f.depth_mm for f in g.features if f.kind != "notch" and f.depth_mm > 0)
    feats = []
    for f in g.features:
        st = styles.get(f.kind)
        if f.kind == "notch" or st is None:
            feats.append(f)
            continue
        if st not in POCKET_STYLES:
            raise InputError(f"pocket style must be one of {', '.join(POCKET_STYLES)}, got {st!r}")
        feats.append(replace(f, depth_mm=0.0 if st == "painted" else depth, painted=st != "cut"))
    return replace(g, features=tuple(feats))


def block_variety(seed: int) -> tuple[BlockGeometry, dict]:
    """A jittered block and the rendering keywords of a scene with the variety real captures have.

    Drawn from ``seed`` (independently of the rendering's own draws): range pitch 0.5-1 mm,
    per-axis scale 1.2-2.0, rotation +-15 deg, shear +-0.05, light from any side at 45-70 deg
    elevation, each pocket cut and painted (1/2), cut only (1/4) or painted only (1/4), wood grain
    amplitude 0.01-0.06. Returns ``(geometry, kwargs for render_block_scene)``.
    """
    r = np.random.default_rng([int(seed), 7])
    styles = {k: POCKET_STYLES[int(r.choice(3, p=[0.5, 0.25, 0.25]))] for k in ("triangle", "rectangle", "circle")}
    g = with_pocket_styles(make_block(seed), styles)
    kw = dict(range_px_mm=float(r.uniform(0.5, 1.0)), scale_range=(1.2, 2.0), max_rotation_deg=15.0,
              max_shear=0.05, light_azimuth_deg=float(r.uniform(0.0, 360.0)),
              light_elevation_deg=float(r.uniform(45.0, 70.0)), grain_amp=float(r.uniform(0.01, 0.06)))
    return g, kw


def write_block_scene(scene: BlockScene, out_dir, *, range_file: str = "tiff",
                      scale_mm_per_count: float = 0.01) -> dict:
    """Write the range image, ``intensity.png`` and ``truth.json``; returns the paths.

    ``range_file`` "tiff": ``range.tiff``, float32 mm; "png": ``range.png``, 16-bit counts of
    ``scale_mm_per_count`` mm (the scale is in ``truth.json``; a depth of 500 mm at 0.01 mm per
    count is 50000 counts).
    """
    import json
    from pathlib import Path

    import cv2
    import tifffile

    if range_file not in ("tiff", "png"):
        raise InputError(f"range file must be 'tiff' or 'png', got {range_file!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = "range.tiff" if range_file == "tiff" else "range.png"
    paths = {"range": out / name, "intensity": out / "intensity.png", "truth": out / "truth.json"}

    def _png(img):
        def write(p):
            if not cv2.imwrite(str(p), img):
                raise InputError("could not write PNG", p)
        return write

    if range_file == "tiff":
        atomic_write(paths["range"], lambda p: tifffile.imwrite(p, scene.range_mm))
    else:
        if not scale_mm_per_count > 0:
            raise InputError(f"scale must be > 0 mm per count, got {scale_mm_per_count}")
        counts = np.rint(np.asarray(scene.range_mm, dtype=np.float64) / scale_mm_per_count)
        if counts.max() > 65535 or counts.min() < 0:
            raise InputError(f"range {float(np.min(scene.range_mm)):.1f}..{float(np.max(scene.range_mm)):.1f} mm "
                             f"does not fit 16 bits at {scale_mm_per_count} mm per count")
        atomic_write(paths["range"], _png(counts.astype(np.uint16)))
    atomic_write(paths["intensity"], _png(scene.intensity))
    truth = scene.truth_dict()
    truth["range_file"] = {"name": name, "format": scene.range_format,
                           "scale_mm_per_count": None if range_file == "tiff" else float(scale_mm_per_count)}
    text = json.dumps(truth, indent=2) + "\n"
    atomic_write(paths["truth"], lambda p: Path(p).write_text(text))
    return {k: str(v) for k, v in paths.items()}
