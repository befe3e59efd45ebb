"""MkDocs hook: benchmark tables included from the files the benchmarks write.

``<!-- benchmark: NAME -->`` is replaced by ``benchmarks/results/NAME.md`` (its headings moved down
below the including page's section), or by a line saying which script writes it where the file is
missing. ``<!-- benchmark: * -->`` includes every results file that no marker names, so a new
benchmark's results appear without an edit here. Nothing is pasted by hand.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

log = logging.getLogger("mkdocs.hooks.benchmarks")

MARKER = re.compile(r"^<!-- benchmark: (\S+) -->[ \t]*$", re.MULTILINE)
HEADING = re.compile(r"^(#{1,5}) ", re.MULTILINE)
FENCE = re.compile(r"^(`{3,}|~{3,})")


def results_dir(config) -> Path:
    return Path(config["config_file_path"]).resolve().parent / "benchmarks" / "results"


def demote(text: str, levels: int) -> str:
    """Move every Markdown heading (outside fenced blocks) down by ``levels``."""
    out, fence = [], None
    for line in text.splitlines():
        m = FENCE.match(line)
        if m:
            if fence is None:
                fence = m.group(1)
            elif line.startswith(fence):
                fence = None
        elif fence is None:
            line = HEADING.sub(lambda h: "#" * min(6, len(h.group(1)) + levels) + " ", line, count=1)
        out.append(line)
    return "\n".join(out)


def include(name: str, root: Path, levels: int = 2) -> str:
    path = root / f"{name}.md"
    if not path.is_file():
        return (f"*No results file `benchmarks/results/{name}.md` yet: it is written by "
                f"`.venv/bin/python benchmarks/{name}.py`.*")
    return demote(path.read_text(encoding="utf-8").strip(), levels)


def on_page_markdown(markdown, page, config, files, **kwargs):
    if "<!-- benchmark:" not in markdown:
        return markdown
    root = results_dir(config)
    named = {m.group(1) for m in MARKER.finditer(markdown)} - {"*"}

    def repl(m):
        name = m.group(1)
        if name != "*":
            return include(name, root)
        rest = sorted(p.stem for p in root.glob("*.md") if p.stem not in named)
        return "\n\n".join(f"### `benchmarks/results/{n}.md`\n\n{include(n, root, 3)}" for n in rest) \
            or "*No other results files.*"

    return MARKER.sub(repl, markdown)
