"""The validation layer: every check a command or a file-level job makes before it starts work.

One place for the checks of the boundary (``docs/troubleshooting-errors.md`` lists their messages):

- paths: :func:`out_folder` / :func:`out_file` (the output can be created and written: checked before
  any work), :func:`in_file` / :func:`in_folder` (an input exists and is readable);
- numbers: :func:`number` (a number, finite, in range, with its unit), :func:`choice`, :func:`image_size`;
- sizes: :func:`check_memory` (an allocation that scales with an option, refused beyond
  :func:`memory_limit_bytes`), :func:`check_disk` (the free space an output needs);
- measure settings: :data:`MEASURE_SETTINGS`, the schema of ``MeasureConfig`` and of a recipe's
  ``[settings]`` (:func:`check_settings`: unknown keys, types, ranges, units);
- :func:`library_stderr`: what C libraries (libpng, OpenCV) print on stderr while decoding, captured.

Every failure raises :class:`~fusedge.errors.InputError`. A Python argument is named in backticks
(``` `pitch_mm` must be >= 0.01 mm ```), which the CLI shows as its option (``--pitch``); a recipe key
is named as written in the recipe (``[settings] max_grid_cells = 0``). Imports nothing but the
standard library and :mod:`fusedge.errors` (the ground floor: every layer may use it).
"""

from __future__ import annotations

import math
import numbers
import os
import re
import shutil
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from fusedge.errors import InputError

__all__ = [
    "MEMORY_LIMIT_ENV", "MAX_IMAGE_SIDE_PX", "MAX_IMAGE_PIXELS", "MEASURE_SETTINGS", "FUSION_OPTIONS", "Rule",
    "memory_limit_bytes", "check_memory", "check_disk", "memory_size", "number", "choice", "image_size",
    "out_folder", "out_file", "out_paths", "in_file", "in_folder", "check_settings", "library_stderr", "human_bytes",
]

#: Environment variable overriding the memory limit (MB); default: half the machine's memory.
MEMORY_LIMIT_ENV = "FUSEDGE_MEMORY_LIMIT_MB"
#: A simulated image's side and area (px): enough for any industrial camera (a 50 MP sensor is
#: 8192 x 6144), small enough that a typo (``--width 20000 --height 20000``) is refused at once.
MAX_IMAGE_SIDE_PX = 16384
MAX_IMAGE_PIXELS = 64_000_000


