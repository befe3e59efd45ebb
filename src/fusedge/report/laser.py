"""Laser reconstruction's report: the result dict, the summary text and the files
(cloud.ply, views/*.ply, height.tiff, mesh.ply, mesh.stl, edges.png, result.json)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from fusedge.report.schema import timing_ms

__all__ = ["laser_result", "laser_summary", "write_laser_outputs"]


def laser_result(rec) -> dict:
    """The result dict of a :class:`~fusedge.reconstruct.laser.pipeline.LaserReconstruction`, with the
    files it is written to (``height.tiff``, ``edges.png``) named in its ``height_map`` and ``edges``."""
    r = dict(rec.result)
    r["height_map"] = {"file": "height.tiff", **r["height_map"]}
    r["edges"] = {"file": "edges.png", **r["edges"]}
    r["timing_ms"] = timing_ms(r.pop("timing_s"))
    return r


def write_laser_outputs(rec, out_dir: str | os.PathLike, names: list[str]) -> dict:
    """Write the reconstruction's files into ``out_dir`` (atomic); returns the result dict written
    (:func:`laser_result` with ``mesh`` and ``timing_ms["write"]``)."""
    import tifffile

    from fusedge.io import atomic_path, write_cloud_ply, write_image, write_json_atomic
    from fusedge.io.mesh import write_mesh
    from fusedge.reconstruct.laser.integration import mesh_from_height_map

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    result = laser_result(rec)
    files = {"cloud": out / "cloud.ply", "height": out / "height.tiff", "mesh_ply": out / "mesh.ply",
             "mesh_stl": out / "mesh.stl", "edges": out / "edges.png", "result": out / "result.json"}
    write_cloud_ply(files["cloud"], rec.cloud_mm, dtype=np.float32,
                    scalars=None if rec.residual_mm is None else {"residual_mm": rec.residual_mm})
    for name, V in zip(names, rec.views_mm):
        write_cloud_ply(out / "views" / f"{Path(name).name or 'view'}.ply", V, dtype=np.float32)
    with atomic_path(files["height"]) as tmp:
        tifffile.imwrite(tmp, rec.height_map.height_mm.astype(np.float32))
    mesh = mesh_from_height_map(rec.height_map)
    for key in ("mesh_ply", "mesh_stl"):
        write_mesh(files[key], mesh.vertices, mesh.faces)
    write_image(files["edges"], (rec.edges * 255).astype(np.uint8))
    result["mesh"] = {"files": ["mesh.ply", "mesh.stl"], "n_vertices": int(len(mesh.vertices)),
                      "n_faces": int(len(mesh.faces))}
    result["timing_ms"]["write"] = 1e3 * (time.perf_counter() - t)
    write_json_atomic(files["result"], result)
    return result


def _rims(check: dict) -> str:
    return {"pose graph": "rims of every pair of views",
            "rims and pose graph": "rims, confirmed by every pair of views"}.get(check.get("refined_from"), "rims")


def laser_summary(r: dict) -> str:
    """The human summary `fusedge reconstruct laser` prints."""
    lines = []
    if r.get("verdict") == "doubtful":
        tol = r["registration_tolerance"]
        lines.append(f"DOUBTFUL: the registration is not verified to {tol['rotation_deg']:g} deg / "
                     f"{tol['translation_mm']:g} mm: " + "; ".join(r["doubtful"]))
    lines.append(f"laser reconstruction ({r['kind']}, stripes: {r['stripe_method']}, ICP: {r['icp_method']})")
    for v in r["views"]:
        rms = "-" if v["registration_rms_mm"] is None else (
            f"{v['registration_rms_mm']:.3f} mm over {100 * v['overlap_fraction']:.0f} %")
        lines.append(f"  {v['folder']:>8}: {v['n_frames']} frames, {v['n_object_points']} object points, "
                     f"rotation {v['rotation_deg']:+.3f} deg, fit to view 0 {rms}"
                     + (f", {v['verdict']}" if "verdict" in v else "")
                     + (f" (pose from the {_rims(v['registration_check'])}: moved {v['registration_check']['refined_by_deg']:+.3f} deg, "
                        f"{v['registration_check']['refined_by_mm']:.3f} mm)"
                        if v.get("registration_check", {}).get("refined") else ""))
        sc = v.get("stripe_columns")
        if sc and sc["reflection_model"]:
            lines.append(f"            reflection model: {sc['n_told_by_reflection']} of {sc['n_lit']} lit columns told "
                         f"from a reflection as bright as the stripe, {sc['n_ambiguous_dropped']} ambiguous dropped")
    hm = r["height_map"]
    lines.append(f"  cloud: {r['cloud']['n_points']} points ({r['cloud']['n_overlap_merged']} overlapping merged)")
    lines.append(f"  height map: {hm['shape'][1]} x {hm['shape'][0]} cells of {hm['pitch_mm']} mm, "
                 f"max height {hm['max_height_mm']:.3f} mm")
    lines.append(f"  time: {r['timing_ms']['total'] / 1e3:.2f} s; files in {r.get('out_dir', '')}")
    return "\n".join(lines)
