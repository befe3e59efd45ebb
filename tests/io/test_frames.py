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


def _in_a_thread(fn):
    """fn() run in a worker thread (read_ahead reads ahead only outside the main thread)."""
    out = {}

    def run():
        try:
            out["value"] = fn()
        except Exception as e:  # re-raised in the caller's thread
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_read_ahead_yields_the_frames_in_order(files):
    frames = FrameFiles(files, image_size=(16, 12))
    order = [3, 0, 4, 1]
    got = _in_a_thread(lambda: list(read_ahead(frames, order)))
    assert [np.array_equal(a, b) for a, b in zip(got, read_ahead(frames, order))] == [True] * 4  # main thread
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
    worker = _in_a_thread(lambda: [threading.get_ident(), *read_ahead(FrameFiles(files), range(5))][0])
    assert len(seen) == 5 and worker not in seen and threading.get_ident() not in seen
    seen.clear()
    real_all = FrameFiles.read_all

    def spy_all(self, idx):
        seen.append(threading.get_ident())
        return real_all(self, idx)

    monkeypatch.setattr(FrameFiles, "read_all", spy_all)
    assert len(list(read_ahead(FrameFiles(files), range(5)))) == 5  # in the main thread: read there, at once
    assert seen == [threading.get_ident()]


def test_read_all_gives_read_image_arrays_with_one_capture(tmp_path, rng, monkeypatch):
    """FrameFiles.read_all: the same arrays as read_image (the oracle) for grey 8/16-bit PNGs (decoded
    by OpenCV directly), a colour PNG and a TIFF (read by read_image), the codecs' stderr captured
    once for all the frames; a bad file refused with read_image's own message."""
    import fusedge.validate as validate

    paths = [write_image(tmp_path / "g8.png", rng.integers(0, 256, (12, 16), dtype=np.uint8)),
             write_image(tmp_path / "g16.png", rng.integers(0, 65536, (12, 16), dtype=np.uint16)),
             write_image(tmp_path / "rgb.png", rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)),
             write_image(tmp_path / "g.tiff", rng.random((12, 16)).astype(np.float32))]
    calls = []
    real = validate.library_stderr

    def counting():
        calls.append(1)
        return real()

    monkeypatch.setattr(validate, "library_stderr", counting)
    got = FrameFiles(paths).read_all(range(4))
    want = [read_image(p) for p in paths]
    assert [g.dtype for g in got] == [w.dtype for w in want] and all(g.ndim == 2 for g in got)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    calls.clear()
    FrameFiles(paths[:2] * 3).read_all(range(6))
    assert len(calls) == 1  # the plain PNGs: one capture for all six
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n broken")
    with pytest.raises(InputError) as direct:
        read_image(bad)
    with pytest.raises(InputError) as framed:
        FrameFiles([paths[0], bad]).read_all(range(2))
    assert str(framed.value) == str(direct.value) and "bad.png" in str(framed.value)


def test_a_bad_frame_is_raised_at_its_turn(files, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    frames = FrameFiles([files[0], files[1], bad, files[3]])
    got = []

    def consume():
        for img in read_ahead(frames, range(4)):
            got.append(img)

    with pytest.raises(InputError, match="bad.png"):
        _in_a_thread(consume)
    assert len(got) == 2  # the frames before the bad one, then its error
    np.testing.assert_array_equal(got[1], read_image(files[1]))
    with pytest.raises(InputError, match="12 px but"):  # the size check of FrameFiles, in the reader
        _in_a_thread(lambda: list(read_ahead(FrameFiles(files, image_size=(16, 10)), range(3))))
