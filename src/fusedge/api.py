"""The public Python API: one function per pipeline, arrays or typed objects in, frozen results out.

``import fusedge`` loads none of this (nor numpy): each name is imported when first used.

=======================================  =============================================================================
``fusedge.measure``                      image + cloud + camera -> :class:`~fusedge.measure.pipeline.Measurement`
``fusedge.measure_files``                the measure job on files (what ``fusedge measure`` runs) -> result dict
``fusedge.fuse``                         range image (or cloud + camera) + intensity image -> ``FusionResult``
``fusedge.reconstruct_laser``            laser-stripe frames + LASER.json -> ``LaserReconstruction``
``fusedge.reconstruct_fringe``           fringe frame stacks + FRINGE.json -> ``FringeReconstruction``
``fusedge.reconstruct_fringe_relative``  one uncalibrated period -> phase, relative height (``RelativeFringe``)
``fusedge.read_capture``                 a capture folder (or its three files) -> :class:`~fusedge.io.capture.Capture`
``fusedge.sim.plate``                    a simulated drilled plate with its exact truth -> ``PlateScene``
``fusedge.write_report``                 a result folder -> its self-contained ``report.html`` (the path)
=======================================  =============================================================================

Every result object has ``.to_dict()`` (the result dict; the jobs add the inputs and files), but
``RelativeFringe``: its arrays and ``stats``.
Errors: :class:`~fusedge.errors.InputError` (bad input, the message names the argument or the
file) and :class:`~fusedge.errors.NothingFoundError` (valid input, nothing measurable, with why).

Examples
--------
>>> import fusedge
>>> scene = fusedge.sim.plate(3, texture="plain", image_size=(800, 600))
>>> m = fusedge.measure(scene.image, scene.cloud_mm, scene.calib)
>>> d_true = scene.truth["holes"][0]["diameter_mm"]
>>> abs(m.holes[0].diameter_mm - d_true) < 0.002       # within 2 um of the simulator's truth
True
>>> sorted(m.to_dict())[:4]
['cloud', 'critical_dimensions', 'holes', 'lines']
"""

from __future__ import annotations

import os

import numpy as np

from fusedge.errors import EstimationError, InputError, NothingFoundError, ShapeError

__all__ = ["measure", "measure_files", "fuse", "reconstruct_laser", "reconstruct_fringe", "reconstruct_fringe_relative",
           "read_capture", "write_report"]


def _camera(camera, name: str = "camera"):
    """A Camera from a Camera, a calibration dict or a calibration JSON path."""
    from fusedge.geometry.camera import Camera
    from fusedge.io.calibration import camera_from_dict, read_calibration

    if isinstance(camera, Camera):
        return camera
    if isinstance(camera, dict):
        return camera_from_dict(camera, name)
    if isinstance(camera, (str, os.PathLike)):
        return read_calibration(camera)
    raise InputError(f"must be a Camera, a calibration dict or a calibration JSON path, got {type(camera).__name__}",
                     name)


def _points(cloud, name: str = "cloud") -> np.ndarray:
    from fusedge.io._registry import check_points
    from fusedge.types import PointCloud

    if isinstance(cloud, PointCloud):
        return cloud.points_mm
    return check_points(cloud, name)


