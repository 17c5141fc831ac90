"""report.html from synthetic traces + summaries: full, minimal (no commands / mocap / vision),
NaN-laden and empty inputs. Checks structure (valid nesting, unique ids, every figure anchor),
content (verdicts first, the summary's figures, warnings escaped), self-containment and size."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from quadlog.errors import QuadlogError
from quadlog.report import plots as P
from quadlog.report import render_report, write_report
from quadlog.report.html import fmt_num
from quadlog.report.synthetic import synthetic_summary, synthetic_traces

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source",
        "track", "wbr"}


class Checker(HTMLParser):
    """Collects ids, figure ids and nesting errors (SVG elements may self-close)."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.ids: list[str] = []
        self.figures: dict[str, dict[str, bool]] = {}
        self.refs: list[str] = []
        self.external: list[str] = []
        self.tags: list[str] = []
        self.img_alts: list[str | None] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.append(tag)
        if "id" in a and a["id"]:
            self.ids.append(a["id"])
        if tag == "figure" and a.get("id"):
            self.figures[a["id"]] = {"svg": False, "img": False,
                                     "missing": "missing" in (a.get("class") or "")}
        if tag in ("svg", "img"):
            for f in self.open_figures():
                self.figures[f][tag] = True
        if tag == "img":
            self.img_alts.append(a.get("alt"))
        for k, v in attrs:
            if v and k in ("src", "href", "xlink:href", "action", "data"):
                if re.match(r"\s*(https?:|//|ftp:)", v):
                    self.external.append(f"{tag} {k}={v}")
                if v.startswith("#"):
                    self.refs.append(v[1:])
            if v and "url(" in v:
                self.refs += re.findall(r"url\(#([^)]+)\)", v)
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag: str) -> None:
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}> with open {self.stack[-3:]}")
            if tag in self.stack:
                while self.stack and self.stack.pop() != tag:
                    pass
            return
        self.stack.pop()

    def open_figures(self) -> list[str]:
        return [f for f in self.figures if "figure" in self.stack]

    def handle_data(self, data: str) -> None:
        pass


def check(html: str) -> Checker:
    c = Checker()
    # figure tracking: note which figure is open
    c.feed(html)
    c.close()
    return c


def parse_figures(html: str) -> dict[str, str]:
    """figure id -> its inner HTML (figures do not nest)."""
    return {m.group(1): m.group(2) for m in
            re.finditer(r'<figure id="([^"]+)"[^>]*>(.*?)</figure>', html, flags=re.S)}


@pytest.fixture(scope="module")
def full() -> tuple[dict, pd.DataFrame, str]:
    df = synthetic_traces(60.0, 200.0, seed=1)
    s = synthetic_summary(df)
    s["warnings"].append("topic </li><script>alert('x')</script> & more")
    return s, df, render_report(s, df)


@pytest.fixture(scope="module")
def minimal() -> tuple[dict, pd.DataFrame, str]:
    df = synthetic_traces(20.0, 100.0, seed=2, commands=False, mocap=False, vision=False)
    s = synthetic_summary(df, commands=False, mocap=False)
    return s, df, render_report(s, df)


def test_full_report_structure(full) -> None:
    s, df, html = full
    c = check(html)
    assert c.errors == [], c.errors[:5]
    assert c.stack == [], c.stack
    dup = {i for i in c.ids if c.ids.count(i) > 1}
    assert not dup, f"duplicate ids {sorted(dup)[:5]}"
    missing_refs = set(c.refs) - set(c.ids)
    assert not missing_refs, f"dangling references {sorted(missing_refs)[:5]}"
    figs = parse_figures(html)
    for pid in P.PLOT_IDS:
        assert pid in figs, pid
        assert "<svg" in figs[pid], f"{pid} not drawn"
        assert "<figcaption>" in figs[pid]
        assert f'aria-labelledby="{pid}-title"' in figs[pid], "svg has no accessible name"
    # a table of contents links every figure
    toc = html[html.index('<nav id="contents"'):html.index("</nav>")]
    for pid in P.PLOT_IDS:
        assert f'href="#{pid}"' in toc
    assert "<table" in html and "<th scope=\"col\">" in html


def test_verdicts_come_first_then_key_figures(full) -> None:
    s, df, html = full
    i_v = html.index('id="verdicts"')
    i_k = html.index('id="key-figures"')
    i_p = html.index('id="plots"')
    i_fig = html.index("<figure")
    assert i_v < i_k < i_p < i_fig
    assert html.index("<header>") < i_v
    # every verdict is a row with a word, not only a colour
    verdicts = html[i_v:i_k]
    for name, v in s["verdicts"].items():
        row = re.search(rf'<tr id="verdict-{name}">(.*?)</tr>', verdicts, flags=re.S)
        assert row, name
        word = {"pass": "PASS", "fail": "FAIL", "n/a": "N/A"}[v["status"]]
        assert word in row.group(1)
        assert f"st-{v['status'].replace('n/a', 'na')}" in row.group(1)
    assert "Overall: FAIL" in verdicts  # synthetic full summary fails commands_match


