"""Template context of the fuse and reconstruct (laser, fringe) reports."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusedge.report.html._assets import (COLOURS, cloud_views, figure, heat_map, png_data_uri, read_display_image,
                                         shrink, svg_of)

_VERDICT_KEYS = {"ok": "pass", "doubtful": "doubtful", "failed": "above"}


def _quality_verdict(q: dict | None, fallback: str):
    if not isinstance(q, dict) or "verdict" not in q:
        fg, bg = COLOURS["measured"]
        return {"word": fallback, "detail": "no trust score in this result", "fg": fg, "bg": bg}
    key = _VERDICT_KEYS.get(q["verdict"], "doubtful")
    fg, bg = COLOURS[key]
    detail = q.get("reason") or ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                          for k, v in q.items() if k != "verdict" and not isinstance(v, (dict, list)))
    return {"word": str(q["verdict"]).upper(), "detail": detail, "fg": fg, "bg": bg}


def _flat(d: dict, prefix="") -> list[tuple[str, str]]:
    """(key, value text) pairs of a nested dict, for a plain key/value table."""
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out += _flat(v, f"{prefix}{k}.")
        elif isinstance(v, float):
            out.append((prefix + k, f"{v:.6g}"))
        elif isinstance(v, list) and len(v) > 6:
            out.append((prefix + k, f"[{len(v)} values]"))
        else:
            out.append((prefix + k, str(v)))
    return out


def _edge_map(points_px, shape, colour) -> str:
    h, w = shape
    img = np.zeros((h, w, 3), np.uint8)
    p = np.rint(np.asarray(points_px, float)).astype(int) if len(points_px) else np.zeros((0, 2), int)
    p = p[(p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)]
    img[p[:, 1], p[:, 0]] = colour
    return png_data_uri(img)


def fuse_context(result: dict, out_dir: Path) -> dict:
    fused = read_display_image(out_dir / "fused.png")
    maps = []
    npz = out_dir / "fused_edges.npz"
    if npz.is_file() and fused is not None:
        z = np.load(npz)
        pts, lab, rpx = z["points_px"], z["labels"], z["range_px"]
        rng = rpx[(lab != 1) & np.all(np.isfinite(rpx), axis=1)]
        shape_r = (int(np.nanmax(rng[:, 1])) + 2, int(np.nanmax(rng[:, 0])) + 2) if len(rng) else fused.shape[:2]
        maps = [{"title": "range edges (range frame)", "src": _edge_map(rng, shape_r, (80, 80, 255))},
                {"title": "intensity edges (intensity frame)", "src": _edge_map(pts[lab != 0], fused.shape[:2],
                                                                                (80, 220, 80))}]
    ctrl = [{"n": k + 1, "range_px": c["range_px"], "intensity_px": c["intensity_px"]}
            for k, c in enumerate(result.get("control_points", []))]
    H, W = fused.shape[:2] if fused is not None else (0, 0)
    rad = max(6.0, W / 110)
    callouts = [{"n": c["n"], "id": f"P{c['n']}", "x": c["intensity_px"][0], "y": c["intensity_px"][1],
                 "ax": c["intensity_px"][0], "ay": c["intensity_px"][1], "r": rad, "font": rad * 1.2,
                 "fg": "#ffffff", "bg": "#8250df"} for c in ctrl]
    sigs = sorted((out_dir / "plots").glob("signature_*.png")) if (out_dir / "plots").is_dir() else []
    sig_imgs = [{"title": p.stem, "src": png_data_uri(read_display_image(p))} for p in sigs[:24]]
    q = result.get("quality")
    return {"kind": "fuse", "title": "Edge-map fusion report", "verdict": _quality_verdict(q, "FUSED"),
            "overview": None if fused is None else {"src": png_data_uri(shrink(fused)), "w": W, "h": H},
            "callouts": callouts, "maps": maps, "control_points": ctrl, "signatures": sig_imgs,
            "quality_rows": _flat(q) if isinstance(q, dict) else [],
            "facts": [("path", result.get("path")), ("ICP iterations", result.get("icp", {}).get("iterations")),
                      ("ICP rms (px)", f"{result.get('icp', {}).get('rms_px', float('nan')):.3f}"),
                      ("ICP pairs", result.get("icp", {}).get("n_matched")),
                      ("edges both / range only / intensity only",
                       " / ".join(str(result.get("edges", {}).get(k)) for k in ("both", "range_only", "intensity_only"))),
                      ("closed regions range / intensity",
                       f"{result.get('regions', {}).get('range')} / {result.get('regions', {}).get('intensity')}"),
                      ("note", result.get("note") or "")],
            "affine": result.get("affine_range_to_intensity"), "inputs": []}


def _cloud(out_dir: Path):
    p = out_dir / "cloud.ply"
    if not p.is_file():
        return None
    from fusedge.io import read_cloud

    try:
        return cloud_views(read_cloud(p).points_mm)
    except Exception:  # noqa: BLE001 - a cloud the report cannot read is left out, not fatal
        return None


def _tiff(path):
    p = Path(path)
    if not p.is_file():
        return None
    import tifffile

    return np.asarray(tifffile.imread(p), float)


def laser_context(result: dict, out_dir: Path) -> dict:
    views = result.get("views", [])
    chart = None
    rms = [(v.get("folder", f"view{k}"), v.get("registration_rms_mm")) for k, v in enumerate(views)]
    if any(r is not None for _, r in rms):
        fig, (ax,) = figure(6.0, 2.4)
        names = [n for n, _ in rms]
        ax.bar(names, [1e3 * r if r is not None else 0 for _, r in rms], color="#54aeff", edgecolor="#0969da")
        ax.set_ylabel("registration rms (µm)", fontsize=8)
        ax.set_title("registration residual to view 0, per view", fontsize=9)
        ax.tick_params(labelsize=7)
        chart = svg_of(fig)
    hm = result.get("height_map", {})
    height = _tiff(out_dir / hm.get("file", "height.tiff"))
    ext = None
    if height is not None and hm.get("origin_xy_mm") is not None:
        x0, y0 = hm["origin_xy_mm"]
        p = hm["pitch_mm"]
        ext = (x0 - p / 2, x0 + (height.shape[1] - 0.5) * p, y0 - (height.shape[0] - 0.5) * p, y0 + p / 2)
    fg, bg = COLOURS["measured"]
    worst = max((r for _, r in rms if r is not None), default=None)
    return {"kind": "laser", "title": "Laser reconstruction report",
            "verdict": {"word": "RECONSTRUCTED", "fg": fg, "bg": bg,
                        "detail": f"{len(views)} view(s), {result.get('cloud', {}).get('n_points')} points"
                                  + ("" if worst is None else f", worst registration rms {1e3 * worst:.1f} µm")},
            "views": views, "chart": chart,
            "height": None if height is None else heat_map(height, label="height (mm)", extent=ext),
            "edges": (lambda im: None if im is None else png_data_uri(im))(read_display_image(out_dir / "edges.png")),
            "cloud_views": _cloud(out_dir), "facts": _flat({k: result[k] for k in ("kind", "stripe_method", "icp_method",
                                                                                  "cloud", "timing_s") if k in result}),
            "inputs": []}


def fringe_context(result: dict, out_dir: Path) -> dict:
    files = {k: Path(v) for k, v in (result.get("files") or {}).items()}
    depth = _tiff(files.get("depth", out_dir / "depth.tiff"))
    tex = read_display_image(files.get("texture", out_dir / "texture.png"))
    qual = read_display_image(files.get("quality", out_dir / "quality.png"))
    s = result.get("stats", {})
    fg, bg = COLOURS["measured"]
    return {"kind": "fringe", "title": "Fringe reconstruction report",
            "verdict": {"word": "RECONSTRUCTED", "fg": fg, "bg": bg,
                        "detail": f"{s.get('n_points')} points, {100 * s.get('valid_fraction', 0):.1f} % of the pixels"},
            "height": None if depth is None else heat_map(depth, label="depth (mm)"),
            "images": [{"title": t, "src": png_data_uri(im)} for t, im in (("texture", tex), ("fringe modulation", qual))
                       if im is not None],
            "cloud_views": _cloud(files.get("cloud", out_dir / "cloud.ply").parent),
            "facts": _flat({k: v for k, v in result.items() if k not in ("files",)}), "inputs": [], "views": []}
