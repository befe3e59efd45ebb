"""Shared CLI helpers: output rendering and error conventions."""

from __future__ import annotations

import json
import sys
from typing import Any, Callable

import numpy as np
import typer

JSON_OPTION = typer.Option(False, "--json", help="Print the result as JSON instead of human text.")


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays (recursively) to plain Python for json.dumps."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def emit(result: dict, as_json: bool, human: Callable[[dict], str] | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or as the human text ``human(result)``."""
    if as_json or human is None:
        sys.stdout.write(json.dumps(to_jsonable(result), indent=2) + "\n")
    else:
        sys.stdout.write(human(result).rstrip("\n") + "\n")
