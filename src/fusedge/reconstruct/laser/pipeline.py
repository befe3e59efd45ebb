"""``fusedge reconstruct laser``: frames -> stripes -> points -> registered views -> integrated model.

Output frame: the platform frame of the first view (see
:func:`fusedge.reconstruct.laser.calib.platform_frame`); for the paper's eq. (2) calibration kind,
its own (X = col * xcoeff, Y = frame * scan_step, Z = height) frame.
"""

from __future__ import annotations

import itertools
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from fusedge._blas import one_blas_thread
from fusedge.errors import EstimationError, InputError, NothingFoundError
from fusedge.geometry.transforms import apply_transform
from fusedge.io.frames import read_ahead
from fusedge.reconstruct.laser.calib import LaserCalibration, platform_frame
from fusedge.reconstruct.laser.integration import (
    HeightMap,
    drop_small_clusters,
    grid_height_map,
    log_edge_map,
    merge_views,
    point_residuals,
    remove_platform,
)
from fusedge.reconstruct.laser.outline import spread_over_scan_step
from fusedge.reconstruct.laser.registration import REFINE_METHODS, fit_to, register_views, top_face, top_face_mask
from fusedge.reconstruct.laser.stripes import METHODS, extract_stripes
from fusedge.reconstruct.laser.triangulation import triangulate_paper, triangulate_sheet_frames
from fusedge.types import SCHEMA_VERSION

#: The stripe ends from the fitted step of the brightness along the stripe
#: (:func:`fusedge.reconstruct.laser.stripe_ends.segment_ends`) instead of the interpolation
#: between the last two columns (``extract_stripe(end_model=...)``).
END_MODEL = True


@dataclass(frozen=True)
class LaserReconstruction:
    """Everything ``reconstruct_laser`` computed.

    Attributes
    ----------
    views_mm : list of ndarray (N_k, 3)
        Each view's object points (platform removed), registered into view 0's platform frame.
    cloud_mm : ndarray (M, 3)
        The integrated (merged) object cloud.
    residual_mm : ndarray (M,)
        Per point of ``cloud_mm``: its height minus the height map's there (mm, NaN where the map
        has none); written as the ``residual_mm`` property of ``cloud.ply``.
    height_map : HeightMap
    edges : ndarray (H, W) bool
        LoG edge map of the height map (same grid).
    result : dict
        The result dict (``result.json`` less the output files, which the report adds).
    """

    views_mm: list
    cloud_mm: np.ndarray
    height_map: HeightMap
    edges: np.ndarray
    result: dict = field(default_factory=dict)
    residual_mm: np.ndarray | None = None

    def to_dict(self) -> dict:
        """The result dict (:attr:`result`, a copy)."""
        return dict(self.result)


def triangulate_view(calib: LaserCalibration, view_index: int, images, *, stripe_method: str = "gaussian",
                     workers: int = 2, end_model: bool = END_MODEL) -> tuple[np.ndarray, int, np.ndarray]:
    """Extract and triangulate every frame of one view.

    ``images`` is the view's sequence of (H, W) frames, in the calibration's frame order (a list
    of arrays, or :class:`fusedge.io.frames.FrameFiles`, read here by the workers: ``FORK_WORKERS``).

    Returns (points (N, 3) in the platform frame, number of stripe centres, the frame index (N,)
    of every point)."""
    return triangulate_views(calib, {view_index: images}, stripe_method=stripe_method, workers=workers,
                             end_model=end_model)[0]


