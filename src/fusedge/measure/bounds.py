"""Accuracy bounds of ../shared/notes/limits.md, to state repeatability as a ratio to what noise allows.

D.1: sub-pixel edge position of a blurred step, sigma(x0) >= 1.88 (sigma_n / h) sqrt(sigma_b) px.
D.2: full circle from N points, var(a) = var(b) = 2 s^2 / N, var(R) = s^2 / N.
D.3: CD = centre-to-line distance, var = var_c_perp + s_L^2 / M + d^2 12 s_L^2 / (M l^2).
"""

from __future__ import annotations

import numpy as np


def edge_position_crb_px(noise_sigma_gl: float, contrast_gl: float, blur_sigma_px: float) -> float:
    """D.1 closed form for one edge sample (one independent row)."""
    return float(np.sqrt(2 * np.sqrt(np.pi) * blur_sigma_px) * noise_sigma_gl / contrast_gl)


def diameter_crb_mm(sigma_edge_px: float, n_points: int, mm_per_px: float) -> float:
    """D.2: sigma(D) = 2 sigma / sqrt(N), in mm."""
    return float(2 * sigma_edge_px / np.sqrt(max(n_points, 1)) * mm_per_px)


def cd_crb_mm(sigma_edge_px: float, n_circle: int, n_line: int, line_length_mm: float, along_mm: float,
              mm_per_px: float) -> float:
    """D.3 with the centre variance of a full circle (2 s^2 / N) along the line normal."""
    s = sigma_edge_px * mm_per_px
    var = 2 * s**2 / max(n_circle, 1) + s**2 / max(n_line, 1)
    var += along_mm**2 * 12 * s**2 / (max(n_line, 1) * max(line_length_mm, 1e-9) ** 2)
    return float(np.sqrt(var))
