"""`fusedge sim fringe`: the plate scene under phase-shifted fringes (frames, FRINGE.json, truth)."""

from __future__ import annotations

from pathlib import Path

import typer

from fusedge.cli._apps import sim_app
from fusedge.cli._common import JSON_OPTION, emit
from fusedge.errors import InputError


def _human(r: dict) -> str:
    t = r["truth"]
    lines = [f"fringe scene (seed {r['seed']}, {r['kind']}): {r['n_frames']} frames "
             f"{r['image_size'][0]} x {r['image_size'][1]} px, periods {', '.join(f'{p:g}' for p in r['periods_px'])} px,"
             f" {r['steps']} steps",
             f"plate top modulation {t['top_modulation_gl']:.1f} GL, phase noise {t['phase_noise_rad']:.4f} rad"
             f" = {t['phase_noise_equiv_mm']:.4f} mm depth"]
    lines += [f"hole {i}: diameter {h['diameter_mm']:.4f} mm, CD {cd['distance_mm']:.4f} mm"
              for i, (h, cd) in enumerate(zip(t["holes"], t["critical_dimensions"]))]
    lines.append(f"wrote {r['n_files']} files into {r['out']}")
    return "\n".join(lines)


def _floats(text: str, name: str) -> list[float]:
    try:
        v = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise InputError(f"{name} must be numbers separated by commas, got {text!r}") from None
    if not v or min(v) <= 0:
        raise InputError(f"{name} must be positive numbers, got {text!r}")
    return v


@sim_app.command("fringe")
def sim_fringe_cmd(
    out: Path = typer.Option(..., "--out", help="Output folder (frames, FRINGE.json, truth_depth.tiff, truth.json)."),
    seed: int = typer.Option(0, "--seed", help="Geometry seed (plate, holes, texture)."),
    noise_seed: int = typer.Option(None, "--noise-seed", help="Camera-noise seed (default: derived from --seed)."),
    image_size: tuple[int, int] = typer.Option((640, 480), "--image-size", help="Camera image W H (px)."),
    mm_per_px: float = typer.Option(0.05, "--mm-per-px", help="Camera pixel footprint on the plate (mm)."),
    periods: str = typer.Option("16,128,1200", "--periods", help="Fringe periods in projector px, comma separated."),
    steps: int = typer.Option(4, "--steps", help="Phase steps per period (>= 3)."),
    gamma: str = typer.Option("2.2", "--gamma", help="Projector gamma, or 'none'."),
    texture: str = typer.Option("plain", "--texture", help="Plate texture: plain, fibre or shiny."),
    noise_gl: float = typer.Option(1.0, "--noise-gl", help="Camera noise per frame (grey levels)."),
    phase_noise_mm: float = typer.Option(None, "--phase-noise-mm", help="Set the noise so that the phase noise equals this depth (mm) on the plate top."),
    blur: float = typer.Option(0.6, "--blur", help="Camera PSF sigma (px)."),
    reference_plane: bool = typer.Option(False, "--reference-plane", help="Parallel-axis set-up with reference-plane frames and a reference_plane calibration."),
    table_albedo: float = typer.Option(None, "--table-albedo", help="Albedo of the table behind the plate (default 0.4; about 0.03: a dark table the decoder masks)."),
    calib: Path = typer.Option(None, "--calib", help="Render with this triangulation FRINGE.json (camera, projector, pattern, frames) instead of drawing one."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Render the plate scene under projected fringes at the calibration's periods and shifts."""
    from fusedge.jobs.sim import sim_fringe_files

    g = None if gamma.strip().lower() in ("none", "null", "1") else _floats(gamma, "--gamma")[0]
    result = sim_fringe_files(out, seed=seed, calibration=calib, image_size=image_size, mm_per_px=mm_per_px,
                              periods_px=_floats(periods, "--periods"), steps=steps, gamma=g, texture=texture,
                              noise_gl=noise_gl, phase_noise_mm=phase_noise_mm, blur_sigma_px=blur,
                              reference_plane=reference_plane, noise_seed=noise_seed, table_albedo=table_albedo)
    emit(result, as_json, _human)
