"""Inspection recipes (TOML): the part, its characteristics with nominal sizes and tolerances, settings.

```toml
part_number = "PLATE-A"          # optional: written to the report, results.csv and the .dfq
part_name = "drilled plate"      # optional

[settings]                       # optional: any MeasureConfig field, e.g.
mode = "fused"

[decision]                       # optional: the decision rule (ISO 14253-1 guard bands)
k = 2                            # coverage factor: U = k u, default 2
max_u_fraction = 0.125           # u above this share of the tolerance zone T: doubtful (default 1/8: U <= T/4)

[gauge]                          # optional: the type-1 gauge study of `fusedge repeat --recipe`
k_pct = 20                       # share of the tolerance (%), default 20
l_sigma = 6                      # spread in standard deviations, default 6 (older variants: 4)

[[holes]]                        # matched to measured holes by nearest nominal diameter (one-to-one)
id = "H1"                        # characteristic id (default: `name`, else H0, H1, ...)
name = "hole 1 diameter"         # shown in the report (default: the id)
diameter_mm = 2.5
tolerance_mm = 0.02              # symmetric: pass when |measured - nominal| <= 0.02
reference_mm = 2.5012            # optional: calibrated value of the reference part (gauge study)

[[critical_dimensions]]
id = "CD1"
hole = "H1"                      # a hole id or name (or a 0-based measured-hole index)
line = 0                         # a measured-line index (default 0)
distance_mm = 12.6
lower_tol_mm = -0.03             # asymmetric: pass when nominal - 0.03 <= measured <= nominal + 0.05
upper_tol_mm = 0.05
```

Tolerances are signed deviations from the nominal: the limits are ``nominal + lower_tol_mm`` and
``nominal + upper_tol_mm`` (``lower_tol_mm < upper_tol_mm``; both may have the same sign, as in ISO fits).
Unknown keys are refused with their name, so a misspelt tolerance never passes silently.

Decisions (ISO 14253-1): with the measured value's standard uncertainty ``u`` (``u_diameter_mm``, the CD's
``u_mm``) and ``U = k u``, a characteristic passes only when ``LSL + U <= measured <= USL - U``, fails only
when ``measured < LSL - U`` or ``measured > USL + U``, and is ``indeterminate`` in between (not passed,
with the reason). It is ``doubtful`` (not passed) when its feature's quality verdict is not ok, or when
``u > max_u_fraction * T``: the measurement cannot tell conformance at that tolerance.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fusedge.errors import InputError

_TOP_KEYS = {"part_number", "part_name", "settings", "gauge", "decision", "holes", "critical_dimensions"}
_GAUGE_KEYS = {"k_pct", "l_sigma"}
_DECISION_KEYS = {"k", "max_u_fraction"}
DEFAULT_DECISION = {"k": 2.0, "max_u_fraction": 0.125}
_TOL_KEYS = {"tolerance_mm", "lower_tol_mm", "upper_tol_mm", "reference_mm", "id", "name"}
_HOLE_KEYS = _TOL_KEYS | {"diameter_mm"}
_CD_KEYS = _TOL_KEYS | {"distance_mm", "hole", "line"}


@dataclass(frozen=True)
class Characteristic:
    """One toleranced characteristic of a recipe (lengths in mm)."""

    id: str
    name: str
    char_type: str                 # diameter | distance
    nominal_mm: float
    lower_tol_mm: float            # signed: LSL = nominal + lower_tol_mm
    upper_tol_mm: float            # signed: USL = nominal + upper_tol_mm
    reference_mm: float | None = None
    hole: str | int | None = None  # distance: the hole (id, name or measured index)
    line: int = 0                  # distance: the measured-line index

    @property
    def lsl_mm(self) -> float:
        return self.nominal_mm + self.lower_tol_mm

    @property
    def usl_mm(self) -> float:
        return self.nominal_mm + self.upper_tol_mm

    @property
    def tolerance_mm(self) -> float:
        """The width of the tolerance zone, ``T = USL - LSL``."""
        return self.upper_tol_mm - self.lower_tol_mm

    def to_dict(self) -> dict:
        d = {"id": self.id, "name": self.name, "char_type": self.char_type, "nominal_mm": self.nominal_mm,
             "lower_tol_mm": self.lower_tol_mm, "upper_tol_mm": self.upper_tol_mm, "lsl_mm": self.lsl_mm,
             "usl_mm": self.usl_mm, "reference_mm": self.reference_mm}
        if self.char_type == "distance":
            d.update(hole=self.hole, line=self.line)
        return d


@dataclass(frozen=True)
class Recipe:
    holes: tuple                   # Characteristic (diameter)
    cds: tuple                     # Characteristic (distance)
    settings: dict
    path: str = ""
    part_number: str = ""
    part_name: str = ""
    sha256: str = ""
    gauge: dict = field(default_factory=dict)   # k_pct, l_sigma of the gauge study
    decision: dict = field(default_factory=lambda: dict(DEFAULT_DECISION))  # k, max_u_fraction

    @property
    def characteristics(self) -> tuple:
        return self.holes + self.cds


def _num(d, key, where, path, *, required=True):
    if key not in d and not required:
        return None
    v = d.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v):
        raise InputError(f"{where}: `{key}` must be a number, got {v!r}", path)
    return float(v)


def _tolerances(d, where, path):
    """(lower_tol_mm, upper_tol_mm) from the symmetric or the asymmetric form."""
    sym = "tolerance_mm" in d
    lo, hi = "lower_tol_mm" in d, "upper_tol_mm" in d
    if sym and (lo or hi):
        raise InputError(f"{where}: give `tolerance_mm` or `lower_tol_mm`/`upper_tol_mm`, not both", path)
    if sym:
        t = _num(d, "tolerance_mm", where, path)
        if t <= 0:
            raise InputError(f"{where}: `tolerance_mm` must be > 0, got {t}", path)
        return -t, t
    if lo != hi:
        missing = "upper_tol_mm" if lo else "lower_tol_mm"
        raise InputError(f"{where}: `{missing}` is required with `{'lower_tol_mm' if lo else 'upper_tol_mm'}`", path)
    if not lo:
        raise InputError(f"{where}: `tolerance_mm` (or `lower_tol_mm` and `upper_tol_mm`) is required", path)
    a, b = _num(d, "lower_tol_mm", where, path), _num(d, "upper_tol_mm", where, path)
    if not a < b:
        raise InputError(f"{where}: `lower_tol_mm` ({a}) must be < `upper_tol_mm` ({b})", path)
    return a, b


def _check_keys(d, allowed, where, path):
    if not isinstance(d, dict):
        raise InputError(f"{where} must be a table", path)
    unknown = sorted(set(d) - allowed)
    if "reference" in unknown:
        raise InputError(f"{where}: `reference` is spelt `reference_mm` (a length in mm)", path)
    if unknown:
        raise InputError(f"{where}: unknown key `{unknown[0]}` (allowed: {', '.join(sorted(allowed))})", path)


def _ident(d, default, where, path):
    for k in ("id", "name"):
        if k in d and not (isinstance(d[k], str) and d[k].strip()):
            raise InputError(f"{where}: `{k}` must be a non-empty string, got {d[k]!r}", path)
    cid = d.get("id", d.get("name", default))
    return cid, d.get("name", cid)


def parse_recipe(text: str, path: str | os.PathLike = "") -> Recipe:
    """Parse and validate recipe TOML ``text`` (``path`` names it in errors)."""
    import tomllib  # (here: the measure job imports this module for its verdicts, with no recipe)

    p = path or None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"invalid TOML: {e}", p) from None
    _check_keys(data, _TOP_KEYS, "recipe", p)
    part = {}
    for k in ("part_number", "part_name"):
        v = data.get(k, "")
        if not isinstance(v, (str, int)) or isinstance(v, bool):
            raise InputError(f"`{k}` must be a string, got {v!r}", p)
        part[k] = str(v)
    for k in ("holes", "critical_dimensions"):
        if not isinstance(data.get(k, []), list):
            raise InputError(f"`{k}` must be an array of tables ([[{k}]])", p)
    holes = []
    for i, h in enumerate(data.get("holes", [])):
        where = f"holes[{i}]"
        _check_keys(h, _HOLE_KEYS, where, p)
        cid, name = _ident(h, f"H{i}", where, p)
        lo, hi = _tolerances(h, where, p)
        if _num(h, "diameter_mm", where, p) <= 0:
            raise InputError(f"{where}: `diameter_mm` must be > 0, got {h['diameter_mm']}", p)
        holes.append(Characteristic(cid, name, "diameter", _num(h, "diameter_mm", where, p), lo, hi,
                                    _num(h, "reference_mm", where, p, required=False)))
    cds = []
    for i, c in enumerate(data.get("critical_dimensions", [])):
        where = f"critical_dimensions[{i}]"
        _check_keys(c, _CD_KEYS, where, p)
        if "hole" not in c:
            raise InputError(f"{where}: `hole` is required", p)
        if not isinstance(c["hole"], (str, int)) or isinstance(c["hole"], bool):
            raise InputError(f"{where}: `hole` must be a hole id or a measured-hole index, got {c['hole']!r}", p)
        line = c.get("line", 0)
        if not isinstance(line, int) or isinstance(line, bool) or line < 0:
            raise InputError(f"{where}: `line` must be an integer >= 0, got {line!r}", p)
        cid, name = _ident(c, f"CD{i}", where, p)
        lo, hi = _tolerances(c, where, p)
        if _num(c, "distance_mm", where, p) < 0:
            raise InputError(f"{where}: `distance_mm` must be >= 0, got {c['distance_mm']}", p)
        cds.append(Characteristic(cid, name, "distance", _num(c, "distance_mm", where, p), lo, hi,
                                  _num(c, "reference_mm", where, p, required=False), c["hole"], line))
    ids = [x.id for x in holes + cds]
    dup = sorted({x for x in ids if ids.count(x) > 1})
    if dup:
        raise InputError(f"characteristic id {dup[0]!r} is used twice (`id` must be unique)", p)
    names = {h.id: h.id for h in holes} | {h.name: h.id for h in holes}
    for i, c in enumerate(cds):
        if isinstance(c.hole, str):
            if c.hole not in names:
                raise InputError(f"critical_dimensions[{i}]: `hole` names unknown hole {c.hole!r}", p)
            cds[i] = replace(c, hole=names[c.hole])
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise InputError("[settings] must be a table", p)
    from dataclasses import fields

    from fusedge.measure.config import MeasureConfig
    from fusedge.validate import check_settings  # unknown keys, types, ranges (validate.MEASURE_SETTINGS)

    check_settings(settings, where="[settings]", path=p, known=(f.name for f in fields(MeasureConfig)),
                   defaults={f.name: f.default for f in fields(MeasureConfig)})
    gauge = data.get("gauge", {})
    _check_keys(gauge, _GAUGE_KEYS, "[gauge]", p)
    gauge = {k: _num(gauge, k, "[gauge]", p) for k in gauge}
    for k, v in gauge.items():
        if v <= 0:
            raise InputError(f"[gauge]: `{k}` must be > 0, got {v}", p)
    decision = data.get("decision", {})
    _check_keys(decision, _DECISION_KEYS, "[decision]", p)
    decision = {**DEFAULT_DECISION, **{k: _num(decision, k, "[decision]", p) for k in decision}}
    if decision["k"] < 0:
        raise InputError(f"[decision]: `k` must be >= 0, got {decision['k']}", p)
    if decision["max_u_fraction"] <= 0:
        raise InputError(f"[decision]: `max_u_fraction` must be > 0, got {decision['max_u_fraction']}", p)
    if not holes and not cds:
        raise InputError("recipe names no [[holes]] and no [[critical_dimensions]]", p)
    return Recipe(tuple(holes), tuple(cds), dict(settings), str(path), part["part_number"], part["part_name"],
                  hashlib.sha256(text.encode("utf-8")).hexdigest(), gauge, decision)


def read_recipe(path: str | os.PathLike) -> Recipe:
    """Read and validate a recipe file (errors name the file and the key)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("recipe not found", p)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text: {e}", p) from None
    return parse_recipe(text, p)


