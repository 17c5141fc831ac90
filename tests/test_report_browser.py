"""report.html, the comparison report and index.html in headless Chromium through Selenium and
Debian's chromium-driver (one browser session for the module): no console message or script
error; every section reachable from the sticky navigation; every drawn chart with data (canvas
drawn, points, series with finite values); log axes labelled at their decades, linear axes with
at least two ticks, event labels that do not overlap, at most three legend entries shown with
the rest behind a toggle; the cursor linked across charts and the zoom followed by every chart;
the comparison page showing each candidate's changed values; no horizontal scroll at 1400 px
for the report and the index, and the index's sorting, filtering and column chooser.
Screenshots of the viewport are saved beside the pages (full pages in $QUADLOG_SCREENSHOTS
when set) for a person to look at.

Skips cleanly when selenium, /usr/bin/chromium or chromedriver is missing (.ci/run installs the
Debian packages chromium and chromium-driver).
"""

from __future__ import annotations

import os
import re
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
    """The viewport as a PNG beside the page; the whole page too when $QUADLOG_SCREENSHOTS is
    set (resizing the window to the page's height is slow)."""
    png = page.parent / f"{name}.png"
    d.save_screenshot(str(png))
    extra = os.environ.get("QUADLOG_SCREENSHOTS")
    if extra:
        h = int(d.execute_script("return document.body.scrollHeight"))
        d.set_window_size(1400, min(max(h, 600), 15000))
        Path(extra).mkdir(parents=True, exist_ok=True)
        d.save_screenshot(str(Path(extra) / png.name))
        d.set_window_size(1400, 1000)
    assert png.stat().st_size > 20_000
    return png


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("reports")
    df = synthetic_traces(12.0, 200.0, seed=11)
    from test_report_html import MIXER

    s = synthetic_summary(df)
    # coincident events (their labels must not overlap) and the flight's phases
    s["tracking"]["settling_time_s"] = s["safety"]["min_clearance_time_s"] = 5.0
    df["t_log_s"] = df["t_s"] + 1.0
    s["phases"] = {"source": "test", "known": True, "end_s": 13.0,
                   "spans": [{"phase": "on_ground", "start_s": 0.0, "end_s": 2.0},
                             {"phase": "airborne", "start_s": 2.0, "end_s": 13.0}],
                   "modes": [{"mode": "offboard", "start_s": 0.0, "end_s": 13.0}]}
    out = {"full": write_report(d / "full", s, df, extras=MIXER)}
    dm = synthetic_traces(8.0, 100.0, seed=12, commands=False, mocap=False, vision=False)
    out["minimal"] = write_report(d / "minimal", synthetic_summary(dm, commands=False,
                                                                   mocap=False), dm)
    base = synthetic_traces(10.0, 100.0, seed=13)
    cand = synthetic_traces(10.0, 100.0, seed=14)
    out["compare"] = render_comparison_report(
        d / "compare" / "whatif.html", "What if", [("logged", df), ("baseline", base),
                                                    ("candidate", cand)],
        diverged_at_s={"candidate": 7.0},
        changes={"candidate": {"controller.kp": {"baseline": 3.0, "candidate": 4.5},
                               "controller.cbf": {"baseline": True, "candidate": False}}},
        figures=[("settling time [s]", "lower", {"baseline": 2.0, "candidate": 1.5})],
        baseline="baseline")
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
        assert c["points"] > 10 and c["series"] >= 1 and c["w"] > 240 and c["h"] > 50, c
    # every drawn chart has data: a series with finite values, not only a drawn frame
    empty = d.execute_script(
        "return window.QUADLOG.charts.filter(function(c){return !c.plot.data.slice(1).some("
        "function(y){return Array.prototype.some.call(y, function(v){return v!=null && "
        "isFinite(v);});});}).map(function(c){return c.panel;});")
    assert empty == [], empty
    # no horizontal scroll at 1400 px, and the charts side by side (a grid of two columns)
    sw, cw = d.execute_script("return [document.documentElement.scrollWidth,"
                              " document.documentElement.clientWidth];")
    assert sw <= cw, (sw, cw)
    if which == "full":
        cols = d.execute_script("return getComputedStyle(document.querySelector('.grid'))"
                                ".gridTemplateColumns.split(' ').length")
        assert cols >= 2
    if which == "full":
        assert {c["panel"] for c in got} >= {"plot-altitude", "plot-u-z", "plot-torque",
                                             "plot-observer", "plot-cbf", "plot-motors"}
    shot(d, pages[which], f"report-{which}")


def test_every_section_is_reachable_from_the_navigation(driver: Any,
                                                      pages: dict[str, Path]) -> None:
    from quadlog.report.page import SECTIONS

    d = driver
    open_page(d, pages["full"])
    links = d.find_elements("css selector", "#nav a")
    assert [a.get_attribute("href").rsplit("#", 1)[1] for a in links] == [
        f"sec-{k}" for k, _ in SECTIONS]
    links[3].click()  # a real click on one link, the rest in one script (each a click)
    got = d.execute_script(
        "var nav=document.getElementById('nav'), out=[];"
        "Array.from(nav.querySelectorAll('a')).forEach(function(a){"
        " window.scrollTo(0, document.body.scrollHeight); a.click();"
        " var key=a.getAttribute('href').slice(1);"
        " out.push([key, document.getElementById(key).getBoundingClientRect().top,"
        "  nav.getBoundingClientRect().top, nav.getBoundingClientRect().height,"
        "  window.innerHeight + window.scrollY >= document.body.scrollHeight - 2]);});"
        "return out;")
    for key, top, nav_top, nav_h, at_end in got:
        # the section's heading just below the sticky navigation (or the page has ended),
        # and the navigation still on screen (sticky)
        assert (nav_h - 2 <= top <= nav_h + 60) or (at_end and 0 <= top < 1000), (key, top)
        assert nav_top == 0, (key, nav_top)


