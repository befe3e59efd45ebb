"""FRINGE.json: the calibration of a camera-projector fringe system, parsed and validated.

Two kinds (key ``"kind"``, default ``"triangulation"``)::

    {"kind": "triangulation",
     "camera":    {"image_size": [W, H], "K": 3x3, "dist": [k1, k2, p1, p2, k3]},
     "projector": {"resolution": [Wp, Hp], "K": 3x3, "dist": [...], "R": 3x3, "t": [3]},
     "pattern":   {"axis": "x", "gamma": 2.2},
     "frames":    [{"file": "p016_s0.png", "period_px": 16, "steps": 4, "shift_index": 0}, ...]}

``X_proj = R X_cam + t`` (mm). The camera frame is the output frame (camera ``R = I, t = 0``).

    {"kind": "reference_plane",
     "camera": {...}, "pattern": {...}, "frames": [...],
     "projector": {"resolution": [Wp, Hp]},
     "reference": {"distance_mm": L, "baseline_mm": D, "projector_px_per_mm": s,
                   "frames": [... same schema, files relative to the calibration file ...]}}

The reference-plane model (Takeda & Mutoh 1983): camera axis perpendicular to a flat reference
plane at distance ``L``, projector pupil at the same distance, displaced by ``D`` along the coded
axis, ``s`` projector px per mm on the reference plane; see :mod:`.triangulation`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusedge.errors import InputError
from fusedge.geometry.camera import Camera
from fusedge.io.calibration import camera_from_dict


@dataclass(frozen=True)
class FrameSpec:
    """One fringe frame: file name, period (projector px), number of steps, shift index k."""

    file: str
    period_px: float
    steps: int
    shift_index: int


@dataclass(frozen=True)
class ReferencePlane:
    """Reference-plane phase-to-height model parameters (see :func:`.triangulation.depth_from_reference`)."""

    distance_mm: float
    baseline_mm: float
    projector_px_per_mm: float
    frames: tuple[FrameSpec, ...]
    base_dir: Path


@dataclass(frozen=True)
class FringeCalibration:
    """A parsed FRINGE.json.

    Attributes
    ----------
    kind : "triangulation" or "reference_plane"
    camera : Camera
        Intrinsics and distortion; R = I, t = 0 (the camera frame is the output frame).
    projector : Camera or None
        Triangulation kind: the projector as an inverse camera, ``X_proj = R X_cam + t``,
        ``image_size`` = its resolution.
    projector_resolution : (Wp, Hp)
    axis : "x" or "y"
        Projector coordinate the phase encodes.
    gamma : float or None
    frames : tuple of FrameSpec
    reference : ReferencePlane or None
    """

    kind: str
    camera: Camera
    projector: Camera | None
    projector_resolution: tuple[int, int]
    axis: str
    gamma: float | None
    frames: tuple[FrameSpec, ...]
    reference: ReferencePlane | None = None

    @property
    def coordinate_range_px(self) -> int:
        return self.projector_resolution[0 if self.axis == "x" else 1]

    def periods(self) -> dict[float, list[FrameSpec]]:
        """Frames grouped by period, each group sorted by shift index."""
        return _group(self.frames)


def _group(frames) -> dict[float, list[FrameSpec]]:
    out: dict[float, list[FrameSpec]] = {}
    for f in frames:
        out.setdefault(f.period_px, []).append(f)
    return {p: sorted(v, key=lambda f: f.shift_index) for p, v in out.items()}


def _number(obj, key, path, *, positive=True, where=""):
    v = obj.get(key) if isinstance(obj, dict) else None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (positive and v <= 0):
        raise InputError(f"{where}`{key}` must be a {'positive ' if positive else ''}number, got {v!r}", path)
    return float(v)


def _frames(lst, path, where="") -> tuple[FrameSpec, ...]:
    if not isinstance(lst, list) or not lst:
        raise InputError(f"`{where}frames` must be a non-empty list", path)
    out = []
    for i, f in enumerate(lst):
        w = f"{where}frames[{i}]: "
        if not isinstance(f, dict) or not isinstance(f.get("file"), str) or not f["file"]:
            raise InputError(f"{w}needs a `file` name", path)
        period = _number(f, "period_px", path, where=w)
        steps, k = f.get("steps"), f.get("shift_index")
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 3:
            raise InputError(f"{w}`steps` must be an integer >= 3, got {steps!r}", path)
        if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < steps:
            raise InputError(f"{w}`shift_index` must be an integer in [0, steps), got {k!r}", path)
        out.append(FrameSpec(f["file"], period, steps, k))
    for p, group in _group(out).items():
        n = {f.steps for f in group}
        if len(n) != 1:
            raise InputError(f"{where}frames of period {p:g} px disagree on `steps`: {sorted(n)}", path)
        n = n.pop()
        ks = [f.shift_index for f in group]
        if sorted(ks) != list(range(n)):
            raise InputError(f"{where}frames of period {p:g} px must have shift_index 0..{n - 1} once each, "
                             f"got {sorted(ks)}", path)
    return tuple(out)


def _size(v, key, path):
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and float(x).is_integer() and x > 0
                       for x in v)):
        raise InputError(f"`{key}` must be [W, H] with positive integers, got {v!r}", path)
    return int(v[0]), int(v[1])


def fringe_calibration_from_dict(obj, path=None) -> FringeCalibration:
    """Validate a FRINGE.json mapping; InputError naming ``path`` on any problem."""
    if not isinstance(obj, dict):
        raise InputError("fringe calibration must be a JSON object", path)
    kind = obj.get("kind", "triangulation")
    if kind not in ("triangulation", "reference_plane"):
        raise InputError(f"`kind` must be triangulation or reference_plane, got {kind!r}", path)
    for key in ("camera", "pattern", "frames", "projector"):
        if key not in obj:
            raise InputError(f"missing key `{key}`", path)
    cam_obj = obj["camera"]
    if not isinstance(cam_obj, dict) or "image_size" not in cam_obj or "K" not in cam_obj:
        raise InputError("`camera` must give `image_size` and `K`", path)
    cam = camera_from_dict({k: v for k, v in cam_obj.items() if k in ("image_size", "K", "dist")}, path)
    pr = obj["projector"]
    if not isinstance(pr, dict) or "resolution" not in pr:
        raise InputError("`projector` must give `resolution` [Wp, Hp]", path)
    res = _size(pr["resolution"], "projector.resolution", path)
    projector = None
    if kind == "triangulation":
        missing = [k for k in ("K", "R", "t") if k not in pr]
        if missing:
            raise InputError(f"`projector` is missing {', '.join(missing)}", path)
        projector = camera_from_dict({"image_size": list(res), **{k: pr[k] for k in ("K", "dist", "R", "t") if k in pr}},
                                     path)
        if np.linalg.norm(projector.t) < 1e-9:
            raise InputError("`projector.t` is zero: camera and projector share a centre, nothing to triangulate", path)
    pat = obj["pattern"]
    if not isinstance(pat, dict):
        raise InputError("`pattern` must be an object", path)
    axis = pat.get("axis", "x")
    if axis not in ("x", "y"):
        raise InputError(f"`pattern.axis` must be \"x\" or \"y\", got {axis!r}", path)
    gamma = pat.get("gamma")
    if gamma is not None:
        gamma = _number(pat, "gamma", path, where="pattern.")
    frames = _frames(obj["frames"], path)
    reference = None
    if kind == "reference_plane":
        ref = obj.get("reference")
        if not isinstance(ref, dict):
            raise InputError("reference_plane calibration needs a `reference` object", path)
        base = Path(path).parent if path is not None else Path(".")
        reference = ReferencePlane(
            distance_mm=_number(ref, "distance_mm", path, where="reference."),
            baseline_mm=_number(ref, "baseline_mm", path, positive=False, where="reference."),
            projector_px_per_mm=_number(ref, "projector_px_per_mm", path, where="reference."),
            frames=_frames(ref.get("frames"), path, where="reference."),
            base_dir=base,
        )
        if reference.baseline_mm == 0:
            raise InputError("`reference.baseline_mm` must not be zero", path)
    return FringeCalibration(kind=kind, camera=cam, projector=projector, projector_resolution=res, axis=axis,
                             gamma=gamma, frames=frames, reference=reference)


def read_fringe_calibration(path: str | os.PathLike) -> FringeCalibration:
    """Read and validate FRINGE.json."""
    from fusedge.io.calibration import read_json_file

    obj, p = read_json_file(path, "fringe calibration")
    return fringe_calibration_from_dict(obj, p)