def _verdict_of(f) -> str | None:
    """A feature's verdict: its own ``verdict`` (measure) or its ``quality.verdict`` (fuse)."""
    if not isinstance(f, dict):
        return None
    q = f.get("quality")
    return f.get("verdict") or (q.get("verdict") if isinstance(q, dict) else None)


def quality_verdict(*features) -> str | None:
    """The worst verdict of the features that have one (ok < doubtful < failed)."""
    order = {"ok": 0, "doubtful": 1, "failed": 2}
    vs = [v for v in map(_verdict_of, features) if v is not None]
    return max(vs, key=lambda v: order.get(v, 1)) if vs else None


def doubt_reason(*features) -> str | None:
    """Why the features are not trusted (their ``doubtful_because`` lists), or None."""
    why = []
    for f in features:
        if isinstance(f, dict) and _verdict_of(f) not in (None, "ok"):
            q = f.get("quality") if isinstance(f.get("quality"), dict) else {}
            why += list(f.get("doubtful_because") or q.get("doubtful_because") or [])
    return ("doubtful: " + "; ".join(dict.fromkeys(why))) if why else None


def judge(ch: Characteristic, measured_mm: float | None, *, uncertainty_mm=None, quality=None, reason=None,
          k: float = DEFAULT_DECISION["k"], max_u_fraction: float | None = DEFAULT_DECISION["max_u_fraction"]) -> dict:
    """One characteristic's row: the value and its uncertainty against the limits (ISO 14253-1).

    ``uncertainty_mm`` is the standard uncertainty ``u`` (None: no guard band, e.g. a simulator's truth);
    ``U = k u``. ``status`` is pass (``LSL + U <= measured <= USL - U``), fail (``measured < LSL - U`` or
    ``> USL + U``), indeterminate (within ``U`` of a limit: not passed, ``reason`` says which), doubtful
    (a quality verdict other than ok, or ``u > max_u_fraction * T``: not passed) or error (not measured;
    ``reason`` says why). ``side`` is above/below when the value is outside the limits.
    ``tol_used_pct`` is ``100 (measured - mid) / (T / 2)`` with ``mid`` the centre of the tolerance zone:
    0 at the centre, -100 and +100 at the limits.
    """
    u = None if uncertainty_mm is None or not np.isfinite(uncertainty_mm) else float(uncertainty_mm)
    U = 0.0 if u is None else k * u
    row = {**ch.to_dict(), "measured_mm": measured_mm, "deviation_mm": None, "tol_used_pct": None,
           "side": None, "uncertainty_mm": u, "k": k, "expanded_uncertainty_mm": None if u is None else U,
           "acceptance_mm": None, "quality": quality, "status": "error", "pass": False, "reason": reason}
    if measured_mm is None:
        row["reason"] = reason or "not found"
        return row
    mid = (ch.lsl_mm + ch.usl_mm) / 2
    row["deviation_mm"] = measured_mm - ch.nominal_mm
    row["tol_used_pct"] = 100.0 * (measured_mm - mid) / (ch.tolerance_mm / 2)
    row["acceptance_mm"] = [ch.lsl_mm + U, ch.usl_mm - U]
    inside = ch.lsl_mm <= measured_mm <= ch.usl_mm
    row["side"] = None if inside else ("above" if measured_mm > ch.usl_mm else "below")
    if quality not in (None, "ok"):
        row["status"] = "doubtful"
        row["reason"] = reason or f"quality verdict {quality}"
    elif u is not None and max_u_fraction is not None and u > max_u_fraction * ch.tolerance_mm:
        row["status"] = "doubtful"
        row["reason"] = (f"uncertainty u = {1e3 * u:.2f} um is {100 * u / ch.tolerance_mm:.0f} % of the tolerance "
                         f"zone T = {1e3 * ch.tolerance_mm:.1f} um (more than {100 * max_u_fraction:.1f} %): "
                         "the measurement cannot decide at this tolerance")
    elif ch.lsl_mm + U <= measured_mm <= ch.usl_mm - U:
        row["status"] = "pass"
    elif measured_mm < ch.lsl_mm - U or measured_mm > ch.usl_mm + U:
        row["status"] = "fail"
    else:
        lim, name = min(((ch.lsl_mm, "lower"), (ch.usl_mm, "upper")), key=lambda x: abs(measured_mm - x[0]))
        row["status"] = "indeterminate"
        row["reason"] = (f"indeterminate: {1e3 * (measured_mm - lim):+.2f} um from the {name} limit, within the "
                         f"expanded uncertainty U = {k:g} u = {1e3 * U:.2f} um (not passed)")
    row["pass"] = row["status"] == "pass"
    return row


