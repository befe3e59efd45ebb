"""`fusedge report`, `--report`, results.csv/.dfq from the commands, and `repeat --recipe` (Cg/Cgk)."""

import csv
import json
from html.parser import HTMLParser

import numpy as np
import pytest

from fusedge.measure.recipe import gauge_study, parse_recipe
from fusedge.spc import type1_gauge_study


class _Page(HTMLParser):
    """Rows (data-* of table.chars rows), external references and the embedded JSON of a report."""

    def __init__(self):
        super().__init__()
        self.rows, self.external, self.blob, self._in_blob = [], [], "", False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href"):
            if k in a and not a[k].startswith(("data:", "#")):
                self.external.append(a[k])
        if tag == "tr" and "data-char-id" in a:
            self.rows.append(a)
        self._in_blob = tag == "script" and a.get("id") == "fusedge-result"

    def handle_data(self, data):
        if self._in_blob:
            self.blob += data

    def handle_endtag(self, tag):
        self._in_blob = False


def _page(path):
    p = _Page()
    p.feed(path.read_text(encoding="utf-8"))
    return p


@pytest.fixture
def scene(tmp_path_factory, plate):
    from fusedge.sim.plate import write_plate_scene

    s = plate(3, "plain", (480, 360))
    return s, write_plate_scene(s, tmp_path_factory.mktemp("scene"))


def test_measure_report_csv_dfq_and_report_command(cli, scene, tmp_path):
    s, f = scene
    D = s.truth["holes"][0]["diameter_mm"]
    CD = s.truth["critical_dimensions"][0]["distance_mm"]
    rec = tmp_path / "r.toml"
    rec.write_text(f'part_number = "P-7"\n[[holes]]\nid = "D1"\nname = "bore"\ndiameter_mm = {D:.4f}\n'
                   f'tolerance_mm = 0.003\n[[critical_dimensions]]\nid = "L1"\nhole = "D1"\n'
                   f'distance_mm = {CD + 0.05:.4f}\nlower_tol_mm = -0.01\nupper_tol_mm = 0.01\n')
    out = tmp_path / "o"
    code, text, err = cli("measure", "--image", f["image"], "--cloud", f["cloud"], "--calib", f["calib"],
                          "--out", out, "--recipe", rec)
    assert code == 1, err  # L1's nominal is 50 um off the truth: below its limit
    assert "recipe L1:" in text and "FAIL" in text
    res = json.loads((out / "result.json").read_text())
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["char_id"], r["status"]) for r in rows] == [("D1", "pass"), ("L1", "fail")]
    assert float(rows[0]["measured"]) == pytest.approx(res["recipe"]["holes"][0]["measured_mm"], abs=1e-9)
    assert abs(float(rows[0]["measured"]) - D) < 0.002 and rows[0]["part_number"] == "P-7"
    assert float(rows[1]["deviation"]) == pytest.approx(-0.05, abs=0.004)
    assert (out / "results.dfq").read_bytes().startswith(b"K0100 2\r\nK1001/1 P-7\r\n")
    assert not (out / "report.html").exists()
    code, text, err = cli("report", out)
    assert code == 0, err
    page = _page(out / "report.html")
    assert page.external == [] and json.loads(page.blob) == res
    assert [(r["data-char-id"], r["data-status"]) for r in page.rows] == [("L1", "fail"), ("D1", "pass")]


def test_report_command_refuses_bad_folders(cli, tmp_path):
    code, _, err = cli("report", tmp_path / "nope")
    assert code == 2 and "nope" in err and len(err.strip().splitlines()) == 1
    code, _, err = cli("report", tmp_path)
    assert code == 2 and "no result.json" in err
    (tmp_path / "result.json").write_text("{broken")
    code, _, err = cli("report", tmp_path)
    assert code == 2 and "result.json" in err and "Traceback" not in err
    assert not (tmp_path / "report.html").exists()