def measure(image, cloud, camera, *, config=None, recipe=None, **settings):
    """Measure holes, straight boundaries and hole-to-boundary distances (mm, in the part's top plane).

    Parameters
    ----------
    image : ndarray (H, W)
        Grey image as captured (not rescaled), same scene as the cloud.
    cloud : ndarray (N, 3) or PointCloud
        The 3-D sensor's points, mm, in the frame the calibration maps: ``X_cam = R @ X + t``.
    camera : Camera, dict or path
        The calibration (a :class:`~fusedge.geometry.camera.Camera`, a calibration dict such as a
        simulated scene's ``calib``, or a calibration JSON path).
    config : MeasureConfig, optional
    recipe : path, optional
        A TOML recipe whose ``[settings]`` are applied (the pass/fail evaluation against its
        tolerances is :func:`measure_files`'s).
    **settings
        :class:`~fusedge.measure.config.MeasureConfig` fields (``mode="2d"``, ``edges3d="laplacian"``).

    Returns
    -------
    Measurement
        Frozen: ``holes`` (``diameter_mm``, ``center_mm``, ``sigma_diameter_mm``, ...), ``lines``,
        ``critical_dimensions``, ``plane``, ``cloud`` (diagnostics), ``timing_ms``, ``notes``;
        ``.to_dict()``.

    Raises
    ------
    InputError
        The image, cloud and camera do not fit together (size, unit, projection).
    NothingFoundError
        No part surface, or no hole found (the reason is in the message).

    Examples
    --------
    >>> import fusedge
    >>> scene = fusedge.sim.plate(3, texture="plain", image_size=(800, 600))
    >>> m = fusedge.measure(scene.image, scene.cloud_mm, scene.calib, mode="3d")
    >>> m.mode, len(m.holes)
    ('3d', 1)
    """
    from fusedge.io.capture import check_capture
    from fusedge.measure.config import MeasureConfig
    from fusedge.measure.pipeline import measure_part

    cfg = config or MeasureConfig()
    if recipe is not None:
        from fusedge.measure.recipe import read_recipe

        r = read_recipe(recipe)
        if r.settings:
            cfg = cfg.with_updates(**r.settings)
    if settings:
        cfg = cfg.with_updates(**settings)
    cam = _camera(camera)
    pts = _points(cloud)
    image = np.asarray(image)
    check_capture(image, pts, cam)
    try:
        m = measure_part(image, pts, cam, config=cfg)
    except EstimationError as e:
        raise NothingFoundError(str(e)) from None
    if not m.holes:
        why = "; ".join(m.notes) if m.notes else f"{m.cloud['coarse_holes']} hole candidates in the 3-D edges"
        raise NothingFoundError(f"no hole found ({m.mode} mode; {why})")
    return m


def measure_files(image, cloud, calib, out_dir=None, **kw) -> dict:
    """The measure job on files: see :func:`fusedge.jobs.measure.measure_files`."""
    from fusedge.jobs.measure import measure_files as job

    return job(image, cloud, calib, out_dir, **kw)


def fuse(range_mm, intensity, *, camera=None, range_valid=None, options=None, **option_fields):
    """Find the affine between a range map and an intensity image automatically; fuse and label their edges.

    Parameters
    ----------
    range_mm : ndarray (H, W), or (N, 3) / PointCloud with ``camera``
        Depth (or, with ``range_is_height=True``, height) in mm, NaN = no data; or a 3-D cloud that
        ``camera`` projects onto its pixel grid (the 2009 paper's model projection).
    intensity : ndarray (H', W') or (H', W', 3)
        The intensity image (colour is converted to grey).
    camera : Camera, dict or path, optional
        Projects a cloud ``range_mm`` (a ``{"P": 3x4}`` or K/dist/R/t calibration).
    range_valid : ndarray (H, W) bool, optional
        Valid pixels of ``range_mm`` (default: finite).
    options : FusionOptions, optional
    **option_fields
        :class:`~fusedge.fuse.pipeline.FusionOptions` fields (``icp_model="similarity"``, ...).

    Returns
    -------
    FusionResult
        ``affine`` (3x3, range px -> intensity px), ``path``, control points, ICP diagnostics,
        fused edge points with labels; ``.to_dict()``.

    Raises
    ------
    NothingFoundError
        No alignment found (the reason is in the message).

    Examples
    --------
    >>> import numpy as np, fusedge
    >>> from fusedge.sim.block import render_block_scene
    >>> s = render_block_scene(seed=31)
    >>> res = fusedge.fuse(s.range_mm, s.intensity)
    >>> corners = np.c_[s.corners_range_px, np.ones(len(s.corners_range_px))] @ np.asarray(res.affine).T
    >>> float(np.median(np.linalg.norm(corners[:, :2] - s.corners_intensity_px, axis=1))) < 0.5
    True
    """
    from dataclasses import replace

    from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps

    opts = options or FusionOptions()
    if option_fields:
        opts = replace(opts, **option_fields)
    try:
        if camera is not None:
            from fusedge.fuse.cloud import fuse_cloud_edge_maps

            return fuse_cloud_edge_maps(_points(range_mm, "range_mm"), _camera(camera), np.asarray(intensity),
                                        options=opts)
        return fuse_edge_maps(np.asarray(range_mm, dtype=np.float64), np.asarray(intensity), range_valid=range_valid,
                              options=opts)
    except EstimationError as e:
        raise NothingFoundError(f"no alignment found: {e}") from None