def _legacy_keys(row: dict, key: str) -> None:
    """The keys of result.json schema 1's first recipe rows, kept beside the new ones: ``diameter_mm`` /
    ``distance_mm`` (nominal), ``tolerance_mm`` (None when asymmetric), ``*_measured``, ``error_mm``."""
    lo, hi = row["lower_tol_mm"], row["upper_tol_mm"]
    row[key] = row["nominal_mm"]
    row["tolerance_mm"] = hi if lo == -hi else None
    row[f"{key}_measured"] = row["measured_mm"]
    row["error_mm"] = row["deviation_mm"]


def _u_of(feature: dict, key: str, legacy: str):
    """A feature's standard uncertainty: the combined ``u_*`` key; results without one (fuse, older
    result files) give their statistical sigma."""
    v = feature.get(key)
    return feature.get(legacy) if v is None else v


def evaluate_recipe(recipe: Recipe, result: dict) -> dict:
    """Judge each characteristic of ``recipe`` on a measure result (or on a simulator's truth).

    Returns ``{"part_number", "part_name", "sha256", "holes": [rows], "critical_dimensions": [rows],
    "pass": bool}``; each row as :func:`judge` returns it, holes with ``measured_hole``, and the first
    schema's keys (``diameter_mm``/``distance_mm``, ``tolerance_mm``, ``*_mm_measured``, ``error_mm``).
    """
    measured = result["holes"]
    rule = {**DEFAULT_DECISION, **recipe.decision}
    assign = {}
    if recipe.holes and measured:
        cost = np.array([[abs(m["diameter_mm"] - h.nominal_mm) for m in measured] for h in recipe.holes])
        from scipy.optimize import linear_sum_assignment  # (imported here: a recipe is checked before scipy loads)

        ri, mi = linear_sum_assignment(cost)
        assign = {int(a): int(b) for a, b in zip(ri, mi)}
    out_h = []
    for k, h in enumerate(recipe.holes):
        m = assign.get(k)
        if m is None:
            out_h.append({**judge(h, None), "measured_hole": None})
            continue
        mh = measured[m]
        out_h.append({**judge(h, float(mh["diameter_mm"]), uncertainty_mm=_u_of(mh, "u_diameter_mm", "sigma_diameter_mm"),
                              quality=quality_verdict(mh), reason=doubt_reason(mh), **rule),
                      "measured_hole": m})
    id_to_measured = {h.id: assign.get(k) for k, h in enumerate(recipe.holes)}
    lines = result.get("lines", [])
    out_c = []
    for c in recipe.cds:
        hi = id_to_measured.get(c.hole) if isinstance(c.hole, str) else int(c.hole)
        match = [cd for cd in result["critical_dimensions"] if cd["hole"] == hi and cd["line"] == c.line]
        if hi is None or not match:
            why = f"hole {c.hole!r} not found" if hi is None else f"no distance from hole {hi} to line {c.line}"
            out_c.append(judge(c, None, reason=why))
            continue
        cd = match[0]
        feats = [cd, measured[hi] if hi < len(measured) else None, lines[c.line] if c.line < len(lines) else None]
        out_c.append(judge(c, float(cd["distance_mm"]), uncertainty_mm=_u_of(cd, "u_mm", "sigma_mm"),
                           quality=quality_verdict(*feats), reason=doubt_reason(*feats), **rule))
    for x in out_h:
        _legacy_keys(x, "diameter_mm")
    for x in out_c:
        _legacy_keys(x, "distance_mm")
    ok = all(x["pass"] for x in out_h) and all(x["pass"] for x in out_c)
    return {"part_number": recipe.part_number, "part_name": recipe.part_name, "sha256": recipe.sha256,
            "decision_rule": {"standard": "ISO 14253-1", **rule}, "holes": out_h, "critical_dimensions": out_c,
            "pass": ok}


