"""Point-pair CSV files: header ``x,y,x_prime,y_prime`` (2-D) or ``x,y,z,x_prime,y_prime,z_prime`` (3-D)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from fusedge.errors import InputError

_HEADERS = {2: ["x", "y", "x_prime", "y_prime"], 3: ["x", "y", "z", "x_prime", "y_prime", "z_prime"]}


def read_point_pairs(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a point-pair CSV; returns ``src`` (N, d) and ``dst`` (N, d) float64."""
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", p)
    if p.is_dir():
        raise InputError("is a directory, expected a CSV file", p)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not a text CSV file", p) from None
    rows = [r for r in csv.reader(text.splitlines()) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError("empty file: expected a header x,y,x_prime,y_prime and rows", p)
    header = [h.strip().lower() for h in rows[0]]
    dim = next((d for d, h in _HEADERS.items() if header == h), None)
    if dim is None:
        raise InputError(f"header must be {','.join(_HEADERS[2])} (or the 3-D form), got {','.join(header)}", p)
    data = []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != 2 * dim:
            raise InputError(f"line {i}: expected {2 * dim} values, got {len(r)}", p)
        try:
            vals = [float(v) for v in r]
        except ValueError:
            raise InputError(f"line {i}: not a number in {','.join(r)}", p) from None
        if not all(np.isfinite(vals)):
            raise InputError(f"line {i}: NaN or infinite value", p)
        data.append(vals)
    if not data:
        raise InputError("no point pairs after the header", p)
    a = np.asarray(data, dtype=np.float64)
    return a[:, :dim], a[:, dim:]
