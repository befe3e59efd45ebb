"""Tidy exports of measured characteristics: ``results.csv`` and the Q-DAS AQDEF ``results.dfq``.

One row per part x characteristic x repeat (see :data:`CSV_COLUMNS`). With a recipe the rows are its
characteristics; without one, the measured hole diameters and hole-to-line distances (no limits,
status ``measured``). Lengths are in mm; ``lower_tol``/``upper_tol`` are the recipe's signed deviations.
"""

from __future__ import annotations

import csv
import io
from datetime import datetime, timezone
from pathlib import Path

from fusedge.io import write_bytes_atomic, write_text_atomic

CSV_COLUMNS = ("part_id", "part_number", "recipe_hash", "timestamp_utc", "repeat_index", "char_id", "char_name",
               "char_type", "unit", "nominal", "lower_tol", "upper_tol", "measured", "deviation", "status",
               "uncertainty", "quality", "mode", "error", "software_version")


def _version() -> str:
    from fusedge import __version__

    return __version__


def utc_now() -> str:
    """The current time as ISO 8601 UTC with a ``Z`` (second resolution)."""
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def characteristics(result: dict) -> list[dict]:
    """The characteristics of a measure result as judged rows (see :func:`fusedge.measure.recipe.judge`).

    With ``result["recipe"]``: its holes, then its critical dimensions. Without: each measured hole's
    diameter (``H0``...) and each hole-to-line distance (``CD0``...), with no limits and status ``measured``
    (``doubtful`` when the feature's quality verdict says so).
    """
    if "recipe" in result:
        r = result["recipe"]
        return list(r["holes"]) + list(r["critical_dimensions"])
    from fusedge.measure.recipe import quality_verdict

    rows = []

    def row(cid, name, ctype, value, sigma, quality, **extra):
        status = "measured" if quality in (None, "ok") else "doubtful"
        rows.append({"id": cid, "name": name, "char_type": ctype, "nominal_mm": None, "lower_tol_mm": None,
                     "upper_tol_mm": None, "lsl_mm": None, "usl_mm": None, "reference_mm": None,
                     "measured_mm": value, "deviation_mm": None, "tol_used_pct": None, "side": None,
                     "uncertainty_mm": sigma, "quality": quality, "status": status, "pass": None,
                     "reason": None if status == "measured" else f"quality verdict {quality}", **extra})

    holes, lines = result.get("holes", []), result.get("lines", [])
    for i, h in enumerate(holes):
        row(f"H{i}", f"H{i} diameter", "diameter", h["diameter_mm"], _u(h, "u_diameter_mm", "sigma_diameter_mm"),
            quality_verdict(h),
            measured_hole=i)
    for k, cd in enumerate(result.get("critical_dimensions", [])):
        feats = [cd, holes[cd["hole"]] if cd["hole"] < len(holes) else None,
                 lines[cd["line"]] if cd["line"] < len(lines) else None]
        row(f"CD{k}", f"CD H{cd['hole']}-L{cd['line']}", "distance", cd["distance_mm"], _u(cd, "u_mm", "sigma_mm"),
            quality_verdict(*feats), hole=cd["hole"], line=cd["line"])
    return rows


def _u(feature: dict, key: str, legacy: str):
    """The combined standard uncertainty ``u_*``, else (older results, fuse) the fit's sigma."""
    v = feature.get(key)
    return feature.get(legacy) if v is None else v


def csv_rows(result: dict, *, part_id: str, timestamp_utc: str, repeat_index: int = 0) -> list[dict]:
    """The tidy rows (:data:`CSV_COLUMNS`) of one measure result."""
    rec = result.get("recipe", {})
    out = []
    for c in characteristics(result):
        out.append({"part_id": part_id, "part_number": rec.get("part_number", ""),
                    "recipe_hash": rec.get("sha256", ""), "timestamp_utc": timestamp_utc,
                    "repeat_index": repeat_index, "char_id": c["id"], "char_name": c["name"],
                    "char_type": c["char_type"], "unit": "mm", "nominal": c["nominal_mm"],
                    "lower_tol": c["lower_tol_mm"], "upper_tol": c["upper_tol_mm"], "measured": c["measured_mm"],
                    "deviation": c["deviation_mm"], "status": c["status"], "uncertainty": c["uncertainty_mm"],
                    "quality": c["quality"] or "", "mode": result.get("mode", ""),
                    "error": c["reason"] if c["status"] == "error" else "", "software_version": _version()})
    return out


