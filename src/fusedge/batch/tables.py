"""The batch's tidy table (one row per part x characteristic), as ``results.csv`` and ``results.parquet``.

The rows and the CSV are those of :mod:`fusedge.report.exports` (:data:`CSV_COLUMNS`), built from the
parts' ``result.json`` records in manifest order:

- a measured part: :func:`~fusedge.report.exports.csv_rows` (with a recipe, its characteristics
  judged pass / fail / doubtful / error; without one, each hole's diameter and each hole-to-line
  distance, status ``measured``);
- a fuse part: its ICP residual (``icp_rms``, px), status ``measured``;
- a part that errored: :func:`~fusedge.report.exports.error_rows`, one row per recipe characteristic
  (one ``*`` row without a recipe), ``error`` = "<kind>: <message>".

``timestamp_utc`` is the capture time (the image file's modification time), so the table of a
batch does not depend on when, or on how many workers, it ran.
"""

from __future__ import annotations

from pathlib import Path

from fusedge.report.exports import CSV_COLUMNS, csv_rows, error_rows, write_results_csv

__all__ = ["CSV_COLUMNS", "part_rows", "write_tables"]

_FLOATS = ("nominal", "lower_tol", "upper_tol", "measured", "deviation", "uncertainty")


def part_rows(rec: dict, recipe=None) -> list[dict]:
    """The tidy rows of one part's ``result.json`` record (``recipe``: the batch's Recipe, for error rows)."""
    b = rec["batch"]
    ts = b.get("captured_utc") or ""
    if b["status"] == "error":
        return error_rows(f"{b['error']['kind']}: {b['error']['message']}", part_id=b["part_id"], timestamp_utc=ts,
                          recipe=recipe)
    if b["kind"] == "fuse":
        (row,) = error_rows("", part_id=b["part_id"], timestamp_utc=ts)  # the columns, then the values
        row.update(char_id="icp_rms", char_name="ICP residual", char_type="alignment", unit="px",
                   measured=rec["icp"]["rms_px"], status="measured", mode=rec.get("path", ""))
        return [row]
    return csv_rows({k: v for k, v in rec.items() if k != "batch"}, part_id=b["part_id"], timestamp_utc=ts)


def write_tables(out_dir, rows: list[dict]) -> list[Path]:
    """Write ``results.csv`` and ``results.parquet`` (typed columns: float64 with nulls, int64, string)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fusedge.io import atomic_path

    out = Path(out_dir)
    paths = [write_results_csv(out / "results.csv", rows)]
    types = {c: pa.float64() if c in _FLOATS else pa.int64() if c == "repeat_index" else pa.string()
             for c in CSV_COLUMNS}
    table = pa.table({c: pa.array([r[c] for r in rows], type=types[c]) for c in CSV_COLUMNS})
    with atomic_path(out / "results.parquet") as tmp:
        pq.write_table(table, tmp)
    paths.append(out / "results.parquet")
    return paths