def reconstruct_laser(frames, calib, *, scan_dir=None, **options):
    """Reconstruct the object of a laser-stripe scan (the 2009 paper's section II).

    Parameters
    ----------
    frames : sequence of sequences of (H, W) arrays, or None
        Per view of the calibration, its frames in order. None: read the files LASER.json names.
    calib : LaserCalibration, dict or path
        LASER.json (a path, its dict, or :func:`~fusedge.reconstruct.laser.calib.read_laser_calibration`'s
        result); frame files resolve against ``scan_dir`` (default: the JSON's folder).
    **options
        ``stripe_method``, ``icp_method``, ``pitch_mm``, ``platform_threshold_mm``, ``workers``, ...
        (see :func:`fusedge.reconstruct.laser.pipeline.reconstruct_laser`).

    Returns
    -------
    LaserReconstruction
        ``views_mm``, ``cloud_mm``, ``height_map``, ``edges``; ``.to_dict()``.

    Examples
    --------
    >>> import tempfile, fusedge
    >>> from fusedge.sim.laser import simulate_laser_scan
    >>> d = tempfile.mkdtemp()
    >>> truth = simulate_laser_scan(d, seed=1, n_views=1, n_frames=40, image_size=(320, 240))
    >>> rec = fusedge.reconstruct_laser(None, d + "/laser.json")
    >>> len(rec.views_mm), rec.to_dict()["kind"]
    (1, 'sheet')
    """
    from fusedge.io.frames import FrameFiles
    from fusedge.reconstruct.laser.calib import LaserCalibration, laser_calibration_from_dict, read_laser_calibration
    from fusedge.reconstruct.laser.pipeline import reconstruct_laser as stage

    if isinstance(calib, dict):
        if scan_dir is None:
            raise InputError("`scan_dir` is needed with a calibration dict (its frames' folder)")
        cal = laser_calibration_from_dict(calib, scan_dir, "calib", check_files=frames is None)
    elif isinstance(calib, LaserCalibration):
        cal = calib
    else:
        cal = read_laser_calibration(calib, scan_dir)
    if frames is None:
        size = cal.camera.image_size if cal.camera is not None else None
        frames = [FrameFiles([f.path for f in v.frames], image_size=size, what="LASER.json") for v in cal.views]
    return stage(frames, cal, **options)


