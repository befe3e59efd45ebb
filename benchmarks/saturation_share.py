"""How much of each benchmark scene's captures is saturated (issue 17's robustness target "camera
saturation in 1 % of pixels": which scenes of `benchmarks/fringe.py` and `benchmarks/laser.py` test it).

Neither benchmark states the saturated share of its captures. This script renders the same scenes
(the scripts' own ``SCENES`` lists, the same simulators and settings) and counts, reconstructing
nothing:

* fringe (`fusedge.sim.fringe.simulate_fringe`, every frame of the capture): the pixels saturated
  (255) in at least one frame, as a share of the image and of the lit plate top;
* laser (`fusedge.sim.laser.simulate_laser_scan`, view 0 only, ``--frames`` frames evenly over the
  scan instead of 250: the share per frame does not depend on how many there are): per frame the
  saturated pixels as a share of the image and of the stripe's pixels (above ``STRIPE_GL``), and the
  share of the stripe's columns with a saturated core (median over the frames; the worst frame's
  image share beside it).

Run: ``.venv/bin/python benchmarks/saturation_share.py [--frames 25] [--write benchmarks/results/saturation_share.md]``
(about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import datetime
import tempfile
from pathlib import Path

import cv2
import numpy as np

from fusedge.sim.fringe import simulate_fringe
from fusedge.sim.laser import simulate_laser_scan
from fusedge.sim.plate import TOP

from _machine import machine_line  # benchmarks/_machine.py (the script's folder is on sys.path)

#: a laser frame's pixel is the stripe's above this (the simulator's ambient is 12 GL, its noise 2-4 GL)
STRIPE_GL = 60


def fringe_rows() -> list[str]:
    from fringe import SCENES  # benchmarks/fringe.py

    rows = []
    for label, kw, _ in SCENES:
        kw = dict(kw)
        seed = kw.pop("seed")
        sim = simulate_fringe(seed, **kw)
        sat = np.any(np.stack([np.asarray(f) for f in sim.frames.values()]) >= 255, axis=0)
        top = (sim.label == TOP) & sim.lit
        rows.append(f"| {label} | {seed} | {100 * sat.mean():.2f} % | {100 * sat[top].mean():.2f} % |")
    return rows


def laser_rows(n_frames: int) -> list[str]:
    from laser import SCENES  # benchmarks/laser.py

    rows = []
    for label, seed, kw in SCENES:
        with tempfile.TemporaryDirectory() as tmp:
            simulate_laser_scan(tmp, seed=seed, n_views=1, n_frames=n_frames, **kw)
            frames = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted(Path(tmp, "view0").glob("*.png"))]
        a = np.stack(frames)
        sat, lit = a >= 255, a > STRIPE_GL
        of_image = sat.mean(axis=(1, 2))
        of_stripe = sat.sum(axis=(1, 2)) / np.maximum(lit.sum(axis=(1, 2)), 1)
        cols = sat.any(axis=1).sum(axis=1) / np.maximum(lit.any(axis=1).sum(axis=1), 1)
        rows.append(f"| {label} | {seed} | {100 * np.median(of_image):.2f} % (max {100 * of_image.max():.2f} %) "
                    f"| {100 * np.median(of_stripe):.1f} % | {100 * np.median(cols):.0f} % |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=25, help="laser frames of view 0 per scene")
    ap.add_argument("--write", type=Path, help="write the Markdown here")
    args = ap.parse_args()
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"# Saturated share of the benchmark scenes' captures -- {now}", "", f"machine: {machine_line()}", "",
             "`benchmarks/saturation_share.py`: the scenes of `benchmarks/fringe.py` and `benchmarks/laser.py` "
             "rendered again with their settings; nothing is reconstructed (their accuracy is in those files).", "",
             "## Fringe (`benchmarks/fringe.py`'s 28 scenes): pixels saturated in at least one frame", "",
             "| scene | seed | of the image | of the lit plate top |", "|---|---|---|---|", *fringe_rows(), "",
             f"## Laser (`benchmarks/laser.py`'s 12 scenes): view 0, {args.frames} frames over the scan", "",
             f"Per frame, median over the frames; the stripe's pixels: above {STRIPE_GL} GL.", "",
             "| scene | seed | saturated, of the image | of the stripe's pixels | stripe columns with a saturated core |",
             "|---|---|---|---|---|", *laser_rows(args.frames), ""]
    text = "\n".join(lines)
    print(text)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
