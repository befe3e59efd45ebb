"""The simulator jobs: write a simulated scene with its exact truth, return a summary dict.

One per ``fusedge sim`` command. Each validates its arguments (naming them), simulates, writes the
scene's files into ``out_dir`` and returns the dict the command prints with ``--json``.
"""

from __future__ import annotations

import os
from pathlib import Path

from fusedge.errors import InputError
from fusedge.types import SCHEMA_VERSION

__all__ = ["sim_plate_files", "sim_block_files", "sim_fringe_files", "sim_laser_files"]


def sim_plate_files(out_dir: str | os.PathLike, *, seed: int = 0, texture: str = "fibre", image_size=(1600, 1200),
                    noise_seed: int | None = None, background: str = "table", backlight: bool = False,
                    side_face: str = "auto", background_level: float | None = None) -> dict:
    """A drilled plate (image.png, cloud.ply, calib.json, truth.json); see :func:`fusedge.sim.plate.simulate_plate`
    (``background``, ``backlight``, ``side_face``, ``background_level``: the set-up)."""
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    scene = simulate_plate(seed, texture=texture, image_size=image_size, noise_seed=noise_seed, background=background,
                           backlight=backlight, side_face=side_face, background_level=background_level)
    files = write_plate_scene(scene, out_dir)
    t = scene.truth
    return {
        "schema_version": SCHEMA_VERSION,
        "seed": seed,
        "noise_seed": t["capture"]["noise_seed"],
        "texture": texture,
        "background": background,
        "backlight": bool(backlight),
        "side_face_strip_px": t["params"]["image"]["side_face_strip_mm"] / t["mm_per_px"],
        "image_size": list(scene.calib["image_size"]),
        "mm_per_px": t["mm_per_px"],
        "n_points": int(scene.cloud_mm.shape[0]),
        "holes": [{"index": h["index"], "diameter_mm": h["diameter_mm"], "center_px": h["center_px"]}
                  for h in t["holes"]],
        "critical_dimensions": t["critical_dimensions"],
        "files": {k: str(p) for k, p in files.items()},
    }


def sim_block_files(out_dir: str | os.PathLike, *, seed: int = 0, range_px_mm: float | None = None,
                    nominal: bool = False, range_format: str = "depth", range_file: str = "tiff",
                    range_scale: float = 0.01, variety: bool = False) -> dict:
    """The 2009 paper's block: range.tiff (or range.png), intensity.png, truth.json (see :mod:`fusedge.sim.block`).

    ``range_format`` depth or height, ``range_file`` tiff (float32 mm) or png (16-bit counts of
    ``range_scale`` mm), ``variety`` draws the variety of real captures from the seed; ``range_px_mm``
    (default 1, or drawn with ``variety``) the range pixel size on the platform.
    """
    from fusedge.sim.block import block_variety, make_block, render_block_scene, write_block_scene

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("`out_dir` must be a folder, this is a file", out)
    if range_px_mm is not None and not (0.05 <= range_px_mm <= 10):
        raise InputError(f"`range_px_mm` must be in [0.05, 10], got {range_px_mm}")
    if range_format not in ("depth", "height"):
        raise InputError(f"`range_format` must be depth or height, got {range_format!r}")
    if range_file not in ("tiff", "png"):
        raise InputError(f"`range_file` must be tiff or png, got {range_file!r}")
    if not range_scale > 0:
        raise InputError(f"`range_scale` must be > 0 mm per count, got {range_scale}")
    geometry, kw = block_variety(seed) if variety else (make_block(None if nominal else seed), {})
    if nominal and variety:
        geometry = make_block(None)
    if range_px_mm is not None:
        kw["range_px_mm"] = range_px_mm
    scene = render_block_scene(geometry, seed=seed, range_format=range_format, **kw)
    files = write_block_scene(scene, out, range_file=range_file, scale_mm_per_count=range_scale)
    t = scene.truth_dict()
    return {"schema_version": SCHEMA_VERSION, "seed": seed, "range_shape": t["range_shape"],
            "intensity_shape": t["intensity_shape"], "n_corners": len(t["corners"]),
            "range_format": range_format, "variety": variety, "look": t["look"],
            "affine_range_to_intensity": t["affine_range_to_intensity"], "files": files}


def sim_fringe_files(out_dir: str | os.PathLike, *, seed: int = 0, calibration=None, **options) -> dict:
    """The plate under phase-shifted fringes (frames, FRINGE.json, truth); ``calibration`` a FRINGE.json
    path to render with. ``options`` go to :func:`fusedge.sim.fringe.simulate_fringe`."""
    from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation

    mm_per_px = options.get("mm_per_px", 0.05)
    if not (0.005 <= mm_per_px <= 1.0):
        raise InputError(f"`mm_per_px` must be in [0.005, 1], got {mm_per_px}")
    if options.get("noise_gl", 1.0) < 0 or options.get("blur_sigma_px", 0.6) < 0:
        raise InputError("`noise_gl` and `blur_sigma_px` must be >= 0")
    cal = None
    if calibration is not None:
        from fusedge.io.calibration import read_json_file

        cal, calibration = read_json_file(calibration, "fringe calibration")
    try:
        sim = simulate_fringe(seed, calibration=cal, **options)
    except InputError as e:
        if calibration is not None and e.path == "calibration":
            raise InputError(str(e).split(": ", 1)[-1], calibration) from None
        raise
    files = write_fringe_simulation(sim, out_dir)
    return {"schema_version": SCHEMA_VERSION, "seed": seed, "kind": sim.calibration["kind"],
            "image_size": list(sim.calibration["camera"]["image_size"]),
            "periods_px": sorted({f["period_px"] for f in sim.calibration["frames"]}),
            "steps": sorted({f["steps"] for f in sim.calibration["frames"]})[0],
            "n_frames": len(sim.calibration["frames"]), "n_files": len(files), "out": str(out_dir),
            "truth": {k: sim.truth[k] for k in ("holes", "critical_dimensions", "top_modulation_gl",
                                                 "phase_noise_rad", "phase_noise_equiv_mm", "thickness_mm")},
            "files": {k: str(v) for k, v in files.items()}}


def sim_laser_files(out_dir: str | os.PathLike, *, seed: int = 0, place_deg: float = 3.0, place_mm: float = 5.0,
                    **options) -> dict:
    """Laser-stripe scans of the block (viewK/frame_NNN.png, laser.json, truth.json, truth_height.tiff);
    ``options`` go to :func:`fusedge.sim.laser.simulate_laser_scan`."""
    from fusedge.sim.laser import simulate_laser_scan

    if place_deg < 0 or place_mm < 0:
        raise InputError("`place_deg` and `place_mm` must be >= 0")
    truth = simulate_laser_scan(out_dir, seed=seed, place_deg=place_deg, place_mm=place_mm, **options)
    return {**truth, "out_dir": str(out_dir)}