def reconstruct_fringe(stacks, calib, *, frames_dir=None, reference_stacks=None, **options):
    """Reconstruct a phase-shift structured-light capture into camera-frame depth and points.

    Parameters
    ----------
    stacks : dict {period_px: ndarray (N, H, W)}, or None
        The frames of each period in shift order. None: read the files FRINGE.json names from
        ``frames_dir``.
    calib : FringeCalibration, dict or path
        FRINGE.json (camera, projector, pattern, frames).
    reference_stacks : dict, optional
        The reference plane's frames (``reference_plane`` calibrations; read when None).
    **options
        ``min_modulation`` (grey levels; with the frames read from ``frames_dir``, of the 8-bit scale:
        x 257 for 16-bit files, as the command does), ``max_order_residual``, ``method``, ``edge_px``,
        ``saturation_level`` (read from the files' bit depth when they are read), ``texture_correction``,
        ``joint_fit`` (see
        :func:`fusedge.reconstruct.fringe.pipeline.reconstruct_fringe`); an unknown one, or a number
        out of the range the command allows its flag, is an InputError naming it.

    Returns
    -------
    FringeReconstruction
        ``depth_mm`` (H, W), ``points_mm``, ``cloud_mm()``, ``decoded`` (texture, modulation, mask);
        ``.to_dict()``.

    Examples
    --------
    >>> import numpy as np, fusedge
    >>> from fusedge.sim.fringe import simulate_fringe
    >>> sim = simulate_fringe(2, image_size=(160, 120), mm_per_px=0.2)
    >>> stacks = {}
    >>> for f in sim.calibration["frames"]:
    ...     stacks.setdefault(f["period_px"], []).append(sim.frames[f["file"]])
    >>> rec = fusedge.reconstruct_fringe({p: np.stack(v) for p, v in stacks.items()}, sim.calibration,
    ...                                  saturation_level=255)
    >>> ok = np.isfinite(rec.depth_mm) & np.isfinite(sim.depth_mm)
    >>> float(np.median(np.abs(rec.depth_mm[ok] - sim.depth_mm[ok]))) < 0.05      # mm
    True
    """
    from fusedge.reconstruct.fringe.calib import FringeCalibration, fringe_calibration_from_dict, read_fringe_calibration
    from fusedge.reconstruct.fringe.pipeline import load_stacks
    from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe as stage

    if isinstance(calib, FringeCalibration):
        cal = calib
    elif isinstance(calib, dict):
        cal = fringe_calibration_from_dict(calib, "calib")
    else:
        cal = read_fringe_calibration(calib)
    if stacks is None:
        if frames_dir is None:
            raise InputError("give `stacks` or `frames_dir`")
        stacks, sat = load_stacks(frames_dir, cal.frames, image_size=cal.camera.image_size)
        options.setdefault("saturation_level", sat)
        read_from = next(iter(stacks.values())).dtype
    else:
        read_from = None
    _fringe_options(options, ("saturation_level", "min_modulation", "max_order_residual", "method", "edge_px",
                              "texture_correction", "joint_fit"))
    if read_from is not None:
        _on_files_scale(options, read_from)
    for name, st in (("stacks", stacks), ("reference_stacks", reference_stacks)):
        if st is None:
            continue
        if not isinstance(st, dict):
            raise ShapeError(f"must be a dict {{period_px: (N, H, W) frames}}, got {type(st).__name__}", name)
        for period, frames in st.items():
            _real_frames(frames, f"{name}[{period!r}]")
    if cal.kind == "reference_plane" and reference_stacks is None:
        reference_stacks, _ = load_stacks(cal.reference.base_dir, cal.reference.frames,
                                          image_size=cal.camera.image_size)
    return stage(stacks, cal, reference_stacks=reference_stacks, **options)


#: The fringe stages' numeric options as the command checks them (``fusedge.validate.number``'s
#: bounds; ``min_modulation`` on the frames' own scale here, so without the command's 8-bit bound).
_FRINGE_NUMBERS = {
    "gamma": dict(gt=0, le=10, optional=True),
    "saturation_level": dict(gt=0, optional=True, unit="grey levels"),
    "min_modulation": dict(ge=0, unit="grey levels"),
    "max_order_residual": dict(gt=0, le=0.5, unit="fringe orders"),
    "max_curvature_rad": dict(gt=0, unit="rad"),
    "edge_px": dict(integer=True, ge=0, le=100, unit="px"),
    "min_region_px": dict(integer=True, ge=1, unit="px"),
}


def _on_files_scale(options: dict, dtype) -> None:
    """``options["min_modulation"]`` (default 6) taken from the 8-bit scale to that of frames read from
    files of ``dtype`` (x 257 for 16-bit files), as the command takes its flag."""
    from fusedge.reconstruct.fringe.pipeline import file_levels

    scale = file_levels(dtype)[1]
    if scale != 1.0:
        options["min_modulation"] = scale * options.get("min_modulation", 6.0)