def error_rows(error: str, *, part_id: str, timestamp_utc: str, repeat_index: int = 0, mode: str = "",
               recipe=None) -> list[dict]:
    """Rows for a capture that measured nothing: one per recipe characteristic (or one ``*`` row)."""
    chars = recipe.characteristics if recipe is not None else [None]
    return [{"part_id": part_id, "part_number": recipe.part_number if recipe else "",
             "recipe_hash": recipe.sha256 if recipe else "", "timestamp_utc": timestamp_utc,
             "repeat_index": repeat_index, "char_id": c.id if c else "*", "char_name": c.name if c else "",
             "char_type": c.char_type if c else "", "unit": "mm", "nominal": c.nominal_mm if c else None,
             "lower_tol": c.lower_tol_mm if c else None, "upper_tol": c.upper_tol_mm if c else None,
             "measured": None, "deviation": None, "status": "error", "uncertainty": None, "quality": "",
             "mode": mode, "error": error, "software_version": _version()} for c in chars]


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


def write_results_csv(path, rows: list[dict]) -> Path:
    """Write ``rows`` as ``results.csv`` (header :data:`CSV_COLUMNS`, empty cells for missing values)."""
    return write_text_atomic(path, csv_text(rows))


def _dfq_time(ts: str) -> str:
    t = datetime.fromisoformat(ts.replace("Z", "+00:00"))
    return t.strftime("%d.%m.%Y/%H:%M:%S")


def dfq_text(rows: list[dict], *, part_number: str = "", part_name: str = "") -> str:
    """Q-DAS AQDEF text of ``rows`` (one part; characteristics in order of first appearance).

    K0100 count; K1001/K1002 part number/title; per characteristic i: K2001/K2002 id/name, K2101 nominal,
    K2110/K2111 lower/upper limit (when toleranced), K2142 unit; then per repeat and characteristic
    K0001 value, K0002 attribute (0 valid, 255 not measured: the value is a placeholder), K0004 time
    ``DD.MM.YYYY/HH:MM:SS`` (UTC). CRLF line ends.
    """
    order: list[str] = []
    first: dict = {}
    for r in rows:
        if r["char_id"] not in first:
            order.append(r["char_id"])
            first[r["char_id"]] = r
    idx = {cid: i + 1 for i, cid in enumerate(order)}
    pn = part_number or next((r["part_number"] for r in rows if r["part_number"]), "") or \
        next((r["part_id"] for r in rows), "")
    lines = [f"K0100 {len(order)}", f"K1001/1 {pn}"]
    if part_name:
        lines.append(f"K1002/1 {part_name}")
    for cid in order:
        r, i = first[cid], idx[cid]
        lines += [f"K2001/{i} {cid}", f"K2002/{i} {r['char_name']}"]
        if r["nominal"] is not None:
            lines.append(f"K2101/{i} {_fmt(r['nominal'])}")
            lines.append(f"K2110/{i} {_fmt(r['nominal'] + r['lower_tol'])}")
            lines.append(f"K2111/{i} {_fmt(r['nominal'] + r['upper_tol'])}")
        lines.append(f"K2142/{i} {r['unit']}")
    for r in sorted(rows, key=lambda r: (r["repeat_index"], idx[r["char_id"]])):
        i = idx[r["char_id"]]
        ok = r["measured"] is not None
        lines += [f"K0001/{i} {_fmt(r['measured']) if ok else '0'}", f"K0002/{i} {0 if ok else 255}",
                  f"K0004/{i} {_dfq_time(r['timestamp_utc'])}"]
    return "\r\n".join(lines) + "\r\n"


def write_dfq(path, rows: list[dict], *, part_number: str = "", part_name: str = "") -> Path:
    """Write ``rows`` as a Q-DAS ``.dfq`` (Windows-1252, CRLF)."""
    text = dfq_text(rows, part_number=part_number, part_name=part_name)
    return write_bytes_atomic(path, text.encode("cp1252", errors="replace"))


