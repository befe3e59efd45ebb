"""Batch progress: a live bar on a terminal, plain lines otherwise (logs, CI)."""

from __future__ import annotations

import sys
import time


class Progress:
    """Counts finished parts and shows done / failed / remaining, the rate and the ETA.

    On a terminal (``stream.isatty()``) a :mod:`rich` progress bar; otherwise one line per failed
    part and a count line at most every ``every_s`` seconds (and at the end).
    """

    def __init__(self, total: int, *, skipped: int = 0, stream=None, live: bool | None = None, every_s: float = 5.0):
        self.stream = stream or sys.stderr
        self.total, self.skipped = total, skipped
        self.done = self.failed = 0
        self.t0 = time.perf_counter()
        self.every_s, self._last = every_s, 0.0
        self.live = self.stream.isatty() if live is None else live
        self._bar = None
        if self.live and total:
            from rich.console import Console
            from rich.progress import BarColumn, Progress as RichProgress, TextColumn, TimeRemainingColumn

            self._bar = RichProgress(TextColumn("batch"), BarColumn(),
                                     TextColumn("{task.completed}/{task.total} done, {task.fields[failed]} failed, "
                                                "{task.fields[left]} left, {task.fields[rate]}"),
                                     TextColumn("ETA"), TimeRemainingColumn(),
                                     console=Console(file=self.stream), transient=False)
            self._task = self._bar.add_task("batch", total=total, failed=0, left=total, rate="-")
            self._bar.start()

    def message(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def rate(self) -> float:
        dt = time.perf_counter() - self.t0
        return 60.0 * self.done / dt if dt > 0 else 0.0

    def _line(self) -> str:
        left = self.total - self.done
        r = self.rate()
        eta = f"{60.0 * left / r:.0f} s" if r > 0 and left else "-"
        return (f"batch: {self.done}/{self.total} done, {self.failed} failed, {left} left, "
                f"{r:.1f} parts/min, ETA {eta}")

    def update(self, batch: dict) -> None:
        """One part finished (its ``batch`` record)."""
        self.done += 1
        if batch["status"] == "error":
            self.failed += 1
            e = batch["error"]
            self.message(f"batch: {batch['part_id']}: {e['kind']}: {e['message']}")
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, failed=self.failed, left=self.total - self.done,
                             rate=f"{self.rate():.1f} parts/min")
            return
        now = time.perf_counter()
        if now - self._last >= self.every_s or self.done == self.total:
            self._last = now
            self.message(self._line())

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