def _fringe_options(options: dict, allowed: tuple) -> None:
    """The fringe API's ``**options`` checked as the command checks its flags: a name the stage does
    not take, a number out of its range (NaN included) or a flag that is not a bool is an InputError
    naming the option."""
    from fusedge.validate import number

    for name, value in options.items():
        if name not in allowed:
            raise InputError(f"unknown option `{name}`; the options are {', '.join(allowed)}")
        if name in _FRINGE_NUMBERS:
            number(value, name, **_FRINGE_NUMBERS[name])
        elif name in ("texture_correction", "joint_fit") and not isinstance(value, (bool, np.bool_)):
            raise InputError(f"`{name}` must be True or False, got {value!r}")


def reconstruct_fringe_relative(frames=None, *, frames_dir=None, pattern=None, **options):
    """One uncalibrated fringe period -> wrapped and spatially unwrapped phase and a relative height map.

    What ``fusedge reconstruct fringe FOLDER --frames PATTERN`` computes: without a calibration and
    with one period there is no metric depth (a metric cloud needs FRINGE.json and absolute phase:
    a period at least the projector's range, or two or more periods; :func:`reconstruct_fringe`).
    The phase is unwrapped quality-guided, region by region (docs/reconstruct.md, "One period, no
    calibration").

    Parameters
    ----------
    frames : ndarray (N, H, W), or None
        The N >= 3 frames of the period in shift order: frame k is ``a + b cos(phi - 2 pi k / N)``.
        None: read the files of ``frames_dir`` matching ``pattern``, sorted by name (as the command).
    frames_dir, pattern : path-like, str
        With ``frames`` None: the folder and the glob pattern of its frames (e.g. ``"lens_crop_*.jpg"``).
    **options
        ``gamma`` (None: estimated from the frames with N >= 4; with N = 3 a linear projector is
        assumed and ``stats["warnings"]`` says so), ``saturation_level`` (grey level; from the files'
        bit depth when read), ``min_modulation`` (grey levels; read from 16-bit files it is taken on
        the 8-bit scale and multiplied by 257, as the command does), ``max_curvature_rad``,
        ``edge_px``, ``min_region_px`` (see
        :func:`fusedge.reconstruct.fringe.pipeline.reconstruct_fringe_relative`).

    Returns
    -------
    RelativeFringe
        (H, W) float32 arrays in radians: ``wrapped``, ``unwrapped`` (NaN outside ``mask``; each
        region its own multiple of 2 pi), ``relative`` (the unwrapped phase minus its least-squares
        plane: proportional to height for small heights, scale and sign unknown without a
        calibration), ``phase_sigma``; ``modulation`` and ``texture`` (grey levels), ``mask``,
        ``labels`` (region per pixel, 1 the largest) and ``stats``.

    Raises
    ------
    InputError
        ``frames`` not an (N >= 3, H, W) array of finite real numbers (ShapeError), an option unknown
        or out of its range (as the command's flags), or unreadable files.
    NothingFoundError
        No region of the image has usable fringes.

    Examples
    --------
    >>> import numpy as np, fusedge
    >>> yy, xx = np.mgrid[0:120, 0:160]
    >>> phi = 2 * np.pi * xx / 16 + 6.0 * np.exp(-((xx - 80.0) ** 2 + (yy - 60.0) ** 2) / 1800.0)  # rad: a dome
    >>> rng = np.random.default_rng(0)
    >>> frames = np.stack([120 + 80 * np.cos(phi - 2 * np.pi * k / 4) + rng.normal(0, 1, phi.shape)
    ...                    for k in range(4)]).round().clip(0, 255).astype(np.uint8)
    >>> rel = fusedge.reconstruct_fringe_relative(frames, saturation_level=255)
    >>> float(rel.mask.mean()) > 0.99, rel.stats["n_regions"]
    (True, 1)
    >>> A = np.column_stack([np.ones(phi.size), xx.ravel(), yy.ravel()])
    >>> truth = phi.ravel() - A @ np.linalg.lstsq(A, phi.ravel(), rcond=None)[0]  # the phase minus its plane
    >>> err = rel.relative.ravel() - truth
    >>> float(np.sqrt(np.nanmean((err - np.nanmean(err)) ** 2))) < 0.02           # rad; the noise: 0.009
    True
    """
    from fusedge.reconstruct.fringe.pipeline import load_relative_frames
    from fusedge.reconstruct.fringe.pipeline import reconstruct_fringe_relative as stage

    _fringe_options(options, ("gamma", "saturation_level", "min_modulation", "max_curvature_rad", "edge_px",
                              "min_region_px"))
    if frames is None:
        if frames_dir is None or pattern is None:
            raise InputError("give `frames`, or `frames_dir` and `pattern`")
        frames, sat, _ = load_relative_frames(frames_dir, pattern)
        options.setdefault("saturation_level", sat)
        _on_files_scale(options, frames.dtype)
        return stage(_fringe_frames(frames, frames_dir), **options)
    return stage(_fringe_frames(frames), **options)


