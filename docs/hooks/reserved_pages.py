"""MkDocs hook: pages that other branches write.

The nav names them so that the site's structure is fixed; until a branch with the page is merged,
the build generates a one-line stand-in (no file in the repository, so merging the real page never
conflicts) and logs it at INFO level.
"""

from __future__ import annotations

import logging

log = logging.getLogger("mkdocs.hooks.reserved_pages")

RESERVED = {
    "measure.md": "Measuring holes and critical dimensions",
    "fuse.md": "Fusing range and intensity edge maps",
    "reconstruct.md": "Reconstruction: laser stripes and fringe projection",
    "calibration.md": "Calibrating your own rig",
    "report.md": "The inspection report, recipes and exports",
    "batch.md": "Batch runs on Dask",
    "architecture.md": "Architecture",
    "troubleshooting-errors.md": "Error messages",
}


def on_files(files, config, **kwargs):
    from mkdocs.structure.files import File

    for uri, title in RESERVED.items():
        if files.get_file_from_path(uri) is None:
            log.info("docs/%s is not in this branch: a stand-in page is generated", uri)
            files.append(File.generated(
                config, uri, content=f"# {title}\n\nThis page is not part of this build of the documentation.\n"))
    return files
