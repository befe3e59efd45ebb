"""results.csv and the Q-DAS .dfq: read back with independent readers (csv, aqdefreader as the oracle)."""

import csv
from datetime import datetime

import pytest

from fusedge.measure.recipe import evaluate_recipe, parse_recipe
from fusedge.report.exports import CSV_COLUMNS, csv_rows, error_rows, write_dfq, write_results_csv

from _samples import RECIPE, RESULT

TS = "2026-12-17T14:03:11Z"


def _result_with_recipe():
    r = dict(RESULT, mode="fused")
    r["recipe"] = evaluate_recipe(parse_recipe(RECIPE), r)
    return r


def test_csv_is_tidy_and_round_trips(tmp_path):
    res = _result_with_recipe()
    rows = csv_rows(res, part_id="part_017", timestamp_utc=TS, repeat_index=3)
    write_results_csv(tmp_path / "results.csv", rows)
    back = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert tuple(back[0].keys()) == CSV_COLUMNS and len(back) == 3
    h1 = back[0]
    assert (h1["part_id"], h1["part_number"], h1["char_id"], h1["char_name"], h1["repeat_index"]) == \
        ("part_017", "PLATE-A", "H1-D", "hole 1 diameter", "3")
    assert float(h1["measured"]) == 2.5031 and float(h1["nominal"]) == 2.5
    assert float(h1["lower_tol"]) == -0.001 and float(h1["upper_tol"]) == 0.004
    assert float(h1["deviation"]) == pytest.approx(0.0031, abs=1e-12) and h1["status"] == "pass"
    assert back[1]["status"] == "doubtful" and back[1]["quality"] == "doubtful"
    assert back[2]["status"] == "fail" and back[2]["recipe_hash"] == res["recipe"]["sha256"]
    # Without a recipe: every measured feature, no limits.
    plain = csv_rows(dict(RESULT, mode="2d"), part_id="p", timestamp_utc=TS)
    assert [r["char_id"] for r in plain] == ["H0", "H1", "CD0", "CD1"]
    assert plain[0]["nominal"] is None and plain[0]["status"] == "measured" and plain[1]["status"] == "doubtful"


def test_dfq_read_back_by_aqdefreader(tmp_path, capsys):
    aq = pytest.importorskip("aqdefreader")
    res = _result_with_recipe()
    rows = []
    for k, ts in enumerate(["2026-12-17T14:03:11Z", "2026-12-17T14:03:15Z"]):
        rows += csv_rows(res, part_id="p", timestamp_utc=ts, repeat_index=k)
    rows += error_rows("no hole found", part_id="p", timestamp_utc="2026-12-17T14:03:20Z", repeat_index=2,
                       recipe=parse_recipe(RECIPE))
    path = write_dfq(tmp_path / "results.dfq", rows, part_name="drilled plate")
    raw = path.read_bytes()
    assert raw.count(b"\r\n") == raw.count(b"\n") and raw.startswith(b"K0100 3\r\n")
    f = aq.read_dfq_file(str(path))
    capsys.readouterr()  # the reader prints its progress
    assert f.part_count() == 1
    part = f.get_part(0)
    assert part.get_data("K1001") == "PLATE-A" and part.get_data("K1002") == "drilled plate"
    chars = part.get_characteristics()
    assert [c.get_data("K2001") for c in chars] == ["H1-D", "H2", "CD1"]

    def num(v):  # the reader keeps numbers with a '.' (and negatives) as text
        return float(str(v).replace(",", "."))

    h1 = chars[0]
    assert h1.get_data("K2002") == "hole 1 diameter" and h1.get_data("K2142") == "mm"
    assert num(h1.get_data("K2101")) == 2.5
    assert num(h1.get_data("K2110")) == pytest.approx(2.499, abs=1e-12)
    assert num(h1.get_data("K2111")) == pytest.approx(2.504, abs=1e-12)
    ms = h1.get_measurements()
    assert [num(m.value) for m in ms[:2]] == [2.5031, 2.5031] and ms[2].attribute == 255
    assert [m.attribute for m in ms[:2]] == [0, 0]
    assert ms[0].datetime == datetime(2026, 12, 17, 14, 3, 11) and ms[1].datetime == datetime(2026, 12, 17, 14, 3, 15)
    cd = chars[2]
    assert num(cd.get_data("K2110")) == pytest.approx(12.59) and num(cd.get_data("K2111")) == pytest.approx(12.62)
    assert num(cd.get_measurements()[0].value) == 12.585
