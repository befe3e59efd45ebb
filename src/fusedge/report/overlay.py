"""Overlay image of a measurement: ROIs, accepted edge points, fitted circles and lines, labels in mm."""

from __future__ import annotations

import cv2
import numpy as np

from fusedge.geometry.camera import Camera
from fusedge.geometry.plane import PlaneFrame


def _to_bgr(image: np.ndarray) -> np.ndarray:
    img = image
    if img.dtype != np.uint8:
        lo, hi = np.nanpercentile(img, [0.5, 99.5])
        img = np.clip((img.astype(np.float64) - lo) / max(hi - lo, 1e-12) * 255, 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def _poly(img, pts, color, thickness=1, closed=True):
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        return
    cv2.polylines(img, [np.round(pts * 16).astype(np.int32)], closed, color, thickness, cv2.LINE_AA, shift=4)


def _overlap(a, b) -> float:
    """Area shared by the boxes ``a`` and ``b``, each ``(x0, y0, x1, y1)``."""
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


def place_labels(sizes, anchors, W: int, H: int, gap: float) -> list[tuple[float, float, float, float]]:
    """Boxes ``(x0, y0, x1, y1)`` px for labels of ``sizes`` ``(w, h)`` beside their ``anchors`` ``(x, y)``.

    In the given order, each label takes the first of eight places around its anchor (``gap`` px away:
    above right, below right, above left, below left, above, below, right, left), clamped into the
    image, that overlaps no label placed before it; where all eight do, the same eight one and then two
    label heights further out; where every place overlaps one, the place with the least overlapping area.
    """
    placed: list[tuple[float, float, float, float]] = []
    for (w, h), (ax, ay) in zip(sizes, anchors):
        best = None
        for ring in range(3):
            g = gap + ring * h
            cands = [(ax + g, ay - g - h), (ax + g, ay + g), (ax - g - w, ay - g - h), (ax - g - w, ay + g),
                     (ax - w / 2, ay - 2 * g - h), (ax - w / 2, ay + 2 * g), (ax + 2 * g, ay - h / 2),
                     (ax - 2 * g - w, ay - h / 2)]
            for x0, y0 in cands:
                x0, y0 = min(max(x0, 0.0), max(W - w, 0.0)), min(max(y0, 0.0), max(H - h, 0.0))
                box = (x0, y0, x0 + w, y0 + h)
                cost = sum(_overlap(box, b) for b in placed)
                if best is None or cost < best[0]:
                    best = (cost, box)
                if cost == 0:
                    break
            if best[0] == 0:
                break
        placed.append(best[1])
    return placed


def _draw_labels(out: np.ndarray, labels, fs: float, th: int) -> None:
    """Draw ``labels`` (text, anchor (x, y) px, BGR colour) last, each on a darkened box, none over another."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    pad = max(2, int(round(4 * fs)))
    sizes, metrics = [], []
    for text, _, _ in labels:
        (tw, tht), base = cv2.getTextSize(text, font, fs, th)
        sizes.append((tw + 2 * pad, tht + base + 2 * pad))
        metrics.append(base)
    H, W = out.shape[:2]
    boxes = place_labels(sizes, [a for _, a, _ in labels], W, H, gap=10 * fs)
    for (text, _, color), (x0, y0, x1, y1), base in zip(labels, boxes, metrics):
        x0, y0, x1, y1 = (int(round(v)) for v in (x0, y0, x1, y1))
        roi = out[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)]
        roi //= 3                                              # darkened: the text readable on any ground
        cv2.putText(out, text, (x0 + pad, y1 - pad - base), font, fs, color, th, cv2.LINE_AA)


#: Divisors of 720 (the fitted circle's 721 vertices, the last the first): the steps it is thinned by.
_STEPS = [k for k in range(1, 721) if 720 % k == 0]


def _fewer_vertices(circ: np.ndarray, sagitta_px: float = 0.1, max_chord_px: float = 12.0) -> np.ndarray:
    """Every k-th vertex of a closed projected circle (721 vertices, the first repeated last), k the
    largest divisor of 720 whose chord still lies within ``sagitta_px`` of the arc (chord c on radius
    r: c^2 / (8 r)) and is no longer than ``max_chord_px``: a thick anti-aliased polyline costs per
    vertex (~3 ms for a 540 px circle drawn on 721 of them), and a vertex every 1-3 px draws the same
    curve as one every 10."""
    seg = np.hypot(*np.diff(circ, axis=0).T)
    if len(circ) != 721 or not np.all(np.isfinite(seg)):
        return circ
    step = float(seg.sum()) / 720
    r_px = 720 * step / (2 * np.pi)
    chord = min(max_chord_px, float(np.sqrt(8 * r_px * sagitta_px)))
    k = max(s for s in _STEPS if s * step <= max(chord, step))
    return circ[::k]


def draw_overlay(image: np.ndarray, measurement, camera: Camera, plane_normal, plane_d_mm) -> np.ndarray:
    """Return a BGR uint8 overlay of ``measurement`` (a :class:`fusedge.measure.pipeline.Measurement`)."""
    from fusedge.types import Plane

    out = _to_bgr(image)
    frame = PlaneFrame(Plane(np.asarray(plane_normal, float), float(plane_d_mm)))
    H, W = image.shape[:2]
    fs = max(0.5, W / 1600)
    th = max(1, int(round(W / 800)))
    def dots(uv, color):
        uv = np.asarray(uv, float).reshape(-1, 2)
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        x, y = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
        out[y[ok], x[ok]] = color

    dots(measurement.edges3d_uv_px, (255, 0, 255))           # 3-D edge points (magenta)
    for feat in list(measurement.holes) + list(measurement.lines):
        for poly in feat.roi_px:
            _poly(out, poly, (0, 200, 255), 1)                # regions of interest (orange)
        dots(feat.edge_uv_px, (0, 255, 0))                    # accepted sub-pixel edge points (green)
    labels = []                                               # (text, anchor px, colour): drawn last
    t = np.linspace(0, 2 * np.pi, 721)
    for i, h in enumerate(measurement.holes):
        c_ab = frame.to_2d(h.center_mm[None])[0]
        r = h.diameter_mm / 2
        circ = camera.project(frame.to_3d(c_ab + r * np.column_stack([np.cos(t), np.sin(t)])))
        _poly(out, _fewer_vertices(circ), (0, 0, 255), th)
        cx, cy = h.center_px
        cv2.drawMarker(out, (int(cx), int(cy)), (0, 0, 255), cv2.MARKER_CROSS, int(20 * fs), th)
        labels.append((f"H{i}: D {h.diameter_mm:.4f} mm" + (" doubtful" if h.verdict == "doubtful" else ""),
                       (cx, cy), (80, 80, 255)))
    for j, ln in enumerate(measurement.lines):
        p_ab = frame.to_2d(ln.point_mm[None])[0]
        d3 = ln.direction
        d_ab = np.array([d3 @ frame.u, d3 @ frame.v])
        s = np.linspace(-300, 300, 3001)
        uv = camera.project(frame.to_3d(p_ab + s[:, None] * d_ab))
        ok = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > -50) & (uv[:, 0] < W + 50) & (uv[:, 1] > -50) & (uv[:, 1] < H + 50)
        _poly(out, uv[ok], (255, 120, 0), th, closed=False)
        # The other long parallel edges the 2-D stage saw (side-face strip, shadow, ...): thin grey.
        choice = (ln.quality or {}).get("edge_choice") or {}
        toward = np.asarray(choice.get("toward_part", np.zeros(3)), float)
        for c in choice.get("competing_edges", []):
            if not c.get("long"):
                continue
            q_ab = frame.to_2d((ln.point_mm + c["offset_mm"] * toward)[None])[0]
            uvc = camera.project(frame.to_3d(q_ab + s[:, None] * d_ab))
            okc = np.all(np.isfinite(uvc), axis=1) & (uvc[:, 0] > -50) & (uvc[:, 0] < W + 50) & (uvc[:, 1] > -50) \
                & (uvc[:, 1] < H + 50)
            _poly(out, uvc[okc], (160, 160, 160), 1, closed=False)
        if ok.any():
            q = uv[ok][len(uv[ok]) // 2]
            label = f"L{j}" + (" doubtful" if ln.verdict == "doubtful" else "")
            labels.append((label, (float(q[0]), float(q[1])), (255, 150, 40)))
    for k, cd in enumerate(measurement.critical_dimensions):
        h = measurement.holes[cd["hole"]]
        ln = measurement.lines[cd["line"]]
        c_ab = frame.to_2d(h.center_mm[None])[0]
        p_ab = frame.to_2d(ln.point_mm[None])[0]
        d_ab = np.array([ln.direction @ frame.u, ln.direction @ frame.v])
        foot = p_ab + ((c_ab - p_ab) @ d_ab) * d_ab
        seg = camera.project(frame.to_3d(np.vstack([c_ab, foot])))
        _poly(out, seg, (255, 255, 0), th, closed=False)
        mid = seg.mean(0)
        if np.all(np.isfinite(mid)):
            labels.append((f"CD{k}: {cd['distance_mm']:.4f} mm", (float(mid[0]), float(mid[1])), (255, 255, 0)))
    _draw_labels(out, labels, fs, th)
    return out
