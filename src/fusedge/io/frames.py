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

        return self._checked(read_image(self.paths[j]), self.paths[j])

    def _checked(self, img: np.ndarray, p: Path) -> np.ndarray:
        if self.image_size is not None and (img.shape[1], img.shape[0]) != self.image_size:
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]} px but {self._what} says "
                             f"{self.image_size[0]}x{self.image_size[1]}", p)
        return img

    def read_all(self, indices) -> list:
        """``[self[j] for j in indices]``, what the codecs print on stderr captured once for all of
        them (:func:`fusedge.validate.library_stderr`, in the main thread) instead of once a frame
        (a temporary file and three descriptor swaps, ~0.1 ms a frame): each frame decoded by
        OpenCV as :func:`fusedge.io.images.read_image` does where that gives the same array (a 2-D
        image of a PNG, BMP or JPEG), else read by it (a TIFF, colour, a file it refuses: then with
        its own capture, so that a read error names what the codec said)."""
        from fusedge.validate import library_stderr

        with library_stderr():
            return [self[j] if (img := _plain_frame(self.paths[j])) is None else self._checked(img, self.paths[j])
                    for j in indices]

    def __repr__(self) -> str:
        return f"FrameFiles({len(self)} files{', ' + os.fspath(self.paths[0].parent) if self.paths else ''})"


def _plain_frame(p: Path) -> np.ndarray | None:
    """The (H, W) image of ``p`` as :func:`fusedge.io.images.read_image` gives it (the file's bytes,
    ``cv2.imdecode(..., IMREAD_UNCHANGED)``, a 2-D array returned as it is) where it is one of a
    PNG, BMP or JPEG file, else None (read_image then reads it, or refuses it with the reason)."""
    import cv2

    from fusedge.io._registry import suffix_of
    from fusedge.io.images import IMAGE_SUFFIXES, TIFF_SUFFIXES

    if suffix_of(p) not in IMAGE_SUFFIXES or suffix_of(p) in TIFF_SUFFIXES:
        return None
    try:
        data = p.read_bytes()
        arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    except (OSError, cv2.error):
        return None
    if arr is None or arr.ndim != 2 or arr.size == 0 or arr.dtype.kind not in "iuf":
        return None
    return arr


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
    the next frame's decoding meanwhile). Other sequences are indexed as they are. A FrameFiles in
    the main thread (a forked worker's, where a codec's warnings are folded into a read error's
    message: :func:`fusedge.validate.library_stderr`) is read at once (:meth:`FrameFiles.read_all`:
    one capture for all the frames), its read error raised before the first frame; in the reading
    thread a read error is raised when its frame's turn comes, as without reading ahead."""
    import threading

    idx = list(indices)
    if isinstance(frames, FrameFiles) and threading.current_thread() is threading.main_thread():
        # (all at once: one capture of the codecs' stderr; a read error is raised at the first frame)
        yield from frames.read_all(idx)
        return
    if not isinstance(frames, FrameFiles) or len(idx) < 2:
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
