"""Shared CLI helpers: output rendering and error conventions."""

from __future__ import annotations

import json
import sys
from typing import Any, Callable

import typer

from fusedge.io._atomic import _jsonable as to_jsonable

JSON_OPTION = typer.Option(False, "--json", help="Print the result as JSON instead of human text.")


def emit(result: dict, as_json: bool, human: Callable[[dict], str] | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or as the human text ``human(result)``."""
    if as_json or human is None:
        sys.stdout.write(json.dumps(to_jsonable(result), indent=2) + "\n")
    else:
        sys.stdout.write(human(result).rstrip("\n") + "\n")
