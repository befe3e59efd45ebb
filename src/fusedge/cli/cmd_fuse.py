"""`fusedge fuse`: automatic fusion of range and intensity edge maps (the 2009 method)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from fusedge.cli._apps import app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.errors import EstimationError, InputError, NothingFoundError


def _human(r: dict) -> str:
    e = r["edges"]
    q = r["quality"]
    lines = []
    if q["verdict"] != "ok":
        lines.append(f"{q['verdict'].upper()}: {q['reason']}")
    lines += [f"fusion path: {r['path']} ({q['range_reading']}; {r['regions']['range']} range / "
              f"{r['regions']['intensity']} intensity closed regions, {len(r['control_points'])} control points)",
              "affine range -> intensity (after ICP):"]
    lines += ["  " + "  ".join(f"{v:11.5f}" for v in row) for row in r["affine_range_to_intensity"]]
    lines.append(f"alignment ({q['verdict']}): {q['within_1px']:.1%} of all {q['n_range_edges']} range edges within "
                 f"1 px of an intensity edge of the same orientation, {q['within_3px']:.1%} within 3 px; "
                 f"residual over all range edges rms {q['residual_rms_px']:.2f} px (capped at 3 px)")
    nh, ru = q["null_hypothesis"], q["runner_up"]
    lines.append(f"null hypothesis ({nh['kind']} image): {nh['within_1px']:.1%} within 1 px (ratio {nh['ratio']:.1f}); "
                 + ("no distinct runner-up" if ru is None else
                    f"runner-up {ru['hypothesis']}: {ru['within_1px']:.1%} ({ru['max_distance_px']:.0f} px away)"))
    lines.append(f"edges: both {e['both']}, range only {e['range_only']}, intensity only {e['intensity_only']}")
    if r.get("note"):
        lines.append(f"note: {r['note']}")
    lines.append(f"time {r['time_s']:.2f} s; wrote {', '.join(r['files'])}")
    return "\n".join(lines)


@app.command("fuse")
def fuse_cmd(
    range_path: Path = typer.Option(None, "--range", help="Range image: 16-bit PNG/TIFF (with --depth-scale), float TIFF or .npy (mm)."),
    intensity_path: Path = typer.Option(..., "--intensity", help="Intensity image (PNG, TIFF, JPEG, BMP; colour is converted to grey)."),
    out: Path = typer.Option(..., "--out", help="Output folder: result.json, fused.png, fused_edges.npz (and plots/)."),
    depth_scale: float = typer.Option(None, "--depth-scale", help="mm per count of an integer range image (0.2 for TUM, 1 for Kinect mm)."),
    height: bool = typer.Option(False, "--height", help="--range is a height map (reconstruct laser's height.tiff): 0 is the platform, NaN no data."),
    cloud: Path = typer.Option(None, "--cloud", help="3-D model/cloud instead of --range (PLY, PCD, XYZ, NPY), with --calib."),
    calib: Path = typer.Option(None, "--calib", help="Calibration JSON ({\"P\": 3x4} or K/dist/R/t) projecting --cloud to 2-D."),
    cloud_scale: float = typer.Option(1.0, "--cloud-scale", help="mm per cloud unit (1000 for a cloud in metres)."),
    plots: bool = typer.Option(False, "--plots", help="Write shape-signature plots (Fig. 8 style) into DIR/plots/."),
    correspondence: str = typer.Option("invariant", "--correspondence", help="invariant (moment-normalised, rotation search) or paper (steps 1-5 only)."),
    icp_model: str = typer.Option("affine", "--icp-model", help="ICP transform: affine, similarity or rigid (SVD)."),
    icp_metric: str = typer.Option("line", "--icp-metric", help="Affine ICP residual: line (point-to-line) or point."),
    min_step_mm: float = typer.Option(None, "--min-step-mm", help="Smallest depth step taken as a range edge (default from the noise)."),
    label_tol_px: float = typer.Option(2.0, "--label-tol-px", help="Distance within which a range and an intensity edge are 'both'."),
    fallback: bool = typer.Option(False, "--fallback", help="Skip the corner path; use chamfer / multi-start ICP directly."),
    model: str = typer.Option("affine", "--model", help="Prior on the map: affine (any), similarity, or identity-near (a registered RGB-D pair: only starts at the identity, stays near it)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Find the affine between a range map and an intensity image automatically, fuse and label their edges.

    Exit 0 with verdict ok or doubtful (doubtful says so on the first line), 3 when the alignment
    failed (result.json and the diagnostic fused.png are still written), 2 on bad input.
    """
    from fusedge.fuse.pipeline import FusionOptions, fuse_edge_maps, fused_image, result_dict
    from fusedge.io import read_image, read_range_image, write_image, write_json_atomic
    from fusedge.io._atomic import atomic_path

    if out.exists() and not out.is_dir():
        raise InputError("--out must be a folder, this is a file", out)
    if (range_path is None) == (cloud is None):
        raise InputError("give exactly one of --range or --cloud (with --calib)")
    if cloud is not None and calib is None:
        raise InputError("--cloud needs --calib (a 3x4 P or K/R/t calibration JSON)", cloud)
    options = FusionOptions(min_step_mm=min_step_mm, correspondence=correspondence, icp_model=icp_model,
                            icp_metric=icp_metric, label_tol_px=label_tol_px, force_fallback=fallback,
                            range_is_height=height, model=model)
    intensity = read_image(intensity_path)
    valid = None
    if cloud is not None:
        from fusedge.fuse.projection import project_cloud_to_range
        from fusedge.io import read_cloud
        from fusedge.io.calibration import read_calibration

        cam = read_calibration(calib)
        pc = read_cloud(cloud, scale_to_mm=cloud_scale)
        size = cam.image_size
        rng_mm, valid = project_cloud_to_range(pc.points_mm, cam, image_size=size)
        src = cloud
    else:
        rng_mm = read_range_image(range_path, depth_scale_mm_per_count=depth_scale, zero_is_valid=height)
        src = range_path
    try:
        res = fuse_edge_maps(rng_mm, intensity, range_valid=valid, options=options)
    except EstimationError as e:
        raise NothingFoundError(f"{src}: no alignment found: {e}") from None
    out.mkdir(parents=True, exist_ok=True)
    result = result_dict(res)
    files = [str(out / "result.json"), str(out / "fused.png"), str(out / "fused_edges.npz")]
    write_image(out / "fused.png", fused_image(res, intensity))
    with atomic_path(out / "fused_edges.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, points_px=res.fused_points_px, labels=res.fused_labels,
                                label_names=np.array(["range_only", "intensity_only", "both"]),
                                range_px=res.fused_range_px, affine_range_to_intensity=res.affine)
    if plots:
        from fusedge.fuse.signatures import plot_signature

        pdir = out / "plots"
        pdir.mkdir(exist_ok=True)
        for name, sigs in (("range", res.range_signatures), ("intensity", res.intensity_signatures)):
            for k, s in enumerate(sigs):
                path = pdir / f"signature_{name}_{k:02d}.png"
                with atomic_path(path) as tmp:
                    plot_signature(s, tmp, title=f"{name} region {k}: {len(s.peak_index)} peaks, "
                                                 f"{len(s.prominent_index)} prominent")
                files.append(str(path))
    write_json_atomic(out / "result.json", result)
    result["files"] = files
    emit(result, as_json, _human)
    if res.verdict == "failed":
        raise NothingFoundError(f"{src}: alignment failed: {res.verdict_reason} (diagnostic picture "
                                f"{out / 'fused.png'})")