def human_bytes(n: float) -> str:
    """``n`` bytes as ``12.3 MB`` / ``4.1 GB`` (powers of 1000, as disks and ``df -H`` count)."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} PB"  # pragma: no cover


def memory_limit_bytes() -> int:
    """The largest allocation fusedge starts: ``$FUSEDGE_MEMORY_LIMIT_MB`` MB, else half the machine's memory."""
    env = os.environ.get(MEMORY_LIMIT_ENV)
    if env:
        try:
            mb = float(env)
        except ValueError:
            raise InputError(f"must be a number of MB, got {env!r}", MEMORY_LIMIT_ENV) from None
        if not (math.isfinite(mb) and mb > 0):
            raise InputError(f"must be a number of MB > 0, got {env!r}", MEMORY_LIMIT_ENV)
        return int(mb * 1e6)
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        total = 8 * 10**9
    return int(total // 2)


def check_memory(n_bytes: float, what: str, name: str | None = None) -> None:
    """Refuse an allocation of about ``n_bytes`` (``what`` says of what, in the user's words) beyond
    :func:`memory_limit_bytes`; ``name``: the argument or file the size comes from."""
    limit = memory_limit_bytes()
    if not n_bytes <= limit:
        raise InputError(f"{what} needs about {human_bytes(n_bytes)} of memory, more than the limit of "
                         f"{human_bytes(limit)} (half the machine's memory; {MEMORY_LIMIT_ENV} sets it)", name)


def _existing_ancestor(p: Path) -> Path:
    a = p
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def check_disk(out: str | os.PathLike, n_bytes: float, what: str) -> None:
    """Refuse to start when the file system of ``out`` has less than ``n_bytes`` free (an estimate
    of the output's size, ``what`` describes it)."""
    a = _existing_ancestor(Path(os.path.abspath(out)))
    try:
        free = shutil.disk_usage(a).free
    except OSError:  # pragma: no cover - cannot tell: the write itself will say
        return
    if n_bytes > free:
        raise InputError(f"{what} needs about {human_bytes(n_bytes)} of disk space, only {human_bytes(free)} "
                         "free there", out)


# --- numbers ---------------------------------------------------------------------------------------


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def number(value, name: str, *, ge=None, gt=None, le=None, lt=None, unit: str = "", integer: bool = False,
           optional: bool = False, where: str | None = None, path=None):
    """``value`` checked: a number (an integer with ``integer``), finite, within the bounds, else an
    InputError naming ``name`` (in backticks, or as ``where name = value`` for a file's key).

    Returns the value as ``int`` / ``float`` (``None`` passes with ``optional``).
    """
    if value is None and optional:
        return None
    u = f" {unit}" if unit else ""
    bounds = [f">= {_fmt(ge)}" if ge is not None else None, f"> {_fmt(gt)}" if gt is not None else None,
              f"<= {_fmt(le)}" if le is not None else None, f"< {_fmt(lt)}" if lt is not None else None]
    rng = " and ".join(b for b in bounds if b)
    kind = "an integer" if integer else "a number"
    rule = f"{kind}{' ' + rng if rng else ''}{u}"

    def bad():
        if where is not None:
            return InputError(f"{where} {name} = {value!r}: must be {rule}", path)
        return InputError(f"`{name}` must be {rule}, got {value!r}", path)

    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise bad()
    if integer:
        if isinstance(value, numbers.Integral):
            v = int(value)
        elif math.isfinite(value) and float(value).is_integer():
            v = int(value)
        else:
            raise bad()
    else:
        v = float(value)
        if not math.isfinite(v):
            raise bad()
    if ((ge is not None and not v >= ge) or (gt is not None and not v > gt) or (le is not None and not v <= le)
            or (lt is not None and not v < lt)):
        raise bad()
    return v


def choice(value, name: str, choices, *, where: str | None = None, path=None):
    """``value`` one of ``choices``, else an InputError listing them."""
    if value in choices and isinstance(value, str) == isinstance(next(iter(choices)), str):
        return value
    opts = ", ".join(map(str, choices))
    if where is not None:
        raise InputError(f"{where} {name} = {value!r}: must be one of {opts}", path)
    raise InputError(f"`{name}` must be one of {opts}, got {value!r}", path)


def image_size(value, name: str = "image_size", *, min_px: int = 16) -> tuple[int, int]:
    """(W, H) of an image to create: two integers in [``min_px``, :data:`MAX_IMAGE_SIDE_PX`], at most
    :data:`MAX_IMAGE_PIXELS` pixels."""
    try:
        w, h = value
    except (TypeError, ValueError):
        raise InputError(f"`{name}` must be (W, H), got {value!r}") from None
    w = number(w, name, integer=True, ge=min_px, le=MAX_IMAGE_SIDE_PX, unit="px")
    h = number(h, name, integer=True, ge=min_px, le=MAX_IMAGE_SIDE_PX, unit="px")
    if w * h > MAX_IMAGE_PIXELS:
        raise InputError(f"`{name}` {w} x {h} is {w * h / 1e6:.0f} MP, more than the {MAX_IMAGE_PIXELS / 1e6:.0f} MP "
                         "a simulated image may have")
    return w, h


def memory_size(value, name: str, *, min_bytes: int = 100 * 10**6) -> int:
    """A memory size as a user writes it (``2GiB``, ``500 MB``, ``4e9``) in bytes, read as Dask reads it
    (:func:`dask.utils.parse_bytes`, imported only here), at least ``min_bytes``, else an InputError
    naming ``name``."""
    from dask.utils import parse_bytes

    try:
        n = parse_bytes(value)
    except (ValueError, TypeError):
        n = 0
    if not n >= min_bytes:
        raise InputError(f"{name} must be a size of at least {human_bytes(min_bytes)} such as 2GiB or 500MB, "
                         f"got {value!r}")
    return int(n)


# --- paths -----------------------------------------------------------------------------------------


def _creatable(p: Path, what: str) -> None:
    """``p`` (absent) can be created: its nearest existing ancestor is a writable folder."""
    a = p.parent
    while not a.exists() and a != a.parent:
        a = a.parent
    if not a.is_dir():
        raise InputError(f"cannot create the {what}: {a} is a file, not a folder", p)
    if not os.access(a, os.W_OK | os.X_OK):
        raise InputError(f"cannot create the {what}: {a} is not writable", p)


def out_folder(path, name: str = "out_dir") -> Path:
    """Check before any work that the output folder ``path`` is a folder, or can be created, and is
    writable; returns it as a Path."""
    if path is None or str(path) == "":
        raise InputError(f"`{name}` must be a folder, got {path!r}")
    p = Path(path)
    if p.exists() or p.is_symlink():
        if not p.is_dir():
            raise InputError(f"`{name}` must be a folder; this is an existing file", p)
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError("the output folder is not writable", p)
    else:
        _creatable(p, "output folder")
    return p


def out_file(path, name: str = "out") -> Path:
    """Check before any work that the output file ``path`` can be written (not a folder; its folder
    exists or can be created, and is writable)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"`{name}` must be a file name; this is a folder", p)
    if p.exists():
        if not os.access(p.parent, os.W_OK | os.X_OK):
            raise InputError("cannot replace the file: its folder is not writable", p)
    else:
        _creatable(p, "file")
    return p


def out_paths(*, files=(), folders=()) -> None:
    """:func:`out_file` for each ``(name, path)`` of ``files``, :func:`out_folder` for ``folders``
    (a None path is skipped)."""
    for name, p in files:
        if p is not None:
            out_file(p, name)
    for name, p in folders:
        if p is not None:
            out_folder(p, name)


def in_file(path, what: str = "file") -> Path:
    """An input file that exists and is readable (``what``: the kind of file, for the message)."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} not found", p)
    if p.is_dir():
        raise InputError(f"{what} expected, this is a folder", p)
    if not os.access(p, os.R_OK):
        raise InputError(f"{what} is not readable", p)
    return p


