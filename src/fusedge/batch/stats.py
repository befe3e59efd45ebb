"""The line's statistics of a batch: yield, and per characteristic mean, std, Cp, Cpk, Pp, Ppk.

Process capability as in Montgomery, *Introduction to Statistical Quality Control* (ch. 8), for
individual measurements in production (manifest) order:

- ``σw = MR̄ / d2(2)`` (mean moving range of 2 consecutive parts, ``d2(2) = 1.128``), ``σ`` the
  overall sample standard deviation (ddof = 1);
- ``Cp = (USL - LSL) / (6 σw)``, ``Cpk = min(USL - μ, μ - LSL) / (3 σw)``; ``Pp``, ``Ppk`` the same
  with ``σ``;
- two-sided confidence intervals: Cp and Pp from the chi-square distribution (eq. 8.19), Cpk and
  Ppk by the normal approximation ``Ĉ [1 ± z sqrt(1 / (9 n Ĉ²) + 1 / (2 (n - 1)))]`` (eq. 8.21).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["capability", "characteristic_stats"]

D2_2 = 1.128


def _ci_cp(c: float, n: int, alpha: float) -> list[float]:
    return [float(c * np.sqrt(stats.chi2.ppf(q, n - 1) / (n - 1))) for q in (alpha / 2, 1 - alpha / 2)]


def _ci_cpk(c: float, n: int, alpha: float) -> list[float]:
    h = stats.norm.ppf(1 - alpha / 2) * np.sqrt(1 / (9 * n * c**2) + 1 / (2 * (n - 1)))
    return sorted([float(c * (1 - h)), float(c * (1 + h))])


def capability(values, lsl: float, usl: float, *, confidence: float = 0.95) -> dict:
    """Cp, Cpk, Pp, Ppk of individual ``values`` (in production order) against ``[lsl, usl]``.

    Returns ``{"cp", "cpk", "pp", "ppk", "cp_ci", ..., "sigma_within", "sigma_overall", "confidence"}``;
    the indices are None (with ``"refused"`` saying why) for fewer than 2 values or values that do not vary.

    Examples
    --------
    >>> c = capability([9.9, 10.1, 10.0, 9.8, 10.2, 10.0, 9.9, 10.1], 9.0, 11.0)
    >>> round(c["pp"], 3), round(c["ppk"], 3)
    (2.546, 2.546)
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    out = {k: None for k in ("cp", "cpk", "pp", "ppk", "cp_ci", "cpk_ci", "pp_ci", "ppk_ci",
                             "sigma_within", "sigma_overall")}
    out["confidence"] = confidence
    if v.size < 2:
        return {**out, "refused": f"{v.size} value(s): capability needs >= 2"}
    s_w = float(np.mean(np.abs(np.diff(v))) / D2_2)
    s_o = float(v.std(ddof=1))
    out.update(sigma_within=s_w, sigma_overall=s_o)
    if not (s_w > 0 and s_o > 0):
        return {**out, "refused": "the values do not vary"}
    mu, n, alpha = float(v.mean()), int(v.size), 1 - confidence
    for name, s in (("cp", s_w), ("pp", s_o)):
        c = (usl - lsl) / (6 * s)
        ck = min(usl - mu, mu - lsl) / (3 * s)
        kname = name + "k"
        out.update({name: float(c), kname: float(ck), f"{name}_ci": _ci_cp(c, n, alpha),
                    f"{kname}_ci": _ci_cpk(ck, n, alpha) if ck != 0 else None})
    return out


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