def test_axes_labels_and_legends_read_well(driver: Any, pages: dict[str, Path]) -> None:
    """Log axes are labelled at their decades (every other one printed "--"); a linear axis
    has at least two ticks (tau_z showed only "0"); event labels never overlap (two events at
    the same time printed on top of each other); a legend lists at most three entries, the
    rest behind "+N more"."""
    d = driver
    for which in ("full", "compare"):
        open_page(d, pages[which])
        axes = d.execute_script(
            "return window.QUADLOG.charts.map(function(c){var a=c.plot.axes[1];"
            " return [c.panel, (a._values||[]).map(String), !!c.plot.scales.y.distr &&"
            " c.plot.scales.y.distr===3];});")
        for panel, vals, log in axes:
            assert "--" not in vals, (panel, vals)
            shown = [v for v in vals if v]
            assert len(shown) >= 2, (panel, vals)
            if log:
                assert all(re.fullmatch(r"(1e-?\d+|0\.0*1|1|10+)", v) for v in shown), vals
        boxes = d.execute_script("return window.QUADLOG.charts.map(function(c){"
                                 "return c.plot.qdLabels||[];});")
        if which == "full":  # labels to keep apart: two events at the same time
            assert max(len(bx) for bx in boxes) >= 3, boxes[:2]
        for bx in boxes:
            for i, a in enumerate(bx):
                for b in bx[i + 1:]:
                    apart = (a[0] + a[2] <= b[0] or b[0] + b[2] <= a[0]
                             or a[1] + a[3] <= b[1] or b[1] + b[3] <= a[1])
                    assert apart, (a, b)
        legends = d.execute_script(
            "return Array.from(document.querySelectorAll('.u-legend')).map(function(l){"
            "return Array.from(l.querySelectorAll('tr.u-series')).slice(1).filter("
            "function(r){return r.offsetParent!==null;}).length;});")
        assert legends and max(legends) <= 3, legends
    # the comparison's legends have more than three entries: the toggle shows them
    btn = d.find_element("css selector", "button.qd-more-btn")
    leg = btn.find_element("xpath", "preceding-sibling::table[1]")
    before = len([r for r in leg.find_elements("css selector", "tr.u-series")
                  if r.is_displayed()])
    d.execute_script("arguments[0].scrollIntoView({block:'center'})", btn)
    btn.click()
    after = len([r for r in leg.find_elements("css selector", "tr.u-series")
                 if r.is_displayed()])
    assert after > before


def test_comparison_page_shows_each_candidates_changes(driver: Any,
                                                      pages: dict[str, Path]) -> None:
    d = driver
    assert open_page(d, pages["compare"]) == []
    table = d.find_element("id", "changes")
    assert table.is_displayed()
    rows = [[c.text for c in r.find_elements("css selector", "th, td")]
            for r in table.find_elements("css selector", "tbody tr")]
    assert ["candidate", "controller.kp", "3", "4.5"] in rows
    assert ["controller.cbf", "true", "false"] in rows
    delta = d.find_element("css selector", "#figures-delta td.delta").text
    assert delta == "-0.5 (\u25b2 better)"
    # the page sits above the panels: the changes come before the first chart
    y_changes = table.location["y"]
    y_chart = d.find_element("css selector", "figure.plot").location["y"]
    assert y_changes < y_chart
    shot(d, pages["compare"], "compare-top")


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
        "return Array.from(document.querySelectorAll('.u-legend')).filter(function(l){"
        " return !l.closest('#plot-kalman-charts');})"  # its updates are sparse: n/a between
        ".map(function(l){"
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
    d.execute_script("window.QUADLOG.charts[0].plot.setScale('x', {min: 3, max: 8});")
    scales = d.execute_script(
        "return window.QUADLOG.charts.filter(function(c){return c.plot.qdSync==='t';})"
        ".map(function(c){return [c.plot.scales.x.min, c.plot.scales.x.max];});")
    assert scales and all(s == [3, 8] for s in scales), scales[:3]
    d.find_element("id", "reset-zoom").click()
    lo, hi = d.execute_script("var p=window.QUADLOG.charts[0].plot;"
                              "return [p.scales.x.min, p.scales.x.max];")
    assert lo == pytest.approx(0.0) and hi > 11


# the columns of a gain-change what-if batch (the one whose index overflowed 1400 px): a
# what-if's own verdict and the fidelity beside the tracking figure of the same name
INDEX_COLS = ["log", "variant", "state_source", "status", "overall", "commands_match", "safety",
              "observer_bound", "tracking_converged", "plausibility", "actuators_within_limits",
              "safety.min_clearance_m", "safety.min_clearance_true_m",
              "safety.cbf_active_fraction", "tracking.position_rmse_m",
              "tracking.settling_time_s", "fidelity.position_rmse_m",
              "effort.saturated_fraction", "n_steps", "config_hash", "report"]


@pytest.fixture(scope="module")
def index_page(pages: dict[str, Path]) -> Path:
    root = pages["full"].parent.parent
    rel = os.path.relpath(pages["full"], root)
    base = {"state_source": "auto", "source_used": "logged", "config_hash": "f" * 64,
            "n_steps": 12000, "reason": None, "report": rel, "tracking_converged": "pass",
            "actuators_within_limits": "fail", "safety.min_clearance_true_m": 0.0893,
            "safety.cbf_active_fraction": 0.998, "tracking.position_rmse_m": 0.4141,
            "fidelity.position_rmse_m": 0.002024, "effort.saturated_fraction": 0.4543}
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
