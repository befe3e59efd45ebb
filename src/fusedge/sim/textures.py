"""Surface textures of the plate top, as albedo rasters in plate coordinates (mm).

A texture is pre-rendered on a raster whose texel is a quarter of the camera pixel's footprint on
the part, plus a copy box-filtered to one pixel footprint: the renderer samples the filtered copy
bilinearly once per pixel and the raw copy at its sub-pixel samples, so both give the pixel's area
average. Albedo is relative (about 1 on average); specular lobes exceed 1 and saturate the camera.

Kinds
-----
``plain``
    Uniform with a faint low-frequency variation (a few per cent).
``fibre``
    Woven composite: two families of tows at a random angle (plain or twill weave), each tow with
    fine striations along its fibres and darker resin lines between tows; plus loose fibres: many
    thin, long, straight bright or dark segments, some crossing or grazing the hole rims and some
    running next to and almost parallel with the plate boundary.
``shiny``
    Machined metal: faint brushing marks and elongated saturated specular lobes, some at the rims.

The texture lives on the top surface only; it never moves the true rim or boundary edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusedge.errors import InputError

TEXTURES = ("plain", "fibre", "shiny")
SUPER = 4  # texels per pixel footprint (the raster is 4x finer than the camera's pixel on the part)


@dataclass(frozen=True)
class TextureRaster:
    """An albedo raster over a rectangle of plate coordinates.

    Attributes
    ----------
    kind : str
    origin_uv_mm : ndarray (2,)
        Plate coordinates (u, v) of the centre of raw texel [0, 0]; texel [i, j] is at
        ``origin + texel_mm * (j, i)`` (column j along u, row i along v).
    texel_mm : float
    raw : ndarray (Ht, Wt) float32
        Albedo at texel centres.
    filtered : ndarray (Ht, Wt) float32
        ``raw`` averaged over a SUPER x SUPER box (one pixel footprint); its texel [i, j] is centred
        half a texel before raw's, at ``origin + texel_mm * (j - 0.5, i - 0.5)``.
    waves : tuple of (ku, kv, phase, amp)
        Low-frequency variation (wavelengths >= 4 mm), evaluated analytically at the samples:
        albedo = raster * (1 + sum amp cos(ku u + kv v + phase)).
    """

    kind: str
    origin_uv_mm: np.ndarray
    texel_mm: float
    raw: np.ndarray
    filtered: np.ndarray
    waves: tuple = ()

    def sample(self, uv_mm: np.ndarray, *, filtered: bool = True) -> np.ndarray:
        """Bilinear albedo (N,) at plate coordinates (N, 2) mm (edge texels repeat outside)."""
        uv = np.asarray(uv_mm, dtype=np.float64).reshape(-1, 2)
        n = uv.shape[0]
        if n == 0:
            return np.zeros(0)
        if self.raw.size <= 4:  # a constant raster ("plain"): only the analytic waves
            return self._waves(uv, np.ones(n))
        shift = 0.5 if filtered else 0.0
        col = (uv[:, 0] - self.origin_uv_mm[0]) / self.texel_mm + shift
        row = (uv[:, 1] - self.origin_uv_mm[1]) / self.texel_mm + shift
        width = 1024
        pad = (-n) % width
        mx = np.pad(col, (0, pad)).astype(np.float32).reshape(-1, width)
        my = np.pad(row, (0, pad)).astype(np.float32).reshape(-1, width)
        src = self.filtered if filtered else self.raw
        out = np.empty(mx.shape, dtype=np.float32)
        for s in range(0, mx.shape[0], 2048):  # keep cv2.remap's destination height moderate
            out[s:s + 2048] = cv2.remap(src, mx[s:s + 2048], my[s:s + 2048], cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE)
        return self._waves(uv, out.ravel()[:n].astype(np.float64))

    def _waves(self, uv: np.ndarray, alb: np.ndarray) -> np.ndarray:
        if self.waves:
            var = np.zeros(uv.shape[0])
            for ku, kv, ph, a in self.waves:
                var += a * np.cos(ku * uv[:, 0] + kv * uv[:, 1] + ph)
            alb *= 1 + var
        return alb


def _lowfreq(rng, n_terms: int, amp: float, wl_mm: tuple[float, float]):
    """Random plane waves: tuple of (ku, kv, phase, amplitude)."""
    ang = rng.uniform(0, np.pi, n_terms)
    k = 2 * np.pi / rng.uniform(*wl_mm, n_terms)
    ph = rng.uniform(0, 2 * np.pi, n_terms)
    a = amp * rng.uniform(0.5, 1.0, n_terms) / np.sqrt(n_terms)
    return tuple((float(k[i] * np.cos(ang[i])), float(k[i] * np.sin(ang[i])), float(ph[i]), float(a[i]))
                 for i in range(n_terms))


def _add_waves(out, u, v, waves):
    """out (h, w) += sum of a cos(ku u + kv v + ph) on the grid u (w,) x v (h,), separably."""
    for ku, kv, ph, a in waves:
        cu, su = np.cos(ku * u + ph).astype(np.float32), np.sin(ku * u + ph).astype(np.float32)
        cv_, sv = (a * np.cos(kv * v)).astype(np.float32), (a * np.sin(kv * v)).astype(np.float32)
        out += cv_[:, None] * cu[None, :]
        out -= sv[:, None] * su[None, :]


def _tow_profile(x_mm, p, fam: int):
    """Albedo across the tows of one family (1-D, function of the across-tow coordinate):
    per-tow level, fibre striations along the tow, dark resin groove between tows."""
    w = p["tow_mm"]
    idx = np.floor(x_mm / w)
    frac = x_mm / w - idx
    two = 2 * np.pi
    st = (np.cos(two * x_mm / p["striae_mm"][fam] + p["phase"][2 * fam])
          + 0.6 * np.cos(two * x_mm / (p["striae_mm"][fam] * 0.6180339) + p["phase"][2 * fam + 1]))
    level = (p["level_a"], p["level_b"])[fam] * (1 + p["tow_var"][fam][idx.astype(np.int64) % 64]
                                                 + 0.6 * p["striae_amp"] * st)
    edge = np.minimum(frac, 1 - frac) * w
    return level * (1 - p["gap_depth"] * np.exp(-(edge / p["gap_mm"]) ** 2)), idx.astype(np.int64)


def _weave(shape, lo, texel, p):
    """Woven tows on the uv raster (shape (Ht, Wt), texel [0, 0] at uv ``lo``) -> float32.

    Rendered on an axis-aligned raster in the tows' own frame (s along family-A tows, t along
    family-B tows) with texels twice as large (the finest weave detail, 0.04 mm striations, still
    spans >= 3 of them), where the pattern is an outer "where" of two 1-D profiles; then rotated
    and magnified onto the uv raster with bilinear interpolation.
    """
    ht, wt = shape
    tw = 2 * texel
    ca, sa = np.cos(p["angle"]), np.sin(p["angle"])
    corners = lo + texel * np.array([[0, 0], [wt - 1, 0], [0, ht - 1], [wt - 1, ht - 1]], float)
    s_c = corners[:, 0] * ca + corners[:, 1] * sa
    t_c = -corners[:, 0] * sa + corners[:, 1] * ca
    s0, t0 = s_c.min() - 2 * tw, t_c.min() - 2 * tw
    ns = int(np.ceil((s_c.max() - s0) / tw)) + 3
    nt = int(np.ceil((t_c.max() - t0) / tw)) + 3
    s = s0 + tw * np.arange(ns)
    t = t0 + tw * np.arange(nt)
    prof_a, ia = _tow_profile(t, p, 0)  # family-A tows run along s: their profile is across t
    prof_b, ib = _tow_profile(s, p, 1)
    if p["twill"]:  # 2/2 twill: family A on top where (ia + ib) mod 4 < 2
        qa, qb = (ia % 4).astype(np.int8), (ib % 4).astype(np.int8)
        a_top = ((qa[:, None] + qb[None, :]) & 3) < 2
    else:  # plain weave: A on top where ia + ib is even
        a_top = (ia % 2).astype(np.int8)[:, None] == (ib % 2).astype(np.int8)[None, :]
    st_img = np.where(a_top, prof_a.astype(np.float32)[:, None], prof_b.astype(np.float32)[None, :])
    # dst texel (j, i) at uv = lo + texel (j, i)  ->  src col (s - s0) / tw, row (t - t0) / tw
    k = texel / tw
    M = np.array([[ca * k, sa * k, (lo[0] * ca + lo[1] * sa - s0) / tw],
                  [-sa * k, ca * k, (-lo[0] * sa + lo[1] * ca - t0) / tw]])
    return cv2.warpAffine(st_img, M, (wt, ht), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _weave_params(rng):
    return {
        "angle": rng.uniform(0, np.pi / 2),
        "tow_mm": rng.uniform(1.0, 2.5),
        "twill": bool(rng.random() < 0.5),
        "level_a": 1.0, "level_b": rng.uniform(0.72, 0.88),
        "tow_var": rng.uniform(-0.06, 0.06, (2, 64)),
        "striae_mm": rng.uniform(0.04, 0.12, 2), "striae_amp": rng.uniform(0.05, 0.12),
        "phase": rng.uniform(0, 2 * np.pi, 4),
        "gap_mm": rng.uniform(0.04, 0.1), "gap_depth": rng.uniform(0.25, 0.45),
    }


def _segments_near(rng, rims_uv, line_uv, box):
    """Loose fibres placed on purpose: across / grazing each rim, along the boundary line."""
    segs = []
    for cu, cv_, r in rims_uv:
        for dist in (r * rng.uniform(0.2, 0.95), r + rng.uniform(0.03, 0.35)):  # a chord, a near-tangent
            phi = rng.uniform(0, 2 * np.pi)
            foot = np.array([cu, cv_]) + dist * np.array([np.cos(phi), np.sin(phi)])
            d = np.array([-np.sin(phi), np.cos(phi)])
            half = rng.uniform(1.5, 5.0)
            segs.append((foot - half * d, foot + half * d))
    if line_uv is not None:
        m, c = np.asarray(line_uv[0], float), float(line_uv[1])
        d0 = np.array([-m[1], m[0]])
        for _ in range(3):
            off = rng.uniform(0.08, 1.2)  # inside the plate
            ang = np.deg2rad(rng.uniform(-3, 3))
            d = np.cos(ang) * d0 + np.sin(ang) * m
            centre_u = rng.uniform(box[0], box[2])
            centre_v = rng.uniform(box[1], box[3])
            p = np.array([centre_u, centre_v])
            p = p - (m @ p - (c - off)) * m  # onto the line shifted inside by `off`
            half = rng.uniform(2.0, 6.0)
            segs.append((p - half * d, p + half * d))
    return segs


def _draw_fibres(shape, origin, texel, rng, box, rims_uv, line_uv):
    """Loose fibres -> (bright, dark) uint8 coverage-times-amplitude rasters."""
    area = (box[2] - box[0]) * (box[3] - box[1])
    n = int(rng.integers(60, 120) * max(area, 1.0) / 400.0) + 8
    pts0 = np.stack([rng.uniform(box[0], box[2], n), rng.uniform(box[1], box[3], n)], axis=1)
    ang = rng.uniform(0, np.pi, n)
    half = rng.uniform(1.0, 7.0, n)
    dvec = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    segs = [(pts0[i] - half[i] * dvec[i], pts0[i] + half[i] * dvec[i]) for i in range(n)]
    segs += _segments_near(rng, rims_uv, line_uv, box)
    bright = np.zeros(shape, np.uint8)
    dark = np.zeros(shape, np.uint8)
    shift = 4
    scale = (1 << shift) / texel
    for a, b in segs:
        width_mm = rng.uniform(0.008, 0.03)
        thick = max(1, int(round(width_mm / texel)))
        pa = tuple(int(round(x)) for x in (np.asarray(a) - origin) * scale)
        pb = tuple(int(round(x)) for x in (np.asarray(b) - origin) * scale)
        if rng.random() < 0.55:
            cv2.line(bright, pa, pb, int(rng.uniform(90, 200)), thick, cv2.LINE_AA, shift)
        else:
            cv2.line(dark, pa, pb, int(rng.uniform(90, 170)), thick, cv2.LINE_AA, shift)
    return bright, dark


def _add_lobes(alb, origin, texel, rng, box, rims_uv):
    """Elongated Gaussian specular lobes (peak albedo 1.6 - 2.6: saturated) added to ``alb``."""
    area = (box[2] - box[0]) * (box[3] - box[1])
    n = int(rng.integers(4, 9) * max(area, 1.0) / 300.0) + 3
    lobes = [(rng.uniform(box[0], box[2]), rng.uniform(box[1], box[3]), rng.uniform(0, np.pi),
              rng.uniform(0.4, 2.0), rng.uniform(0.05, 0.3)) for _ in range(n)]
    for cu, cv_, r in rims_uv:
        phi = rng.uniform(0, 2 * np.pi)
        rr = r + rng.uniform(0.05, 0.4)
        lobes.append((cu + rr * np.cos(phi), cv_ + rr * np.sin(phi), phi + np.pi / 2,
                      rng.uniform(0.3, 1.2), rng.uniform(0.04, 0.15)))
    h, w = alb.shape
    for cu, cv_, th, sl, ss in lobes:
        amp = np.float32(rng.uniform(0.6, 1.6))
        ext = 3.5 * np.hypot(sl * np.cos(th), ss * np.sin(th)), 3.5 * np.hypot(sl * np.sin(th), ss * np.cos(th))
        c0 = max(0, int((cu - ext[0] - origin[0]) / texel))
        c1 = min(w, int((cu + ext[0] - origin[0]) / texel) + 2)
        r0 = max(0, int((cv_ - ext[1] - origin[1]) / texel))
        r1 = min(h, int((cv_ + ext[1] - origin[1]) / texel) + 2)
        if c0 >= c1 or r0 >= r1:
            continue
        du = (origin[0] + texel * np.arange(c0, c1) - cu).astype(np.float32)
        dv = (origin[1] + texel * np.arange(r0, r1) - cv_).astype(np.float32)
        a = du[None, :] * np.float32(np.cos(th)) + dv[:, None] * np.float32(np.sin(th))
        b = dv[:, None] * np.float32(np.cos(th)) - du[None, :] * np.float32(np.sin(th))
        alb[r0:r1, c0:c1] += amp * np.exp(-0.5 * ((a / np.float32(sl)) ** 2 + (b / np.float32(ss)) ** 2))


def make_texture(kind: str, rng: np.random.Generator, *, uv_min_mm, uv_max_mm, texel_mm: float,
                 rims_uv=(), line_uv=None) -> TextureRaster:
    """Render an albedo texture raster over a rectangle of plate coordinates.

    Parameters
    ----------
    kind : {"plain", "fibre", "shiny"}
    rng : numpy Generator
        Draws the texture's layout (part of the scene's geometry, not of the noise).
    uv_min_mm, uv_max_mm : (2,) mm
        Rectangle of plate coordinates to cover.
    texel_mm : float
        Texel size, a quarter of the camera pixel's footprint (``SUPER`` texels per pixel).
    rims_uv : sequence of (u, v, radius) mm
        Hole rims, for fibres and highlights placed at the rims.
    line_uv : (normal (2,), offset) or None
        Plate boundary ``normal . uv = offset`` (normal pointing off the plate), for fibres
        running along it.

    Returns
    -------
    TextureRaster
    """
    if kind not in TEXTURES:
        raise InputError(f"unknown texture {kind!r} (choose {', '.join(TEXTURES)})", path="--texture")
    lo = np.asarray(uv_min_mm, float) - 2 * SUPER * texel_mm
    hi = np.asarray(uv_max_mm, float) + 2 * SUPER * texel_mm
    wt = int(np.ceil((hi[0] - lo[0]) / texel_mm)) + 1
    ht = int(np.ceil((hi[1] - lo[1]) / texel_mm)) + 1
    if wt * ht > 120_000_000:
        raise InputError(f"texture raster of {wt} x {ht} texels is too large", path="texture")
    box = (lo[0], lo[1], hi[0], hi[1])
    waves = _lowfreq(rng, 3, {"plain": 0.04, "fibre": 0.03, "shiny": 0.05}[kind], (4.0, 20.0))
    if kind == "fibre":
        raw = _weave((ht, wt), lo, texel_mm, _weave_params(rng))
        bright, dark = _draw_fibres(raw.shape, lo, texel_mm, rng, box, rims_uv, line_uv)
        layer = dark.astype(np.float32)
        layer *= np.float32(-1 / 255)
        layer += 1
        raw *= layer  # dark fibres absorb
        np.multiply(bright, np.float32(0.9 / 255), out=layer, dtype=np.float32)
        raw += layer  # bright fibres reflect
    else:
        raw = np.ones((ht, wt) if kind == "shiny" else (2, 2), np.float32)  # plain: waves only
        if kind == "shiny":  # fine brushing marks, one direction, then specular lobes
            ang = rng.uniform(0, np.pi)
            brush = tuple((np.hypot(ku, kv) * np.cos(ang), np.hypot(ku, kv) * np.sin(ang), ph, a)
                          for ku, kv, ph, a in _lowfreq(rng, 2, 0.03, (0.06, 0.2)))
            _add_waves(raw, lo[0] + texel_mm * np.arange(wt), lo[1] + texel_mm * np.arange(ht), brush)
            _add_lobes(raw, lo, texel_mm, rng, box, rims_uv)
    filtered = cv2.blur(raw, (SUPER, SUPER), borderType=cv2.BORDER_REPLICATE)
    return TextureRaster(kind=kind, origin_uv_mm=lo, texel_mm=float(texel_mm), raw=raw, filtered=filtered,
                         waves=waves)
