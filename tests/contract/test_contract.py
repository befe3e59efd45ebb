"""The contract of every command on bad and edge-case inputs (tests/contract/battery.py lists them).

Each case runs the CLI in-process with the stages replaced by a tripwire (a refusal must come before
the work starts) and checks: the exit code, one line on stderr naming the file or the option, no
traceback, nothing written (the output absent, no file changed, no temporary file left).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
from battery import CASES, file_size_limit, make_inputs, snapshot, violations  # noqa: E402

#: The stage functions: a case refused before the work must not reach any of them.
STAGES = [
    "fusedge.measure.pipeline.measure_part", "fusedge.jobs.repeat.simulated_runs", "fusedge.fuse.pipeline.fuse_edge_maps",
    "fusedge.fuse.cloud.fuse_cloud_edge_maps", "fusedge.reconstruct.laser.pipeline.reconstruct_laser",
    "fusedge.reconstruct.fringe.pipeline.reconstruct_fringe", "fusedge.sim.plate.simulate_plate",
    "fusedge.sim.block.render_block_scene", "fusedge.sim.fringe.simulate_fringe", "fusedge.sim.laser.simulate_laser_scan",
    "fusedge.sim.calibration.simulate_camera_views", "fusedge.sim.calibration.sim_laser_calibration_files",
    "fusedge.geometry.transforms.fit_transform", "fusedge.jobs.calibrate.detect_board",
    "fusedge.sim.calibration.sim_fringe_calibration_files", "fusedge.batch.runner._client",
    "fusedge.reconstruct.fringe.pipeline.reconstruct_fringe_relative",
]


class WorkStarted(BaseException):
    """A stage was called: the refusal came after the work started."""


def run_cli(argv):
    """(exit code, stderr) of the CLI run in-process; stdout dropped."""
    from fusedge.cli.app import run

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run([str(a) for a in argv])
    return code, err.getvalue()


@pytest.fixture(scope="session")
def inputs(tmp_path_factory):
    return make_inputs(tmp_path_factory.mktemp("contract") / "in", lambda argv: run_cli(argv)[0])


@pytest.fixture(scope="session", autouse=True)
def _all_imported():
    """Every fusedge module imported before a tripwire is set: a module that binds a stage by name
    (``from fusedge.fuse.pipeline import fuse_edge_maps``) on its first import must bind the real
    one, or the tripwire would outlive the test in it."""
    import importlib
    import pkgutil

    import fusedge

    for m in pkgutil.walk_packages(fusedge.__path__, "fusedge."):
        importlib.import_module(m.name)


def _tripwire(monkeypatch):
    def stage(*a, **k):
        raise WorkStarted("the work started before the refusal")

    for target in STAGES:
        monkeypatch.setattr(target, stage)


@pytest.fixture
def tripwire(monkeypatch):
    _tripwire(monkeypatch)


def check(case, inputs, tmp):
    before = snapshot(inputs, tmp)
    try:
        code, err = run_cli(case.argv(inputs, tmp))
    except WorkStarted:
        return ["the work started before the refusal"]
    return violations(case, code, err, case.out_path(inputs, tmp), before, snapshot(inputs, tmp))


# --- the troubleshooting page lists every message the battery meets ---------------------------------------

PAGE = Path(__file__).resolve().parents[2] / "docs" / "troubleshooting-errors.md"


def _page_patterns(page: str) -> list:
    """The messages the page lists (the first column of its tables, the ``fusedge:`` lines of its
    examples) as regular expressions: ``...`` and the placeholders in capitals (``OUT``, ``FILE``,
    ``KEY``) match any text; a pattern that would match anything is dropped."""
    import re

    texts = []
    for line in page.splitlines():
        if line.startswith("| "):
            for a, b in re.findall(r"``+ ?(.+?) ?``+|`([^`]+)`", line.split(" | ")[0][2:]):
                texts.append(a or b)
        elif line.startswith("fusedge: "):
            texts.append(re.sub(r"^fusedge: (error|nothing measurable): ", "", line))
    out = []
    for t in texts:
        rx = "".join(".*" if tok == "..." else ".+?" if re.fullmatch(r"[A-Z][A-Z_]*", tok or "") else re.escape(tok)
                     for tok in re.split(r"(\.\.\.|\b[A-Z][A-Z_]*\b)", t))
        r = re.compile(rx)
        if not r.match("zzz qqq: any text at all"):
            out.append(r)
    return out


def documented(line: str, page: str) -> bool:
    """``line`` (``fusedge: error: ...``) is listed on the page: a message of its tables, or an option
    message (``--pitch must be ...``) of an option whose range the page's table gives."""
    import re

    msg = re.sub(r"^fusedge: (error|nothing measurable): ", "", line.strip())
    ranges = page.split("## Numbers and choices", 1)[1].split("\n## ", 1)[0]
    m = re.match(r"(--[a-z][a-z0-9-]*(?:/--[a-z]+)?)[: ]", msg)
    if m and f"`{m.group(1)}`" in ranges or m and any(f"`{o}`" in ranges for o in m.group(1).split("/")):
        return True
    return any(r.match(msg) for r in _page_patterns(page))