def _real_frames(frames, name: str) -> np.ndarray:
    """``frames`` as an array of real grey levels, else ShapeError naming ``name`` (a ragged nesting
    of lists; complex, boolean or text values)."""
    try:
        st = np.asarray(frames)
    except ValueError:  # (a ragged nesting of lists)
        raise ShapeError("must be an (N, H, W) array of frames, got a ragged nesting of sequences", name) from None
    if st.dtype.kind not in "iuf":
        raise ShapeError(f"must be real grey levels, got dtype {st.dtype}", name)
    return st


def _fringe_frames(frames, name="frames") -> np.ndarray:
    """``frames`` as an (N >= 3, H, W) array of finite real grey levels, else ShapeError naming the
    argument or the frames' folder (a ragged list, complex, boolean or text values, an empty image;
    NaN or inf: the stage would state a phase noise of 0 there, its rounding floor unseen)."""
    st = _real_frames(frames, name)
    if st.ndim != 3 or st.shape[0] < 3 or min(st.shape[1:]) < 1:
        raise ShapeError(f"must be an (N, H, W) stack of N >= 3 frames of one period, got shape {st.shape}", name)
    if st.dtype.kind == "f" and not np.isfinite(st).all():
        raise ShapeError(f"{int((~np.isfinite(st)).sum())} grey levels are not finite", name)
    return st


def read_capture(folder=None, **kw):
    """One capture (image, cloud, camera) read and cross-checked: see :func:`fusedge.io.capture.read_capture`."""
    from fusedge.io.capture import read_capture as reader

    return reader(folder, **kw)


def write_report(out_dir, result: dict | None = None) -> "os.PathLike":
    """Render ``out_dir/report.html`` for a result folder (measure, repeat, fuse, reconstruct: the kind is
    told from its ``result.json`` / ``repeat.json``, or from ``result`` when given) and write it
    atomically; returns its path. What ``fusedge report DIR`` and ``--report`` run
    (:func:`fusedge.report.html.write_report`).

    One self-contained file: images as base64, plots as inline SVG, the result JSON embedded.

    Raises
    ------
    InputError
        ``out_dir`` holds no result fusedge can report on (names the folder).

    Examples
    --------
    >>> import json, tempfile, fusedge
    >>> folder = tempfile.mkdtemp()
    >>> files = fusedge.sim.write_plate(fusedge.sim.plate(3, texture="plain", image_size=(800, 600)), folder + "/scene")
    >>> r = fusedge.measure_files(files["image"], files["cloud"], files["calib"], folder + "/out")
    >>> html = fusedge.write_report(folder + "/out")
    >>> html.name, html.parent.name
    ('report.html', 'out')
    >>> text = html.read_text()
    >>> f"{r['holes'][0]['diameter_mm']:.4f}" in text and "https://" not in text.split("<body")[0]
    True
    """
    from fusedge.report.html import write_report as writer

    return writer(out_dir, result)
