"""Where a view's top-face outline lies between two stripes (for the planar alignment of the views).

A laser scan samples a horizontal face densely along each stripe and only once per frame across
them.  An outline edge that crosses the stripes steeply is pinned by the ends of the stripes, but
one that runs nearly *along* them lies somewhere in the gap between the last stripe on the face
and the first one off it.  Filling every such gap to its middle (spreading each stripe over one
scan step) is right on average, yet along one edge it is a staircase: an edge 0.26 deg off the
stripes, crossed by one stripe over its 122 mm, reads as ~0.5 deg (measured: the views of the
simulated scans placed within 0.3 deg of the stripes were registered 0.13-0.14 deg off).

:func:`top_face_samples` models the outline in those gaps instead.  In the (frame, position
along the stripe) occupancy of the top face, the gaps where the outline lies form chains along
each edge; where the chain steps from one gap to the next the edge crosses a stripe, at a known
point.  Between crossings the outline is interpolated linearly; beyond the last one it goes on
with the end slope; with one crossing only, the slope is the middle of the range that keeps the
edge inside both gaps, and the rest of that range (a wedge about the crossing) is unknown; with
none, the middle of the gap, as a guess (see ``guessed_xy``).  Everywhere else each stripe is spread
over one scan step as before.

Points are (N, 3) mm in the view's own platform frame; samples are (M, 2) xy mm.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from fusedge.errors import ShapeError


def spread_over_scan_step(points_mm: np.ndarray, scan_step, spacing_mm: float) -> np.ndarray:
    """Copies of the points spread over one scan step, every ``spacing_mm`` or closer:
    ``scan_step = (direction_xy (2,), step_mm)`` (None, or a step not above the spacing: the points)."""
    P = np.asarray(points_mm, dtype=np.float64)
    if scan_step is None:
        return P
    direction, step = scan_step
    step = float(step)
    if not np.isfinite(step) or step <= spacing_mm:
        return P
    n = int(np.ceil(step / spacing_mm))
    offs = ((np.arange(n) + 0.5) / n - 0.5) * step
    d = np.r_[np.asarray(direction, dtype=np.float64)[:2], 0.0]
    return (P[None, :, :] + offs[:, None, None] * d[None, None, :]).reshape(-1, 3)


def stripe_runs(points_mm: np.ndarray, frame_ids: np.ndarray, direction_xy, gap_mm: float):
    """Each stripe's runs of points along it: (the points' order by frame and along the stripe (N,),
    where a new run starts after each position of that order (N - 1,) bool: another frame or a gap
    wider than ``gap_mm`` along the stripe, the unit vector along the stripe (2,)); ``direction_xy``
    is the scan direction (the stripes advance along it, the stripe runs across it)."""
    d = np.asarray(direction_xy, dtype=np.float64)[:2]
    d = d / np.linalg.norm(d)
    e = np.array([-d[1], d[0]])
    u = points_mm[:, :2] @ e
    order = np.lexsort((u, frame_ids))
    fs, us = frame_ids[order], u[order]
    return order, (np.diff(fs) != 0) | (np.diff(us) > gap_mm), e


def top_face_samples(top_mm, frame_ids, direction_xy, *, pitch_mm: float = 0.25, u_bin_mm: float = 1.0,
                     min_chain_mm: float = 4.0, min_crossing_spacing_mm: float = 4.0):
    """Samples of a view's top face, filled between stripes by the outline model above.

    Parameters
    ----------
    top_mm : ndarray (N, 3)
        The view's top-face points.
    frame_ids : ndarray (N,) int
        The frame each point came from (frames numbered in scan order).
    direction_xy : (2,)
        The direction in which the stripes advance on a horizontal face.
    pitch_mm : float
        Sample spacing (half of it is used, so that every cell of this pitch gets a sample).
    u_bin_mm : float
        Bin along the stripes of the occupancy.
    min_chain_mm, min_crossing_spacing_mm : float
        Chains of gaps shorter than this, or crossed by stripes more often than every
        ``min_crossing_spacing_mm`` (steep edges, which the stripe ends pin down), keep the spread.

    Returns
    -------
    samples_xy : ndarray (M, 2)
        The face: every stripe point, its copies spread over one scan step outside the modelled
        gaps, and the modelled gaps filled up to the outline.
    unknown_xy : ndarray (K, 2)
        Samples of the parts of the modelled gaps where the outline may be, with one crossing: a
        wedge about the crossing, as wide as the slopes allowed.
    guessed_xy : ndarray (G, 2)
        Samples of the gaps with no crossing, which ``samples_xy`` fills to their middle.
    """
    P = np.asarray(top_mm, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ShapeError(f"`top_mm` must have shape (N, 3), got {P.shape}")
    f = np.asarray(frame_ids, dtype=np.int64)
    if f.shape != (len(P),):
        raise ShapeError(f"`frame_ids` must have shape ({len(P)},), got {f.shape}")
    d = np.asarray(direction_xy, dtype=np.float64)[:2]
    d = d / np.linalg.norm(d)
    e = np.array([-d[1], d[0]])
    u, v = P[:, :2] @ e, P[:, :2] @ d
    uniq = np.unique(f)
    h = 0.5 * pitch_mm
    if len(uniq) < 3:
        return P[:, :2].copy(), np.zeros((0, 2)), np.zeros((0, 2))
    # Each frame's stripe position on the face (median v), as a function of its row.
    j0 = int(uniq[0]) - 1  # one empty row before the first frame on the face and after the last
    nj = int(uniq[-1]) - j0 + 2
    order = np.lexsort((v, f))
    fs = f[order]
    starts = np.searchsorted(fs, uniq)
    counts = np.diff(np.r_[starts, len(fs)])
    v_med = v[order][starts + (counts - 1) // 2]
    step = float(np.median(np.diff(v_med) / np.diff(uniq)))
    rows = np.arange(nj)
    vj = np.interp(rows, uniq - j0, v_med, left=np.nan, right=np.nan)
    vj[0], vj[-1] = v_med[0] - step, v_med[-1] + step
    inc = np.all(np.diff(vj) > 0)
    if not (inc or np.all(np.diff(vj) < 0)):
        return P[:, :2].copy(), np.zeros((0, 2)), np.zeros((0, 2))

    def v_to_w(vv):
        return np.interp(vv, vj, rows) if inc else np.interp(-vv, -vj, rows)

    def w_to_v(ww):
        return np.interp(ww, rows, vj)

    u0 = float(u.min())
    nu = int(np.floor((u.max() - u0) / u_bin_mm)) + 1
    ub = np.minimum(np.floor((u - u0) / u_bin_mm).astype(np.int64), nu - 1)
    occ = np.zeros((nj, nu), dtype=bool)
    occ[f - j0, ub] = True
    band = occ[:-1] ^ occ[1:]  # (nj - 1, nu): the outline lies between rows r and r + 1
    lab, n = ndimage.label(band, structure=np.ones((3, 3), dtype=bool))
    modelled = np.zeros_like(band)
    fill_u, fill_w, unk_u, unk_w, gue_u, gue_w = [], [], [], [], [], []
    dw = h / abs(step)
    for sl, k in zip(ndimage.find_objects(lab), range(1, n + 1)):
        rr, bb = np.nonzero(lab[sl] == k)
        rr = rr + sl[0].start
        bb = bb + sl[1].start
        if bb.max() - bb.min() + 1 < min_chain_mm / u_bin_mm:
            continue
        o = np.argsort(bb, kind="stable")
        rr, bb = rr[o], bb[o]
        # one gap per bin, contiguous bins, steps of one row: a chain along an edge
        if np.any(np.diff(bb) != 1) or np.any(np.abs(np.diff(rr)) > 1):
            continue
        jumps = np.flatnonzero(np.diff(rr) != 0)
        ext = (bb[-1] - bb[0] + 1) * u_bin_mm
        if len(jumps) and ext / len(jumps) < min_crossing_spacing_mm:
            continue
        # crossings: between bins b and b+1 the edge is on the stripe the two gaps share
        uc = u0 + (bb[jumps] + 1) * u_bin_mm
        wc = np.maximum(rr[jumps], rr[jumps + 1]).astype(np.float64)
        ua, ue = u0 + bb[0] * u_bin_mm, u0 + (bb[-1] + 1) * u_bin_mm
        if len(jumps) >= 2:
            # between crossings a straight (or gently curved) edge is the interpolation; beyond
            # the outer ones it goes on with the end slopes
            s0 = (wc[1] - wc[0]) / (uc[1] - uc[0])
            s1 = (wc[-1] - wc[-2]) / (uc[-1] - uc[-2])

            def line(x, uc=uc, wc=wc, s0=s0, s1=s1):
                y = np.interp(x, uc, wc)
                y = np.where(x < uc[0], wc[0] + s0 * (x - uc[0]), y)
                return np.where(x > uc[-1], wc[-1] + s1 * (x - uc[-1]), y), np.zeros_like(x)
        elif len(jumps) == 1:
            # through the crossing, with a slope that keeps the edge in both gaps: anything in
            # [0, 1 / longest side]; the middle, and the rest of that range is unknown
            sign = np.sign(rr[-1] - rr[0])
            s_max = 1.0 / max(uc[0] - ua, ue - uc[0])

            def line(x, u1=uc[0], w1=wc[0], s=sign * 0.5 * s_max, hs=0.5 * s_max):
                return w1 + s * (x - u1), hs * np.abs(x - u1)
        else:
            # no crossing: anywhere in the gap.  Its middle is the best guess for the edge's place
            # (the only hold across the stripes where both of a pair of views have such edges),
            # but it reads the edge as parallel to the stripes: the samples are returned as
            # guessed, for the alignment to leave out while it finds the rotation.
            def line(x, w1=rr[0] + 0.5):
                return np.full_like(x, w1), np.full_like(x, 0.5)
        guessed = len(jumps) == 0  # the whole gap, filled to its middle
        modelled[rr, bb] = True
        # fill each gap from the stripe on the face up to the modelled edge; what the model cannot
        # tell is returned as unknown (every gap of the chain and its nus columns at once: rows of
        # ws, one per column, as np.arange makes them, see _aranges)
        nus = max(1, int(round(u_bin_mm / h)))
        us = u0 + (bb[:, None] + (np.arange(nus) + 0.5) / nus) * u_bin_mm  # (gaps, nus)
        wl, hw = line(us)
        r = rr[:, None]
        lo, hi = np.clip(wl - hw, r, r + 1), np.clip(wl + hw, r, r + 1)
        lo_side = np.broadcast_to(occ[rr, bb][:, None], us.shape)  # the face on row r's side: from w = r up
        fill_u.append(us.ravel())
        fill_w.append((np.where(lo_side, r, r + 1).ravel(), (wl if guessed else np.where(lo_side, lo, hi)).ravel(),
                       np.where(lo_side, dw, -dw).ravel()))
        wide = (hi > lo).ravel()
        (gue_u if guessed else unk_u).append(us.ravel()[wide])
        (gue_w if guessed else unk_w).append((lo.ravel()[wide], hi.ravel()[wide] + 1e-12, np.full(wide.sum(), dw)))
    fill_u, fill_w = _aranges(fill_u, fill_w)
    unk_u, unk_w = _aranges(unk_u, unk_w)
    gue_u, gue_w = _aranges(gue_u, gue_w)
    # every stripe point spread over one scan step, except into the modelled gaps
    n_sp = max(2, int(np.ceil(abs(step) / h)))
    offs = ((np.arange(n_sp) + 0.5) / n_sp - 0.5) * step
    su = np.repeat(u, n_sp)
    sv = (v[:, None] + offs[None, :]).ravel()
    sr = np.floor(v_to_w(sv)).astype(np.int64)
    sb = np.minimum(np.floor((su - u0) / u_bin_mm).astype(np.int64), nu - 1)
    ok = (sr >= 0) & (sr < nj - 1)
    keep = np.ones(len(su), dtype=bool)
    keep[ok] = ~modelled[sr[ok], sb[ok]]
    U = np.concatenate([u, su[keep]] + fill_u)
    V = np.concatenate([v, sv[keep], w_to_v(np.concatenate(fill_w))] if fill_w else [v, sv[keep]])
    out = U[:, None] * e[None, :] + V[:, None] * d[None, :]
    def xy(us, ws):
        if not us:
            return np.zeros((0, 2))
        Uu, Vu = np.concatenate(us), w_to_v(np.concatenate(ws))
        return Uu[:, None] * e[None, :] + Vu[:, None] * d[None, :]

    return out, xy(unk_u, unk_w), xy(gue_u, gue_w)


def _aranges(xs: list, ranges: list) -> tuple[list, list]:
    """``np.arange(start, stop, step)`` of every (start, stop, step) of the arrays in ``ranges``
    (one triple of equal-length arrays per entry), each repeated with its ``x`` (``xs``, arrays of the
    same lengths): ([the x of every value], [the values]), one array each (empty lists for none).
    ``ceil((stop - start) / step)`` values ``start + i * step`` each (np.arange's to rounding)."""
    if not xs:
        return [], []
    x = np.concatenate(xs)
    start, stop, step = (np.concatenate([r[k] for r in ranges]).astype(np.float64) for k in range(3))
    with np.errstate(invalid="ignore"):
        n = np.ceil((stop - start) / step)
    if not np.all(np.isfinite(n)):
        raise ValueError("arange: cannot compute length")
    n = np.where(n > 0, n, 0).astype(np.int64)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    return [np.repeat(x, n)], [np.repeat(start, n) + k * np.repeat(step, n)]
