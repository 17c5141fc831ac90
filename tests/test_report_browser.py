"""report.html and index.html in headless Chromium: a screenshot that is not blank, no console
message or error, every plot figure (with its SVG) in the rendered DOM; the index sorts and
filters when driven through chromedriver (W3C WebDriver over plain HTTP, stdlib only).

Skips cleanly when /usr/bin/chromium (or chromedriver, for the click tests) is absent; .ci/run
installs the Debian packages chromium and chromium-driver so CI runs these.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from quadlog.report import write_report
from quadlog.report.index import write_index_html
from quadlog.report.plots import PLOT_IDS
from quadlog.report.synthetic import synthetic_summary, synthetic_traces

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("QUADLOG_CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--disable-dev-shm-usage"]


def chromium() -> str:
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium)")
    return CHROMIUM


def run_chromium(args: list[str], tmp: Path, timeout: float = 90.0) -> subprocess.CompletedProcess:
    profile = tmp / f"profile-{time.monotonic_ns()}"  # a fresh --user-data-dir every run
    cmd = [chromium(), *FLAGS, f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
           *args]
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def console_lines(stderr: str) -> list[str]:
    """Console output of the page (console.*, uncaught exceptions, CSP refusals)."""
    return [ln for ln in stderr.splitlines()
            if ":CONSOLE" in ln or "Uncaught" in ln or "Refused to" in ln]


def dump_dom(page: Path, tmp: Path) -> tuple[str, list[str]]:
    r = run_chromium(["--virtual-time-budget=2000", "--dump-dom", page.as_uri()], tmp)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout, console_lines(r.stderr)


def screenshot(page: Path, tmp: Path, height: int) -> Path:
    png = tmp / (page.parent.name + ".png")
    r = run_chromium([f"--screenshot={png}", f"--window-size=1280,{height}", page.as_uri()], tmp)
    assert r.returncode == 0, r.stderr[-2000:]
    assert png.is_file() and png.stat().st_size > 10_000
    return png


def assert_not_blank(png: Path, bands: int = 3) -> None:
    from PIL import Image, ImageStat

    with Image.open(png) as im:
        g = im.convert("L")
        stat = ImageStat.Stat(g)
        assert stat.stddev[0] > 10.0, "screenshot is (nearly) uniform"
        # ink in every horizontal band (top, middle, bottom): the page rendered past the header
        w, h = g.size
        for k in range(bands):
            band = g.crop((0, k * h // bands, w, (k + 1) * h // bands))
            assert ImageStat.Stat(band).stddev[0] > 5.0, f"band {k} of the screenshot is blank"


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    chromium()
    d = tmp_path_factory.mktemp("reports")
    out = {}
    df = synthetic_traces(60.0, 200.0, seed=11)
    out["full"] = write_report(d / "full", synthetic_summary(df), df)
    dm = synthetic_traces(20.0, 100.0, seed=12, commands=False, mocap=False, vision=False)
    out["minimal"] = write_report(d / "minimal", synthetic_summary(dm, commands=False,
                                                                   mocap=False), dm)
    return out


def test_console_check_catches_errors(tmp_path: Path) -> None:
    """Positive control: the console check does see a script error."""
    page = tmp_path / "bad.html"
    page.write_text("<!DOCTYPE html><html><body><p>x</p><script>no_such_fn();</script>"
                    "</body></html>")
    _, lines = dump_dom(page, tmp_path)
    assert any("no_such_fn" in ln for ln in lines)


@pytest.mark.parametrize("which", ["full", "minimal"])
def test_report_renders(reports: dict[str, Path], which: str, tmp_path: Path) -> None:
    page = reports[which]
    dom, lines = dump_dom(page, tmp_path)
    assert lines == [], lines
    for pid in PLOT_IDS:
        m = re.search(rf'<figure id="{pid}"[^>]*>(.*?)</figure>', dom, flags=re.S)
        assert m, f"{pid} missing from the DOM"
        if which == "full":
            assert "<svg" in m.group(1), f"{pid} has no drawing"
    assert '<section id="verdicts">' in dom and '<nav id="contents"' in dom
    if which == "minimal":
        assert 'class="plot missing"' in dom
    png = screenshot(page, tmp_path, 4000)
    assert_not_blank(png)


def test_report_prints(reports: dict[str, Path], tmp_path: Path) -> None:
    pdf = tmp_path / "report.pdf"
    r = run_chromium(["--no-pdf-header-footer", f"--print-to-pdf={pdf}",
                      reports["full"].as_uri()], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    data = pdf.read_bytes()
    assert data[:5] == b"%PDF-"
    assert len(re.findall(rb"/Type\s*/Page\b", data)) >= 3  # a multi-page printout


INDEX_COLS = ["log", "variant", "status", "overall", "safety.min_clearance_m", "report"]


def index_rows(report_rel: str) -> list[dict[str, Any]]:
    return [
        {"log": "b.mcap", "variant": "base", "status": "ok", "overall": "pass",
         "safety.min_clearance_m": 0.25, "report": report_rel, "reason": None},
        {"log": "a.mcap", "variant": "kp=4", "status": "ok", "overall": "fail",
         "safety.min_clearance_m": -0.03, "report": report_rel, "reason": None},
        {"log": "c.bag", "variant": "base", "status": "failed", "overall": "error",
         "safety.min_clearance_m": None, "report": None, "reason": "LogReadError: truncated"},
        {"log": "d.mcap", "variant": "gamma=1", "status": "ok", "overall": "pass",
         "safety.min_clearance_m": 1.5, "report": report_rel, "reason": None},
    ]


@pytest.fixture(scope="module")
def index_page(reports: dict[str, Path]) -> Path:
    root = reports["full"].parent.parent
    rel = os.path.relpath(reports["full"], root)
    return write_index_html(root / "index.html", index_rows(rel), INDEX_COLS, "Batch: gains")


def test_index_renders(index_page: Path, tmp_path: Path) -> None:
    dom, lines = dump_dom(index_page, tmp_path)
    assert lines == [], lines
    assert dom.count("<tr>") == 1 + 4
    assert_not_blank(screenshot(index_page, tmp_path, 400), bands=2)


# ---------------------------------------------------------------------------------------------
# clicking: chromedriver over HTTP


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Driver:
    def __init__(self, base: str) -> None:
        self.base = base
        self.sid = ""

    def call(self, method: str, path: str, body: Any = None) -> Any:
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return json.loads(r.read() or b"{}").get("value")
        except urllib.error.HTTPError as err:
            raise AssertionError(f"{method} {path}: {err.read()[:500]!r}") from None

    def s(self, method: str, path: str, body: Any = None) -> Any:
        return self.call(method, f"/session/{self.sid}{path}", body)

    def js(self, script: str) -> Any:
        return self.s("POST", "/execute/sync", {"script": script, "args": []})

    def click(self, css: str) -> None:
        el = self.s("POST", "/element", {"using": "css selector", "value": css})
        self.s("POST", f"/element/{next(iter(el.values()))}/click", {})


@pytest.fixture
def driver(tmp_path: Path):
    chromium()
    exe = shutil.which("chromedriver")
    if not exe:
        pytest.skip("chromedriver not installed (apt-get install chromium-driver)")
    port = _free_port()
    proc = subprocess.Popen([exe, f"--port={port}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    d = Driver(f"http://127.0.0.1:{port}")
    try:
        for _ in range(100):
            try:
                d.call("GET", "/status")
                break
            except (urllib.error.URLError, ConnectionError, AssertionError):
                time.sleep(0.1)
        caps = {"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:loggingPrefs": {"browser": "ALL"},
            "goog:chromeOptions": {"binary": CHROMIUM,
                                   "args": [*FLAGS, f"--user-data-dir={tmp_path / 'wd'}",
                                            "--window-size=1280,900"]}}}}
        v = d.call("POST", "/session", caps)
        d.sid = v["sessionId"]
        yield d
        d.call("DELETE", f"/session/{d.sid}")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def column(d: Driver, i: int) -> list[str]:
    return d.js("return Array.from(document.querySelectorAll('#index tbody tr'))"
                f".filter(r => !r.classList.contains('hidden')).map(r => r.cells[{i}]"
                ".textContent.trim());")


def test_index_sorts_and_filters(driver: Driver, index_page: Path) -> None:
    d = driver
    d.s("POST", "/url", {"url": index_page.as_uri()})
    i_clear = INDEX_COLS.index("safety.min_clearance_m")
    assert column(d, 0) == ["b.mcap", "a.mcap", "c.bag", "d.mcap"]  # input order
    d.click('th[title="safety.min_clearance_m"] button')
    assert column(d, i_clear) == ["-0.03", "0.25", "1.5", "\u2014"]  # numeric, empty last
    assert d.js("return document.querySelector('th[title=\"safety.min_clearance_m\"]')"
                ".getAttribute('aria-sort')") == "ascending"
    d.click('th[title="safety.min_clearance_m"] button')
    assert column(d, i_clear) == ["1.5", "0.25", "-0.03", "\u2014"]  # reversed, empty still last
    d.click('th[title="log"] button')
    assert column(d, 0) == ["a.mcap", "b.mcap", "c.bag", "d.mcap"]
    # filter by typed text
    el = d.s("POST", "/element", {"using": "css selector", "value": "#filter"})
    d.s("POST", f"/element/{next(iter(el.values()))}/value", {"text": "fail"})
    assert sorted(column(d, 0)) == ["a.mcap", "c.bag"]  # overall fail and status failed
    assert d.js("return document.getElementById('shown').textContent") == "2"
    # the report link opens the report
    d.click('a[href$="report.html"]')
    assert d.js("return document.querySelectorAll('figure.plot').length") == len(PLOT_IDS)
    logs = d.s("POST", "/se/log", {"type": "browser"}) or []
    bad = [e for e in logs if e.get("level") in ("SEVERE", "WARNING")]
    assert bad == [], bad
