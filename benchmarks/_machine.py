"""One line describing the machine a benchmark ran on (shared by the benchmark scripts)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_line() -> str:
    """CPU model, logical CPUs, load average, OS, Python and numpy versions."""
    try:
        load = f"{os.getloadavg()[0]:.1f}"
    except OSError:
        load = "n/a"
    return (f"{cpu_model()}, {os.cpu_count()} logical CPUs, load avg {load}, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}, numpy {np.__version__}")
