"""The measure job, shared by `fusedge measure`, `fusedge repeat`, `fusedge demo`, batch and the API.

Reads and cross-checks the capture, measures, evaluates a recipe, and writes ``result.json`` and
``overlay.png`` atomically (nothing is written when the inputs are bad or nothing is found).
"""

from __future__ import annotations

import os

from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.measure.config import MeasureConfig

# (the stage and the readers are imported after the checks: a refusal comes before the heavy imports)

__all__ = ["measure_files", "measure_job"]


def measure_files(image, cloud, calib, out_dir: str | os.PathLike | None = None, *,
                  config: MeasureConfig | None = None, recipe=None, cloud_scale: float = 1.0,
                  write_overlay: bool = True) -> dict:
    """Measure one capture from its files; returns the result dict (as written to ``result.json``).

    Parameters
    ----------
    image, cloud, calib : path-like
        The 2-D image, the point cloud (sensor frame) and the calibration JSON.
    out_dir : path-like, optional
        Writes ``result.json`` and (``write_overlay``) ``overlay.png`` there.
    config : MeasureConfig, optional
        Settings; a recipe's ``[settings]`` are applied on top. With ``point_quality="auto"`` (the
        default) the points of a cloud whose PLY holds a per-point ``sigma_mm`` or ``residual_mm``
        beyond the bound are rejected before the fits (:mod:`fusedge.measure.point_quality`; the count
        in ``result["cloud"]["point_quality"]``); ``"off"`` uses every point.
    recipe : path-like, optional
        A TOML recipe: its evaluation is added as ``result["recipe"]`` (``pass`` True/False).
    cloud_scale : float
        mm per cloud unit (1000 for a cloud in metres).

    Raises
    ------
    InputError
        Bad inputs (names the file).
    NothingFoundError
        No part surface or no hole found (names the file and says why).

    Examples
    --------
    >>> import tempfile, fusedge
    >>> folder = tempfile.mkdtemp()
    >>> files = fusedge.sim.write_plate(fusedge.sim.plate(3, texture="plain", image_size=(800, 600)), folder)
    >>> r = fusedge.measure_files(files["image"], files["cloud"], files["calib"])
    >>> truth = fusedge.sim.plate(3, texture="plain", image_size=(800, 600)).truth
    >>> abs(r["holes"][0]["diameter_mm"] - truth["holes"][0]["diameter_mm"]) < 0.002
    True
    """
    return measure_job(image, cloud, calib, out_dir, config=config, recipe=recipe, cloud_scale=cloud_scale,
                       write_overlay=write_overlay)[0]


def measure_job(image, cloud, calib, out_dir: str | os.PathLike | None = None, *,
                config: MeasureConfig | None = None, recipe=None, cloud_scale: float = 1.0,
                write_overlay: bool = True) -> tuple[dict, dict]:
    """:func:`measure_files` that also returns the files it wrote: ``(result, {kind: path})``
    (``result``, ``overlay``, ``csv``, ``dfq``; empty without ``out_dir``)."""
    from fusedge.validate import out_folder

    if out_dir is not None:
        out_folder(out_dir)
    rec = None
    if recipe:
        from fusedge.measure.recipe import evaluate_recipe, read_recipe

        rec = read_recipe(recipe)
    cfg = config or MeasureConfig()
    if rec and rec.settings:
        cfg = cfg.with_updates(**rec.settings)
    from fusedge.io.capture import read_capture

    cap = read_capture(image=image, cloud=cloud, calib=calib, cloud_scale=cloud_scale)
    from fusedge.io._atomic import atomic_folder
    from fusedge.measure.pipeline import measure_part
    from fusedge.report.measure import measure_result, write_measure_outputs

    points, pq = _quality_points(cap.cloud, cfg)
    try:
        m = measure_part(cap.image, points, cap.camera, config=cfg, timing_ms={"load": cap.load_ms})
    except InputError as e:
        raise InputError(str(e), cloud) from None
    except EstimationError as e:  # e.g. no plane in the cloud
        raise NothingFoundError(f"{cloud}: {e}") from None
    if pq is not None:
        m.cloud["point_quality"] = pq
    if not m.holes:
        why = "; ".join(m.notes) if m.notes else f"{m.cloud['coarse_holes']} hole candidates in the 3-D edges"
        raise NothingFoundError(f"{image}: no hole found ({m.mode} mode; {why})")
    result = measure_result(m, cap.paths, evaluate_recipe(rec, m.to_dict())
                            if rec is not None else None, recipe_path=rec.path if rec is not None else None)
    files = {}
    if out_dir is not None:
        with atomic_folder(out_dir):
            files = write_measure_outputs(out_dir, result, m, cap.image, cap.camera, overlay=write_overlay)
    return result, files


def _quality_points(cloud, cfg: MeasureConfig):
    """The cloud's points less those its per-point quality rejects (``cfg.point_quality``, see
    :mod:`fusedge.measure.point_quality`), and the result's ``cloud.point_quality`` block (None for a
    cloud without a quality)."""
    if not cloud.quality:
        return cloud.points_mm, None
    from fusedge.measure.point_quality import point_quality_mask

    keep, block = point_quality_mask(cloud.quality, sigma_ratio=cfg.point_sigma_ratio,
                                     residual_sigmas=cfg.point_residual_sigmas, enabled=cfg.point_quality != "off")
    return (cloud.points_mm if keep is None else cloud.points_mm[keep]), block
