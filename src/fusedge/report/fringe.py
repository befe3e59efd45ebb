"""Fringe reconstruction's report: the result dict, the summary text and ``result.json``."""

from __future__ import annotations

from pathlib import Path

from fusedge.types import SCHEMA_VERSION

__all__ = ["fringe_result", "fringe_summary", "relative_result", "relative_summary", "calibration_depth_std",
           "METRIC_NEEDS"]

METRIC_NEEDS = ("a metric cloud needs a FRINGE.json (--calib: camera and projector calibration, frames) and "
                "absolute phase: a period >= the projector's range, or two or more periods")


def calibration_depth_std(calibration: dict | None, camera_f_px: float, depth_mm) -> dict:
    """The depth uncertainty the calibration leaves, common to every point of a reconstruction.

    ``fusedge calibrate fringe`` writes the focal length's standard deviation (``calibration.std.
    camera_f_px`` in FRINGE.json).  The focal length sets the scale of depth: a relative error ``e`` of
    it moves every depth ``Z`` by ``Z e`` (one scale, not noise: averaging points does not reduce it).

    Parameters
    ----------
    calibration : dict or None
        FRINGE.json's ``calibration`` block (None when the file has none).
    camera_f_px : float
        The camera focal length the reconstruction used.
    depth_mm : array
        The valid depths of the reconstruction.

    Returns
    -------
    dict
        ``stated`` True: ``scale_rel_std`` (fraction), ``depth_median_mm``, ``std_at_median_depth_um``,
        ``std_at_min_depth_um``, ``std_at_max_depth_um``, ``source``; ``stated`` False: ``reason``.
    """
    import numpy as np

    std = (calibration or {}).get("std") or {}
    sf = std.get("camera_f_px")
    if not isinstance(sf, (int, float)) or not np.isfinite(sf) or sf < 0 or not camera_f_px > 0:
        why = ("FRINGE.json has no calibration block" if not calibration else
               "FRINGE.json's calibration states no focal-length std (calibration.std.camera_f_px)")
        return {"stated": False, "reason": f"{why}: the absolute depth uncertainty is not known (make the file with "
                                           f"`fusedge calibrate fringe`)"}
    rel = float(sf) / float(camera_f_px)
    z = np.asarray(depth_mm, np.float64)
    z = z[np.isfinite(z)]
    zm = float(np.median(z)) if z.size else float("nan")
    return {"stated": True, "scale_rel_std": rel, "depth_median_mm": zm, "std_at_median_depth_um": 1e3 * zm * rel,
            "std_at_min_depth_um": 1e3 * float(z.min()) * rel if z.size else float("nan"),
            "std_at_max_depth_um": 1e3 * float(z.max()) * rel if z.size else float("nan"),
            "source": "FRINGE.json calibration.std.camera_f_px / K[0][0], times the depth"}


def fringe_result(rec, cal, files: dict, out_dir=None, *, timing: dict, calibration: dict | None = None) -> dict:
    """The result dict of a :class:`~fusedge.reconstruct.fringe.pipeline.FringeReconstruction`;
    with ``out_dir``, also written there as ``result.json`` (listed in ``files``).  ``calibration``:
    FRINGE.json's ``calibration`` block, for the depth uncertainty it leaves
    (:func:`calibration_depth_std`, key ``depth_calibration``)."""
    body = rec.to_dict()
    if cal.kind == "triangulation":
        body["depth_calibration"] = calibration_depth_std(calibration, float(cal.camera.K[0, 0]),
                                                          rec.depth_mm[rec.mask])
    else:
        body["depth_calibration"] = {"stated": False, "reason": "a reference-plane FRINGE.json states no "
                                                                "calibration uncertainty"}
    body["stats"] = {k: v for k, v in body["stats"].items() if k not in ("decode_s", "geometry_s", "profile_s")}  # -> timing_ms
    files = dict(files)
    if out_dir is not None:
        files["result"] = Path(out_dir) / "result.json"
    result = {"schema_version": SCHEMA_VERSION, "kind": cal.kind, "image_size": list(cal.camera.image_size),
              "periods_px": sorted(cal.periods()), **body,
              "files": {k: str(v) for k, v in files.items()}, "timing_ms": dict(timing)}
    if out_dir is not None:
        from fusedge.io import write_json_atomic

        write_json_atomic(files["result"], result)
    return result


