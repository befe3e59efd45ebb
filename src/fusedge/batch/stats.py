"""The line's statistics of a batch: per characteristic n, mean, std, min, max, out of tolerance,
and with limits the process capability (:func:`fusedge.spc.process_capability`: Cp, Cpk, Pp, Ppk with
confidence intervals, individuals in manifest order, the within sigma from the moving range)."""

from __future__ import annotations

import numpy as np

from fusedge.errors import InputError

__all__ = ["capability", "characteristic_stats"]


def capability(values, lsl: float, usl: float, *, confidence: float = 0.95) -> dict:
    """:func:`fusedge.spc.process_capability` as a dict; ``{"refused": why}`` where it is undefined
    (fewer than 2 values, values that do not vary)."""
    from fusedge.spc import process_capability

    try:
        return process_capability(values, lsl=lsl, usl=usl, confidence=confidence).to_dict()
    except InputError as e:
        return {"refused": e.problem}


def characteristic_stats(rows: list[dict], *, confidence: float = 0.95) -> list[dict]:
    """Per characteristic (``char_id``, in order of first appearance) of tidy rows in part order:
    n, missing, mean, std, min, max, out of tolerance, and with limits the capability indices."""
    order: dict[str, list[dict]] = {}
    for r in rows:
        if r["char_id"] != "*":
            order.setdefault(r["char_id"], []).append(r)
    out = []
    for cid, rs in order.items():
        first = rs[0]
        vals = np.array([r["measured"] for r in rs if r["measured"] is not None], dtype=np.float64)
        lsl = usl = None
        if first["nominal"] is not None:
            lsl, usl = first["nominal"] + first["lower_tol"], first["nominal"] + first["upper_tol"]
        s = {"char_id": cid, "char_name": first["char_name"], "char_type": first["char_type"],
             "unit": first["unit"], "nominal": first["nominal"], "lsl": lsl, "usl": usl,
             "n": int(vals.size), "n_missing": len(rs) - int(vals.size),
             "n_out_of_tolerance": sum(r["status"] == "fail" for r in rs),
             "mean": float(vals.mean()) if vals.size else None,
             "std": float(vals.std(ddof=1)) if vals.size > 1 else None,
             "min": float(vals.min()) if vals.size else None, "max": float(vals.max()) if vals.size else None}
        if lsl is not None:
            s["capability"] = capability(vals, lsl, usl, confidence=confidence)
        out.append(s)
    return out
