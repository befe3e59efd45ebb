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

PARALLAX_SEP_PX = 2.0     # the top rim stands apart from the aperture's edge where it lies this far outside
PARALLAX_MIN_ARC = 0.2    # those sectors must span this share of the turn at least ...
PARALLAX_MIN_COVER = 0.8  # ... and this share of them must hold the top rim's edge (within 1 px) ...
PARALLAX_SIGN = 0.9       # ... all of one polarity (the top against the wall: texture has both)
PARALLAX_DOUBT_PX = 0.3   # a bright aperture with no top rim outside it: doubtful when the bottom rim may lie
                          # this far inside on average (a narrower wall strip pulls the rim by less; the
                          # wall profile's own lower bound, refine._rim_wall_profile)


def parallax_doubts(parallax: dict | None, wall_rim, wall_profile) -> list:
    """Reasons to doubt a hole's rim when its edge is a bright aperture's (brighter inside all round: a
    back-light through the hole) and nothing shows that it is the top rim: no top rim outside it where
    the parallax would put one (:func:`top_rim_outside`), no wall's far rim inside it, no wall strip in
    its profiles. The aperture may then be bounded by the bottom rim, ``g`` px inside the top rim
    (:func:`bottom_rim_offset`): doubtful when ``g`` averages over ``PARALLAX_DOUBT_PX``, or when the
    plate thickness is unknown."""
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
    if parallax["mean_px"] > PARALLAX_DOUBT_PX:
        return [head + f"{parallax['mean_px']:.1f} px (up to {parallax['max_px']:.1f} px; plate thickness "
                f"{parallax['thickness_mm']:.2f} mm)" + tail]
    return []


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
    thickness ``T`` is searched over 0.2 - 30 mm (6.5 % steps), or within 15 % of ``thickness_mm`` when
    known (the chosen circle is a fit to the aperture, which is bounded by the top rim where the bottom
    rim hides: it is not the bottom rim exactly). For each ``T``: the sectors (of ``n_sec`` about the
    candidate's centre) where the candidate lies ``PARALLAX_SEP_PX`` or more outside the chosen circle,
    and those of them holding an edge point within 1 px of it. The best ``T`` (most such sectors held)
    is accepted when the sectors apart span ``PARALLAX_MIN_ARC`` of the turn, ``PARALLAX_MIN_COVER`` of
    them are held, and ``PARALLAX_SIGN`` of the points there share one polarity.

    Returns ``{"center_ab_mm", "radius_mm", "thickness_mm", "sectors_apart", "sectors_held",
    "positive_fraction"}`` or None."""
    c1 = np.asarray(center, float)
    F = np.asarray(foot, float)
    if thickness_mm is None:
        T = np.geomspace(0.2, 30.0, 80)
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
    dx = P[None, :, 0] - cA[:, :1]
    dy = P[None, :, 1] - cA[:, 1:]
    hit = np.abs(np.hypot(dx, dy) - RA[:, None]) < scale  # (T, N)
    sec = (np.floor((np.arctan2(dy, dx) + np.pi) / (2 * np.pi) * n_sec).astype(np.intp) % n_sec)
    held = np.zeros((len(T), n_sec), bool)
    ti, pj = np.nonzero(hit)
    held[ti, sec[ti, pj]] = True
    held &= apart
    n_apart, n_held = apart.sum(1), held.sum(1)
    # the points of each thickness's held sectors: their share of positive polarity
    in_apart = hit & apart[np.arange(len(T))[:, None], sec]
    n_in = in_apart.sum(1)
    pos = (in_apart & sg[None, :]).sum(1) / np.maximum(n_in, 1)
    ok = ((n_apart >= PARALLAX_MIN_ARC * n_sec) & (n_held >= PARALLAX_MIN_COVER * n_apart)
          & (np.maximum(pos, 1 - pos) >= PARALLAX_SIGN))
    if not ok.any():
        return None
    k = int(np.argmax(np.where(ok, n_held, -1)))
    return {"center_ab_mm": cA[k], "radius_mm": float(RA[k]), "thickness_mm": float(T[k]),
            "sectors_apart": int(n_apart[k]), "sectors_held": int(n_held[k]), "positive_fraction": float(pos[k])}
