"""A batch on a full disk (a file-size limit, RLIMIT_FSIZE, as the other full-disk tests): a part
whose output cannot be written is an errored part (kind ``output``, batch exit 4), the other parts'
results stay complete, and the batch's tables, summary.json and report.html are replaced together."""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "batch"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _parts import make_parts, thread_client  # noqa: E402
from battery import file_size_limit  # noqa: E402

#: Above an error record (~1.4 kB), the tables and the batch report (~41 kB); below a part's
#: overlay.png (~110 kB): every part that is computed cannot write its output.
LIMIT = 60_000


@pytest.fixture(scope="module")
def client():
    with thread_client() as c:  # one cluster for the module (the batch tests' own starts one per test)
        yield c


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    return make_parts(tmp_path_factory.mktemp("fulldisk") / "captures", n_good=1)


def _files(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file() and p.name != ".batch.lock"}


def test_a_part_that_cannot_write_is_an_output_error_and_the_others_stay_complete(captures, client, tmp_path):
    from fusedge.batch import run

    root = tmp_path / "c"
    shutil.copytree(captures["manifest"].parent, root)
    out = tmp_path / "out"
    first = run(root / "manifest.csv", root / "recipe.toml", out, client=client)
    assert first["parts"]["errored"] == 2 and first["exit_code"] == 4  # TRUNC and NOHOLE, as designed
    kept = {k: v for k, v in _files(out / "parts").items() if not k.startswith("G00/")}
    # G00 changes (another noise seed's cloud): recomputed, on a disk where its files do not fit
    shutil.copy2(root / "parts" / "OOT" / "cloud.ply", root / "parts" / "G00" / "cloud.ply")
    with file_size_limit(LIMIT):
        s = run(root / "manifest.csv", root / "recipe.toml", out, client=client)
    assert s["run"]["computed"] == 1 and s["exit_code"] == 4
    rec = json.loads((out / "parts" / "G00" / "result.json").read_text())
    err = rec["batch"]["error"]
    assert rec["batch"]["status"] == "error" and err["kind"] == "output"
    assert "File too large" in err["message"] and str(out / "parts" / "G00") in err["message"]
    assert sorted(p.name for p in (out / "parts" / "G00").iterdir()) == ["result.json"]  # nothing half-written
    # the other parts untouched and complete; no staging folder left anywhere
    assert {k: v for k, v in _files(out / "parts").items() if not k.startswith("G00/")} == kept
    assert not [p for p in out.rglob(".*tmp*")]
    # the batch's own files describe this run, all of them
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parts"]["errored"] == 3 and summary["failures_by_kind"].get("output") == 1
    with open(out / "results.csv", newline="") as fh:
        g00 = [r for r in csv.DictReader(fh) if r["part_id"] == "G00"]
    assert g00 and all(r["status"] == "error" and r["error"].startswith("output: ") for r in g00)
    assert "G00" in (out / "report.html").read_text()


def test_the_batch_files_are_replaced_together_or_not_at_all(captures, client, tmp_path):
    """A summary that does not fit (limit below the report's size) leaves the previous tables,
    summary.json and report.html as they were, and the command says so on one line (exit 2)."""
    from fusedge.batch import run
    from fusedge.errors import InputError

    out = tmp_path / "out"
    run(captures["manifest"], captures["recipe"], out, client=client)
    before = {n: (out / n).read_bytes() for n in ("results.csv", "results.parquet", "summary.json", "report.html")}
    with file_size_limit(5_000), pytest.raises(InputError) as e:  # results.csv fits, report.html does not
        run(captures["manifest"], captures["recipe"], out, client=client, retry_failed=True)
    assert "File too large" in str(e.value) and str(out) in str(e.value)
    assert {n: (out / n).read_bytes() for n in before} == before
    assert not [p for p in out.iterdir() if p.name.startswith(".out.tmp") or ".tmp-" in p.name]
