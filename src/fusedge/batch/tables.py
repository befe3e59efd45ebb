"""The batch's tidy table (one row per part x characteristic), as ``results.csv`` and ``results.parquet``.

The rows and the CSV are those of :mod:`fusedge.report.exports` (:data:`CSV_COLUMNS`), built from the
parts' ``result.json`` records in manifest order:

- a measured part: :func:`~fusedge.report.exports.csv_rows` (with a recipe, its characteristics
  judged pass / fail / doubtful / error; without one, each hole's diameter and each hole-to-line
  distance, status ``measured``);
- a fuse part: its ICP residual (``icp_rms``, px), status ``measured``;
- a reconstruct part: its coverage and noise (fringe: ``valid_fraction``, ``depth_sigma_median`` mm;
  laser: ``max_height`` mm and, with several views, the worst ``registration_rms`` mm), status ``measured``;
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
        return [_row(b["part_id"], ts, "icp_rms", "ICP residual", "alignment", "px", rec["icp"]["rms_px"],
                     rec.get("path", ""))]
    if b["kind"] == "reconstruct-fringe":
        st = rec["stats"]
        return [_row(b["part_id"], ts, "valid_fraction", "pixels with a depth", "coverage", "1",
                     st["valid_fraction"], "fringe"),
                _row(b["part_id"], ts, "depth_sigma_median", "median depth noise", "noise", "mm",
                     st.get("depth_sigma_median_mm"), "fringe")]
    if b["kind"] == "reconstruct-laser":
        rows = [_row(b["part_id"], ts, "max_height", "highest point above the platform", "height", "mm",
                     rec["height_map"]["max_height_mm"], "laser")]
        rms = [v["registration_rms_mm"] for v in rec["views"] if v.get("registration_rms_mm") is not None]
        if rms:
            rows.append(_row(b["part_id"], ts, "registration_rms", "worst view's registration residual",
                             "registration", "mm", max(rms), "laser"))
        return rows
    return csv_rows({k: v for k, v in rec.items() if k != "batch"}, part_id=b["part_id"], timestamp_utc=ts)


def _row(part_id, ts, char_id, name, char_type, unit, measured, mode) -> dict:
    (row,) = error_rows("", part_id=part_id, timestamp_utc=ts)  # the columns, then the values
    row.update(char_id=char_id, char_name=name, char_type=char_type, unit=unit, status="measured",
               measured=None if measured is None else float(measured), mode=mode)
    return row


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
