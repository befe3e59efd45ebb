"""The demo job: simulate a fibre plate, measure it with the measure job, compare with the truth."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

__all__ = ["demo", "truth_comparison"]


def truth_comparison(result: dict, truth: dict, *, match_mm: float = 0.5) -> list[dict]:
    """Per truth hole: the measured hole within ``match_mm`` of its centre and the errors (mm).

    Returns one dict per truth hole: ``{"truth_hole", "hole" (None: not found), "diameter_error_mm",
    "center_error_mm", "cd_error_mm" (None without a CD to line 0)}``.
    """
    out = []
    for i, h in enumerate(truth["holes"]):
        c = np.asarray(h["center_mm"], float)
        d = [float(np.linalg.norm(np.asarray(m["center_mm"]) - c)) for m in result["holes"]]
        if not d or min(d) > match_mm:
            out.append({"truth_hole": i, "hole": None, "diameter_error_mm": None, "center_error_mm": None,
                        "cd_error_mm": None})
            continue
        k = int(np.argmin(d))
        cd_err = None
        for cd in truth["critical_dimensions"]:
            if cd["hole"] != i:
                continue
            mc = [x for x in result["critical_dimensions"] if x["hole"] == k and x["line"] == 0]
            if mc:
                cd_err = mc[0]["distance_mm"] - cd["distance_mm"]
        out.append({"truth_hole": i, "hole": k, "diameter_error_mm": result["holes"][k]["diameter_mm"] - h["diameter_mm"],
                    "center_error_mm": min(d), "cd_error_mm": cd_err})
    return out


def demo(out_dir: str | os.PathLike = "demo_out", *, seed: int = 0, progress=None) -> dict:
    """Simulate a fibre plate into ``out_dir/scene``, measure it into ``out_dir``, compare with the truth.

    ``progress(text)`` is called once the scene is written. Returns ``{"scene": files, "sim_s",
    "result": the measure result dict, "files": the measure job's files, "truth_comparison": [...]}``.
    """
    from fusedge.validate import number, out_folder

    number(seed, "seed", integer=True, ge=0)
    out = out_folder(out_dir)
    from fusedge.io._atomic import atomic_folder
    from fusedge.jobs.measure import measure_job
    from fusedge.sim.plate import simulate_plate, write_plate_scene

    existed = out.exists()
    tic = time.perf_counter()
    scene = simulate_plate(seed, texture="fibre")
    try:
        with atomic_folder(out / "scene"):  # the scene appears whole: the measure job reads it
            files = write_plate_scene(scene, out / "scene")
        sim_s = time.perf_counter() - tic
        if progress:
            progress(f"simulated a fibre plate (seed {seed}) in {sim_s:.1f} s: {out / 'scene'}")
        result, written = measure_job(files["image"], files["cloud"], files["calib"], out)
    except BaseException:
        if not existed:  # a failed demo leaves nothing
            shutil.rmtree(out, ignore_errors=True)
        raise
    truth = json.loads(Path(files["truth"]).read_text())
    return {"scene": files, "sim_s": sim_s, "result": result, "files": [written["result"], *(f for k, f in written.items() if k != "result")],
            "truth_comparison": truth_comparison(result, truth)}
