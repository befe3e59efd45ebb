"""The contract battery: bad and edge-case inputs for every command, and the contract they must keep.

The contract (docs/troubleshooting-errors.md): exit 2 for bad input (3: nothing measurable), one line
on stderr that starts with ``fusedge:`` and names the file or the option, no traceback, nothing
written (the output path absent afterwards, no temporary file left), and a refusal before the work
starts. Used by ``tests/contract/`` (in-process, with the stages replaced by a tripwire) and by
``benchmarks/contract_battery.py`` (as subprocesses, with the heavy cases and the timings).

Paths in a case's arguments: ``{in}`` is the folder of simulated inputs (:func:`make_inputs`),
``{tmp}`` the case's own empty folder.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Case:
    id: str
    args: tuple                 # the command line, with {in} and {tmp}
    code: int = 2               # the exit code expected
    names: str = ""             # a text the one line must contain (the option or the file)
    out: str | None = "{tmp}/out"  # must not exist afterwards (None: nothing to check)
    before_work: bool = True    # refused before the stage starts
    heavy: bool = False         # benchmark only
    tags: tuple = field(default_factory=tuple)

    def argv(self, inputs: Path, tmp: Path) -> list[str]:
        return [a.replace("{in}", str(inputs)).replace("{tmp}", str(tmp)) for a in self.args]

    def out_path(self, inputs: Path, tmp: Path) -> Path | None:
        return None if self.out is None else Path(self.out.replace("{in}", str(inputs)).replace("{tmp}", str(tmp)))


def _cli(*words) -> tuple:
    return tuple(str(w) for w in words)


PLATE = ("--image", "{in}/plate/image.png", "--cloud", "{in}/plate/cloud.ply", "--calib", "{in}/plate/calib.json")
FUSE_RANGE = ("--range", "{in}/block/range.tiff", "--intensity", "{in}/block/intensity.png")
LASER = ("reconstruct", "laser", "{in}/laser", "--calib", "{in}/laser/laser.json")
FRINGE = ("reconstruct", "fringe", "{in}/fringe", "--calib", "{in}/fringe/FRINGE.json")
NAN, INF = "nan", "inf"


def _cases() -> list[Case]:
    c: list[Case] = []
    add = c.append
    # --- usage: typer's errors on one line -----------------------------------------------------------
    add(Case("usage-missing-option", _cli("measure", "--image", "{in}/plate/image.png", "--out", "{tmp}/out"),
             names="--cloud"))
    add(Case("usage-unknown-option", _cli("sim", "plate", "--out", "{tmp}/out", "--bogus", 1), names="--bogus"))
    add(Case("usage-not-an-int", _cli("sim", "plate", "--out", "{tmp}/out", "--seed", "many"), names="--seed"))
    add(Case("usage-not-a-float", _cli("fuse", *FUSE_RANGE, "--out", "{tmp}/out", "--label-tol-px", "x"),
             names="--label-tol-px"))
    add(Case("usage-missing-argument", _cli("reconstruct", "laser", "--calib", "x.json", "--out", "{tmp}/out"),
             names="SCAN_DIR"))
    # --- output paths: an existing file, a path under a file ----------------------------------------------
    outs = {
        "measure": _cli("measure", *PLATE),
        "repeat-sim": _cli("repeat", "--sim", 3, "--runs", 2, "--image-size", 800, 600),
        "fuse": _cli("fuse", *FUSE_RANGE),
        "sim-plate": _cli("sim", "plate"),
        "sim-block": _cli("sim", "block"),
        "sim-fringe": _cli("sim", "fringe", "--image-size", 160, 120),
        "sim-laser": _cli("sim", "laser", "--views", 1, "--frames", 4),
        "sim-calibration-camera": _cli("sim", "calibration", "camera", "--views", 2),
        "reconstruct-laser": _cli(*LASER),
        "reconstruct-fringe": _cli(*FRINGE),
        "demo": _cli("demo"),
        "sim-calibration-fringe": _cli("sim", "calibration", "fringe", "--views", 3),
        "batch": _cli("batch", "{in}/one"),
    }
    for name, args in outs.items():
        add(Case(f"{name}-out-is-a-file", (*args, "--out", "{in}/afile"), names="afile", out=None))
        add(Case(f"{name}-out-under-a-file", (*args, "--out", "{in}/afile/sub"), names="afile", out=None))
    add(Case("calibrate-camera-out-is-a-folder", _cli("calibrate", "camera", "{in}/plate/image.png", "--square-mm", 5,
                                                      "--pattern", "9x6", "--out", "{in}/plate"),
             names="--out", out=None))
    add(Case("calibrate-camera-out-under-a-file", _cli("calibrate", "camera", "{in}/plate/image.png", "--square-mm", 5,
                                                       "--pattern", "9x6", "--out", "{in}/afile/cam.json"),
             names="afile", out=None))
    CAL_FRINGE = ("calibrate", "fringe", "{in}/plate", "{in}/plate", "{in}/plate", "--board", "{in}/board.toml")
    add(Case("calibrate-fringe-out-is-a-folder", _cli(*CAL_FRINGE, "--out", "{in}/plate"), names="--out", out=None))
    add(Case("calibrate-fringe-out-under-a-file", _cli(*CAL_FRINGE, "--out", "{in}/afile/FRINGE.json"), names="afile",
             out=None))
    add(Case("calibrate-fringe-report-dir-is-a-file", _cli(*CAL_FRINGE, "--report-dir", "{in}/afile"),
             names="afile", out=None))
    add(Case("calibrate-fringe-missing-view", _cli("calibrate", "fringe", "{tmp}/nothere", "{in}/plate", "{in}/plate",
                                                   "--board", "{in}/board.toml", "--out", "{tmp}/out"), names="nothere"))
    for opt, v in (("--radial", 9), ("--bootstrap", -1), ("--gamma", 9), ("--gamma", "lots"), ("--axis", "z")):
        add(Case(f"calibrate-fringe{opt}={v}", _cli(*CAL_FRINGE, "--out", "{tmp}/out", opt, v), names=opt))
    add(Case("batch-missing-manifest", _cli("batch", "{tmp}/nothere.csv", "--out", "{tmp}/out"), names="nothere.csv"))
    for opt, v in (("--workers", 0), ("--memory-limit", "lots"), ("--memory-limit", "0")):
        add(Case(f"batch{opt}={v}", _cli("batch", "{in}/one", "--out", "{tmp}/out", opt, v), names=opt))
    # --- numbers: type, finite, range, unit ---------------------------------------------------------------
    num = [
        ("measure", _cli("measure", *PLATE), "--cloud-scale", (0, -1, NAN, INF)),
        ("repeat", _cli("repeat", "--sim", 3), "--runs", (1, 0, -5)),
        ("repeat", _cli("repeat", "--sim", 3, "--runs", 2), "--sim", (-1,)),
        ("fuse", _cli("fuse", *FUSE_RANGE), "--min-step-mm", (-5, 0, NAN, INF)),
        ("fuse", _cli("fuse", *FUSE_RANGE), "--label-tol-px", (0, -1, NAN)),
        ("fuse", _cli("fuse", "--range", "{in}/block/range.tiff", "--intensity", "{in}/block/intensity.png"),
         "--depth-scale", (0, -1, NAN)),
        ("sim-plate", _cli("sim", "plate"), "--seed", (-1,)),
        ("sim-plate", _cli("sim", "plate"), "--background-level", (-0.1, 5, NAN)),
        ("sim-block", _cli("sim", "block"), "--range-px-mm", (0, -1, NAN, 100)),
        ("sim-fringe", _cli("sim", "fringe"), "--phase-noise-mm", (-0.01, 0, NAN)),
        ("sim-fringe", _cli("sim", "fringe"), "--steps", (2, 0, 1000)),
        ("sim-fringe", _cli("sim", "fringe"), "--noise-gl", (-1, NAN, INF)),
        ("sim-fringe", _cli("sim", "fringe"), "--blur", (-1, NAN)),
        ("sim-fringe", _cli("sim", "fringe"), "--mm-per-px", (0, NAN, 5)),
        ("sim-fringe", _cli("sim", "fringe"), "--periods", ("16,nan", "16,-3", "many")),
        ("sim-fringe", _cli("sim", "fringe"), "--gamma", ("0", "nan", "-2")),
        ("sim-fringe", _cli("sim", "fringe"), "--table-albedo", (-1, NAN, 3)),
        ("sim-laser", _cli("sim", "laser"), "--frames", (1, 0, 100000)),
        ("sim-laser", _cli("sim", "laser"), "--views", (0, 5)),
        ("sim-laser", _cli("sim", "laser"), "--place-deg", (-1, NAN, INF)),
        ("sim-laser", _cli("sim", "laser"), "--place-mm", (-1, NAN)),
        ("sim-calibration-camera", _cli("sim", "calibration", "camera"), "--views", (0, -1, 10**6)),
        ("sim-calibration-laser", _cli("sim", "calibration", "laser"), "--frames", (1, 10**6)),
        ("sim-calibration-fringe", _cli("sim", "calibration", "fringe"), "--views", (0, -1)),
        ("sim-calibration-fringe", _cli("sim", "calibration", "fringe"), "--mm-per-px", (0, NAN, 5)),
        ("sim-calibration-fringe", _cli("sim", "calibration", "fringe"), "--ramp", (1, -1, 1000)),
        ("sim-block", _cli("sim", "block"), "--range-scale", (0, -1, NAN)),
        ("reconstruct-laser", _cli(*LASER), "--pitch", (0, -0.5, 0.0001, NAN, INF)),
        ("reconstruct-laser", _cli(*LASER), "--platform-threshold", (-1, NAN)),
        ("reconstruct-laser", _cli(*LASER), "--workers", (0, -2)),
        ("reconstruct-laser", _cli(*LASER), "--max-registration-rms", (-1, NAN, INF)),
        ("reconstruct-laser", _cli(*LASER), "--max-rotation-error", (-1, NAN)),
        ("reconstruct-laser", _cli(*LASER), "--max-translation-error", (-1, INF)),
        ("reconstruct-fringe-relative", _cli("reconstruct", "fringe", "{in}/fringe", "--frames", "p0016_s*.png"), "--gamma",
         (0, -1, NAN)),
        ("reconstruct-fringe", _cli(*FRINGE), "--min-modulation", (-1, NAN)),
        ("reconstruct-fringe", _cli(*FRINGE), "--max-order-residual", (0, 0.9, NAN)),
        ("reconstruct-fringe", _cli(*FRINGE), "--edge-px", (-1,)),
        ("fit-transform", _cli("fit-transform", "{in}/pairs.csv"), "--threshold", (-1, 0, NAN)),
        ("demo", _cli("demo"), "--seed", (-1,)),
        ("calibrate-camera", _cli("calibrate", "camera", "{in}/plate/image.png", "--pattern", "9x6"), "--square-mm",
         (0, -5, NAN)),
    ]
    for name, args, opt, values in num:
        for v in values:
            a = (*args, opt, v) if name.startswith("fit-transform") or name.startswith("calibrate") else \
                (*args, "--out", "{tmp}/out", opt, v)
            add(Case(f"{name}{opt}={v}", tuple(map(str, a)), names=opt, tags=("number",)))
    # --- choices ------------------------------------------------------------------------------------------
    for name, args, opt in [("measure", _cli("measure", *PLATE), "--mode"), ("measure", _cli("measure", *PLATE), "--edges3d"),
                            ("fuse", _cli("fuse", *FUSE_RANGE), "--icp-model"), ("fuse", _cli("fuse", *FUSE_RANGE), "--icp-metric"),
                            ("fuse", _cli("fuse", *FUSE_RANGE), "--correspondence"),
                            ("sim-plate", _cli("sim", "plate"), "--texture"), ("sim-plate", _cli("sim", "plate"), "--background"),
                            ("repeat", _cli("repeat", "--sim", 3, "--runs", 2), "--texture"),
                            ("reconstruct-laser", _cli(*LASER), "--stripe"), ("reconstruct-laser", _cli(*LASER), "--icp"),
                            ("reconstruct-fringe", _cli(*FRINGE), "--unwrap"), ("fuse", _cli("fuse", *FUSE_RANGE), "--model"),
                            ("sim-block", _cli("sim", "block"), "--range-format"),
                            ("sim-block", _cli("sim", "block"), "--range-file")]:
        # (sim plate's choices are checked by the first lines of the simulator itself: no tripwire there)
        add(Case(f"{name}{opt}=bogus", (*args, "--out", "{tmp}/out", opt, "bogus"), names=opt, tags=("choice",),
                 before_work=name != "sim-plate"))
    # --- memory bounds ------------------------------------------------------------------------------------
    add(Case("sim-laser-huge-image", _cli("sim", "laser", "--out", "{tmp}/out", "--width", 20000, "--height", 20000),
             names="--width/--height"))
    add(Case("sim-plate-huge-image", _cli("sim", "plate", "--out", "{tmp}/out", "--image-size", 20000, 20000),
             names="--image-size"))
    add(Case("sim-fringe-huge-image", _cli("sim", "fringe", "--out", "{tmp}/out", "--image-size", 16000, 16000),
             names="--image-size"))
    add(Case("repeat-huge-image", _cli("repeat", "--sim", 3, "--runs", 2, "--out", "{tmp}/out", "--image-size", 99999, 10),
             names="--image-size"))
    add(Case("reconstruct-laser-pitch-memory", _cli(*LASER, "--out", "{tmp}/out", "--pitch", 0.002), names="--pitch"))
    # --- recipes: the [settings] schema and the characteristics ---------------------------------------------
    for i, (key, val) in enumerate([("max_grid_cells", "0"), ("outlier_std_ratio", "-1"), ("max_grid_cells", '"many"'),
                     ("roi_inner_mm", "nan"), ("smoothing_sigma_px", "inf"), ("mode", "1"), ("no_such_key", "1"),
                     ("max_normal_angle_deg", "180"), ("min_hole_diameter_mm", "30"), ("lateral_resolution_mm", "0"),
                     ("step_radius_cells", "2.5")]):
        add(Case(f"recipe-settings-{key}={val}", _cli("measure", *PLATE, "--out", "{tmp}/out", "--recipe",
                                                      f"{{in}}/recipes/settings{i}.toml"),
                 names=key, tags=("recipe", f"[settings]\n{key} = {val}\n")))
    for i, (body, key) in enumerate([("[[holes]]\ndiameter_mm = -2\ntolerance_mm = 0.02\n", "diameter_mm"),
                                     ("[[holes]]\ndiameter_mm = 3.5\ntolerance_mm = -0.02\n", "tolerance_mm"),
                                     ("[[holes]]\ndiameter_mm = 3.5\ntolerance_mm = nan\n", "tolerance_mm")]):
        add(Case(f"recipe-holes{i}-{key}", _cli("measure", *PLATE, "--out", "{tmp}/out", "--recipe",
                                               f"{{in}}/recipes/holes{i}.toml"),
                 names=key, tags=("recipe", body)))
    # --- inputs ---------------------------------------------------------------------------------------------
    add(Case("measure-missing-image", _cli("measure", "--image", "{in}/nothere.png", *PLATE[2:], "--out", "{tmp}/out"),
             names="nothere.png"))
    add(Case("measure-corrupt-png", _cli("measure", "--image", "{in}/badcrc.png", *PLATE[2:], "--out", "{tmp}/out"),
             names="badcrc.png"))
    add(Case("fuse-corrupt-png", _cli("fuse", "--range", "{in}/block/range.tiff", "--intensity", "{in}/badcrc.png",
                                      "--out", "{tmp}/out"), names="badcrc.png"))
    add(Case("fuse-all-black", _cli("fuse", "--range", "{in}/block/range.tiff", "--intensity", "{in}/black.png",
                                    "--out", "{tmp}/out"), code=3, names="nothing to align"))
    add(Case("repeat-manifest-one-capture", _cli("repeat", "--manifest", "{in}/one", "--out", "{tmp}/out"), names="one"))
    add(Case("fit-transform-overflow", _cli("fit-transform", "{in}/big.csv"), names="big.csv", out=None))
    add(Case("report-missing-folder", _cli("report", "{tmp}/nothere"), names="nothere", out=None))
    add(Case("reconstruct-laser-missing-scan", _cli("reconstruct", "laser", "{tmp}/nothere", "--calib",
                                                    "{in}/laser/laser.json", "--out", "{tmp}/out"), names="nothere"))
    add(Case("reconstruct-fringe-missing-calib", _cli("reconstruct", "fringe", "{in}/fringe", "--calib",
                                                      "{tmp}/FRINGE.json", "--out", "{tmp}/out"), names="FRINGE.json"))
    # --- statistics on too little data (after the work: the captures are measured first) --------------------
    add(Case("repeat-manifest-one-measurable", _cli("repeat", "--manifest", "{in}/one_measurable", "--out", "{tmp}/out"),
             code=3, names="at least 2", before_work=False, heavy=True))
    return c


CASES = _cases()


def make_inputs(root: Path, run) -> Path:
    """Write the battery's simulated inputs into ``root`` with ``run(argv) -> exit code`` (the CLI)."""
    import cv2
    import numpy as np

    root.mkdir(parents=True, exist_ok=True)
    for argv in (["sim", "plate", "--seed", "3", "--texture", "plain", "--image-size", "800", "600", "--out", root / "plate"],
                 ["sim", "block", "--out", root / "block"],
                 # (320 x 240: at 160 x 120 the 12 stripes are too coarse for the height map's
                 # trust check, and `reconstruct laser` refuses the scan with exit 3)
                 ["sim", "laser", "--views", "1", "--frames", "12", "--width", "320", "--height", "240", "--out",
                  root / "laser"],
                 ["sim", "fringe", "--image-size", "160", "120", "--out", root / "fringe"]):
        code = run([str(a) for a in argv])
        assert code == 0, f"making the battery's inputs: {argv}: exit {code}"
    (root / "afile").write_text("a plain file\n")
    (root / "board.toml").write_text('[board]\nkind = "checkerboard"\ninner_corners = [9, 6]\nsquare_mm = 5\n')
    cv2.imwrite(str(root / "black.png"), np.zeros((600, 800), np.uint8))
    ok, buf = cv2.imencode(".png", (np.random.default_rng(0).random((60, 80)) * 255).astype(np.uint8))
    b = bytearray(buf.tobytes())
    i = b.find(b"IDAT")
    b[i + 30] ^= 0xFF  # a flipped byte in the compressed data: libpng's "incorrect data check"
    (root / "badcrc.png").write_bytes(bytes(b))
    (root / "pairs.csv").write_text("x,y,x_prime,y_prime\n0,0,1,1\n10,0,11,1\n0,10,1,11\n10,10,11,11\n")
    (root / "big.csv").write_text("x,y,x_prime,y_prime\n0,0,1,1\n1e300,0,2e300,1\n0,1e300,1,2e300\n1e300,1e300,3,3\n")
    shutil.copytree(root / "plate", root / "one" / "c0")
    # one measurable capture and one without a hole (a blank image): measured, then too little data
    shutil.copytree(root / "plate", root / "one_measurable" / "c0")
    shutil.copytree(root / "plate", root / "one_measurable" / "c1")
    cv2.imwrite(str(root / "one_measurable" / "c1" / "image.png"), np.full((600, 800), 128, np.uint8))
    (root / "recipes").mkdir()
    for case in CASES:
        if "recipe" in case.tags:
            body = case.tags[1]
            if "[[holes]]" not in body:
                body += "\n[[holes]]\ndiameter_mm = 3.5\ntolerance_mm = 0.02\n"
            Path(case.argv(root, root)[-1]).write_text(body)
    return root