def test_the_page_check_can_fail():
    page = PAGE.read_text()
    assert documented("fusedge: error: /x/afile: --out must be a folder; this is an existing file", page)
    assert documented("fusedge: error: --pitch must be a number >= 0.001 and <= 100 mm, got 0.0001", page)
    assert not documented("fusedge: error: /x/y.png: the moon is in the wrong phase", page)
    assert not documented("fusedge: error: --no-such-option must be 3, got 4", page)


@pytest.mark.parametrize("case", [c for c in CASES if not c.heavy], ids=lambda c: c.id)
def test_bad_input_keeps_the_contract(case, inputs, tmp_path, monkeypatch):
    if case.before_work:
        _tripwire(monkeypatch)
    before = snapshot(inputs, tmp_path)
    try:
        code, err = run_cli(case.argv(inputs, tmp_path))
    except WorkStarted:
        pytest.fail("the work started before the refusal")
    assert violations(case, code, err, case.out_path(inputs, tmp_path), before, snapshot(inputs, tmp_path)) == []
    assert documented(err, PAGE.read_text()), f"docs/troubleshooting-errors.md does not list: {err.strip()}"


def test_refusals_come_before_the_heavy_imports(inputs, tmp_path):
    """Every refusal before the work happens before SciPy, scikit-image, matplotlib, Dask's
    distributed, Jinja2 ... are imported (battery.HEAVY_LIBRARIES): the issue's "fails in <= 3 s"
    checked by what is imported, whatever the machine's load (benchmarks/contract_battery.py times it)."""
    import json
    import subprocess

    here = Path(__file__).resolve().parent
    code = ("import json, sys; from pathlib import Path; sys.path.insert(0, sys.argv[1]); "
            "from battery import refusals_needing_heavy_imports as probe; "
            "print(json.dumps(probe(Path(sys.argv[2]), Path(sys.argv[3]))))")
    p = subprocess.run([sys.executable, "-c", code, str(here), str(inputs), str(tmp_path)], capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []


def test_every_command_is_in_the_battery():
    """Every command of the CLI has at least one bad-input case."""
    from fusedge.cli.app import app
    from typer.main import get_command

    def walk(cmd, words):
        subs = getattr(cmd, "commands", None)
        if not subs:
            yield " ".join(words)
            return
        for name, sub in subs.items():
            yield from walk(sub, words + [name])

    commands = set(walk(get_command(app), []))
    covered = {" ".join(w for w in c.args[:3] if not w.startswith(("-", "{"))) for c in CASES}
    missing = [cmd for cmd in commands if not any(cv == cmd or cv.startswith(cmd + " ") for cv in covered)]
    allowed = {"calibrate extrinsics", "calibrate laser", "sim calibration extrinsics"}  # see test_calibrate_outputs
    assert sorted(set(missing) - allowed) == []


# --- numbers by property: any value out of an option's range is refused, naming the option --------------

NUMERIC = [  # (command line without the option, option, low, high, low allowed, high allowed)
    (("sim", "block"), "--range-px-mm", 0.05, 10, True, True),
    (("sim", "fringe"), "--blur", 0, 20, True, True),
    (("sim", "fringe"), "--noise-gl", 0, 255, True, True),
    (("sim", "laser"), "--place-mm", 0, 50, True, True),
    (("sim", "plate"), "--background-level", 0, 1.6, True, True),
    (("reconstruct", "laser", "{in}/laser", "--calib", "{in}/laser/laser.json"), "--pitch", 0.001, 100, True, True),
    (("reconstruct", "fringe", "{in}/fringe", "--calib", "{in}/fringe/FRINGE.json"), "--max-order-residual", 0, 0.5,
     False, True),
    (("fuse", "--range", "{in}/block/range.tiff", "--intensity", "{in}/block/intensity.png"), "--label-tol-px", 0,
     100, False, True),
]


def _outside(lo, hi, lo_ok, hi_ok):
    below = st.floats(max_value=lo, exclude_max=lo_ok, allow_nan=False, allow_infinity=True)
    above = st.floats(min_value=hi, exclude_min=hi_ok, allow_nan=False, allow_infinity=True)
    return st.one_of(below, above, st.just(math.nan))


@pytest.mark.parametrize("base, opt, lo, hi, lo_ok, hi_ok", NUMERIC, ids=[n[1] + " " + n[0][1] for n in NUMERIC])
def test_out_of_range_numbers_are_refused(base, opt, lo, hi, lo_ok, hi_ok, inputs, tmp_path_factory, monkeypatch):
    from battery import Case

    _tripwire(monkeypatch)

    @settings(max_examples=12, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(_outside(lo, hi, lo_ok, hi_ok))
    def prop(v):
        tmp = tmp_path_factory.mktemp("num")
        case = Case(f"{opt}={v!r}", (*base, "--out", "{tmp}/out", opt, repr(v) if math.isfinite(v) else str(v)),
                    names=opt)
        assert check(case, inputs, tmp) == []

    prop()


# --- a full disk (a file-size limit: "File too large"), a previous result left untouched ----------------


@pytest.mark.parametrize("argv", [
    ("sim", "plate", "--image-size", 400, 300),
    ("sim", "fringe", "--image-size", 160, 120),
    ("sim", "laser", "--views", 1, "--frames", 3, "--width", 160, "--height", 120),
    ("sim", "block"),
], ids=lambda a: " ".join(map(str, a[:2])))
def test_full_disk_leaves_nothing(argv, tmp_path):
    out = tmp_path / "out"
    with file_size_limit(20_000):
        code, err = run_cli([*argv, "--out", out])
    assert code == 2 and ("File too large" in err or "short write" in err) and len(err.splitlines()) == 1
    assert str(out) in err
    assert os.listdir(tmp_path) == []  # no output folder, no staging folder


def test_full_disk_leaves_the_previous_result_untouched(inputs, tmp_path):
    out = tmp_path / "out"
    argv = ["measure", "--image", inputs / "plate/image.png", "--cloud", inputs / "plate/cloud.ply",
            "--calib", inputs / "plate/calib.json", "--out", out]
    assert run_cli(argv)[0] == 0
    before = snapshot(tmp_path)
    old = (out / "result.json").read_bytes()
    with file_size_limit(1000):  # result.json is larger: its write fails after overlay.png's
        code, err = run_cli(argv)
    assert code == 2 and "File too large" in err and len(err.splitlines()) == 1
    assert snapshot(tmp_path) == before and (out / "result.json").read_bytes() == old


def test_a_rerun_replaces_the_result_whole(inputs, tmp_path):
    """A second run into the same folder: the new files replace the old ones, other files stay."""
    out = tmp_path / "out"
    argv = ["sim", "plate", "--image-size", 400, 300, "--out", out]
    assert run_cli([*argv, "--seed", 1])[0] == 0
    (out / "notes.txt").write_text("mine")
    first = (out / "truth.json").read_text()
    assert run_cli([*argv, "--seed", 2])[0] == 0
    assert (out / "truth.json").read_text() != first and (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder left


def test_calibrate_outputs_are_checked_before_the_work(inputs, tmp_path, tripwire):
    """calibrate extrinsics / laser and sim calibration extrinsics: the output checked first."""
    from battery import Case

    for args in [("calibrate", "extrinsics", "{in}/plate", "--camera", "{in}/plate/calib.json", "--out", "{in}/plate"),
                 ("calibrate", "laser", "{in}/plate", "--camera", "{in}/plate/calib.json", "--board", "{in}/board.toml",
                  "--frames", "3", "--out", "{in}/afile/x.json"),
                 ("sim", "calibration", "extrinsics", "--views", "0", "--out", "{tmp}/out")]:
        case = Case(" ".join(args[:2]), args, names="--out" if args[-1] == "{in}/plate" else
                    ("afile" if "afile/x" in args[-1] else "--views"), out=None)
        assert check(case, inputs, tmp_path) == [], args


# --- the layer itself -------------------------------------------------------------------------------


def test_settings_schema_covers_every_measure_setting():
    from dataclasses import fields

    from fusedge.fuse.icp2d import ICP_MODELS
    from fusedge.fuse.pipeline import MODEL_PRIORS, FusionOptions
    from fusedge.measure.config import MeasureConfig
    from fusedge.validate import FUSION_OPTIONS, MEASURE_SETTINGS

    assert set(MEASURE_SETTINGS) == {f.name for f in fields(MeasureConfig)}
    assert set(FUSION_OPTIONS) == {f.name for f in fields(FusionOptions)}
    assert FUSION_OPTIONS["icp_model"].choices == ICP_MODELS
    assert FUSION_OPTIONS["model"].choices == MODEL_PRIORS


def test_api_gets_the_same_checks(inputs, tmp_path):
    """The file-level jobs refuse what the CLI refuses, naming the argument."""
    import fusedge
    from fusedge.errors import InputError
    from fusedge.jobs.sim import sim_laser_files
    from fusedge.measure.config import MeasureConfig

    with pytest.raises(InputError, match="`image_size`"):
        sim_laser_files(tmp_path / "l", image_size=(20000, 20000))
    with pytest.raises(InputError, match="`max_grid_cells`"):
        MeasureConfig(max_grid_cells=0)
    with pytest.raises(InputError, match="must be a folder"):
        fusedge.measure_files(inputs / "plate/image.png", inputs / "plate/cloud.ply", inputs / "plate/calib.json",
                              inputs / "afile")
    assert os.listdir(tmp_path) == []


def test_number_rule():
    from fusedge.errors import InputError
    from fusedge.validate import number

    assert number(3, "n", integer=True, ge=1) == 3 and number(2.0, "n", integer=True) == 2
    assert number(0.5, "x", gt=0, le=0.5) == 0.5 and number(None, "x", optional=True) is None
    for bad, kw in [(math.nan, {}), (math.inf, {}), (True, {}), ("1", {}), (2.5, {"integer": True}), (0, {"gt": 0}),
                    (0.6, {"le": 0.5})]:
        with pytest.raises(InputError, match="`x` must be"):
            number(bad, "x", **kw)


def test_library_noise_is_folded_into_the_one_line(inputs, capfd):
    """libpng's own message on stderr ends up in fusedge's one line, not before it."""
    from fusedge.cli.app import run

    code = run(["fuse", "--range", str(inputs / "block/range.tiff"), "--intensity", str(inputs / "badcrc.png"),
                "--out", str(inputs / "nowhere")])
    err = capfd.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("fusedge: error:") and "libpng" in err


def test_memory_size_reads_sizes_as_dask_does():
    from dask.utils import parse_bytes

    from fusedge.errors import InputError
    from fusedge.validate import memory_size

    for v in ("2GiB", "500MB", "4e9", "1.5 GB"):
        assert memory_size(v, "--memory-limit") == parse_bytes(v)
    for bad in ("lots", "0", "-1GB", "", "50MB"):
        with pytest.raises(InputError, match="--memory-limit must be a size of at least 100.0 MB"):
            memory_size(bad, "--memory-limit")
