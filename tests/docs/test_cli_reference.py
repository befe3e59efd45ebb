"""The generated command reference lists every command and every option the CLI has.

The oracle is the CLI's own ``--help`` text, parsed here (not the click objects the generator walks):
every command found by following the "Commands" sections from ``fusedge --help`` down, and every
option in its "Options" section, must appear on that command's generated page.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"


def _hook(name):
    if str(DOCS / "hooks") not in sys.path:  # as MkDocs does while it loads a hook
        sys.path.insert(0, str(DOCS / "hooks"))
    spec = importlib.util.spec_from_file_location(f"docs_hook_{name}", DOCS / "hooks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


ref = _hook("cli_reference")

SECTION = re.compile(r"^\s*(?:╭─\s*(?P<rich>[A-Za-z ]+?)\s*─|(?P<plain>[A-Z][A-Za-z ]+):\s*$)")
COMMAND_ROW = re.compile(r"^\s{0,2}(?:│\s)?([a-z][\w-]*)(?:\s{2,}|\s*│?\s*$)")
OPTION_ROW = re.compile(r"^\s{0,6}(?:│\s*)?(?:\*\s*)?(--[a-z0-9][\w-]*)")


def sections(help_text: str) -> dict[str, list[str]]:
    out, cur = {}, None
    for line in help_text.splitlines():
        m = SECTION.match(line)
        if m:
            cur = (m.group("rich") or m.group("plain")).strip().lower()
            out.setdefault(cur, [])
        elif cur is not None:
            out[cur].append(line)
    return out


def help_text(cli, path) -> str:
    code, out, err = cli(*path, "--help")
    assert code == 0, err
    return out


def walk_help(cli, path=()):
    """(path, help text) of every leaf command, found from the help texts alone."""
    text = help_text(cli, path)
    rows = sections(text).get("commands")
    if rows is None:
        return [(path, text)]
    subs = [m.group(1) for m in map(COMMAND_ROW.match, rows) if m]
    assert subs, f"no command rows parsed from `fusedge {' '.join(path)} --help`"
    found = []
    for s in subs:
        found += walk_help(cli, path + (s,))
    return found


@pytest.fixture(scope="module")
def generated():
    return {c.path: c for c in ref.commands()}


def test_every_command_and_option_is_in_the_generated_reference(cli, generated):
    leaves = walk_help(cli)
    assert len(leaves) >= 12  # the commands of this build; new ones only add
    assert {p for p, _ in leaves} == set(generated), "the generated reference and --help disagree on the commands"
    for path, text in leaves:
        page = ref.options_markdown(generated[path])
        opts = [m.group(1) for line in sections(text).get("options", []) if (m := OPTION_ROW.match(line))]
        assert "--help" in opts, f"no options parsed from `fusedge {' '.join(path)} --help`"
        for o in opts:
            assert re.search(rf"`{re.escape(o)}[ `/<]", page), f"fusedge {' '.join(path)}: {o} is missing from its page"
        usage = next(line for line in text.splitlines() if "Usage:" in line).split("Usage:", 1)[1].strip()
        assert usage in page, f"fusedge {' '.join(path)}: usage line {usage!r} not on its page"


def test_each_command_page_exists_and_is_in_the_nav(generated):
    yaml = pytest.importorskip("yaml", reason="PyYAML comes with the docs extra (make docs)")

    cfg = yaml.load((REPO / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    cfg = ref.on_config(dict(cfg))
    flat = []

    def collect(items):
        for it in items:
            if isinstance(it, dict):
                for v in it.values():
                    collect(v) if isinstance(v, list) else flat.append(v)
            else:
                flat.append(it)

    collect(cfg["nav"])
    for c in generated.values():
        assert c.page in flat, f"{c.page} not in the expanded nav"
    hand = {p.stem for p in (DOCS / "commands").glob("*.md")} - {"index"}
    slugs = {c.slug for c in generated.values()}
    assert hand <= slugs, f"docs/commands pages for no command: {sorted(hand - slugs)}"
    for stem in hand:
        text = (DOCS / "commands" / f"{stem}.md").read_text()
        assert text.count(ref.OPTIONS_MARKER) == 1, f"docs/commands/{stem}.md must hold {ref.OPTIONS_MARKER} once"


def test_a_command_without_a_page_gets_a_whole_generated_page(generated):
    c = generated[("sim", "plate")]
    page = ref.generated_page(c)
    assert page.startswith("# `fusedge sim plate`")
    assert c.help in page and "`--noise-seed <int>`" in page and "| yes |" in page  # --out is required


def test_nav_files_exist_or_are_generated_or_reserved(generated):
    yaml = pytest.importorskip("yaml", reason="PyYAML comes with the docs extra (make docs)")

    res = _hook("reserved_pages")
    api = _hook("api_reference")
    cfg = yaml.load((REPO / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    cfg["config_file_path"] = str(REPO / "mkdocs.yml")
    cfg = api.on_config(ref.on_config(dict(cfg)))
    pages = []

    def collect(items):
        for it in items:
            for v in (it.values() if isinstance(it, dict) else [it]):
                collect(v) if isinstance(v, list) else pages.append(v)

    collect(cfg["nav"])
    generated_pages = {c.page for c in generated.values()} | {api.page(n) for n in api.modules(cfg)}
    for p in pages:
        assert (DOCS / p).is_file() or p in generated_pages or p in res.RESERVED, f"nav entry {p} has no page"
    # the packages of src/fusedge each get an API page
    assert {"geometry", "io", "measure", "fuse", "sim"} <= set(api.modules(cfg))


def test_benchmark_include_demotes_headings_and_names_a_missing_file(tmp_path):
    bm = _hook("benchmarks")
    (tmp_path / "x.md").write_text("# Title\n\n```\n# not a heading\n```\n## Table\n| a |\n|---|\n| 1 |\n")
    text = bm.include("x", tmp_path)
    assert text.splitlines()[0] == "### Title" and "# not a heading" in text and "#### Table" in text
    assert "benchmarks/missing.py" in bm.include("missing", tmp_path)
    md = "A\n<!-- benchmark: x -->\n<!-- benchmark: * -->\n"
    (tmp_path / "y.md").write_text("# Y\n")

    class Cfg(dict):
        pass

    cfg = Cfg(config_file_path=str(tmp_path / "mkdocs.yml"))
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    for n in ("x", "y"):
        (tmp_path / "benchmarks" / "results" / f"{n}.md").write_text((tmp_path / f"{n}.md").read_text())
    out = bm.on_page_markdown(md, None, cfg, None)
    assert "### Title" in out and "`benchmarks/results/y.md`" in out and "#### Y" in out
    assert "`benchmarks/results/x.md`" not in out  # named files are not repeated by the '*' marker


def test_every_results_file_is_reachable_from_the_accuracy_page():
    bm = _hook("benchmarks")
    text = (DOCS / "accuracy.md").read_text()
    named = {m.group(1) for m in bm.MARKER.finditer(text)}
    assert "*" in named, "docs/accuracy.md must include the results files no marker names"
