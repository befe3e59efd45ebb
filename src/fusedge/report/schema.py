"""The one shape of every result dict: ``schema_version`` first, unit-suffixed keys, one timing convention.

Timing convention: ``timing_ms`` is a flat dict ``{stage: milliseconds, ..., "total": ms}`` with
wall-clock times (``time.perf_counter``) of the stages in the order they ran; ``total`` covers the
whole job (reading the inputs included) and is the last key.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

SCHEMA_VERSION = 1


def result_dict(body: dict, *, timing_ms: dict | None = None) -> dict:
    """``{"schema_version": 1, **body}`` (``body``'s own ``schema_version`` wins), with ``timing_ms`` last."""
    out = {"schema_version": body.get("schema_version", SCHEMA_VERSION)}
    out.update((k, v) for k, v in body.items() if k != "schema_version")
    if timing_ms is not None:
        out["timing_ms"] = dict(timing_ms)
    return out


class Timer:
    """Stage timings in the one convention: ``with t.stage("read"): ...``, then ``t.ms()``."""

    def __init__(self):
        self._t0 = time.perf_counter()
        self._ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        tic = time.perf_counter()
        try:
            yield
        finally:
            self._ms[name] = self._ms.get(name, 0.0) + 1e3 * (time.perf_counter() - tic)

    def add(self, name: str, ms: float) -> None:
        self._ms[name] = self._ms.get(name, 0.0) + float(ms)

    def ms(self) -> dict:
        """The stages so far and ``total`` (since the timer was made)."""
        return {**self._ms, "total": 1e3 * (time.perf_counter() - self._t0)}
