"""Recipes: asymmetric tolerances, ids/names, validation naming the key, judging against limits."""

import pytest

from fusedge.errors import InputError
from fusedge.measure.recipe import evaluate_recipe, judge, parse_recipe, read_recipe

from _samples import RECIPE, RESULT

def test_asymmetric_limits_and_statuses():
    r = parse_recipe(RECIPE, "r.toml")
    assert r.part_number == "PLATE-A" and len(r.sha256) == 64
    h1, h2 = r.holes
    assert (h1.id, h1.name, h1.lsl_mm, h1.usl_mm) == ("H1-D", "hole 1 diameter", 2.499, 2.504)
    assert h1.tolerance_mm == pytest.approx(0.005) and h1.reference_mm == 2.503
    assert (h2.id, h2.name, h2.lower_tol_mm, h2.upper_tol_mm) == ("H2", "H2", -0.01, 0.01)
    assert r.cds[0].hole == "H1-D"                      # a CD may name its hole by name; stored by id
    ev = evaluate_recipe(r, RESULT)
    a, b = ev["holes"]
    # 2.5031 in [2.499, 2.504]: pass; mid 2.5015, half-tol 0.0025 -> 64 % of the tolerance used.
    assert a["status"] == "pass" and a["deviation_mm"] == pytest.approx(0.0031)
    assert a["tol_used_pct"] == pytest.approx(64.0) and a["uncertainty_mm"] == 0.0004
    assert b["status"] == "doubtful" and not b["pass"] and b["quality"] == "doubtful"
    c = ev["critical_dimensions"][0]
    # 12.585 < LSL 12.59: below, fail.
    assert c["status"] == "fail" and c["side"] == "below" and c["tol_used_pct"] < -100
    assert ev["pass"] is False


def test_judge_edges_inclusive_and_above():
    r = parse_recipe(RECIPE)
    h1 = r.holes[0]
    assert judge(h1, 2.504)["status"] == "pass" and judge(h1, 2.499)["status"] == "pass"
    up = judge(h1, 2.5041)
    assert up["status"] == "fail" and up["side"] == "above"
    assert judge(h1, None)["status"] == "error" and judge(h1, None)["reason"] == "not found"


def test_unmatched_hole_is_an_error_row():
    r = parse_recipe('[[holes]]\nid="A"\ndiameter_mm=2.5\ntolerance_mm=0.01\n'
                     '[[holes]]\nid="B"\ndiameter_mm=3\ntolerance_mm=0.01\n'
                     '[[critical_dimensions]]\nhole="B"\ndistance_mm=5\ntolerance_mm=0.1\n')
    ev = evaluate_recipe(r, {"holes": [{"diameter_mm": 2.5}], "lines": [], "critical_dimensions": []})
    assert [x["status"] for x in ev["holes"]] == ["pass", "error"]
    assert ev["critical_dimensions"][0]["status"] == "error" and "not found" in ev["critical_dimensions"][0]["reason"]


@pytest.mark.parametrize("text, key", [
    ('[[holes]]\ndiameter_mm=2\n', "tolerance_mm"),
    ('[[holes]]\ndiameter_mm=2\ntolerance_mm=0.1\nlower_tol_mm=-0.1\n', "not both"),
    ('[[holes]]\ndiameter_mm=2\nlower_tol_mm=-0.1\n', "upper_tol_mm"),
    ('[[holes]]\ndiameter_mm=2\nlower_tol_mm=0.1\nupper_tol_mm=0.05\n', "lower_tol_mm"),
    ('[[holes]]\ndiameter_mm=2\ntolerance_mm=-0.1\n', "tolerance_mm"),
    ('[[holes]]\ndiameter_mm=2\ntolerence_mm=0.1\n', "tolerence_mm"),
    ('[[holes]]\ndiameter_mm=2\ntolerance_mm=0.1\nreference=2\n', "reference_mm"),
    ('[[holes]]\ndiameter_mm="2"\ntolerance_mm=0.1\n', "diameter_mm"),
    ('[[holes]]\nid="A"\ndiameter_mm=2\ntolerance_mm=0.1\n[[holes]]\nid="A"\ndiameter_mm=3\ntolerance_mm=0.1\n', "'A'"),
    ('[[critical_dimensions]]\nhole="X"\ndistance_mm=2\ntolerance_mm=0.1\n', "unknown hole"),
    ('[[critical_dimensions]]\ndistance_mm=2\ntolerance_mm=0.1\n', "`hole`"),
    ('partnumber = "x"\n[[holes]]\ndiameter_mm=2\ntolerance_mm=0.1\n', "partnumber"),
    ('[settings]\nmode="fused"\n', "no [[holes]]"),
    ('[gauge]\nK=20\n[[holes]]\ndiameter_mm=2\ntolerance_mm=0.1\n', "`K`"),
    ('[gauge]\nl_sigma=0\n[[holes]]\ndiameter_mm=2\ntolerance_mm=0.1\n', "l_sigma"),
])
def test_validation_names_the_key(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        read_recipe(p)
    assert key in str(e.value) and "bad.toml" in str(e.value)


def test_old_symmetric_form_still_reads(tmp_path):
    p = tmp_path / "old.toml"
    p.write_text('[[holes]]\nname = "H1"\ndiameter_mm = 2.5\ntolerance_mm = 0.02\n'
                 '[[critical_dimensions]]\nname = "CD1"\nhole = "H1"\nline = 0\ndistance_mm = 12.6\ntolerance_mm = 0.05\n')
    r = read_recipe(p)
    assert r.holes[0].id == "H1" and r.holes[0].lsl_mm == pytest.approx(2.48) and r.cds[0].usl_mm == pytest.approx(12.65)
