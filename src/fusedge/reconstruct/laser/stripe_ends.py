"""Where a laser stripe ends, to a fraction of a column, without the blur's bias.

A stripe segment ends where the lit face does (an outline, a pocket's rim, a step).  The light of
the segment is a line blurred by the optics: along the line, the brightness of its cross profile is
a blurred step, ``A0 * Phi((t_e - t) / sigma_u)`` (``t`` the column counted outward from the
segment, ``Phi`` the normal CDF), and the true end ``t_e`` is where it falls to *half* of the
segment's brightness ``A0`` -- whatever the blur, for rising and falling ends alike (the blur is
symmetric), so the ends of the stripes on either side of a face move by no common amount.

:func:`segment_ends` measures that profile instead of taking the last lit column:

* the stripe's row around an end is a straight line through the centres of the segment's columns
  ``INNER_COLUMNS`` (6-40) inward of its last one, continued outward: not the last columns' own
  centres, which a rim crossing the stripe obliquely pulls toward the face -- a real sheet has a
  thickness (a lit band ~0.3-0.4 mm wide on the face), the rim cuts the band at a slant, and
  the columns it cuts keep only the band's face side.  On the independent renderer's noise-free
  pocket block (ends11) the ends on rims facing +y triangulated 0.15-0.24 mm low and those facing
  -y 0.06-0.22 mm high, i.e. 0.02-0.10 mm short along the scan: a shift every view shares, fixed
  in the platform frame; an analytic band (tests/reconstruct/test_laser_stripe_end_rim.py) cut
  at 30-60 degrees gave rows 0.56-0.98 px off, 0.02 px with the line;
* the brightness of every column around an end is the amplitude of the stripe's cross profile,
  a least-squares fit of a Gaussian of the segment's own width (``sigma_v``, from its unsaturated
  columns) centred on that row to the
  column's *unsaturated* samples -- a clipped core carries no brightness, its flanks do, so a
  saturated segment has the same profile as a dim one; another stripe a few rows beside the end
  (a pocket's floor, lit through the gap in the top face) is fitted by a second Gaussian at
  its own row;
* ``A0`` is the median amplitude of the columns 3 ``sigma_v`` and more inside the end;
* ``t_e`` and ``sigma_u`` from a weighted straight-line fit of ``Phi^-1(A / A0)`` against ``t``
  over the columns of the transition (``0.08 < A / A0 < 0.92``; weights ``phi(z)^2``, the
  probit's inverse variance); with fewer than three such columns (a sharp end) ``sigma_u`` is
  taken as ``sigma_v``.

An end whose profile does not fall from ``A0`` to the background within the window (bright light
beyond it, a segment too short for ``A0``) gives no sub-pixel end.
"""

from __future__ import annotations

import numpy as np

#: columns inward and outward of a segment's last column used for one end's profile
HALF_WINDOW = 9
#: rows either side of the segment's row used for the cross-profile amplitude
ROW_HALF = 7
#: the columns (counted inward from a segment's last one; those of the segment) whose centres give
#: the stripe's row at its end: a straight line through them, continued outward (from column 4 the
#: analytic band cut at 30 degrees was 0.10-0.13 px off in row, from 6 0.02 px; up to 40, not 11: a
#: line through 6 columns 6-11 inward scatters ~2x one column's centre at the end, one through
#: 6-40 ~0.4x; a segment has at least 12 columns)
INNER_COLUMNS = (6, 40)


