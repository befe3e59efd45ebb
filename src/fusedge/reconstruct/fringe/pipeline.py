"""Fringe frames -> projector coordinate -> cloud, depth, texture, quality, calibration.

``decode_fringes`` turns the frame stacks into an absolute projector coordinate per camera pixel
with a quality mask; ``reconstruct_fringe`` adds the geometry (triangulation or reference plane);
``write_fringe_outputs`` writes ``cloud.ply``, ``depth.tiff``, ``texture.png``, ``quality.png``
and ``calib.json`` atomically.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fusedge._blas import one_blas_thread
from fusedge.errors import InputError, NothingFoundError
from fusedge.io._atomic import write_json_atomic
from fusedge.reconstruct.fringe.calib import FrameSpec, FringeCalibration
from fusedge.reconstruct.fringe.phase import (compensate_gamma, fringe_harmonics, gamma_from_harmonic_ratio, gamma_phase_error,
                                             linear_or_rounded, phase_curvature, quality_mask, spatial_unwrap,
                                             temporal_unwrap, systematic_coordinate_error, wrap, wrapped_phase)
from fusedge.reconstruct.fringe.triangulation import camera_ray_grid, depth_from_reference, triangulate_fast


@dataclass(frozen=True)
class DecodedFringes:
    """Per-pixel decoding of a multi-period phase-shift set (all arrays (H, W)).

    Attributes
    ----------
    coordinate_px : float32, absolute projector coordinate along the coded axis (NaN outside mask)
    modulation : float32, fringe amplitude B of the finest period (grey levels)
    texture : float32, mean intensity A of the finest period's frames (the 2-D image)
    mask : bool, trustworthy pixels
    order_residual : float32, temporal-unwrapping consistency (fringe orders)
    saturated, discontinuity : bool
    mixed : bool, the part of ``discontinuity`` that the curvature (mixed-pixel) test masked, not
        the jump test
    near_saturated : bool, pixels masked because a neighbour (3 x 3) has a saturated frame of the
        finest period and no fit of its brightness: the camera PSF mixes its unknown light in
    method : str, unwrapping method
    recovered : bool, partly saturated pixels decoded from their unsaturated frames (any period)
    fitted : bool, the partly saturated pixels of the finest period (or with too few clean frames
        of another): one coordinate fitted to the clean frames of all periods, their offset and
        gain shared (:func:`~fusedge.reconstruct.fringe.pixelfit.fit_pixel_coordinates`); a subset
        of ``recovered``
    phase_sigma : float32, estimated phase noise of the finest period (rad):
        ``sqrt(2 / N) sigma_I / B`` with the camera noise ``sigma_I`` from the fit residuals
    gamma : float or None, projector gamma compensated (given or estimated)
    gamma_estimated : bool, gamma estimated from the captures (none in the calibration): from the
        2nd harmonic of a period with N >= 4, or, all periods with N = 3, from the joint fit of all
        periods' frames (:func:`~fusedge.reconstruct.fringe.pixelfit.fit_gamma`)
    gamma_fit : GammaFit or None, the joint fit's gamma (its value before the linear test, its
        standard error, the attenuation; :class:`~fusedge.reconstruct.fringe.pixelfit.GammaFit`)
        when it was estimated so
    noise_gl : float, median camera noise estimate (grey levels; NaN when N leaves no residual)
    psf_variance_px2 : float, camera PSF variance fitted by the texture correction (0: not applied)
    profile_error_px : float, rms of the periodic fringe-profile error removed (0: not applied)
    noise_excess : float, median factor by which the coordinate's pixel-to-pixel scatter exceeded
        the noise the N-step residuals predict (``phase_sigma`` includes it; 1: none significant)
    gamma_check : GammaCheck or None, a given gamma checked against the captures
    noise_vs_limit : float, ``phase_sigma`` against the sinusoid's limit ``sqrt(2/N) sigma_I / B``
        of the same noise estimate (rms over the mask, weighted as a depth rms); above 1.3 a warning
    warnings : tuple of str, what the result must say (a gamma replaced, noise beyond the limit)
    profile_s : dict, seconds per decoding step (gamma estimate, wrapped phase, unwrapping and
        systematic errors, noise and mask)
    """

    coordinate_px: np.ndarray
    modulation: np.ndarray
    texture: np.ndarray
    mask: np.ndarray
    order_residual: np.ndarray
    saturated: np.ndarray
    discontinuity: np.ndarray
    method: str
    recovered: np.ndarray | None = None
    fitted: np.ndarray | None = None
    mixed: np.ndarray | None = None
    near_saturated: np.ndarray | None = None
    phase_sigma: np.ndarray | None = None
    gamma: float | None = None
    gamma_estimated: bool = False
    gamma_fit: object | None = None
    noise_gl: float = float("nan")
    psf_variance_px2: float = 0.0
    profile_error_px: float = 0.0
    noise_excess: float = 1.0
    profile_s: dict = field(default_factory=dict)
    gamma_check: GammaCheck | None = None
    noise_vs_limit: float = 1.0
    warnings: tuple = ()


@dataclass(frozen=True)
class GammaCheck:
    """The calibration's projector gamma checked against the captures (:func:`check_gamma`).

    Attributes
    ----------
    given : float, the calibration's gamma (1: linear)
    estimate : float or None, the captures' gamma (1.0 for a linear projector; None: not
        determined by these captures, ``reason`` says why)
    std : float, its standard error (inf when not determined)
    tolerance : float, the largest difference taken as agreement: 3 ``std`` + 0.03 (the
        estimators' own bias on fringe profiles that are not a pure power, measured 0.01 on an
        sRGB curve)
    source : str, which estimator (the 2nd harmonic of an N >= 4 period, or the joint fit of the
        3-step periods' frames)
    used : str, "given" or "captures"
    gamma : float or None, the gamma decoded with (the given one, or the captures'; None: linear)
    reason : str or None, why the captures do not determine it
    fit : GammaFit or None, the 3-step joint fit (:func:`~fusedge.reconstruct.fringe.pixelfit.fit_gamma`)
    """

    given: float
    estimate: float | None
    std: float
    tolerance: float
    source: str
    used: str
    gamma: float | None
    reason: str | None = None
    fit: object | None = None

    def to_dict(self) -> dict:
        return {"given": self.given, "captures": self.estimate,
                "captures_std": self.std if np.isfinite(self.std) else None, "tolerance": self.tolerance,
                "source": self.source, "used": self.used, **({"reason": self.reason} if self.reason else {})}

    @property
    def warning(self) -> str | None:
        if self.used != "captures" and self.reason is not None:
            # not determined: the given gamma is kept, unverified (a wrong one leaves a phase error
            # periodic in N phi that no residual of the kept frames shows; with 4 steps the profile
            # correction takes most of it: a linear projector decoded as 2.2 and as 1 on 845 lit
            # plate-top px, 13.76 and 13.70 um rms, benchmarks/fringe_independent.py)
            est = "" if self.estimate is None else f" (their point estimate {self.estimate:.3f}, not confirmed)"
            return (f"the calibration's projector gamma {self.given:g} could not be checked against the "
                    f"captures{est}: {self.reason}; a wrong gamma leaves a depth error periodic in the fringe "
                    f"phase that depth_sigma does not state")
        if self.used != "captures":
            return None
        g = "linear" if self.estimate is None or linear_or_rounded(self.estimate, 3) is None else f"{self.estimate:.3f}"
        return (f"the calibration's projector gamma {self.given:g} disagrees with the captures' {g} +- "
                f"{self.std:.3f} ({self.source}; more than the tolerance {self.tolerance:.3f}): decoded with the "
                f"captures' gamma; correct pattern.gamma in the calibration")


@dataclass(frozen=True)
class FringeReconstruction:
    """Result of :func:`reconstruct_fringe`.

    Attributes
    ----------
    depth_mm : ndarray (H, W) float32
        Camera-frame depth Z (mm), NaN where masked.
    rays : ndarray (2, H, W) float32
        Undistorted normalised coordinates (x, y) of each pixel: the point is ``Z (x, y, 1)``.
    decoded : DecodedFringes
    stats : dict
        Counts and timings (s).
    depth_sigma_mm : ndarray (H, W) float32 or None
        Estimated depth noise of each pixel (mm): the phase noise ``decoded.phase_sigma`` through
        the finest period and the triangulation (``|dZ/du_p|``), NaN where masked.
    """

    depth_mm: np.ndarray
    rays: np.ndarray
    decoded: DecodedFringes
    stats: dict = field(default_factory=dict)
    depth_sigma_mm: np.ndarray | None = None

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.depth_mm)

    @property
    def points_mm(self) -> np.ndarray:
        """(H, W, 3) float64 camera-frame points (mm), NaN where masked."""
        z = self.depth_mm.astype(np.float64)
        return np.stack([self.rays[0] * z, self.rays[1] * z, z], axis=-1)

    def to_dict(self) -> dict:
        """The counts and timings (``stats``) and the depth range of the valid pixels (mm)."""
        d = self.depth_mm[np.isfinite(self.depth_mm)]
        return {"stats": dict(self.stats), "depth_min_mm": float(d.min()), "depth_max_mm": float(d.max())}

    def cloud_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid points only: ((N, 3) float64 mm in row-major pixel order, (N,) flat pixel index)."""
        idx = np.flatnonzero(self.mask)
        pts = np.empty((idx.size, 3))
        z = pts[:, 2]
        z[:] = self.depth_mm.ravel()[idx]
        np.multiply(self.rays[0].ravel()[idx], z, out=pts[:, 0])
        np.multiply(self.rays[1].ravel()[idx], z, out=pts[:, 1])
        return pts, idx


def _discontinuities(coord: np.ndarray, valid: np.ndarray, *, jump_factor: float, edge_px: int,
                     ignore: np.ndarray | None = None) -> np.ndarray:
    """Pixels within ``edge_px`` of a jump of the coordinate or of a masked pixel (mixed 'flying'
    pixels at depth steps and shadow edges)."""
    # ``ignore`` (saturated pixels): neither compared with their neighbours nor eroded around
    use = valid if ignore is None else valid & ~ignore
    c = np.where(use, coord, np.float32(np.nan))
    g = np.zeros(c.shape, np.float32)
    for axis in (0, 1):
        d = np.abs(np.diff(c, axis=axis))
        # fmax ignores the NaN of masked pixels (g >= 0 keeps its value there), in place
        if axis == 0:
            np.fmax(g[1:], d, out=g[1:])
            np.fmax(g[:-1], d, out=g[:-1])
        else:
            np.fmax(g[:, 1:], d, out=g[:, 1:])
            np.fmax(g[:, :-1], d, out=g[:, :-1])
    # a subsample (every 7th valid pixel) gives the median to < 1 %
    typical = np.median(g.ravel()[np.flatnonzero(use)[::7]]) if use.any() else 0.0
    # a jump, or a masked neighbour (the other side of a step is often shadowed or inconsistent)
    jump = (g > jump_factor * max(typical, 0.05)) | ~valid
    k = 2 * edge_px + 1
    jump = cv2.dilate(jump.astype(np.uint8), np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0) > 0
    return jump & use


# One BLAS thread while decoding (as in the laser reconstruction): the N-step sums (tensordot) and
# the small least-squares fits gain nothing from more, and OpenBLAS's spinning threads contend with
# the decoder's own two threads (the periods, the noise map, the kernels): 1.3 MP speed run in
# alternating child processes, OPENBLAS_NUM_THREADS=1 against the default 2, on the loaded 2-core
# machine: 0.87 x the CPU seconds, 0.81 x the wall; the outputs bit-identical (the sums' threads
# split the pixels, not a sum)
@one_blas_thread
def decode_fringes(stacks: dict, *, coordinate_range_px: float, gamma: float | None = None,
                   saturation_level: float | None = None, min_modulation: float = 6.0,
                   max_order_residual: float = 0.25, method: str = "auto", jump_factor: float = 4.0,
                   edge_px: int = 1, texture_correction: bool = True,
                   max_curvature_sigma: float = 6.0, joint_fit: bool = False,
                   gamma_check: bool = True) -> DecodedFringes:
    """Decode frame stacks ``{period_px: (N, H, W)}`` into an absolute projector coordinate.

    Parameters
    ----------
    stacks : dict
        Per period, the N frames in shift order (k = 0..N-1).
    coordinate_range_px : float
        Projector resolution along the coded axis.
    gamma : float or None
        Projector gamma, compensated in the wrapped phase (LUT inversion).
    saturation_level : float or None
        Grey level at which a frame counts as saturated (masked).
    min_modulation : float
        Minimum fringe amplitude (grey levels) of the finest period (shadows, dark spots).
    max_order_residual : float
        Temporal-unwrapping consistency limit (fringe orders).
    jump_factor, edge_px : float, int
        A coordinate jump larger than ``jump_factor`` x the median 4-neighbour difference marks a
        depth step; pixels within ``edge_px`` (chessboard distance) of a step or of a masked pixel
        are masked too, which removes the mixed pixels whose blur footprint straddles the step
        (0 disables).
    max_curvature_sigma : float
        Mixed pixels: a coordinate whose second difference exceeds this many of its own noise
        standard deviations (``sqrt(6) sigma_u``) is masked with its ``edge_px`` neighbours (0: off).
    texture_correction : bool
        Remove the phase error of albedo edges seen through the camera PSF from the finest period
        and the residual periodic error of a non-sinusoidal fringe
        (:func:`~fusedge.reconstruct.fringe.phase.systematic_coordinate_error`, fitted from the capture).
    gamma : None
        Estimated from the 2nd harmonic of the captures (:func:`_estimate_gamma`).
    joint_fit : bool
        N = 4 under a gamma: True fits every pixel's coordinate to all periods' frames (about 10 %
        less depth noise than the gamma table, 6-12 x its decoding time: 2.7-2.9 s against
        0.23-0.45 s for 640 x 480 at load 10); False (default, for line speed): the gamma table,
        1.08-1.16 x the limit with the gamma profile. N = 3 under a gamma is always fitted (the
        table amplifies its noise by up to 2.2).
    gamma_check : bool
        A given ``gamma`` is checked against the captures' own estimate (:func:`check_gamma`) and
        replaced by it, with a warning, where they disagree beyond the estimate's uncertainty.
    """
    if not stacks:
        raise InputError("no fringe frames")
    shapes = {np.asarray(s).shape[1:] for s in stacks.values()}
    if len(shapes) != 1:
        raise InputError(f"fringe frames differ in size: {sorted(shapes)}")
    phases = {}
    sat = recov = None
    finest = min(stacks)
    psf_s2 = profile_px = 0.0
    est = None
    prof, tic = {}, time.perf_counter()
    gfit = gcheck = None
    warnings = []
    check_kw = dict(saturation_level=saturation_level, min_modulation=min_modulation,
                    coordinate_range_px=coordinate_range_px, method=method, max_order_residual=max_order_residual)
    # a given gamma is checked beside the periods' phases (4 steps or more: the check is a small
    # subsample, it fits into the thread that finishes first); decoded again in the rare case
    # that the captures disagree. All 3-step: the joint fit, before (it is the larger part)
    overlap = gamma is not None and gamma_check and any(np.asarray(st).shape[0] >= 4 for st in stacks.values())
    if gamma is not None and gamma_check and not overlap:
        gcheck = check_gamma(stacks, gamma, **check_kw)
        prof["gamma_check"] = time.perf_counter() - tic
        tic = time.perf_counter()
        gamma = gcheck.gamma
    if gamma is None and gcheck is None and not overlap:
        if all(np.asarray(st).shape[0] < 4 for st in stacks.values()):
            # N = 3: the 2nd harmonic aliases onto the fringe and no period alone shows the gamma;
            # the joint fit of all periods' frames does (pixelfit.fit_gamma). A linear assumption on
            # a gamma-2.2 projector left ~20 um errors that the noise map did not show: refused
            # when the gamma is not identifiable
            gfit = _estimate_gamma_joint(stacks, saturation_level=saturation_level, min_modulation=min_modulation,
                                         coordinate_range_px=coordinate_range_px, method=method,
                                         max_order_residual=max_order_residual)
            if gfit.reason is not None:
                raise InputError(f"pattern.gamma is not given and the 3-step captures do not determine it: "
                                 f"{gfit.reason}; give the projector gamma in the calibration (1 for a linear "
                                 f"projector) or capture one period with N >= 4 steps")
            est = (gfit.gamma, None, None)
        else:
            est = _estimate_gamma(stacks, saturation_level=saturation_level, min_modulation=min_modulation)
        gamma = est[0]
        prof["gamma_estimate"] = time.perf_counter() - tic
        tic = time.perf_counter()

    def period_phase(p, g):
        # coarse periods only fix fringe orders: their modulation is not needed (a shadow or a dark
        # spot shows in the finest period's modulation, a bad coarse phase in the order residual),
        # and their gamma error only when it is large (N = 3: 0.29 rad at gamma 2.2; N = 4: 0.01)
        st = stacks[p]
        fine = p == finest
        full = fine or (g is not None and gamma_phase_error(g, st.shape[0]) > 0.02)
        # the phases of partly saturated pixels (fitted to a subset of the frames) are compensated
        # in every period: their gamma error is large (3 of 4 frames: 0.29 rad at gamma 2.2, a
        # third of a fringe order of the next period at a period ratio of 9)
        return wrapped_phase(st, saturation_level=saturation_level, gamma=g, modulation=fine,
                             gamma_all_frames=full)

    def timed_check():
        t = time.perf_counter()
        return check_gamma(stacks, gamma, **check_kw), time.perf_counter() - t

    with ThreadPoolExecutor(max_workers=2) as ex:  # the periods on two threads (NumPy and OpenCV release the GIL)
        jobs = [ex.submit(period_phase, p, gamma) for p in stacks]
        chk = ex.submit(timed_check) if overlap else None
        waves = [j.result() for j in jobs]
        if chk is not None:
            gcheck, prof["gamma_check"] = chk.result()
            if gcheck.gamma != gamma:  # the captures' gamma: the phases again with it
                gamma = gcheck.gamma
                waves = list(ex.map(lambda p: period_phase(p, gamma), list(stacks)))
    if gcheck is not None and gcheck.used == "captures":
        gfit = gcheck.fit
    if gcheck is not None and gcheck.warning:
        warnings.append(gcheck.warning)
    for p, w in zip(stacks, waves):
        fine = p == finest
        phases[p] = w.phase
        sat = w.saturated if sat is None else sat | w.saturated
        recov = w.recovered if recov is None else recov | w.recovered
        if fine:
            mod, tex, ph_fine, gain_fine = w.modulation, w.mean, w.phase, w.noise_gain
            tex_good = (mod >= min_modulation) & ~w.saturated & ~w.recovered
            # the pixels the joint fit takes: too few clean frames, or (N <= 4) a 3-frame subset,
            # whose gamma-table phase the PSF-attenuated harmonics bias (7 um rms against 4 um of
            # noise on shiny plates); with N >= 5 the subset fit of >= 3 frames is kept (it is cheap)
            fine_partial = w.saturated | w.recovered if stacks[p].shape[0] <= 4 else w.saturated
            fine_clipped = w.saturated | w.recovered  # some frame of the finest period saturated
    prof["wrapped_phase"] = time.perf_counter() - tic
    tic = time.perf_counter()
    un = temporal_unwrap(phases, coordinate_range_px=coordinate_range_px, method=method)
    # N = 3 or 4 under a projector gamma: the three frames fix the offset, the gain and the phase
    # exactly, and the gamma table's inverse amplifies the noise by 0.45 .. 2.2 with the phase; with
    # four the table ignores the phase information of the fringe's harmonics (1.12 x the limit with
    # the gamma profile). The other periods' frames see the same offset and gain: every pixel's
    # coordinate is fitted to all frames (below; 1.00 x that limit; for N = 4 only with joint_fit, as
    # it costs 6-12 x the table's decoding time). The attenuation of the finest
    # period's harmonics (camera PSF, projector defocus) is one number, fitted on ~4000 clean pixels
    # (B_fine / B_coarse, which the partly saturated pixels' fit uses otherwise, is aliased by the
    # 2nd harmonic at N = 3)
    fit_all = stacks[finest].shape[0] <= (4 if joint_fit else 3) and gamma is not None and gamma != 1.0 \
        and len(stacks) > 1
    kap3 = None
    if fit_all:
        from fusedge.reconstruct.fringe.pixelfit import fit_attenuation

        t_joint = time.perf_counter()
        sub = np.flatnonzero(tex_good & (un.order_residual <= max_order_residual) & np.isfinite(un.coordinate_px))
        sub = sub[:: max(sub.size // 8000, 1)]
        if sub.size >= 400:
            # the camera PSF (in camera pixels) attenuates the finest fringe's harmonic h by
            # exp(-2 pi^2 s^2 |grad u|^2 h^2 / p^2): kappa varies with the fringe's camera period
            # (perspective, tilt); the projector defocus adds a constant. One kappa per quartile of
            # |grad u|^2, each fitted on its quarter of the sample
            gy, gx = np.gradient(un.coordinate_px)
            g2 = gx * gx + gy * gy
            q = np.quantile(g2.reshape(-1)[sub], [0.25, 0.5, 0.75])
            bins = np.digitize(np.nan_to_num(g2, nan=float(q[1])), q)
            def att(sb):
                return fit_attenuation(stacks, sb, un.coordinate_px.reshape(-1)[sb], gamma=gamma,
                                       saturation_level=saturation_level, coordinate_range_px=coordinate_range_px)

            with ThreadPoolExecutor(max_workers=2) as ex:  # the quartiles on two threads (NumPy releases the GIL)
                kv = list(ex.map(att, [sub[bins.reshape(-1)[sub] == b] for b in range(4)]))
            kap3 = np.asarray(kv)[bins]
    fitted = np.zeros(tex.shape, bool)
    fit_sigma = None
    tex_sys = tex  # the texture correction's mean image (the fitted pixels' unclipped mean, below)
    if saturation_level is not None and (fine_partial.any() or sat.any()):
        # partly saturated pixels: one coordinate fitted to the clean frames of all periods, with
        # the offset and gain they share (pixelfit); from here on they are decoded pixels like the
        # others (texture correction, jump and mixed tests), with their own phase noise
        # a start where every period kept >= 3 clean frames and the orders agree (Gauss-Newton only)
        start = np.where(~sat & (un.order_residual <= max_order_residual), un.coordinate_px, np.float32(np.nan))
        res = _fit_saturated(stacks, fine_partial | sat, ph_fine, mod, sat, tex_good, est, gamma=gamma,
                             saturation_level=saturation_level, coordinate_range_px=coordinate_range_px,
                             min_modulation=min_modulation, coord=un.coordinate_px, texture=tex, start=start,
                             kappa=kap3)
        # (res: the fitted mask, the coordinate map with theirs, their phase noise, the mean image
        # with their unclipped O + G c0)
        if res is not None:
            fitted, c, fit_sigma, tex_sys = res
            ph_fine = np.where(fitted, wrap(c * np.float32(2 * np.pi / finest)), ph_fine).astype(np.float32)
            un = dataclasses.replace(un, coordinate_px=c,
                                     order_residual=np.where(fitted, np.float32(0), un.order_residual))
        lost = fine_partial & ~fitted  # the 3-of-N fits the joint fit did not confirm
        sat = (sat | lost) & ~fitted
        recov = (recov & ~fine_partial) | fitted
    joint = np.zeros(tex.shape, bool)
    joint_info = {}
    if fit_all and kap3 is not None:
        # one coordinate per pixel fitted to all frames (offset and gain shared), Gauss-Newton from
        # the unwrapped start
        cand = tex_good & ~fitted & ~sat & (un.order_residual <= max_order_residual) & np.isfinite(un.coordinate_px)
        # the camera noise at each pixel from the N-step residuals of its gamma-table phase (a shot
        # noise varies with the brightness: one number under-stated it on bright pixels)
        npx = _phase_sigma(stacks[finest], ph_fine, mod, tex_good & ~fitted, _legacy_noise(est),
                           return_noise=True, legacy=True)[2]
        res = _fit_saturated(stacks, cand, ph_fine, mod, sat, tex_good, est, gamma=gamma,
                             saturation_level=saturation_level, coordinate_range_px=coordinate_range_px,
                             min_modulation=min_modulation, coord=un.coordinate_px, texture=tex_sys,
                             start=un.coordinate_px, max_sigma_factor=np.inf, kappa=kap3, single=True,
                             noise_px=npx, info=joint_info)
        if res is not None:
            joint, c, js, tex_sys = res
            ph_fine = np.where(joint, wrap(c * np.float32(2 * np.pi / finest)), ph_fine).astype(np.float32)
            un = dataclasses.replace(un, coordinate_px=c)
            fit_sigma = js if fit_sigma is None else np.where(joint, js, fit_sigma)
        prof["joint_fit"] = time.perf_counter() - t_joint  # (a part of unwrap_systematic)
    # saturation is checked after the step/edge test: a saturated pixel (a specular spot, a bright
    # fibre) is not a depth step, so its neighbours are kept
    def valid_now():
        return quality_mask(mod, order_residual=un.order_residual, saturated=None, min_modulation=min_modulation,
                            max_order_residual=max_order_residual, coordinate_px=un.coordinate_px,
                            coordinate_range_px=coordinate_range_px)

    def noise_map(m):
        return ex.submit(_phase_sigma, stacks[finest], ph_fine, mod, m & ~sat & ~recov, None if est is None else est[1],
                         saturation_level=saturation_level, keep=m & ~sat, gain=gain_fine)

    # the noise map (the finest period's frames, phase and modulation: none of which the texture
    # correction changes) on a thread beside the correction and then the jump test; the mask it
    # takes is the one before the correction, which moves a coordinate by a fraction of a pixel:
    # only where that moves a pixel across the projector's range (the mask's one use of the
    # coordinate) is the map made again with the final mask, so it is always the final mask's map
    ex = ThreadPoolExecutor(max_workers=1)
    try:
        mask = valid_now()
        noise_job = noise_map(mask)
        if texture_correction:
            # after unwrapping (the correction is a fraction of a pixel; the orders are already fixed)
            good = (tex_good | fitted) & (un.order_residual <= max_order_residual)
            err, info = systematic_coordinate_error(ph_fine, tex_sys, un.coordinate_px, good, period_px=finest,
                                                    steps=stacks[finest].shape[0],
                                                    no_profile=fitted if fitted.any() else None)
            psf_s2, profile_px = info["psf_variance_px2"], info["profile_error_px"]
            if err is not None:
                un = dataclasses.replace(un, coordinate_px=un.coordinate_px - err)
                final = valid_now()
                if not np.array_equal(final, mask):
                    noise_job.cancel()
                    mask, noise_job = final, noise_map(final)
        prof["unwrap_systematic"] = time.perf_counter() - tic
        tic = time.perf_counter()
        if edge_px > 0:
            disc = _discontinuities(un.coordinate_px, mask, jump_factor=jump_factor, edge_px=edge_px, ignore=sat)
        sigma, noise = noise_job.result()
    finally:
        ex.shutdown(wait=True)
    # the sinusoid's phase-noise limit sqrt(2/N) sigma_I / B of the same noise estimate (the gamma
    # table's gain taken out): what the stated noise is compared with below (on its sample only)
    sine = sigma
    # with the joint fit the frames' own noise is the fit's residual (M - 3 degrees of freedom per
    # pixel: 6 for three 3-step periods), not the spatial estimate that N = 3 falls back to (which
    # takes the albedo texture for noise: 1.27 x on a speckled plate)
    sine_scale = float(np.sqrt(joint_info["chi2_ratio"])) if joint_info.get("chi2_ratio") else 1.0
    if fit_sigma is not None:
        sigma = np.where(mask & np.isfinite(fit_sigma), fit_sigma, sigma)
    to_u = np.float32(finest / (2 * np.pi))  # rad -> projector px
    sigma_u = sigma * to_u  # (for the two tests below)
    mixed = np.zeros_like(mask)
    if edge_px > 0:
        if max_curvature_sigma > 0:
            mixed = _mixed(un.coordinate_px, mask & ~sat, sigma_u, max_curvature_sigma, edge_px) & ~disc
            disc |= mixed
        mask &= ~disc
    else:
        disc = np.zeros_like(mask)
    mask &= ~sat
    # beside a pixel whose brightness the finest period's frames do not give (a saturated frame,
    # and no fit that models it): the camera PSF mixes that pixel's light into its neighbours, and
    # the texture correction's k . grad(A) / A needs its unclipped mean. A specular spot's edge
    # biases its neighbours by 4-5 x their noise (benchmarks/fringe_independent.py): masked
    near_sat = np.zeros_like(mask)
    if edge_px > 0 and fine_clipped.any():
        unknown = fine_clipped & ~(fitted & mask)
        k3 = np.ones((3, 3), np.uint8)
        near_sat = (cv2.dilate(unknown.astype(np.uint8), k3) > 0) & ~unknown & mask
        # a fitted pixel masked so (beside an unknown one) is no known neighbour either: its own
        # neighbours go too (on a linear projector's specular patch one read 61 um, 5.7 x its sigma)
        lost = near_sat & fine_clipped
        if lost.any():
            unknown |= lost
            near_sat = (cv2.dilate(unknown.astype(np.uint8), k3) > 0) & mask
        mask &= ~near_sat
    coord = np.where(mask, un.coordinate_px, np.float32(np.nan))
    # the stated noise widened where the coordinate scatters more than it says (sub-pixel texture,
    # a profile error the correction left): measured, not assumed
    excess = _spatial_noise_factor(coord, mask, sigma_u)
    sigma = np.where(mask, sigma * excess, np.float32(np.nan))
    sub = np.flatnonzero(mask)[::7]  # every 7th valid pixel: the medians and means below to < 1 %
    noise_excess = float(np.median(excess.reshape(-1)[sub])) if sub.size else 1.0
    # the stated phase noise against the sinusoid's limit of the same frames (rms over the mask,
    # as a plate-top rms is taken): above 1.3 the result says so (benchmarks/fringe_independent.py:
    # 3-step captures of a speckled plate under an sRGB curve, 1.33 x the limit, stated 1.41 x)
    sn_s = sine.reshape(-1)[sub] if gain_fine is None else sine.reshape(-1)[sub] / gain_fine.reshape(-1)[sub]
    st_s, sn_s = sigma.reshape(-1)[sub].astype(np.float64), sn_s.astype(np.float64)
    ok_q = np.isfinite(st_s) & np.isfinite(sn_s)
    noise_vs_limit = float(np.sqrt(np.sum(st_s[ok_q] ** 2) / np.sum(sn_s[ok_q] ** 2))) / sine_scale if ok_q.any() \
        else 1.0
    if noise_vs_limit > 1.3:
        why = [f"{stacks[finest].shape[0]}-step finest period"] + ([] if gamma is None else [f"gamma {gamma:g}"])
        if noise_excess > 1.15:
            why.append(f"pixel-to-pixel scatter {noise_excess:.2f} x the residuals' noise")
        warnings.append(f"the stated depth noise is {noise_vs_limit:.2f} x the phase-noise limit sqrt(2/N) sigma_I / B "
                        f"of these frames ({', '.join(why)}): depth_sigma states it; more steps or a finer period get "
                        "nearer the limit")
    # the first ring of valid pixels beside a masked one: the PSF's centroid error there (the texture
    # correction's term, which it does not take from the edge), stated where significant (after the
    # statistics above, which describe the frames' noise and the pixel-to-pixel scatter)
    ring, ring_u = _edge_ring_sigma(coord, mask, sigma * to_u, tex)
    if ring_u is not None:
        sigma = np.where(ring, ring_u / to_u, sigma).astype(np.float32, copy=False)
    prof["noise_mask"] = time.perf_counter() - tic
    return DecodedFringes(coordinate_px=coord, modulation=mod, texture=tex, mask=mask,
                          order_residual=un.order_residual, saturated=sat, discontinuity=disc, method=un.method,
                          recovered=recov & mask, fitted=fitted & mask, mixed=mixed, near_saturated=near_sat,
                          phase_sigma=sigma, gamma=gamma,
                          gamma_estimated=est is not None, gamma_fit=gfit,
                          noise_gl=noise, psf_variance_px2=psf_s2,
                          profile_error_px=profile_px, noise_excess=noise_excess, profile_s=prof,
                          gamma_check=gcheck, noise_vs_limit=noise_vs_limit, warnings=tuple(warnings))


def _fit_saturated(stacks, candidates, phase, mod, sat, clean_good, est, *, gamma, saturation_level, coordinate_range_px,
                   min_modulation, coord, texture, start=None, window_px: int = 31, max_sigma_factor: float = 4.0,
                   kappa: float | None = None, single: bool = False, noise_px=None, info: dict | None = None):
    """Fit the ``candidates`` (partly saturated pixels) with
    :func:`~fusedge.reconstruct.fringe.pixelfit.fit_pixel_coordinates`; in place: their modulation
    (``mod``). Returns (fitted mask, the coordinate map with theirs, their phase-noise map in rad of
    the finest period, a copy of ``texture`` with their mean intensity ``O + G c0``, beyond the
    saturation level) or None when no candidate fits.

    The camera noise is that of the clean pixels (``clean_good``, :func:`_phase_sigma`), or at each
    candidate the map ``noise_px`` (grey levels, (H, W): the residuals' window mean, which follows a
    shot noise) where given. The finest
    period's harmonic attenuation ``exp(-kappa) = B_fine / B_coarsest`` is averaged over a
    ``window_px`` box of clean pixels around each candidate. Fits whose phase noise exceeds
    ``max_sigma_factor`` x the clean pixels' median are left out (a single clean frame near the
    fringe's flat trough adds noise, not coverage). ``kappa``: one attenuation for all candidates,
    or an (H, W) map of a few values, instead
    (:func:`~fusedge.reconstruct.fringe.pixelfit.fit_attenuation`). ``info`` (a dict): gets
    ``chi2_ratio``, the fitted pixels' median chi2 per degree of freedom over its expectation
    under the noise used (the frames' own noise over it, squared; all frames clean).
    """
    from fusedge.reconstruct.fringe.pixelfit import fit_pixel_coordinates, profile_harmonics

    finest = min(stacks)
    pix = np.flatnonzero(candidates)
    if not pix.size or not clean_good.any():
        return None
    sig_clean, noise = _phase_sigma(stacks[finest], phase, mod, clean_good, _legacy_noise(est), step=8,
                                    legacy=True)
    if kappa is None:
        kappa = _attenuation(stacks, mod, clean_good & ~candidates & ~sat, pix, min_modulation, window_px)
    else:
        kappa = np.asarray(kappa, np.float64).reshape(-1)[pix] if np.ndim(kappa) else np.full(pix.size, kappa)
    fit = fit_pixel_coordinates(stacks, pix, gamma=gamma, saturation_level=saturation_level,
                                coordinate_range_px=coordinate_range_px, kappa=kappa,
                                noise_gl=np.full(pix.size, noise if np.isfinite(noise) else 1.0) if noise_px is None
                                else np.nan_to_num(np.broadcast_to(np.asarray(noise_px, np.float64), candidates.shape)
                                                   .reshape(-1)[pix], nan=noise if np.isfinite(noise) else 1.0),
                                start_px=None if start is None else start.reshape(-1)[pix], single=single)
    sig_phase = fit.sigma_px * (2 * np.pi / finest)
    ref = sig_clean[clean_good & np.isfinite(sig_clean)]
    ok = fit.ok & (fit.modulation >= min_modulation)
    if ref.size:
        ok &= sig_phase <= max_sigma_factor * float(np.median(ref[::7]))
    if not ok.any():
        return None
    if info is not None:
        from scipy.special import chdtri  # the chi2 median (scipy.stats costs ~1 s to import)

        m_frames = sum(np.asarray(st).shape[0] for st in stacks.values())
        full = ok & (fit.chi2 > 0) & (np.isfinite(fit.chi2))
        if full.sum() >= 100 and m_frames > 3:
            info["chi2_ratio"] = float(np.median(fit.chi2[full]) / chdtri(m_frames - 3, 0.5))
    sel = pix[ok]
    fitted = np.zeros(candidates.shape, bool)
    fitted.reshape(-1)[sel] = True
    c = coord.copy()
    c.reshape(-1)[sel] = fit.coordinate_px[ok]
    mod.reshape(-1)[sel] = fit.modulation[ok]
    tex = texture.copy()
    tex.reshape(-1)[sel] = fit.offset[ok] + fit.gain[ok] * profile_harmonics(gamma)[0]
    sigma = np.full(candidates.shape, np.nan, np.float32)
    sigma.reshape(-1)[sel] = sig_phase[ok]
    return fitted, c, sigma, tex


def _attenuation(stacks, mod, good, pix, min_modulation, window_px: int = 31) -> np.ndarray:
    """``kappa`` at the flat ``pix``: ``-ln`` of ``B_fine / B_coarsest`` averaged over the ``good``
    pixels of a ``window_px`` box (the finest period's harmonic attenuation; 0 with one period)."""
    finest, coarsest = min(stacks), max(stacks)
    if coarsest == finest:
        return np.zeros(pix.size)
    # on every 4th pixel of every 4th row (the attenuation varies with the fringe's camera period,
    # slowly), the box ``window_px / 4`` of those
    sub = (slice(None, None, 4), slice(None, None, 4))
    wc = wrapped_phase(np.asarray(stacks[coarsest])[(slice(None),) + sub])
    good = good[sub] & (wc.modulation >= min_modulation)
    ratio = np.where(good, mod[sub] / np.maximum(wc.modulation, np.float32(1e-6)), 0).astype(np.float32)
    k = (max(window_px // 4, 3) | 1,) * 2
    w_full = mod.shape[1]
    at = (pix // w_full // 4) * ratio.shape[1] + (pix % w_full) // 4
    num = cv2.boxFilter(ratio, -1, k, normalize=False).reshape(-1)[at]
    den = cv2.boxFilter(good.astype(np.float32), -1, k, normalize=False).reshape(-1)[at]
    glob = float(np.median(ratio[good])) if good.any() else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(den >= 3, num / den, glob)
    return -np.log(np.clip(r, 0.2, 1.0))


def _spatial_noise_factor(coord, valid, sigma_u, window_px: int = 41, min_px: int = 300) -> np.ndarray:
    """How much the coordinate's pixel-to-pixel scatter exceeds its stated noise, per pixel (>= 1).

    The N-step residual gives the camera noise of each frame, but an error that the frames share
    leaves no residual: albedo texture finer than a pixel moves the centroid of what the pixel
    integrates under the fringe (about 1 rad of phase per pixel at 6 px a period), and what is left
    of a fringe-profile error periodic in ``N phi``. The coordinate map shows them: Immerkaer's
    kernel ``K`` (the product of the second differences along x and y, ``[1, -2, 1]`` each way: it
    annihilates every quadratic surface) has, for independent pixel errors, the variance ``sum K^2
    sigma_u^2`` (``K^2`` filtered over ``sigma_u^2``). It is taken on neighbouring pixels and on
    every second pixel (an error the camera PSF spreads over two pixels: the first sees only part
    of it), the larger factor kept. The ratio ``z^2`` of the two, capped at 16 (steps and mixed
    pixels the mask kept), on every second pixel of every second row, averaged over
    ``window_px`` boxes of valid neighbourhoods (at least ``min_px / 4`` of them, else the
    image's mean), gives the factor ``sqrt(mean z^2 / E[min(z^2, 16)])`` that the stated noise is
    multiplied by where the mean exceeds 1 by 3 of its standard errors (1 elsewhere; the
    standard error counts the correlation of neighbouring outputs).

    ``K`` also annihilates every ``f(x) + g(y)``: an error constant along one image axis -- albedo
    stripes, anything indexed by the projector's column (constant along the fringe) -- leaves it no
    output at all (the independent renderer's window scene: its noise-free frames' depth error,
    4.3 um rms, correlates 0.76 with its neighbour along y, -0.06 along x; K reads 1.4 um of it).
    The second differences along x alone and along y alone (``[1, -2, 1]``, variance ``sum k^2
    sigma_u^2`` likewise; they annihilate the surface's linear trend along their axis, and a plate
    top's curvature is far below the noise per pixel) see it; they are taken the same way, at the
    two spacings, and the largest factor of the six kernels is kept. A window's gate of 3 standard
    errors leaves an excess of up to ~10 % in sigma unstated in every window (``n`` ~ 440 outputs);
    over the whole mask (the ratio of the sums ``sum min(num, 16 den) / sum den``, ``n`` the
    effective count ``(sum den)^2 / sum den^2``) the same gate is ~1 %: where a kernel's image-wide
    ratio passes it, the factor is at least its square root everywhere."""
    h, w = valid.shape
    u = np.where(valid, coord, np.float32(0)).astype(np.float32, copy=False)
    var = np.where(valid, sigma_u, np.float32(0)).astype(np.float32, copy=False)
    var *= var
    v8 = valid.astype(np.uint8)
    out = None
    floor = 1.0
    e16 = np.float32(0.99988)  # E[min(z^2, 16)] for a standard normal z
    win = max(window_px // 2, 3) | 1
    one = np.ones(1, np.float32)
    sub = (slice(None, None, 2), slice(None, None, 2))
    # c: how many z^2 one independent sample is worth on the sampled grid (neighbouring kernel
    # outputs share pixels: correlation rho of the outputs, rho^2 of their squares, summed; [1, -2,
    # 1] correlates -2/3 at one tap, 1/6 at two): (1 + 2/36)^2 for K on every second pixel, (1 +
    # 2 (4/9) + 2/36)^2 for K on every second pixel sampled so; the 1-D kernels the first power
    # (rows two apart share no pixel)
    c1, c2 = 1 + 2 / 36, 1 + 2 * 4 / 9 + 2 / 36

    def kernel(ax, d, c):
        """The squared factor map of one kernel (or None) and its image-wide ratio where it passes its gate (else 1)."""
        k = np.asarray([1, -2, 1], np.float32)
        k2 = np.asarray([1, 4, 1], np.float32)
        kx, ky = (k if ax in ("xy", "x") else one), (k if ax in ("xy", "y") else one)
        kx2, ky2 = (k2 if ax in ("xy", "x") else one), (k2 if ax in ("xy", "y") else one)
        ek = np.ones((d if ax != "x" else 1, d if ax != "y" else 1), np.uint8)
        # (along one axis: eroded on the sampled rows or columns only, the same outputs)
        pre = {"x": (slice(None, None, 2), slice(None)), "y": (slice(None), slice(None, None, 2))}.get(ax)
        post = sub if pre is None else ((slice(None), slice(None, None, 2)) if ax == "x"
                                        else (slice(None, None, 2), slice(None)))
        ok = (cv2.erode(v8 if pre is None else v8[pre], ek, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0)[post]
        if d == 5:  # taps at even offsets only: the filter of every second pixel of every second row
            # (the same numbers where ``ok``: the rows and columns it differs on are within 2 px of the border)
            num = cv2.sepFilter2D(u[sub], -1, kx, ky, borderType=cv2.BORDER_REPLICATE)
            den = cv2.sepFilter2D(var[sub], -1, kx2, ky2, borderType=cv2.BORDER_REPLICATE)
        elif ax == "xy":
            num = cv2.sepFilter2D(u, -1, kx, ky, borderType=cv2.BORDER_REPLICATE)[sub]
            den = cv2.sepFilter2D(var, -1, kx2, ky2, borderType=cv2.BORDER_REPLICATE)[sub]
        else:  # along one axis: on the sampled rows (x) or columns (y) only
            num = cv2.sepFilter2D(u[pre], -1, kx, ky, borderType=cv2.BORDER_REPLICATE)[post]
            den = cv2.sepFilter2D(var[pre], -1, kx2, ky2, borderType=cv2.BORDER_REPLICATE)[post]
        ok &= den > 0
        num *= num
        okf = ok.astype(np.float32)
        off = ~ok
        z2 = cv2.divide(num, den)  # (IEEE division: the same numbers as NumPy's; 0 off ``ok``)
        np.minimum(z2, np.float32(16), out=z2)
        np.copyto(z2, np.float32(0), where=off)
        n = cv2.boxFilter(okf, -1, (win, win), normalize=False, borderType=cv2.BORDER_CONSTANT)
        mean = cv2.boxFilter(z2, -1, (win, win), normalize=False, borderType=cv2.BORDER_CONSTANT)
        nt = int(np.count_nonzero(ok))
        small = max(min_px // 4, 1)
        if nt < small:
            return None, 1.0  # (factor 1 from this kernel)
        glob = float(z2[ok].mean()) / e16
        # kept where significant: above 1 by 3 of its standard errors (sqrt(2 c / n) for a mean of
        # n z^2); a window with fewer than ``small`` outputs takes the image's mean and its gate
        np.maximum(n, np.float32(1), out=n)
        few = n < small
        mean /= n
        mean /= e16
        gate = np.float32(2 * c) / n
        np.sqrt(gate, out=gate)
        gate *= np.float32(3)
        gate += np.float32(1)
        if few.any():
            np.putmask(mean, few, np.float32(glob))
            np.putmask(gate, few, np.float32(1) + np.float32(3) * np.float32(np.sqrt(2.0 * c / nt)))
        np.putmask(mean, mean <= gate, np.float32(1))
        # the image-wide ratio (weighted by the stated variance), its gate
        np.minimum(num, np.float32(16) * den, out=num)
        np.copyto(num, np.float32(0), where=off)
        np.copyto(den, np.float32(0), where=off)
        sd = float(np.sum(den, dtype=np.float64))
        ratio = float(np.sum(num, dtype=np.float64)) / sd / e16
        n_eff = sd * sd / cv2.norm(den, cv2.NORM_L2SQR)
        return mean, (ratio if ratio > 1 + 3 * np.sqrt(2 * c / n_eff) else 1.0)

    # the product kernels and the 1-D ones on two threads (OpenCV and NumPy release the GIL); the
    # largest squared factor kept (the same in any order)
    with ThreadPoolExecutor(max_workers=2) as ex:
        res = list(ex.map(lambda a: kernel(*a), (("xy", 3, c1 * c1), ("x", 3, c1), ("xy", 5, c2 * c2), ("y", 3, c1),
                                                  ("x", 5, c2), ("y", 5, c2))))
    for f2, r in res:
        if f2 is not None:
            out = f2 if out is None else np.maximum(out, f2, out=out)
        floor = max(floor, r)
    if out is None:
        return np.ones((h, w), np.float32)
    np.sqrt(out, out=out)
    if floor > 1:
        np.maximum(out, np.float32(np.sqrt(floor)), out=out)
    return cv2.resize(out, (w, h), interpolation=cv2.INTER_NEAREST) if out.shape != (h, w) else out


def _edge_ring_sigma(coord, valid, sigma_u, mean, min_n: int = 100, min_t: float = 3.0):
    """The first ring of ``valid`` pixels (a masked 8-neighbour) and their stated noise (projector px)
    widened by the PSF's centroid error there; (ring, None) where that error is not significant.

    The PSF integrates a pixel's neighbours: with a fringe gradient ``grad u`` and a mean image ``A``
    the pixel reads its coordinate moved by ``s2 grad u . grad A / A`` (``s2`` the PSF's variance,
    px^2; :func:`~fusedge.reconstruct.fringe.phase.systematic_coordinate_error`'s texture term).
    Beside a masked pixel -- a shadow, a hole, the plate's edge, a lit window's edge -- ``grad A / A``
    is large, but the texture correction takes neither its fit nor its map from there (its
    derivatives need the 5 x 5 and 3 x 3 neighbourhoods), and on a plain albedo the term is not
    significant anywhere else (the independent renderer's noise-free frames: the first ring's error
    5.7-34.8 um rms against 0.8-3.1 um inside, correlated +0.63..+0.91 with that regressor). Each
    ring pixel's coordinate is compared with the straight line through the next four pixels inward
    along x or y (off the ring), ``r = u0 - (u1 + u2 / 2 - u4 / 2)`` (variance ``var = s0^2 + s1^2 +
    (s2^2 + s4^2) / 4`` for independent errors of the stated ``s``), and ``r`` regressed on ``R =
    grad u . grad A / A`` at the ring pixel (weights ``1 / var``; ``grad u`` from the valid
    neighbours, beside the masked one from the next two inward; lines beyond 6 sqrt(var) left out): where the
    slope ``beta`` is significant (``t > min_t``, ``min_n`` lines at least) the ring's stated noise
    becomes ``sqrt(s^2 + (beta R)^2)`` (stated, not corrected: depth and masks stay)."""
    inner = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0) > 0
    ring = valid & ~inner
    idx = np.flatnonzero(ring)
    if idx.size < min_n:
        return ring, None
    h, w = valid.shape
    r, c = np.divmod(idx, w)
    u = coord.reshape(-1)
    s = sigma_u.reshape(-1)
    a = np.asarray(mean, np.float32).reshape(-1)
    v = valid.reshape(-1)
    inn = inner.reshape(-1)
    # R at the ring pixels: grad u from the valid neighbours (central; else the next two inward,
    # not the ring pixel's own coordinate, which carries the error), grad A central
    grads = []
    for st, pos, n in ((1, c, w), (w, r, h)):
        lo_ok, hi_ok = pos > 0, pos < n - 1
        lo = np.where(lo_ok, idx - st, idx)
        hi = np.where(hi_ok, idx + st, idx)
        lo2 = np.where(pos > 1, idx - 2 * st, idx)
        hi2 = np.where(pos < n - 2, idx + 2 * st, idx)
        vl, vh = v[lo] & lo_ok, v[hi] & hi_ok
        vl2, vh2 = vl & v[lo2] & (pos > 1), vh & v[hi2] & (pos < n - 2)
        du = np.where(vl & vh, 0.5 * (u[hi].astype(np.float64) - u[lo]),
                      np.where(vh2, u[hi2].astype(np.float64) - u[hi],
                               np.where(vl2, u[lo].astype(np.float64) - u[lo2], 0.0)))
        da = np.where(lo_ok & hi_ok, 0.5 * (a[hi].astype(np.float64) - a[lo]), 0.0)
        grads.append(du * da)
    big_r = (grads[0] + grads[1]) / np.maximum(a[idx].astype(np.float64), 1.0)
    xs, ys, ws = [], [], []
    for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        r4, c4 = r + 4 * dr, c + 4 * dc
        inb = np.flatnonzero((r4 >= 0) & (r4 < h) & (c4 >= 0) & (c4 < w))
        i0 = idx[inb]
        st = dr * w + dc
        ok = inn[i0 + st] & inn[i0 + 2 * st] & inn[i0 + 3 * st] & inn[i0 + 4 * st]
        inb, i0 = inb[ok], i0[ok]
        res = u[i0].astype(np.float64) - (u[i0 + st] + 0.5 * u[i0 + 2 * st].astype(np.float64) - 0.5 * u[i0 + 4 * st])
        var = (s[i0].astype(np.float64) ** 2 + s[i0 + st].astype(np.float64) ** 2
               + 0.25 * (s[i0 + 2 * st].astype(np.float64) ** 2 + s[i0 + 4 * st].astype(np.float64) ** 2))
        xs.append(big_r[inb])
        ys.append(res)
        ws.append(var)
    x, y, var = np.concatenate(xs), np.concatenate(ys), np.concatenate(ws)
    keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(var) & (var > 0)
    keep[keep] = y[keep] ** 2 < 36.0 * var[keep]
    if int(keep.sum()) < min_n:
        return ring, None
    x, y, iv = x[keep], y[keep], 1.0 / var[keep]
    sxx = float(np.sum(x * x * iv))
    if not sxx > 0:
        return ring, None
    beta = float(np.sum(x * y * iv)) / sxx
    # (the slope's standard error from the residuals' own scatter, not the stated noise alone)
    chi2 = float(np.sum((y - beta * x) ** 2 * iv)) / max(x.size - 1, 1)
    if abs(beta) * np.sqrt(sxx / max(chi2, 1.0)) <= min_t:
        return ring, None
    out = sigma_u.copy()
    out.reshape(-1)[idx] = np.sqrt(s[idx].astype(np.float64) ** 2 + (beta * big_r) ** 2).astype(np.float32)
    return ring, out


def _mixed(coord, valid, sigma_u, factor: float, edge_px: int) -> np.ndarray:
    """Pixels whose coordinate bends more than ``factor`` x its noise allows (second difference
    along x or y beyond ``factor sqrt(6) sigma_u``), and their ``edge_px`` neighbours: mixed pixels
    at a hole's rim or a wall, whose blur footprint takes in a sliver of a surface at another depth
    but whose coordinate jump is too small for the jump test."""
    c = np.where(valid, coord, np.float32(np.nan))
    d2 = np.zeros(c.shape, np.float32)
    d2[:, 1:-1] = np.abs(c[:, 2:] - 2 * c[:, 1:-1] + c[:, :-2])
    d2[1:-1] = np.maximum(d2[1:-1], np.abs(c[2:] - 2 * c[1:-1] + c[:-2]))
    # NaN (masked, or no noise estimate) compares False: no test there
    bad = d2 > np.float32(factor * np.sqrt(6.0)) * sigma_u
    k = 2 * edge_px + 1
    bad = cv2.dilate(bad.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    return bad & valid


def _estimate_gamma_joint(stacks: dict, *, saturation_level, min_modulation, coordinate_range_px, method,
                         max_order_residual, n_sample: int = 4000, blocks: tuple = (4, 2), rounds: int = 3):
    """The gamma of an all-3-step capture by :func:`~fusedge.reconstruct.fringe.pixelfit.fit_gamma`
    on about ``n_sample`` pixels: every frame of every period below the saturation level, the
    finest period's modulation >= 2 x ``min_modulation``, 2 px or more from any pixel that is not
    (shadows, steps, specular spots), spread evenly over the image; their spatial blocks a
    ``blocks`` (columns, rows) grid. The sample is decoded per trial gamma (gamma table, temporal
    unwrapping)."""
    from fusedge.reconstruct.fringe.pixelfit import fit_gamma

    finest = min(stacks)
    first = next(iter(stacks.values()))
    h, w = first.shape[1:]
    ok = wrapped_phase(stacks[finest]).modulation >= 2 * min_modulation
    if saturation_level is not None:
        for st in stacks.values():
            ok &= np.max(st, axis=0) < saturation_level
    ok = cv2.erode(ok.astype(np.uint8), np.ones((5, 5), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    pix = np.flatnonzero(ok)
    pix = pix[:: max(pix.size // n_sample, 1)]
    cols = {p: np.asarray(st).reshape(st.shape[0], -1)[:, pix][:, None, :] for p, st in stacks.items()}

    def start(g):
        ph = {p: wrapped_phase(c, gamma=None if abs(g - 1.0) < 1e-9 else g, modulation=False).phase
              for p, c in cols.items()}
        un = temporal_unwrap(ph, coordinate_range_px=coordinate_range_px, method=method)
        return np.where(un.order_residual <= max_order_residual, un.coordinate_px, np.nan).reshape(-1)

    lab = (pix % w) * blocks[0] // w + blocks[0] * ((pix // w) * blocks[1] // h)
    return fit_gamma(stacks, pix, start, saturation_level=saturation_level, coordinate_range_px=coordinate_range_px,
                     blocks=lab, rounds=rounds)


# N = 4: the box (on the every-2nd-pixel grid the noise is estimated on) over which the fringe's
# 2nd harmonic is fitted before its residual is taken for noise (phase.fringe_harmonics): a depth-
# dependent projector defocus varies b2 / b1 over the image
HARMONIC_WINDOW_PX = 31


def _harmonic_gamma_rounds(stack, wp, mask, *, stop_linear: bool, last_labels=None, with_gain: bool = False, **kw):
    """The gamma of an N >= 4 period from its 2nd harmonic (:func:`fringe_harmonics` with ``kw``,
    no noise map), three rounds: the gamma error of the raw phase ``wp.phase`` biases cos 2 phi (2.6
    reads as 2.43), so each round re-fits on the phase compensated with the previous estimate
    (converges in two steps: 2.6 -> 2.597 -> 2.600); ``last_labels`` go to the last round's fit.
    Returns (gamma, the last round's FringeHarmonics, the phase it was fitted on, why it stopped:
    None after three rounds, "ratio" for a 2nd harmonic that fits no gamma, "linear" within
    ``LINEAR_GAMMA_WITHIN`` of 1 with ``stop_linear``); ``with_gain``: and, last, the compensation's
    slope on that phase (:func:`compensate_gamma`'s gain; None for the raw phase)."""
    n = stack.shape[0]
    phase, gain = wp.phase, None
    for it in range(3):
        h = fringe_harmonics(stack, phase, wp.modulation, mask, noise=False,
                             **({"labels": last_labels} if it == 2 and last_labels is not None else {}), **kw)
        r = h.second_harmonic_ratio
        if r is None or not -0.4 < r < 0.9:
            return (None, h, phase, "ratio") + ((gain,) if with_gain else ())
        g = gamma_from_harmonic_ratio(r)
        if stop_linear and linear_or_rounded(g, 3) is None:
            return (g, h, phase, "linear") + ((gain,) if with_gain else ())
        if it < 2:
            if abs(g - 1.0) <= 1e-6:
                phase, gain = wp.phase, None
            elif with_gain:
                phase, gain = compensate_gamma(wp.phase, gamma=g, steps=n, with_gain=True)
            else:
                phase = compensate_gamma(wp.phase, gamma=g, steps=n)
    return (g, h, phase, None) + ((gain,) if with_gain else ())


def _estimate_gamma(stacks: dict, *, saturation_level, min_modulation) -> tuple:
    """Projector gamma from the 2nd harmonic of the coarsest period with N >= 4 (the least blurred by
    the camera PSF or projector defocus); None (linear) within 0.02 of 1 or when no period has
    N >= 4. Also returns that period's camera-noise map (or None), on the phase of the last round, and
    a function that returns the same with the ``legacy`` noise model (:func:`fringe_harmonics`: for
    the pixel fits; computed when first asked for); see :func:`_legacy_noise`."""
    usable = [p for p, st in stacks.items() if st.shape[0] >= 4]
    if not usable:
        return None, None, None
    p = max(usable)
    w = wrapped_phase(stacks[p], saturation_level=saturation_level)
    m = (w.modulation >= min_modulation) & ~w.saturated & ~w.recovered
    kw = dict(step=2, window_px=5, harmonic_window_px=HARMONIC_WINDOW_PX)
    g, _, phase, why, gain = _harmonic_gamma_rounds(stacks[p], w, m, stop_linear=True, with_gain=True, **kw)
    noise = fringe_harmonics(stacks[p], phase, w.modulation, m, gain=gain, **kw).noise_gl

    @functools.cache
    def legacy():  # only where pixels are fitted (its cost: a 2nd noise map)
        return fringe_harmonics(stacks[p], phase, w.modulation, m, legacy=True, **kw).noise_gl

    return (None if why is not None else round(g, 3)), noise, legacy


def _legacy_noise(est):
    """The ``legacy`` camera-noise map of :func:`_estimate_gamma`'s result ``est`` (or None)."""
    return None if est is None or est[2] is None else est[2]()


GAMMA_TOLERANCE_FLOOR = 0.03  # GammaCheck.tolerance: 3 standard errors + this


def _gamma_tolerance(std: float) -> float:
    """GammaCheck.tolerance of an estimate of standard error ``std``: 3 of them + the floor (inf
    when the error is not finite)."""
    return 3.0 * std + GAMMA_TOLERANCE_FLOOR if np.isfinite(std) else float("inf")
CHECK_SAMPLE = 2000  # check_gamma's quick joint fit (3-step captures): its pixels (the estimate's: 4000)


def _harmonic_gamma(stack, *, saturation_level, min_modulation, blocks: tuple = (4, 2),
                    max_px: int = 40000, min_block_px: int = 200) -> tuple[float | None, float, str | None]:
    """The gamma of one N >= 4 period from its 2nd harmonic (as :func:`_estimate_gamma`, on every
    ``step``-th pixel of every ``step``-th row, ``max_px`` pixels or fewer) and its standard error
    from the spread of the estimates of ``blocks`` (columns, rows) spatial blocks (the texture, the
    blur and the noise vary over the image; the pixels' own noise alone gives a far smaller
    error). Where fewer than 3 blocks hold ``min_block_px`` well-modulated pixels (a part in a
    corner of the image, patterns masked to the part), the blocks are instead strips of the
    well-modulated pixels across the fringes (in row order for fringes along the columns), of
    ``min_block_px`` or more each, 8 at most. Returns
    (gamma, its standard error, reason when not determined); 1.0 for linear."""
    n, h, w = stack.shape
    step = max(1, int(round(np.sqrt(h * w / max_px))))
    st = stack[:, ::step, ::step]
    wp = wrapped_phase(st, saturation_level=saturation_level)
    m = (wp.modulation >= min_modulation) & ~wp.saturated & ~wp.recovered
    hs, ws = m.shape
    rows = np.minimum(np.arange(hs) * blocks[1] // hs, blocks[1] - 1)
    cols = np.minimum(np.arange(ws) * blocks[0] // ws, blocks[0] - 1)
    labels = rows[:, None] * blocks[0] + cols[None, :]
    n_blocks = blocks[0] * blocks[1]
    if np.sum(np.bincount(labels[m], minlength=n_blocks) >= min_block_px) < 3:
        # the strips across the fringes (each spans the window's range of phase: along the fringes
        # a strip would see one phase only and fit nothing): in row order when the phase changes
        # more along the rows
        gx = np.abs(wrap(np.diff(wp.phase, axis=1)))[m[:, 1:] & m[:, :-1]]
        gy = np.abs(wrap(np.diff(wp.phase, axis=0)))[m[1:] & m[:-1]]
        across_rows = gx.size == 0 or gy.size == 0 or float(np.mean(gx)) >= float(np.mean(gy))
        mo = m if across_rows else m.T
        idx = np.flatnonzero(mo)
        n_blocks = int(min(8, idx.size // min_block_px))
        if n_blocks >= 3:
            lab = np.zeros(mo.shape, np.intp)
            lab.reshape(-1)[idx] = np.arange(idx.size) * n_blocks // idx.size
            labels = lab if across_rows else lab.T
    counts = np.bincount(labels[m], minlength=n_blocks)
    g, h_, _, why = _harmonic_gamma_rounds(st, wp, m, stop_linear=False, last_labels=labels, window_px=5)
    if why is not None:
        return None, float("inf"), "the 2nd harmonic of the fringes fits no projector gamma"
    vals = [gamma_from_harmonic_ratio(rb) for rb, c in zip(h_.block_ratios, counts)
            if c >= min_block_px and np.isfinite(rb) and -0.4 < rb < 0.9]
    if len(vals) < 3:
        return g, float("inf"), (f"too few well-modulated pixels to tell its spread ({int(m.sum())} on every "
                                 f"{step}-th pixel of every {step}-th row: 3 parts of {min_block_px} needed)"
                                 if n_blocks < 3 else
                                 f"too few well-modulated parts of the image ({len(vals)} of {n_blocks})")
    return g, float(np.std(vals, ddof=1) / np.sqrt(len(vals))), None


def check_gamma(stacks: dict, given: float, *, saturation_level, min_modulation, coordinate_range_px, method,
                max_order_residual, max_std: float = 0.05) -> GammaCheck:
    """The calibration's gamma ``given`` checked against the captures' own.

    The estimate: the 2nd harmonic of the coarsest period with N >= 4 (:func:`_harmonic_gamma`),
    or, all periods with N = 3, the joint fit of all periods' frames
    (:func:`~fusedge.reconstruct.fringe.pixelfit.fit_gamma`, the chi2 of the frames against the
    fringe profile of each trial gamma: the evidence of the N-step model's residual at each pixel).
    They disagree when the difference exceeds 3 standard errors + ``GAMMA_TOLERANCE_FLOOR``; then
    the captures' gamma is used (and the result warns). Not determined (one 3-step period, too few
    clean pixels, a standard error above ``max_std``): the given gamma is kept, the reason
    recorded, and the result warns that the gamma is unverified (:attr:`GammaCheck.warning`). A wrong given gamma costs 3-step captures up to 1.7 x the phase-noise limit
    (benchmarks/fringe_independent.py: a measured-looking LUT of gamma ~1.9 decoded as 2.2), 4-step
    ones a 4 phi ripple of ~0.03 rad between 1 and 2.2.
    """
    given = float(given)
    usable = [p for p, st in stacks.items() if np.asarray(st).shape[0] >= 4]
    fit = None
    if usable:
        p = max(usable)
        n = np.asarray(stacks[p]).shape[0]
        est, std, reason = _harmonic_gamma(np.asarray(stacks[p]), saturation_level=saturation_level,
                                           min_modulation=min_modulation)
        source = f"2nd harmonic of the {p:g} px period's {n} frames"
    else:
        jkw = dict(saturation_level=saturation_level, min_modulation=min_modulation,
                   coordinate_range_px=coordinate_range_px, method=method, max_order_residual=max_order_residual)
        # first a quick fit (CHECK_SAMPLE pixels, two rounds: 0.55 x the CPU); where it agrees with the
        # given gamma within half its tolerance that decides it (the full fit moved the estimate by
        # <= 0.005 on 6 captures, the tolerance is >= 0.03), else the full one decides
        q = _estimate_gamma_joint(stacks, n_sample=CHECK_SAMPLE, rounds=2, **jkw)
        q_tol = _gamma_tolerance(float(q.std))
        if q.reason is None and q.std <= max_std and abs(q.value - given) <= 0.5 * q_tol:
            return GammaCheck(given=given, estimate=float(q.value), std=float(q.std), tolerance=q_tol,
                              source=f"joint fit of the 3-step periods' frames (quick: {CHECK_SAMPLE} px, 2 rounds)",
                              used="given", gamma=given)
        fit = _estimate_gamma_joint(stacks, **jkw)
        est, std, reason = (None if not np.isfinite(fit.value) else float(fit.value)), float(fit.std), fit.reason
        source = "joint fit of the 3-step periods' frames"
    if reason is None and not std <= max_std:
        reason = f"standard error {std:.3f} above {max_std:g}"
    tol = _gamma_tolerance(std)
    keep = GammaCheck(given=given, estimate=est, std=std, tolerance=tol, source=source, used="given",
                      gamma=given, reason=reason)
    if reason is not None or est is None or abs(est - given) <= tol:
        return keep
    g = linear_or_rounded(est, 4 if fit is not None else 3)
    return dataclasses.replace(keep, used="captures", gamma=g, fit=fit)


def _phase_sigma(stack, phase, modulation, mask, other_noise=None, *, saturation_level=None,
                 keep=None, gain=None, step: int = 2, return_noise: bool = False, legacy: bool = False) -> tuple:
    """Per-pixel phase noise ``sqrt(2/K) sigma_I / B`` of one period and the median camera noise.

    ``sigma_I`` comes from the residual of the N-step fit (:func:`fringe_harmonics`) over ``mask``,
    pooled with ``other_noise`` (another period's estimate of the same camera noise); with N = 3 or
    5 (no residual) from Immerkaer's fast noise estimate on the first frame (one number). ``K`` is
    the number of frames the pixel's phase was fitted to: N, or its unsaturated frames where some
    reached ``saturation_level``. ``gain`` (the gamma compensation's ``d phase / d measured``,
    :attr:`~fusedge.reconstruct.fringe.phase.WrappedPhase.noise_gain`) scales it per pixel. The map
    covers ``keep`` (default ``mask``), NaN elsewhere. ``step``: the residual is computed on every
    step-th pixel of every step-th row. ``return_noise``: also the camera noise ``sigma_I`` itself
    (an (H, W) map, or one number). ``legacy``: the residuals' noise model before session 14
    (:func:`fringe_harmonics`), for the pixel fits' weights and selection.
    """
    n = stack.shape[0]
    keep = mask if keep is None else keep
    noise = fringe_harmonics(stack, phase, modulation, mask, step=step, window_px=5,
                             harmonic_window_px=HARMONIC_WINDOW_PX, gain=gain, legacy=legacy).noise_gl
    if noise is not None and other_noise is not None:
        noise = np.sqrt(0.5 * (noise ** 2 + other_noise ** 2))
    elif noise is None:
        noise = other_noise
    if noise is None:
        # Immerkaer, CVIU 64(2) 1996: the mask [[1,-2,1],[-2,4,-2],[1,-2,1]] cancels planes (and
        # nearly cancels fringes a few pixels wide), noise sigma = sqrt(pi/2) mean|response| / 6
        f = stack[0].astype(np.float32)
        k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
        resp = cv2.filter2D(f, -1, k)[1:-1, 1:-1]
        noise = np.float32(np.sqrt(np.pi / 2) * np.mean(np.abs(resp[mask[1:-1, 1:-1]])) / 6.0) if mask.any() \
            else np.float32(np.nan)
    # quantised frames carry at least their rounding: a noise-free fringe's N = 4 residual (the
    # Nyquist bin, I0 - I1 + I2 - I3) can cancel it (exactly at a whole or half-step offset A:
    # round(A + x) + round(A - x) = 2 A) and state a noise of 0, while the phase sees the opposite
    # frames' roundings (twice, in that worst case)
    q = _rounding_noise(stack)
    if q:
        noise = np.maximum(noise, np.float32(q))
    med = float(np.median(noise[mask][::7])) if np.ndim(noise) and mask.any() else float(noise)
    if saturation_level is None:
        k = np.float32(n)
    else:  # the unsaturated frames per pixel, counted where some frame saturated (one maximum finds them)
        k = np.full(stack.shape[1:], np.float32(n))
        hit = np.flatnonzero(np.max(stack, axis=0) >= saturation_level)
        k.reshape(-1)[hit] = np.maximum((stack.reshape(n, -1)[:, hit] < saturation_level).sum(axis=0), 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = (np.sqrt(np.float32(2.0) / k) * noise / modulation).astype(np.float32, copy=False)
    if gain is not None:
        sigma *= gain
    if return_noise:
        return np.where(keep, sigma, np.float32(np.nan)), med, noise
    return np.where(keep, sigma, np.float32(np.nan)), med


def _rounding_noise(stack) -> float:
    """The least camera noise (grey levels) that quantised frames carry (on a sample of every 8th
    pixel of the first frame; else 0): their rounding to the quantisation step ``q`` (the greatest
    common divisor of the sample's differences, where it holds at least 16 distinct values, else
    1: 1 for 8-bit data, 257 for 8-bit data scaled to a 16-bit container, 16 for 12-bit data
    shifted left by 4), ``q / sqrt(12)``, and with an even N
    ``q / sqrt(6)``: the worst case, where frames ``k`` and ``k + N / 2`` of a noise-free fringe are
    rounded by exactly opposite amounts (a whole or half-integer offset), whose difference (what
    the phase reads) has twice the variance of independent roundings; at other offsets the phase
    reads down to half that (an even N's floor is then conservative by up to 2 x in sigma). Above
    ~0.5 q of noise the roundings are dithered (independent, in the residual) and this floor does
    not bind."""
    q = _quantisation_step(stack[0])
    return q / float(np.sqrt(6.0 if len(stack) % 2 == 0 else 12.0)) if q else 0.0


def _quantisation_step(frame) -> float:
    """The step ``q`` a frame's grey levels are quantised to, read on every 8th pixel: the greatest
    common divisor of the sample's sorted distinct values' differences where it holds at least 16 of
    them (else 1: with fewer a common divisor may be chance); 0 for non-integer (float) data."""
    s = np.asarray(frame[::8, ::8], np.float32)
    s = s[np.isfinite(s)]
    if not s.size or not np.array_equal(s, np.round(s)):
        return 0.0
    v = np.unique(s)
    return float(np.gcd.reduce(np.diff(v).astype(np.int64))) if v.size >= 16 else 1.0


def _read_frame(path: Path) -> np.ndarray:
    from fusedge.io.images import read_image

    if not path.exists():
        raise InputError("fringe frame not found", path)
    img = read_image(path)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        raise InputError(f"unsupported pixel type {img.dtype}", path)
    # a NaN or inf frame value has no phase, and the noise estimates' tests read it as no noise
    if img.dtype == np.float32 and not np.isfinite(img).all():
        raise InputError("frame holds non-finite values (NaN or inf)", path)
    return img


def file_levels(dtype, frame=None) -> tuple[float | None, float]:
    """Of frames read from files of ``dtype``: (their saturation level, the factor that takes a grey
    level of the 8-bit scale -- the command's ``--min-modulation``, the API's ``min_modulation`` for
    frames it reads -- to theirs): uint8 (255, 1), uint16 (65535, 257), float32 (None, 1). The one
    rule of :func:`load_stacks`, :func:`load_relative_frames`, the jobs and the API. With ``frame`` (one
    of the frames), a 16-bit file's level is the largest multiple of its quantisation step
    (:func:`_quantisation_step`) on the grid of the frame's values: 65520 for 12-bit data shifted left
    by 4 (a camera's Mono12 in a 16-bit file), whose saturated pixels never reach 65535; 65535 for
    16-bit data and for 8-bit data scaled by 257."""
    dt = np.dtype(dtype)
    level = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(dt)
    if frame is not None and dt == np.uint16:
        q = int(_quantisation_step(frame)) or 1
        level = float(65535 - (65535 - int(frame.min())) % q)  # (the grid of q-steps the values sit on)
    return level, (257.0 if dt.itemsize == 2 else 1.0)


def load_stacks(frames_dir, frames: tuple[FrameSpec, ...], *, image_size=None) -> tuple[dict, float | None]:
    """Read the frames of a calibration into ``{period: (N, H, W)}``; returns (stacks, saturation level)."""
    d = Path(frames_dir)
    if not d.is_dir():
        raise InputError("frames folder not found", d)
    groups: dict[float, list] = {}
    for f in frames:
        groups.setdefault(f.period_px, []).append(f)
    # PNG/TIFF decoding releases the GIL: read the frames in parallel
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=4) as ex:
        decoded = dict(zip([f.file for f in frames], ex.map(lambda f: _read_frame(d / f.file), frames)))
    stacks, dtype = {}, None
    for p, fs in groups.items():
        imgs = []
        for f in sorted(fs, key=lambda f: f.shift_index):
            img = decoded[f.file]
            if image_size is not None and (img.shape[1], img.shape[0]) != tuple(image_size):
                raise InputError(f"frame is {img.shape[1]} x {img.shape[0]}, the calibration's camera is "
                                 f"{image_size[0]} x {image_size[1]}", d / f.file)
            if dtype is not None and img.dtype != dtype:
                raise InputError(f"frame is {img.dtype}, the others are {dtype}", d / f.file)
            dtype = img.dtype
            imgs.append(img)
        stacks[p] = np.stack(imgs)
    return stacks, file_levels(dtype, next(iter(stacks.values()))[0])[0]


def load_relative_frames(frames_dir, pattern: str) -> tuple[np.ndarray, float | None, list[str]]:
    """The files of ``frames_dir`` matching ``pattern``, sorted by name, as one (N, H, W) stack:
    shifts ``2 pi k / N`` of one period. Returns (stack, saturation level, file names)."""
    d = Path(frames_dir)
    if not d.is_dir():
        raise InputError("frames folder not found", d)
    files = sorted(p for p in d.glob(pattern) if p.is_file())
    if len(files) < 3:
        raise InputError(f"--frames {pattern!r} matches {len(files)} file(s); phase shifting needs N >= 3 "
                         f"frames of one period", d)
    imgs = [_read_frame(p) for p in files]
    for p, img in zip(files, imgs):
        if img.shape != imgs[0].shape or img.dtype != imgs[0].dtype:
            raise InputError(f"frame is {img.shape[1]} x {img.shape[0]} {img.dtype}, {files[0].name} is "
                             f"{imgs[0].shape[1]} x {imgs[0].shape[0]} {imgs[0].dtype}", p)
    return np.stack(imgs), file_levels(imgs[0].dtype, imgs[0])[0], [p.name for p in files]


@one_blas_thread
def reconstruct_fringe(stacks: dict, calib: FringeCalibration, *, reference_stacks: dict | None = None,
                       saturation_level: float | None = None, min_modulation: float = 6.0,
                       max_order_residual: float = 0.25, method: str = "auto", edge_px: int = 1,
                       texture_correction: bool = True, joint_fit: bool = False) -> FringeReconstruction:
    """Frame stacks -> camera-frame points and depth (see :func:`decode_fringes` for the options).

    ``calib.kind == "reference_plane"`` needs ``reference_stacks`` (the reference plane's frames).
    Raises NothingFoundError when no pixel survives the quality mask.
    """
    periods = sorted(stacks)
    if method == "auto" and len(periods) == 1 and periods[0] < calib.coordinate_range_px:
        raise NothingFoundError(
            f"one fringe period ({periods[0]:g} px) shorter than the projector's {calib.coordinate_range_px} px "
            f"fixes the projector coordinate only up to whole periods, so no metric depth: a metric cloud needs "
            f"absolute phase, i.e. frames of a period >= {calib.coordinate_range_px} px or of a second period "
            f"(heterodyne). --unwrap spatial gives a relative phase and height map of this capture")
    t0 = time.perf_counter()
    kw = dict(coordinate_range_px=calib.coordinate_range_px, gamma=calib.gamma, saturation_level=saturation_level,
              min_modulation=min_modulation, max_order_residual=max_order_residual, method=method)
    dec = decode_fringes(stacks, edge_px=edge_px, texture_correction=texture_correction, joint_fit=joint_fit, **kw)
    t1 = time.perf_counter()
    h, w = dec.mask.shape
    rays = camera_ray_grid(calib.camera)
    if calib.kind == "triangulation":
        def depth_at(coord, sl=(slice(None), slice(None))):
            return triangulate_fast(rays[0][sl], rays[1][sl], coord, projector=calib.projector, axis=calib.axis)

        depth = depth_at(dec.coordinate_px)
    else:
        if reference_stacks is None:
            raise InputError("the reference_plane calibration needs the reference frames")
        # the reference plane decoded with the object's gamma (checked on the object's frames): a
        # gamma of its own would leave a phase error that the difference does not cancel. The
        # object's None is "linear" (given, estimated or checked so), 1.0 here: None would have the
        # reference estimate its own (and a 3-step reference could refuse)
        ref = decode_fringes(reference_stacks, edge_px=0, **{**kw, "gamma": 1.0 if dec.gamma is None else dec.gamma},
                             gamma_check=False)
        m = calib.reference

        def depth_at(coord, sl=(slice(None), slice(None))):
            return depth_from_reference(coord, ref.coordinate_px[sl], distance_mm=m.distance_mm,
                                        baseline_mm=m.baseline_mm,
                                        projector_px_per_mm=m.projector_px_per_mm).astype(np.float32)

        depth = depth_at(dec.coordinate_px)
    t_tri = time.perf_counter()
    sigma_mm = _depth_sigma(depth, dec, min(periods), depth_at)
    t2 = time.perf_counter()
    good = np.isfinite(depth)
    n = int(good.sum())
    if n == 0:
        raise NothingFoundError("no pixel has usable fringes (all masked: low modulation, saturation or "
                                "inconsistent phase)")
    stats = {"n_points": n, "valid_fraction": n / (h * w), "n_saturated": int(dec.saturated.sum()),
             "n_recovered": int(dec.recovered.sum()),
             "n_discontinuity": int(dec.discontinuity.sum()), "unwrap_method": dec.method,
             "gamma": dec.gamma, "gamma_estimated": dec.gamma_estimated,
             **({} if dec.gamma_fit is None else {"gamma_fitted": dec.gamma_fit.value, "gamma_std": dec.gamma_fit.std}),
             "noise_gl": dec.noise_gl,
             "psf_variance_px2": dec.psf_variance_px2,
             "profile_error_px": dec.profile_error_px,
             "depth_sigma_median_mm": float(np.nanmedian(sigma_mm[good][::7])) if n else float("nan"),
             # (only when there is one: the result files of other captures keep their keys)
             **({} if dec.gamma_check is None else {"gamma_check": dec.gamma_check.to_dict()}),
             **({"noise_excess": dec.noise_excess} if dec.noise_excess > 1.15 else {}),
             "phase_noise_vs_limit": dec.noise_vs_limit,
             "decode_s": t1 - t0, "geometry_s": t2 - t1,
             "profile_s": {**dec.profile_s, "triangulation": t_tri - t1, "depth_sigma": t2 - t_tri}}
    warnings = list(dec.warnings)
    if dec.noise_excess > 1.15:
        warnings.append(f"the depth scatters {dec.noise_excess:.2f} x (median) the noise the frames' residuals predict "
                        "(albedo texture finer than a pixel, or a fringe-profile error the frames share): depth_sigma "
                        "includes it")
    if warnings:  # (only when there is one: the result files of other captures keep their keys)
        stats["warnings"] = warnings
    return FringeReconstruction(depth_mm=depth, rays=rays, decoded=dec, stats=stats, depth_sigma_mm=sigma_mm)


def _depth_sigma(depth, dec: DecodedFringes, period_px: float, depth_at, step: int = 4):
    """Depth noise per pixel: phase noise -> projector coordinate (``period / 2 pi``) -> depth
    (``|dZ/du_p|`` by a finite difference of the geometry, ``depth_at(coordinate, slices)``, on every
    ``step``-th pixel -- it varies slowly -- bilinearly resized to the image)."""
    sl = (slice(None, None, step), slice(None, None, step))
    d2 = depth_at(dec.coordinate_px[sl] + np.float32(0.5), sl)
    dzdu = np.abs(d2 - depth[sl]) * np.float32(2.0)
    ok = np.isfinite(dzdu)
    if not ok.any():
        return np.full(depth.shape, np.nan, np.float32)
    dzdu = np.where(ok, dzdu, np.float32(np.median(dzdu[ok])))
    h, w = depth.shape
    dzdu = cv2.resize(dzdu, (w, h), interpolation=cv2.INTER_LINEAR) if dzdu.shape != (h, w) else dzdu
    sig = dec.phase_sigma * np.float32(period_px / (2 * np.pi))
    sig *= dzdu
    return np.where(np.isfinite(depth), sig, np.float32(np.nan)).astype(np.float32, copy=False)


def recovered_codes(dec: DecodedFringes) -> np.ndarray:
    """(H, W) uint8 map of the pixels some of whose frames saturated: 0 all frames clean (or
    masked), 1 phases from the clean frames of their periods (least squares over >= 3 of them),
    2 one coordinate fitted to the clean frames of all periods (``fitted``; its noise is in
    ``depth_sigma``)."""
    out = np.zeros(dec.mask.shape, np.uint8)
    for m in (dec.recovered, dec.fitted):  # fitted is a subset of recovered: 1 + 1 = 2
        if m is not None:
            out += (m & dec.mask).view(np.uint8)
    return out


def _to_image(a: np.ndarray, dtype) -> np.ndarray:
    top = 65535 if dtype == np.uint16 else 255
    t = np.nan_to_num(a)  # (a copy: rounded and clipped in place)
    np.rint(t, out=t)
    np.clip(t, 0, top, out=t)
    return t.astype(np.uint16 if top == 65535 else np.uint8)


def write_fringe_outputs(rec: FringeReconstruction, calib: FringeCalibration, out_dir, *, dtype=np.uint8) -> dict:
    """Write cloud.ply, depth.tiff, depth_sigma.tiff, texture.png, quality.png, recovered.png and calib.json
    into ``out_dir`` atomically.

    The float maps are uncompressed float32 TIFFs and the two PNGs are stored uncompressed (the
    writing is the line's time, the disk is not); the files are written on two threads (the
    encoders and the file writes release the GIL).
    """
    import contextvars
    from concurrent.futures import ThreadPoolExecutor

    from fusedge.io import write_cloud_ply
    from fusedge.io.images import write_image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def cloud():
        pts, idx = rec.cloud_mm()
        scalars = None if rec.depth_sigma_mm is None else {"sigma_mm": rec.depth_sigma_mm.ravel()[idx]}
        return write_cloud_ply(out / "cloud.ply", pts, comment="fusedge reconstruct fringe, camera frame, mm",
                               scalars=scalars)

    cam = calib.camera
    jobs = {"cloud": cloud,
            "depth": lambda: write_image(out / "depth.tiff", rec.depth_mm.astype(np.float32, copy=False),
                                         compression="none")}
    if rec.depth_sigma_mm is not None:
        jobs["depth_sigma"] = lambda: write_image(out / "depth_sigma.tiff",
                                                  rec.depth_sigma_mm.astype(np.float32, copy=False), compression="none")
    jobs["texture"] = lambda: write_image(out / "texture.png", _to_image(rec.decoded.texture, dtype), compression="none")
    jobs["quality"] = lambda: write_image(out / "quality.png", _to_image(rec.decoded.modulation, dtype),
                                          compression="none")
    jobs["recovered"] = lambda: write_image(out / "recovered.png", recovered_codes(rec.decoded), compression="none")
    jobs["calib"] = lambda: write_json_atomic(out / "calib.json", {"image_size": list(cam.image_size), "K": cam.K,
                                                                   "dist": cam.dist, "R": np.eye(3), "t": np.zeros(3)})
    # each job runs in a copy of this context: inside an atomic_folder the files join its staging
    with ThreadPoolExecutor(max_workers=2) as ex:
        futures = {k: ex.submit(contextvars.copy_context().run, f) for k, f in jobs.items()}
        return {k: Path(f.result()) for k, f in futures.items()}


@dataclass(frozen=True)
class RelativeFringe:
    """Result of :func:`reconstruct_fringe_relative`: one period, spatially unwrapped, no metric model.

    Attributes (all (H, W))
    ----------
    wrapped : float32, wrapped phase (rad), gamma-compensated when a gamma is given or estimated
    unwrapped : float32, spatially unwrapped phase (rad), NaN outside ``mask``; each region has its
        own offset (a multiple of 2 pi: a spatial unwrapper cannot count fringes across a break)
    relative : float32, ``unwrapped`` minus the plane fitted to it (rad): proportional to height for
        small heights under the reference-plane model, sign and scale unknown without a calibration
    modulation, texture : float32, fringe amplitude B and mean intensity A (grey levels)
    phase_sigma : float32, estimated phase noise (rad), NaN outside ``mask``
    mask : bool, pixels unwrapped (modulation and phase curvature within limits)
    labels : int32, region of each pixel (1 = largest, 0 = none)
    stats : dict
    """

    wrapped: np.ndarray
    unwrapped: np.ndarray
    relative: np.ndarray
    modulation: np.ndarray
    texture: np.ndarray
    phase_sigma: np.ndarray
    mask: np.ndarray
    labels: np.ndarray
    stats: dict = field(default_factory=dict)


@one_blas_thread
def reconstruct_fringe_relative(frames, *, gamma: float | None = None, saturation_level: float | None = None,
                                min_modulation: float = 6.0, max_curvature_rad: float = 1.0, edge_px: int = 1,
                                min_region_px: int = 64) -> RelativeFringe:
    """One N-step period (N, H, W) -> wrapped and spatially unwrapped phase and a relative height map.

    Pixels are unwrapped where the modulation is >= ``min_modulation`` (no shadow), no frame is
    saturated beyond recovery and the phase curvature (wrapped second difference,
    :func:`~fusedge.reconstruct.fringe.phase.phase_curvature`) is <= ``max_curvature_rad``: the
    phase breaks at depth steps and mixed pixels, and a break left in would let the unwrapper carry
    a wrong fringe order into a region. Pixels within ``edge_px`` of a break or a masked pixel are
    left out too. Quality-guided unwrapping per 4-connected region
    (:func:`~fusedge.reconstruct.fringe.phase.spatial_unwrap`). ``gamma`` None: estimated (N >= 4);
    with N = 3 a linear projector is assumed and ``stats["warnings"]`` says so (one period of three
    frames has no residual to show the gamma).
    Raises NothingFoundError when no region is left.
    """
    st = np.asarray(frames)
    est = None
    warnings = []
    if gamma is None and st.shape[0] < 4:
        # one 3-step period: its three frames fix offset, modulation and phase exactly, nothing is
        # left over to show the fringe's profile (the joint fit needs a second period): linear assumed
        warnings.append(f"the projector gamma is not given and {st.shape[0]} frames of one period cannot show it: "
                        f"the phase assumes a linear projector (a gamma of 2.2 would bend it by up to "
                        f"{gamma_phase_error(2.2, st.shape[0]):.2f} rad, periodic in {st.shape[0]} x the phase); give "
                        f"the gamma (--gamma, or pattern.gamma) or capture N >= 4 frames")
    elif gamma is None:
        est = _estimate_gamma({0.0: st}, saturation_level=saturation_level, min_modulation=min_modulation)
        gamma = est[0]
    w = wrapped_phase(st, saturation_level=saturation_level, gamma=gamma)
    curv = phase_curvature(w.phase)
    good = (w.modulation >= min_modulation) & ~w.saturated
    smooth = good & (curv <= max_curvature_rad)
    if edge_px > 0:
        k = 2 * edge_px + 1
        smooth = cv2.erode(smooth.astype(np.uint8), np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT,
                           borderValue=1) > 0
    sp = spatial_unwrap(w.phase, smooth, min_region_px=min_region_px)
    mask = sp.labels > 0
    if not mask.any():
        raise NothingFoundError("no region of the image has usable fringes (modulation below "
                                f"{min_modulation:g} GL or phase breaking everywhere)")
    sigma, noise = _phase_sigma(st, w.phase, w.modulation, mask & ~w.recovered, None if est is None else est[1],
                                saturation_level=saturation_level, keep=mask, gain=w.noise_gain)
    rows, cols = np.nonzero(mask)
    u = sp.phase[mask].astype(np.float64)
    A = np.column_stack([np.ones(u.size), cols, rows]).astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, u, rcond=None)
    rel = np.full(mask.shape, np.nan, np.float32)
    rel[mask] = u - A @ coef
    stats = {"n_pixels": int(mask.sum()), "valid_fraction": float(mask.mean()), "n_regions": int(sp.labels.max()),
             "largest_region_px": int((sp.labels == 1).sum()), "unwrap_jumps": sp.jumps,
             "n_phase_breaks": int((good & (curv > max_curvature_rad)).sum()),
             "n_saturated": int(w.saturated.sum()), "n_recovered": int(w.recovered.sum()), "gamma": gamma,
             "gamma_estimated": est is not None, "noise_gl": noise,
             "phase_sigma_median_rad": float(np.nanmedian(sigma)), "carrier_plane_rad_per_px": [float(coef[1]),
                                                                                               float(coef[2])]}
    if warnings:  # (only when there is one: the result files of other captures keep their keys)
        stats["warnings"] = warnings
    return RelativeFringe(wrapped=w.phase, unwrapped=sp.phase, relative=rel, modulation=w.modulation, texture=w.mean,
                          phase_sigma=sigma, mask=mask, labels=sp.labels, stats=stats)


def write_relative_outputs(rel: RelativeFringe, out_dir, *, dtype=np.uint8) -> dict:
    """Write phase_wrapped.tiff/.png, phase_unwrapped.tiff, relative_height.tiff/.png, phase_sigma.tiff,
    texture.png and quality.png (modulation) into ``out_dir`` atomically (float32 TIFFs, rad)."""
    from fusedge.io.images import write_image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, arr in (("phase_wrapped", rel.wrapped), ("phase_unwrapped", rel.unwrapped),
                      ("relative_height", rel.relative), ("phase_sigma", rel.phase_sigma)):
        paths[name] = write_image(out / f"{name}.tiff", arr.astype(np.float32), compression="none")

    def stretch(a):
        ok = np.isfinite(a)
        lo, hi = (np.percentile(a[ok], [0.5, 99.5]) if ok.any() else (0.0, 1.0))
        return np.where(ok, np.clip((a - lo) / max(hi - lo, 1e-12) * 254 + 1, 1, 255), 0).astype(np.uint8)

    previews = (("phase_wrapped_preview", ((rel.wrapped + np.pi) / (2 * np.pi) * 255).clip(0, 255).astype(np.uint8)),
                ("relative_height_preview", stretch(rel.relative)),
                ("texture", _to_image(rel.texture, dtype)), ("quality", _to_image(rel.modulation, dtype)))
    for name, img in previews:
        paths[name] = write_image(out / f"{name}.png", img)
    return paths