def triangulate_views(calib: LaserCalibration, frames, *, stripe_method: str = "gaussian",
                      workers: int = 2, end_model: bool = END_MODEL, stripe_stats: list | None = None) -> list:
    """:func:`triangulate_view` of several views (``frames``: a list of each view's frames, or a dict
    view index -> frames), one list entry per view in that order, with one pool of ``workers``
    threads for all of them (no worker idles at the end of a view while the others still work).

    ``stripe_stats``, a list: receives per view (in that order) a dict ``n_columns`` (columns
    with a stripe, kept or ambiguous, over all frames), ``n_ambiguous`` (of them, the columns
    dropped because a second line was about as bright: ``Stripe.n_rejected_ambiguous``) and
    ``n_reflection`` (the columns told from a reflection by the reflection model learnt where the
    stripe lies on the platform: ``_reflection_model``)."""
    items = list(frames.items()) if isinstance(frames, dict) else list(enumerate(frames))
    tasks = []  # (view entry, chunk function, frame indices)
    counts = [[] for _ in items]  # per view: (columns with a stripe, ambiguous, told by the reflection model) per frame
    for e, (k, images) in enumerate(items):
        fn, n_frames = _view_chunk_fn(calib, k, images, stripe_method, end_model)
        # chunks of ~32 frames (batches large enough to vectorise, small enough to balance the workers)
        n_chunks = max(1, min(n_frames, -(-n_frames // 32)))
        tasks += [(e, fn, c.tolist()) for c in np.array_split(np.arange(n_frames), n_chunks) if len(c)]
    done = _run_chunks([(fn, js) for _, fn, js in tasks], workers)
    for (e, _, _), (_, cnt) in zip(tasks, done):
        counts[e].extend(cnt)
    out = []
    for e in range(len(items)):
        parts = [X for (ee, _, _), (Xs, _) in zip(tasks, done) if ee == e for X in Xs]
        n = sum(len(p) for p in parts)
        fr = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
        out.append(((np.vstack(parts) if parts else np.zeros((0, 3))), n, fr))
    if stripe_stats is not None:
        stripe_stats.extend({"n_columns": int(sum(c[0] for c in cnt)), "n_ambiguous": int(sum(c[1] for c in cnt)),
                             "n_reflection": int(sum(c[2] for c in cnt))} for cnt in counts)
    return out


#: Stage 1 (reading, stripes, triangulation) in ``workers`` processes forked from the caller where
#: the platform can fork (Linux), the caller may have children (not a daemonic process, as a Dask
#: worker is) and it has no other live thread (the CLI): the stripe search is many small NumPy
#: calls that hold the GIL, so that two threads reached ~1.2x on two cores; forked workers share
#: nothing but the chunks' points coming back (the chunks inherited, nothing pickled).  A caller
#: with other live threads (an API user's thread pool: forking it could copy a lock another thread
#: holds, and the child would wait on it for ever) gets worker threads, as does every caller
#: elsewhere or with False.
FORK_WORKERS = True

_FORK_CHUNKS: dict = {}  # token -> the chunks of one call, set just before its workers are forked
_FORK_TOKENS = itertools.count()


def _process_start_method() -> str | None:
    """How stage 1's workers start here: ``"fork"`` (processes forked from this one, which has no
    other live thread) or None (threads: see ``FORK_WORKERS``)."""
    import multiprocessing
    import sys
    import threading

    if (FORK_WORKERS and sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
            and not multiprocessing.current_process().daemon and threading.active_count() == 1):
        return "fork"
    return None


def _fork_available() -> bool:
    return _process_start_method() is not None


def _run_chunks(chunks: list, workers: int) -> list:
    """``[fn(js) for fn, js in chunks]``, in that order: on ``workers`` worker processes (see
    ``FORK_WORKERS``), else threads, else (one worker) here."""
    if workers <= 1 or len(chunks) <= 1:
        return [fn(js) for fn, js in chunks]
    method = _process_start_method()
    if method is None:
        with ThreadPoolExecutor(max_workers=workers) as ex:
            return _ordered(ex, lambda c: c[0](c[1]), chunks)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context(method)
    n = min(workers, len(chunks))
    token = next(_FORK_TOKENS)
    _FORK_CHUNKS[token] = chunks  # (inherited by the forked workers: no closure, no frame is pickled)
    try:
        with ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_die_with_parent,
                                 initargs=(os.getpid(),)) as ex:
            return _ordered(ex, _forked_chunk, [(token, i) for i in range(len(chunks))])
    finally:
        del _FORK_CHUNKS[token]


def _ordered(ex, fn, items) -> list:
    """``[fn(x) for x in items]`` on the executor ``ex``; the first error (a bad frame, an
    interrupt) cancels the chunks not started, so that it is raised without waiting for them."""
    try:
        return list(ex.map(fn, items))
    except BaseException:
        ex.shutdown(wait=True, cancel_futures=True)
        raise


def _die_with_parent(parent_pid: int) -> None:
    """A forked worker ends when the process that forked it does (Linux PR_SET_PDEATHSIG: a
    reconstruction killed mid-scan leaves no worker waiting for chunks that never come), and leaves
    Ctrl-C to the parent (which stops the call; no traceback from every worker)."""
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the parent ended before the call
        os._exit(1)


def _forked_chunk(item: tuple[int, int]):
    """Chunk ``i`` of the call ``token`` (``item``; ``_FORK_CHUNKS``), in a forked worker (an error
    raised here is raised in the parent as it is: a fusedge error pickles with its ``path`` and
    ``problem``)."""
    token, i = item
    fn, js = _FORK_CHUNKS[token][i]
    return fn(js)


def _view_chunk_fn(calib: LaserCalibration, view_index: int, images, stripe_method: str, end_model: bool):
    """(function of a list of frame indices -> (their points, one (N_j, 3) array each; per frame
    (columns with a stripe, ambiguous columns)); number of frames) of one view (see
    :func:`triangulate_view`): a :class:`_ViewChunk`."""
    view = calib.views[view_index]
    if len(images) != len(view.frames):
        raise InputError(f"view {view.folder!r}: {len(images)} frames, the calibration lists {len(view.frames)}")
    return _ViewChunk(calib, view_index, images, stripe_method, end_model), len(view.frames)


@dataclass(frozen=True)
class _ViewChunk:
    """Stage 1 of some frames of one view: ``chunk(js)`` -> (their points, one (N_j, 3) array each;
    per frame (columns with a stripe, ambiguous columns, columns told from a reflection))."""

    calib: LaserCalibration
    view_index: int
    images: object
    stripe_method: str
    end_model: bool

    def _checked(self, j, img):
        view = self.calib.views[self.view_index]
        size = self.calib.camera.image_size if self.calib.camera is not None else None
        img = np.asarray(img)
        if img.ndim != 2:
            raise InputError(f"view {view.folder!r} frame {j}: must be a (H, W) grey image, got shape {img.shape}")
        if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
            raise InputError(f"view {view.folder!r} frame {j}: image is {img.shape[1]}x{img.shape[0]} px but "
                             f"the calibration says {size[0]}x{size[1]}")
        return img

    def _paper(self, j, uv):
        try:
            return triangulate_paper(uv, self.calib.views[self.view_index].frames[j].index, self.calib.paper)
        except EstimationError:
            return np.zeros((0, 3))

    def __call__(self, js):
        # the frames of one chunk: read (the next one while this one's stripe is extracted) and
        # stripes frame by frame, then triangulated together
        # (one vectorised pass for the sheet kind, the same points as frame by frame)
        # (the stripe-end model's fits of the chunk's frames at once: extract_stripes)
        calib, view = self.calib, self.calib.views[self.view_index]
        T_pc = platform_frame(calib.platform_plane_cam) if calib.kind == "sheet" else None
        imgs = []  # (kept for a second pass with a reflection model)
        sts = extract_stripes((imgs.append(self._checked(j, img)) or imgs[-1]
                               for j, img in zip(js, read_ahead(self.images, js))),
                              method=self.stripe_method, end_model=self.end_model)
        if calib.kind == "sheet":
            delta = _reflection_model(sts, [view.frames[j].laser_plane_cam for j in js], calib.camera, T_pc)
            if delta is not None:
                sts = extract_stripes(imgs, method=self.stripe_method, end_model=self.end_model,
                                      reflection_offset_px=delta)
        del imgs
        counts = [(st.n_points + st.n_rejected_ambiguous, st.n_rejected_ambiguous, st.n_reflection) for st in sts]
        uvs = [st.all_uv_px if st.n_points else np.zeros((0, 2)) for st in sts]
        if calib.kind == "sheet":
            Xs = triangulate_sheet_frames(uvs, calib.camera, [view.frames[j].laser_plane_cam for j in js], T_pc)
        else:
            Xs = [self._paper(j, uv) if len(uv) else np.zeros((0, 3)) for j, uv in zip(js, uvs)]
        return [X[np.isfinite(X).all(axis=1)] for X in Xs], counts


def _reflection_model(sts: list, planes: list, camera, T_pc) -> float | None:
    """The reflection's offset (px, :func:`fusedge.reconstruct.laser.stripes.reflection_offset`)
    of a chunk's frames where most of their stripe columns were ambiguous (more than
    ``AMBIGUOUS_NOTE_FRACTION``: a reflection about as bright as the stripe), learnt from the
    columns whose stripe lies on the platform; None elsewhere (the frames are not extracted again)."""
    from fusedge.reconstruct.laser.stripes import reflection_offset

    n_amb = sum(st.n_rejected_ambiguous for st in sts)
    if n_amb <= AMBIGUOUS_NOTE_FRACTION * sum(st.n_points + st.n_rejected_ambiguous for st in sts):
        return None
    pairs = [np.zeros((0, 3)) if st.ambiguous_pairs_px is None else st.ambiguous_pairs_px for st in sts]
    za, zb = ([X[:, 2] for X in triangulate_sheet_frames([p[:, [0, c]] for p in pairs], camera, planes, T_pc)]
              for c in (1, 2))
    return reflection_offset(np.vstack(pairs), np.concatenate(za), np.concatenate(zb))


#: A height map whose median distance to the cloud's points exceeds this does not represent them.
MAX_MEDIAN_RESIDUAL_MM = 0.5


def scan_step(calib: LaserCalibration, view_index: int):
    """(direction_xy, step_mm): how far, and which way, the stripe advances per frame on a horizontal
    face of the platform frame (median over the view's frames); None if it cannot be told."""
    view = calib.views[view_index]
    if calib.kind == "paper2009":
        return np.array([0.0, 1.0]), float(calib.paper["scan_step_mm"])
    if len(view.frames) < 2:
        return None
    T = platform_frame(calib.platform_plane_cam)
    R, t = T[:3, :3], T[:3, 3]
    ns, ds = [], []
    for f in view.frames:
        n = R @ f.laser_plane_cam.normal
        ns.append(n)
        ds.append(f.laser_plane_cam.d_mm + n @ t)  # n . X_p = d + n . t
    ns, ds = np.asarray(ns), np.asarray(ds)
    h = ns[:, :2]
    hn = np.linalg.norm(h, axis=1)
    if np.any(hn < 1e-6):
        return None
    # On z = const, the stripe is h . xy = d - n_z z: it moves by delta d / |h| along h / |h|.
    pos = ds / hn
    steps = np.abs(np.diff(pos))
    direction = np.median(h / hn[:, None], axis=0)
    return direction / np.linalg.norm(direction), float(np.median(steps))


# One BLAS thread while reconstructing: the many tiny LAPACK calls (the Delaunay triangulation's
# barycentric transforms in the height map's interpolation, small solves) gain nothing from more,
# and OpenBLAS's spinning threads contend with the frame workers (measured on the loaded 2-core
# benchmark machine: the height map of a 4 x 250-frame scan 43 s with 2 BLAS threads, 6.5 s with 1).
@one_blas_thread
def reconstruct_laser(frames, calib: LaserCalibration, *, stripe_method: str = "gaussian",
                      icp_method: str = "auto", pitch_mm: float = 0.5,
                      platform_threshold_mm: float = 1.0, merge_radius_mm: float = 0.25,
                      voxel_mm: float = 0.5, workers: int | None = None,
                      max_registration_rms_mm: float = 0.15, max_rotation_error_deg: float = 0.05,
                      max_translation_error_mm: float = 0.1, end_model: bool = END_MODEL) -> LaserReconstruction:
    """Reconstruct the object of a laser-stripe scan.

    Parameters
    ----------
    frames : sequence of sequences of (H, W) arrays
        Per view of ``calib``, its frames in the calibration's order: lists of arrays, or
        :class:`fusedge.io.frames.FrameFiles` (read by the workers: ``FORK_WORKERS``).
    calib : LaserCalibration
        The scan's calibration (:func:`fusedge.reconstruct.laser.calib.read_laser_calibration`).
    stripe_method : {"gaussian", "centroid", "skeleton"}
    end_model : bool
        Sub-pixel stripe ends from the fitted step of the brightness along the stripe (see
        ``END_MODEL``).
    icp_method : {"auto", "none", "point_to_point", "point_to_plane"}
        Final ICP after the nominal rotation, the corner alignment and the height-image alignment.
        "auto" (default): point-to-plane ICP for the views whose sloped faces (chamfers, ramps)
        fix the in-plane pose (:func:`fusedge.reconstruct.laser.registration.slope_information`),
        none for the others: on a block whose walls no view both lights and sees, ICP slides the
        views along the faces (independent scans: 0.2-13 mm; on our simulator's it moved the views
        away from the truth), while on chamfered parts it took them from 0.02-0.33 deg / up to
        0.97 mm off to within 0.021 deg / 0.17 mm (docs/reconstruct.md).
    pitch_mm : float
        Height-map grid pitch.
    platform_threshold_mm : float
        Points lower than this above the platform are platform and removed.
    max_registration_rms_mm : float
        A view whose registration residual (point-to-plane RMS against view 0 over their overlap)
        exceeds this is not trusted: NothingFoundError naming the views (0 disables). Well
        registered views of 250 frames leave ~0.05 mm (the stripe noise).
    max_rotation_error_deg, max_translation_error_mm : float
        The registration each view must be verified to (rotation; translation at the centre of view
        0's top face) by the rim features its stripes end on
        (:func:`fusedge.reconstruct.laser.features.pose_check`): a view verified within both
        is ``ok``; one the features cannot confirm is ``doubtful`` (the result's ``verdict`` is then
        ``doubtful``, with the reasons in ``doubtful``); one the features show off by more than the
        tolerance (beyond two standard deviations) is refused: NothingFoundError. 0 turns the
        refusal off (the verdicts stay).

    Returns
    -------
    LaserReconstruction
        Its ``result`` is the result dict without the output files (the job's report adds them).
    """
    if stripe_method not in METHODS:
        raise InputError(f"unknown `stripe_method` {stripe_method!r}; choose one of {', '.join(METHODS)}")
    if icp_method not in REFINE_METHODS:
        raise InputError(f"unknown `icp_method` {icp_method!r}; choose one of {', '.join(REFINE_METHODS)}")
    if pitch_mm <= 0:
        raise InputError(f"`pitch_mm` must be > 0, got {pitch_mm}")
    workers = min(4, os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"`workers` must be >= 1, got {workers}")
    if platform_threshold_mm < 0 or merge_radius_mm < 0:
        raise InputError("`platform_threshold_mm` and `merge_radius_mm` must be >= 0")
    if len(frames) != len(calib.views):
        raise InputError(f"{len(frames)} views of frames, the calibration lists {len(calib.views)}")
    t0 = time.perf_counter()
    # 1-2. stripes and triangulation
    stats: list = []
    views = triangulate_views(calib, frames, stripe_method=stripe_method, workers=workers, end_model=end_model,
                              stripe_stats=stats)
    raw, n_centres, raw_frames = (list(v) for v in zip(*views))
    timing = {"stripes_triangulation_s": time.perf_counter() - t0}
    return reconstruct_from_points(raw, raw_frames, calib, n_centres=n_centres, stripe_method=stripe_method,
                                   icp_method=icp_method, pitch_mm=pitch_mm,
                                   platform_threshold_mm=platform_threshold_mm, merge_radius_mm=merge_radius_mm,
                                   voxel_mm=voxel_mm, max_registration_rms_mm=max_registration_rms_mm,
                                   max_rotation_error_deg=max_rotation_error_deg, max_translation_error_mm=max_translation_error_mm, timing=timing, t0=t0,
                                   stripe_stats=stats)


#: The voxel on which the registration residual (:func:`fusedge.reconstruct.laser.registration.fit_to`)
#: compares the views.
FIT_VOXEL_MM = 0.5


def register_points(raw: list, raw_frames: list, calib: LaserCalibration, *, icp_method: str = "auto",
                    platform_threshold_mm: float = 1.0, voxel_mm: float = 0.5, stripe_stats: list | None = None):
    """Step 3 of :func:`reconstruct_laser` before the rim check: each view's points above the platform
    (stray clusters dropped) registered onto view 0 by the height images. Returns (above-platform
    masks of ``raw``, object points, their frame ids, stray points dropped per view, scan steps,
    :func:`register_views`' registrations); NothingFoundError where a view has no object or the
    views cannot be registered."""
    above = [remove_platform(P, threshold_mm=platform_threshold_mm) for P in raw]
    obj = [P[m] for P, m in zip(raw, above)]
    obj_frames = [fr[m] for fr, m in zip(raw_frames, above)]
    n_stray = []
    for k, O in enumerate(obj):
        keep = drop_small_clusters(O)
        n_stray.append(int((~keep).sum()))
        obj[k] = O[keep]
        obj_frames[k] = obj_frames[k][keep]
    for k, O in enumerate(obj):
        if len(O) < 50:
            raise NothingFoundError(f"view {calib.views[k].folder!r}: only {len(O)} points above the platform "
                                    f"(threshold {platform_threshold_mm} mm): is an object on it?"
                                    + _ambiguity_note(stripe_stats, calib))
    steps = [scan_step(calib, k) for k in range(len(calib.views))]
    try:
        # the rim check's features of every view's top face (the same points the alignment takes)
        # found in the registration's threads, beside the other views' alignments
        regs = register_views(obj, [v.nominal_rotation_deg for v in calib.views], method=icp_method,
                              voxel_mm=voxel_mm, scan_steps=steps, frame_ids=obj_frames,
                              on_top_mask=lambda k, m: _found_early(obj[k], obj_frames[k], steps[k], m))
    except EstimationError as e:
        raise NothingFoundError(f"the views could not be registered ({e})" + _ambiguity_note(stripe_stats, calib)) \
            from None
    return above, obj, obj_frames, n_stray, steps, regs


@one_blas_thread
def reconstruct_from_points(raw: list, raw_frames: list, calib: LaserCalibration, *, n_centres=None,
                            stripe_method: str = "gaussian", icp_method: str = "auto", pitch_mm: float = 0.5,
                            platform_threshold_mm: float = 1.0, merge_radius_mm: float = 0.25,
                            voxel_mm: float = 0.5, max_registration_rms_mm: float = 0.15,
                            max_rotation_error_deg: float = 0.05, max_translation_error_mm: float = 0.1,
                            timing: dict | None = None, t0: float | None = None,
                            stripe_stats: list | None = None) -> LaserReconstruction:
    """Steps 3-4 of :func:`reconstruct_laser` from each view's triangulated points.

    ``raw[k]`` (N_k, 3) the points of view k in the platform frame (:func:`triangulate_view`),
    ``raw_frames[k]`` (N_k,) the frame of each point; ``n_centres[k]`` the number of stripe centres
    (default N_k); ``stripe_stats`` the views' stripe column counts (``triangulate_views``), named
    in a refusal where most columns were ambiguous. Other parameters as :func:`reconstruct_laser`.
    """
    timing = {} if timing is None else dict(timing)
    t0 = time.perf_counter() if t0 is None else t0
    n_centres = [len(P) for P in raw] if n_centres is None else n_centres

    # 3. platform removal and registration
    t = time.perf_counter()
    above, obj, obj_frames, n_stray, steps, regs = register_points(
        raw, raw_frames, calib, icp_method=icp_method, platform_threshold_mm=platform_threshold_mm,
        voxel_mm=voxel_mm, stripe_stats=stripe_stats)
    timing["registration_s"] = time.perf_counter() - t
    t = time.perf_counter()
    checks = check_registration(obj, obj_frames, steps, [r.T_view0_from_view for r in regs],
                                max_rotation_error_deg=max_rotation_error_deg,
                                max_translation_error_mm=max_translation_error_mm, top=regs[0].top_face,
                                top_masks=[r.top_mask for r in regs], features=[r.top_result for r in regs])
    checks = [_with_top_face_check(c, r, regs[0]) for c, r in zip(checks, regs)]
    # a view the rims fix firmly enough takes the rims' pose (see check_registration)
    regs = [replace(r, T_view0_from_view=c["T_view0_from_view"]) if c.get("refined") else r
            for r, c in zip(regs, checks)]
    timing["registration_check_s"] = time.perf_counter() - t
    reg_views = [apply_transform(r.T_view0_from_view, O) for r, O in zip(regs, obj)]
    # view 0's normals as the registration estimated them where it did (the same points: view 0
    # stays where it is; the same voxels), not once more
    tn = regs[0].target_normals
    same = tn is not None and tn[0] == FIT_VOXEL_MM and np.array_equal(regs[0].T_view0_from_view, np.eye(4))

    def residuals() -> list:
        on_view0 = fit_to(reg_views[0], voxel_mm=FIT_VOXEL_MM, normals=tn[1] if same else None)
        return [(None, None)] + [on_view0(V) for V in reg_views[1:]]

    def refuse_if_off(fit: list) -> None:
        bad = [f"{calib.views[k].folder or k} {rms:.3f} mm" for k, (rms, _) in enumerate(fit)
               if rms is not None and max_registration_rms_mm > 0 and not rms <= max_registration_rms_mm]
        if bad:
            raise NothingFoundError(f"the registered views do not lie on view 0 (residual {', '.join(bad)} > "
                                    f"{max_registration_rms_mm:g} mm): not trustworthy; too few frames per view, or "
                                    f"the part moved?" + _step_note(steps, calib) + _ambiguity_note(stripe_stats, calib))
        wrong = [f"{calib.views[k].folder or k}: {c['reason']}" for k, c in enumerate(checks) if c["refuse"]]
        if wrong:
            raise NothingFoundError("the registration is off by more than the tolerance "
                                    f"({max_rotation_error_deg:g} deg, {max_translation_error_mm:g} mm) by the rims the "
                                    "stripes end on: " + "; ".join(wrong))

    # The registration residual (each view against view 0) in a worker thread, beside the
    # integration (the KD-tree queries and NumPy's loops release the GIL): its refusal, then the rim
    # check's, come before anything the integration raises, as when run first; a scan the rims
    # refuse is not integrated.
    # (the thread ended before this returns: a later call may fork its frame workers)
    with ThreadPoolExecutor(max_workers=1) as pool:
        fitting = pool.submit(residuals)
        if any(c["refuse"] for c in checks):
            refuse_if_off(fitting.result())
        try:
            merged, hm, timing["integration_s"] = _integrate(
                regs, reg_views, raw, above, steps, pitch_mm=pitch_mm, merge_radius_mm=merge_radius_mm,
                platform_threshold_mm=platform_threshold_mm)
        except BaseException:
            refuse_if_off(fitting.result())
            raise
        fit = fitting.result()
    refuse_if_off(fit)
    t = time.perf_counter()
    edges = log_edge_map(hm)
    timing["edges_s"] = time.perf_counter() - t
    residual = point_residuals(merged.points_mm, hm)
    med_res = _nan_stat(np.median, np.abs(residual))
    if med_res is not None and med_res > MAX_MEDIAN_RESIDUAL_MM:
        raise NothingFoundError(f"the height map does not follow the cloud (median |height - map| "
                                f"{med_res:.3f} mm > {MAX_MEDIAN_RESIDUAL_MM} mm): not trustworthy"
                                + _step_note(steps, calib))
    timing["total_s"] = time.perf_counter() - t0

    views_info = []
    for k, (v, r) in enumerate(zip(calib.views, regs)):
        T = r.T_view0_from_view
        views_info.append({
            "folder": v.folder,
            "nominal_rotation_deg": v.nominal_rotation_deg,
            "n_frames": len(v.frames),
            "n_stripe_points": int(n_centres[k]),
            "n_points": int(len(raw[k])),
            "n_object_points": int(len(obj[k])),
            "n_stray_points_dropped": n_stray[k],
            "T_view0_from_view": T,
            "rotation_deg": float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))),
            "T_coarse": r.T_coarse,
            "corner_mm": r.corner_mm,
            "registration_rms_mm": fit[k][0],
            "overlap_fraction": fit[k][1],
            "icp_method_used": r.refined_by,
            "slope_information": r.slope_information,
            "top_face": None if r.top_face is None else r.top_face.to_dict(),
            "independent_cue": _independent_cue(checks[k], k, max_rotation_error_deg, max_translation_error_mm),
            "icp_rms_mm": None if r.icp is None else r.icp.rms_mm,
            "icp_iterations": None if r.icp is None else r.icp.iterations,
            "icp_converged": None if r.icp is None else r.icp.converged,
            "icp_overlap_fraction": None if r.icp is None else r.icp.inlier_fraction,
            "registration_check": {k2: v2 for k2, v2 in checks[k].items() if k2 not in ("refuse", "T_view0_from_view")},
            "verdict": checks[k]["verdict"],
            "stripe_columns": _column_counts(stripe_stats, k),
        })
    finite = np.isfinite(hm.height_mm)
    doubtful = [f"{v['folder'] or k}: {v['registration_check']['reason']}" for k, v in enumerate(views_info)
                if v["verdict"] != "ok"]
    result = {
        "schema_version": SCHEMA_VERSION,
        "kind": calib.kind,
        "verdict": "doubtful" if doubtful else "ok",
        "doubtful": doubtful,
        "registration_tolerance": {"rotation_deg": max_rotation_error_deg, "translation_mm": max_translation_error_mm},
        "frame": ("platform frame of view 0: origin where the optical axis meets the platform, z = platform "
                  "normal toward the camera (height), x = camera x projected on the platform, y = z x x")
        if calib.kind == "sheet" else "paper2009: X = col * xcoeff, Y = frame * scan_step, Z = height (eq. 2)",
        "stripe_method": stripe_method,
        "icp_method": icp_method,
        "platform_threshold_mm": platform_threshold_mm,
        "views": views_info,
        "cloud": {"n_points": int(len(merged.points_mm)), "n_overlap_merged": int(merged.n_overlap),
                  "merge_radius_mm": merge_radius_mm,
                  "residual_mm": {"property": "residual_mm of cloud.ply: height minus the height map's",
                                  "median_abs": med_res,
                                  "p95_abs": _nan_stat(lambda a: np.percentile(a, 95), np.abs(residual)),
                                  "n_unknown": int(np.isnan(residual).sum())}},
        "height_map": {"origin_xy_mm": hm.origin_xy_mm, "pitch_mm": hm.pitch_mm,
                       "shape": list(hm.height_mm.shape), "n_valid": int(finite.sum()),
                       "max_height_mm": float(np.nanmax(hm.height_mm)) if finite.any() else None,
                       "px_to_mm": hm.px_to_mm,
                       "cell": ("north-up: value at (row r, col c) is the height at (x0 + c * pitch_mm, "
                                "y0 - r * pitch_mm), (x0, y0) = origin_xy_mm; 0 = the platform; NaN = no data")},
        "edges": {"method": "LoG zero crossings, sigma 1 mm", "n_edge_cells": int(edges.sum())},
        "timing_s": timing,
    }
    return LaserReconstruction(reg_views, merged.points_mm, hm, edges, result, residual)


