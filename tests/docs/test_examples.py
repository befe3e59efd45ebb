"""Every fenced code example in README.md and docs/ runs, and prints what the page shows.

The runner is tests/docs/examples.py (its docstring has the rules); ``python tests/docs/examples.py
--update FILE`` writes the real output of the examples into a page.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
spec = importlib.util.spec_from_file_location("docs_examples", HERE / "examples.py")
ex = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = ex
spec.loader.exec_module(ex)

PAGES = [p for p in ex.doc_files() if any(b.lang in ex.RUNNABLE | ex.MUST_MARK for b in ex.blocks(p))]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ex.REPO)) for p in PAGES])
def test_page_examples_run_and_print_what_the_page_shows(page):
    skipped: list[str] = []
    problems = ex.check_page(page, skipped)
    assert not problems, "\n\n".join(problems)
    if skipped:
        pytest.skip("; ".join(skipped))


def test_the_pages_have_examples_to_run():
    names = {p.relative_to(ex.REPO).as_posix() for p in PAGES}
    assert {"README.md", "docs/getting-started.md", "docs/commands/measure.md"} <= names


# --- the runner itself: it must fail when a page is wrong -------------------------------------------
def _page(tmp_path, text):
    p = tmp_path / "page.md"
    p.write_text(text)
    return p


def test_runner_masks_numbers_but_not_words(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "REPO", tmp_path)
    ok = _page(tmp_path, "```console\n$ echo 'took 1.5 s, 3 holes'\ntook 0.2 s, 7 holes\n```\n")
    assert ex.check_page(ok) == []
    bad = _page(tmp_path, "```console\n$ echo 'took 1.5 s, 3 holes'\ntook 0.2 s, 7 lines\n```\n")
    (problem,) = ex.check_page(bad)
    assert "printed something else" in problem and "lines" in problem


def test_runner_reports_a_failing_command_and_an_unmarked_shell_block(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "REPO", tmp_path)
    (problem,) = ex.check_page(_page(tmp_path, "```console\n$ exit 4\n```\n"))
    assert "exited 4" in problem
    (problem,) = ex.check_page(_page(tmp_path, "```bash\nls\n```\n"))
    assert "mark it" in problem
    assert ex.check_page(_page(tmp_path, "<!-- not run: an example -->\n```bash\nexit 1\n```\n")) == []


def test_runner_elision_titles_and_python(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "REPO", tmp_path)
    text = ('```toml title="a.toml"\nx = 1\n```\n\n'
            "```python\nfrom pathlib import Path\nassert Path('a.toml').read_text() == 'x = 1\\n'\n"
            "Path('b.txt').write_text('1\\n2\\n3\\n4\\n')\n```\n\n"
            "```console\n$ cat b.txt\n1\n...\n4\n```\n")
    assert ex.check_page(_page(tmp_path, text)) == []
    (problem,) = ex.check_page(_page(tmp_path, "```python\nraise ValueError('boom')\n```\n"))
    assert "ValueError: boom" in problem


def test_readme_demo_output_is_the_one_getting_started_runs():
    readme, guide = ex.demo_block(ex.REPO / "README.md"), ex.demo_block(ex.REPO / "docs/getting-started.md")
    assert readme.not_run and guide.not_run is None
    assert ex.same_but_timings(readme.lines, guide.lines), \
        "README.md's demo output differs from docs/getting-started.md's: run tests/docs/examples.py --update"
    assert not ex.same_but_timings(["took 1.5 s, D = 3.5 mm"], ["took 2.5 s, D = 3.6 mm"])
    assert ex.same_but_timings(["took 1.5 s, 450 ms"], ["took 2.5 s, 1665 ms"])
