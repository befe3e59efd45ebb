"""The repeat job: N captures of one part (from a manifest or the simulator) -> repeatability statistics."""

from __future__ import annotations

import os

from fusedge.errors import InputError, NothingFoundError
from fusedge.measure.config import MeasureConfig
from fusedge.measure.repeat import repeat_stats, sim_crb, simulated_runs

__all__ = ["repeat_files"]

TEXTURES = ("plain", "fibre", "shiny")
#: The most captures one repeat study measures (the 2018 paper uses 30; a type-1 gauge study 25-50).
MAX_RUNS = 10_000


def repeat_files(out_dir: str | os.PathLike | None = None, *, sim: int | None = None, manifest=None,
                 runs: int = 30, texture: str = "fibre", image_size=(1600, 1200), mode: str = "fused",
                 cloud_scale: float = 1.0, recipe=None, background: str = "table", backlight: bool = False,
                 side_face: str = "auto") -> dict:
    """Measure N captures of one part; returns ``repeat.json``'s content (and writes it with the plot).

    Parameters
    ----------
    out_dir : path-like, optional
        Writes ``repeat.json`` and ``repeat.png`` there.
    sim : int, optional
        Simulate one plate geometry (this seed) with fresh noise per run; or
    manifest : path-like, optional
        A folder of capture folders, or a CSV ``image,cloud,calib`` (at most ``runs`` are measured).
    runs : int
        Number of captures (>= 2).
    texture, image_size : with ``sim``: the plate texture (plain, fibre, shiny) and the image (W, H).
    background, backlight, side_face : with ``sim``: the set-up (see :func:`fusedge.sim.plate.simulate_plate`).
    mode : fused, 2d or 3d.
    cloud_scale : with ``manifest``: mm per cloud unit.
    recipe : path-like, optional
        A TOML recipe: a type-1 gauge study (Cg, Cgk) per characteristic is added as ``gauge_study``
        (reference: the simulator's truth with ``sim``, else the recipe's ``reference_mm``), and
        ``results.csv`` / ``results.dfq`` list the recipe's characteristics.
    """
    from fusedge.io.capture import read_manifest
    from fusedge.jobs.measure import measure_files

    from fusedge.io._atomic import atomic_folder
    from fusedge.validate import image_size as check_image_size, number, out_folder

    if (sim is None) == (manifest is None):
        raise InputError("give exactly one of `sim=SEED` or `manifest=PATH`")
    runs = number(runs, "runs", integer=True, ge=2, le=MAX_RUNS)
    if texture not in TEXTURES:
        raise InputError(f"must be {', '.join(TEXTURES[:-1])} or {TEXTURES[-1]}, got {texture!r}", "texture")
    if sim is not None:
        number(sim, "sim", integer=True, ge=0)
        image_size = check_image_size(image_size)
    if out_dir is not None:
        out_folder(out_dir)
    from fusedge.measure.recipe import gauge_study, read_recipe

    rcp = read_recipe(recipe) if recipe else None
    cfg = MeasureConfig(mode=mode)
    if rcp is not None and rcp.settings:
        cfg = cfg.with_updates(**rcp.settings)
    crb = {}
    if sim is not None:
        results, truth = simulated_runs(sim, runs, texture=texture, image_size=image_size, config=cfg,
                                        background=background, backlight=backlight, side_face=side_face)
        results = [r for r in results if r["holes"]]
        if results:
            crb = sim_crb(truth, results[0])
    else:
        truth = None
        results = []
        captures = read_manifest(manifest)[:runs]
        if len(captures) < 2:
            raise InputError(f"lists {len(captures)} capture(s); repeatability needs at least 2", manifest)
        for img, cld, cal in captures:
            try:
                results.append(measure_files(img, cld, cal, None, config=cfg, cloud_scale=cloud_scale))
            except NothingFoundError:
                continue
    n_tried = runs if sim is not None else len(captures)
    if len(results) < 2:
        raise NothingFoundError(f"{len(results)} of {n_tried} capture(s) measured a hole: repeatability needs "
                                "at least 2")
    stats = repeat_stats(results, truth=truth, crb=crb)
    stats["source"] = {"sim_seed": sim, "texture": texture if sim is not None else None,
                       **({"background": background, "backlight": backlight, "side_face": side_face}
                          if sim is not None else {}),
                       "manifest": str(manifest) if manifest else None, "mode": mode}
    if rcp is not None:
        stats["recipe"] = {"path": rcp.path, "part_number": rcp.part_number, "part_name": rcp.part_name,
                           "sha256": rcp.sha256}
        stats["gauge_study"] = gauge_study(rcp, results, truth=truth)
    if out_dir is not None:
        from pathlib import Path

        from fusedge.report.exports import write_repeat_exports
        from fusedge.report.repeat import write_repeat_outputs

        with atomic_folder(out_dir):
            write_repeat_exports(out_dir, results, recipe=rcp,
                                 part_id=f"sim{sim}" if sim is not None else Path(manifest).name)
            write_repeat_outputs(out_dir, stats)
    return stats
