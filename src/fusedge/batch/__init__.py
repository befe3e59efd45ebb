"""Batch inspection on Dask distributed: many parts, the same file-level jobs, the line's statistics.

``fusedge.batch.run(manifest, recipe, out)`` runs every part of a manifest (one Dask task per part,
carrying paths; each task calls the part's job from :mod:`fusedge.jobs`), resumes where a previous
run stopped, and writes ``results.csv``, ``results.parquet``, ``summary.json`` and ``report.html``.
"""

from fusedge.batch.manifest import KINDS, Part, read_batch_manifest
from fusedge.batch.runner import run

__all__ = ["KINDS", "Part", "read_batch_manifest", "run"]
