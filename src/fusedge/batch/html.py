"""``report.html`` of a batch: yield, failures, per characteristic a histogram with the tolerance
limits and a run chart in part order, and the worst parts linked to their own files.

One self-contained file (inline SVG plots made with the report package's matplotlib style, a Jinja2
template, autoescaped); the worst parts' own reports are :mod:`fusedge.report.html`'s;
the links are relative (``parts/<part_id>/...``), so the batch folder can be moved as a whole.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["write_report", "render_report"]

_TEMPLATE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>fusedge batch: {{ s.parts.total }} parts</title>
<style>
body{font-family:system-ui,sans-serif;margin:2em;max-width:70em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.fail{color:#b00020;font-weight:600}.pass{color:#176f2c}
.big{font-size:1.6em;font-weight:600}.plots{display:flex;flex-wrap:wrap;gap:1em}.plots svg{width:60em;max-width:100%;height:auto}
</style></head><body>
<h1>fusedge batch</h1>
<p>{{ s.parts.total }} parts from <code>{{ s.manifest }}</code>{% if s.recipe %}, recipe <code>{{ s.recipe }}</code>{% else %}, no recipe (every hole, boundary and CD found, no pass/fail){% endif %}.</p>
<p class="big">{% if s.yield is not none %}yield {{ "%.1f"|format(100 * s.yield) }} %{% else %}{{ s.parts.measured }} measured{% endif %}</p>
<table><tr><th class="l">parts</th><th>total</th><th>passed</th><th>out of tolerance</th><th>doubtful</th><th>measured</th><th>errored</th></tr>
<tr><td class="l">count</td><td>{{ s.parts.total }}</td><td>{{ s.parts.passed }}</td><td>{{ s.parts.failed }}</td><td>{{ s.parts.doubtful }}</td><td>{{ s.parts.measured }}</td><td>{{ s.parts.errored }}</td></tr></table>
{% if s.failures %}<h2>Errored parts</h2>
<table><tr><th class="l">part</th><th class="l">kind</th><th class="l">message</th></tr>
{% for f in s.failures %}<tr><td class="l"><a href="parts/{{ f.part_id }}/result.json">{{ f.part_id }}</a></td><td class="l">{{ f.kind }}</td><td class="l">{{ f.message }}</td></tr>
{% endfor %}</table>{% endif %}
<h2>Characteristics</h2>
<table><tr><th class="l">id</th><th class="l">name</th><th>nominal</th><th>LSL</th><th>USL</th><th>n</th><th>missing</th><th>out of tol.</th><th>mean</th><th>std</th><th>Cp</th><th>Cpk</th><th>Pp</th><th>Ppk</th></tr>
{% for c in s.characteristics %}{% set k = c.capability or {} %}<tr><td class="l">{{ c.char_id }}</td><td class="l">{{ c.char_name }}</td>
<td>{{ num(c.nominal) }}</td><td>{{ num(c.lsl) }}</td><td>{{ num(c.usl) }}</td><td>{{ c.n }}</td><td>{{ c.n_missing }}</td><td>{{ c.n_out_of_tolerance }}</td>
<td>{{ num(c.mean) }}</td><td>{{ num(c.std, 6) }}</td>{% for i in ("cp", "cpk", "pp", "ppk") %}<td>{{ idx(k.get(i), k.get(i ~ "_ci")) }}</td>{% endfor %}</tr>
{% endfor %}</table>
<p>Cp/Cpk: within sigma from the moving range of consecutive parts; Pp/Ppk: overall sigma; [95 % confidence interval].</p>
{% for c, svg in plots %}<h3>{{ c.char_id }} {{ c.char_name }} ({{ c.unit }})</h3><div class="plots">{{ svg|safe }}</div>
{% endfor %}
{% if s.worst_parts %}<h2>Worst parts</h2>
<table><tr><th class="l">part</th><th class="l">characteristic</th><th>measured</th><th>deviation</th><th>tolerance used</th><th class="l">status</th><th class="l">files</th></tr>
{% for w in s.worst_parts %}<tr><td class="l">{{ w.part_id }}</td><td class="l">{{ w.char_id }}</td><td>{{ num(w.measured) }}</td><td>{{ num(w.deviation) }}</td>
<td>{{ "%.0f"|format(100 * w.tolerance_used) }} %</td><td class="l {{ w.status }}">{{ w.status }}</td>
<td class="l">{% for name, href in links(w.part_id) %}<a href="{{ href }}">{{ name }}</a> {% endfor %}</td></tr>
{% endfor %}</table>{% endif %}
</body></html>
"""


def _num(v, digits: int = 4) -> str:
    return "" if v is None else f"{v:.{digits}f}"


def _idx(v, ci) -> str:
    if v is None:
        return "-"
    return f"{v:.2f}" + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")


def _plot(c: dict, rows: list[dict]) -> str:
    """One SVG: the histogram with the limits, and the run chart in part order with the limits."""
    from fusedge.report.html._assets import figure, svg_of

    pts = [(k, r["measured"], r["status"]) for k, r in enumerate(rows) if r["measured"] is not None]
    vals = [v for _, v, _ in pts]
    limits = [(v, name) for v, name in ((c["lsl"], "LSL"), (c["nominal"], "nominal"), (c["usl"], "USL")) if v is not None]
    style = {"LSL": ("#b00020", "--"), "USL": ("#b00020", "--"), "nominal": ("#555", ":")}
    fig, (hist, chart) = figure(10.0, 3.0, ncols=2)
    if vals:
        hist.hist(vals, bins=min(30, max(5, len(vals) // 4)), color="#4a78b5")
        chart.plot([k for k, _, _ in pts], vals, "-", color="#9ab", lw=0.8)
    for st, col in (("pass", "#176f2c"), ("measured", "#4a78b5"), ("fail", "#b00020")):
        sel = [(k, v) for k, v, s in pts if s == st]
        if sel:
            chart.plot(*zip(*sel), "o", ms=3, color=col, label=st)
    for v, name in limits:
        hist.axvline(v, color=style[name][0], ls=style[name][1])
        chart.axhline(v, color=style[name][0], ls=style[name][1])
    hist.set(xlabel=f"{c['char_id']} ({c['unit']})", ylabel="parts", title="histogram")
    chart.set(xlabel="part (manifest order)", ylabel=c["unit"], title="run chart")
    return svg_of(fig)


def render_report(summary: dict, rows: list[dict], out_dir: Path) -> str:
    from jinja2 import Environment

    def links(part_id: str):
        d = out_dir / "parts" / part_id
        names = ("report.html", "overlay.png", "fused.png", "result.json")
        return [(n, f"parts/{part_id}/{n}") for n in names if (d / n).exists()]

    by_char: dict[str, list[dict]] = {}
    for r in rows:
        by_char.setdefault(r["char_id"], []).append(r)
    plots = [(c, _plot(c, by_char.get(c["char_id"], []))) for c in summary["characteristics"]]
    env = Environment(autoescape=True)
    return env.from_string(_TEMPLATE).render(s=summary, plots=plots, num=_num, idx=_idx, links=links)


def write_report(path, summary: dict, rows: list[dict]) -> Path:
    from fusedge.io import write_text_atomic

    path = Path(path)
    return write_text_atomic(path, render_report(summary, rows, path.parent))
