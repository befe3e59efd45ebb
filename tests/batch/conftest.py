"""The batch tests: tiny simulated parts and one reference batch run, made once per test session
(shared by the pytest-xdist workers under a file lock)."""

import fcntl
import json
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import _parts  # noqa: E402
from _parts import make_parts  # noqa: E402


@contextmanager
def _locked(path: Path):
    with open(path, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


@pytest.fixture(scope="session")
def _shared(tmp_path_factory, worker_id):
    """(parts, reference run) made by the first test process that asks; the others wait and read them."""
    base = tmp_path_factory.getbasetemp()
    root = (base if worker_id == "master" else base.parent) / "batch_shared"
    root.mkdir(exist_ok=True)
    with _locked(root / ".lock"):
        info_file = root / "info.json"
        if not info_file.exists():
            from fusedge.cli.app import run

            info = make_parts(root / "captures")
            out = root / "reference"
            code = run(["batch", str(info["manifest"]), "--out", str(out), "--recipe", str(info["recipe"]),
                        "--workers", "2"])
            info_file.write_text(json.dumps({**{k: str(v) if isinstance(v, Path) else v for k, v in info.items()},
                                             "reference": [code, str(out)]}))
        info = json.loads(info_file.read_text())
    code, out = info.pop("reference")
    for k in ("manifest", "recipe"):
        info[k] = Path(info[k])
    return info, (code, Path(out))


@pytest.fixture(scope="session")
def parts(_shared):
    """The captures, ``manifest.csv`` and ``recipe.toml`` (see :func:`_parts.make_parts`)."""
    return _shared[0]


@pytest.fixture(scope="session")
def reference_run(_shared):
    """The parts run once by the CLI on the default LocalCluster with 2 workers: (exit code, out dir)."""
    return _shared[1]


@pytest.fixture
def thread_client():
    """An in-process Dask cluster (one worker thread): fast to start."""
    with _parts.thread_client() as client:
        yield client
