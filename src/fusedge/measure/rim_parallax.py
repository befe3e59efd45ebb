"""The parallax between a through-hole's top and bottom rims, for the rim choice of a bright aperture.

A through-hole's bottom rim, ``T`` below the top, back-projects through the camera onto the top plane
as the top rim's circle scaled by ``1 - s`` about the camera's foot ``F`` (``s = T / (h + T)``, ``h``
the camera's height above the plate): centre ``c + s (F - c)``, radius ``R (1 - s)``. In the direction
``u`` from the centre it lies ``g = s (R + (c - F) . u)`` inside the top rim (negative: outside it,
hidden under the top surface). Against a back-light (a bright background seen through the hole) the
bright aperture is bounded by whichever rim lies further in: the bottom rim wherever ``g > 0`` (the far
side; all round when the camera's foot lies inside the hole, i.e. a camera looking along the hole's
axis) and the top rim elsewhere. Between them the camera sees the wall, darker than both where the
light grazes it. At a tilt of a few degrees ``g`` is a few px: the aperture's edge is then a nearly
closed circle that the rim search can take for the top rim, ``~2 s R`` short in diameter (0.1 mm for a
7.5 mm hole in a 2 mm plate 135 mm from the camera).

:func:`top_rim_outside` looks, outside a chosen bright-inside rim, for the top rim that the chosen one
would be the bottom rim of: the circle ``((c1 - s F) / (1 - s), R1 / (1 - s))`` for the thicknesses
``T`` that the plate may have, scored by the angular sectors where that circle stands at least
``PARALLAX_SEP_PX`` apart from the chosen one and holds an edge. :func:`bottom_rim_offset` gives the
predicted offsets of the bottom rim inside a rim, for the verdict.
"""

from __future__ import annotations

import numpy as np

from fusedge.geometry.stats import median  # np.median imports numpy.ma on first call

PARALLAX_SEP_PX = 2.0     # the top rim stands apart from the aperture's edge where it lies this far outside
PARALLAX_MIN_ARC = 0.2    # those sectors must span this share of the turn at least ...
PARALLAX_MIN_COVER = 0.8  # ... and this share of them must hold the top rim's edge (within 1 px) ...
PARALLAX_SIGN = 0.9       # ... all of one polarity (the top against the wall: texture has both)
PARALLAX_DOUBT_PX = 0.3   # a bright aperture with no top rim outside it: doubtful when the bottom rim may lie
                          # this far inside on average (a narrower wall strip pulls the rim by less; the
                          # wall profile's own lower bound, refine._rim_wall_profile)


def parallax_doubts(parallax: dict | None, wall_rim, wall_profile, doubt_px: float = PARALLAX_DOUBT_PX) -> list:
    """Reasons to doubt a hole's rim when its edge is a bright aperture's (brighter inside all round: a
    back-light through the hole) and nothing shows that it is the top rim: no top rim outside it where
    the parallax would put one (:func:`top_rim_outside`), no wall's far rim inside it, no wall strip in
    its profiles. The aperture may then be bounded by the bottom rim, ``g`` px inside the top rim
    (:func:`bottom_rim_offset`): doubtful when ``g`` averages over ``doubt_px`` (MeasureConfig
    ``parallax_doubt_px``, default ``PARALLAX_DOUBT_PX``), or when the plate thickness is unknown."""
    if not parallax or not parallax.get("bright_aperture") or parallax.get("top_rim_outside") is not None:
        return []
    if wall_rim is not None or wall_profile is not None:
        return []
    head = ("back-lit through-hole: the bright aperture may be bounded by the bottom rim, which the camera's "
            "parallax puts ")
    tail = " inside the top rim, and no top-rim edge shows outside it"
    if parallax.get("mean_px") is None:
        return [head + f"{parallax['px_per_mm']:.1f} px per mm of plate thickness" + tail
                + "; the plate thickness is unknown"]
    if parallax["mean_px"] > doubt_px:
        return [head + f"{parallax['mean_px']:.1f} px (up to {parallax['max_px']:.1f} px; plate thickness "
                f"{parallax['thickness_mm']:.2f} mm)" + tail]
    return []


