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