def test_header_and_key_figures_show_summary_values(full) -> None:
    s, df, html = full
    header = html[html.index("<header>"):html.index("</header>")]
    for text in ("synthetic_landing.mcap", "mcap", "vision", s["quadlog_version"],
                 s["config_hash"][:16], s["created_utc"], fmt_num(s["log"]["duration_s"], "s")):
        assert text in header, text
    kf = html[html.index('id="key-figures"'):html.index('id="warnings"')]
    assert fmt_num(s["safety"]["min_clearance_m"], "m") in kf
    assert fmt_num(s["commands"]["thrust"]["rmse_N"], "N") in kf
    assert fmt_num(s["tracking"]["position_rmse_m"], "m") in kf
    assert fmt_num(s["tracking"]["settling_time_s"], "s") in kf
    assert f"{100 * s['safety']['cbf_active_fraction']:.1f} %" in kf
    for x in s["commands"]["torque"]["rmse_Nm"]:
        assert fmt_num(x) in kf
    # the command comparison table has the four channels
    cmp_ = html[html.index('id="commands"'):html.index('id="violations"')]
    for ch in ("f [N]", "tau_x [N m]", "tau_y [N m]", "tau_z [N m]"):
        assert ch in cmp_


def test_warnings_and_skipped_visible_and_escaped(full) -> None:
    s, df, html = full
    box = html[html.index('id="warnings"'):html.index('<nav id="contents"')]
    assert "camera_info missing" in box
    assert "<script>" not in html, "a warning was not escaped"
    assert "&lt;script&gt;alert(" in box
    for k in s["skipped"]:
        assert k in box
    assert f"Warnings ({len(s['warnings'])})" in box


def test_self_contained(full, minimal) -> None:
    for _, _, html in (full, minimal):
        c = check(html)
        assert c.external == []
        assert "<link" not in html and "<script" not in html
        assert "@import" not in html
        # the only http(s) strings are XML namespaces of the inline SVGs
        others = [u for u in re.findall(r"https?://[^\s\"'<>)]+", html)
                  if not u.startswith(("http://www.w3.org/", "http://purl.org/",
                                       "http://creativecommons.org/"))]
        assert others == []


def test_size_of_60s_report_is_small(full) -> None:
    assert len(full[2].encode("utf-8")) < 2_000_000


def test_decimation_note_and_altitude_lines(full) -> None:
    s, df, html = full
    assert "decimated" in html and "of 12000 points" in html
    alt = parse_figures(html)["plot-altitude"]
    # the legend names the desired altitude and gamma with the config's values
    g = s["config"]["controller"]["gamma"]
    sd = -s["config"]["controller"]["s_d"][2]
    assert f"gamma = {g:g} m" in alt and f"-s_d_z = {sd:g} m" in alt
    assert "(truth)" in alt  # mocap present: truth overlaid


def test_minimal_log_says_what_is_missing(minimal) -> None:
    s, df, html = minimal
    c = check(html)
    assert c.errors == [] and c.stack == []
    figs = parse_figures(html)
    assert set(P.PLOT_IDS) <= set(figs)
    assert 'class="plot missing"' in html
    det = figs["plot-detection"]
    assert "Not available" in det and "n_tags" in det
    # 3-D falls back to the relative trajectory
    assert "relative trajectory" in figs["plot-trajectory-3d"]
    assert "<svg" in figs["plot-trajectory-3d"]
    # no commands: the comparison section says so, the thrust plot notes it
    cmp_ = html[html.index('id="commands"'):html.index('id="violations"')]
    assert "no logged commands" in cmp_ and "<table" not in cmp_
    assert "nothing to compare" in figs["plot-thrust"]
    assert "no eta_f reference" in figs["plot-observer"]
    box = html[html.index('id="warnings"'):html.index('<nav id="contents"')]
    assert "Not plotted" in box and 'href="#plot-detection"' in box
    kf = html[html.index('id="key-figures"'):html.index('id="warnings"')]
    assert "n/a" in kf


def test_nan_values_in_traces_and_summary() -> None:
    df = synthetic_traces(10.0, 200.0, seed=3)
    rng = np.random.default_rng(0)
    for name in ("s_z", "f", "tau_x", "e_eta_norm", "n_tags", "M_b"):
        df.loc[rng.random(len(df)) < 0.2, name] = np.nan
    df.loc[100:400, "s_z"] = np.nan  # a long gap
    df["e_R_y"] = np.nan  # a column with no data at all
    df["cbf_active"] = df["cbf_active"].astype(object)
    df.loc[::7, "cbf_active"] = None
    s = synthetic_summary(df)
    s["safety"]["min_clearance_m"] = float("nan")
    s["commands"]["thrust"]["rmse_N"] = float("inf")
    s["commands"]["torque"]["rmse_Nm"] = [None, float("nan"), 0.5]
    s["tracking"] = None
    s["skipped"]["nan_steps"] = 1234
    html = render_report(s, df)
    c = check(html)
    assert c.errors == [] and c.stack == []
    figs = parse_figures(html)
    assert "<svg" in figs["plot-altitude"] and "<svg" in figs["plot-thrust"]
    assert "missing: e_R_y" in figs["plot-attitude-errors"]
    kf = html[html.index('id="key-figures"'):html.index('id="warnings"')]
    row = re.search(r"Minimum clearance \|s_z\| - gamma \(estimate\)</th><td[^>]*>(.*?)</td>", kf)
    assert row and row.group(1) == "n/a"
    assert "[n/a, n/a, 0.5] N m" in kf
    assert "1234" in html
    assert "nan" not in re.sub(r"<svg.*?</svg>", "", html, flags=re.S).lower().replace(
        "nan_steps", "")


