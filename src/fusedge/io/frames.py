"""Frame sequences: the images of a scan, read when a stage asks for them.

:class:`FrameFiles` is a sequence of (H, W) images backed by files: ``frames[j]`` reads file ``j``
with :func:`fusedge.io.images.read_image` (the one image reader: stored dtype, colour to grey).
A stage that takes "a sequence of frames" accepts it as it accepts a list of arrays, and reads
the frames in its workers (processes or threads), in a worker thread in parallel with its
processing (:func:`read_ahead`). A FrameFiles holds only paths: a forked worker reads its own
frames.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fusedge.errors import InputError

__all__ = ["FrameFiles", "read_ahead"]


class FrameFiles(Sequence):
    """Images read lazily from ``paths``; each checked against ``image_size`` (W, H) when given."""

    def __init__(self, paths, *, image_size: tuple[int, int] | None = None, what: str = "the calibration"):
        self.paths = tuple(Path(p) for p in paths)
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self._what = what

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, j):
        if isinstance(j, slice):
            return [self[k] for k in range(*j.indices(len(self)))]
        from fusedge.io.images import read_image

        p = self.paths[j]
        img = read_image(p)
        if self.image_size is not None and (img.shape[1], img.shape[0]) != self.image_size:
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]} px but {self._what} says "
                             f"{self.image_size[0]}x{self.image_size[1]}", p)
        return img

    def __repr__(self) -> str:
        return f"FrameFiles({len(self)} files{', ' + os.fspath(self.paths[0].parent) if self.paths else ''})"


def as_frames(frames) -> Sequence:
    """A sequence of frames as given (a FrameFiles, a list of arrays) or the frames of an (N, H, W) array."""
    if isinstance(frames, np.ndarray):
        if frames.ndim != 3:
            raise InputError(f"frames must be (N, H, W), got shape {frames.shape}")
        return list(frames)
    return frames


def read_ahead(frames, indices):
    """Yield ``frames[j]`` for each ``j`` of ``indices`` in order; of a :class:`FrameFiles`, the next
    frame is read in a second thread while the caller works on the current one (reading a file and
    OpenCV's decoding release the GIL: a worker whose processing holds it keeps a core busy with
    the next frame's decoding meanwhile). Other sequences are indexed as they are, and so is a
    FrameFiles in the main thread (where a codec's warnings are folded into a read error's message:
    :func:`fusedge.validate.library_stderr`). A read error is raised when its frame's turn comes,
    as without reading ahead."""
    import threading

    idx = list(indices)
    if not isinstance(frames, FrameFiles) or len(idx) < 2 or threading.current_thread() is threading.main_thread():
        for j in idx:
            yield frames[j]
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=1) as reader:
        nxt = reader.submit(frames.__getitem__, idx[0])
        for n in range(len(idx)):
            img = nxt.result()
            if n + 1 < len(idx):
                nxt = reader.submit(frames.__getitem__, idx[n + 1])
            yield img
