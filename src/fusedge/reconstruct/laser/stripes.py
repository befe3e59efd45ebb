"""Laser-stripe extraction from one camera frame.

Two families:

* the 2009 paper's pipeline (section II.B): RGB -> grey -> binary -> thinning (skeleton), giving
  integer pixel positions of a one-pixel-wide line (:func:`skeleton_stripe`);
* a sub-pixel centre per image column (the default, :func:`extract_stripe`): in every column the
  brightest peak is located, a window around it is fitted by a Gaussian (least squares on the
  logarithm of the intensities) or by an intensity-weighted centroid.  Saturated samples are left
  out of the Gaussian fit (a clipped flat top carries no position information beyond its centre),
  and a second, weaker reflection in the same column is rejected because only the strongest peak's
  connected run above threshold is used; a column whose runner-up peak is almost as bright as the
  strongest one (ambiguous) is dropped, unless both are clipped and the stripe's wider plateau tells
  it from its reflection (:func:`_ambiguous_runs`).

The stripe is assumed to run across the columns (one centre per column).  For stripes running
along the columns transpose the image first.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from fusedge.errors import InputError
from fusedge.geometry.stats import robust_scale
from fusedge.reconstruct.laser.stripe_ends import end_samples, fit_ends, nanmedian

METHODS = ("gaussian", "centroid", "skeleton")


@dataclass(frozen=True)
class Stripe:
    """Stripe centres of one frame.

    Attributes
    ----------
    uv_px : ndarray (N, 2)
        Sub-pixel stripe centres (x, y) = (col, row), one per column where the stripe is.
    peak : ndarray (N,)
        Background-subtracted peak intensity of each centre (grey levels).
    saturated : ndarray (N,) of bool
        The column's peak hit the saturation level.
    n_rejected_ambiguous : int
        Columns dropped because a second peak was nearly as bright as the first.
    end_uv_px : ndarray (M, 2) or None
        Sub-pixel ends of the stripe segments (see :func:`extract_stripe`).
    ambiguous_uv_px : ndarray (A, 2) or None
        Centroids of the runs of ambiguous columns that continue a nearby unambiguous stripe.
    ambiguous_pairs_px : ndarray (P, 3) or None
        The ambiguous columns left undecided: (col, row of one run's centroid, row of the other's),
        from which a reflection model learns the reflection's offset (:func:`reflection_offset`).
    n_reflection : int
        Ambiguous columns told by the reflection model (``extract_stripe(reflection_offset_px=)``):
        their run whose partner lies at the reflection's offset is the stripe.
    """

    uv_px: np.ndarray
    peak: np.ndarray
    saturated: np.ndarray
    n_rejected_ambiguous: int = 0
    end_uv_px: np.ndarray | None = None
    ambiguous_uv_px: np.ndarray | None = None
    ambiguous_pairs_px: np.ndarray | None = None
    n_reflection: int = 0

    @property
    def n_points(self) -> int:
        return int(self.uv_px.shape[0])

    @property
    def all_uv_px(self) -> np.ndarray:
        """Every stripe point: the per-column centres, the sub-pixel segment ends (``end_uv_px``) and
        the kept runs of the ambiguous columns (``ambiguous_uv_px``), (N + M + A, 2)."""
        extra = [a for a in (self.end_uv_px, self.ambiguous_uv_px) if a is not None and len(a)]
        return np.vstack([self.uv_px, *extra]) if extra else self.uv_px


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3|4) image -> (H, W) float64 grey (ITU-R 601 luma for colour,
    :func:`fusedge.io.images.to_grey`; RGB order assumed: a laser-only frame is grey in all channels or
    dominated by one, so the mean of the luma weights is what matters)."""
    from fusedge.io.images import to_grey as luma

    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = luma(a.astype(np.float64), name="image")  # float: no rounding to the input dtype
    elif a.ndim != 2:
        raise InputError(f"expected an (H, W) or (H, W, 3) image, got shape {a.shape}")
    return a.astype(np.float64, copy=False)


def _saturation_level(image: np.ndarray) -> float:
    if image.dtype == np.uint8:
        return 255.0
    if image.dtype == np.uint16:
        return 65535.0
    return np.inf


def skeleton_stripe(image: np.ndarray, *, threshold: float | None = None) -> np.ndarray:
    """The paper's pre-processing: grey -> binary (Otsu or ``threshold``) -> skeleton.

    Returns
    -------
    uv_px : ndarray (N, 2)
        Integer-valued (x, y) of the skeleton pixels (several per column where the thinned line
        branches; use :func:`extract_stripe` for one centre per column).
    """
    from skimage.filters import threshold_otsu
    from skimage.morphology import skeletonize

    g = to_grey(image)
    if threshold is None:
        threshold = float(threshold_otsu(g)) if np.ptp(g) > 0 else np.inf
    binary = g > threshold
    sk = skeletonize(binary)
    rows, cols = np.nonzero(sk)
    return np.column_stack([cols, rows]).astype(np.float64)