#: A view whose rim fit (:func:`fusedge.reconstruct.laser.features.pose_check`) fixes its pose to
#: within these (two standard deviations) takes the rims' pose unless the check refuses it (the
#: correction beyond the tolerance by more than two standard deviations): the stripe ends are
#: sharp across their stripes, while the height-image alignment knows the outline between the
#: stripes only to a fraction of the scan step (benchmark seed 8 view 3: 0.146 mm off by the
#: height images, 0.013 mm by its rims).  It is ``ok`` only where the two poses also agree within
#: the tolerance (a bias all of one view's ends share is not in the rims' standard deviation).
#: The rotation's is a little wider than the tolerance (0.06 deg): it decides which pose a view
#: takes, not whether the view is verified (the verdict's bound is the tolerance), and a rim or
#: graph pose known to +-0.06 deg is better than the height images' (off by up to 0.13 deg and
#: 0.5 mm on the benchmark scans); independent control 102 view 1 (graph 2 sigma 0.056 deg) then
#: takes the graph's pose: 0.022 deg / 0.127 mm -> 0.023 / 0.014, every other pose and verdict the
#: same (laser14: all 31 benchmark scans, 93 views; at 0.07 too); at 0.08 seed 14
#: view 3 would take its inconsistent graph's (chi-square 1.71) pose, 0.107 -> 0.130 deg, and
#: independent scan 14 (a view 0.170 deg off) would no longer be refused.
RIM_REFINE_DEG = 0.06
RIM_REFINE_MM = 0.1
RIM_POSE_GRAPH = True
#: The pose graph's pose is taken only where its pairs agree with one another: its reduced
#: chi-square at most this (with the rim fit's error model of laser10, the benchmark scans' graphs
#: had 0.06-0.61, every graph pose within the tolerance but seed 14's (0.34-0.39); before it, the
#: saturated-core scan had 1.82 and two graph poses 0.06-0.07 deg off: benchmarks/results/laser.md,
#: "The pose graph's consistency bound").
GRAPH_MAX_CHI2 = 1.5
#: A view the pose graph fixes (two standard deviations within the tolerance) takes the graph's
#: pose where its chi-square is within ``GRAPH_MAX_CHI2``, whether or not view 0's rims fix it or
#: show it off (the graph uses every pair's rims, view 0's among them); off: the graph only where
#: view 0's rims do not fix the view, or confirming them against a refusal.
GRAPH_FIRST = True
#: Which pose-graph standard deviation decides whether the graph fixes a view (the pose it takes,
#: not its verdict): "independent" (the pairs taken as independent, ``pose_graph``'s
#: ``rotation_sigma_independent_deg``: what ``RIM_REFINE_DEG`` was chosen with) or "shared" (with
#: the pairs' shared error sources, ``rotation_sigma_deg``, 1.07-1.34 x larger). With "shared", two
#: views of the 93 (laser15: independent scan 1 view 1, control 102 view 1) keep their height-image
#: pose, 0.055 deg / 0.111 mm and 0.127 mm off, where the graph's is within 0.023 deg / 0.014 mm.
GRAPH_PICK_SIGMA = "independent"
#: A view at its pose graph's pose whose graph is consistent (chi-square within ``GRAPH_MAX_CHI2``)
#: is verified in rotation / translation also where the graph's own bound is within the tolerance
#: (an alternative to view 0's rims' bound there; the height images must still agree): this many
#: of the graph's standard deviations with the pairs' shared error sources (``pose_graph``: at the
#: true poses, the 72 graph poses of the 93 benchmark views, the graph's rotation errors over them
#: have median 0.65, rms 1.00, 90th percentile 1.65 -- a normal sample's -- where the independent
#: pairs' gave 0.80 / 1.23 / 2.04, worst 3.4), the translation's with the shared end offset in
#: quadrature. Three, not the rims' two: with an honest standard deviation the chance that a view
#: is off by more than its bound is the normal tail, 4.6 % beyond 2 sigma (an expected 3 of the
#: benchmark's 64 consistent graph poses; one is: independent control 104 view 1, 0.054 deg off at
#: 2.5 sigma, which two sigma would make ``ok``), 0.27 % beyond 3 (0.2 expected): the bound that
#: keeps the expected count of wrong ``ok`` views of a benchmark of about 100 below one in five.
#: (laser15, the 93 views: 2 more ``ok``, both right -- simulator seeds 4 view 2 and 11 view 3.)
GRAPH_VERIFIES = True
GRAPH_BOUND_SIGMAS = 3.0
#: A stripe-end offset every view shares in its own platform frame (fixed to the rig: the sheet's
#: side, the scan direction, the camera's view) moves every rim feature by the same b, so the
#: registration places view k off by (I - R_k) b while every pair of views' rims agree: no check
#: between the views can see it.  Its size enters each view's stated translation uncertainty,
#: ``|I - R_k| SHARED_END_OFFSET_MM`` in quadrature (1.41x at 90 deg, 2x at 180 deg): the common
#: offset of the rim features at the TRUE poses after the stripe ends' row was taken from the
#: segment's inner columns (ends11): on the independent renderer's noise-free pocket block
#: 0.019-0.047 mm per view, their mean over the 4 views (-0.002, -0.024) mm; on the simulator's
#: defocused seed 10, 0.014-0.023 mm (it was 0.04-0.16 mm on the independent scans before the
#: renderer's and the ends' fixes, where laser10's pose-graph poses turned one view 0.200 mm off into
#: ``ok``).
SHARED_END_OFFSET_MM = 0.02
#: A view whose rims show it off refuses the scan only where the check's standard deviation in that
#: quantity is within these (two of them within the 0.4 mm band the check gathers ends in, and its
#: rotation analogue over a ~60 mm lever): a worse-determined fit shows nothing firmly (an
#: ill-conditioned one, "its rims are 17.250 mm (+-3.112) off" on a chamfered part whose view was
#: 0.078 mm off: parts11); the view is doubtful instead, with ``UNCERTAIN_NOTE``.
REFUSE_MAX_SIGMA_MM = 0.2
REFUSE_MAX_SIGMA_DEG = 0.2
UNCERTAIN_NOTE = " (too uncertain to refuse the scan)"


