"""Batch manifests: which parts to inspect, with which job.

Two forms:

- a CSV with the header ``part_id,image,cloud,calib`` and an optional ``kind`` column; paths are
  relative to the CSV's folder (or absolute); an empty ``kind`` is ``measure``;
- a folder of part folders: each sub-folder holding a capture (``image.png``, ``cloud.ply``,
  ``calib.json``, see :mod:`fusedge.io.capture`) is one ``measure`` part named after the folder.

Kinds: ``measure`` (:func:`fusedge.jobs.measure.measure_files`: image, cloud, calib), ``fuse``
(:func:`fusedge.jobs.fuse.fuse_files`: the image as the intensity image, the cloud projected with the
calibration), ``reconstruct-fringe`` and ``reconstruct-laser``
(:func:`fusedge.jobs.fringe.reconstruct_fringe_files`, :func:`fusedge.jobs.laser.reconstruct_laser_files`):
the ``image`` column names the folder of frames, ``cloud`` is empty and ``calib`` names FRINGE.json or
LASER.json.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass
from pathlib import Path

from fusedge.errors import InputError
from fusedge.io.capture import find_capture_files

__all__ = ["Part", "KINDS", "FRAME_KINDS", "read_batch_manifest"]

#: Kinds a batch can run, each the file-level job of one command.
KINDS = ("measure", "fuse", "reconstruct-fringe", "reconstruct-laser")
#: Kinds whose ``image`` column is a folder of frames and that take no cloud.
FRAME_KINDS = ("reconstruct-fringe", "reconstruct-laser")

_PART_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_COLUMNS = ("part_id", "image", "cloud", "calib")


@dataclass(frozen=True)
class Part:
    """One part of a batch: its id (also its folder name under ``DIR/parts/``), its job and its files."""

    part_id: str
    kind: str
    image: str
    cloud: str
    calib: str

    def inputs(self) -> dict:
        """``{"image"|"cloud"|"calib": path}`` of the inputs the kind reads (a frames kind has no cloud)."""
        if self.kind in FRAME_KINDS:
            return {"image": self.image, "calib": self.calib}
        return {"image": self.image, "cloud": self.cloud, "calib": self.calib}


def _check_id(part_id: str, where: str, path) -> str:
    if not _PART_ID.match(part_id):
        raise InputError(f"{where}: part_id {part_id!r} must be 1-128 of A-Z a-z 0-9 . _ - "
                         "(starting with a letter or digit): it names the part's folder", path)
    return part_id


def _check_kind(kind: str, where: str, path) -> str:
    kind = kind or "measure"
    if kind not in KINDS:
        raise InputError(f"{where}: unknown kind {kind!r} (choose {', '.join(KINDS)})", path)
    return kind


def _from_csv(p: Path) -> list[Part]:
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("manifest is not UTF-8 text", p) from None
    rows = [r for r in csv.reader(text.splitlines()) if r and any(v.strip() for v in r)]
    if not rows:
        raise InputError("manifest is empty", p)
    header = [h.strip() for h in rows[0]]
    if header[:4] != list(_COLUMNS) or header[4:] not in ([], ["kind"]):
        raise InputError(f"manifest CSV must start with the header {','.join(_COLUMNS)}[,kind], got {','.join(header)}", p)
    parts = []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise InputError(f"line {i}: expected {len(header)} values, got {len(r)}", p)
        v = [x.strip() for x in r]
        where = f"line {i}"
        kind = _check_kind(v[4] if len(v) > 4 else "", where, p)
        files = []
        for what, rel in zip(("image", "cloud", "calib"), v[1:4]):
            if what == "cloud" and kind in FRAME_KINDS:
                if rel:
                    raise InputError(f"{where}: kind {kind} reads no cloud (leave the cloud column empty; "
                                     "the image column names the folder of frames)", p)
                files.append("")
                continue
            if not rel:
                raise InputError(f"{where}: empty {what} path", p)
            files.append(str((p.parent / rel).resolve()))
        parts.append(Part(_check_id(v[0], where, p), kind, *files))
    return parts


def _from_folder(p: Path) -> list[Part]:
    parts = []
    for sub in sorted(q for q in p.iterdir() if q.is_dir() and not q.name.startswith(".")):
        files = find_capture_files(sub)
        if files:
            parts.append(Part(_check_id(sub.name, f"folder {sub.name}", p), "measure",
                              *(str(f.resolve()) for f in files)))
    if not parts:
        raise InputError("no part folders (each with image.png, cloud.ply, calib.json) found", p)
    return parts


def read_batch_manifest(path: str | os.PathLike) -> list[Part]:
    """The parts a manifest lists, in its order (the production order of the run charts).

    Raises
    ------
    InputError
        Missing manifest, bad header, a line with the wrong number of values, an empty path, a
        part_id that cannot name a folder or that repeats, an unknown kind (naming the line).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "m.csv").write_text("part_id,image,cloud,calib\\nP1,a/image.png,a/cloud.ply,a/calib.json\\n")
    >>> [(p.part_id, p.kind, pathlib.Path(p.cloud).name) for p in read_batch_manifest(d / "m.csv")]
    [('P1', 'measure', 'cloud.ply')]
    """
    p = Path(path)
    if not p.exists():
        raise InputError("manifest not found", p)
    parts = _from_folder(p) if p.is_dir() else _from_csv(p)
    if not parts:
        raise InputError("manifest lists no parts", p)
    seen: dict[str, int] = {}
    for k, part in enumerate(parts):
        key = part.part_id.lower()  # folders must differ on case-insensitive file systems too
        if key in seen:
            raise InputError(f"part_id {part.part_id!r} appears twice (parts {seen[key] + 1} and {k + 1})", p)
        seen[key] = k
    return parts