def nanmedian(a: np.ndarray, axis: int) -> np.ndarray:
    """``np.nanmedian`` along ``axis`` of a 2-D array, NaN where a row has no finite value (without
    its all-NaN warning, which ``warnings.catch_warnings`` cannot silence in worker threads); the
    stripe search's helper too (``stripes._continuing``)."""
    a = np.moveaxis(np.asarray(a, dtype=np.float64), axis, -1)
    srt = np.sort(a, axis=-1)  # NaN last
    n = np.isfinite(a).sum(axis=-1)
    lo = np.take_along_axis(srt, np.maximum((n - 1) // 2, 0)[..., None], -1)[..., 0]
    hi = np.take_along_axis(srt, np.maximum(n // 2, 0)[..., None], -1)[..., 0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


def _row_sigma(P: np.ndarray, ok: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """Per end, the median cross-profile sigma (rows) of its columns: weighted least squares of
    ``ln I = a + b r + c r^2`` per column (weights ``I^2``) over the ``ok`` samples; P, ok, dr
    (E, C, R) with dr the rows relative to the column's centre. NaN where no column fits."""
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.where(ok, np.log(np.maximum(P, 1e-9)), 0.0)
    w = np.where(ok, P * P, 0.0)
    S = np.stack([np.sum(w * dr ** p, axis=2) for p in range(5)], axis=-1)  # (E, C, 5)
    T = np.stack([np.sum(w * L * dr ** p, axis=2) for p in range(3)], axis=-1)  # (E, C, 3)
    A = np.stack([S[..., 0:3], S[..., 1:4], S[..., 2:5]], axis=-2)  # (E, C, 3, 3)
    n = ok.sum(axis=2)
    det = np.linalg.det(A)
    good = (n >= 3) & (np.abs(det) > 1e-9 * np.maximum(1.0, np.abs(A).max(axis=(-1, -2))) ** 3)
    sig = np.full(good.shape, np.nan)
    if good.any():
        coef = np.linalg.solve(A[good], T[good][..., None])[..., 0]
        c = coef[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            sig[good] = np.where(c < 0, np.sqrt(-0.5 / c), np.nan)
    return nanmedian(sig, axis=1)


def segment_ends(gt: np.ndarray, bg: np.ndarray, keep: np.ndarray, centre: np.ndarray, *,
                 saturation: float = np.inf, max_jump_px: float = 2.0, min_columns: int = 12,
                 half_window: int = HALF_WINDOW, row_half: int = ROW_HALF) -> np.ndarray:
    """Sub-pixel ends (M, 2) (x, y) = (col, row) of the stripe segments of one frame.

    Parameters
    ----------
    gt : ndarray (W, H)
        The frame, transposed (one row of ``gt`` per image column), any real dtype.
    bg : ndarray (W,)
        The background level of every column.
    keep : ndarray (W,) bool
        The columns that hold the stripe (after the trimming of blurred tails, or not).
    centre : ndarray (W,)
        The stripe's sub-pixel row in each kept column.
    saturation : float
        Samples at or above ``saturation - 0.5`` are left out of the amplitudes.
    max_jump_px, min_columns : float, int
        A row jump beyond ``max_jump_px`` or a missing column splits segments; segments shorter
        than ``min_columns`` give no ends.

    Returns
    -------
    ndarray (M, 2)
        Where each segment's brightness falls to half of its own along the stripe (see the
        module), the row continued along the segment's slope.
    """
    s = end_samples(gt, bg, keep, centre, saturation=saturation, max_jump_px=max_jump_px,
                    min_columns=min_columns, half_window=half_window, row_half=row_half)
    return fit_ends([s], half_window=half_window, row_half=row_half)[0]


def end_samples(gt: np.ndarray, bg: np.ndarray, keep: np.ndarray, centre: np.ndarray, *,
                saturation: float = np.inf, max_jump_px: float = 2.0, min_columns: int = 12,
                half_window: int = HALF_WINDOW, row_half: int = ROW_HALF) -> dict | None:
    """The samples around every segment end of one frame (the arguments of :func:`segment_ends`),
    for :func:`fit_ends`; None when the frame has no segment long enough."""
    W, Hh = gt.shape
    idx = np.flatnonzero(keep)
    if len(idx) < min_columns:
        return None
    brk = (np.diff(idx) != 1) | (np.abs(np.diff(centre[idx])) > max_jump_px)
    # (np.concatenate and np.minimum/np.maximum, not np.r_ and np.clip: the same values without
    # their Python-level overhead, which dominates these few ends' small arrays)
    starts = np.concatenate(([0], np.flatnonzero(brk) + 1))
    stops = np.concatenate((starts[1:], [len(idx)]))
    long_ = (stops - starts) >= min_columns
    starts, stops = starts[long_], stops[long_]
    if len(starts) == 0:
        return None
    # one end per (segment, side): its last column, outward direction, row and slope there
    last = np.concatenate((idx[starts], idx[stops - 1]))
    out_dir = np.repeat(np.array([-1, 1]), len(starts))
    # the row of the stripe: a straight line through the centres of the columns INNER_COLUMNS
    # inward of the last one, continued outward (the last columns' centres are pulled toward the
    # face where a rim cuts the lit band of a thick sheet obliquely: see the module)
    seg_len = np.tile(stops - starts, 2)
    j = np.arange(INNER_COLUMNS[0], INNER_COLUMNS[1] + 1)
    wj = (j[None, :] < seg_len[:, None]).astype(np.float64)  # (E, J): the segment's own columns
    tj = np.broadcast_to(-j.astype(np.float64), wj.shape)
    rows_in = centre[np.minimum(np.maximum(last[:, None] - out_dir[:, None] * j[None, :], 0), W - 1)]
    rows_in = np.where(wj > 0, rows_in, 0.0)
    sw = wj.sum(axis=1)
    tm = (wj * tj).sum(axis=1) / sw
    rm = (wj * rows_in).sum(axis=1) / sw
    slope = (wj * (rows_in - rm[:, None]) * (tj - tm[:, None])).sum(axis=1) / (wj * (tj - tm[:, None]) ** 2).sum(axis=1)
    c_last = rm - slope * tm  # the line's row at the last column
    t = np.arange(-half_window, half_window + 1)  # outward columns from the last one
    C = last[:, None] + out_dir[:, None] * t[None, :]  # (E, T)
    inside_img = (C >= 0) & (C < W)
    Cc = np.minimum(np.maximum(C, 0), W - 1)
    seg_col = keep[Cc] & (t[None, :] <= 0)
    rc = c_last[:, None] + slope[:, None] * t[None, :]
    r0 = np.rint(rc).astype(np.int64)
    R = r0[..., None] + np.arange(-row_half, row_half + 1)  # (E, T, R)
    Rc = np.minimum(np.maximum(R, 0), Hh - 1)
    raw = gt[Cc[..., None], Rc].astype(np.float64)
    P = raw - bg[Cc][..., None].astype(np.float64)
    unsat = (R >= 0) & (R < Hh) & inside_img[..., None] & (raw < saturation - 0.5)
    return {"last": last, "out_dir": out_dir, "slope": slope, "c_last": c_last, "inside_img": inside_img,
            "seg_col": seg_col, "dr": R - rc[..., None], "P": P, "unsat": unsat}


def fit_ends(samples: list, *, half_window: int = HALF_WINDOW, row_half: int = ROW_HALF) -> list:
    """The sub-pixel ends (M_k, 2) of every frame's :func:`end_samples` (None: no ends), all the
    frames' ends fitted at once (every step is per end but for the width of an end whose columns
    give none, the median of its own frame's other ends)."""
    from scipy.special import ndtri  # here, not at the top: a refusal comes before SciPy's import
    none = np.zeros((0, 2))
    have = [k for k, s in enumerate(samples) if s is not None]
    out = [none] * len(samples)
    if not have:
        return out
    cat = {key: np.concatenate([samples[k][key] for k in have]) for key in samples[have[0]]}
    counts = np.array([len(samples[k]["last"]) for k in have])
    frame = np.repeat(np.arange(len(have)), counts)  # each end's frame (among ``have``)
    last, out_dir, slope, c_last = cat["last"], cat["out_dir"], cat["slope"], cat["c_last"]
    inside_img, seg_col, dr, P, unsat = cat["inside_img"], cat["seg_col"], cat["dr"], cat["P"], cat["unsat"]
    E = len(last)
    t = np.arange(-half_window, half_window + 1)  # outward columns from the last one
    dr_i = np.arange(-row_half, row_half + 1)
    # the segment's cross-profile width from its inner columns (bright, unsaturated samples)
    ic = t <= -4  # (only those columns: the others would give no width)
    Pi, ui = P[:, ic], unsat[:, ic]
    fit_ok = ui & (Pi > 0.05 * np.max(np.where(ui, Pi, 0.0), axis=2, keepdims=True))
    sig_v = np.clip(_row_sigma(Pi, fit_ok, dr[:, ic]), 0.4, 6.0)
    # an end whose columns give no width (a sharp, saturated stripe: two samples per flank) takes
    # its frame's (the median of its other ends'); none at all in the frame: no sub-pixel ends
    bad_sig = ~np.isfinite(sig_v)
    frame_ok = np.ones(len(have), bool)
    for f in np.unique(frame[bad_sig]):
        of = frame == f
        good = of & ~bad_sig
        if not good.any():
            frame_ok[f] = False
            continue
        sig_v[of & bad_sig] = float(np.median(sig_v[good]))
    sig_v[~frame_ok[frame]] = 1.0  # (any width: these frames' ends are dropped)
    # amplitude of a Gaussian of that width at the stripe's row, over the unsaturated samples; where
    # another stripe runs a few rows beside the end (the floor of a pocket, lit through the gap the
    # top face leaves: 4-5 rows away on the simulated block) a second Gaussian at its row takes
    # its light (two amplitudes per column by least squares)
    g = np.where(unsat, np.exp(-0.5 * (dr / sig_v[:, None, None]) ** 2), 0.0)
    a11 = np.sum(g * g, axis=2)
    b1 = np.sum(g * P, axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        amp = np.where(a11 > 0.05, b1 / a11, np.nan)  # (E, T)
    beyond = (t[None, :] >= np.ceil(2.0 * sig_v[:, None]) + 1) & inside_img
    m = unsat & beyond[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        Pb = np.sum(np.where(m, P, 0.0), axis=1) / np.sum(m, axis=1)  # (E, R): beyond the end (NaN: none)
    a_in = nanmedian(np.where(t[None, :] <= -4, amp, np.nan), axis=1)
    far = np.abs(dr_i)[None, :] >= np.maximum(2.0, 2.0 * sig_v[:, None])
    Pf = np.where(far & np.isfinite(Pb), Pb, -np.inf)
    j = np.argmax(Pf, axis=1)
    other = Pf[np.arange(E), j] > 0.1 * a_in
    if other.any():
        o = np.flatnonzero(other)  # (only those ends: the others keep their one amplitude)
        jj = np.clip(j[o], 1, len(dr_i) - 2)
        y0, y1, y2 = (np.nan_to_num(Pb[o, jj + d], nan=0.0) for d in (-1, 0, 1))
        den2 = y0 - 2 * y1 + y2
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(den2 < 0, np.clip(0.5 * (y0 - y2) / den2, -0.5, 0.5), 0.0)
        off2 = dr_i[jj] + frac  # the other stripe's row, from the integer rows r0
        uo, go, Po, a11o = unsat[o], g[o], P[o], a11[o]
        g2 = np.where(uo, np.exp(-0.5 * ((dr_i[None, None, :] - off2[:, None, None]) / sig_v[o, None, None]) ** 2),
                      0.0)
        a12, a22, b2 = np.sum(go * g2, axis=2), np.sum(g2 * g2, axis=2), np.sum(g2 * Po, axis=2)
        det = a11o * a22 - a12 * a12
        with np.errstate(invalid="ignore", divide="ignore"):
            amp[o] = np.where(det > 1e-3 * a11o * a22, (a22 * b1[o] - a12 * b2) / det, np.nan)
    # the segment's brightness: columns 3 sigma and more inside the end
    ref_cols = (t[None, :] <= -np.maximum(3.0 * sig_v[:, None], 3.0)) & seg_col
    A0 = nanmedian(np.where(ref_cols, amp, np.nan), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = amp / A0[:, None]
    # every end at once (masked sums over its columns)
    valid = frame_ok[frame] & np.isfinite(A0) & (A0 > 0) & (ref_cols.sum(axis=1) >= 2)
    ok = np.isfinite(p) & inside_img
    # a blurred end: bright inside, dark beyond (the last columns below a quarter)
    tail = ok & (t[None, :] >= half_window - 2)
    valid &= (tail.sum(axis=1) >= 2) & ~np.any(tail & (p > 0.25), axis=1)
    # the transition: from the last column above 0.92 inward ... to the first below 0.08 outward,
    # only the one next to the segment's last column (not a bright spot further out)
    near = np.abs(t)[None, :] <= np.ceil(3.5 * sig_v)[:, None] + 1
    tr = ok & (p > 0.08) & (p < 0.92) & near
    z = np.where(tr, ndtri(np.where(tr, p, 0.5)), 0.0)
    wz = np.where(tr, np.exp(-z * z), 0.0)  # phi(z)^2 up to a constant
    tt = np.broadcast_to(t[None, :].astype(np.float64), p.shape)
    n_tr = tr.sum(axis=1)
    spread = np.any(tr & (tt != np.where(tr, tt, np.inf).min(axis=1, keepdims=True)), axis=1)
    # weighted straight line z = a + b t (the normal equations of the weighted least squares)
    S0, S1, S2 = wz.sum(axis=1), (wz * tt).sum(axis=1), (wz * tt * tt).sum(axis=1)
    Z0, Z1 = (wz * z).sum(axis=1), (wz * z * tt).sum(axis=1)
    det = S0 * S2 - S1 * S1
    with np.errstate(invalid="ignore", divide="ignore"):
        b = (S0 * Z1 - S1 * Z0) / det
        a = (Z0 - b * S1) / S0
        te_fit = -a / b
        fit_ok = (b < 0) & (-1.0 / b > 0.3) & (-1.0 / b < 8.0)
        # one or two columns (a sharp end): each column's own estimate with the segment's width
        te_few = (wz * (tt + sig_v[:, None] * z)).sum(axis=1) / S0
    line = (n_tr >= 3) & spread & (det > 0)
    te = np.where(line, te_fit, te_few)
    valid &= np.where(line, fit_ok, n_tr >= 1) & (te >= -half_window + 2) & (te <= half_window - 2)
    ends = np.column_stack([last + out_dir * te, c_last + slope * te])
    bounds = np.r_[0, np.cumsum(counts)]
    for f, k in enumerate(have):
        sel = valid[bounds[f]:bounds[f + 1]]
        out[k] = ends[bounds[f]:bounds[f + 1]][sel].reshape(-1, 2)
    return out
