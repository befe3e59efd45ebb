"""`fusedge calibrate extrinsics`: the 2-D camera to the 3-D sensor of a fixed rig, from drilled-plate views."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import calibrate_app
from fusedge.cli._common import CLOUD_SCALE_OPTION, JSON_OPTION, emit


def _human(r: dict) -> str:
    s = r["std"]
    lines = [f"camera-to-sensor pose from {len(r['views'])} views, {r['n_pairs']} hole centres: "
             f"rms {r['rms_px']:.3f} px, 3-D residual {1000 * r['residual_mm']:.1f} um",
             f"  std (bootstrap): rotation {s['rx_deg']:.4f} {s['ry_deg']:.4f} {s['rz_deg']:.4f} deg, "
             f"translation {1000 * s['tx_mm']:.1f} {1000 * s['ty_mm']:.1f} {1000 * s['tz_mm']:.1f} um",
             "  view                          holes cloud/image/used   levels   rms px   residual um"]
    g = r.get("view_geometry") or {}
    if "bootstrap_scale_std_ppm" in g:  # the camera's distance to the data: the scale of lengths in the part plane
        ppm = max(g["bootstrap_scale_std_ppm"], g["predicted_scale_std_ppm"])
        lines.insert(2, f"  scale of lengths at the plates' distance: std {g['bootstrap_scale_std_ppm']:.0f} ppm "
                        f"(bootstrap; {g['predicted_scale_std_ppm']:.0f} predicted), {10 * ppm / 1e3:.2f} um on 10 mm")
    lines += [f"  {v['view'][-28:]:28s}  {v['holes_cloud']:3d} / {v['holes_image']:3d} / {v['matched']:3d}"
              f"   {v.get('levels', 1):6d}   {v['rms_px']:.3f}    {1000 * v['residual_mm']:.1f}" for v in r["per_view"]]
    lines += [f"  warning: {w}" for w in r["warnings"]]
    if r.get("out"):
        lines.append(f"  written: {r['out']} (pictures: {r['report_dir']})")
    return "\n".join(lines)


@calibrate_app.command("extrinsics")
def calibrate_extrinsics_cmd(
    views: list[Path] = typer.Argument(..., help="View folders (image.png + cloud.ply of a drilled plate, >= 3 holes)."),
    camera: Path = typer.Option(..., "--camera", help="Camera intrinsics (calibration JSON, e.g. from `calibrate camera`)."),
    out: Path = typer.Option(None, "--out", help="Write the rig's calibration JSON here (what `measure` reads)."),
    report_dir: Path = typer.Option(None, "--report-dir", help="Folder for the per-view overlays (default OUT_STEM_views/)."),
    bootstrap: int = typer.Option(200, "--bootstrap", help="Bootstrap resamples of the views for the pose's std."),
    cloud_z: str = typer.Option("auto", "--cloud-z", help="The clouds' z axis: 'away' from the 3-D sensor (along its "
                                "view), 'up' towards the camera (a height map), or 'auto' (told from the pose)."),
    cloud_scale: float = CLOUD_SCALE_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Calibrate the camera's pose in the 3-D sensor's frame; writes calib.json (exit 3 if not trustworthy)."""
    from fusedge.jobs.calibrate import calibrate_extrinsics_files
    from fusedge.errors import InputError

    if not 10 <= bootstrap <= 5000:
        raise InputError(f"--bootstrap must be 10-5000, got {bootstrap}")
    emit(calibrate_extrinsics_files(views, camera, out=out, report_dir=report_dir, n_bootstrap=bootstrap,
                                    cloud_z=cloud_z, scale_to_mm=cloud_scale), as_json, _human)