@contextmanager
def file_size_limit(n_bytes: int):
    """A full disk for this process and its children: files larger than ``n_bytes`` cannot be
    written (``RLIMIT_FSIZE``: the write fails with "File too large")."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def snapshot(*folders: Path) -> dict:
    """Every file and folder under ``folders`` with its size and mtime (to tell what a run changed)."""
    out = {}
    for f in folders:
        for cur, dirs, files in os.walk(f):
            for n in dirs + files:
                p = Path(cur) / n
                st = p.stat()
                out[str(p)] = (st.st_size, st.st_mtime_ns) if p.is_file() else None
    return out


def violations(case: Case, code: int, err: str, out_path: Path | None, before: dict, after: dict) -> list[str]:
    """What in one run broke the contract (empty: kept it)."""
    bad = []
    if "Traceback" in err:
        bad.append("traceback")
    if code != case.code:
        bad.append(f"exit {code}, expected {case.code}")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if len(lines) != 1:
        bad.append(f"{len(lines)} lines on stderr")
    elif not lines[0].startswith("fusedge"):
        bad.append("the line does not start with 'fusedge'")
    if case.names and case.names not in err:
        bad.append(f"does not name {case.names!r}")
    if out_path is not None and out_path.exists():
        bad.append(f"partial output: {out_path} exists")
    if before != after:
        changed = sorted(set(after) ^ set(before)) or [k for k in after if after[k] != before.get(k)]
        bad.append(f"partial output: {changed[:3]} changed")
    return bad


#: Libraries a refusal must not wait for (each takes 0.3-3 s to import): a bad option or path is
#: refused before any of them loads. NumPy, OpenCV and dask.utils (reading inputs, sizes) may load.
HEAVY_LIBRARIES = ("scipy", "skimage", "matplotlib", "distributed", "trimesh", "jinja2", "sklearn", "numba",
                   "pandas", "pyarrow", "small_gicp")


def refusals_needing_heavy_imports(inputs: Path, tmp_root: Path) -> list[str]:
    """Run every light before-the-work case in this process with :data:`HEAVY_LIBRARIES` blocked and
    return the cases whose refusal needed one (``"case-id: scipy via jobs/measure.py:14 > ..."``).

    Must run in a fresh interpreter (the libraries not imported yet): ``tests/contract`` starts one.
    """
    import contextlib
    import importlib.abc
    import io
    import sys
    import traceback

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in HEAVY_LIBRARIES:
                raise ImportError(f"{name} (blocked)")
            return None

    loaded = [m for m in HEAVY_LIBRARIES if m in sys.modules]
    if loaded:
        raise RuntimeError(f"run in a fresh interpreter: {loaded} already imported")
    sys.meta_path.insert(0, Block())
    from fusedge.cli.app import run

    bad = []
    for case in CASES:
        if case.heavy or not case.before_work:
            continue
        tmp = tmp_root / case.id
        tmp.mkdir(parents=True, exist_ok=True)
        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                run(case.argv(inputs, tmp))
        except ImportError as e:
            where = [f"{f.filename.split('fusedge' + os.sep)[-1]}:{f.lineno}" for f in traceback.extract_tb(e.__traceback__)
                     if f"{os.sep}fusedge{os.sep}" in f.filename]
            bad.append(f"{case.id}: {e} via {' > '.join(where[-4:])}")
    return bad
