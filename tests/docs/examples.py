"""Run the fenced code examples of the documentation (README.md and docs/**/*.md).

Runnable blocks:

* ```` ```console ````: a shell session. Each line starting with ``$ `` is a command (continued by
  a trailing backslash); the lines after it, up to the next command, are its expected output
  (stdout and stderr together, as a terminal shows them). Every command must exit 0 (show a
  failing command's code with ``; echo "exit $?"``). The output must match line by line with every
  number masked (numbers and timings are checked by the tests and benchmarks, not here; the
  ``--update`` mode below writes the real numbers in). A line ``...`` matches any number of lines.
* ```` ```python ````: run with ``exec``, one namespace per page, in the same folder.
* a data block with a title (```` ```toml title="part.toml" ````) is written to that file first, so
  that the commands after it can read it.

All blocks of one page run in order in one temporary folder (``work/``), so a block can use what an
earlier one wrote; ``../shared`` there is the repository's ``../shared`` (the real data), when present.

A block that cannot run here (it installs, needs the user's own rig, a cluster, ...) is marked by the
line ``<!-- not run: REASON -->`` right before its fence. Blocks in other languages (text, json, toml,
csv, ...) are data, not code.

``python tests/docs/examples.py --update FILE...`` reruns the pages and writes the real output into
their console blocks (and copies the demo's output from docs/getting-started.md into README.md,
where it is not run twice).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RUNNABLE = {"console", "python"}
MUST_MARK = {"bash", "sh", "shell", "py", "pycon", "shell-session"}  # use console/python or mark them
NOT_RUN = re.compile(r"^<!-- not run: (.+?) -->\s*$")
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)(.*)$")
TITLE = re.compile(r'title="([^"]+)"')
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


@dataclass
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    lines: list[str]  # the block's content
    not_run: str | None = None  # the reason, when marked
    indent: str = ""
    title: str | None = None  # title="NAME": a data block is written to the file NAME first

    @property
    def where(self) -> str:
        try:
            return f"{self.path.relative_to(REPO)}:{self.line}"
        except ValueError:
            return f"{self.path}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """Every fenced block of a Markdown file."""
    text = path.read_text(encoding="utf-8").splitlines()
    out, i = [], 0
    while i < len(text):
        m = FENCE.match(text[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m.group(1), m.group(2), m.group(3).lower()
        title = TITLE.search(m.group(4))
        j = i + 1
        while j < len(text) and not text[j].strip().startswith(fence):
            j += 1
        prev = next((text[k] for k in range(i - 1, -1, -1) if text[k].strip()), "")
        mark = NOT_RUN.match(prev.strip())
        body = [ln[len(indent):] if ln.startswith(indent) else ln.lstrip() for ln in text[i + 1:j]]
        out.append(Block(path, i + 1, lang, body, mark.group(1) if mark else None, indent,
                         title.group(1) if title else None))
        i = j + 1
    return out


@dataclass
class Command:
    command: str
    raw: list[str]  # the command's lines as written ("$ ..." and its continuations)
    expected: list[str] = field(default_factory=list)


def session(block: Block) -> list[Command]:
    """The commands of a console block and the output each one shows."""
    cmds: list[Command] = []
    lines = iter(block.lines)
    for ln in lines:
        if ln.startswith("$ "):
            cmd, raw = ln[2:], [ln]
            while cmd.endswith("\\"):
                nxt = next(lines, "")
                raw.append(nxt)
                cmd = cmd[:-1] + " " + nxt.strip()
            cmds.append(Command(cmd, raw))
        elif cmds:
            cmds[-1].expected.append(ln)
        elif ln.strip():
            raise ValueError(f"{block.where}: console block text before its first '$ ' command: {ln!r}")
    if not cmds:
        raise ValueError(f"{block.where}: console block with no '$ ' command")
    return cmds


TIMING = re.compile(NUMBER.pattern + r"(?=\s?(?:ms|s)\b)")


def same_but_timings(a: list[str], b: list[str]) -> bool:
    """Equal line by line, except for numbers followed by a time unit (s, ms)."""
    return [TIMING.sub("#", x.rstrip()) for x in a] == [TIMING.sub("#", x.rstrip()) for x in b]


def skeleton(line: str) -> str:
    return NUMBER.sub("#", line.rstrip())


def match(expected: list[str], actual: list[str]) -> str | None:
    """None when ``actual`` shows what ``expected`` shows (numbers masked, ``...`` any lines)."""
    exp = [skeleton(x) for x in expected]
    act = [skeleton(x) for x in actual]
    while exp and not exp[-1]:
        exp.pop()
    while act and not act[-1]:
        act.pop()
    if "..." not in exp:
        if exp == act:
            return None
    else:
        k = exp.index("...")
        head, tail = exp[:k], exp[k + 1:]
        if "..." in tail:
            raise ValueError("one '...' per command output")
        if act[:len(head)] == head and (not tail or act[-len(tail):] == tail) and len(act) >= len(head) + len(tail):
            return None
    import difflib

    return "\n".join(difflib.unified_diff(exp, act, "documented (numbers masked)", "actual", lineterm=""))


@dataclass
class Run:
    command: Command
    returncode: int
    output: list[str]


class Page:
    """Runs the blocks of one page in one temporary folder."""

    def __init__(self, path: Path):
        self.path = path
        self.tmp = Path(tempfile.mkdtemp(prefix="fusedge-docs-"))
        self.work = self.tmp / "work"
        self.work.mkdir()
        shared = shared_dir()
        self.has_shared = shared is not None
        if shared is not None:
            (self.tmp / "shared").symlink_to(shared)
        self.namespace: dict = {"__name__": "__docs__"}
        bindir = str(Path(sys.executable).parent)
        self.env = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get("PATH", ""),
                        COLUMNS="100", NO_COLOR="1", TERM="dumb")

    def close(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def run_console(self, block: Block) -> list[Run]:
        runs = []
        for c in session(block):
            p = subprocess.run(["bash", "-c", c.command], cwd=self.work, env=self.env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
            runs.append(Run(c, p.returncode, p.stdout.splitlines()))
        return runs

    def write_file(self, block: Block) -> None:
        target = (self.work / block.title).resolve()
        if self.work.resolve() not in target.parents:
            raise ValueError(f"{block.where}: title {block.title!r} leaves the example folder")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text("\n".join(block.lines) + "\n", encoding="utf-8")

    def run_python(self, block: Block) -> None:
        code = compile("\n".join(block.lines), block.where, "exec")
        old = Path.cwd()
        os.chdir(self.work)
        try:
            exec(code, self.namespace)
        finally:
            os.chdir(old)


def shared_dir() -> Path | None:
    """The real data's ``shared/`` folder: ``../shared`` beside the repository, or $FUSEDGE_SHARED_DIR."""
    for d in (os.environ.get("FUSEDGE_SHARED_DIR"), REPO.parent / "shared"):
        if d and (Path(d) / "data").is_dir():
            return Path(d).resolve()
    return None


