"""The batch tests: tiny simulated parts made once per test process, and one reference batch run."""

import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _parts import make_parts  # noqa: E402


@pytest.fixture(scope="session")
def parts(tmp_path_factory):
    """The captures, ``manifest.csv`` and ``recipe.toml`` (see :func:`_parts.make_parts`)."""
    return make_parts(tmp_path_factory.mktemp("batch_parts"))


@pytest.fixture(scope="session")
def reference_run(parts, tmp_path_factory):
    """The parts run once by the CLI on the default LocalCluster with 2 workers: (exit code, out dir)."""
    from fusedge.cli.app import run

    out = tmp_path_factory.mktemp("batch_ref") / "out"
    code = run(["batch", str(parts["manifest"]), "--out", str(out), "--recipe", str(parts["recipe"]),
                "--workers", "2"])
    return code, out


@pytest.fixture
def thread_client():
    """An in-process Dask cluster (threads): fast to start, for the resume tests."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


def copy_out(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst
