"""The simulator jobs: write a simulated scene with its exact truth, return a summary dict.

One per ``fusedge sim`` command. Each validates its arguments (naming them) before it imports the
simulator, simulates, writes the scene's files into ``out_dir`` and returns the dict the command
prints with ``--json``.
"""

from __future__ import annotations

import os

from fusedge.errors import InputError
from fusedge.types import SCHEMA_VERSION
from fusedge.validate import check_disk, check_memory, choice, image_size as check_image_size, number, out_folder

__all__ = ["sim_plate_files", "sim_block_files", "sim_fringe_files", "sim_laser_files", "MAX_LASER_FRAMES"]

#: The most stripe frames a simulated view has (frame_000.png .. frame_999.png).
MAX_LASER_FRAMES = 1000


def sim_plate_files(out_dir: str | os.PathLike, *, seed: int = 0, texture: str = "fibre", image_size=(1600, 1200),
                    noise_seed: int | None = None, background: str = "table", backlight: bool = False,
                    side_face: str = "auto", background_level: float | None = None) -> dict:
    """A drilled plate (image.png, cloud.ply, calib.json, truth.json); see :func:`fusedge.sim.plate.simulate_plate`
    (``background``, ``backlight``, ``side_face``, ``background_level``: the set-up)."""
    _seeds(seed=seed, noise_seed=noise_seed)  # (texture, background, side_face: simulate_plate's first lines)
    w, h = image_size = check_image_size(image_size, min_px=64)
    number(background_level, "background_level", ge=0, le=1.6, optional=True)
    out_folder(out_dir)
    check_disk(out_dir, w * h * (1 + 24) + 1e6, "the scene's files")  # image.png, cloud.ply (<= 1 point / px)
    from fusedge.io._atomic import atomic_folder
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    scene = simulate_plate(seed, texture=texture, image_size=image_size, noise_seed=noise_seed, background=background,
                           backlight=backlight, side_face=side_face, background_level=background_level)
    with atomic_folder(out_dir):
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
    _seeds(seed=seed)
    number(range_px_mm, "range_px_mm", ge=0.05, le=10, unit="mm", optional=True)
    choice(range_format, "range_format", ("depth", "height"))
    choice(range_file, "range_file", ("tiff", "png"))
    number(range_scale, "range_scale", gt=0, le=1000, unit="mm per count")
    out = out_folder(out_dir)
    from fusedge.io._atomic import atomic_folder
    from fusedge.sim.block import block_variety, make_block, render_block_scene, write_block_scene

    geometry, kw = block_variety(seed) if variety else (make_block(None if nominal else seed), {})
    if nominal and variety:
        geometry = make_block(None)
    if range_px_mm is not None:
        kw["range_px_mm"] = range_px_mm
    scene = render_block_scene(geometry, seed=seed, range_format=range_format, **kw)
    with atomic_folder(out):
        files = write_block_scene(scene, out, range_file=range_file, scale_mm_per_count=range_scale)
    t = scene.truth_dict()
    return {"schema_version": SCHEMA_VERSION, "seed": seed, "range_shape": t["range_shape"],
            "intensity_shape": t["intensity_shape"], "n_corners": len(t["corners"]),
            "range_format": range_format, "variety": variety, "look": t["look"],
            "affine_range_to_intensity": t["affine_range_to_intensity"], "files": files}


