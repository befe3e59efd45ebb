"""`fusedge batch` on the embedded LocalCluster: the rows, exit codes, resume, determinism, statistics."""

import csv
import io
import json
import os
import shutil
import statistics
from pathlib import Path

import pytest

from fusedge.batch import read_batch_manifest, run
from fusedge.errors import InputError
from fusedge.batch.tables import CSV_COLUMNS


def _rows(out: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))


def test_local_cluster_gives_the_expected_rows_and_exit_code(parts, reference_run):
    code, out = reference_run
    assert code == 4  # two parts errored (4 wins over the out-of-tolerance part's 1)
    rows = _rows(out)
    assert [(r["part_id"], r["char_id"]) for r in rows] == [(p, c) for p in parts["expected"] for c in ("H1",)]
    by = {(r["part_id"], r["char_id"]): r for r in rows}
    for pid, status in parts["expected"].items():
        h = by[(pid, "H1")]
        if status == "error":
            kind = parts["error_kind"][pid]
            assert h["status"] == "error" and h["measured"] == ""
            assert h["error"].startswith(f"{kind}: ") and pid in h["error"]
            continue
        truth_d = parts["truth_d_mm"] + (0.1 if pid == "OOT" else 0.0)
        assert abs(float(h["measured"]) - truth_d) < 0.002  # simulator truth (limits.md: a few um on plain plates)
        assert h["status"] == ("fail" if pid == "OOT" else "pass")
        assert float(h["nominal"]) == 2.0 and float(h["lower_tol"]) == -0.02 and float(h["upper_tol"]) == 0.02
        assert float(h["deviation"]) == pytest.approx(float(h["measured"]) - 2.0, abs=2e-9)  # 10 digits in the CSV
    s = json.loads((out / "summary.json").read_text())
    assert s["parts"] == {"total": 5, "passed": 2, "failed": 1, "doubtful": 0, "measured": 0, "errored": 2}
    assert s["yield"] == pytest.approx(2 / 5) and s["exit_code"] == 4
    assert s["failures_by_kind"] == {"input": 1, "nothing-found": 1, "crash": 0, "worker-lost": 0}
    assert s["run"]["workers"] == 2 and s["run"]["computed"] == 5 and s["run"]["skipped"] == 0
    assert s["worst_parts"][0]["part_id"] == "OOT" and s["worst_parts"][0]["char_id"] == "H1"
    # every part folder is complete: result.json with its batch record; errored parts keep nothing else
    for pid, status in parts["expected"].items():
        rec = json.loads((out / "parts" / pid / "result.json").read_text())
        assert rec["batch"]["status"] == status and len(rec["batch"]["key"]) == 64
        assert (out / "parts" / pid / "overlay.png").exists() == (status != "error")
    assert not [d for d in (out / "parts").iterdir() if d.name.startswith(".")]
    html = (out / "report.html").read_text()
    assert (reference_run[1] / "parts" / "OOT" / "report.html").exists() and "href=\"parts/OOT/report.html\"" in html
    assert 'href="parts/OOT/overlay.png"' in html and "yield 40.0 %" in html and html.count("<svg") == 1


def test_parquet_holds_the_csv_table(reference_run):
    import pyarrow.parquet as pq

    _, out = reference_run
    t = pq.read_table(out / "results.parquet")
    assert tuple(t.column_names) == CSV_COLUMNS
    rows = _rows(out)
    pq_rows = t.to_pylist()
    assert len(pq_rows) == len(rows)
    for a, b in zip(rows, pq_rows):
        for c in CSV_COLUMNS:
            v = b[c]
            assert (a[c] == "") == (v is None or v == "")
            if isinstance(v, float):
                assert float(a[c]) == pytest.approx(v, rel=1e-9)
            elif v not in (None, ""):
                assert a[c] == str(v)


