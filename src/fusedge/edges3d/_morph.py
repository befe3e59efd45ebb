"""Binary morphology and connected components on grid masks, with OpenCV.

What the measuring path needs of ``scipy.ndimage`` (``label``, ``find_objects``, ``binary_erosion``,
``binary_dilation``), with the same results (tested against it), without importing SciPy: its import
costs more than the whole measurement.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_SQUARE = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class Labels:
    """Connected components of a mask, numbered 1..n (in raster order of their first cell, as
    ``scipy.ndimage.label``, unless made with ``ordered=False``); 0 is the background.

    lab : (H, W) int32 labels
    n : number of components
    area : (n + 1,) cells per label (``area[0]``: the background)
    slices : list of n (row slice, col slice) bounding boxes (as ``scipy.ndimage.find_objects``;
        computed when first asked for, :meth:`box` for one label)
    """

    lab: np.ndarray
    n: int
    area: np.ndarray

    @cached_property
    def first(self) -> np.ndarray:
        """(n + 1,) flat index of each label's first cell in raster order (``first[0]``: unused)."""
        flat = self.lab.ravel()
        fg = np.flatnonzero(flat)[::-1]
        first = np.full(self.n + 1, flat.size, np.intp)
        first[flat[fg]] = fg  # repeated labels: the last assignment (the first cell in raster order) stays
        return first

    @cached_property
    def slices(self) -> list:
        flat = self.lab.ravel()
        fg = np.flatnonzero(flat)
        if not len(fg):
            return []
        lab = flat[fg]
        o = np.argsort(lab, kind="stable")  # (each label's cells stay in raster order)
        fg, lab = fg[o], lab[o]
        r, c = np.divmod(fg, self.lab.shape[1])
        starts = np.flatnonzero(np.concatenate(([True], lab[1:] != lab[:-1])))
        ends = np.concatenate((starts[1:], [len(lab)])) - 1
        c0, c1 = np.minimum.reduceat(c, starts), np.maximum.reduceat(c, starts)
        return [(slice(a, b + 1), slice(d, e + 1)) for a, b, d, e in
                zip(r[starts].tolist(), r[ends].tolist(), c0.tolist(), c1.tolist())]

    def box(self, k: int) -> tuple:
        """``slices[k - 1]`` of one label (without the boxes of the others)."""
        if "slices" in self.__dict__:
            return self.slices[k - 1]
        m = self.lab == k
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        return (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))

    def first_cell(self, k: int, box: tuple | None = None) -> int:
        """``first[k]`` of one label, from its box (:meth:`box`, or ``box`` where the caller has it): the
        first cell of the box's top row that is ``k`` (without the first cells of the others)."""
        if "first" in self.__dict__:
            return int(self.first[k])
        rows, cols = self.box(k) if box is None else box
        return rows.start * self.lab.shape[1] + cols.start + int(np.argmax(self.lab[rows.start, cols] == k))

    def largest(self) -> int:
        """The label of the largest component (0 if none), the first in raster order among equals
        (``argmax`` of the areas in the ordered numbering)."""
        if self.n == 0:
            return 0
        a = self.area[1:]
        big = np.flatnonzero(a == a.max()) + 1
        return int(big[0]) if len(big) == 1 else int(big[np.argmin(self.first[big])])


def label(mask: np.ndarray, *, connectivity: int = 8, ordered: bool = True) -> Labels:
    """Connected components of a boolean mask (``connectivity`` 8: a 3 x 3 square, 4: the cross).

    ``ordered=False`` keeps OpenCV's numbering (not the raster order of :class:`Labels`; it may
    depend on OpenCV's threads) for callers that treat every component alike (areas, marks) or order
    what they keep themselves (:attr:`Labels.first`). The areas are a ``bincount`` of the labels:
    ``cv2.connectedComponentsWithStats`` costs ~4x the labelling alone on the grid's masks."""
    n1, lab = cv2.connectedComponents(np.ascontiguousarray(mask, dtype=np.uint8), connectivity=connectivity,
                                      ltype=cv2.CV_32S)
    n = n1 - 1
    if n > 1 and ordered:
        # Renumber by the raster position of each component's first cell (OpenCV's numbering depends
        # on its algorithm and threads).
        first = Labels(lab, n, np.zeros(0, np.intp)).first
        order = np.argsort(first[1:], kind="stable") + 1  # old labels in raster order
        if np.any(order != np.arange(1, n1)):
            new = np.empty(n1, np.int32)
            new[0] = 0
            new[order] = np.arange(1, n1, dtype=np.int32)
            lab = new[lab]
    return Labels(lab=lab, n=n, area=np.bincount(lab.ravel(), minlength=n1).astype(np.intp, copy=False))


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
