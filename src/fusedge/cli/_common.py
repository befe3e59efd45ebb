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
    "cloud_scale": "--cloud-scale", "scale_to_mm": "--cloud-scale", "runs": "--runs", "texture": "--texture",
    "sim": "--sim", "manifest": "--manifest", "mode": "--mode", "edges3d": "--edges3d", "out_dir": "--out",
    "range_image": "--range", "cloud": "--cloud", "calib": "--calib", "intensity": "--intensity",
    "depth_scale": "--depth-scale", "unwrap": "--unwrap", "max_order_residual": "--max-order-residual",
    "min_modulation": "--min-modulation", "edge_px": "--edge-px", "stripe_method": "--stripe",
    "icp_method": "--icp", "pitch_mm": "--pitch", "platform_threshold_mm": "--platform-threshold",
    "workers": "--workers", "model": "--model", "method": "--method", "rigid_method": "--rigid-method",
    "range_px_mm": "--range-px-mm", "mm_per_px": "--mm-per-px", "noise_gl": "--noise-gl",
    "blur_sigma_px": "--blur", "place_deg": "--place-deg", "place_mm": "--place-mm",
    "range_format": "--range-format", "range_file": "--range-file", "range_scale": "--range-scale",
}


def option_words(message: str, path: str | None) -> str:
    """``message`` of an InputError (``path``: a file or an argument name) in the CLI's words."""
    import re

    def sub(m):
        name, value = m.group(1), m.group(3)
        if name not in FLAGS:  # a file's key (`diameter_mm`), not an argument
            return m.group(0)
        return FLAGS[name] if value is None else f"{FLAGS[name]} {value}"

    message = re.sub(r"`([A-Za-z_][A-Za-z0-9_]*)(=([^`]*))?`", sub, message)
    if path in FLAGS:
        return f"{FLAGS[path]}: {message}"
    return f"{path}: {message}" if path else message


def emit(result: dict, as_json: bool, human: Callable[[dict], str] | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or as the human text ``human(result)``."""
    if as_json or human is None:
        from fusedge.io._atomic import _jsonable as to_jsonable

        sys.stdout.write(json.dumps(to_jsonable(result), indent=2) + "\n")
    else:
        sys.stdout.write(human(result).rstrip("\n") + "\n")
