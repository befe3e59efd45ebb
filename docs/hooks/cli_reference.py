"""MkDocs hook: the command reference, generated from the CLI itself at build time.

Every command of ``fusedge`` (walked from the Typer application, so a new command appears without
any edit here) gets a page ``commands/<path>.md``:

* where ``docs/commands/<path>.md`` exists (prose and a real example written by hand), the line
  ``<!-- cli-options -->`` in it is replaced by the command's usage line and option table;
* where it does not, the whole page is generated (help text, usage, options).

``<!-- cli-commands -->`` anywhere in the docs becomes the table of all commands, and the nav entry
``Commands: commands/index.md`` in mkdocs.yml is expanded into one entry per command.

The functions without ``on_`` prefix are used by tests/docs/ as well.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from _nav import expand_nav  # docs/hooks/ is on sys.path while MkDocs loads a hook

log = logging.getLogger("mkdocs.hooks.cli_reference")

OPTIONS_MARKER = "<!-- cli-options -->"
COMMANDS_MARKER = "<!-- cli-commands -->"
INDEX = "commands/index.md"


@dataclass(frozen=True)
class Option:
    names: str  # e.g. "--image <path>" or "pairs_csv <path>"
    help: str
    kind: str  # "option" or "argument"
    required: bool
    flags: tuple[str, ...]  # every spelling: ("--image",) or ("pairs_csv",)


@dataclass(frozen=True)
class Command:
    path: tuple[str, ...]  # ("sim", "plate")
    usage: str
    help: str
    short_help: str
    options: tuple[Option, ...]

    @property
    def name(self) -> str:
        return "fusedge " + " ".join(self.path)

    @property
    def slug(self) -> str:
        return "-".join(self.path)

    @property
    def page(self) -> str:
        return f"commands/{self.slug}.md"


def _context_class(cmd):
    """The Context class of the click the CLI is built on (Typer may vendor its own)."""
    cls = getattr(cmd, "context_class", None)
    if cls is None:  # pragma: no cover - every click command has one
        import click

        cls = click.Context
    return cls


def commands() -> list[Command]:
    """Every leaf command of ``fusedge``, sorted by name."""
    import typer

    from fusedge.cli.app import app

    root = typer.main.get_command(app)
    Ctx = _context_class(root)
    out: list[Command] = []

    def walk(cmd, ctx, path):
        subs = getattr(cmd, "commands", None)
        if subs is not None:
            for name in subs:
                sub = subs[name]
                if getattr(sub, "hidden", False):
                    continue
                walk(sub, Ctx(sub, info_name=name, parent=ctx), path + (name,))
            return
        opts = []
        for p in cmd.get_params(ctx):
            if getattr(p, "hidden", False):
                continue
            rec = p.get_help_record(ctx)
            if rec is None:  # arguments have no help record in upstream click
                names, text = p.name.upper(), getattr(p, "help", None) or ""
            else:
                names, text = rec
            kind = getattr(p, "param_type_name", "option")
            flags = tuple(p.opts) + tuple(getattr(p, "secondary_opts", ()) or ())
            opts.append(Option(names=names, help=text, kind=kind,
                               required=bool(getattr(p, "required", False)), flags=flags))
        help_text = (cmd.help or "").strip()
        short = help_text.split("\n\n")[0]
        usage = cmd.get_usage(ctx).strip()
        if usage.lower().startswith("usage:"):
            usage = usage[len("usage:"):].strip()
        out.append(Command(path=path, usage=usage, help=help_text, short_help=short, options=tuple(opts)))

    walk(root, Ctx(root, info_name="fusedge"), ())
    return sorted(out, key=lambda c: c.path)


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def options_markdown(cmd: Command) -> str:
    """The usage line and the option table of one command (Markdown)."""
    lines = ["```text", cmd.usage, "```", ""]
    args = [o for o in cmd.options if o.kind == "argument"]
    opts = [o for o in cmd.options if o.kind != "argument"]
    for title, group in (("Arguments", args), ("Options", opts)):
        if not group:
            continue
        lines += [f"**{title}**", "", "| name | required | meaning |", "|---|---|---|"]
        for o in group:
            lines.append(f"| `{_cell(o.names)}` | {'yes' if o.required else ''} | {_cell(o.help)} |")
        lines.append("")
    return "\n".join(lines)


def generated_page(cmd: Command) -> str:
    """A whole page for a command that has no hand-written page."""
    return f"# `{cmd.name}`\n\n{cmd.help}\n\n{options_markdown(cmd)}\n"


def commands_table(cmds: list[Command]) -> str:
    lines = ["| command | what it does |", "|---|---|"]
    for c in cmds:
        lines.append(f"| [`{c.name}`]({c.slug}.md) | {_cell(c.short_help)} |")
    return "\n".join(lines) + "\n"


# --- MkDocs events ----------------------------------------------------------------------------------
_CACHE: dict[str, list[Command]] = {}


def _cmds() -> list[Command]:
    if "cmds" not in _CACHE:
        _CACHE["cmds"] = commands()
    return _CACHE["cmds"]


def on_startup(**kwargs):
    _CACHE.clear()


def on_config(config, **kwargs):
    """Expand the nav entry that points at commands/index.md into one entry per command."""
    _CACHE.clear()
    cmds = _cmds()
    if config.get("nav"):
        config["nav"] = expand_nav(config["nav"], INDEX, [{c.name: c.page} for c in cmds])
    return config


def on_files(files, config, **kwargs):
    from mkdocs.structure.files import File

    for c in _cmds():
        if files.get_file_from_path(c.page) is None:
            files.append(File.generated(config, c.page, content=generated_page(c)))
    return files


def on_page_markdown(markdown, page, config, files, **kwargs):
    if COMMANDS_MARKER in markdown:
        # links relative to the page that holds the table
        prefix = "" if page.file.src_uri.startswith("commands/") else "commands/"
        table = commands_table(_cmds())
        if prefix:
            table = table.replace("](", "](" + prefix)
        markdown = markdown.replace(COMMANDS_MARKER, table)
    if OPTIONS_MARKER in markdown:
        uri = page.file.src_uri
        match = [c for c in _cmds() if c.page == uri]
        if not match:
            log.warning("%s has %s but is not the page of any fusedge command", uri, OPTIONS_MARKER)
        else:
            markdown = markdown.replace(OPTIONS_MARKER, options_markdown(match[0]))
    elif page.file.src_uri.startswith("commands/") and page.file.src_uri != INDEX \
            and not page.file.generated_by:
        log.warning("%s has no %s line: its options would not be shown", page.file.src_uri, OPTIONS_MARKER)
    return markdown


def on_post_build(config, **kwargs):
    uris = {c.page for c in _cmds()}
    hand = {p.relative_to(Path(config["docs_dir"])).as_posix()
            for p in (Path(config["docs_dir"]) / "commands").glob("*.md")}
    for stale in sorted(hand - uris - {INDEX}):
        log.warning("docs/%s describes no existing fusedge command", stale)