def test_repeat_gauge_study_prints_cg_cgk(cli, tmp_path):
    rec = tmp_path / "g.toml"
    rec.write_text('[[holes]]\nid = "D1"\ndiameter_mm = 2.685\ntolerance_mm = 0.005\n'
                   '[[critical_dimensions]]\nid = "L1"\nhole = "D1"\ndistance_mm = 3.1465\ntolerance_mm = 0.003\n')
    out = tmp_path / "rep"
    code, text, err = cli("repeat", "--sim", 3, "--runs", 25, "--texture", "plain", "--image-size", 320, 240,
                          "--recipe", rec, "--report", "--out", out)
    assert code == 0, err
    st = json.loads((out / "repeat.json").read_text())
    from fusedge.sim.plate import simulate_plate

    truth = simulate_plate(3, texture="plain", image_size=(320, 240)).truth
    g = {c["id"]: c for c in st["gauge_study"]["characteristics"]}
    assert g["D1"]["reference_source"] == "simulator truth"
    assert g["D1"]["reference_mm"] == pytest.approx(truth["holes"][0]["diameter_mm"], abs=1e-12)
    assert g["L1"]["reference_mm"] == pytest.approx(truth["critical_dimensions"][0]["distance_mm"], abs=1e-12)
    for cid, T in (("D1", 0.01), ("L1", 0.006)):
        x = g[cid]
        assert x["n"] == 25 and x["tolerance_mm"] == pytest.approx(T)
        # Recomputed from the 25 values with the definitions (an independent path through numpy).
        v = np.array(x["values_mm"])
        s = v.std(ddof=1)
        assert x["cg"] == pytest.approx(0.2 * T / (6 * s), rel=1e-9)
        assert x["cgk"] == pytest.approx((0.1 * T - abs(v.mean() - x["reference_mm"])) / (3 * s), rel=1e-9)
        assert x["capable"] == (x["cg"] >= 1.33 and x["cgk"] >= 1.33)
        assert f"{x['id']:<10} Cg {x['cg']:.2f}  Cgk {x['cgk']:.2f}" in text
    # The bias against the truth is the one repeat's own statistics find for the same feature.
    feats = {f["name"]: f for f in st["features"]}
    assert g["D1"]["bias_mm"] == pytest.approx(feats["H0 diameter"]["bias_mm"], abs=1e-12)
    assert g["L1"]["bias_mm"] == pytest.approx(feats["CD H0-L0"]["bias_mm"], abs=1e-12)
    assert abs(g["D1"]["bias_mm"]) < 0.002  # the diameter against the truth: within the 2 um target
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 50 and sorted({int(r["repeat_index"]) for r in rows}) == list(range(25))
    page = _page(out / "report.html")
    assert page.external == [] and {r["data-char-id"] for r in page.rows if "data-cg" in r} == {"D1", "L1"}
    assert [float(r["data-cg"]) for r in page.rows if "data-cg" in r] == [g["D1"]["cg"], g["L1"]["cg"]]


def test_gauge_study_references_and_refusals():
    r = parse_recipe('[[holes]]\nid = "A"\ndiameter_mm = 2.5\ntolerance_mm = 0.01\nreference_mm = 2.5004\n'
                     '[[holes]]\nid = "B"\ndiameter_mm = 4.0\ntolerance_mm = 0.01\n')
    rng = np.random.default_rng(0)
    runs = [{"holes": [{"diameter_mm": 2.5 + rng.normal(0, 2e-4)}, {"diameter_mm": 4.0 + rng.normal(0, 2e-4)}],
             "lines": [], "critical_dimensions": []} for _ in range(30)]
    gs = {c["id"]: c for c in gauge_study(r, runs)["characteristics"]}
    a = gs["A"]
    ref = type1_gauge_study([x["holes"][0]["diameter_mm"] for x in runs], reference=2.5004, tolerance=0.02)
    assert a["reference_source"] == "recipe reference_mm" and a["cg"] == ref.cg and a["cgk"] == ref.cgk
    assert gs["B"]["cg"] is None and "reference_mm" in gs["B"]["refused"]
    short = gauge_study(r, runs[:10])["characteristics"][0]
    assert short["cg"] is None and "10 repeats" in short["refused"]
    # K and L from the recipe's [gauge] table (the older 15 % / 4 s variant).
    r4 = parse_recipe('[gauge]\nk_pct = 15\nl_sigma = 4\n[[holes]]\nid = "A"\ndiameter_mm = 2.5\n'
                      'tolerance_mm = 0.01\nreference_mm = 2.5004\n')
    a4 = gauge_study(r4, runs)["characteristics"][0]
    ref4 = type1_gauge_study([x["holes"][0]["diameter_mm"] for x in runs], reference=2.5004, tolerance=0.02,
                             k_pct=15, l_sigma=4)
    assert (a4["k_pct"], a4["l_sigma"], a4["cg"], a4["cgk"]) == (15.0, 4.0, ref4.cg, ref4.cgk)


def test_repeat_without_enough_runs_says_why(cli, tmp_path):
    rec = tmp_path / "g.toml"
    rec.write_text('[[holes]]\nid = "D1"\ndiameter_mm = 2.685\ntolerance_mm = 0.005\n')
    code, text, err = cli("repeat", "--sim", 3, "--runs", 3, "--texture", "plain", "--image-size", 320, 240,
                          "--recipe", rec, "--out", tmp_path / "r")
    assert code == 0, err
    assert "D1" in text and "refused: 3 repeats; a type-1 gauge study needs >= 25" in text


def test_fuse_report(cli, tmp_path):
    code, _, err = cli("sim", "block", "--out", tmp_path / "blk", "--seed", 1)
    assert code == 0, err
    out = tmp_path / "fz"
    code, _, err = cli("fuse", "--range", tmp_path / "blk" / "range.tiff", "--intensity",
                       tmp_path / "blk" / "intensity.png", "--out", out, "--report")
    assert code == 0, err
    res = json.loads((out / "result.json").read_text())
    page = _page(out / "report.html")
    assert page.external == [] and json.loads(page.blob) == res
    assert [r["data-char-id"] for r in page.rows] == [f"P{k + 1}" for k in range(len(res["control_points"]))]


def test_embedded_json_survives_markup_in_strings(tmp_path):
    from fusedge.report.html import write_report

    res = {"schema_version": 1, "units": "mm", "mode": "fused", "holes": [], "lines": [], "critical_dimensions": [],
           "notes": ['a note with </script><!-- <b>markup</b> & "quotes"'], "timing_ms": {}}
    (tmp_path / "result.json").write_text(json.dumps(res))
    page = _page(write_report(tmp_path))
    assert json.loads(page.blob) == res and page.external == []
