"""report.html, the comparison report and index.html in headless Chromium through Selenium and
Debian's chromium-driver: no console message or script error, every chart present with data
(canvas drawn, points and series), the cursor linked across charts (a mouse move over one chart
fills the value readouts of every other), zoom followed by every chart, and the index's
sorting, filtering and column chooser. Screenshots are saved beside the pages (and in
$QUADLOG_SCREENSHOTS when set) for a person to look at.

Skips cleanly when selenium, /usr/bin/chromium or chromedriver is missing (.ci/run installs the
Debian packages chromium and chromium-driver).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

import pytest

from quadlog.report import render_comparison_report, write_report
from quadlog.report.index import write_index_html
from quadlog.report.synthetic import synthetic_summary, synthetic_traces

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("QUADLOG_CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         "--disable-dev-shm-usage", "--hide-scrollbars"]


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Any:
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium)")
    exe = shutil.which("chromedriver") or "/usr/bin/chromedriver"
    if not os.path.isfile(exe):
        pytest.skip("chromedriver not installed (apt-get install chromium-driver)")
    profile = tmp_path_factory.mktemp("profile")  # a fresh --user-data-dir
    opts = webdriver.ChromeOptions()
    for f in [*FLAGS, f"--user-data-dir={profile}", "--window-size=1400,1000"]:
        opts.add_argument(f)
    opts.binary_location = CHROMIUM
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(exe), options=opts)
    try:
        yield d
    finally:
        d.quit()


def open_page(d: Any, page: Path) -> list[dict]:
    d.get(page.as_uri())
    for _ in range(100):
        if d.execute_script("return document.readyState") == "complete":
            break
        time.sleep(0.05)
    return d.get_log("browser")


def shot(d: Any, page: Path, name: str) -> Path:
    h = int(d.execute_script("return document.body.scrollHeight"))
    d.set_window_size(1400, min(max(h, 600), 15000))
    png = page.parent / f"{name}.png"
    d.save_screenshot(str(png))
    d.set_window_size(1400, 1000)
    extra = os.environ.get("QUADLOG_SCREENSHOTS")
    if extra:
        Path(extra).mkdir(parents=True, exist_ok=True)
        shutil.copy(png, Path(extra) / png.name)
    assert png.stat().st_size > 20_000
    return png


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("reports")
    df = synthetic_traces(60.0, 200.0, seed=11)
    from test_report_html import MIXER

    out = {"full": write_report(d / "full", synthetic_summary(df), df, extras=MIXER)}
    dm = synthetic_traces(20.0, 100.0, seed=12, commands=False, mocap=False, vision=False)
    out["minimal"] = write_report(d / "minimal", synthetic_summary(dm, commands=False,
                                                                   mocap=False), dm)
    base = synthetic_traces(30.0, 100.0, seed=13)
    cand = synthetic_traces(30.0, 100.0, seed=14)
    out["compare"] = render_comparison_report(
        d / "compare" / "whatif.html", "What if", [("logged", df), ("baseline", base),
                                                    ("candidate", cand)],
        diverged_at_s={"candidate": 12.0})
    return out


def charts(d: Any) -> list[dict]:
    return d.execute_script(
        "var q=window.QUADLOG; if(!q||!q.ready){return null;}"
        "return q.charts.map(function(c){return {panel:c.panel, points:c.points,"
        " series:c.series, w:c.plot.over.clientWidth, h:c.plot.over.clientHeight};});")


def test_console_check_catches_errors(driver: Any, tmp_path: Path) -> None:
    """Positive control: the console check does see a script error."""
    page = tmp_path / "bad.html"
    page.write_text("<!DOCTYPE html><html><body><p>x</p><script>no_such_fn();</script>"
                    "</body></html>")
    logs = open_page(driver, page)
    assert any("no_such_fn" in e["message"] for e in logs)


@pytest.mark.parametrize("which", ["full", "minimal", "compare"])
def test_every_chart_is_drawn_without_errors(driver: Any, pages: dict[str, Path],
                                             which: str) -> None:
    d = driver
    logs = open_page(d, pages[which])
    assert logs == [], logs
    got = charts(d)
    assert got, "the report's script did not run"
    boxes = d.execute_script("return Array.from(document.querySelectorAll('.charts'))"
                             ".map(function(b){return [b.id, b.querySelectorAll('canvas')"
                             ".length];});")
    assert boxes and all(n >= 1 for _, n in boxes), boxes  # every chart box has a canvas
    for c in got:
        assert c["points"] > 10 and c["series"] >= 1 and c["w"] > 500 and c["h"] > 50, c
    if which == "full":
        assert {c["panel"] for c in got} >= {"plot-altitude", "plot-u-z", "plot-torque",
                                             "plot-observer", "plot-cbf", "plot-motors"}
    shot(d, pages[which], f"report-{which}")


def test_cursor_is_linked_across_charts(driver: Any, pages: dict[str, Path]) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    d = driver
    open_page(d, pages["full"])
    overs = d.find_elements("css selector", "#plot-altitude-charts .u-over")
    assert overs
    d.execute_script("arguments[0].scrollIntoView({block:'center'})", overs[0])
    ActionChains(d).move_to_element_with_offset(overs[0], 60, 10).perform()
    time.sleep(0.2)
    read = d.execute_script(
        "return Array.from(document.querySelectorAll('.u-legend')).map(function(l){"
        " return Array.from(l.querySelectorAll('.u-value')).map(function(v){"
        "  return v.textContent;});});")
    times = d.execute_script(
        "return window.QUADLOG.charts.filter(function(c){return c.plot.cursor.idx!=null;})"
        ".map(function(c){return [c.panel, c.plot.data[0][c.plot.cursor.idx]];});")
    # the time readout is the same in every time chart, and the values are numbers
    t_alt = [t for p, t in times if p == "plot-altitude"][0]
    t_uz = [t for p, t in times if p == "plot-u-z"][0]
    assert t_alt == pytest.approx(t_uz, abs=0.2)
    filled = [vals for vals in read if vals and vals[0] not in ("--", "")]
    assert len(filled) >= 10, read[:5]  # the other charts' readouts, not only the hovered one
    for vals in filled:
        assert any(v not in ("--", "") for v in vals[1:])


def test_zoom_is_followed_by_every_chart(driver: Any, pages: dict[str, Path]) -> None:
    d = driver
    open_page(d, pages["full"])
    d.execute_script("window.QUADLOG.charts[0].plot.setScale('x', {min: 10, max: 20});")
    scales = d.execute_script(
        "return window.QUADLOG.charts.filter(function(c){return c.plot.qdSync==='t';})"
        ".map(function(c){return [c.plot.scales.x.min, c.plot.scales.x.max];});")
    assert scales and all(s == [10, 20] for s in scales), scales[:3]
    d.find_element("id", "reset-zoom").click()
    lo, hi = d.execute_script("var p=window.QUADLOG.charts[0].plot;"
                              "return [p.scales.x.min, p.scales.x.max];")
    assert lo == pytest.approx(0.0) and hi > 59


INDEX_COLS = ["log", "variant", "state_source", "status", "overall", "safety",
              "safety.min_clearance_m", "tracking.settling_time_s", "n_steps", "config_hash",
              "report"]


@pytest.fixture(scope="module")
def index_page(pages: dict[str, Path]) -> Path:
    root = pages["full"].parent.parent
    rel = os.path.relpath(pages["full"], root)
    base = {"state_source": "auto", "source_used": "logged", "config_hash": "f" * 64,
            "n_steps": 12000, "reason": None, "report": rel}
    rows = [
        {**base, "log": "../logs/b.mcap", "variant": "base", "status": "ok", "overall": "pass",
         "safety": "pass", "safety.min_clearance_m": 0.25, "tracking.settling_time_s": 4.0},
        {**base, "log": "../logs/sim_a.mcap", "variant": "kp=4", "status": "ok",
         "overall": "fail", "safety": "fail", "safety.min_clearance_m": -0.03,
         "tracking.settling_time_s": 6.5, "expect": {"safety": "fail"},
         "outcome": "as expected"},
        {**base, "log": "../logs/c.bag", "variant": "base", "status": "failed",
         "overall": "error", "safety": None, "safety.min_clearance_m": None, "report": None,
         "tracking.settling_time_s": None, "reason": "LogReadError: truncated " * 30},
        {**base, "log": "../logs/d.mcap", "variant": "gamma=1", "status": "ok",
         "overall": "pass", "safety": "pass", "safety.min_clearance_m": 1.5,
         "tracking.settling_time_s": 3.0, "expect": {"safety": "fail"},
         "outcome": "unexpected: safety pass (expected fail)"},
    ]
    return write_index_html(root / "index.html", rows, INDEX_COLS, "Batch: gains")


def column(d: Any, key: str) -> list[str]:
    return d.execute_script(
        "var ths=Array.from(document.querySelectorAll('#index thead th'));"
        f"var i=ths.findIndex(function(t){{return t.title==='{key}';}});"
        "return Array.from(document.querySelectorAll('#index tbody tr'))"
        ".filter(function(r){return !r.classList.contains('hidden');})"
        ".map(function(r){return r.cells[i].textContent.trim();});")


def test_index_fits_sorts_filters_and_chooses_columns(driver: Any, index_page: Path) -> None:
    d = driver
    assert open_page(d, index_page) == []
    # no horizontal scrolling at 1400 px, no row taller than two lines of text
    sw, cw = d.execute_script("return [document.documentElement.scrollWidth,"
                              " document.documentElement.clientWidth];")
    assert sw <= cw, (sw, cw)
    heights = d.execute_script("return Array.from(document.querySelectorAll('#index tbody tr'))"
                               ".map(function(r){return r.getBoundingClientRect().height;});")
    assert max(heights) < 60, heights
    first = d.execute_script("return document.querySelector('#index thead th').title")
    assert first == "report"
    assert column(d, "log") == ["b.mcap", "sim_a.mcap", "c.bag", "d.mcap"]  # no ../ paths
    d.find_element("css selector", 'th[title="safety.min_clearance_m"] button').click()
    assert column(d, "safety.min_clearance_m") == ["-0.03", "0.25", "1.5", "\u2014"]
    d.find_element("css selector", 'th[title="safety.min_clearance_m"] button').click()
    assert column(d, "safety.min_clearance_m") == ["1.5", "0.25", "-0.03", "\u2014"]
    d.find_element("id", "filter").send_keys("gamma")
    assert column(d, "log") == ["d.mcap"]
    d.find_element("id", "filter").clear()
    d.find_element("id", "filter").send_keys(" ")
    # the column chooser: n_steps hidden at first, shown when ticked
    th = d.find_element("css selector", 'th[title="n_steps"]')
    assert not th.is_displayed()
    d.find_element("css selector", ".chooser summary").click()
    d.find_element("css selector", '.chooser label[title="n_steps"] input').click()
    assert th.is_displayed()
    d.find_element("css selector", '.chooser label[title="n_steps"] input').click()
    d.find_element("css selector", ".chooser summary").click()
    shot(d, index_page, "index")
    d.find_element("css selector", 'a[href$="report.html"]').click()
    assert d.execute_script("return document.querySelectorAll('figure.plot, li.missing')"
                            ".length") >= 20
    assert [e for e in d.get_log("browser") if e.get("level") in ("SEVERE", "WARNING")] == []