def _integrate(regs: list, reg_views: list, raw: list, above: list, steps: list, *, pitch_mm: float,
               merge_radius_mm: float, platform_threshold_mm: float) -> tuple:
    """Step 4 of :func:`reconstruct_from_points`: the registered views merged and their height map
    (with the platform around the part); (MergeResult, HeightMap, seconds taken)."""
    t = time.perf_counter()
    merged = merge_views(reg_views, radius_mm=merge_radius_mm)
    # the platform around the part, from every view (registered with it), for the height map only
    platform = np.vstack([apply_transform(r.T_view0_from_view, P[~m]) for r, P, m in zip(regs, raw, above)])
    # each view's points spread over one scan step along its (registered) scan direction: the
    # faces as the stripes stand for them, which decide where a step's upper face ends
    faces = [spread_over_scan_step(V, None if st is None else (r.T_view0_from_view[:2, :2] @ st[0][:2], st[1]),
                                   0.5 * pitch_mm) for r, V, st in zip(regs, reg_views, steps)]
    # gaps the interpolation may bridge: at least one scan step between neighbouring stripes (a
    # coarse scan's stripes lie farther apart than the 3 mm that bounds a shadow otherwise)
    step_max = max([st[1] for st in steps if st is not None], default=0.0)
    bridge = {"max_edge_mm": max(3.0, 1.5 * step_max), "support_mm": max(2.0, step_max)}
    try:
        hm = grid_height_map(merged.points_mm, pitch_mm=pitch_mm, platform_mm=platform,
                             platform_level_mm=platform_threshold_mm, face_mm=np.vstack(faces), **bridge)
    except EstimationError as e:
        raise NothingFoundError(f"no height map ({e})") from None
    return merged, hm, time.perf_counter() - t