def test_summary_statistics_are_those_of_the_table(reference_run):
    _, out = reference_run
    import pyarrow.parquet as pq

    s = json.loads((out / "summary.json").read_text())
    rows = pq.read_table(out / "results.parquet").to_pylist()  # full float64 (the CSV has 10 digits)
    for c in s["characteristics"]:
        vals = [r["measured"] for r in rows if r["char_id"] == c["char_id"] and r["measured"] is not None]
        assert c["n"] == len(vals) == 3 and c["n_missing"] == 2
        assert c["mean"] == pytest.approx(statistics.fmean(vals), rel=1e-12)
        assert c["std"] == pytest.approx(statistics.stdev(vals), rel=1e-9)
        k = c["capability"]
        assert k["pp"] == pytest.approx((c["usl"] - c["lsl"]) / (6 * statistics.stdev(vals)), rel=1e-9)
        mr = statistics.fmean(abs(a - b) for a, b in zip(vals, vals[1:])) / 1.128  # moving range, part order
        assert k["cp"] == pytest.approx((c["usl"] - c["lsl"]) / (6 * mr), rel=1e-9) and k["n"] == 3
    assert s["characteristics"][0]["n_out_of_tolerance"] == 1


def test_one_and_two_workers_give_identical_results_csv(parts, reference_run, tmp_path, thread_client):
    s = run(parts["manifest"], parts["recipe"], tmp_path / "one", client=thread_client)
    assert s["run"]["workers"] == 1 and s["exit_code"] == 4
    one = (tmp_path / "one" / "results.csv").read_text().splitlines()
    two = (reference_run[1] / "results.csv").read_text().splitlines()
    assert one[0] == two[0] and sorted(one[1:]) == sorted(two[1:])


def _private_copy(parts, dst: Path) -> dict:
    root = parts["manifest"].parent
    shutil.copytree(root / "parts", dst / "parts")
    for f in ("manifest.csv", "recipe.toml"):
        shutil.copy2(root / f, dst / f)
    return {"manifest": dst / "manifest.csv", "recipe": dst / "recipe.toml", "parts": dst / "parts"}


def _mtimes(out: Path) -> dict:
    return {d.name: (d / "result.json").stat().st_mtime_ns for d in (out / "parts").iterdir() if not d.name.startswith(".")}


def test_rerun_skips_done_parts_recomputes_changed_ones_and_retries_failed(parts, tmp_path, thread_client):
    p = _private_copy(parts, tmp_path)
    out = tmp_path / "out"
    first = run(p["manifest"], p["recipe"], out, client=thread_client)
    csv1, t1 = (out / "results.csv").read_text(), _mtimes(out)
    assert first["run"]["computed"] == 5
    again = run(p["manifest"], p["recipe"], out, client=thread_client)
    assert (again["run"]["computed"], again["run"]["skipped"]) == (0, 5)
    assert (out / "results.csv").read_text() == csv1 and _mtimes(out) == t1
    # same content, new modification time: hashed again, not recomputed
    calib = p["parts"] / "G00" / "calib.json"
    os.utime(calib, ns=(calib.stat().st_atime_ns, calib.stat().st_mtime_ns + 10**9))
    assert run(p["manifest"], p["recipe"], out, client=thread_client)["run"]["computed"] == 0
    # another capture of the same part: G01 recomputed, nothing else
    shutil.copy2(p["parts"] / "G00" / "cloud.ply", p["parts"] / "G01" / "cloud.ply")
    s = run(p["manifest"], p["recipe"], out, client=thread_client)
    assert (s["run"]["computed"], s["run"]["skipped"]) == (1, 4)
    t2 = _mtimes(out)
    assert {k for k in t1 if t2[k] != t1[k]} == {"G01"} and s["parts"]["passed"] == 2
    # --retry-failed runs the two errored parts again (they still fail the same way)
    s = run(p["manifest"], p["recipe"], out, client=thread_client, retry_failed=True)
    assert s["run"]["computed"] == 2 and s["failures_by_kind"]["input"] == s["failures_by_kind"]["nothing-found"] == 1
    # a changed recipe recomputes every part
    p["recipe"].write_text(p["recipe"].read_text().replace("tolerance_mm = 0.02", "tolerance_mm = 0.2"))
    s = run(p["manifest"], p["recipe"], out, client=thread_client)
    assert s["run"]["computed"] == 5 and s["parts"]["passed"] == 3 and s["exit_code"] == 4


def test_without_recipe_every_hole_and_cd_is_reported(parts, tmp_path, thread_client):
    m = tmp_path / "m.csv"
    lines = parts["manifest"].read_text().splitlines()
    m.write_text("\n".join([lines[0]] + [ln.replace(",parts/", f",{parts['manifest'].parent}/parts/")
                                         for ln in lines[1:] if ln.startswith(("G00", "OOT"))]) + "\n")
    s = run(m, None, tmp_path / "out", client=thread_client)
    assert s["exit_code"] == 0 and s["yield"] is None and s["parts"]["measured"] == 2
    rows = _rows(tmp_path / "out")
    assert [(r["part_id"], r["char_id"], r["status"]) for r in rows] == [
        ("G00", "H0", "measured"), ("G00", "CD0", "doubtful"), ("OOT", "H0", "measured"), ("OOT", "CD0", "doubtful")]
    assert abs(float(rows[2]["measured"]) - 2.1) < 0.002 and rows[0]["nominal"] == ""
    assert "capability" not in s["characteristics"][0]