def gauge_study(recipe: Recipe, results: list[dict], *, truth: dict | None = None, k_pct: float | None = None,
                l_sigma: float | None = None, alpha: float = 0.05, min_repeats: int = 25) -> dict:
    """Type-1 gauge study of each recipe characteristic over repeated measure results of one part.

    The reference value is the simulator's truth (``truth``: judged with the same recipe, so holes match
    by nominal as the measurements do) or else the recipe's ``reference_mm``; the tolerance is the
    recipe's ``T = USL - LSL``. A characteristic without a reference, or with fewer than ``min_repeats``
    values, is refused with the reason (``cg``/``cgk`` None). ``k_pct``/``l_sigma`` default to the
    recipe's ``[gauge]`` table, else 20 and 6.
    """
    from fusedge.spc import type1_gauge_study

    k_pct = float(k_pct if k_pct is not None else recipe.gauge.get("k_pct", 20.0))
    l_sigma = float(l_sigma if l_sigma is not None else recipe.gauge.get("l_sigma", 6.0))

    values = {c.id: [] for c in recipe.characteristics}
    for r in results:
        ev = evaluate_recipe(recipe, r)
        for row in ev["holes"] + ev["critical_dimensions"]:
            if row["measured_mm"] is not None:
                values[row["id"]].append(row["measured_mm"])
    true = {}
    if truth is not None:
        ev = evaluate_recipe(recipe, truth)
        true = {row["id"]: row["measured_mm"] for row in ev["holes"] + ev["critical_dimensions"]}
    out = []
    for c in recipe.characteristics:
        v = np.asarray(values[c.id], float)
        if true.get(c.id) is not None:
            ref, src = float(true[c.id]), "simulator truth"
        elif c.reference_mm is not None:
            ref, src = c.reference_mm, "recipe reference_mm"
        else:
            ref, src = None, None
        row = {"id": c.id, "name": c.name, "char_type": c.char_type, "n": int(v.size),
               "n_missing": len(results) - int(v.size), "values_mm": v.tolist(), "lsl_mm": c.lsl_mm,
               "usl_mm": c.usl_mm, "tolerance_mm": c.tolerance_mm, "reference_mm": ref, "reference_source": src,
               "mean_mm": float(v.mean()) if v.size else None,
               "std_mm": float(v.std(ddof=1)) if v.size > 1 else None, "k_pct": k_pct, "l_sigma": l_sigma}
        if ref is None:
            row.update(bias_mm=None, cg=None, cgk=None, t_statistic=None, p_value=None, bias_significant=None,
                       capable=None, refused="no reference value: give reference_mm in the recipe (or use --sim)")
        else:
            g = type1_gauge_study(v, reference=ref, tolerance=c.tolerance_mm, k_pct=k_pct, l_sigma=l_sigma,
                                  alpha=alpha, min_repeats=min_repeats)
            row.update(bias_mm=g.bias if v.size else None, cg=g.cg, cgk=g.cgk, t_statistic=g.t_statistic,
                       p_value=g.p_value, bias_significant=g.bias_significant, capable=g.capable, refused=g.refused)
        out.append(row)
    return {"k_pct": k_pct, "l_sigma": l_sigma, "alpha": alpha, "min_repeats": min_repeats, "characteristics": out}