def _view_rim_features(P: np.ndarray, fr: np.ndarray, st, m: np.ndarray | None):
    """One view's rim features (:func:`fusedge.reconstruct.laser.features.rim_features`) of its
    top-face points ``m``; None without a scan direction or with fewer than 50 points."""
    from fusedge.reconstruct.laser.features import rim_features

    if st is None or len(P) < 50:
        return None
    # the rest of the view: an end whose stripe runs on down a chamfer or a ramp is no rim
    return rim_features(P[m], fr[m], st[0], rest_mm=P[~m], rest_frames=fr[~m])


def _found_early(P, fr, st, m):
    """:func:`_view_rim_features` during the registration; None where it fails (the rim check
    finds them again and fails there, as it would have)."""
    try:
        return _view_rim_features(P, fr, st, m)
    except Exception:  # noqa: BLE001 - raised again, in its place, by the rim check
        return None


def view_rim_features(obj: list, frames: list, steps: list, *, top_band_mm: float | None = None,
                      top=None, top_masks: list | None = None, found: list | None = None) -> tuple[list, np.ndarray]:
    """Each view's rim features (:func:`fusedge.reconstruct.laser.features.rim_features` of its
    top face: the points higher than view 0's main top face (``top``, default
    :func:`fusedge.reconstruct.laser.registration.top_face` of view 0) less ``top_band_mm``
    (default the top face's own band); None without a scan direction) and the centre of view 0's
    top face (xy mm), about which the rim check turns.  ``top_masks``: per view, its
    :func:`fusedge.reconstruct.laser.registration.top_face_mask` with ``top`` where the caller has
    it (:attr:`fusedge.reconstruct.laser.registration.ViewRegistration.top_mask`: the registration
    took the same points), else None; ``found`` the features where the caller has them
    (:func:`_view_rim_features` of those points, run during the registration), else None."""
    top = top_face(obj[0]) if top is None else top
    top_masks = top_masks or [None] * len(obj)
    found = found or [None] * len(obj)
    feats = []
    for P, fr, st, m, f in zip(obj, frames, steps, top_masks, found):
        if top_band_mm is None and f is not None:
            feats.append(f)
            continue
        if m is None or top_band_mm is not None:
            m = None if st is None else (top_face_mask(P, top, fr, st[0]) if top_band_mm is None
                                         else P[:, 2] > top.level_mm - top_band_mm)
        feats.append(_view_rim_features(P, fr, st, m))
    top0 = obj[0][top_face_mask(obj[0], top) if top_band_mm is None else obj[0][:, 2] > top.level_mm - top_band_mm]
    return feats, (top0[:, :2].mean(axis=0) if len(top0) else np.zeros(2))