def dark_wall_doubts(parallax: dict | None, doubt_px: float | None = None) -> list:
    """Reasons to doubt a back-lit hole's rim that the wall-pull correction did not place: the worst pull
    of the dark wall strip (:func:`dark_wall_pull`) averages over ``doubt_px`` around the turn
    (MeasureConfig ``pull_doubt_px``, default ``PULL_DOUBT_PX``)."""
    doubt_px = PULL_DOUBT_PX if doubt_px is None else doubt_px
    p = (parallax or {}).get("dark_wall_pull")
    if not p or abs(p["mean_pull_px"]) <= doubt_px:
        return []
    return [f"back-lit through-hole: the wall strip between the top rim and the bright aperture (up to "
            f"{parallax['max_px']:.1f} px wide, plate thickness {parallax['thickness_mm']:.2f} mm) can be darker than "
            f"both and move the rim's edge by up to {p['max_pull_px']:.1f} px ({abs(p['mean_pull_px']):.2f} px "
            f"{'outward' if p['mean_pull_px'] > 0 else 'inward'} over the turn, the wall's level "
            f"{p['wall_level'].split(' (')[0]}); the rim's profiles did not give the correction"]


def bottom_rim_offset(center, radius: float, foot, h: float, scale: float, thickness_mm: float | None,
                      n_sec: int = 90) -> dict:
    """Where the bottom rim of the through-hole whose top rim is ``(center, radius)`` lies, in px inside
    the top rim, around the turn: ``{"mean_px", "max_px", "px_per_mm"}`` (the mean over the sectors of
    the offsets inside, 0 where it lies outside; the largest; ``px_per_mm`` the mean offset per mm of
    plate thickness, for an unknown thickness). ``mean_px`` / ``max_px`` are None without a thickness."""
    th = -np.pi + (np.arange(n_sec) + 0.5) * 2 * np.pi / n_sec
    u = np.column_stack([np.cos(th), np.sin(th)])
    lever = radius + u @ (np.asarray(center, float) - np.asarray(foot, float))  # mm
    out = {"px_per_mm": float(np.mean(np.maximum(lever, 0.0)) / (h * scale)), "mean_px": None, "max_px": None}
    if thickness_mm is not None and np.isfinite(thickness_mm):
        g = thickness_mm / (h + thickness_mm) * lever / scale
        out.update(mean_px=float(np.mean(np.maximum(g, 0.0))), max_px=float(g.max()))
    return out


