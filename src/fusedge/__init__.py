"""fusedge: fuse 3-D data with 2-D intensity images for reconstruction, edge fusion and
critical-dimension measurement in automated optical inspection.

The public API (see :mod:`fusedge.api`), loaded lazily so that ``import fusedge`` stays cheap
(no numpy until a function is used)::

    fusedge.measure(image, cloud, camera, ...) -> Measurement
    fusedge.measure_files(image_path, cloud_path, calib_path, out_dir=None, ...) -> dict
    fusedge.fuse(range_mm, intensity, ...) -> FusionResult
    fusedge.reconstruct_laser(frames, calib, ...) -> LaserReconstruction
    fusedge.reconstruct_fringe(stacks, calib, ...) -> FringeReconstruction
    fusedge.reconstruct_fringe_relative(frames, ...) -> RelativeFringe (one period, no calibration)
    fusedge.read_capture(folder) -> Capture
    fusedge.sim.plate(seed, ...) -> PlateScene
    fusedge.write_report(out_dir) -> Path of out_dir/report.html

Stages (a stage never imports a later one)::

    errors, types, geometry  ->  io, sim  ->  reconstruct  ->  edges2d / edges3d
        ->  fuse  ->  measure  ->  report  ->  jobs  ->  api, batch  ->  cli
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> "module:attribute" (or "module" for a subpackage)
_LAZY = {
    "measure": "fusedge.measure",              # the package, callable as fusedge.api.measure
    "fuse": "fusedge.fuse",                    # the package, callable as fusedge.api.fuse
    "sim": "fusedge.sim",
    "measure_files": "fusedge.api:measure_files",
    "reconstruct_laser": "fusedge.api:reconstruct_laser",
    "reconstruct_fringe": "fusedge.api:reconstruct_fringe",
    "reconstruct_fringe_relative": "fusedge.api:reconstruct_fringe_relative",
    "read_capture": "fusedge.api:read_capture",
    "write_report": "fusedge.api:write_report",
    "MeasureConfig": "fusedge.measure.config:MeasureConfig",
    "FusionOptions": "fusedge.fuse.pipeline:FusionOptions",
    "Camera": "fusedge.geometry.camera:Camera",
    "PointCloud": "fusedge.types:PointCloud",
    "InputError": "fusedge.errors:InputError",
    "NothingFoundError": "fusedge.errors:NothingFoundError",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    target = _LAZY.get(name)
    if target is None:
        raise AttributeError(f"module 'fusedge' has no attribute {name!r}")
    mod, _, attr = target.partition(":")
    value = importlib.import_module(mod)
    if attr:
        value = getattr(value, attr)
        globals()[name] = value   # a subpackage is set by the import system itself
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
