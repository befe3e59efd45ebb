"""``summary.json`` of a batch: counts, yield, failures by kind, per-characteristic statistics, worst parts."""

from __future__ import annotations

from fusedge.batch.stats import characteristic_stats
from fusedge.batch.task import ERROR_KINDS

__all__ = ["build_summary", "exit_code", "EXIT_CODES"]

#: Batch exit codes: 0 every part ran and passed (or was measured, without a recipe),
#: 1 a part is out of tolerance or doubtful (not judged: a feature's quality verdict), 4 a part
#: errored (4 wins over 1).
EXIT_CODES = {"ok": 0, "out_of_tolerance": 1, "errored": 4}


def exit_code(counts: dict) -> int:
    if counts["errored"]:
        return EXIT_CODES["errored"]
    return EXIT_CODES["out_of_tolerance"] if counts["failed"] or counts["doubtful"] else EXIT_CODES["ok"]


def _worst(rows: list[dict], n: int) -> list[dict]:
    """The parts whose characteristic uses most of its tolerance (|deviation| / half-width), worst first."""
    best: dict[str, dict] = {}
    for r in rows:
        if r["deviation"] is None or r["nominal"] is None:
            continue
        half = r["upper_tol"] if r["deviation"] >= 0 else -r["lower_tol"]
        used = abs(r["deviation"]) / half if half > 0 else float("inf")
        if r["part_id"] not in best or used > best[r["part_id"]]["tolerance_used"]:
            best[r["part_id"]] = {"part_id": r["part_id"], "char_id": r["char_id"], "measured": r["measured"],
                                  "deviation": r["deviation"], "tolerance_used": used, "status": r["status"]}
    return sorted(best.values(), key=lambda w: (-w["tolerance_used"], w["part_id"]))[:n]


def build_summary(records: list[dict], rows: list[dict], *, recipe_sha256=None, n_worst: int = 10) -> dict:
    """The summary of a batch from its parts' records (manifest order) and their tidy rows.

    Part status: ``pass`` / ``fail`` (with a recipe), ``measured`` (without), ``error``. The yield is
    passed parts / all parts (errored parts count as not passed); None without a recipe.
    """
    status = [r["batch"]["status"] for r in records]
    counts = {"total": len(records), "passed": status.count("pass"), "failed": status.count("fail"),
              "doubtful": status.count("doubtful"),
              "measured": status.count("measured"), "errored": status.count("error")}
    by_kind = {k: 0 for k in ERROR_KINDS}
    failures = []
    for r in records:
        b = r["batch"]
        if b["status"] == "error":
            by_kind[b["error"]["kind"]] = by_kind.get(b["error"]["kind"], 0) + 1
            failures.append({"part_id": b["part_id"], "kind": b["error"]["kind"], "message": b["error"]["message"]})
    judged = counts["passed"] + counts["failed"] + counts["doubtful"]
    return {
        "schema_version": 1,
        "recipe_sha256": recipe_sha256,
        "parts": counts,
        "yield": counts["passed"] / counts["total"] if recipe_sha256 and counts["total"] else None,
        "yield_of_measured": counts["passed"] / judged if recipe_sha256 and judged else None,
        "failures_by_kind": by_kind,
        "failures": failures,
        "characteristics": characteristic_stats(rows),
        "worst_parts": _worst(rows, n_worst),
        "exit_code": exit_code(counts),
    }
