"""The HTML report in a real browser: headless Chromium (Debian's /usr/bin/chromium) driven by Playwright.

Offline (network off, every non-file request refused and counted), no console errors, the table's rows
equal result.json, the overview screenshot is not blank, shows the numbered callouts where the DOM puts
them, and matches a stored reference within a tolerance.
Regenerate the reference with FUSEDGE_UPDATE_REFERENCE=1 after an intended change of the picture.
"""

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusedge.measure.recipe import evaluate_recipe, parse_recipe
from fusedge.report.html import write_report

from _samples import RECIPE

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
REF = Path(__file__).parent / "data" / "overview_reference.png"
FIXED_TIME = 1797516191  # 2026-12-17T14:03:11Z


def _browser():
    if not Path(CHROMIUM).exists():
        pytest.skip("Chromium is not installed (.ci/run installs Debian's `chromium`; apt-get install -y chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[test]')")
    return sync_playwright


def _open(sync_playwright, html_path, fn):
    """Load ``html_path`` offline; returns fn(page) and the console errors / refused requests."""
    errors, refused = [], []
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run"])
        try:
            ctx = b.new_context(offline=True, viewport={"width": 1280, "height": 1000}, device_scale_factor=1)
            ctx.route("**/*", lambda route: route.continue_() if route.request.url.startswith(("file:", "data:"))
                      else (refused.append(route.request.url), route.abort()))
            page = ctx.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type in ("error", "warning") else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(Path(html_path).resolve().as_uri(), wait_until="load")
            out = fn(page)
        finally:
            b.close()
    return out, errors, refused


@pytest.fixture
def synthetic_report(tmp_path):
    """A measure folder drawn by hand (independent of the measuring code): overlay, calib, result.json."""
    W, H = 640, 480
    img = np.full((H, W, 3), 90, np.uint8)
    cv2.rectangle(img, (0, 0), (120, H), (40, 40, 40), -1)
    for (cx, cy, r) in ((380, 200, 60), (250, 360, 40)):
        cv2.circle(img, (cx, cy), r, (20, 20, 20), -1)
        cv2.circle(img, (cx, cy), r, (0, 0, 255), 2)
    cv2.line(img, (120, 0), (120, H), (255, 120, 0), 2)
    cv2.imwrite(str(tmp_path / "overlay.png"), img)
    (tmp_path / "image.png").write_bytes((tmp_path / "overlay.png").read_bytes())
    result = {"schema_version": 1, "units": "mm", "mode": "fused", "notes": [],
              "holes": [{"center_mm": [0, 0, 100], "center_px": [380.0, 200.0], "diameter_mm": 2.5031,
                         "sigma_diameter_mm": 0.0004, "fit_rms_mm": 0.0007, "n_edge_points": 700,
                         "quality": {"verdict": "ok"}},
                        {"center_mm": [-3, 4, 100], "center_px": [250.0, 360.0], "diameter_mm": 4.0,
                         "sigma_diameter_mm": 0.0005, "fit_rms_mm": 0.0009, "n_edge_points": 500,
                         "quality": {"verdict": "doubtful"}}],
              "lines": [{"point_mm": [-6, 0, 100], "direction": [0, 1, 0], "fit_rms_mm": 0.001}],
              "critical_dimensions": [{"hole": 0, "line": 0, "distance_mm": 12.585, "sigma_mm": 0.0007}],
              "cloud": {"mm_per_px_center": 0.02}, "timing_ms": {"total": 500.0},
              "inputs": {"image": str(tmp_path / "image.png")}}
    result["recipe"] = {"path": "plate.toml", **evaluate_recipe(parse_recipe(RECIPE), result)}
    (tmp_path / "result.json").write_text(json.dumps(result))
    os.utime(tmp_path / "result.json", (FIXED_TIME, FIXED_TIME))
    path = write_report(tmp_path, generated_utc="2026-12-17T14:05:00Z")
    return path, result