def in_folder(path, what: str = "folder") -> Path:
    """An input folder that exists and is readable."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} not found", p)
    if not p.is_dir():
        raise InputError(f"{what} expected, this is a file", p)
    if not os.access(p, os.R_OK | os.X_OK):
        raise InputError(f"{what} is not readable", p)
    return p


# --- measure settings (MeasureConfig and a recipe's [settings]) --------------------------------------


@dataclass(frozen=True)
class Rule:
    """One setting: its kind (``float``, ``int``, ``choice``) and its range (unit: the key's suffix)."""

    kind: str
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple = ()
    optional: bool = False

    def unit(self, key: str) -> str:
        for sfx, u in (("_mm", "mm"), ("_px", "px"), ("_deg", "deg")):
            if key.endswith(sfx):
                return u
        return ""


#: The schema of every measure setting (``MeasureConfig``'s fields, a recipe's ``[settings]`` keys).
#: The ranges are the physically meaningful ones; a test keeps the keys equal to MeasureConfig's fields.
MEASURE_SETTINGS: dict[str, Rule] = {
    "mode": Rule("choice", choices=("fused", "2d", "3d")),
    "edges3d": Rule("choice", choices=("step", "laplacian")),
    "lateral_resolution_mm": Rule("float", gt=0, le=10, optional=True),
    "max_grid_cells": Rule("int", ge=1000, le=60_000_000),
    "outlier_std_ratio": Rule("float", gt=0, le=1000),
    "step_radius_cells": Rule("int", ge=1, le=50),
    "laplacian_threshold_mm": Rule("float", gt=0, le=100),
    "roi_inner_mm": Rule("float", gt=0, le=20),
    "roi_outer_mm": Rule("float", gt=0, le=20),
    "smoothing_sigma_px": Rule("float", ge=0, le=20),
    "max_normal_angle_deg": Rule("float", gt=0, le=90),
    "min_hole_diameter_mm": Rule("float", gt=0, le=1000),
    "max_hole_diameter_mm": Rule("float", gt=0, le=1000),
    "min_line_length_mm": Rule("float", gt=0, le=10000),
    "max_holes_2d": Rule("int", ge=1, le=1000),
    "min_ok_coverage_deg": Rule("float", ge=0, le=360),
    "min_ok_line_coverage": Rule("float", ge=0, le=1),
    "max_rms_over_expected": Rule("float", gt=0, le=1e6),
    "rms_floor_px": Rule("float", ge=0, le=100),
    "max_expected_edge_noise_px": Rule("float", gt=0, le=100),
    "max_ok_expanded_u_mm": Rule("float", gt=0, le=100),
    "expanded_u_rule": Rule("choice", choices=("weak_edges", "all")),
    "min_competing_edge_gap_px": Rule("float", ge=0, le=1000),
    "max_saturated_fraction": Rule("float", ge=0, le=1),
    "blur_doubt_px": Rule("float", gt=0, le=100),
    "max_blurred_rms_px": Rule("float", ge=0, le=100),
    "parallax_doubt_px": Rule("float", ge=0, le=100),
    "pull_doubt_px": Rule("float", ge=0, le=100),
    "point_quality": Rule("choice", choices=("auto", "off")),
    "point_sigma_ratio": Rule("float", gt=1, le=1e6),
    "point_residual_sigmas": Rule("float", gt=0, le=1e6),
}


#: The schema of ``fusedge.fuse.pipeline.FusionOptions`` (the options of ``fusedge fuse``).
FUSION_OPTIONS: dict[str, Rule] = {
    "range_sigma_px": Rule("float", ge=0, le=50),
    "min_step_mm": Rule("float", gt=0, le=1e5, optional=True),
    "canny_sigma_px": Rule("float", ge=0, le=50),
    "canny_low": Rule("float", ge=0, optional=True),
    "canny_high": Rule("float", ge=0, optional=True),
    "correspondence": Rule("choice", choices=("invariant", "paper")),
    "angle_threshold_deg": Rule("float", gt=0, le=90),
    "robust": Rule("bool"),
    "ransac_threshold_px": Rule("float", gt=0, le=1000),
    "icp_model": Rule("choice", choices=("rigid", "similarity", "affine")),
    "icp_metric": Rule("choice", choices=("line", "point")),
    "label_tol_px": Rule("float", gt=0, le=100),
    "min_regions": Rule("int", ge=1, le=1000),
    "min_control_points": Rule("int", ge=3, le=100_000),
    "force_fallback": Rule("bool"),
    "max_icp_points": Rule("int", ge=10, le=10_000_000),
    "range_is_height": Rule("bool"),
    "model": Rule("choice", choices=("affine", "similarity", "identity-near")),
    "nodata": Rule("choice", choices=("auto", "fill", "background")),
    "try_alternatives": Rule("bool"),
    "identity_max_scale": Rule("float", gt=0, le=1),
    "identity_max_rotation_deg": Rule("float", gt=0, le=180),
    "identity_max_shift_frac": Rule("float", gt=0, le=1),
}


def check_settings(values: dict, *, where: str | None = None, path=None, schema: dict | None = None,
                   known=None, defaults: dict | None = None) -> dict:
    """Check settings against a schema (default :data:`MEASURE_SETTINGS`): unknown keys (not in
    ``known``, default the schema's), types, ranges, and the relations between them; returns the
    values converted (ints stay ints). A known key without a rule passes unchecked; ``defaults``
    complete the values for the relations (``min_hole_diameter_mm < max_hole_diameter_mm``).

    ``where`` (``"[settings]"``) and ``path`` (the recipe) name them as the user wrote them; without
    them a setting is named as the argument (in backticks).
    """
    schema = MEASURE_SETTINGS if schema is None else schema
    known = set(schema) if known is None else set(known)
    unknown = sorted(set(values) - known)
    if unknown:
        head = f"{where}: unknown key" if where is not None else "unknown setting"
        raise InputError(f"{head} {unknown[0]!r} (known: {', '.join(sorted(known))})", path)
    out = {}
    for key, v in values.items():
        r = schema.get(key)
        if r is None:
            out[key] = v
        elif r.kind == "bool":
            if not isinstance(v, bool):
                msg = f"{where} {key} = {v!r}: must be true or false" if where is not None else \
                    f"`{key}` must be True or False, got {v!r}"
                raise InputError(msg, path)
            out[key] = v
        elif r.kind == "choice":
            out[key] = choice(v, key, r.choices, where=where, path=path)
        else:
            out[key] = number(v, key, ge=r.ge, gt=r.gt, le=r.le, lt=r.lt, unit=r.unit(key), integer=r.kind == "int",
                              optional=r.optional, where=where, path=path)
    full = {**(defaults or {}), **out}  # (a relation between a given value and a default one)
    lo, hi = full.get("min_hole_diameter_mm"), full.get("max_hole_diameter_mm")
    if lo is not None and hi is not None and not lo < hi:
        pre = f"{where} " if where is not None else ""
        raise InputError(f"{pre}min_hole_diameter_mm ({lo:g}) must be < max_hole_diameter_mm ({hi:g})", path)
    return out


# --- what C libraries print on stderr ----------------------------------------------------------------


_CV_LOG_PREFIX = re.compile(r"\[\s*(?:FATAL|ERROR|WARN|INFO|DEBUG|VERBOSE):\d+@[\d.]+\]\s*(?:global\s+)?")


class _Captured:
    text: str = ""

    def line(self) -> str:
        """The captured text on one line (empty when nothing was printed), without OpenCV's log
        prefixes (``[ERROR:0@41.973] global ``: a thread number and the seconds since start, which
        would make the same bad file give a different message at every run)."""
        return " ".join(_CV_LOG_PREFIX.sub(" ", self.text).split())


@contextmanager
def library_stderr() -> Iterator[_Captured]:
    """Capture what C libraries write to file descriptor 2 (libpng and OpenCV warnings) inside the
    block; the text is in ``.text`` / ``.line()`` afterwards, for a caller to fold into its one-line
    error or to drop.

    Only in the main thread (a file descriptor is process-wide: worker threads leave it alone).
    """
    cap = _Captured()
    if threading.current_thread() is not threading.main_thread():
        yield cap
        return
    try:
        saved = os.dup(2)
    except OSError:  # pragma: no cover - no stderr at all
        yield cap
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield cap
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            cap.text = tmp.read(4000).decode("utf-8", "replace")
