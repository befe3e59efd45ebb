"""FrameFiles and read_ahead: the frames of a scan read from their files, the next one read while
the current one is worked on."""

import threading

import numpy as np
import pytest

from fusedge.errors import InputError
from fusedge.io import read_image, write_image
from fusedge.io.frames import FrameFiles, read_ahead


@pytest.fixture
def files(tmp_path, rng):
    paths = []
    for j in range(5):
        paths.append(write_image(tmp_path / f"f{j}.png", rng.integers(0, 256, (12, 16), dtype=np.uint8)))
    return paths


def test_read_ahead_yields_the_frames_in_order(files):
    frames = FrameFiles(files, image_size=(16, 12))
    order = [3, 0, 4, 1]
    got = list(read_ahead(frames, order))
    assert len(got) == 4
    for j, img in zip(order, got):
        np.testing.assert_array_equal(img, read_image(files[j]))
    arrays = [read_image(p) for p in files]
    assert all(a is arrays[j] for j, a in zip(order, read_ahead(arrays, order)))  # a list: as it is


def test_read_ahead_reads_the_next_frame_in_another_thread(files, monkeypatch):
    seen = []
    real = FrameFiles.__getitem__

    def spy(self, j):
        seen.append(threading.get_ident())
        return real(self, j)

    monkeypatch.setattr(FrameFiles, "__getitem__", spy)
    list(read_ahead(FrameFiles(files), range(5)))
    assert len(seen) == 5 and threading.get_ident() not in seen


def test_a_bad_frame_is_raised_at_its_turn(files, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    frames = FrameFiles([files[0], files[1], bad, files[3]])
    it = read_ahead(frames, range(4))
    np.testing.assert_array_equal(next(it), read_image(files[0]))
    np.testing.assert_array_equal(next(it), read_image(files[1]))
    with pytest.raises(InputError, match="bad.png"):
        next(it)
    with pytest.raises(InputError, match="12 px but"):  # the size check of FrameFiles, in the reader
        list(read_ahead(FrameFiles(files, image_size=(16, 10)), range(3)))