def test_report_offline_rows_callouts_and_reference(synthetic_report):
    sp = _browser()
    path, result = synthetic_report

    def look(page):
        rows = page.eval_on_selector_all("table.chars tbody tr", """rs => rs.map(r => ({
            id: r.dataset.charId, status: r.dataset.status, measured: r.dataset.measuredMm,
            cells: Array.from(r.querySelectorAll('td')).map(td => td.innerText.trim())}))""")
        embedded = page.evaluate("JSON.parse(document.getElementById('fusedge-result').textContent)")
        ov = page.locator("#overview")
        ov.scroll_into_view_if_needed()
        box = ov.bounding_box()
        shot = page.screenshot(clip=box)
        callouts = page.eval_on_selector_all("#overview g.callout circle", """cs => cs.map(c => {
            const b = c.getBoundingClientRect(); return {x: b.x + b.width / 2, y: b.y + b.height / 2,
            r: b.width / 2, n: c.parentNode.dataset.n}; })""")
        for c in callouts:  # viewport -> screenshot coordinates
            c["x"] -= box["x"]
            c["y"] -= box["y"]
        return rows, embedded, shot, callouts, page.inner_text("#verdict")

    (rows, embedded, shot, callouts, verdict), errors, refused = _open(sp, path, look)
    assert errors == [] and refused == []
    on_disk = json.loads((path.parent / "result.json").read_text())
    assert embedded == on_disk
    chars = on_disk["recipe"]["holes"] + on_disk["recipe"]["critical_dimensions"]
    # Every characteristic once, out of tolerance first (CD1 below), then doubtful (H2), then pass (H1-D).
    assert [r["id"] for r in rows] == ["CD1", "H2", "H1-D"]
    by_id = {c["id"]: c for c in chars}
    for r in rows:
        c = by_id[r["id"]]
        assert r["status"] == c["status"] and float(r["measured"]) == c["measured_mm"]
        n, cid, name, nominal, measured, dev = r["cells"][:6]
        assert (cid, name) == (c["id"], c["name"])
        assert nominal == f"{c['nominal_mm']:.4f}" and measured == f"{c['measured_mm']:.4f}"
        assert dev == f"{1e3 * c['deviation_mm']:+.1f}"
        assert r["cells"][6] == f"{1e3 * c['lower_tol_mm']:+.1f}" and r["cells"][7] == f"{1e3 * c['upper_tol_mm']:+.1f}"
        assert r["cells"][-1].startswith(c["status"].upper())
    assert verdict.startswith("FAIL") and "1 of 3 out of tolerance (0 above, 1 below)" in verdict

    img = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
    assert img.std() > 20, "the overview screenshot is blank"
    # The three callouts (H1-D, H2, CD1) sit where the DOM says, in their status colours (BGR fills).
    assert sorted(c["n"] for c in callouts) == ["1", "2", "3"]
    fills = {"1": (0xe1, 0xfb, 0xda), "2": (0xc5, 0xf8, 0xff), "3": (0xff, 0xf4, 0xdd)}  # pass, doubtful, below
    for c in callouts:
        x, y, r = int(c["x"]), int(c["y"]), c["r"]
        patch = img[int(y - r / 2): int(y + r / 2), int(x - r / 2): int(x + r / 2)].reshape(-1, 3).astype(int)
        near = np.abs(patch - np.array(fills[c["n"]])).max(axis=1) < 40
        assert near.mean() > 0.4, f"callout {c['n']} not visible at ({x}, {y})"
    small = cv2.resize(img, (640, int(round(640 * img.shape[0] / img.shape[1]))), interpolation=cv2.INTER_AREA)
    if os.environ.get("FUSEDGE_UPDATE_REFERENCE") or not REF.exists():
        if not os.environ.get("FUSEDGE_UPDATE_REFERENCE"):
            pytest.fail(f"no stored reference {REF}: run with FUSEDGE_UPDATE_REFERENCE=1 once and commit it")
        cv2.imwrite(str(REF), small)
    ref = cv2.imread(str(REF), cv2.IMREAD_COLOR)
    assert ref.shape == small.shape
    diff = np.abs(ref.astype(int) - small.astype(int))
    # Anti-aliasing and font hinting may move a few pixels; one lost callout (~200 px) is over the limit.
    assert diff.mean() < 2.0 and (diff.max(axis=2) > 60).mean() < 0.0005


