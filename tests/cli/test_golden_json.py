"""The JSON every command writes and prints, byte for byte against stored files (timings excluded).

Each case runs one command in-process on small simulated inputs and compares every JSON it writes
(result.json, repeat.json) and its ``--json`` standard output with ``tests/cli/golden/<case>.<name>.json``.
Two things are checked: the file is exactly ``json.dumps(obj, indent=2)`` of what it holds (the bytes,
not only the values), and that text equals the stored one after the temporary folder is replaced by
``$ROOT`` and every timing value (keys in ``TIMING_KEYS``, and everything under them) by ``null``.

A change of a stage that changes its output on purpose regenerates the files with
``FUSEDGE_GOLDEN=regen .venv/bin/python -m pytest tests/cli/test_golden_json.py`` (then review the diff).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"
REGEN = os.environ.get("FUSEDGE_GOLDEN") == "regen"
TIMING_KEYS = {"timing_ms"}


def _mask_timing(obj):
    if isinstance(obj, dict):
        return {k: (_null_all(v) if k in TIMING_KEYS else _mask_timing(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_mask_timing(v) for v in obj]
    return obj


def _null_all(obj):
    if isinstance(obj, dict):
        return {k: _null_all(v) for k, v in obj.items()}
    return None


def normalise(text: str, root: Path) -> str:
    """The JSON text with the run's folder as ``$ROOT`` and timings as null; checks the bytes first."""
    obj = json.loads(text)
    assert text == json.dumps(obj, indent=2) + "\n", "not the canonical json.dumps(indent=2) text"
    masked = json.dumps(_mask_timing(obj), indent=2) + "\n"
    return masked.replace(json.dumps(str(root))[1:-1], "$ROOT")


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("golden")


@pytest.fixture(scope="module")
def run_cli():
    """Run the CLI in-process, capturing stdout (module-scoped sibling of the ``cli`` fixture)."""
    import contextlib
    import io

    from fusedge.cli.app import run

    def _run(*args):
        buf, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
            code = run([str(a) for a in args])
        assert code in (0, 1), f"{args}: exit {code}: {err.getvalue()}"
        return buf.getvalue()

    return _run


@pytest.fixture(scope="module")
def inputs(root, run_cli, block_cloud):
    """Simulated inputs shared by the cases (written by the ``sim`` commands, whose JSON is a case too)."""
    d = root / "in"
    out = {"sim_plate": run_cli("sim", "plate", "--seed", 3, "--texture", "plain", "--image-size", 800, 600,
                                "--out", d / "plate", "--json")}
    run_cli("sim", "plate", "--seed", 3, "--texture", "plain", "--image-size", 800, 600, "--noise-seed", 7,
            "--out", d / "captures" / "c1")
    (d / "captures" / "c0").mkdir(parents=True)
    for name in ("image.png", "cloud.ply", "calib.json"):
        (d / "captures" / "c0" / name).write_bytes((d / "plate" / name).read_bytes())
    (d / "recipe.toml").write_text(
        '[[holes]]\nname = "H1"\ndiameter_mm = 2.0\ntolerance_mm = 0.05\n\n'
        '[[critical_dimensions]]\nname = "CD1"\nhole = "H1"\ndistance_mm = 5.0\ntolerance_mm = 0.05\n')
    out["sim_block"] = run_cli("sim", "block", "--seed", 31, "--out", d / "block", "--json")
    out["sim_laser"] = run_cli("sim", "laser", "--seed", 1, "--views", 2, "--frames", 40, "--width", 320,
                               "--height", 240, "--out", d / "laser", "--json")
    out["sim_fringe"] = run_cli("sim", "fringe", "--seed", 2, "--image-size", 160, 120, "--mm-per-px", 0.2,
                                "--out", d / "fringe", "--json")
    # a block height map as a cloud with a projection matrix (fuse --cloud)
    from fusedge.io import write_image

    g, s, cloud, cam = block_cloud(7)
    (d / "blockcloud").mkdir()
    np.save(d / "blockcloud" / "cloud.npy", cloud)
    (d / "blockcloud" / "P.json").write_text(json.dumps({"P": cam.P.tolist(), "image_size": [190, 190]}))
    write_image(d / "blockcloud" / "intensity.png", s.intensity)
    rng = np.random.default_rng(5)
    src = rng.uniform(0, 100, (12, 2))
    dst = src @ np.array([[1.01, 0.02], [-0.03, 0.98]]).T + [3.0, -2.0] + rng.normal(0, 0.05, src.shape)
    (d / "pairs.csv").write_text("x,y,x_prime,y_prime\n" + "".join(f"{a},{b},{c},{e}\n" for (a, b), (c, e)
                                                                  in zip(src, dst)))
    return d, out