def extract_stripe(
    image: np.ndarray,
    *,
    method: str = "gaussian",
    min_peak: float | None = None,
    half_window_px: int = 4,
    saturation: float | None = None,
    ambiguity_ratio: float = 0.8,
    trim_ends: float | None = 0.5,
    end_model: bool = False,
    reflection_offset_px: float | None = None,
) -> Stripe:
    """Sub-pixel stripe centre per column.

    Parameters
    ----------
    image : ndarray (H, W) or (H, W, 3)
        One laser frame (uint8/uint16/float).
    method : {"gaussian", "centroid", "skeleton"}
        Gaussian fit (default), intensity-weighted centroid, or the paper's skeleton (then the
        centre of a column's skeleton pixels nearest the peak).
    min_peak : float, optional
        Minimum background-subtracted peak height (grey levels) for a column to count as having a
        stripe; default ``max(8 * noise, 0.1 * max peak in the frame)`` with noise from the median
        absolute deviation of the column backgrounds.
    half_window_px : int
        Half-width of the fitting window around the peak (px); about 2-3 sigma of the stripe.
    saturation : float, optional
        Saturation level; default the dtype maximum (255 for uint8).
    ambiguity_ratio : float
        A column whose second run of bright rows (separated from the main one by darker rows)
        peaks at this fraction of the brightest one is dropped as ambiguous (stripe and its reflection equally bright);
        where the brightest is saturated, the runs' summed brightness decides when it differs by this
        ratio (:func:`_ambiguous_runs`).
    trim_ends : float or None
        Where a stripe segment ends (the edge of a face, a step), the optics' blur carries its light
        a few columns beyond the true end; those columns are dropped while their peak is below
        ``trim_ends`` times the segment's peak a few columns further in (the true end of a blurred
        line is where its brightness falls to half).  None keeps them.
    end_model : bool
        The sub-pixel ends from a fitted step of the brightness along the stripe
        (:func:`fusedge.reconstruct.laser.stripe_ends.segment_ends`: unbiased by the blur's width and
        by saturation against the simulator's truth) instead of the interpolation between two
        columns (then not computed).  ``reconstruct laser`` turns it on
        (:data:`fusedge.reconstruct.laser.pipeline.END_MODEL`).
    reflection_offset_px : float, optional
        A reflection model: the reflection is a second line ``reflection_offset_px`` rows from the
        stripe (signed: reflection row - stripe row; learnt by :func:`reflection_offset`). An
        ambiguous column whose two runs lie that far apart (within ``REFLECTION_TOL_PX``) keeps
        the run whose partner is at the offset, unless the run left out continues the stripe of an
        unambiguous column within 8 columns (a step's two faces) (``Stripe.n_reflection``).

    Returns
    -------
    Stripe
        With ``end_uv_px``: where each trimmed segment ends to a fraction of a column (the
        column at which its brightness, interpolated between the last column kept and the first
        one beyond, falls to ``trim_ends`` of the segment's; the row extrapolated along the
        segment; with ``end_model``, :func:`fusedge.reconstruct.laser.stripe_ends.segment_ends`:
        the half point of a fitted step, blur and saturation aware).  A whole-column end moves with the edge's position in the pixel grid by up to
        a column: along an edge nearly parallel to the columns that is a slope error of up to
        one column over the edge (measured, simulated block: 0.1-0.2 deg per edge).
    """
    return _extract_stripe(image, method=method, min_peak=min_peak, half_window_px=half_window_px,
                           saturation=saturation, ambiguity_ratio=ambiguity_ratio, trim_ends=trim_ends,
                           end_model=end_model, reflection_offset_px=reflection_offset_px)[0]


def extract_stripes(images, *, end_model: bool = False, **options) -> list:
    """:func:`extract_stripe` of every frame of ``images`` (an iterable of frames, consumed in
    order), the stripe-end model's fits of all of them at once
    (:func:`fusedge.reconstruct.laser.stripe_ends.fit_ends`: the same ends as frame by frame,
    without the per-call overhead of a few ends' small arrays); a list of Stripe."""
    out = [_extract_stripe(im, end_model=end_model, defer_ends=True, **options) for im in images]
    if not end_model:
        return [st for st, _ in out]
    ends = fit_ends([s for _, s in out])
    return [replace(st, end_uv_px=e) for (st, _), e in zip(out, ends)]


def _extract_stripe(image, *, method="gaussian", min_peak=None, half_window_px=4, saturation=None,
                    ambiguity_ratio=0.8, trim_ends=0.5, end_model=False, defer_ends=False,
                    reflection_offset_px=None):
    """:func:`extract_stripe`'s (Stripe, the frame's stripe-end samples or None); with
    ``defer_ends`` the stripe-end model's ends are left to the caller (:func:`extract_stripes`)."""
    if method not in METHODS:
        raise InputError(f"unknown stripe method {method!r}; choose one of {', '.join(METHODS)}")
    raw = np.asarray(image)
    sat = _saturation_level(raw) if saturation is None else float(saturation)
    g = raw if raw.ndim == 2 else to_grey(raw)
    h, w = g.shape
    if h < 3 or w < 1:
        raise InputError(f"image too small for stripe extraction: {g.shape}")
    # All per-column work runs on the transposed image (columns contiguous in memory), in the
    # frame's own integer type (8/16-bit: every value below is exact, so the float32 arithmetic of
    # the background-subtracted image ``st = I - bg`` is done only on the few samples that need it),
    # float32 for float frames.
    integer = raw.dtype.kind in "ui" and raw.dtype.itemsize <= 2
    if not integer:
        g = g.astype(np.float32, copy=False)
    gt = cv2.transpose(g) if g.dtype in (np.uint8, np.uint16, np.float32) else np.ascontiguousarray(g.T)  # (W, H)
    # Background per column: the median of a subsample of the column's rows (the stripe covers a
    # few rows only; the upper median of an even count), and the noise from their median absolute
    # deviation (over every 8th column: one number for the frame).
    sub = gt[:, :: max(1, h // 64)]
    # (8/16-bit values partitioned as int32: the same values, NumPy's SIMD partition, ~2x faster)
    bg = np.partition(sub.astype(np.int32) if integer else sub, sub.shape[1] // 2,
                      axis=1)[:, sub.shape[1] // 2].astype(np.float32)
    cols = np.arange(w)
    # the peak of I - bg (bg is one number per column: for integer frames the peak of I)
    # (of an integer frame: the first row equal to the column's maximum, as argmax gives it; the
    # maximum and a boolean argmax are ~3 x faster than argmax on 8-bit rows)
    r0 = (np.argmax(gt == gt.max(axis=1)[:, None], axis=1) if integer
          else np.argmax(gt - bg[:, None], axis=1))
    peak = (gt[cols, r0].astype(np.float32) - bg).astype(np.float64)
    noise = robust_scale(sub[::8].astype(np.float32) - bg[::8, None]) + 1e-9
    if min_peak is None:
        min_peak = max(8.0 * noise, 0.1 * float(peak.max(initial=0.0)), 1e-6)
    has = peak >= min_peak

    # Runs of rows above a low threshold, per column; the main run holds the peak.  A second run
    # (a reflection) whose maximum reaches ``ambiguity_ratio`` of the peak makes the column ambiguous.
    thr = 0.5 * min_peak
    # The samples above ``thr`` (I - bg > thr in float32) are few (the stripe, a reflection): their
    # (column, row) list, in column then row order.
    t32 = np.float32(thr)
    if integer:  # an integer I exceeds bg + t32 (exact in float64) iff I >= floor(bg + t32) + 1
        lim = np.floor(bg.astype(np.float64) + float(t32)) + 1.0
        top = np.iinfo(gt.dtype).max  # (compared in the frame's own type; no sample reaches top + 1)
        above = gt >= np.clip(lim, 0, top).astype(gt.dtype)[:, None]
        if lim.max(initial=0.0) > top:
            above[lim > top] = False
    else:
        above = (gt - bg[:, None]) > t32
    ac, ar = np.divmod(np.flatnonzero(above), h)  # (flatnonzero: ~10 x faster than a 2-D nonzero)
    # The main run: the contiguous rows above ``thr`` around the peak, searched within +-K rows
    # (rows K or more from the peak, even of the same run, count as another run).
    K = min(h, 96)
    new_run = np.ones(ac.size, bool)
    new_run[1:] = (ac[1:] != ac[:-1]) | (ar[1:] != ar[:-1] + 1)
    rid = np.cumsum(new_run) - 1
    starts_r = ar[new_run]
    ends_r = np.concatenate((ar[np.flatnonzero(new_run)[1:] - 1], ar[-1:])) if ac.size else ar[:0]
    run_lo, run_hi = r0.copy(), r0.copy()
    at_peak = ar == r0[ac]
    pk = rid[at_peak]
    run_lo[ac[at_peak]] = starts_r[pk]
    run_hi[ac[at_peak]] = ends_r[pk]
    # the rows next to a peak that is not itself above thr (a column without a stripe): the
    # neighbouring runs that touch it
    below = ar == r0[ac] - 1
    nb = ~above[cols, r0]
    sel = below & nb[ac]
    run_lo[ac[sel]] = starts_r[rid[sel]]
    sel = (ar == r0[ac] + 1) & nb[ac]
    run_hi[ac[sel]] = ends_r[rid[sel]]
    run_lo = np.maximum(run_lo, r0 - K)
    run_hi = np.minimum(run_hi, r0 + K)
    # Any other sample above ``thr`` belongs to another run: the brightest of them is the second run's peak.
    other = (ar < run_lo[ac]) | (ar > run_hi[ac])
    second = np.full(w, -np.inf, np.float32)
    if other.any():
        oc = ac[other]
        np.maximum.at(second, oc, gt[oc, ar[other]].astype(np.float32) - bg[oc])
    second = second.astype(np.float64)
    ambiguous = has & (second >= ambiguity_ratio * peak)
    has &= ~ambiguous
    # An ambiguous column whose brightness is clipped is told by its runs' summed brightness, or it
    # may hold two real stripes (a step's upper face and the surface below it): see _ambiguous_runs.
    amb_uv = np.zeros((0, 2))
    pairs, n_refl = None, 0
    unamb = has
    if ambiguous.any():
        ca = np.flatnonzero(ambiguous)
        ref = np.flatnonzero(has)  # the unambiguous columns and their main runs' middle rows
        told, lo_a, hi_a, pk_a, amb_uv, amb_pk, pairs, n_refl = _ambiguous_runs(
            gt, bg, thr, r0, ca, ambiguity_ratio, sat, ref, 0.5 * (run_lo[ref] + run_hi[ref]),
            reflection_offset_px=reflection_offset_px)
        ct = ca[told]
        run_lo[ct], run_hi[ct], peak[ct] = lo_a[told], hi_a[told], pk_a[told]
        ambiguous[ct] = False
        unamb = has.copy()  # the candidates below continue the stripes of these columns only
        has[ct] = True
    # Centre the window on the main run (a saturated plateau can be wider than the window), and
    # widen it so that the flanks of the widest run are inside.
    rc = np.where(has, (run_lo + run_hi) // 2, r0)
    k = int(half_window_px)
    if has.any():
        k = int(min(max(k, np.ceil(np.max(run_hi[has] - run_lo[has]) / 2) + 2), 40))
    r0 = rc
    offs = np.arange(-k, k + 1)
    # The windows of the columns with a stripe only (the others keep no centre): each column's
    # values are computed alone, so the same as over every column.
    hc = np.flatnonzero(has)
    r0h = r0[hc]
    rr = r0h[None, :] + offs[:, None]  # (2k+1, n)
    valid = (rr >= 0) & (rr < h)
    rr_c = np.minimum(np.maximum(rr, 0), h - 1)
    raw_win = np.where(valid, gt[hc[None, :], rr_c].astype(np.float32), np.float32(0.0))
    win = np.where(valid, raw_win - bg[hc][None, :], 0.0).astype(np.float64)
    # Keep only the main run (rejects a neighbouring reflection inside the window).
    run = valid & (rr >= run_lo[hc][None, :]) & (rr <= run_hi[hc][None, :])
    is_sat = raw_win >= sat - 0.5
    col_sat = np.zeros(w, dtype=bool)
    col_sat[hc] = (is_sat & run).any(axis=0)
    centre = np.full(w, np.nan)

    if method == "centroid":
        wts = np.where(run, win - thr, 0.0)
        sw = wts.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            centre[hc] = r0h + (wts * offs[:, None]).sum(axis=0) / sw
    elif method == "gaussian":
        ch, amp = _gaussian_centres(win, run & ~is_sat, offs, r0h)
        # The fitted (unclipped) amplitude is the right brightness for the end trimming.
        level = peak.copy()
        level[hc] = np.where(np.isfinite(amp) & (amp > 0), amp, peak[hc])
        # Fully saturated (or too few unsaturated samples): use the plateau's centre.
        bad = ~np.isfinite(ch) | (np.abs(ch - r0h) > k)
        if bad.any():
            plateau = run & is_sat
            cnt = plateau.sum(axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                pc = r0h + (plateau * offs[:, None]).sum(axis=0) / cnt
            wts = np.where(run, win - thr, 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                cc = r0h + (wts * offs[:, None]).sum(axis=0) / wts.sum(axis=0)
            ch = np.where(bad, np.where(cnt > 0, pc, cc), ch)
        centre[hc] = ch
    else:  # skeleton
        sk = skeleton_stripe(raw, threshold=float(np.median(bg)) + thr)
        centre = np.full(w, np.nan)
        if len(sk):
            c = sk[:, 0].astype(int)
            r = sk[:, 1]
            d = np.abs(r - r0[c])
            ok = d <= k
            # Mean of the skeleton pixels of each column that lie near the peak.
            sums = np.bincount(c[ok], weights=r[ok], minlength=w)
            cnts = np.bincount(c[ok], minlength=w)
            with np.errstate(invalid="ignore", divide="ignore"):
                centre = sums / cnts
    keep = has & np.isfinite(centre)
    if len(amb_uv) and reflection_offset_px is not None:
        # under a reflection model the few unambiguous columns may hold the reflection alone (its
        # stripe hidden): a run continuing them may be the reflection's; the undecided columns are dropped
        amb_uv = amb_uv[:0]
    if len(amb_uv):
        ref = keep & unamb  # (a told column's stripe would hide another stripe's candidates beside it)
        # a candidate dimmer than trim_ends of the column it continues is that stripe's blurred
        # tail beyond a segment's end (its column ambiguous by another stripe's light, a pocket's
        # floor or the platform below an edge): the trimming would have dropped it
        amb_uv = amb_uv[_continuing(amb_uv, np.flatnonzero(ref), centre[ref], peaks=amb_pk, ref_peaks=peak[ref],
                                    min_ratio=0.0 if trim_ends is None else float(trim_ends))]
    ends, samples = np.zeros((0, 2)), None
    if trim_ends is not None and keep.any():
        keep, ends = _trim_segment_ends(keep, centre, level if method == "gaussian" else peak, float(trim_ends),
                                        gt, bg, subpixel=not end_model)
        if end_model:  # where the brightness along the stripe falls to half (reconstruct.laser.stripe_ends)
            samples = end_samples(gt, bg, keep, centre, saturation=sat)
            if not defer_ends:
                ends = fit_ends([samples])[0]
    uv = np.column_stack([cols[keep].astype(np.float64), centre[keep]])
    return Stripe(uv_px=uv, peak=peak[keep], saturated=col_sat[keep], n_rejected_ambiguous=int(ambiguous.sum()),
                  end_uv_px=ends, ambiguous_uv_px=amb_uv, ambiguous_pairs_px=pairs, n_reflection=n_refl), samples


def _ambiguous_runs(gt: np.ndarray, bg: np.ndarray, thr: float, r0: np.ndarray, ca: np.ndarray, ratio: float,
                    sat: float, ref_cols: np.ndarray, ref_rows: np.ndarray, *,
                    reflection_offset_px: float | None = None) -> tuple:
    """The ambiguous columns ``ca`` of the transposed frame ``gt`` (W, H): each has a main run of
    rows above ``thr`` (holding the peak row ``r0``) and a second run whose peak reaches ``ratio``
    of the main one's.

    Where the main run is saturated its peak says nothing of its brightness, but its width does:
    the run whose summed brightness (above ``thr``) is below ``ratio`` of the other's is the
    reflection (a stripe of twice the sensor's range clips to a plateau several rows wider than
    its reflection at half that brightness, which may clip as well).  The second run is taken
    only when it is saturated too, and neither is where the run left out continues the stripe of
    any unambiguous column within 8 columns (``ref_cols``, ``ref_rows``: then both may be real, a
    step's upper face and the surface below it).  The other columns stay ambiguous: both runs' centroids are
    returned, for the caller to keep where they continue the stripe of a nearby unambiguous
    column (two real stripes where a step's upper face and the surface below it share columns; a
    reflection as bright as the stripe continues none, see :func:`_continuing`).
    With ``reflection_offset_px`` (a reflection model, see :func:`extract_stripe`) a column whose
    runs' centroids lie that far apart is told by it, under the same rule for the run left out.

    Returns
    -------
    (told (A,) bool, the chosen run's first and last rows (A,) int each, its peak above the
    background (A,), the undecided columns' centroids (M, 2) as (col, row), their runs' peaks
    above the background (M,), the undecided columns' (col, row, row) (P, 3), the number told by
    the reflection model)
    """
    h = gt.shape[1]
    n = np.arange(len(ca))
    raw = gt[ca]
    sa = raw.astype(np.float32) - bg[ca, None]
    aa = sa > thr
    starts = aa.copy()
    starts[:, 1:] &= ~aa[:, :-1]
    ra = np.cumsum(starts, axis=1, dtype=np.int32)
    ma = aa & (ra == ra[n, r0[ca]][:, None])
    sec_row = np.argmax(np.where(aa & ~ma, sa, -np.inf), axis=1)
    sm = aa & (ra == ra[n, sec_row][:, None])
    clipped = raw >= sat - 0.5
    e_main = np.where(ma, sa - thr, 0.0).sum(axis=1, dtype=np.float64)
    e_sec = np.where(sm, sa - thr, 0.0).sum(axis=1, dtype=np.float64)
    sat_main, sat_sec = (ma & clipped).any(axis=1), (sm & clipped).any(axis=1)
    pick_sec = sat_main & sat_sec & (e_main < ratio * e_sec)
    told = (sat_main & (e_sec < ratio * e_main)) | pick_sec
    rows_h = np.arange(h)[None, :]

    def centroids(sel):
        wts = np.where(sel, sa - thr, 0.0).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (wts * rows_h).sum(axis=1) / wts.sum(axis=1)

    cen_m, cen_s = centroids(ma), centroids(sm)
    by_refl = np.zeros(len(ca), dtype=bool)
    if reflection_offset_px is not None:
        d = cen_s - cen_m
        main_is = ~told & (np.abs(d - reflection_offset_px) <= REFLECTION_TOL_PX)  # the second run is the reflection
        sec_is = ~told & ~main_is & (np.abs(-d - reflection_offset_px) <= REFLECTION_TOL_PX)
        by_refl = main_is | sec_is
        pick_sec |= sec_is
        told |= by_refl
    if told.any():  # the run left out must continue no stripe
        left = np.column_stack([ca.astype(np.float64), np.where(pick_sec, cen_m, cen_s)])
        told &= ~(np.isfinite(left[:, 1]) & _continuing(np.nan_to_num(left), ref_cols, ref_rows, nearest=False))
    if by_refl.any():  # (then told.any(): ``left`` is set)
        # nor the stripe the model keeps in the columns around (in a reflection's scan nearly every
        # column is ambiguous: where a face's stripe meets the next face's, a run left out there
        # may be the other face's stripe, not the reflection)
        kept = np.where(pick_sec, cen_s, cen_m)
        mk = by_refl & told & np.isfinite(kept)
        told &= ~(by_refl & np.isfinite(left[:, 1])
                  & _continuing(np.nan_to_num(left), ca[mk], kept[mk], nearest=False))
    pick_sec &= told
    chosen = np.where(pick_sec[:, None], sm, ma)
    lo = np.argmax(chosen, axis=1)
    hi = h - 1 - np.argmax(chosen[:, ::-1], axis=1)
    pk = np.where(chosen, sa, -np.inf).max(axis=1).astype(np.float64)
    und = ~told
    uv = np.vstack([np.column_stack([ca[und & np.isfinite(c)].astype(np.float64), c[und & np.isfinite(c)]])
                    for c in (cen_m, cen_s)])
    pk_m, pk_s = (np.where(sel, sa, -np.inf).max(axis=1).astype(np.float64) for sel in (ma, sm))
    uv_pk = np.concatenate([pk_m[und & np.isfinite(cen_m)], pk_s[und & np.isfinite(cen_s)]])
    both = und & np.isfinite(cen_m) & np.isfinite(cen_s)
    pairs = np.column_stack([ca[both].astype(np.float64), cen_m[both], cen_s[both]])
    return told, lo, hi, pk, uv, uv_pk, pairs, int((told & by_refl).sum())


#: The reflection model's tolerance on the offset between an ambiguous column's two runs (px).
REFLECTION_TOL_PX = 1.5


def reflection_offset(pairs: np.ndarray, height_a_mm: np.ndarray, height_b_mm: np.ndarray, *,
                      platform_mm: float = 0.3, off_mm: float = 1.0, min_columns: int = 50,
                      max_spread_px: float = 0.5) -> float | None:
    """The reflection's offset (reflection row - stripe row, px) from ambiguous columns whose
    stripe lies on the platform, or None.

    ``pairs`` (P, 3): the undecided ambiguous columns' (col, row a, row b)
    (``Stripe.ambiguous_pairs_px`` of the frames of a chunk); ``height_a_mm`` / ``height_b_mm``:
    each run triangulated by its frame's laser plane, its height above the platform. Where one run
    lies on the platform (within ``platform_mm``) and the other off it (beyond ``off_mm``), the
    first is the stripe: its partner's offset is a sample of the reflection's. At least
    ``min_columns`` samples whose offsets agree (1.4826 x their median absolute deviation within
    ``max_spread_px``) give the model; a reflection with no consistent geometry gives none."""
    P = np.asarray(pairs, dtype=np.float64).reshape(-1, 3)
    za, zb = np.abs(np.asarray(height_a_mm, float)), np.abs(np.asarray(height_b_mm, float))
    a_on = (za <= platform_mm) & (zb > off_mm)
    b_on = (zb <= platform_mm) & (za > off_mm)
    d = np.r_[P[a_on, 2] - P[a_on, 1], P[b_on, 1] - P[b_on, 2]]
    d = d[np.isfinite(d)]
    if len(d) < min_columns:
        return None
    med = float(np.median(d))
    if robust_scale(d - med) > max_spread_px:
        return None
    return med


def _trim_segment_ends(keep: np.ndarray, centre: np.ndarray, peak: np.ndarray, ratio: float,
                       gt: np.ndarray, bg: np.ndarray, *, max_jump_px: float = 2.0,
                       look_px: int = 6, subpixel: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Drop the blurred tails at both ends of every continuous stripe segment (see extract_stripe);
    return the new ``keep`` and the sub-pixel ends (M, 2) of the trimmed segments (none without
    ``subpixel``: the trimming only)."""
    keep_in = keep
    idx = np.flatnonzero(keep)
    brk = (np.diff(idx) != 1) | (np.abs(np.diff(centre[idx])) > max_jump_px)
    starts = np.concatenate(([0], np.flatnonzero(brk) + 1))
    stops = np.concatenate((starts[1:], [len(idx)]))
    long_ = (stops - starts) >= 2 * look_px
    starts, stops = starts[long_], stops[long_]
    # every end of every segment at once, in the segments' order, each segment's first end
    # (outward -1) then its last (+1): its 2 * look_px columns counted inward from the end
    j = np.arange(2 * look_px)
    pos = np.empty((2 * len(starts), 2 * look_px), dtype=np.int64)
    pos[0::2] = starts[:, None] + j
    pos[1::2] = stops[:, None] - 1 - j
    C = idx[pos]
    P = peak[C]
    # the segment's brightness: the median of the columns look_px .. 2 look_px - 1 inward (of an
    # even count the mean of the middle two)
    srt = np.sort(P[:, look_px:], axis=1)
    m = look_px // 2
    ref = srt[:, m] if look_px % 2 else 0.5 * (srt[:, m - 1] + srt[:, m])
    # the columns from the end inward while dimmer than ratio * ref (at most look_px) are dropped
    dim = np.cumprod(P[:, :look_px] < (ratio * ref)[:, None], axis=1).astype(bool)
    n_dim = dim.sum(axis=1)
    keep = keep.copy()
    keep[C[:, :look_px][dim]] = False
    if not subpixel:
        return keep, np.zeros((0, 2))
    w, h = gt.shape  # the transposed frame (W, H) and its background per column
    # the sub-pixel ends, end by end (Python lists: the same float64 values without NumPy's scalar
    # overhead); a segment's last end sees its first end's trimming, as trimmed end by end
    keep0 = keep_in.tolist()
    first_dim = np.zeros(len(keep0), dtype=bool)
    first_dim[C[0::2, :look_px][dim[0::2]]] = True
    first_dim = first_dim.tolist()
    pk, ce = peak.tolist(), centre.tolist()
    out = []
    for e, (nd, out_dir) in enumerate(zip(n_dim.tolist(), [-1, 1] * len(starts))):
        if nd == look_px:
            continue
        last = int(C[e, nd])
        seg0, seg1 = int(idx[starts[e // 2]]), int(idx[stops[e // 2] - 1])
        # Brightness one column further out: the segment's trimmed tail, or (past the
        # segment) the image at the segment's row; the end is where it crosses ratio * ref.
        nxt = last + out_dir
        if nxt < 0 or nxt >= w:
            continue
        if keep0[nxt] and seg0 <= nxt <= seg1:
            p_out = pk[nxt]
        else:
            r = int(round(ce[last]))
            p_out = float(gt[nxt, max(0, r - 1):min(h, r + 2)].max().astype(np.float32) - bg[nxt]) \
                if 0 <= r < h else 0.0
        p_in, level = pk[last], ratio * float(ref[e])
        if not (np.isfinite(p_out) and p_out < level <= p_in):
            continue  # not a blurred end (bright beyond it): no sub-pixel end
        frac = (p_in - level) / (p_in - p_out)
        prev = last - out_dir  # one column inward, for the segment's local slope
        # (kept then: a first end's inward neighbour is not trimmed by its own end; a last end's
        # may be by the segment's first end)
        kept_prev = keep0[prev] if out_dir < 0 else (keep0[prev] and not first_dim[prev])
        slope = (ce[last] - ce[prev]) * out_dir if kept_prev else 0.0
        out.append((last + out_dir * frac, ce[last] + slope * frac))
    ends = np.asarray(out, dtype=np.float64).reshape(-1, 2)
    return keep, ends


def _continuing(uv: np.ndarray, cols: np.ndarray, rows: np.ndarray, *, max_gap_px: int = 8,
                max_jump_px: float = 2.0, nearest: bool = True, peaks: np.ndarray | None = None,
                ref_peaks: np.ndarray | None = None, min_ratio: float = 0.0) -> np.ndarray:
    """(M,) bool: the point (col, row) continues the stripe of the nearest kept column on its left
    or its right (within ``max_gap_px`` columns, ``max_jump_px`` rows); with ``nearest=False``, of
    any kept column within ``max_gap_px`` columns (a kept column of another stripe between them,
    the other face of a step, does not hide it). With ``peaks`` (M,) and ``ref_peaks`` (one per
    kept column), the point must also be at least ``min_ratio`` as bright as the stripe it
    continues: the median of the 8 kept columns from the nearest one away from the point (a
    segment's brightness, as the end trimming takes it; nearest columns only)."""
    if len(cols) == 0 or len(uv) == 0:
        return np.zeros(len(uv), dtype=bool)
    c = uv[:, 0]
    ok = np.zeros(len(uv), dtype=bool)
    if not nearest:
        ci = np.rint(c).astype(np.int64)
        off = max_gap_px + 1
        row_at = np.full(int(max(cols.max(), ci.max())) + 2 * off + 1, np.nan)
        row_at[np.asarray(cols, dtype=np.int64) + off] = rows
        with np.errstate(invalid="ignore"):
            for d in range(1, max_gap_px + 1):
                for sd in (-d, d):
                    ok |= np.abs(row_at[ci + off + sd] - uv[:, 1]) <= max_jump_px
        return ok
    i = np.searchsorted(cols, c)
    if peaks is not None:
        from numpy.lib.stride_tricks import sliding_window_view

        n_ref = 8
        pad = np.concatenate((np.full(n_ref - 1, np.nan), np.asarray(ref_peaks, dtype=np.float64),
                              np.full(n_ref - 1, np.nan)))
        win = sliding_window_view(pad, n_ref)  # win[q] = columns q-7 .. q; win[q + 7] = q .. q+7
    for side, j in ((-1, i - 1), (0, i)):  # the nearest kept column on the left, on the right
        jj = np.clip(j, 0, len(cols) - 1)
        near = (j >= 0) & (j < len(cols)) & (np.abs(cols[jj] - c) <= max_gap_px)
        if peaks is not None:  # (the medians of the windows of those columns only: each row's alone)
            near &= peaks >= min_ratio * nanmedian(win[jj if side < 0 else jj + n_ref - 1], axis=1)
        ok |= near & (np.abs(rows[jj] - uv[:, 1]) <= max_jump_px)
    return ok


def _gaussian_centres(win: np.ndarray, use: np.ndarray, offs: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """Per column, least-squares fit of ``ln I = a + b r + c r^2`` over the ``use`` samples
    (weights I^2, the usual fix for the log transform's noise amplification); returns the centres
    ``-b / 2c`` and the amplitudes ``exp(a - b^2 / 4c)`` (W,) each."""
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.where(use, np.log(np.maximum(win, 1e-12)), 0.0)
    wgt = np.where(use, win * win, 0.0)
    r = offs[:, None].astype(np.float64)
    # Normal equations, 3x3 per column (symmetric, Hankel), solved by Cramer's rule elementwise
    # (the sums of wgt r^p and wgt L r^p; r^0 = 1 multiplies nothing).
    wL = wgt * L
    S = [np.sum(wgt, axis=0)] + [np.sum(wgt * r**p, axis=0) for p in range(1, 5)]
    T = [np.sum(wL, axis=0)] + [np.sum(wL * r**p, axis=0) for p in range(1, 3)]
    S0, S1, S2, S3, S4 = S
    # cofactors of [[S0, S1, S2], [S1, S2, S3], [S2, S3, S4]]
    c00, c01, c02 = S2 * S4 - S3 * S3, S2 * S3 - S1 * S4, S1 * S3 - S2 * S2
    c11, c12, c22 = S0 * S4 - S2 * S2, S1 * S2 - S0 * S3, S0 * S2 - S1 * S1
    det = S0 * c00 + S1 * c01 + S2 * c02
    n_use = use.sum(axis=0)
    scale = np.maximum(1.0, np.max(np.abs(np.stack(S)), axis=0)) ** 3
    ok = (n_use >= 3) & (np.abs(det) > 1e-12 * scale)
    # every column's solution, then those of the well-posed columns kept (elementwise: the same
    # values as solving those columns alone, without a boolean selection of every operand)
    T0, T1, T2 = T
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = (c00 * T0 + c01 * T1 + c02 * T2) / det
        b = (c01 * T0 + c11 * T1 + c12 * T2) / det
        c = (c02 * T0 + c12 * T1 + c22 * T2) / det
        x = np.where(c < 0, -b / (2 * c), np.nan)
        amp = np.where(ok, np.exp(np.clip(a - b * b / (4 * c), -50, 50)), np.nan)
    return np.where(ok, r0 + x, np.nan), amp


def stripe_continuity(uv_px: np.ndarray, *, max_jump_px: float = 2.0) -> dict:
    """Summary of a per-column stripe: number of columns, number of contiguous runs (a jump larger
    than ``max_jump_px`` in row, or a missing column, starts a new run) and the longest run."""
    if len(uv_px) == 0:
        return {"n_columns": 0, "n_runs": 0, "longest_run": 0}
    c = uv_px[:, 0]
    r = uv_px[:, 1]
    brk = (np.diff(c) != 1) | (np.abs(np.diff(r)) > max_jump_px)
    starts = np.r_[0, np.flatnonzero(brk) + 1, len(c)]
    lengths = np.diff(starts)
    return {"n_columns": int(len(c)), "n_runs": int(len(lengths)), "longest_run": int(lengths.max())}