@pytest.mark.parametrize("text, problem", [
    ("image,cloud,calib\na,b,c\n", "must start with the header part_id,image,cloud,calib[,kind]"),
    ("part_id,image,cloud,calib\nP1,a,b\n", "line 2: expected 4 values, got 3"),
    ("part_id,image,cloud,calib\nP1,a,b,c\np1,a,b,c\n", "part_id 'p1' appears twice"),
    ("part_id,image,cloud,calib\n../x,a,b,c\n", "line 2: part_id '../x' must be"),
    ("part_id,image,cloud,calib,kind\nP1,a,b,c,reconstruct-laser\n", "line 2: kind reconstruct-laser reads no cloud"),
    ("part_id,image,cloud,calib,kind\nP1,a,b,c,paint\n", "unknown kind 'paint'"),
    ("part_id,image,cloud,calib\nP1,,b,c\n", "line 2: empty image path"),
])
def test_bad_manifest_is_one_line_exit_2_and_writes_nothing(cli, tmp_path, text, problem):
    m = tmp_path / "m.csv"
    m.write_text(text)
    code, out, err = cli("batch", m, "--out", tmp_path / "out")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith(f"fusedge: error: {m}: ") and problem in err
    assert not (tmp_path / "out").exists()


def test_bad_recipe_and_unreachable_scheduler_are_exit_2(cli, parts, tmp_path):
    bad = tmp_path / "r.toml"
    bad.write_text("[[holes]]\nname = 'H1'\ndiameter_mm = 2.0\n")  # no tolerance
    code, _, err = cli("batch", parts["manifest"], "--out", tmp_path / "out", "--recipe", bad)
    assert code == 2 and err.startswith(f"fusedge: error: {bad}: holes[0]: ") and err.count("\n") == 1
    code, _, err = cli("batch", parts["manifest"], "--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9")
    assert code == 2 and "cannot connect to the Dask scheduler at tcp://127.0.0.1:9" in err
    assert not (tmp_path / "out").exists()


def test_folder_manifest_names_parts_after_their_folders(parts):
    got = read_batch_manifest(parts["manifest"].parent / "parts")
    assert [(p.part_id, p.kind) for p in got] == [(k, "measure") for k in sorted(parts["expected"])]
    assert Path(got[0].image) == (parts["manifest"].parent / "parts" / "G00" / "image.png").resolve()


def test_capability_refuses_with_a_reason():
    from fusedge.batch.stats import capability

    assert ">= 2 finite values, got 1" in capability([2.0], 1.9, 2.1)["refused"]
    assert "do not vary" in capability([2.0, 2.0, 2.0], 1.9, 2.1)["refused"]


def test_a_crash_in_one_part_is_an_error_record_with_its_traceback(parts, tmp_path, monkeypatch):
    from fusedge.batch import task

    def boom(part, out_dir, recipe):
        raise ZeroDivisionError("division by zero in the job")

    part = read_batch_manifest(parts["manifest"])[0]
    monkeypatch.setitem(task.JOBS, "measure", boom)
    b = task.run_part(part, str(tmp_path), None, None)
    assert b["status"] == "error" and b["error"]["kind"] == "crash"
    assert b["error"]["message"] == "ZeroDivisionError: division by zero in the job"
    rec = json.loads((tmp_path / "parts" / part.part_id / "result.json").read_text())
    assert "ZeroDivisionError" in rec["batch"]["error"]["traceback"] and list(rec) == ["schema_version", "batch"]
    assert [d.name for d in (tmp_path / "parts").iterdir()] == [part.part_id]  # no staging folder left


def test_api_refuses_a_bad_memory_limit_before_the_cluster_starts(parts, tmp_path):
    with pytest.raises(InputError, match="memory_limit"):
        run(parts["manifest"], None, tmp_path / "out", memory_limit="lots")
    assert not (tmp_path / "out").exists()