@pytest.mark.parametrize("traces", [pd.DataFrame(), None, "columns-no-rows"])
def test_empty_traces(tmp_path: Path, traces) -> None:
    if isinstance(traces, str):
        traces = synthetic_traces(1.0).iloc[0:0]
    out = write_report(tmp_path / "r", {"warnings": ["replay aborted at step 0"]}, traces)
    html = out.read_text(encoding="utf-8")
    c = check(html)
    assert c.errors == [] and c.stack == []
    figs = parse_figures(html)
    assert set(P.PLOT_IDS) <= set(figs)
    assert all("Not available" in f and "<svg" not in f for f in figs.values())
    assert "traces are empty" in html
    assert "replay aborted at step 0" in html
    assert "no verdicts" in html
    assert "default configuration" in html  # no config in the summary: defaults, said so


def test_write_report_returns_path_and_is_deterministic(tmp_path: Path) -> None:
    df = synthetic_traces(5.0, 200.0, seed=4)
    s = synthetic_summary(df)
    p1 = write_report(tmp_path / "a", s, df)
    p2 = write_report(tmp_path / "b", s, df)
    assert p1 == tmp_path / "a" / "report.html" and p1.is_file()
    assert p1.read_bytes() == p2.read_bytes()
    assert not list((tmp_path / "a").glob(".report-*")), "temporary file left behind"
    assert (p1.stat().st_mode & 0o044) == 0o044, "report is not readable by others"


def test_unwritable_folder_is_a_quadlog_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(QuadlogError) as ei:
        write_report(blocker / "sub", {}, pd.DataFrame())
    assert str(blocker) in str(ei.value)


def test_png_format(tmp_path: Path) -> None:
    df = synthetic_traces(3.0, 200.0, seed=5)
    html = render_report(synthetic_summary(df), df, fmt="png")
    figs = parse_figures(html)
    m = re.search(r'src="data:image/png;base64,([^"]+)"', figs["plot-altitude"])
    assert m
    assert base64.b64decode(m.group(1))[:8] == b"\x89PNG\r\n\x1a\n"
    c = check(html)
    assert all(a for a in c.img_alts), "an image has no alt text"


def test_a_failing_panel_does_not_lose_the_report(monkeypatch) -> None:
    def boom(ctx):
        raise RuntimeError("unexpected shape")

    plots = list(P.PLOTS)
    plots[1] = boom
    monkeypatch.setattr(P, "PLOTS", tuple(plots))
    df = synthetic_traces(2.0, 200.0)
    html = render_report(synthetic_summary(df), df)
    fig = parse_figures(html)["plot-altitude"]
    assert "could not be drawn" in fig and "unexpected shape" in fig
    assert "<svg" in parse_figures(html)["plot-u-z"]


def test_non_numeric_columns_are_treated_as_missing() -> None:
    df = synthetic_traces(2.0, 200.0, mocap=False)
    df["s_z"] = "garbage"
    html = render_report(synthetic_summary(df, mocap=False), df)
    assert "Not available" in parse_figures(html)["plot-altitude"]


def test_fmt_num_limits() -> None:
    assert fmt_num(None) == "n/a"
    assert fmt_num(float("nan"), "m") == "n/a"
    assert fmt_num(float("-inf")) == "n/a"
    assert fmt_num(True) == "yes"
    assert fmt_num(3, "steps") == "3 steps"
    assert fmt_num(np.int64(7)) == "7"
    assert fmt_num(0.000123456, "m") == "0.0001235 m"
    assert fmt_num([1.0, None], "N m") == "[1, n/a] N m"
    assert fmt_num("<b>") == "&lt;b&gt;"


def test_bad_figures_are_flagged_without_relying_on_colour() -> None:
    df = synthetic_traces(2.0, 200.0)
    s = synthetic_summary(df)
    s["safety"]["min_clearance_true_m"] = -0.12
    s["safety"]["min_clearance_m"] = 0.05
    s["observer"]["bound_violations"] = 4
    html = render_report(s, df)
    kf = html[html.index('id="key-figures"'):html.index('id="warnings"')]
    rows = re.findall(r"<tr( class=flag)?><th scope=\"row\">(.*?)</th><td[^>]*>(.*?)</td>", kf)
    flagged = {name for cls, name, _ in rows if cls}
    assert "Minimum clearance (truth)" in flagged
    assert "Observer bound violations (M_b, eq. 20)" in flagged
    assert "Minimum clearance |s_z| - gamma (estimate)" not in flagged
    for cls, _name, value in rows:
        assert ("\u26a0" in value) == bool(cls)
