"""Self-contained assets for the HTML report: images as base64 data URIs, plots as inline SVG."""

from __future__ import annotations

import base64
import hashlib
import io
from pathlib import Path

import cv2
import numpy as np

# Status colours of the report (text, background): in tolerance green, above red, below blue.
COLOURS = {"pass": ("#116329", "#dafbe1"), "above": ("#a40e26", "#ffebe9"), "below": ("#0a3069", "#ddf4ff"),
           "doubtful": ("#7d4e00", "#fff8c5"), "indeterminate": ("#6639ba", "#fbefff"), "error": ("#57606a", "#eaeef2"), "measured": ("#24292f", "#f6f8fa")}


def status_key(row: dict) -> str:
    """The colour key of a judged row: pass, above, below, indeterminate, doubtful, error or measured."""
    if row["status"] == "fail":
        return row["side"] or "above"
    return row["status"] if row["status"] in COLOURS else "measured"


def png_data_uri(image: np.ndarray) -> str:
    """``data:image/png;base64,...`` of a grey, BGR or BGRA uint8 image."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("could not encode PNG")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def shrink(image: np.ndarray, max_width: int = 1280) -> np.ndarray:
    """``image`` reduced (area averaging) to at most ``max_width`` columns, for the page-wide overview;
    the crops keep the full resolution."""
    h, w = image.shape[:2]
    if w <= max_width:
        return image
    return cv2.resize(image, (max_width, int(round(h * max_width / w))), interpolation=cv2.INTER_AREA)


def to_display(image: np.ndarray) -> np.ndarray:
    """uint8 view of an image for display: integer and float images stretched between the 0.5 and 99.5 %
    percentiles of their finite values (NaN black); uint8 unchanged."""
    if image.dtype == np.uint8:
        return image
    f = image.astype(np.float64)
    fin = np.isfinite(f)
    if not fin.any():
        return np.zeros(f.shape, np.uint8)
    lo, hi = np.percentile(f[fin], [0.5, 99.5])
    out = np.clip((np.where(fin, f, lo) - lo) / max(hi - lo, 1e-12) * 255, 0, 255)
    return out.astype(np.uint8)


def read_display_image(path) -> np.ndarray | None:
    """An image file as a uint8 array (None when absent or unreadable)."""
    p = Path(path)
    if not p.is_file():
        return None
    if p.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        try:
            return to_display(np.asarray(tifffile.imread(p)))
        except Exception:  # noqa: BLE001 - a picture the report cannot show is left out, not fatal
            return None
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    return None if img is None else to_display(img)


def crop(image: np.ndarray, cx: float, cy: float, half: float) -> tuple[np.ndarray, tuple[int, int]]:
    """A square crop of ``image`` centred on pixel (cx, cy) (clipped at the borders); returns it and its
    top-left (x0, y0)."""
    h, w = image.shape[:2]
    half = int(max(8, round(half)))
    x0, y0 = max(0, int(round(cx)) - half), max(0, int(round(cy)) - half)
    x1, y1 = min(w, int(round(cx)) + half + 1), min(h, int(round(cy)) + half + 1)
    return image[y0:y1, x0:x1], (x0, y0)


def file_sha256(path) -> str | None:
    p = Path(path)
    if not p.is_file():
        return None
    h = hashlib.sha256()
    with p.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure(width_in: float = 7.0, height_in: float = 2.6, ncols: int = 1):
    """A matplotlib figure with the report's fixed style (deterministic SVG)."""
    plt = _plt()
    import matplotlib

    matplotlib.rcParams["svg.hashsalt"] = "fusedge-report"
    fig, axes = plt.subplots(1, ncols, figsize=(width_in, height_in), squeeze=False)
    return fig, axes[0]


def svg_of(fig) -> str:
    """The figure as an inline ``<svg>`` element (no XML prolog, no date)."""
    plt = _plt()
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    s = buf.getvalue()
    return s[s.index("<svg"):]


def png_of(fig, dpi: int = 110) -> str:
    """The figure as a PNG data URI (for rasters such as height maps and point clouds)."""
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def cloud_views(points_mm: np.ndarray, *, max_points: int = 40000) -> str:
    """Top, front and side views of a cloud (coloured by z) as one PNG data URI."""
    p = np.asarray(points_mm, float)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).astype(int)]
    fig, axes = figure(10.5, 3.4, ncols=3)
    for ax, (i, j, name) in zip(axes, ((0, 1, "top (x, y)"), (0, 2, "front (x, z)"), (1, 2, "side (y, z)"))):
        ax.scatter(p[:, i], p[:, j], c=p[:, 2], s=0.3, cmap="viridis", linewidths=0, rasterized=True)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("xyz"[i] + " (mm)", fontsize=8)
        ax.set_ylabel("xyz"[j] + " (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    return png_of(fig)


def heat_map(values: np.ndarray, *, label: str, extent=None) -> str:
    """A colour-mapped scalar image (NaN blank) with a colour bar, as a PNG data URI."""
    v = np.asarray(values, float)
    fin = np.isfinite(v)
    fig, (ax,) = figure(6.5, 4.6)
    lo, hi = (np.percentile(v[fin], [0.5, 99.5]) if fin.any() else (0.0, 1.0))
    im = ax.imshow(np.ma.masked_invalid(v), cmap="viridis", vmin=lo, vmax=hi, extent=extent,
                   interpolation="nearest")
    fig.colorbar(im, ax=ax, label=label)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    return png_of(fig)
