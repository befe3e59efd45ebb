"""Repeat's report: the summary text, the run plot (Fig. 9 of the 2018 paper) and the files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["repeat_summary", "plot_repeat", "write_repeat_outputs"]


def repeat_summary(s: dict) -> str:
    """The human summary `fusedge repeat` prints."""
    lines = [f"fusedge repeat: {s['n_runs']} runs, {s['missed_detections']} missed detections"]
    for f in s["features"]:
        extra = ""
        if "truth_mm" in f:
            extra += f"  bias {1e3 * f['bias_mm']:+.2f} um"
        if "std_over_crb" in f:
            extra += f"  std/CRB {f['std_over_crb']:.2f}"
        lines.append(f"  {f['name']:<14} mean {f['mean_mm']:.4f} mm  std {1e3 * f['std_mm']:.2f} um  "
                     f"repeatability {f['repeatability_pct']:.4f} %{extra}")
    from fusedge.report.exports import gauge_lines

    return "\n".join(lines + gauge_lines(s.get("gauge_study")))


def write_repeat_outputs(out_dir: str | os.PathLike, stats: dict) -> dict:
    """Write ``repeat.png`` and ``repeat.json`` atomically; returns name -> path."""
    from fusedge.io import write_json_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plot_repeat(stats, out / "repeat.png")
    return {"plot": out / "repeat.png", "result": write_json_atomic(out / "repeat.json", stats)}


def plot_repeat(stats: dict, path) -> None:
    """Fig. 9 of the paper: each feature's value per run, with mean and +-1 std (and the truth)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fusedge.io import atomic_path

    feats = stats["features"]
    fig, axes = plt.subplots(len(feats), 1, figsize=(7, 2.2 * len(feats) + 0.5), squeeze=False)
    for ax, f in zip(axes[:, 0], feats):
        v = np.array(f["values_mm"])
        ax.plot(np.arange(1, len(v) + 1), v, "o-", ms=3, lw=0.8, label="measured")
        ax.axhline(f["mean_mm"], color="k", lw=0.8, label=f"mean {f['mean_mm']:.4f} mm")
        ax.axhspan(f["mean_mm"] - f["std_mm"], f["mean_mm"] + f["std_mm"], color="0.85", label=f"+-1 std {1e3 * f['std_mm']:.2f} um")
        if "truth_mm" in f:
            ax.axhline(f["truth_mm"], color="r", ls="--", lw=0.8, label=f"truth {f['truth_mm']:.4f} mm")
        ax.set_ylabel(f"{f['name']} (mm)")
        ax.legend(fontsize=7, loc="best")
        ax.ticklabel_format(useOffset=False)
    axes[-1, 0].set_xlabel("run")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
