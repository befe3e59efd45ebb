"""The inspection report: one self-contained HTML file (``report.html``) per result folder.

Images are base64 data URIs, plots inline SVG (matplotlib), the CSS inline and the result JSON embedded
(``<script type="application/json" id="fusedge-result">``): the file opens offline and can be mailed.
It renders what the result files hold and never measures.

Kinds (from the folder): ``measure`` (result.json with holes), ``repeat`` (repeat.json), ``fuse``
(result.json with an affine), ``laser`` (result.json with views and a height map), ``fringe``
(result.json with fringe periods, or the dict passed in).
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

from fusedge.errors import InputError
from fusedge.io import write_text_atomic
from fusedge.io._atomic import _jsonable

KINDS = ("measure", "repeat", "fuse", "laser", "fringe")


def detect_kind(result: dict) -> str | None:
    if "features" in result and "n_runs" in result:
        return "repeat"
    if "holes" in result and "critical_dimensions" in result:
        return "measure"
    if "affine_range_to_intensity" in result:
        return "fuse"
    if "views" in result and "height_map" in result:
        return "laser"
    if "periods_px" in result:
        return "fringe"
    return None


def read_result(out_dir) -> dict:
    """The result dict of a folder: result.json, else repeat.json (InputError naming the folder if none)."""
    d = Path(out_dir)
    if not d.is_dir():
        raise InputError("not a folder", d)
    for name in ("result.json", "repeat.json"):
        p = d / name
        if p.is_file():
            try:
                return json.loads(p.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError) as e:
                raise InputError(f"not valid JSON: {e}", p) from None
    raise InputError("holds no result.json or repeat.json", d)


def _result_time(out_dir: Path) -> str:
    for name in ("result.json", "repeat.json"):
        p = out_dir / name
        if p.is_file():
            t = datetime.fromtimestamp(p.stat().st_mtime, timezone.utc)
            return t.replace(microsecond=0).isoformat().replace("+00:00", "Z")
    return ""


def render_report(out_dir, result: dict | None = None, *, generated_utc: str | None = None) -> str:
    """The HTML text of the report of ``out_dir`` (``result`` defaults to the folder's result file)."""
    import jinja2

    from fusedge import __version__
    from fusedge.report.exports import utc_now
    from fusedge.report.html import _measure, _others

    d = Path(out_dir)
    result = read_result(d) if result is None else result
    kind = detect_kind(result)
    builders = {"measure": _measure.measure_context, "repeat": _measure.repeat_context,
                "fuse": _others.fuse_context, "laser": _others.laser_context, "fringe": _others.fringe_context}
    if kind is None:
        raise InputError("is not a result of measure, repeat, fuse or reconstruct", d / "result.json")
    ctx = {"part_number": "", "part_name": "", "recipe_path": "", "recipe_sha256": "", "mode": "", "inputs": [],
           **builders[kind](result, d)}
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(Path(__file__).resolve().parents[1] / "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["mm"] = lambda v, nd=4: "–" if v is None else f"{v:.{nd}f}"
    env.filters["um"] = lambda v, nd=2: "–" if v is None else f"{1e3 * v:+.{nd}f}"
    env.filters["umabs"] = lambda v, nd=2: "–" if v is None else f"{1e3 * v:.{nd}f}"
    env.filters["num"] = lambda v, nd=3: "–" if v is None else f"{v:.{nd}f}"
    # "<" as \u003c: no "</script>" or "<!--" from a user's string can end or bend the script element.
    blob = json.dumps(_jsonable(result), indent=1, allow_nan=False).replace("<", "\\u003c")
    return env.get_template("report.html.j2").render(
        **ctx, version=__version__, measured_utc=_result_time(d) or generated_utc or utc_now(), generated_utc=generated_utc or utc_now(),
        folder=str(d), result_json=blob)


def write_report(out_dir, result: dict | None = None, *, generated_utc: str | None = None) -> Path:
    """Write ``out_dir/report.html`` atomically; returns its path."""
    html = render_report(out_dir, result, generated_utc=generated_utc)
    return write_text_atomic(Path(out_dir) / "report.html", html)
