"""Binary morphology and connected components on grid masks, with OpenCV.

What the measuring path needs of ``scipy.ndimage`` (``label``, ``find_objects``, ``binary_erosion``,
``binary_dilation``), with the same results (tested against it), without importing SciPy: its import
costs more than the whole measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_SQUARE = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class Labels:
    """Connected components of a mask, numbered 1..n in raster order of their first cell (as
    ``scipy.ndimage.label``); 0 is the background.

    lab : (H, W) int32 labels
    n : number of components
    area : (n + 1,) cells per label (``area[0]``: the background)
    slices : list of n (row slice, col slice) bounding boxes (as ``scipy.ndimage.find_objects``)
    """

    lab: np.ndarray
    n: int
    area: np.ndarray
    slices: list


def label(mask: np.ndarray, *, connectivity: int = 8, ordered: bool = True) -> Labels:
    """Connected components of a boolean mask (``connectivity`` 8: a 3 x 3 square, 4: the cross).

    ``ordered=False`` keeps OpenCV's numbering (not the raster order of :class:`Labels`; it may
    depend on OpenCV's threads) for callers that treat every component alike (areas, marks)."""
    n1, lab, stats, _ = cv2.connectedComponentsWithStats(np.ascontiguousarray(mask, dtype=np.uint8),
                                                          connectivity=connectivity, ltype=cv2.CV_32S)
    n = n1 - 1
    if n > 1 and ordered:
        # Renumber by the raster position of each component's first cell (OpenCV's numbering depends
        # on its algorithm and threads).
        flat = lab.ravel()
        fg = np.flatnonzero(flat)[::-1]
        first = np.full(n1, flat.size, np.intp)
        first[flat[fg]] = fg  # repeated labels: the last assignment (the first cell in raster order) stays
        order = np.argsort(first[1:], kind="stable") + 1  # old labels in raster order
        if np.any(order != np.arange(1, n1)):
            new = np.empty(n1, np.int32)
            new[0] = 0
            new[order] = np.arange(1, n1, dtype=np.int32)
            lab = new[lab]
            stats = stats[np.r_[0, order]]
    area = stats[:, cv2.CC_STAT_AREA].astype(np.intp)
    slices = [(slice(t, t + h), slice(le, le + w)) for le, t, w, h in stats[1:, :4].tolist()]
    return Labels(lab=lab, n=n, area=area, slices=slices)


def erode(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """``scipy.ndimage.binary_erosion(mask, iterations=iterations, border_value=0)`` (cross structure)."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    return cv2.erode(m, _CROSS, iterations=int(iterations), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0


def dilate(mask: np.ndarray, iterations: int = 1, *, square: bool = False) -> np.ndarray:
    """``scipy.ndimage.binary_dilation(mask, iterations=iterations)``: cross structure, or the 3 x 3
    square with ``square``."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    return cv2.dilate(m, _SQUARE if square else _CROSS, iterations=int(iterations),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
