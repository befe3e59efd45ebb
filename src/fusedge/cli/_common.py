"""Shared CLI helpers: output rendering and error conventions.

Imports nothing heavy at module level (``fusedge --help`` must answer fast): numpy and the jobs are
imported inside the command bodies.
"""

from __future__ import annotations

import json
import sys
from typing import Callable

import typer

JSON_OPTION = typer.Option(False, "--json", help="Print the result as JSON instead of human text.")
CLOUD_SCALE_OPTION = typer.Option(1.0, "--cloud-scale", help="mm per cloud unit (1000 for a cloud in metres).")

#: Python argument name -> the option that sets it. The library names an argument in backticks
#: (``cloud_scale` must be > 0``, ``use `cloud_scale=1000```) or as the ``path`` of an InputError;
#: :func:`option_words` shows it as the option a CLI user typed.
FLAGS: dict[str, str] = {
    "cloud_scale": "--cloud-scale", "scale_to_mm": "--cloud-scale", "cloud_z": "--cloud-z", "runs": "--runs", "texture": "--texture",
    "sim": "--sim", "manifest": "--manifest", "mode": "--mode", "edges3d": "--edges3d", "point_quality": "--point-quality", "out_dir": "--out",
    "range_image": "--range", "cloud": "--cloud", "calib": "--calib", "intensity": "--intensity",
    "depth_scale": "--depth-scale", "unwrap": "--unwrap", "max_order_residual": "--max-order-residual",
    "min_modulation": "--min-modulation", "edge_px": "--edge-px", "stripe_method": "--stripe",
    "icp_method": "--icp", "pitch_mm": "--pitch", "platform_threshold_mm": "--platform-threshold",
    "workers": "--workers", "model": "--model", "method": "--method", "rigid_method": "--rigid-method",
    "range_px_mm": "--range-px-mm", "mm_per_px": "--mm-per-px", "noise_gl": "--noise-gl",
    "blur_sigma_px": "--blur", "place_deg": "--place-deg", "place_mm": "--place-mm",
    "seed": "--seed", "noise_seed": "--noise-seed", "image_size": "--image-size", "background_level":
    "--background-level", "phase_noise_mm": "--phase-noise-mm", "table_albedo": "--table-albedo",
    "gamma": "--gamma", "steps": "--steps", "periods_px": "--periods", "n_views": "--views",
    "n_frames": "--frames", "n_parts": "--parts", "n_poses": "--poses", "threshold": "--threshold", "min_step_mm": "--min-step-mm",
    "label_tol_px": "--label-tol-px", "icp_model": "--icp-model", "icp_metric": "--icp-metric",
    "correspondence": "--correspondence", "force_fallback": "--fallback", "range_is_height": "--height",
    "out": "--out", "report_dir": "--report-dir", "background": "--background", "side_face": "--side-face",
    "range_format": "--range-format", "range_file": "--range-file", "range_scale": "--range-scale",
    "ramp_levels": "--ramp", "max_registration_rms_mm": "--max-registration-rms",
    "max_rotation_error_deg": "--max-rotation-error", "max_translation_error_mm": "--max-translation-error", "n_radial": "--radial",
    "n_bootstrap": "--bootstrap", "memory_limit": "--memory-limit", "joint_fit": "--joint-fit",
}
#: Where a command sets an argument with another option than FLAGS says.
COMMAND_FLAGS: dict[tuple, dict[str, str]] = {
    ("sim", "laser"): {"image_size": "--width/--height"},
}
_GROUPS = ("sim", "reconstruct", "calibrate", "calibration")


def command_of(argv) -> tuple:
    """The command words of ``argv`` (``("sim", "laser")``)."""
    words: list[str] = []
    for a in argv or ():
        if a.startswith("-"):
            break
        words.append(a)
        if a not in _GROUPS:
            break
    return tuple(words)


def option_words(message: str, path: str | None, command: tuple = ()) -> str:
    """``message`` of an InputError (``path``: a file or an argument name) in the CLI's words
    (``command``: the command words, for the options it names its own way)."""
    import re

    flags = {**FLAGS, **COMMAND_FLAGS.get(tuple(command), {})}

    def sub(m):
        name, value = m.group(1), m.group(3)
        if name not in flags:  # a file's key (`diameter_mm`), not an argument
            return m.group(0)
        return flags[name] if value is None else f"{flags[name]} {value}"

    message = re.sub(r"`([A-Za-z_][A-Za-z0-9_]*)(=([^`]*))?`", sub, message)
    if path in flags:
        return f"{flags[path]}: {message}"
    return f"{path}: {message}" if path else message


def emit(result: dict, as_json: bool, human: Callable[[dict], str] | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or as the human text ``human(result)``."""
    if as_json or human is None:
        from fusedge.io._atomic import _jsonable as to_jsonable

        sys.stdout.write(json.dumps(to_jsonable(result), indent=2) + "\n")
    else:
        sys.stdout.write(human(result).rstrip("\n") + "\n")
