"""Pictures of a calibration: detected features per view, coverage of the image (BGR uint8 arrays)."""

from __future__ import annotations

import cv2
import numpy as np

from fusedge.calibrate.boards import grey_u8

_COLOURS = [(0, 200, 255), (0, 255, 0), (255, 128, 0), (255, 0, 255), (0, 128, 255), (255, 255, 0),
            (128, 0, 255), (0, 255, 255)]


def _shrink(img: np.ndarray, max_side: int) -> tuple[np.ndarray, float]:
    s = min(1.0, max_side / max(img.shape[:2]))
    if s < 1.0:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return img, s


def _dots(img, uv, s, colour, radius):
    for x, y in np.asarray(uv, float).reshape(-1, 2):
        if np.isfinite(x) and np.isfinite(y):
            cv2.circle(img, (int(round((x + 0.5) * s * 16 - 8)), int(round((y + 0.5) * s * 16 - 8))), radius * 16,
                       colour, 1, cv2.LINE_AA, shift=4)


def features_overlay(image: np.ndarray, uv_px: np.ndarray, *, reprojected_px: np.ndarray | None = None,
                     label: str = "", max_side: int = 1600) -> np.ndarray:
    """The view with its detected features (orange rings, the first one larger, the grid order as a
    polyline) and, if given, the calibration's reprojections (green dots)."""
    img, s = _shrink(cv2.cvtColor(grey_u8(image), cv2.COLOR_GRAY2BGR), max_side)
    r = max(2, int(round(4 * max(img.shape[:2]) / 1000)))
    pts = np.round((np.asarray(uv_px, float) + 0.5) * s * 16 - 8).astype(np.int32)
    cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (255, 160, 0), 1, cv2.LINE_AA, shift=4)
    _dots(img, uv_px, s, (0, 140, 255), r)
    _dots(img, np.asarray(uv_px, float)[:1], s, (0, 0, 255), 2 * r)
    if reprojected_px is not None:
        for x, y in np.asarray(reprojected_px, float).reshape(-1, 2):
            cv2.circle(img, (int(round((x + 0.5) * s - 0.5)), int(round((y + 0.5) * s - 0.5))), 1, (0, 255, 0), -1)
    if label:
        cv2.putText(img, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1, cv2.LINE_AA)
    return img


def coverage_picture(uv_list, image_size, counts: np.ndarray, *, max_side: int = 800) -> np.ndarray:
    """Where in the image features were seen: every view's features in its own colour over the
    8 x 8 coverage cells (dark red: no feature)."""
    w, h = image_size
    s = min(1.0, max_side / max(w, h))
    W, H = max(1, int(round(w * s))), max(1, int(round(h * s)))
    img = np.full((H, W, 3), 40, np.uint8)
    n = counts.shape[0]
    for i in range(n):
        for j in range(n):
            if counts[i, j] == 0:
                cv2.rectangle(img, (int(j * W / n), int(i * H / n)), (int((j + 1) * W / n) - 1, int((i + 1) * H / n) - 1),
                              (30, 30, 110), -1)
            cv2.rectangle(img, (int(j * W / n), int(i * H / n)), (int((j + 1) * W / n) - 1, int((i + 1) * H / n) - 1),
                          (80, 80, 80), 1)
    for k, uv in enumerate(uv_list):
        c = _COLOURS[k % len(_COLOURS)]
        for x, y in np.asarray(uv, float).reshape(-1, 2):
            cv2.circle(img, (int(round((x + 0.5) * s - 0.5)), int(round((y + 0.5) * s - 0.5))), 2, c, -1)
    return img


def holes_overlay(image: np.ndarray, pairs, camera, *, label: str = "", max_side: int = 1600) -> np.ndarray:
    """A view of the drilled plate: the image's ellipse centres (orange rings) and the cloud's hole
    rims and centres projected with the calibration (green)."""
    img, s = _shrink(cv2.cvtColor(grey_u8(image), cv2.COLOR_GRAY2BGR), max_side)
    r = max(3, int(round(6 * max(img.shape[:2]) / 1000)))
    n = np.asarray(pairs.plane.normal, float)
    u = np.array([1.0, 0, 0]) - n[0] * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a = np.linspace(0, 2 * np.pi, 120)
    for c, rad in zip(pairs.centres_mm, pairs.radii_mm):
        rim = camera.project(c + rad * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v))
        pts = np.round((rim + 0.5) * s * 16 - 8).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], True, (0, 220, 0), 1, cv2.LINE_AA, shift=4)
    _dots(img, camera.project(pairs.centres_mm), s, (0, 220, 0), 1)
    _dots(img, pairs.uv_px, s, (0, 140, 255), r)
    if label:
        cv2.putText(img, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1, cv2.LINE_AA)
    return img