def needs_shared(block: Block) -> bool:
    return any("../shared/" in ln for ln in block.lines)


def doc_files() -> list[Path]:
    docs = sorted(p for p in (REPO / "docs").rglob("*.md") if "hooks" not in p.parts)
    return [REPO / "README.md"] + docs


def check_page(path: Path, skipped: list[str] | None = None) -> list[str]:
    """Run every runnable block of ``path``; return the problems found (empty: all good).

    Blocks that read ``../shared/`` are skipped when the real data is not there (listed in ``skipped``).
    """
    problems = []
    page = Page(path)
    try:
        for b in blocks(path):
            if b.not_run is not None:
                continue
            if b.lang in RUNNABLE and needs_shared(b) and not page.has_shared:
                if skipped is not None:
                    skipped.append(f"{b.where}: needs ../shared/data (not present)")
                continue
            if b.lang in MUST_MARK:
                problems.append(f"{b.where}: a '{b.lang}' block: write it as console/python, or mark it "
                                f"'<!-- not run: REASON -->'")
                continue
            if b.lang not in RUNNABLE and b.title:
                page.write_file(b)
            elif b.lang == "console":
                for r in page.run_console(b):
                    if r.returncode != 0:
                        problems.append(f"{b.where}: `{r.command.command}` exited {r.returncode}:\n"
                                        + "\n".join(r.output[-15:]))
                        return problems  # later blocks depend on this one
                    diff = match(r.command.expected, r.output)
                    if diff:
                        problems.append(f"{b.where}: `{r.command.command}` printed something else:\n{diff}")
            elif b.lang == "python":
                try:
                    page.run_python(b)
                except Exception as e:  # report which block, then stop the page
                    problems.append(f"{b.where}: python block raised {type(e).__name__}: {e}")
                    return problems
    finally:
        page.close()
    return problems


