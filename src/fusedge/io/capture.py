"""One capture of a part: the 2-D image, the 3-D cloud and the calibration relating them, read and
cross-checked together; and the manifests that list many captures.

A capture folder holds ``image.png`` (or ``.tif``/``.tiff``/``.bmp``, or ``texture.png`` as
``fusedge reconstruct fringe`` writes it), ``cloud.ply`` (or ``.pcd``/``.npy``/``.xyz``) and
``calib.json``: what ``fusedge sim plate`` writes.
"""

from __future__ import annotations

import csv
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.geometry.stats import median, quantile
from fusedge.types import PointCloud

__all__ = ["Capture", "read_capture", "check_capture", "find_capture_files", "read_manifest", "check_cloud_units",
           "CAPTURE_IMAGE_NAMES", "CAPTURE_CLOUD_NAMES", "CAPTURE_CALIB_NAMES"]

CAPTURE_CALIB_NAMES = ("calib.json",)
CAPTURE_IMAGE_NAMES = ("image.png", "image.tif", "image.tiff", "image.bmp", "texture.png")
CAPTURE_CLOUD_NAMES = ("cloud.ply", "cloud.pcd", "cloud.npy", "cloud.xyz")

#: Units a cloud file is commonly written in, as (mm per unit, name), for the unit hint.
_UNITS = ((1000.0, "metres"), (25.4, "inches"), (10.0, "centimetres"), (1.0, "millimetres"), (0.001, "micrometres"))


@dataclass(frozen=True)
class Capture:
    """An image, a cloud and the camera that relates them, checked against each other.

    Attributes
    ----------
    image : ndarray (H, W)
        Grey image in its stored dtype (never rescaled).
    cloud : PointCloud
        The cloud in mm (``cloud_scale`` applied).
    camera : fusedge.geometry.camera.Camera
        ``X_cam = R @ X_cloud + t`` (mm).
    paths : dict
        ``{"image", "cloud", "calib"}`` -> the file each came from (``str``).
    load_ms : float
        Time spent reading and checking.
    """

    image: np.ndarray
    cloud: PointCloud
    camera: object
    paths: dict
    load_ms: float = 0.0


def find_capture_files(folder: str | os.PathLike) -> tuple[Path, Path, Path] | None:
    """(image, cloud, calib) of a capture folder, or None when one of the three is missing."""
    d = Path(folder)
    img = next((d / n for n in CAPTURE_IMAGE_NAMES if (d / n).exists()), None)
    cld = next((d / n for n in CAPTURE_CLOUD_NAMES if (d / n).exists()), None)
    cal = next((d / n for n in CAPTURE_CALIB_NAMES if (d / n).exists()), None)
    return (img, cld, cal) if img and cld and cal else None


def _span(P: np.ndarray) -> float:
    """The largest 2-98 % percentile range of the columns of ``P`` (``np.percentile``'s values, by one
    partition each: ``np.percentile`` imports ``numpy.ma``, ~40 ms of a cold start)."""
    return max(float(quantile(c, 0.98) - quantile(c, 0.02)) for c in P.T)


def _fit(camera, P: np.ndarray) -> tuple[float, float]:
    """(fraction of ``P`` projecting into the image in front of the camera, extent / image footprint)."""
    uv, z = camera.project(P, return_depth=True)
    ok = (z > 0) & np.all(np.isfinite(uv), axis=1)
    ok &= camera.in_image(np.nan_to_num(uv, nan=-1e9))
    span = _span(P)
    zc = float(median(z))
    f = float(min(camera.K[0, 0], camera.K[1, 1]))
    footprint_mm = min(camera.image_size) * abs(zc) / f if f > 0 else np.inf
    return float(ok.mean()), span / footprint_mm if footprint_mm > 0 else np.inf


def check_cloud_units(camera, points_mm: np.ndarray, cloud_scale: float = 1.0, path=None) -> None:
    """Refuse a cloud whose extent is implausible for the calibration, naming the unit it looks like.

    A cloud fits its calibration when >= 5 % of its points project into the image and its extent
    (2nd-98th percentile, largest axis) is between 1/200 and 200 times the image's footprint at the
    cloud's depth (``min(W, H) * z / f``). When it does not, but the cloud rescaled by one of the
    common units (metres, inches, centimetres, micrometres) would (>= 50 % of the points in the
    image), the error names that unit. Otherwise this returns and
    :func:`fusedge.io.calibration.check_cloud_projects` says what it sees.

    Raises
    ------
    InputError
        "the cloud spans 0.03 units ...: metres? use `cloud_scale=1000`" (naming ``path``).
    """
    if camera.image_size is None or len(points_mm) < 3:
        return
    P = np.asarray(points_mm, float)
    if len(P) > 2000:
        P = P[np.linspace(0, len(P) - 1, 2000).astype(int)]
    frac, ratio = _fit(camera, P)
    plausible = lambda fr, ra, need: fr >= need and 1 / 200 <= ra <= 200  # noqa: E731
    if plausible(frac, ratio, 0.05):
        return
    best = None
    for mm_per_unit, name in _UNITS:
        k = mm_per_unit / cloud_scale  # rescaling of the points as read
        if np.isclose(k, 1.0):
            continue
        fr, ra = _fit(camera, P * k)
        if plausible(fr, ra, 0.5) and (best is None or fr > best[0]):
            best = (fr, mm_per_unit, name)
    if best is None:
        return
    span = _span(P)
    raise InputError(
        f"the cloud spans {span / cloud_scale:.3g} units, which does not fit the calibration (in mm): "
        f"{best[2]}? use `cloud_scale={best[1]:g}`", path)