def check_registration(obj: list, frames: list, steps: list, T: list, *, max_rotation_error_deg: float = 0.05,
                       max_translation_error_mm: float = 0.1, top_band_mm: float | None = None,
                       refine: bool = True, top=None, top_masks: list | None = None,
                       features: list | None = None) -> list[dict]:
    """Per view, what the rims its stripes end on say about its registration ``T[k]`` onto view 0
    (:func:`fusedge.reconstruct.laser.features.pose_check`: the planar correction every shared
    rim, outline side and pocket circle asks for, with its standard deviation from the data): the
    check's numbers, ``verdict`` ok | doubtful, ``reason`` and ``refuse`` (the features show the
    view off by more than the tolerance, beyond two standard deviations).

    With ``refine``, a view whose rim fit is within ``RIM_REFINE_DEG`` / ``RIM_REFINE_MM`` (two
    standard deviations) and whose correction is not beyond them by more than two standard
    deviations is moved onto the rims (``refined`` true, the pose in ``T_view0_from_view``, the
    correction applied in ``refined_by_deg`` / ``refined_by_mm``) and checked again there: it is
    then ``ok`` when its bounds there are within the tolerance and the correction applied is too
    (the height images' pose agrees), else ``doubtful`` naming the disagreement.  ``top``: view 0's
    main top face when the caller has it
    (:attr:`fusedge.reconstruct.laser.registration.ViewRegistration.top_face`), else found here;
    ``top_masks`` the views' top-face points with it and ``features`` their rim features where
    already found (:func:`view_rim_features`)."""
    from fusedge.reconstruct.laser.features import pose_check, pose_graph

    feats, centre = view_rim_features(obj, frames, steps, top_band_mm=top_band_mm, top=top, top_masks=top_masks,
                                      found=features)
    out = [{"verdict": "ok", "reason": "view 0: the reference", "refuse": False}]
    graph = pose_graph(feats, T, centre_xy=centre) if refine and RIM_POSE_GRAPH and len(obj) > 2 else None
    for k in range(1, len(obj)):
        if feats[0] is None or feats[k] is None:
            out.append({"verdict": "doubtful", "reason": "no scan direction: the rims cannot be checked",
                        "refuse": False})
            continue
        c = pose_check(feats[0], feats[k], T[k], centre_xy=centre)
        moved = {"refined": False}
        sr, st = c["rotation_sigma_deg"], c["translation_sigma_mm"]
        shown_off = c["bound_deg"] is not None and (abs(c["rotation_deg"]) > RIM_REFINE_DEG + 2 * sr
                                                   or float(np.linalg.norm(c["translation_mm"])) > RIM_REFINE_MM + 2 * st)
        # (the graph's correction, and the standard deviations that decide whether it fixes the view)
        sfx = ("_independent_deg", "_independent_mm") if GRAPH_PICK_SIGMA == "independent" else ("_deg", "_mm")
        g = None if graph is None else (graph["T_correction"][k], graph["rotation_deg"][k],
                                        float(np.linalg.norm(graph["translation_mm"][k])),
                                        graph["rotation_sigma" + sfx[0]][k], graph["translation_sigma" + sfx[1]][k])
        g_sd = None if graph is None else {
            "rotation_sigma_deg": graph["rotation_sigma_deg"][k], "translation_sigma_mm": graph["translation_sigma_mm"][k],
            "rotation_sigma_independent_deg": graph["rotation_sigma_independent_deg"][k],
            "translation_sigma_independent_mm": graph["translation_sigma_independent_mm"][k]}
        firm = c["bound_deg"] is not None and 2 * sr <= RIM_REFINE_DEG and 2 * st <= RIM_REFINE_MM
        g_firm = g is not None and 2 * g[3] <= RIM_REFINE_DEG and 2 * g[4] <= RIM_REFINE_MM
        pick = None
        direct = None if not firm else ("rims", c["T_correction"], c["rotation_deg"],
                                        float(np.linalg.norm(c["translation_mm"])), sr, st)
        g_ok = g_firm and graph["chi2"] <= GRAPH_MAX_CHI2
        if refine and GRAPH_FIRST and g_ok:
            # the pairs of views agree with one another and fix the view: the graph's pose, which
            # uses every pair's rims (view 0's among them), whether or not view 0's show it off
            pick = ("pose graph", g[0], g[1], g[2], g[3], g[4])
        elif refine and not shown_off:
            if g_firm and not firm:
                pick = ("pose graph", g[0], g[1], g[2], g[3], g[4])
            elif firm:
                pick = direct
        elif (refine and shown_off and firm and g_firm and graph["chi2"] <= GRAPH_MAX_CHI2
              and abs(g[1] - c["rotation_deg"]) <= RIM_REFINE_DEG
              and float(np.linalg.norm(graph["translation_mm"][k] - c["translation_mm"])) <= RIM_REFINE_MM):
            # the rims show the height images' pose off, and the rims of every pair of views agree
            # with view 0's: the view takes its rims' pose instead of refusing the scan (doubtful:
            # the two poses disagree by more than the tolerance)
            pick = ("rims and pose graph",) + direct[1:]
        if pick is not None:
            Tk = pick[1] @ np.asarray(T[k])
            moved = {"refined": True, "refined_from": pick[0], "refined_by_deg": pick[2], "refined_by_mm": pick[3],
                     "T_view0_from_view": Tk}
            if pick[0] != "rims":
                moved.update(graph_rotation_sigma_deg=g_sd["rotation_sigma_deg"],
                             graph_translation_sigma_mm=g_sd["translation_sigma_mm"],
                             graph_chi2=graph["chi2"], graph_pairs=graph["n_pairs"])
            c = pose_check(feats[0], feats[k], Tk, centre_xy=centre)
        off = None if c["translation_mm"] is None else float(np.linalg.norm(c["translation_mm"]))
        # the translation a shared end offset leaves unseen: |I - R_k| b (see SHARED_END_OFFSET_MM)
        Tk_now = np.asarray(moved.get("T_view0_from_view", T[k]))
        shared = 2.0 * abs(np.sin(0.5 * np.arctan2(Tk_now[1, 0], Tk_now[0, 0]))) * SHARED_END_OFFSET_MM
        bound_mm = None if c["bound_mm"] is None else off + 2.0 * float(np.hypot(c["translation_sigma_mm"], shared))
        info = {"n_rim_points": c["n_points"], "n_rim_features": c["n_features"],
                "rim_rotation_deg": c["rotation_deg"], "rim_rotation_sigma_deg": c["rotation_sigma_deg"],
                "rim_translation_mm": off, "rim_translation_sigma_mm": c["translation_sigma_mm"],
                "rim_chi2": c["chi2"], "circle_offset_mm": c["circle_offset_mm"],
                "circle_sigma_mm": c["circle_sigma_mm"], "bound_deg": c["bound_deg"], "bound_mm": bound_mm,
                "rim_bound_mm": c["bound_mm"], "shared_offset_sigma_mm": shared}
        why, refuse = [], False
        circ = c["circle_offset_mm"]
        if c["bound_deg"] is None and circ is not None and circ - 2 * c["circle_sigma_mm"] > max_translation_error_mm:
            firm_c = c["circle_sigma_mm"] <= REFUSE_MAX_SIGMA_MM
            why.append(f"its circular rim is {circ:.3f} mm (+-{c['circle_sigma_mm']:.3f}) off view 0's"
                       + ("" if firm_c else UNCERTAIN_NOTE))
            refuse |= max_translation_error_mm > 0 and firm_c
        elif c["bound_deg"] is None:
            why.append(f"no independent cue verifies its pose ({c['n_features']} rim features shared with view 0, "
                       f"{c['n_points']} points: too few to fix rotation and translation); the registration "
                       f"residual is the only evidence")
        else:
            # shown off: beyond the tolerance by more than two standard deviations (a tolerance of 0
            # turns that refusal off; the view is then doubtful); refused only where the check is
            # firm in that quantity (REFUSE_MAX_SIGMA_MM / _DEG), else doubtful
            firm_r = c["rotation_sigma_deg"] <= REFUSE_MAX_SIGMA_DEG
            firm_t = c["translation_sigma_mm"] <= REFUSE_MAX_SIGMA_MM
            if abs(c["rotation_deg"]) - 2 * c["rotation_sigma_deg"] > max_rotation_error_deg:
                why.append(f"its rims are turned {c['rotation_deg']:+.3f} deg (+-{c['rotation_sigma_deg']:.3f}) "
                           f"from view 0's" + ("" if firm_r else UNCERTAIN_NOTE))
                refuse |= max_rotation_error_deg > 0 and firm_r
            if off - 2 * c["translation_sigma_mm"] > max_translation_error_mm:
                why.append(f"its rims are {off:.3f} mm (+-{c['translation_sigma_mm']:.3f}) off view 0's"
                           + ("" if firm_t else UNCERTAIN_NOTE))
                refuse |= max_translation_error_mm > 0 and firm_t
            # at its consistent graph's pose, the graph's own bounds (the pairs' shared errors in
            # its standard deviations; at that pose its correction is 0) verify as view 0's rims do
            g_bd = g_bm = None
            if (GRAPH_VERIFIES and moved.get("refined_from") == "pose graph" and graph["chi2"] <= GRAPH_MAX_CHI2):
                g_bd = GRAPH_BOUND_SIGMAS * graph["rotation_sigma_deg"][k]
                g_bm = GRAPH_BOUND_SIGMAS * float(np.hypot(graph["translation_sigma_mm"][k], shared))
                info.update(graph_bound_deg=g_bd, graph_bound_mm=g_bm)
            if not why:
                if c["bound_deg"] > max_rotation_error_deg and not (g_bd is not None and g_bd <= max_rotation_error_deg):
                    why.append(f"rotation verified to {c['bound_deg']:.3f} deg only"
                               + ("" if g_bd is None else f" (by the pose graph to {g_bd:.3f})"))
                if bound_mm > max_translation_error_mm and not (g_bm is not None and g_bm <= max_translation_error_mm):
                    if c["translation_sigma_mm"] >= CUE_DEGENERATE_FACTOR * max(max_translation_error_mm, 1e-9):
                        # parallel features only (creases along the stripes, parallel rims): the
                        # rotation and the translation across them are fixed, not the one along them
                        why.append(f"translation not verified: the features shared with view 0 leave it free along "
                                   f"one direction (+-{c['translation_sigma_mm']:.0f} mm; parallel rims or creases only)")
                    else:
                        why.append(f"translation verified to {bound_mm:.3f} mm only"
                                   + ("" if g_bm is None else f" (by the pose graph to {g_bm:.3f})"))
            # the rims' pose is confirmed by the height images' only where the two agree within the
            # tolerance (two independent estimates; a bias all of one view's ends share is not in
            # the rims' standard deviation)
            if not why and moved["refined"]:
                if abs(moved["refined_by_deg"]) > max_rotation_error_deg:
                    why.append(f"its rims and its height images disagree by {abs(moved['refined_by_deg']):.3f} deg")
                if moved["refined_by_mm"] > max_translation_error_mm:
                    why.append(f"its rims and its height images disagree by {moved['refined_by_mm']:.3f} mm")
        ok = not why
        if g is not None:  # the graph's correction at the registration's pose (evidence; it verifies nothing)
            info["pose_graph"] = {"rotation_deg": g[1], "translation_mm": g[2], **g_sd, "chi2": graph["chi2"],
                                  "n_pairs": graph["n_pairs"]}
        out.append({**info, **moved, "verdict": "ok" if ok else "doubtful",
                    "reason": "verified within the tolerance" if ok else "; ".join(why), "refuse": refuse})
    return out


