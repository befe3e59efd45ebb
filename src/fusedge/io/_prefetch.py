"""Reading a capture's image and cloud ahead, while the command line's own modules are imported.

A cold ``fusedge measure`` imports typer, the CLI and the measuring stages (~150 ms of a quiet
start) before its job reads the files; reading them (the file reads, the PNG decoder, NumPy's
conversions) releases the GIL, so :func:`start` reads them in a thread meanwhile and the job
takes what was read with :func:`take` (and the calibration, read and cross-checked against those two
arrays, with :func:`take_camera`). What is taken is what the ordinary reader returns: the same
function read it, from the same file (size, modification time and inode unchanged since) with the
same arguments (the cloud's scale). A reading that failed, or a file that changed, is read again by
the job as usual, so every error and its message is the ordinary reader's.

The thread imports nothing (imports in two threads at once can deadlock on the module locks): the
readers' modules are imported by :func:`start`, before it. An image is decoded there only when it
is a PNG whose chunks are all intact (CRC-checked) and of the kinds libpng reads without a warning,
since what libpng prints goes to file descriptor 2, which only the main thread redirects into the
one-line error (:func:`fusedge.validate.library_stderr`); other images are decoded by the job.
"""

from __future__ import annotations

import os
import threading
import zlib

__all__ = ["start", "take", "take_camera", "from_argv", "clean_png"]

_LOCK = threading.Lock()
_THREAD: threading.Thread | None = None
#: (kind, absolute path, scale) -> (file signature, what was read)
_READ: dict = {}
#: PNG chunk kinds libpng reads without a warning (no colour profile, no text keywords to check).
_PLAIN_CHUNKS = {b"IHDR", b"PLTE", b"IDAT", b"IEND", b"pHYs", b"tIME", b"bKGD"}


def _signature(path: str):
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev


def _key(kind: str, path, scale=None):
    return kind, os.path.abspath(os.fspath(path)), scale


def clean_png(data: bytes) -> bool:
    """Whether ``data`` is a PNG that libpng decodes without printing anything: the signature, every
    chunk's length and CRC, only :data:`_PLAIN_CHUNKS`, IHDR first, IEND last with nothing after it."""
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        return False
    pos, n, first = 8, len(data), True
    mv = memoryview(data)
    while pos + 12 <= n:
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > n or kind not in _PLAIN_CHUNKS or first != (kind == b"IHDR"):
            return False
        if zlib.crc32(mv[pos + 8:pos + 8 + length], zlib.crc32(kind)) != int.from_bytes(data[end - 4:end], "big"):
            return False
        if kind == b"IEND":
            return end == n
        pos, first = end, False
    return False


def _read_all(jobs, calib, readers) -> None:
    read_input_bytes, suffix_of, read_cloud, decode_raster, to_grey, read_calibration, check_capture = readers
    got: dict = {}
    for kind, path, scale in jobs:
        try:
            sig = _signature(path)
            if kind == "image":
                if suffix_of(path) != ".png":
                    continue
                data = read_input_bytes(path)
                if not clean_png(data):
                    continue
                arr, bgr = decode_raster(data, path)
                got[kind] = to_grey(arr, bgr=bgr, name=path)
            else:
                got[kind] = read_cloud(path, scale_to_mm=scale)
        except Exception:  # (the job reads it again and reports the error as the reader words it)
            continue
        with _LOCK:
            _READ[_key(kind, path, scale)] = (sig, got[kind])
    if calib is None or len(got) < 2:
        return
    (_, image, _), (_, cloud, scale) = jobs
    try:  # the calibration, and the capture's cross-checks of these very arrays against it
        sig = _signature(calib)
        camera = read_calibration(calib)
        check_capture(got["image"], got["cloud"].points_mm, camera, cloud_scale=scale, image_path=image,
                      cloud_path=cloud, calib_path=calib)
    except Exception:
        return
    with _LOCK:
        _READ[_key("calib", calib)] = (sig, (camera, got["image"], got["cloud"]))


def start(image=None, cloud=None, cloud_scale: float = 1.0, calib=None) -> None:
    """Start reading ``image`` (a grey array, :func:`fusedge.io.images.read_image`'s) and ``cloud``
    (:func:`fusedge.io.clouds.read_cloud` with ``scale_to_mm=cloud_scale``) in a thread; with
    ``calib``, once both are read, also the calibration and the capture's checks
    (:func:`fusedge.io.capture.check_capture`) of the two against it (:func:`take_camera`)."""
    global _THREAD
    # (the readers, imported here: the thread imports nothing)
    import fusedge.validate  # noqa: F401  (the image decoder's stderr capture)
    from fusedge.errors import ShapeError  # noqa: F401  (check_capture's)
    from fusedge.io._registry import read_input_bytes, suffix_of
    from fusedge.io.calibration import check_cloud_projects, read_calibration  # noqa: F401
    from fusedge.io.capture import check_capture
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import decode_raster, to_grey

    jobs = [("image", os.fspath(image), None)] if image is not None else []
    if cloud is not None:
        jobs.append(("cloud", os.fspath(cloud), float(cloud_scale)))
    if not jobs or _THREAD is not None:
        return
    readers = (read_input_bytes, suffix_of, read_cloud, decode_raster, to_grey, read_calibration, check_capture)
    calib = os.fspath(calib) if calib is not None and len(jobs) == 2 else None
    _THREAD = threading.Thread(target=_read_all, args=(jobs, calib, readers), name="fusedge-read-ahead", daemon=True)
    _THREAD.start()


def take_camera(calib, image, cloud):
    """The camera :func:`start` read from ``calib`` and cross-checked against exactly these ``image``
    and ``cloud`` objects (the ones :func:`take` gave), once, or None."""
    hit = take("calib", calib)
    if hit is None or hit[1] is not image or hit[2] is not cloud:
        return None
    return hit[0]


def take(kind: str, path, scale=None):
    """What :func:`start` read of ``path`` (``kind`` "image" or "cloud"; ``scale`` the cloud's
    ``scale_to_mm``), once, or None: not read ahead, the reading failed, or the file changed since."""
    if _THREAD is None:
        return None
    _THREAD.join()
    key = _key(kind, path, None if scale is None else float(scale))
    with _LOCK:
        hit = _READ.pop(key, None)
    if hit is None:
        return None
    try:
        return hit[1] if _signature(key[1]) == hit[0] else None
    except OSError:
        return None


def from_argv(argv: list[str]) -> None:
    """:func:`start` with the ``--image``, ``--cloud``, ``--calib`` and ``--cloud-scale`` of a ``measure`` command
    line (``--opt value`` or ``--opt=value``); does nothing for another command or when they are
    missing, and never raises (the command line is parsed and checked later, by the CLI)."""
    if argv[:1] != ["measure"]:
        return
    opts: dict = {}
    it = iter(argv[1:])
    for a in it:
        name, eq, val = a.partition("=")
        if name in ("--image", "--cloud", "--calib", "--cloud-scale"):
            opts[name] = val if eq else next(it, None)
    try:
        scale = float(opts.get("--cloud-scale") or 1.0)
    except ValueError:
        return
    if opts.get("--image") or opts.get("--cloud"):
        try:
            start(opts.get("--image") or None, opts.get("--cloud") or None, scale, opts.get("--calib") or None)
        except Exception:  # (reading ahead is only a head start)
            return