def fringe_summary(r: dict) -> str:
    """The human summary `fusedge reconstruct fringe` prints."""
    s, t = r["stats"], r["timing_ms"]
    lines = [f"fringe reconstruction ({r['kind']}, {s['unwrap_method']} unwrapping, periods "
             f"{', '.join(f'{p:g}' for p in r['periods_px'])} px): {s['n_points']} points "
             f"({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]} px), "
             f"depth {r['depth_min_mm']:.3f} .. {r['depth_max_mm']:.3f} mm",
             f"saturated: {s['n_recovered']} recovered from their unsaturated frames, {s['n_saturated']} masked; "
             f"{s['n_discontinuity']} masked at depth steps; "
             f"time {t['total'] / 1e3:.2f} s (decode {t['decode'] / 1e3:.2f} s, geometry {t['geometry'] / 1e3:.2f} s)"]
    if "noise_gl" in s:
        g = s.get("gamma")
        how = " (estimated from the captures)" if s.get("gamma_estimated") else ""
        if s.get("gamma_std") is not None:  # the 3-step periods' joint fit, with its standard error
            how = f" +- {s['gamma_std']:.4f} (estimated from the joint fit of the 3-step periods' frames)"
        lines.append(f"gamma {'linear' if g is None else f'{g:g}'}{how}; camera noise "
                     f"{s['noise_gl']:.2f} GL; depth noise median {1000 * s['depth_sigma_median_mm']:.2f} um "
                     f"(depth_sigma.tiff)")
    dc = r.get("depth_calibration") or {}
    if dc.get("stated"):  # (not stated: result.json's depth_calibration says why)
        lines.append(f"depth scale from the calibration: std {100 * dc['scale_rel_std']:.4f} % -> "
                     f"{dc['std_at_median_depth_um']:.1f} um at the median depth {dc['depth_median_mm']:.2f} mm "
                     f"({dc['std_at_min_depth_um']:.1f} .. {dc['std_at_max_depth_um']:.1f} um over the depth range; "
                     f"one scale common to all points: heights against a datum in the cloud keep only its ratio)")
    lines += [f"warning: {w}" for w in s.get("warnings", [])]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)


def relative_result(rel, frames: list[str], files: dict, out_dir=None, *, timing: dict) -> dict:
    """The result dict of a :class:`~fusedge.reconstruct.fringe.pipeline.RelativeFringe`; with
    ``out_dir``, also written there as ``result.json`` (listed in ``files``)."""
    v = rel.relative[rel.mask]
    files = dict(files)
    if out_dir is not None:
        files["result"] = Path(out_dir) / "result.json"
    h, w = rel.mask.shape
    result = {"schema_version": SCHEMA_VERSION, "kind": "relative", "steps": len(frames), "frames": list(frames),
              "image_size": [int(w), int(h)], "stats": rel.stats, "relative_min_rad": float(v.min()),
              "relative_max_rad": float(v.max()), "metric_needs": METRIC_NEEDS,
              "files": {k: str(p) for k, p in files.items()}, "timing_ms": dict(timing)}
    if out_dir is not None:
        from fusedge.io import write_json_atomic

        write_json_atomic(files["result"], result)
    return result


def relative_summary(r: dict) -> str:
    """The human summary of a relative (one uncalibrated period) fringe result."""
    s = r["stats"]
    g = s.get("gamma")
    lines = [f"fringe phase, one period, {r['steps']} steps, spatially unwrapped (relative, no metric model): "
             f"{s['n_pixels']} px ({100 * s['valid_fraction']:.1f} % of {r['image_size'][0]} x {r['image_size'][1]}) "
             f"in {s['n_regions']} region(s), {s['unwrap_jumps']} 2-pi jump(s) left inside regions",
             f"relative height {r['relative_min_rad']:.2f} .. {r['relative_max_rad']:.2f} rad (phase minus its best "
             f"plane; scale and sign need a calibration); gamma {'linear' if g is None else f'{g:g}'}"
             f"{' (estimated)' if s['gamma_estimated'] else ''}; phase noise median {s['phase_sigma_median_rad']:.4f} rad",
             f"relative result only: {r['metric_needs']}"]
    lines += [f"warning: {w}" for w in s.get("warnings", [])]
    lines += [f"wrote {p}" for p in r["files"].values()]
    return "\n".join(lines)
