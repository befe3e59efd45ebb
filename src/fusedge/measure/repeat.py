"""Repeatability studies (the 2018 paper's 30-repeat test, Fig. 9): N captures of one part.

Captures come from a manifest (read by :func:`fusedge.io.capture.read_manifest`, measured by the
repeat job) or from the plate simulator (one geometry, fresh noise per run). Per feature: mean, standard deviation,
repeatability (std in % of the mean) and, for simulated captures, the bias against the truth and the
ratio of the std to the Cramer-Rao bound of ../shared/notes/limits.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusedge.errors import NothingFoundError
from fusedge.measure.bounds import cd_crb_mm, diameter_crb_mm, edge_position_crb_px
from fusedge.types import SCHEMA_VERSION


@dataclass(frozen=True)
class FeatureStats:
    name: str
    values: np.ndarray
    truth: float | None
    crb_mm: float | None

    def to_dict(self) -> dict:
        v = self.values
        mean = float(v.mean())
        std = float(v.std(ddof=1)) if len(v) > 1 else 0.0
        out = {"name": self.name, "n_runs": int(len(v)), "mean_mm": mean, "std_mm": std,
               "repeatability_pct": 100 * std / mean if mean else None,
               "range_mm": float(np.ptp(v)), "values_mm": v.tolist()}
        if self.truth is not None:
            out["truth_mm"] = self.truth
            out["bias_mm"] = mean - self.truth
        if self.crb_mm:
            out["crb_mm"] = self.crb_mm
            out["std_over_crb"] = std / self.crb_mm
        return out


def _match(ref_centers: np.ndarray, holes: list, tol_mm: float = 0.5) -> list:
    """Index of the measured hole nearest each reference centre (None when none within tol)."""
    out = []
    for c in ref_centers:
        d = [np.linalg.norm(np.asarray(h["center_mm"]) - c) for h in holes]
        k = int(np.argmin(d)) if d else None
        out.append(k if k is not None and d[k] < tol_mm else None)
    return out


def repeat_stats(results: list[dict], *, truth: dict | None = None, crb: dict | None = None) -> dict:
    """Per-feature statistics over runs. Holes are matched to the truth's (or the first run's) centres."""
    if not results:
        raise NothingFoundError("no run measured anything")
    if truth is not None:
        ref = np.array([np.asarray(h["center_mm"], float) for h in truth["holes"]])
        true_d = [float(h["diameter_mm"]) for h in truth["holes"]]
        true_cd = {(c["hole"], c["line"]): float(c["distance_mm"]) for c in truth["critical_dimensions"]}
    else:
        ref = np.array([np.asarray(h["center_mm"], float) for h in results[0]["holes"]])
        true_d, true_cd = [None] * len(ref), {}
    crb = crb or {}
    feats, missed = [], 0
    diam = [[] for _ in ref]
    cds = [[] for _ in ref]
    for r in results:
        m = _match(ref, r["holes"])
        for i, k in enumerate(m):
            if k is None:
                missed += 1
                continue
            diam[i].append(r["holes"][k]["diameter_mm"])
            cd = [c["distance_mm"] for c in r["critical_dimensions"] if c["hole"] == k and c["line"] == 0]
            if cd:
                cds[i].append(cd[0])
    for i in range(len(ref)):
        if diam[i]:
            feats.append(FeatureStats(f"H{i} diameter", np.array(diam[i]), true_d[i], crb.get(("D", i))))
        if cds[i]:
            feats.append(FeatureStats(f"CD H{i}-L0", np.array(cds[i]), true_cd.get((i, 0)), crb.get(("CD", i))))
    return {"schema_version": SCHEMA_VERSION, "units": "mm", "n_runs": len(results), "missed_detections": missed,
            "features": [f.to_dict() for f in feats]}


def rim_contrast_gl(image: np.ndarray, camera, truth: dict) -> float:
    """Median grey-level step across the truth rims, sampled 5 px outside and inside each rim."""
    from fusedge.geometry.plane import PlaneFrame
    from fusedge.types import Plane

    tp = truth["top_plane"]
    frame = PlaneFrame(Plane(np.asarray(tp["normal"], float), float(tp["d_mm"])))
    mpp = float(truth["mm_per_px"])
    th = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    u = np.column_stack([np.cos(th), np.sin(th)])
    steps = []
    for h in truth["holes"]:
        c = frame.to_2d(np.asarray(h["center_mm"], float)[None])[0]
        r = h["diameter_mm"] / 2
        vals = []
        for rr in (r + 5 * mpp, r - 5 * mpp):
            uv = camera.project(frame.to_3d(c + rr * u))
            x = np.clip(np.round(uv[:, 0]).astype(int), 0, image.shape[1] - 1)
            y = np.clip(np.round(uv[:, 1]).astype(int), 0, image.shape[0] - 1)
            vals.append(image[y, x].astype(float))
        steps.append(np.median(vals[0] - vals[1]))
    return float(np.median(np.abs(steps))) if steps else float("nan")


def sim_crb(truth: dict, result: dict) -> dict:
    """CRB per feature for a simulated capture: the simulator's noise and blur, the contrast measured
    across the truth rims in the image (``truth["rim_contrast_gl"]``)."""
    try:
        img = truth["params"]["image"]
        contrast = float(truth["rim_contrast_gl"])
        sigma_b = float(np.hypot(img["blur_sigma_px"], 1 / np.sqrt(12)))
        s_px = edge_position_crb_px(img["noise_sigma_gl"], contrast, sigma_b)
        mpp = float(truth["mm_per_px"])
    except (KeyError, TypeError, ZeroDivisionError):
        return {}
    out = {}
    line = result["lines"][0] if result["lines"] else None
    for i, h in enumerate(truth["holes"]):
        n = int(np.pi * h["diameter_mm"] / mpp)  # one independent sample per pixel of rim
        out[("D", i)] = diameter_crb_mm(s_px, n, mpp)
        if line is not None:
            m = int(line["length_mm"] / mpp)
            c = np.asarray(h["center_mm"], float)
            along = abs((c - np.asarray(line["point_mm"])) @ np.asarray(line["direction"]))
            out[("CD", i)] = cd_crb_mm(s_px, n, m, line["length_mm"], along, mpp)
    return out


def simulated_runs(seed: int, runs: int, *, texture: str, image_size, config, progress=None, **scene_kw):
    """Measure ``runs`` simulated captures of one geometry (noise_seed = 1000..1000 + runs - 1);
    ``scene_kw`` (background, backlight, side_face, overrides) go to the simulator."""
    from fusedge.geometry.camera import Camera
    from fusedge.io.calibration import camera_from_dict
    from fusedge.measure.pipeline import measure_part
    from fusedge.sim.plate import simulate_plate

    results, truth = [], None
    for k in range(runs):
        scene = simulate_plate(seed, texture=texture, image_size=tuple(image_size), noise_seed=1000 + k, **scene_kw)
        cam: Camera = camera_from_dict(_plain(scene.calib))
        if truth is None:
            truth = _plain(scene.truth)
            truth["rim_contrast_gl"] = rim_contrast_gl(scene.image, cam, truth)
        m = measure_part(scene.image, scene.cloud_mm, cam, config=config)
        results.append(_plain(m.to_dict()))
        if progress:
            progress(k)
    return results, truth


def _plain(obj):
    """numpy -> plain Python, recursively."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
