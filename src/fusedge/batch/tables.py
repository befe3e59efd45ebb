"""The batch's tidy table (one row per part x characteristic), as ``results.csv`` and ``results.parquet``.

The columns are those of the project's ``results.csv`` (:data:`CSV_COLUMNS`). Rows come from the
parts' ``result.json`` records, in manifest order, characteristics in recipe order:

- a measured part with a recipe: one row per recipe hole (``char_type`` diameter) and critical
  dimension (distance); ``status`` pass / fail, or ``error`` with ``error`` "not found";
- without a recipe: each measured hole's diameter (``H0``, ``H1``...) and each hole-to-line
  distance (``CD0``...), ``status`` measured, no limits;
- a fuse part: its ICP residual (``icp_rms``, px), ``status`` measured;
- a part that errored: one row per recipe characteristic (one ``*`` row without a recipe),
  ``status`` error, ``error`` "<kind>: <message>".

``timestamp_utc`` is the capture time (the image file's modification time), so the table of a
batch does not depend on when or on how many workers it ran.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

__all__ = ["CSV_COLUMNS", "part_rows", "csv_text", "write_tables"]

CSV_COLUMNS = ("part_id", "part_number", "recipe_hash", "timestamp_utc", "repeat_index", "char_id", "char_name",
               "char_type", "unit", "nominal", "lower_tol", "upper_tol", "measured", "deviation", "status",
               "uncertainty", "quality", "mode", "error", "software_version")
_FLOATS = ("nominal", "lower_tol", "upper_tol", "measured", "deviation", "uncertainty")


def _row(b: dict, **kw) -> dict:
    row = {"part_id": b["part_id"], "part_number": "", "recipe_hash": b.get("recipe_sha256") or "",
           "timestamp_utc": b.get("captured_utc") or "", "repeat_index": 0, "char_id": "*", "char_name": "",
           "char_type": "", "unit": "mm", "nominal": None, "lower_tol": None, "upper_tol": None, "measured": None,
           "deviation": None, "status": "error", "uncertainty": None, "quality": "", "mode": "", "error": "",
           "software_version": b.get("software_version", "")}
    row.update(kw)
    return row


def _recipe_rows(b: dict, recipe) -> list[dict]:
    """The rows of a part that has no measured result: one per recipe characteristic."""
    if recipe is None:
        return [_row(b, error=f"{b['error']['kind']}: {b['error']['message']}")]
    err = f"{b['error']['kind']}: {b['error']['message']}"
    rows = [_row(b, char_id=h["name"], char_name=f"{h['name']} diameter", char_type="diameter",
                 nominal=h["diameter_mm"], lower_tol=-h["tolerance_mm"], upper_tol=h["tolerance_mm"], error=err)
            for h in recipe.holes]
    rows += [_row(b, char_id=c["name"], char_name=f"{c['name']} distance", char_type="distance",
                  nominal=c["distance_mm"], lower_tol=-c["tolerance_mm"], upper_tol=c["tolerance_mm"], error=err)
             for c in recipe.cds]
    return rows


def _measure_rows(rec: dict, b: dict) -> list[dict]:
    holes, cds, mode = rec.get("holes", []), rec.get("critical_dimensions", []), rec.get("mode", "")
    if "recipe" not in rec:
        rows = [_row(b, char_id=f"H{i}", char_name=f"H{i} diameter", char_type="diameter", measured=h["diameter_mm"],
                     status="measured", uncertainty=h.get("sigma_diameter_mm"), mode=mode) for i, h in enumerate(holes)]
        rows += [_row(b, char_id=f"CD{k}", char_name=f"CD H{cd['hole']}-L{cd['line']}", char_type="distance",
                      measured=cd["distance_mm"], status="measured", uncertainty=cd.get("sigma_mm"), mode=mode)
                 for k, cd in enumerate(cds)]
        return rows
    rows = []
    for h in rec["recipe"]["holes"]:
        m, found = h.get("measured_hole"), h["diameter_mm_measured"] is not None
        rows.append(_row(b, char_id=h["name"], char_name=f"{h['name']} diameter", char_type="diameter",
                         nominal=h["diameter_mm"], lower_tol=-h["tolerance_mm"], upper_tol=h["tolerance_mm"],
                         measured=h["diameter_mm_measured"], deviation=h["error_mm"],
                         status=("pass" if h["pass"] else "fail") if found else "error",
                         uncertainty=holes[m].get("sigma_diameter_mm") if found else None, mode=mode,
                         error="" if found else h.get("reason", "not found")))
    measured_hole = {h["name"]: h.get("measured_hole") for h in rec["recipe"]["holes"]}
    for c in rec["recipe"]["critical_dimensions"]:
        found = c["distance_mm_measured"] is not None
        hi = measured_hole.get(c["hole"]) if isinstance(c["hole"], str) else int(c["hole"])
        sig = next((cd.get("sigma_mm") for cd in cds if cd["hole"] == hi and cd["line"] == c["line"]), None)
        rows.append(_row(b, char_id=c["name"], char_name=f"{c['name']} distance", char_type="distance",
                         nominal=c["distance_mm"], lower_tol=-c["tolerance_mm"], upper_tol=c["tolerance_mm"],
                         measured=c["distance_mm_measured"], deviation=c["error_mm"],
                         status=("pass" if c["pass"] else "fail") if found else "error", uncertainty=sig,
                         mode=mode, error="" if found else c.get("reason", "not found")))
    return rows


def part_rows(rec: dict, recipe=None) -> list[dict]:
    """The tidy rows of one part's ``result.json`` record (``recipe``: the batch's Recipe, for error rows)."""
    b = rec["batch"]
    if b["status"] == "error":
        return _recipe_rows(b, recipe)
    if b["kind"] == "fuse":
        return [_row(b, char_id="icp_rms", char_name="ICP residual", char_type="alignment", unit="px",
                     measured=rec["icp"]["rms_px"], status="measured", mode=rec.get("path", ""))]
    return _measure_rows(rec, b)


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return format(v, ".10g")
    return str(v)


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in CSV_COLUMNS])
    return buf.getvalue()


def write_tables(out_dir, rows: list[dict]) -> list[Path]:
    """Write ``results.csv`` and ``results.parquet`` (typed columns: float64 with nulls, int64, string)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fusedge.io import atomic_path, write_text_atomic

    out = Path(out_dir)
    paths = [write_text_atomic(out / "results.csv", csv_text(rows))]
    types = {c: pa.float64() if c in _FLOATS else pa.int64() if c == "repeat_index" else pa.string()
             for c in CSV_COLUMNS}
    table = pa.table({c: pa.array([r[c] for r in rows], type=types[c]) for c in CSV_COLUMNS})
    with atomic_path(out / "results.parquet") as tmp:
        pq.write_table(table, tmp)
    paths.append(out / "results.parquet")
    return paths