def write_exports(out_dir, rows: list[dict], *, part_name: str = "") -> list[Path]:
    """Write ``results.csv`` and ``results.dfq`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    return [write_results_csv(out / "results.csv", rows), write_dfq(out / "results.dfq", rows, part_name=part_name)]


def write_measure_exports(out_dir, result: dict, *, part_id: str, timestamp_utc: str | None = None) -> list[Path]:
    """``results.csv`` and ``results.dfq`` of one measure result."""
    rows = csv_rows(result, part_id=part_id, timestamp_utc=timestamp_utc or utc_now())
    return write_exports(out_dir, rows, part_name=result.get("recipe", {}).get("part_name", ""))


def write_repeat_exports(out_dir, results: list[dict], *, recipe=None, part_id: str,
                         timestamp_utc: str | None = None) -> list[Path]:
    """``results.csv`` and ``results.dfq`` of repeated measure results of one part (repeat_index = run)."""
    from fusedge.measure.recipe import evaluate_recipe

    ts = timestamp_utc or utc_now()
    rows = []
    for k, r in enumerate(results):
        if recipe is not None:
            r = {**r, "recipe": evaluate_recipe(recipe, r)}
        rows += csv_rows(r, part_id=part_id, timestamp_utc=ts, repeat_index=k)
    return write_exports(out_dir, rows, part_name=recipe.part_name if recipe is not None else "")


def gauge_lines(gauge: dict | None) -> list[str]:
    """Summary-text lines of a type-1 gauge study (``repeat.json["gauge_study"]``)."""
    if not gauge:
        return []
    lines = [f"type-1 gauge study (K = {gauge['k_pct']:g} %, L = {gauge['l_sigma']:g} s; capable: Cg and Cgk >= 1.33):"]
    for g in gauge["characteristics"]:
        if g["cg"] is None:
            lines.append(f"  {g['id']:<10} Cg -  Cgk -  refused: {g['refused']}")
            continue
        sig = "significant" if g["bias_significant"] else "not significant"
        lines.append(f"  {g['id']:<10} Cg {g['cg']:.2f}  Cgk {g['cgk']:.2f}  "
                     f"{'CAPABLE' if g['capable'] else 'NOT CAPABLE'}  (T {1e3 * g['tolerance_mm']:.1f} um, "
                     f"s {1e3 * g['std_mm']:.3f} um, bias {1e3 * g['bias_mm']:+.3f} um vs {g['reference_source']}, "
                     f"p = {g['p_value']:.3f}: {sig}; n = {g['n']})")
    return lines


def recipe_lines(block: dict) -> list[str]:
    """Summary-text lines of a recipe evaluation (``result["recipe"]``)."""
    lines = []
    for c in list(block["holes"]) + list(block["critical_dimensions"]):
        lo, hi = c["lower_tol_mm"], c["upper_tol_mm"]
        tol = f"+- {hi}" if lo == -hi else f"{hi:+}/{lo:+}"
        m = c["reason"] if c["measured_mm"] is None else f"{c['measured_mm']:.4f} mm"
        d = "D " if c["char_type"] == "diameter" else ""
        u = c.get("expanded_uncertainty_mm")
        if u is not None and c["measured_mm"] is not None:
            m += f" (U = {1e3 * u:.2f} um, k = {c.get('k', 2):g})"
        word = {"doubtful": "FAIL (doubtful)", "indeterminate": "INDETERMINATE (not passed)"}.get(c["status"],
                                                                                                 c["status"].upper())
        why = f": {c['reason']}" if c["status"] in ("doubtful", "indeterminate") and c.get("reason") else ""
        lines.append(f"  recipe {c['id']}: {d}{c['nominal_mm']} {tol} mm -> {m} {word}{why}")
    rows = list(block["holes"]) + list(block["critical_dimensions"])
    n_ind = sum(c["status"] == "indeterminate" for c in rows)
    tail = f" ({n_ind} indeterminate: within the expanded uncertainty of a limit)" if n_ind and not block["pass"] else ""
    lines.append(f"  recipe: {'PASS' if block['pass'] else 'FAIL'}{tail}")
    return lines
