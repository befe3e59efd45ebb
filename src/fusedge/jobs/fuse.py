"""The fuse job: a range image (or a cloud with its calibration) and an intensity image -> fused edge maps."""

from __future__ import annotations

import os

from fusedge.errors import EstimationError, InputError, NothingFoundError

__all__ = ["fuse_files"]


def fuse_files(intensity, out_dir: str | os.PathLike | None = None, *, range_image=None, cloud=None, calib=None,
               depth_scale: float | None = None, cloud_scale: float = 1.0, options=None,
               plots: bool = False) -> dict:
    """Fuse the edge maps of a range image (``range_image``) or a projected cloud (``cloud`` + ``calib``)
    with an intensity image; returns the result dict (``result.json``'s content, plus ``files``).

    Parameters
    ----------
    intensity : path-like
        Intensity image (colour is converted to grey).
    out_dir : path-like, optional
        Writes ``result.json``, ``fused.png``, ``fused_edges.npz`` (and ``plots/`` with ``plots``).
    range_image : path-like
        16-bit PNG/TIFF (with ``depth_scale`` mm per count), float TIFF or ``.npy`` (mm); or
    cloud, calib : path-like
        A 3-D model/cloud and the calibration JSON that projects it to 2-D.
    cloud_scale : float
        mm per cloud unit.
    options : FusionOptions or dict, optional
        The fusion's options (a dict of FusionOptions' fields is checked against
        :data:`fusedge.validate.FUSION_OPTIONS` before the fusion stage is imported);
        ``range_is_height`` reads the range image as a height map (0 = the platform).
    """
    from fusedge.report.schema import Timer
    from fusedge.validate import FUSION_OPTIONS, check_settings, number, out_folder

    # every check before the fusion stage (and scipy) is imported: a refusal takes no time
    if out_dir is not None:
        out_folder(out_dir)
    number(depth_scale, "depth_scale", gt=0, le=1e6, unit="mm per count", optional=True)
    if isinstance(options, dict):
        options = check_settings(options, schema=FUSION_OPTIONS)
    if (range_image is None) == (cloud is None):
        raise InputError("give exactly one of `range_image` or `cloud` (with `calib`)")
    if cloud is not None and calib is None:
        raise InputError("`cloud` needs `calib` (a 3x4 P or K/R/t calibration JSON)", cloud)
    is_height = options.get("range_is_height", False) if isinstance(options, dict) else \
        bool(options is not None and options.range_is_height)
    timer = Timer()
    with timer.stage("read"):
        image = _intensity(intensity)
        if cloud is not None:
            from fusedge.io import read_cloud
            from fusedge.io.calibration import read_calibration
            from fusedge.io.capture import check_cloud_units

            cam = read_calibration(calib)
            pc = read_cloud(cloud, scale_to_mm=cloud_scale)
            check_cloud_units(cam, pc.points_mm, cloud_scale, cloud)
        else:
            from fusedge.io import read_range_image

            rng_mm = read_range_image(range_image, depth_scale_mm_per_count=depth_scale, zero_is_valid=is_height)
    from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps

    options = FusionOptions(**options) if isinstance(options, dict) else options or FusionOptions()
    try:
        if cloud is not None:
            from fusedge.fuse.cloud import fuse_cloud_edge_maps

            res = fuse_cloud_edge_maps(pc.points_mm, cam, image, options=options)
        else:
            res = fuse_edge_maps(rng_mm, image, options=options)
    except EstimationError as e:
        raise NothingFoundError(f"{cloud if cloud is not None else range_image}: no alignment found: {e}") from None
    from fusedge.io._atomic import atomic_folder
    from fusedge.report.fuse import fuse_result, write_fuse_outputs

    if out_dir is None:
        return fuse_result(res, timer.ms())
    with atomic_folder(out_dir):
        return write_fuse_outputs(out_dir, res, image, timer.ms(), plots=plots)


def _intensity(path):
    """The intensity image; a uniform one (all black, all white) has no edge: nothing to align (exit 3)."""
    import numpy as np

    from fusedge.io import read_image

    image = read_image(path)
    finite = image[np.isfinite(image)] if image.dtype.kind == "f" else image
    if finite.size == 0 or finite.min() == finite.max():
        level = "no finite value" if finite.size == 0 else f"every pixel {finite.flat[0]}"
        raise NothingFoundError(f"{path}: the intensity image is uniform ({level}): no edge, nothing to align")
    return image