def update_page(path: Path) -> int:
    """Rerun ``path`` and write the real output into its console blocks; returns commands updated."""
    text = path.read_text(encoding="utf-8").splitlines()
    page = Page(path)
    edits = []  # (first line index, last line index exclusive, new lines)
    try:
        for b in blocks(path):
            if b.not_run is not None or (b.lang in RUNNABLE and needs_shared(b) and not page.has_shared):
                continue
            if b.lang not in RUNNABLE and b.title:
                page.write_file(b)
                continue
            if b.lang == "python":
                page.run_python(b)
                continue
            if b.lang != "console":
                continue
            new = []
            for r in page.run_console(b):
                if r.returncode != 0:
                    raise SystemExit(f"{b.where}: `{r.command.command}` exited {r.returncode}:\n"
                                     + "\n".join(r.output[-15:]))
                out = r.output
                if "..." in [x.strip() for x in r.command.expected]:
                    k = [x.strip() for x in r.command.expected].index("...")
                    n_tail = len(r.command.expected) - k - 1
                    out = out[:k] + ["..."] + (out[len(out) - n_tail:] if n_tail else [])
                new += r.command.raw
                new += out
            edits.append((b.line, b.line + len(b.lines), [b.indent + x if x else x for x in new]))
    finally:
        page.close()
    for start, stop, new in reversed(edits):
        text[start:stop] = new
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return len(edits)


def demo_block(path: Path) -> Block:
    """The block that runs `fusedge demo` (README.md shows the one docs/getting-started.md runs)."""
    (b,) = [b for b in blocks(path) if b.lang == "console" and b.lines and b.lines[0].startswith("$ fusedge demo")]
    return b


def sync_readme_demo() -> None:
    """Copy docs/getting-started.md's demo block (which runs) into README.md (where it does not)."""
    readme, guide = REPO / "README.md", REPO / "docs" / "getting-started.md"
    r, g = demo_block(readme), demo_block(guide)
    lines = readme.read_text(encoding="utf-8").splitlines()
    lines[r.line:r.line + len(r.lines)] = g.lines
    readme.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    args = sys.argv[1:]
    if not args or args[0] not in ("--update", "--check"):
        raise SystemExit("usage: python tests/docs/examples.py --update|--check FILE...")
    files = [Path(a).resolve() for a in args[1:]] or doc_files()
    bad = 0
    for f in files:
        if args[0] == "--update":
            try:
                print(f"{f.relative_to(REPO)}: {update_page(f)} console block(s) rewritten")
            except SystemExit as e:  # a command failed: say so, leave the page as it is, go on
                bad += 1
                print(f"{f.relative_to(REPO)}: not rewritten: {e}")
        else:
            probs = check_page(f)
            bad += len(probs)
            print(f"{f.relative_to(REPO)}: " + ("ok" if not probs else "\n".join(probs)))
    if args[0] == "--update":
        sync_readme_demo()
    sys.exit(1 if bad else 0)
