"""The one shape of every result dict: ``schema_version`` first, unit-suffixed keys, one timing convention.

Timing convention: ``timing_ms`` is a flat dict ``{stage: milliseconds, ..., "total": ms}`` of
wall-clock times (``time.perf_counter``) of the stages in the order they ran; ``total`` covers the
job from reading its inputs to the result; the writing of files after it (``overlay``, ``write``)
follows ``total``.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

from fusedge.types import SCHEMA_VERSION

__all__ = ["SCHEMA_VERSION", "Timer", "timing_ms"]


def timing_ms(stages_s: dict) -> dict:
    """``{stage: ms}`` from stage times in seconds (a ``_s`` suffix on a key is dropped), order kept."""
    return {k.removesuffix("_s"): 1e3 * float(v) for k, v in stages_s.items()}


class Timer:
    """Stage timings in the one convention: ``with t.stage("read"): ...``; ``t.ms()`` adds ``total``."""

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

    def add_ms(self, stages_ms: dict) -> None:
        for k, v in stages_ms.items():
            self._ms[k] = self._ms.get(k, 0.0) + float(v)

    def ms(self) -> dict:
        """The stages so far and ``total`` (since the timer was made)."""
        return {**self._ms, "total": 1e3 * (time.perf_counter() - self._t0)}
