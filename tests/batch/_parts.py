"""Tiny simulated parts for the batch tests: good, out of tolerance, a truncated cloud, a plate with no hole."""

from __future__ import annotations

import json
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np

SIZE = (320, 240)
NOMINAL_MM = 2.0
TOL_MM = 0.02
GEOMETRY = dict(texture="plain", image_size=SIZE, mm_per_px=0.02)


@contextmanager
def thread_client():
    """A client of an in-process Dask cluster (one worker thread): fast to start."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def _scene(diameter_mm: float, noise_seed: int):
    from fusedge.sim.plate import simulate_plate

    return simulate_plate(3, diameters_mm=[diameter_mm], noise_seed=noise_seed, **GEOMETRY)


def _blank_plate(scene, folder: Path) -> None:
    """The scene's plate top with no hole: a flat cloud over the field of view and a plain image."""
    import cv2

    from fusedge.sim.render import back_project_to_plane

    w, h = SIZE
    g = scene.geometry
    u, v = np.meshgrid(np.linspace(-0.5, w - 0.5, 4 * w // 3), np.linspace(-0.5, h - 0.5, 4 * h // 3))
    pts = back_project_to_plane(scene.camera, np.stack([u.ravel(), v.ravel()], 1), g.normal, g.d_mm)
    rng = np.random.default_rng(7)
    pts += rng.normal(0, 0.01, pts.shape)
    np.save(folder / "cloud.npy", pts)
    img = np.clip(180 + rng.normal(0, 1.5, (h, w)), 0, 255).astype(np.uint8)
    cv2.imwrite(str(folder / "image.png"), img)
    (folder / "calib.json").write_text(json.dumps(scene.calib))


def make_parts(root: Path, n_good: int = 2) -> dict:
    """Writes ``root/parts/<id>/`` captures, ``root/manifest.csv`` and ``root/recipe.toml``.

    Returns ``{"manifest", "recipe", "expected": {part_id: status}, "error_kind": {part_id: kind}, "truth_cd_mm"}``.
    """
    from fusedge.sim.plate import write_plate_scene

    parts = root / "parts"
    expected, kinds = {}, {}
    good = None
    for k in range(n_good):
        s = _scene(NOMINAL_MM, 100 + k)
        good = good or s
        write_plate_scene(s, parts / f"G{k:02d}")
        expected[f"G{k:02d}"] = "pass"
    write_plate_scene(_scene(NOMINAL_MM + 0.1, 200), parts / "OOT")
    expected["OOT"] = "fail"
    trunc = parts / "TRUNC"
    shutil.copytree(parts / "G00", trunc)
    data = (trunc / "cloud.ply").read_bytes()
    (trunc / "cloud.ply").write_bytes(data[: len(data) // 2])
    expected["TRUNC"], kinds["TRUNC"] = "error", "input"
    (parts / "NOHOLE").mkdir()
    _blank_plate(good, parts / "NOHOLE")
    expected["NOHOLE"], kinds["NOHOLE"] = "error", "nothing-found"
    lines = ["part_id,image,cloud,calib"]
    for pid in expected:
        cloud = "cloud.npy" if pid == "NOHOLE" else "cloud.ply"
        lines.append(f"{pid},parts/{pid}/image.png,parts/{pid}/{cloud},parts/{pid}/calib.json")
    (root / "manifest.csv").write_text("\n".join(lines) + "\n")
    cd = good.truth["critical_dimensions"][0]["distance_mm"]
    # the hole only: the boundary line of these tiny plates is "doubtful" (its side face is < 1 px wide)
    (root / "recipe.toml").write_text(
        f'[[holes]]\nname = "H1"\ndiameter_mm = {NOMINAL_MM}\ntolerance_mm = {TOL_MM}\n')
    return {"manifest": root / "manifest.csv", "recipe": root / "recipe.toml", "expected": expected,
            "error_kind": kinds, "truth_cd_mm": cd, "truth_d_mm": NOMINAL_MM}


def write_repeat_manifest(folder: Path, n: int, *, parts_root: Path, name: str = "many.csv") -> Path:
    """A manifest of ``n`` good parts in ``folder`` (the two good captures of ``parts_root`` listed
    again under new part ids)."""
    lines = ["part_id,image,cloud,calib"]
    for k in range(n):
        src = parts_root / "parts" / f"G{k % 2:02d}"
        lines.append(f"M{k:03d},{src}/image.png,{src}/cloud.ply,{src}/calib.json")
    path = folder / name
    path.write_text("\n".join(lines) + "\n")
    return path
