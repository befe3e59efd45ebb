"""Make the documentation's figures from the simulators, with the commands a user runs.

    .venv/bin/python docs/figures/make_figures.py            # docs/img/generated/*.png (make docs runs this)
    .venv/bin/python docs/figures/make_figures.py --readme   # also docs/img/overlay.png, the README's picture

Every figure is the output of a ``fusedge`` command (run in-process through ``fusedge.cli.app.run``) on
a simulated scene with a fixed seed, so the same code gives the same pictures. The files are written
to a temporary folder and moved into place at the end.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

DOCS = Path(__file__).resolve().parents[1]
OUT = DOCS / "img" / "generated"
README_IMG = DOCS / "img" / "overlay.png"


def fusedge(*args) -> None:
    import contextlib
    import io

    from fusedge.cli.app import run

    with contextlib.redirect_stdout(io.StringIO()):
        code = run([str(a) for a in args])
    if code != 0:
        raise SystemExit(f"make_figures: `fusedge {' '.join(map(str, args))}` exited {code}")


def resize_width(img: np.ndarray, width: int) -> np.ndarray:
    h, w = img.shape[:2]
    return cv2.resize(img, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)


def save(path: Path, img_bgr: np.ndarray) -> None:
    if not cv2.imwrite(str(path), img_bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise SystemExit(f"make_figures: cannot write {path}")


def measure_figures(tmp: Path, out: Path) -> np.ndarray:
    """The overlay of `measure` (whole, and a crop around the smallest hole at full resolution)."""
    fusedge("sim", "plate", "--seed", 7, "--texture", "shiny", "--out", tmp / "plate")
    fusedge("measure", "--image", tmp / "plate/image.png", "--cloud", tmp / "plate/cloud.ply",
            "--calib", tmp / "plate/calib.json", "--out", tmp / "meas")
    overlay = cv2.imread(str(tmp / "meas/overlay.png"), cv2.IMREAD_COLOR)
    save(out / "overlay.png", resize_width(overlay, 1000))
    result = json.loads((tmp / "meas/result.json").read_text())
    truth = json.loads((tmp / "plate/truth.json").read_text())
    hole = max(result["holes"], key=lambda h: h["diameter_mm"])
    r_px = hole["diameter_mm"] / 2 / truth["mm_per_px"]
    x, y = (int(round(v)) for v in hole["center_px"])
    half = int(0.3 * r_px)  # the bottom of the rim (away from the labels), the whole ROI across it
    h, w = overlay.shape[:2]
    y_rim = int(y + r_px)
    crop = overlay[max(0, y_rim - half):min(h, y_rim + half), max(0, x - half):min(w, x + half)]
    save(out / "overlay_crop.png", cv2.resize(crop, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST))
    return overlay


def repeat_figure(tmp: Path, out: Path) -> None:
    fusedge("repeat", "--sim", 2, "--runs", 8, "--image-size", 800, 600, "--out", tmp / "rep")
    shutil.copyfile(tmp / "rep/repeat.png", out / "repeat.png")


def fuse_figures(tmp: Path, out: Path) -> None:
    fusedge("sim", "block", "--seed", 3, "--out", tmp / "block")
    fusedge("fuse", "--range", tmp / "block/range.tiff", "--intensity", tmp / "block/intensity.png",
            "--out", tmp / "fz", "--plots")
    shutil.copyfile(tmp / "fz/fused.png", out / "fused.png")
    shutil.copyfile(tmp / "fz/plots/signature_range_00.png", out / "signature_range.png")
    shutil.copyfile(tmp / "fz/plots/signature_intensity_00.png", out / "signature_intensity.png")


def _panels(images, titles, path: Path, cmaps) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(images), figsize=(4.2 * len(images), 3.6), dpi=110)
    for ax, im, title, cmap in zip(axes, images, titles, cmaps):
        shown = ax.imshow(im, cmap=cmap)
        ax.set_title(title, fontsize=10)
        ax.set_axis_off()
        if cmap not in ("gray",):
            fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.02)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def fringe_figure(tmp: Path, out: Path) -> None:
    fusedge("sim", "fringe", "--seed", 0, "--texture", "fibre", "--phase-noise-mm", 0.005, "--out", tmp / "fr")
    fusedge("reconstruct", "fringe", tmp / "fr", "--calib", tmp / "fr/FRINGE.json", "--out", tmp / "frec")
    frame = cv2.imread(str(tmp / "fr/p0016_s0.png"), cv2.IMREAD_UNCHANGED)
    texture = cv2.imread(str(tmp / "frec/texture.png"), cv2.IMREAD_UNCHANGED)
    quality = cv2.imread(str(tmp / "frec/quality.png"), cv2.IMREAD_UNCHANGED)
    _panels([frame, texture, quality],
            ["fringe frame (16 px period, shift 0)", "mean A: texture.png", "modulation B: quality.png"],
            out / "fringe.png", ["gray", "gray", "magma"])


def laser_figure(tmp: Path, out: Path) -> None:
    import tifffile

    # one view: a coarse multi-view scan is refused by the registration check (docs/reconstruct.md)
    fusedge("sim", "laser", "--out", tmp / "scan", "--views", 1, "--frames", 100, "--seed", 3)
    fusedge("reconstruct", "laser", tmp / "scan", "--calib", tmp / "scan/laser.json", "--out", tmp / "lrec")
    height = tifffile.imread(tmp / "lrec/height.tiff")
    edges = cv2.imread(str(tmp / "lrec/edges.png"), cv2.IMREAD_GRAYSCALE)
    _panels([height, edges], ["height.tiff (mm above the platform)", "edges.png (LoG zero crossings)"],
            out / "laser.png", ["viridis", "gray"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--readme", action="store_true", help="also write docs/img/overlay.png (README picture)")
    a = ap.parse_args(argv)
    tic = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fusedge-figures-") as t:
        tmp = Path(t)
        stage = tmp / "out"
        stage.mkdir()
        overlay = measure_figures(tmp, stage)
        repeat_figure(tmp, stage)
        fuse_figures(tmp, stage)
        fringe_figure(tmp, stage)
        laser_figure(tmp, stage)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        old = OUT.with_name(OUT.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        if OUT.exists():
            OUT.rename(old)
        shutil.copytree(stage, OUT)
        shutil.rmtree(old, ignore_errors=True)
        if a.readme:
            save(README_IMG, resize_width(overlay, 800))
    print(f"make_figures: {len(list(OUT.glob('*.png')))} figures in {OUT.relative_to(DOCS.parent)} "
          f"({time.perf_counter() - tic:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