def _cases(d: Path, root: Path) -> dict:
    """case name -> (argv, JSON files written (relative to the case's --out))."""
    plate = d / "plate"
    m = ["--image", plate / "image.png", "--cloud", plate / "cloud.ply", "--calib", plate / "calib.json"]
    blk = d / "block"
    bc = d / "blockcloud"
    return {
        "measure": (["measure", *m, "--out", root / "measure", "--json"], ["result.json"]),
        "measure_3d": (["measure", *m, "--mode", "3d", "--out", root / "measure_3d", "--json"], ["result.json"]),
        "measure_recipe": (["measure", *m, "--recipe", d / "recipe.toml", "--out", root / "measure_recipe",
                            "--json"], ["result.json"]),
        "repeat_sim": (["repeat", "--sim", 3, "--runs", 2, "--texture", "plain", "--image-size", 800, 600,
                        "--out", root / "repeat_sim", "--json"], ["repeat.json"]),
        "repeat_manifest": (["repeat", "--manifest", d / "captures", "--out", root / "repeat_manifest", "--json"],
                            ["repeat.json"]),
        "fuse_range": (["fuse", "--range", blk / "range.tiff", "--intensity", blk / "intensity.png",
                        "--out", root / "fuse_range", "--json"], ["result.json"]),
        "fuse_cloud": (["fuse", "--cloud", bc / "cloud.npy", "--calib", bc / "P.json", "--intensity",
                        bc / "intensity.png", "--out", root / "fuse_cloud", "--json"], ["result.json"]),
        # 40 coarse frames: refused by the registration-residual check (0.45 mm); checked off here,
        # this case is about the JSON, not the accuracy
        "reconstruct_laser": (["reconstruct", "laser", d / "laser", "--calib", d / "laser" / "laser.json",
                               "--out", root / "reconstruct_laser", "--max-registration-rms", 0, "--json"],
                              ["result.json"]),
        "reconstruct_fringe": (["reconstruct", "fringe", d / "fringe", "--calib", d / "fringe" / "FRINGE.json",
                                "--out", root / "reconstruct_fringe", "--json"], ["result.json"]),
        "fit_transform": (["fit-transform", d / "pairs.csv", "--robust"], []),
    }


CASE_NAMES = ["sim_plate", "sim_block", "sim_laser", "sim_fringe", "measure", "measure_3d", "measure_recipe",
              "repeat_sim", "repeat_manifest", "fuse_range", "fuse_cloud", "reconstruct_laser",
              "reconstruct_fringe", "fit_transform"]


def _check(name: str, text: str, root: Path) -> None:
    got = normalise(text, root)
    path = GOLDEN / f"{name}.json"
    if REGEN:
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(got)
        return
    if not path.is_file():
        pytest.fail(f"no stored {path.name}: run with FUSEDGE_GOLDEN=regen once")
    want = path.read_text()
    if got != want:
        import difflib

        diff = "".join(list(difflib.unified_diff(want.splitlines(True), got.splitlines(True), "stored", "now"))[:60])
        pytest.fail(f"{name} differs from {path.name} (regenerate only if the change is intended):\n{diff}")


@pytest.mark.parametrize("case", CASE_NAMES)
def test_json_unchanged(case, inputs, root, run_cli):
    d, sim_out = inputs
    if case in sim_out:
        _check(f"{case}.stdout", sim_out[case], root)
        return
    argv, files = _cases(d, root)[case]
    stdout = run_cli(*argv)
    _check(f"{case}.stdout", stdout, root)
    out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else None
    for f in files:
        _check(f"{case}.{f.removesuffix('.json')}", (out / f).read_text(), root)