def top_rim_outside(ab, keep, cosang, center, radius: float, foot, h: float, scale: float,
                    thickness_mm: float | None, n_sec: int = 90) -> dict | None:
    """The top rim outside a chosen rim ``(center, radius)`` that would make it the bottom rim.

    ``ab`` (N, 2) the ROI's edge points on the top plane (mm), ``keep`` those whose normal runs radially,
    ``cosang`` their normal against the outward radial direction (> 0: brighter outside). The plate
    thickness ``T`` is searched over 0.2 - 30 mm (11 % steps), or within 15 % of ``thickness_mm`` when
    known (the chosen circle is a fit to the aperture, which is bounded by the top rim where the bottom
    rim hides: it is not the bottom rim exactly). For each ``T``: the sectors (of ``n_sec`` about the
    candidate's centre) where the candidate lies ``PARALLAX_SEP_PX`` or more outside the chosen circle,
    and those of them holding an edge point within 1 px of it. The best ``T`` (most such sectors held)
    is accepted when the sectors apart span ``PARALLAX_MIN_ARC`` of the turn, ``PARALLAX_MIN_COVER`` of
    them are held, and ``PARALLAX_SIGN`` of the points there share one polarity; of the thicknesses
    that tie, the middle one, then ``T`` by least squares on the points it holds (a fine grid, the
    residuals clipped at 1 px).

    Returns ``{"center_ab_mm", "radius_mm", "thickness_mm", "sectors_apart", "sectors_held",
    "positive_fraction"}`` or None."""
    c1 = np.asarray(center, float)
    F = np.asarray(foot, float)
    if thickness_mm is None:
        T = np.geomspace(0.2, 30.0, 48)
    else:
        T = float(thickness_mm) * np.linspace(0.85, 1.15, 11)
    s = T / (h + T)
    cA = (c1[None, :] - s[:, None] * F[None, :]) / (1 - s)[:, None]
    RA = radius / (1 - s)
    rel1 = ab - c1
    d1 = np.hypot(rel1[:, 0], rel1[:, 1]) - radius
    # candidates: outside the chosen circle by more than 1 px, within the farthest candidate rim + 1 px
    reach = float(np.max(RA - radius + np.hypot(*(cA - c1).T))) + scale
    pick = keep & (d1 > scale) & (d1 < reach)
    if pick.sum() < 12:
        return None
    P, sg = ab[pick], cosang[pick] > 0
    th = -np.pi + (np.arange(n_sec) + 0.5) * 2 * np.pi / n_sec
    u = np.column_stack([np.cos(th), np.sin(th)])
    apart = (s[:, None] * (RA[:, None] + (cA - F) @ u.T) / scale) >= PARALLAX_SEP_PX  # (T, n_sec)
    # Distances and sectors about the chosen centre, each candidate's to first order in its centre's
    # offset (a few px on a rim of ~100 px: under 0.1 px, and the sectors under one)
    rel = P - c1
    rho = np.hypot(rel[:, 0], rel[:, 1])
    uh = rel / rho[:, None]
    sec_p = (np.floor((np.arctan2(rel[:, 1], rel[:, 0]) + np.pi) / (2 * np.pi) * n_sec).astype(np.intp) % n_sec)
    hit = np.abs(rho[None, :] - (cA - c1) @ uh.T - RA[:, None]) < scale  # (T, N)
    held = np.zeros((len(T), n_sec), bool)
    ti, pj = np.nonzero(hit)
    held[ti, sec_p[pj]] = True
    held &= apart
    n_apart, n_held = apart.sum(1), held.sum(1)
    # the points of each thickness's held sectors: their share of positive polarity
    in_apart = hit & apart[:, sec_p]
    n_in = in_apart.sum(1)
    pos = (in_apart & sg[None, :]).sum(1) / np.maximum(n_in, 1)
    ok = ((n_apart >= PARALLAX_MIN_ARC * n_sec) & (n_held >= PARALLAX_MIN_COVER * n_apart)
          & (np.maximum(pos, 1 - pos) >= PARALLAX_SIGN))
    if not ok.any():
        return None
    # Within 1 px a run of neighbouring thicknesses ties: its middle one.
    ks = np.flatnonzero(ok & (n_held == n_held[ok].max()))
    k = int(ks[len(ks) // 2])
    # The sectors apart grow with T (so do those held): T then by least squares on the points held
    # (residuals clipped at 1 px), on a fine grid about the best step.
    Q = P[in_apart[k]]
    Tf = T[k] * np.geomspace(1 / 1.3, 1.3, 53)
    sf = Tf / (h + Tf)
    cf = (c1[None, :] - sf[:, None] * F[None, :]) / (1 - sf)[:, None]
    Rf = radius / (1 - sf)
    res = np.hypot(Q[None, :, 0] - cf[:, :1], Q[None, :, 1] - cf[:, 1:]) - Rf[:, None]
    j = int(np.argmin(np.minimum(res * res, scale * scale).sum(1)))
    return {"center_ab_mm": cf[j], "radius_mm": float(Rf[j]), "thickness_mm": float(Tf[j]),
            "sectors_apart": int(n_apart[k]), "sectors_held": int(n_held[k]), "positive_fraction": float(pos[k])}


PULL_DOUBT_PX = 0.15  # a dark wall strip's worst pull on a back-lit rim, mean over the turn (in size)


def backlit_levels(image, cam, frame, center, radius: float, scale: float, n_sec: int = 24):
    """The median grey levels of the hole's middle (half its radius) and of the top 4 px outside its rim
    (``n_sec`` points each), ``(aperture, top)``, where the hole is the brighter (a back-light behind
    it); else None."""
    from fusedge.measure.refine import _project_ab  # (refine imports this module)

    c = np.asarray(center, float)
    th = -np.pi + (np.arange(n_sec) + 0.5) * 2 * np.pi / n_sec
    u = np.column_stack([np.cos(th), np.sin(th)])
    H, W = image.shape[:2]
    uv = np.rint(_project_ab(cam, frame, c + np.r_[np.full(n_sec, 0.5 * radius), np.full(n_sec, radius + 4 * scale)][:, None]
                             * np.vstack([u, u])))
    ok = np.all(np.isfinite(uv), axis=1)
    uv = np.where(ok[:, None], uv, -1).astype(int)
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    vals = image[np.clip(uv[:, 1], 0, H - 1), np.clip(uv[:, 0], 0, W - 1)].astype(np.float64)
    if ok[:n_sec].sum() < n_sec // 2 or ok[n_sec:].sum() < n_sec // 2:
        return None
    lh, lt = float(median(vals[:n_sec][ok[:n_sec]])), float(median(vals[n_sec:][ok[n_sec:]]))
    return (lh, lt) if lh > lt else None


def dark_wall_pull(image, cam, frame, center, radius: float, foot, h: float, scale: float,
                   thickness_mm: float | None, sigma_px: float, blur_px: float = 1.0, n_sec: int = 24) -> dict | None:
    """The worst pull on a back-lit hole's top rim by the wall strip between it and the bright aperture.

    Against a back-light the wall, lit at grazing incidence, is darker than both the top and the
    aperture: the strip's two edges are of opposite sign and, closer than a few blurs, push each other
    apart, the top rim's edge outward (up to ~1 px). Per sector the strip is ``g = s (R + (c - F) . u)``
    px wide (:func:`bottom_rim_offset`); the pull the sub-pixel detector gets there is that of the
    profile aperture -> wall -> top (the aperture's and the top's grey levels read from the image, the
    wall's where its strip is 4 px wide or more, else black: the worst case; a blur ``blur_px``); a
    strip under ~1 px merges with the rim into one dip and moves it inward. No pull where the wall is
    not darker than both (the wall-pull budget term covers a wall between them). Returns
    ``{"levels_gl": [aperture, wall, top], "wall_level" (its basis), "mean_pull_px" (over the turn,
    > 0 outward), "max_pull_px" (the largest in size)}``, or None where the hole is not brighter than the
    top (no back-light) or the thickness is unknown."""
    if thickness_mm is None or not np.isfinite(thickness_mm):
        return None
    from fusedge.measure.refine import _peak_shift_px  # (refine imports this module)

    lv = backlit_levels(image, cam, frame, center, radius, scale)
    if lv is None:
        return None
    lh, lt = lv
    c = np.asarray(center, float)
    th = -np.pi + (np.arange(n_sec) + 0.5) * 2 * np.pi / n_sec
    u = np.column_stack([np.cos(th), np.sin(th)])
    s = thickness_mm / (h + thickness_mm)
    g = s * (radius + u @ (c - np.asarray(foot, float))) / scale
    # The wall's own level where its strip is wide enough to read (4 px or more: its middle, 1 px
    # either side clear of the blurred edges), else black.
    wide = g >= 4.0
    lw, basis = 0.0, "black (no strip wide enough to read)"
    if wide.sum() >= 3:
        from fusedge.measure.refine import _project_ab  # (refine imports this module)

        uv = np.rint(_project_ab(cam, frame, c + (radius - 0.5 * g[wide] * scale)[:, None] * u[wide])).astype(int)
        H, W = image.shape[:2]
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        if ok.sum() >= 3:
            lw, basis = float(median(image[uv[ok, 1], uv[ok, 0]].astype(np.float64))), "read where the strip is wide"
    pull = np.zeros(n_sec)
    on = (g > 0.3) & (g < 5 * np.hypot(blur_px, sigma_px))  # (a wider strip's pull: under 1e-3 px)
    if on.any() and lw < min(lh, lt):
        pull[on] = _peak_shift_px(np.full(on.sum(), lw - lh), np.full(on.sum(), lt - lw), g[on],
                                  np.full(on.sum(), blur_px), sigma_px)
    return {"levels_gl": [lh, lw, lt], "wall_level": basis, "mean_pull_px": float(np.mean(pull)),
            "max_pull_px": float(np.max(np.abs(pull)))}
