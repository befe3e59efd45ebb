"""Inspection recipes (TOML): expected features with nominal sizes and tolerances, and settings.

```toml
[settings]                 # optional: any MeasureConfig field, e.g.
mode = "fused"
edges3d = "step"

[[holes]]                  # matched to measured holes by nearest nominal diameter (one-to-one)
name = "H1"
diameter_mm = 2.5
tolerance_mm = 0.02        # |measured - nominal| <= tolerance -> pass

[[critical_dimensions]]
name = "CD1"
hole = "H1"                # a hole name (or a 0-based measured-hole index)
line = 0                   # a measured-line index (default 0)
distance_mm = 12.6
tolerance_mm = 0.05
```
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from fusedge.errors import InputError


@dataclass(frozen=True)
class Recipe:
    holes: tuple          # dicts: name, diameter_mm, tolerance_mm
    cds: tuple            # dicts: name, hole, line, distance_mm, tolerance_mm
    settings: dict
    path: str = ""


def _num(d, key, where, path):
    v = d.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v):
        raise InputError(f"{where}: `{key}` must be a number, got {v!r}", path)
    return float(v)


def read_recipe(path: str | os.PathLike) -> Recipe:
    p = Path(path)
    if not p.exists():
        raise InputError("recipe not found", p)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"invalid TOML: {e}", p) from None
    holes = []
    for i, h in enumerate(data.get("holes", [])):
        where = f"holes[{i}]"
        holes.append({"name": str(h.get("name", f"H{i}")), "diameter_mm": _num(h, "diameter_mm", where, p),
                      "tolerance_mm": _num(h, "tolerance_mm", where, p)})
    cds = []
    for i, c in enumerate(data.get("critical_dimensions", [])):
        where = f"critical_dimensions[{i}]"
        if "hole" not in c:
            raise InputError(f"{where}: `hole` is required", p)
        cds.append({"name": str(c.get("name", f"CD{i}")), "hole": c["hole"], "line": int(c.get("line", 0)),
                    "distance_mm": _num(c, "distance_mm", where, p), "tolerance_mm": _num(c, "tolerance_mm", where, p)})
    names = [h["name"] for h in holes]
    for c in cds:
        if isinstance(c["hole"], str) and c["hole"] not in names:
            raise InputError(f"critical dimension {c['name']!r} names unknown hole {c['hole']!r}", p)
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise InputError("[settings] must be a table", p)
    if not holes and not cds:
        raise InputError("recipe names no [[holes]] and no [[critical_dimensions]]", p)
    return Recipe(tuple(holes), tuple(cds), dict(settings), str(p))


def evaluate_recipe(recipe: Recipe, result: dict) -> dict:
    """Add pass/fail per expected feature. Returns ``{"holes": [...], "critical_dimensions": [...], "pass": bool}``."""
    measured = result["holes"]
    assign = {}
    if recipe.holes and measured:
        cost = np.array([[abs(m["diameter_mm"] - h["diameter_mm"]) for m in measured] for h in recipe.holes])
        ri, mi = linear_sum_assignment(cost)
        assign = {int(a): int(b) for a, b in zip(ri, mi)}
    out_h = []
    for k, h in enumerate(recipe.holes):
        m = assign.get(k)
        if m is None:
            out_h.append({**h, "measured_hole": None, "diameter_mm_measured": None, "error_mm": None, "pass": False,
                          "reason": "not found"})
            continue
        d = measured[m]["diameter_mm"]
        err = d - h["diameter_mm"]
        out_h.append({**h, "measured_hole": m, "diameter_mm_measured": d, "error_mm": err,
                      "pass": bool(abs(err) <= h["tolerance_mm"])})
    name_to_measured = {h["name"]: assign.get(k) for k, h in enumerate(recipe.holes)}
    out_c = []
    for c in recipe.cds:
        hi = name_to_measured.get(c["hole"]) if isinstance(c["hole"], str) else int(c["hole"])
        match = [cd for cd in result["critical_dimensions"] if cd["hole"] == hi and cd["line"] == c["line"]]
        if hi is None or not match:
            out_c.append({**c, "distance_mm_measured": None, "error_mm": None, "pass": False, "reason": "not found"})
            continue
        v = match[0]["distance_mm"]
        err = v - c["distance_mm"]
        out_c.append({**c, "distance_mm_measured": v, "error_mm": err, "pass": bool(abs(err) <= c["tolerance_mm"])})
    ok = all(x["pass"] for x in out_h) and all(x["pass"] for x in out_c)
    return {"holes": out_h, "critical_dimensions": out_c, "pass": ok}