def sim_fringe_files(out_dir: str | os.PathLike, *, seed: int = 0, calibration=None, **options) -> dict:
    """The plate under phase-shifted fringes (frames, FRINGE.json, truth); ``calibration`` a FRINGE.json
    path to render with. ``options`` go to :func:`fusedge.sim.fringe.simulate_fringe`."""
    _seeds(seed=seed, noise_seed=options.get("noise_seed"))
    number(options.get("mm_per_px", 0.05), "mm_per_px", ge=0.005, le=1.0, unit="mm")
    number(options.get("noise_gl", 1.0), "noise_gl", ge=0, le=255, unit="grey levels")
    number(options.get("blur_sigma_px", 0.6), "blur_sigma_px", ge=0, le=20, unit="px")
    number(options.get("phase_noise_mm"), "phase_noise_mm", gt=0, le=10, unit="mm", optional=True)
    number(options.get("table_albedo"), "table_albedo", ge=0, le=2, optional=True)
    number(options.get("gamma", 2.2), "gamma", gt=0, le=10, optional=True)
    steps = number(options.get("steps", 4), "steps", integer=True, ge=3, le=64)
    periods = options.get("periods_px", (16, 128, 1200))
    for p in periods:
        number(p, "periods_px", gt=0, le=1e6, unit="px")
    cal = None
    if calibration is not None:
        from fusedge.io.calibration import read_json_file

        cal, calibration = read_json_file(calibration, "fringe calibration")
    else:
        w, h = check_image_size(options.get("image_size", (640, 480)))
        n = len(periods) * steps * (2 if options.get("reference_plane") else 1)
        # the supersampled render: about 16 x 8 bytes a pixel per frame being drawn, plus the frames kept
        check_memory(w * h * (8.0 * 16 * 4 + n), f"rendering {n} frames of {w} x {h} px", "image_size")
        check_disk(out_dir, w * h * (n + 8) + 1e6, f"{n} frames of {w} x {h} px")
    out_folder(out_dir)
    from fusedge.io._atomic import atomic_folder
    from fusedge.sim.fringe import simulate_fringe, write_fringe_simulation

    try:
        sim = simulate_fringe(seed, calibration=cal, **options)
    except InputError as e:
        if calibration is not None and e.path == "calibration":
            raise InputError(str(e).split(": ", 1)[-1], calibration) from None
        raise
    with atomic_folder(out_dir):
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
    _seeds(seed=seed)
    number(place_deg, "place_deg", ge=0, le=45, unit="deg")
    number(place_mm, "place_mm", ge=0, le=50, unit="mm")
    n_views = number(options.get("n_views", 4), "n_views", integer=True, ge=1, le=4)
    n_frames = number(options.get("n_frames", 250), "n_frames", integer=True, ge=2, le=MAX_LASER_FRAMES)
    w, h = check_image_size(options.get("image_size", (640, 480)), min_px=64)
    check_memory(80.0 * w * h, f"rendering frames of {w} x {h} px", "image_size")  # ~10 float64 maps a frame
    out_folder(out_dir)
    check_disk(out_dir, n_views * n_frames * (w * h + 1000) + 1e6, f"{n_views} x {n_frames} frames of {w} x {h} px")
    from fusedge.io._atomic import atomic_folder
    from fusedge.sim.laser import simulate_laser_scan

    with atomic_folder(out_dir):
        truth = simulate_laser_scan(out_dir, seed=seed, place_deg=place_deg, place_mm=place_mm, **options)
    return {**truth, "out_dir": str(out_dir)}


def _seeds(**seeds) -> None:
    for name, v in seeds.items():
        number(v, name, integer=True, ge=0, optional=name != "seed")


def sim_calibration_files(target: str, out_dir: str | os.PathLike, *, seed: int = 0, **options) -> dict:
    """Captures of a calibration target for one fixed rig (``target``: camera, extrinsics, laser or fringe),
    written whole into ``out_dir``; ``options`` go to :mod:`fusedge.sim.calibration`'s writer
    (``n_views``, ``board``, ``image_size``, ``parallel`` / ``n_views``, ``n_parts``, ``image_size`` /
    ``n_poses``, ``n_frames`` / ``n_views``, ``n_parts``, ``image_size``, ``mm_per_px``, ``ramp_levels``,
    ``parallel``)."""
    targets = ("camera", "extrinsics", "laser", "fringe")
    if target not in targets:
        raise InputError(f"`target` must be one of {', '.join(targets)}, got {target!r}")
    _seeds(seed=seed)
    for name, lo, hi in (("n_views", 1, 100), ("n_parts", 0, 60), ("n_poses", 1, 12), ("n_frames", 2, MAX_LASER_FRAMES)):
        if name in options:
            number(options[name], name, integer=True, ge=lo, le=hi)
    if "mm_per_px" in options:
        number(options["mm_per_px"], "mm_per_px", ge=0.005, le=1, unit="mm")
    if "ramp_levels" in options:
        if number(options["ramp_levels"], "ramp_levels", integer=True, ge=0, le=64) == 1:
            raise InputError("`ramp_levels` must be 0 (none) or 2-64, got 1")
    if "image_size" in options:
        w, h = check_image_size(options["image_size"], min_px=64)
        check_memory(80.0 * w * h, f"rendering views of {w} x {h} px", "image_size")
    out_folder(out_dir)
    from fusedge.io._atomic import atomic_folder
    from fusedge.sim import calibration as simcal

    writers = {"camera": simcal.sim_camera_files, "extrinsics": simcal.sim_extrinsics_files,
               "laser": simcal.sim_laser_calibration_files, "fringe": simcal.sim_fringe_calibration_files}
    with atomic_folder(out_dir):
        return writers[target](out_dir, seed=seed, **options)