#: A view whose own main top face (:func:`fusedge.reconstruct.laser.registration.top_face`) lies
#: farther than this from view 0's is doubtful: the planar alignment used view 0's level for both.
TOP_FACE_LEVEL_TOL_MM = 0.5
#: Rim bounds this many times the tolerance or more verify nothing: the shared rims fix fewer
#: degrees of freedom than the pose has (one line, parallel lines, a circle alone).
CUE_DEGENERATE_FACTOR = 10.0


def _with_top_face_check(check: dict, reg, reg0) -> dict:
    """``check`` (a view's :func:`check_registration` entry), doubtful where view 0's main top face
    is not verified against the part's outline (:attr:`TopFace.verified`: the alignment then holds
    on a face too small to fix the pose) or the view's own top face lies at another height."""
    t0, tk = reg0.top_face, reg.top_face
    why = []
    if t0 is not None and not t0.verified:
        why.append(f"view 0's top face (at {t0.level_mm:.2f} mm) covers "
                   f"{100 * min(t0.footprint_share, t0.plane_share):.0f} % of the part's outline only: no horizontal "
                   f"face for the planar alignment to hold on")
    if t0 is not None and tk is not None and abs(tk.level_mm - t0.level_mm) > TOP_FACE_LEVEL_TOL_MM:
        why.append(f"its top face lies at {tk.level_mm:.2f} mm, view 0's at {t0.level_mm:.2f} mm")
    if not why:
        return check
    reason = "; ".join(why) if check["verdict"] == "ok" else check["reason"] + "; " + "; ".join(why)
    return {**check, "verdict": "doubtful", "reason": reason}


