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
    t = np.linspace(0, 2 * np.pi, 721)
    for i, h in enumerate(measurement.holes):
        c_ab = frame.to_2d(h.center_mm[None])[0]
        r = h.diameter_mm / 2
        circ = camera.project(frame.to_3d(c_ab + r * np.column_stack([np.cos(t), np.sin(t)])))
        _poly(out, _fewer_vertices(circ), (0, 0, 255), th)
        cx, cy = h.center_px
        cv2.drawMarker(out, (int(cx), int(cy)), (0, 0, 255), cv2.MARKER_CROSS, int(20 * fs), th)
        cv2.putText(out, f"H{i}: D {h.diameter_mm:.4f} mm" + (" doubtful" if h.verdict == "doubtful" else ""),
                    (int(cx + 10 * fs), int(cy - 10 * fs)),
                    cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 255), th, cv2.LINE_AA)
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
            cv2.putText(out, label, (int(q[0] + 8), int(q[1] - 8)), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 120, 0), th,
                        cv2.LINE_AA)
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
            cv2.putText(out, f"CD{k}: {cd['distance_mm']:.4f} mm", (int(mid[0] + 8), int(mid[1] + 20 * fs)),
                        cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 0), th, cv2.LINE_AA)
    return out
