"""Shared by the hooks: expand one nav entry into a section of generated pages."""

from __future__ import annotations


def expand_nav(items: list, index: str, entries: list[dict]) -> list:
    """Replace every nav entry whose value is ``index`` by ``[{"Overview": index}] + entries``."""
    out = []
    for item in items:
        if isinstance(item, dict):
            (title, value), = item.items()
            if value == index:
                value = [{"Overview": index}] + entries
            elif isinstance(value, list):
                value = expand_nav(value, index, entries)
            out.append({title: value})
        else:
            out.append(item)
    return out