def check_capture(image: np.ndarray, points_mm: np.ndarray, camera, *, cloud_scale: float = 1.0,
                  image_path=None, cloud_path=None, calib_path=None) -> None:
    """Cross-check an image, a cloud (mm) and a camera: the image size, the cloud's unit
    (:func:`check_cloud_units`) and that the cloud projects into the image. Errors name the file
    (``*_path``) or, for arrays, the argument."""
    from fusedge.errors import ShapeError
    from fusedge.io.calibration import check_cloud_projects, check_image_fits

    if np.ndim(image) != 2 or np.size(image) == 0:
        raise ShapeError(f"must be a non-empty (H, W) grey image, got shape {np.shape(image)}", image_path or "image")
    check_image_fits(camera, np.shape(image), calib_path or "camera")
    check_cloud_units(camera, points_mm, cloud_scale, cloud_path or "cloud")
    check_cloud_projects(camera, points_mm, calib_path or "camera")


def _read_image_and_cloud(read_image, image, read_cloud, cloud, cloud_scale):
    """The cloud read in a second thread while this one decodes the image (file reads, NumPy's
    conversions and the PNG decoder release the GIL: on two cores the shorter of the two is hidden,
    ~10-20 ms of a 1600 x 1200 capture). The image stays in the calling thread, where what libpng
    prints on stderr is caught into the one-line error (:func:`fusedge.validate.library_stderr`); its
    error, if any, is raised first, as when the files are read one after the other."""
    import threading

    got: dict = {}

    def _cloud():
        try:
            got["cloud"] = read_cloud(cloud, scale_to_mm=cloud_scale)
        except BaseException as e:  # (re-raised below, in the caller's thread)
            got["error"] = e

    th = threading.Thread(target=_cloud, name="fusedge-read-cloud", daemon=True)
    th.start()
    try:
        img = read_image(image)
    finally:
        th.join()
    if "error" in got:
        raise got["error"] from None
    return img, got["cloud"]


def read_capture(folder: str | os.PathLike | None = None, *, image=None, cloud=None, calib=None,
                 cloud_scale: float = 1.0) -> Capture:
    """Read and cross-check one capture: a capture folder, or the three files by name.

    Parameters
    ----------
    folder : path-like, optional
        A folder holding ``image.png``, ``cloud.ply`` and ``calib.json`` (see the module doc).
    image, cloud, calib : path-like, optional
        The files, instead of (or overriding those of) ``folder``.
    cloud_scale : float
        mm per cloud unit (1000 for a cloud in metres).

    Returns
    -------
    Capture

    Raises
    ------
    InputError
        A file missing, unreadable or malformed; the calibration's image size not the image's;
        the cloud not in front of the camera or not projecting into the image; a cloud extent that
        looks like another unit (see :func:`check_cloud_units`).

    Examples
    --------
    >>> import tempfile, fusedge
    >>> folder = tempfile.mkdtemp()
    >>> files = fusedge.sim.write_plate(fusedge.sim.plate(3, image_size=(400, 300)), folder)
    >>> cap = fusedge.read_capture(folder)
    >>> cap.image.shape, cap.cloud.n_points > 10000
    ((300, 400), True)
    """
    from fusedge.io.calibration import read_calibration
    from fusedge.io.clouds import read_cloud
    from fusedge.io.images import read_image

    if folder is not None:
        d = Path(folder)
        if not d.is_dir():
            raise InputError("capture folder not found", d)
        found = [next((d / n for n in names if (d / n).exists()), None)
                 for names in (CAPTURE_IMAGE_NAMES, CAPTURE_CLOUD_NAMES, CAPTURE_CALIB_NAMES)]
        image = image if image is not None else found[0]
        cloud = cloud if cloud is not None else found[1]
        calib = calib if calib is not None else found[2]
        for what, p, names in (("image", image, CAPTURE_IMAGE_NAMES), ("cloud", cloud, CAPTURE_CLOUD_NAMES),
                               ("calibration", calib, CAPTURE_CALIB_NAMES)):
            if p is None:
                raise InputError(f"no {what} in the capture folder (looked for {', '.join(names)})", d)
    if image is None or cloud is None or calib is None:
        raise InputError("give a capture folder or all of `image`, `cloud` and `calib`")
    tic = time.perf_counter()
    img, pc = _read_image_and_cloud(read_image, image, read_cloud, cloud, cloud_scale)
    camera = read_calibration(calib)
    check_capture(img, pc.points_mm, camera, cloud_scale=cloud_scale, image_path=image, cloud_path=cloud,
                  calib_path=calib)
    return Capture(img, pc, camera, {"image": str(image), "cloud": str(cloud), "calib": str(calib)},
                   1e3 * (time.perf_counter() - tic))


def read_manifest(path: str | os.PathLike) -> list[tuple[Path, Path, Path]]:
    """Captures listed by a folder of capture folders, or a CSV with header image,cloud,calib."""
    p = Path(path)
    if not p.exists():
        raise InputError("manifest not found", p)
    caps = []
    if p.is_dir():
        for sub in sorted(q for q in p.iterdir() if q.is_dir()):
            files = find_capture_files(sub)
            if files:
                caps.append(files)
        if not caps:
            raise InputError("no capture folders (each with image.png, cloud.ply, calib.json) found", p)
        return caps
    rows = list(csv.reader(p.read_text(encoding="utf-8").splitlines()))
    if not rows or [h.strip() for h in rows[0]] != ["image", "cloud", "calib"]:
        raise InputError("manifest CSV must start with the header image,cloud,calib", p)
    for i, r in enumerate(rows[1:], start=2):
        if not r:
            continue
        if len(r) != 3:
            raise InputError(f"line {i}: expected 3 paths, got {len(r)}", p)
        caps.append(tuple((p.parent / v.strip()) for v in r))
    if not caps:
        raise InputError("manifest lists no captures", p)
    return caps