def test_measure_report_end_to_end_in_browser(cli, plate, tmp_path):
    """`fusedge measure --report` on a simulated plate: the browser's table equals result.json."""
    sp = _browser()
    from fusedge.sim.plate import write_plate_scene

    s = plate(3, "plain", (480, 360))
    f = write_plate_scene(s, tmp_path / "scene")
    D = s.truth["holes"][0]["diameter_mm"]
    rec = tmp_path / "r.toml"
    rec.write_text(f'part_number = "P-1"\n[[holes]]\nid = "D1"\ndiameter_mm = {D:.4f}\nlower_tol_mm = -0.002\n'
                   f'upper_tol_mm = 0.003\n')
    out = tmp_path / "out"
    code, _, err = cli("measure", "--image", f["image"], "--cloud", f["cloud"], "--calib", f["calib"],
                       "--out", out, "--recipe", rec, "--report")
    assert code == 0, err
    res = json.loads((out / "result.json").read_text())
    rows, errors, refused = _open(sp, out / "report.html", lambda page: page.eval_on_selector_all(
        "table.chars tbody tr", "rs => rs.map(r => [r.dataset.charId, r.dataset.status, r.dataset.measuredMm])"))
    assert errors == [] and refused == []
    h = res["recipe"]["holes"][0]
    assert rows == [["D1", h["status"], repr(h["measured_mm"])]]
    # The simulator's truth: the measured diameter within 2 um of the truth, so in tolerance.
    assert abs(h["measured_mm"] - D) < 0.002 and h["status"] == "pass"


def test_repeat_report_in_browser(tmp_path):
    """A repeat report with a gauge study: the gauge rows equal repeat.json, each has its two plots."""
    sp = _browser()
    from fusedge.measure.recipe import gauge_study
    from fusedge.measure.repeat import repeat_stats

    rng = np.random.default_rng(5)
    runs = [{"holes": [{"center_mm": [0.0, 0.0, 100.0], "diameter_mm": 2.5003 + rng.normal(0, 3e-4)}],
             "lines": [{}], "critical_dimensions": [{"hole": 0, "line": 0, "distance_mm": 12.6 + rng.normal(0, 2e-3)}]}
            for _ in range(30)]
    recipe = parse_recipe('[[holes]]\nid = "D1"\ndiameter_mm = 2.5\ntolerance_mm = 0.01\nreference_mm = 2.5\n'
                          '[[critical_dimensions]]\nid = "L1"\nhole = "D1"\ndistance_mm = 12.6\ntolerance_mm = 0.01\n'
                          'reference_mm = 12.6\n')
    stats = repeat_stats(runs)
    stats["gauge_study"] = gauge_study(recipe, runs)
    (tmp_path / "repeat.json").write_text(json.dumps(stats))
    path = write_report(tmp_path)

    def look(page):
        rows = page.eval_on_selector_all("#gauge tr.gauge", """rs => rs.map(r => ({id: r.dataset.charId,
            cg: r.dataset.cg, cells: Array.from(r.querySelectorAll('td')).map(td => td.innerText.trim())}))""")
        n_svg = page.eval_on_selector_all("#gauge .plots svg", "s => s.length")
        return rows, n_svg, page.inner_text("#verdict")

    (rows, n_svg, verdict), errors, refused = _open(sp, path, look)
    assert errors == [] and refused == []
    g = stats["gauge_study"]["characteristics"]
    assert [r["id"] for r in rows] == ["D1", "L1"] and n_svg == 4
    for r, x in zip(rows, g):
        assert float(r["cg"]) == x["cg"] and r["cells"][9] == f"{x['cg']:.2f}" and r["cells"][10] == f"{x['cgk']:.2f}"
        assert r["cells"][-1].startswith("CAPABLE" if x["capable"] else "NOT CAPABLE")
    # D1: s = 0.3 um against T = 10 um -> capable; L1: s = 2 um -> Cg about 0.17, not capable.
    assert g[0]["capable"] is True and g[1]["capable"] is False and verdict.startswith("GAUGE NOT CAPABLE")
