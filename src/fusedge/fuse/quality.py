"""Trust score of an alignment between a range edge map and an intensity edge map, and its verdict.

An alignment is judged by what it does to **all** range edges (not to the pairs an ICP kept):

* ``within_1px`` / ``within_3px``: the fraction of mapped range edge points with an intensity edge
  point of the same orientation (normals within ``arccos(min_cos)``, sign ignored: edge polarity
  differs between the modalities) within 1 px / 3 px, distance measured along the intensity edge's
  normal (point-to-line, what sub-pixel edges measure);
* ``intensity_explained``: the fraction of intensity edge points with a mapped range edge point
  within ``label_tol_px`` (the rest are shadows, paint, texture -- or a wrong alignment);
* ``residual_rms_px`` / ``residual_median_px``: RMS and median of that point-to-line distance over
  all range edge points, an unmatched point counting as ``cap_px``;
* ``support_extent``: how far the range edges within 1 px spread over the range map's data (the
  smaller of their x and y spans, 2nd-98th percentile, over the data's bounding box): a map that
  rests on the edges of one small pocket is an extrapolation everywhere else.

The verdict compares ``within_1px`` with thresholds and with the same score of a *null hypothesis*
(the same map scored against the intensity edges shifted cyclically by half the image, and by a
third / two thirds; the higher of the two): an alignment that does not clearly beat the agreement
chance gives with edges as dense and as oriented as these is not an alignment. The thresholds are calibrated on the benchmark (``benchmarks/fuse.py``, table in
``docs/fuse.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fusedge.fuse.affine import map_points

VERDICTS = ("ok", "doubtful", "failed")

# Calibrated on benchmarks/fuse.py (see docs/fuse.md, "Verdict calibration"): every benchmark
# scene with within_1px >= OK_WITHIN_1PX and within_1px >= OK_NULL_RATIO x null had its worst
# corner within 1.5 px.
OK_WITHIN_1PX = 0.70
OK_NULL_RATIO = 2.0
OK_SUPPORT_EXTENT = 0.5
FAILED_WITHIN_1PX = 0.25
FAILED_NULL_RATIO = 1.3


@dataclass(frozen=True)
class EdgeAgreement:
    """How well one affine puts the range edges onto the intensity edges (see the module doc)."""

    within_1px: float
    within_3px: float
    intensity_explained: float
    residual_rms_px: float
    residual_median_px: float
    n_range: int
    n_intensity: int
    support_extent: float = 1.0

    @property
    def score(self) -> float:
        """The trust score that ranks hypotheses: ``within_1px``."""
        return self.within_1px

    def to_dict(self) -> dict:
        return {"within_1px": round(self.within_1px, 4), "within_3px": round(self.within_3px, 4),
                "intensity_explained": round(self.intensity_explained, 4),
                "residual_rms_px": round(self.residual_rms_px, 4),
                "residual_median_px": round(self.residual_median_px, 4),
                "support_extent": round(self.support_extent, 4),
                "n_range_edges": self.n_range, "n_intensity_edges": self.n_intensity}


def _mapped_normals(A, normals):
    m = np.asarray(normals, dtype=np.float64) @ np.linalg.inv(np.asarray(A, dtype=np.float64)[:2, :2])
    return m / np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)


def oriented_distance(A, range_px, range_normals, intensity_px, intensity_normals, tree=None, *,
                      cap_px: float = 3.0, min_cos: float = 0.8, k: int = 6) -> np.ndarray:
    """(N,) point-to-line distance of each mapped range edge point to the nearest intensity edge
    point of the same orientation within ``cap_px`` (inf where there is none)."""
    rp = np.asarray(range_px, dtype=np.float64).reshape(-1, 2)
    ip = np.asarray(intensity_px, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(rp), np.inf)
    if not len(rp) or not len(ip):
        return out
    tree = cKDTree(ip) if tree is None else tree
    p = map_points(A, rp)
    kk = min(k, len(ip))
    d, j = tree.query(p, k=kk, distance_upper_bound=cap_px)
    d, j = d.reshape(len(rp), kk), j.reshape(len(rp), kk)
    ok = np.isfinite(d)
    jj = np.where(ok, j, 0)
    inorm = np.asarray(intensity_normals, dtype=np.float64)[jj]                  # (N, k, 2)
    m = _mapped_normals(A, range_normals)
    ok &= np.abs(np.einsum("nkc,nc->nk", inorm, m)) >= min_cos
    line = np.abs(np.einsum("nkc,nkc->nk", inorm, p[:, None, :] - ip[jj]))
    line = np.where(ok, line, np.inf)
    out = line.min(axis=1)
    out[out > cap_px] = np.inf
    return out


def edge_agreement(A, range_px, range_normals, intensity_px, intensity_normals, tree=None, *,
                   cap_px: float = 3.0, min_cos: float = 0.8, label_tol_px: float = 2.0,
                   data_bbox=None) -> EdgeAgreement:
    """The trust score of affine ``A`` (range px -> intensity px) over all edge points.

    ``data_bbox`` (x0, y0, x1, y1): the range map's data (default: the range edges' own bounding
    box), the reference of ``support_extent``.
    """
    rp = np.asarray(range_px, dtype=np.float64).reshape(-1, 2)
    ip = np.asarray(intensity_px, dtype=np.float64).reshape(-1, 2)
    if not len(rp) or not len(ip) or not np.all(np.isfinite(A)):
        return EdgeAgreement(0.0, 0.0, 0.0, cap_px, cap_px, len(rp), len(ip))
    d = oriented_distance(A, rp, range_normals, ip, intensity_normals, tree, cap_px=cap_px, min_cos=min_cos)
    dc = np.minimum(d, cap_px)
    dm, _ = cKDTree(map_points(A, rp)).query(ip, distance_upper_bound=label_tol_px)
    x0, y0, x1, y1 = (*rp.min(axis=0), *rp.max(axis=0)) if data_bbox is None else data_bbox
    on = rp[d <= 1.0]
    if len(on) >= 2:
        lo, hi = np.percentile(on, [2, 98], axis=0)
        extent = float(min((hi[0] - lo[0]) / max(x1 - x0, 1.0), (hi[1] - lo[1]) / max(y1 - y0, 1.0)))
    else:
        extent = 0.0
    return EdgeAgreement(float(np.mean(d <= 1.0)), float(np.mean(d <= 3.0)), float(np.mean(np.isfinite(dm))),
                         float(np.sqrt(np.mean(dc ** 2))), float(np.median(dc)), len(rp), len(ip),
                         min(extent, 1.0))


NULL_SHIFTS = {"shifted": (1 / 2, 1 / 2), "shifted-third": (1 / 3, 2 / 3)}


def null_edges(intensity_px, intensity_normals, shape, kind: str):
    """The intensity edges of a null hypothesis, returns (points, normals).

    ``kind`` "shifted": moved cyclically by half the image in x and y; "shifted-third": by a third
    in x and two thirds in y; "rotated": the image rotated by 180 degrees about its centre (not used
    by the verdict: a centred, nearly symmetric part rotated by 180 degrees coincides with itself,
    which is the part's symmetry, not chance agreement).
    """
    h, w = shape
    p = np.asarray(intensity_px, dtype=np.float64)
    if kind == "rotated":
        return np.column_stack([w - 1 - p[:, 0], h - 1 - p[:, 1]]), -np.asarray(intensity_normals)
    if kind in NULL_SHIFTS:
        fx, fy = NULL_SHIFTS[kind]
        return (np.column_stack([np.mod(p[:, 0] + fx * w, w), np.mod(p[:, 1] + fy * h, h)]),
                np.asarray(intensity_normals))
    raise ValueError(f"null kind must be 'rotated', 'shifted' or 'shifted-third', got {kind!r}")


def verdict(score: float, null_score: float, support_extent: float = 1.0, *,
            ok_within_1px: float = OK_WITHIN_1PX, ok_null_ratio: float = OK_NULL_RATIO,
            ok_support_extent: float = OK_SUPPORT_EXTENT, failed_within_1px: float = FAILED_WITHIN_1PX,
            failed_null_ratio: float = FAILED_NULL_RATIO) -> tuple[str, str]:
    """(verdict, reason) from the best hypothesis' ``within_1px``, its null's and its support."""
    ratio = score / max(null_score, 0.01)
    if score < failed_within_1px:
        return "failed", (f"only {score:.0%} of the range edges lie within 1 px of an intensity edge of "
                          f"the same orientation (failed below {failed_within_1px:.0%})")
    if ratio < failed_null_ratio:
        return "failed", (f"the alignment does not beat its null hypothesis: {score:.0%} of the range "
                          f"edges within 1 px against {null_score:.0%} for the intensity image shifted "
                          f"(ratio {ratio:.2f} < {failed_null_ratio})")
    if score < ok_within_1px:
        return "doubtful", (f"{score:.0%} of the range edges within 1 px of an intensity edge of the same "
                            f"orientation (ok needs {ok_within_1px:.0%})")
    if ratio < ok_null_ratio:
        return "doubtful", (f"the alignment beats its null hypothesis only by {ratio:.2f}x ({score:.0%} "
                            f"against {null_score:.0%}; ok needs {ok_null_ratio}x)")
    if support_extent < ok_support_extent:
        return "doubtful", (f"the map rests on range edges spanning only {support_extent:.0%} of the range "
                            f"data (ok needs {ok_support_extent:.0%}): elsewhere it is an extrapolation")
    return "ok", f"{score:.0%} of the range edges within 1 px ({ratio:.1f}x the null hypothesis)"
