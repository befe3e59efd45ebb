"""MkDocs hook: the API reference, one page per fusedge package, rendered from the docstrings.

The packages and top-level modules of ``src/fusedge`` are listed at build time, so a new stage
package gets its page without an edit here. The nav entry ``API reference: api/index.md`` in
mkdocs.yml is expanded into one entry per page. The pages hold only ``::: fusedge.<name>``
directives: the text is mkdocstrings' rendering of the docstrings (with their doctested Examples).
"""

from __future__ import annotations

from pathlib import Path

from _nav import expand_nav  # docs/hooks/ is on sys.path while MkDocs loads a hook

INDEX = "api/index.md"
SKIP = {"cli"}  # the commands have their own generated reference


def modules(config) -> list[str]:
    src = Path(config["config_file_path"]).resolve().parent / "src" / "fusedge"
    names = []
    for p in sorted(src.iterdir()):
        if p.name.startswith("_") or p.name in SKIP:
            continue
        if p.is_dir() and (p / "__init__.py").is_file():
            names.append(p.name)
        elif p.suffix == ".py":
            names.append(p.stem)
    return names


def page(name: str) -> str:
    return f"api/{name}.md"


def content(name: str) -> str:
    return (f"# `fusedge.{name}`\n\n"
            f"::: fusedge.{name}\n"
            f"    options:\n"
            f"      show_submodules: true\n")


def on_config(config, **kwargs):
    names = modules(config)
    if config.get("nav"):
        config["nav"] = expand_nav(config["nav"], INDEX, [{f"fusedge.{n}": page(n)} for n in names])
    return config


def on_files(files, config, **kwargs):
    from mkdocs.structure.files import File

    for n in modules(config):
        if files.get_file_from_path(page(n)) is None:
            files.append(File.generated(config, page(n), content=content(n)))
    return files