def _independent_cue(check: dict, k: int, max_rotation_error_deg: float, max_translation_error_mm: float) -> str:
    """What verifies view k's pose besides the registration residual: ``"reference"`` (view 0),
    ``"rims"`` (its rims verify it within the tolerance), ``"rims, weakly"`` (they bound it, more
    loosely than the tolerance), or ``"none: the registration residual is the only evidence"``
    (no shared rim features, or ones that fix fewer degrees of freedom than the pose has)."""
    if k == 0:
        return "reference"
    bd, bm = check.get("bound_deg"), check.get("bound_mm")
    if bd is None or bm is None:
        return "none: the registration residual is the only evidence"
    if (bd >= CUE_DEGENERATE_FACTOR * max(max_rotation_error_deg, 1e-9)
            or bm >= CUE_DEGENERATE_FACTOR * max(max_translation_error_mm, 1e-9)):
        return ("none: the rims shared with view 0 fix fewer degrees of freedom than the pose has; "
                "the registration residual is the only evidence")
    if bd <= max_rotation_error_deg and bm <= max_translation_error_mm and check["verdict"] == "ok":
        return "rims"
    return "rims, weakly"


#: A view where more than this fraction of the stripe's columns were ambiguous (a second line
#: about as bright, ``extract_stripe(ambiguity_ratio=)``) is named in a refusal as the likely cause.
AMBIGUOUS_NOTE_FRACTION = 0.5


def _ambiguity_note(stripe_stats: list | None, calib: LaserCalibration) -> str:
    """'' or, for a refusal, the views whose stripe columns were mostly ambiguous (a reflection as
    bright as the stripe in every column cannot be told from the stripe: those columns are dropped)."""
    bad = [(v.folder or str(k), st["n_ambiguous"] / st["n_columns"])
           for k, (v, st) in enumerate(zip(calib.views, stripe_stats or []))
           if st["n_columns"] and st["n_ambiguous"] > AMBIGUOUS_NOTE_FRACTION * st["n_columns"]]
    if not bad:
        return ""
    return ("; " + ", ".join(f"{name}: {100 * f:.0f} %" for name, f in bad)
            + " of the columns the stripe lit hold a second line about as bright (a reflection as bright as "
            "the stripe): there the stripe cannot be told from its reflection, and those columns were dropped")


def _column_counts(stripe_stats: list | None, k: int) -> dict | None:
    """View k's stripe columns over all its frames (``triangulate_views``' ``stripe_stats``) for
    ``result.json``: ``n_lit`` (columns with a stripe), ``n_ambiguous_dropped`` (of them, dropped:
    a second line about as bright, undecided), ``n_told_by_reflection`` (of them, kept: told from a
    reflection as bright as the stripe by the reflection model) and ``reflection_model`` (whether
    the model was learnt for any of the view's frames); None without the counts."""
    if not stripe_stats or k >= len(stripe_stats):
        return None
    st = stripe_stats[k]
    return {"n_lit": st["n_columns"], "n_ambiguous_dropped": st["n_ambiguous"],
            "n_told_by_reflection": st["n_reflection"], "reflection_model": st["n_reflection"] > 0}


def _step_note(steps: list, calib: LaserCalibration) -> str:
    """'' or, for a refusal, how far apart the stripes lie: the scan step on the platform per view
    (``scan_step``) and the frames per view -- a coarse scan is the usual cause."""
    got = [(st[1], len(v.frames)) for st, v in zip(steps, calib.views) if st is not None]
    if not got:
        return ""
    step, n = max(got)
    return (f"; the stripes lie {step:.2f} mm apart on the platform (scan step, {n} frames per view): "
            f"a finer scan (more frames) samples the part more densely")


def _nan_stat(f, a) -> float | None:
    a = a[np.isfinite(a)]
    return float(f(a)) if a.size else None
