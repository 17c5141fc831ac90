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
from quadlog.report import panels as P
from quadlog.report import render_comparison_report, render_report, write_report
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


def spec_of(html: str) -> dict:
    """The chart data block of a report: {"runs": [...], "panels": [...]}."""
    import json

    m = re.search(r'<script id="qd-data" type="application/json">(.*?)</script>', html,
                  flags=re.S)
    return json.loads(m.group(1).replace("<\\/", "</")) if m else {"runs": [], "panels": []}


def charted(html: str) -> dict[str, list[list[str]]]:
    """panel id -> its charts' series labels (only charts with data are in the block)."""
    return {p["panel"]: [[s["label"] for s in ch["series"]] for ch in p["charts"]]
            for p in spec_of(html)["panels"]}


def decode(html: str, run: int, key: str) -> np.ndarray:
    r = spec_of(html)["runs"][run]
    return np.frombuffer(base64.b64decode(r["cols"][key]),
                         dtype="<f8" if key.startswith("x") else "<f4")


ALWAYS = ("plot-altitude", "plot-clearance", "plot-u-z", "plot-relative-position",
          "plot-position-errors", "plot-velocity", "plot-attitude-errors",
          "plot-attitude-setpoints", "plot-rate-setpoints", "plot-thrust", "plot-torque",
          "plot-motors", "plot-observer", "plot-eta-hat", "plot-cbf", "plot-detection",
          "plot-raw-imu", "plot-spectra", "plot-top-view", "plot-frames",
          "plot-world-position", "plot-world-velocity", "plot-spectrogram", "plot-kalman",
          "plot-log-messages", "plot-battery")


def parse_figures(html: str) -> dict[str, str]:
    """figure id -> its inner HTML (figures do not nest)."""
    return {m.group(1): m.group(2) for m in
            re.finditer(r'<figure id="([^"]+)"[^>]*>(.*?)</figure>', html, flags=re.S)}


def panels_html(html: str) -> dict[str, str]:
    """panel id -> its HTML: the drawn figures, and the panels without data, which their
    section lists once (a list item with the panel's id and the reason)."""
    out = parse_figures(html)
    out.update({m.group(1): m.group(2) for m in re.finditer(
        r'<li id="(plot-[^"]+)" class="missing"[^>]*>(.*?)</li>', html, flags=re.S)})
    return out


def missing(html: str, pid: str) -> str | None:
    """The reason a panel is not drawn (None: it is drawn)."""
    m = re.search(rf'<li id="{pid}" class="missing"[^>]*>(.*?)</li>', html, flags=re.S)
    return m.group(1) if m else None


def _mixer() -> dict:
    from quadlog.config import VehicleConfig
    from quadlog.sim.plant import QuadXMixer

    m = QuadXMixer(VehicleConfig())
    return {"mixer": {"allocation": m.A_inv, "motor_thrust_max": m.t_max}}


MIXER = _mixer()


@pytest.fixture(scope="module")
def full() -> tuple[dict, pd.DataFrame, str]:
    df = synthetic_traces(60.0, 200.0, seed=1)
    s = synthetic_summary(df)
    s["warnings"].append("topic </li><script>alert('x')</script> & more")
    return s, df, render_report(s, df, extras=MIXER)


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
    no_extras = {"plot-raw-imu", "plot-spectra", "plot-frames", "plot-spectrogram",
                 "plot-log-messages", "plot-battery"}  # no extras given
    assert set(ALWAYS) - no_extras <= set(figs), set(ALWAYS) - set(figs)
    drawn = charted(html)
    for pid in ALWAYS:
        if pid in no_extras:  # not an empty box: listed once in its section, with why
            assert pid not in figs
            item = re.search(rf'<li id="{pid}" class="missing"[^>]*>(.*?)</li>', html, re.S)
            assert item and "no " in item.group(1), pid
            continue
        assert "<figcaption>" in figs[pid]
        if pid == "plot-top-view":
            assert "<svg" in figs[pid] and "<polyline" in figs[pid]
        else:
            assert f'id="{pid}-charts"' in figs[pid], f"{pid} has no chart box"
            assert pid in drawn, f"{pid} has no data"
    assert "Not available" not in html  # no placeholder boxes
    # the sticky navigation links every section, and every section is on the page
    nav = html[html.index('<nav id="nav"'):html.index("</nav>")]
    from quadlog.report.page import SECTIONS

    for key, _title in SECTIONS:
        assert f'href="#sec-{key}"' in nav and f'<section id="sec-{key}"' in html, key
    # each figure sits in the section its panel names, and the event key is there once
    for pid in figs:
        sec = re.search(rf'<figure id="{pid}"[^>]*data-section="([a-z]+)"', html).group(1)
        start = html.index(f'<section id="sec-{sec}"')
        assert start < html.index(f'<figure id="{pid}"') < html.index("</section>", start)
    for key in ("safety", "tracking", "control"):
        body = html[html.index(f'<section id="sec-{key}"'):]
        body = body[:body.index("</section>")]
        assert body.count('class="evkey"') == 1, key
        assert "min clearance at" in body
    assert "<table" in html and "<th scope=\"col\">" in html


def test_truth_is_drawn_after_the_estimates(full) -> None:
    """Truth lines are the last series of their charts (drawn on top of the estimates)."""
    _, _, html = full
    for p in spec_of(html)["panels"]:
        for ch in p["charts"]:
            truth = [s["truth"] for s in ch["series"]]
            assert truth == sorted(truth), (p["panel"], [s["label"] for s in ch["series"]])
    alt = charted(html)["plot-altitude"][0]
    assert alt == ["-s_z (estimate)", "-s_z (truth)"]


def test_events_and_shading(full) -> None:
    s, df, html = full
    sp = spec_of(html)
    ev = {e["label"]: e["t"] for e in sp["runs"][0]["events"]}
    assert ev["min clearance"] == pytest.approx(s["safety"]["min_clearance_time_s"])
    assert ev["settled"] == pytest.approx(s["tracking"]["settling_time_s"])
    first = float(df["t_s"][df["cbf_active"].astype(bool)].iloc[0])
    assert ev["CBF on"] == pytest.approx(first)
    assert "diverged" not in ev
    assert ev["commands differ"] == min(  # the first time a channel leaves the tolerance
        v for v in s["commands"]["torque"]["first_divergence_s"] if v is not None)
    import copy

    s2 = copy.deepcopy(s)
    s2["commands"]["thrust"]["first_divergence_s"] = 3.5
    s2["commands"]["torque"]["first_divergence_s"] = [None, 2.0, 4.0]
    ev2 = {e["label"]: e["t"] for e in spec_of(render_report(s2, df))["runs"][0]["events"]}
    assert ev2["commands differ"] == 2.0
    uz = [p for p in sp["panels"] if p["panel"] == "plot-u-z"][0]["charts"][0]
    iv = uz["shades"][0]["iv"]
    assert uz["shades"][0]["label"] == "CBF active" and iv
    assert iv[0][0] == pytest.approx(first)
    cbf = [p for p in sp["panels"] if p["panel"] == "plot-cbf"][0]["charts"]
    assert cbf[1]["ylabel"] == "QP slack [m^2/s^2]"  # the slack has its unit


def test_decimation_keeps_every_extreme_in_the_data(full) -> None:
    """The drawn series of a long log keep its min and max exactly (float32)."""
    s, df, html = full
    sp = spec_of(html)
    alt = [p for p in sp["panels"] if p["panel"] == "plot-altitude"][0]["charts"][0]
    est = alt["series"][0]["runs"]["0"]
    y = decode(html, 0, est["y"][0])
    x = decode(html, 0, est["x"])
    assert len(y) == len(x) < len(df)
    ref = -df["s_z"].to_numpy()
    assert y.max() == np.float32(ref.max()) and y.min() == np.float32(ref.min())
    assert np.all(np.diff(x) >= 0)


def test_attitude_chatter_is_an_envelope(full) -> None:
    _, _, html = full
    sp = spec_of(html)
    att = [p for p in sp["panels"] if p["panel"] == "plot-attitude-errors"][0]["charts"][0]
    s0 = att["series"][0]
    assert s0["envelope"] and len(s0["runs"]["0"]["y"]) == 3  # mean, min, max


def test_verdicts_come_first_then_key_figures(full) -> None:
    s, df, html = full
    i_v = html.index('id="verdicts"')
    i_k = html.index('id="key-figures"')
    i_fig = html.index("<figure")
    assert i_v < i_k < i_fig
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
    cmp_ = html[html.index('id="commands"'):]
    cmp_ = cmp_[:cmp_.index("</div>")]
    for ch in ("f [N]", "tau_x [N m]", "tau_y [N m]", "tau_z [N m]"):
        assert ch in cmp_


def test_warnings_and_skipped_visible_and_escaped(full) -> None:
    s, df, html = full
    box = html[html.index('id="warnings"'):]
    box = box[:box.index("</div>")]
    assert "camera_info missing" in box
    assert "<script>alert(" not in html, "a warning was not escaped"
    assert "&lt;script&gt;alert(" in box
    for k in s["skipped"]:
        assert k in box
    assert f"Warnings ({len(s['warnings'])})" in box


def test_self_contained(full, minimal) -> None:
    for _, _, html in (full, minimal):
        c = check(html)
        assert c.external == []
        assert "<link" not in html and "@import" not in html
        assert not re.search(r"<script[^>]*\ssrc=", html), "a script is not inline"
        assert "uPlot" in html and "qd-data" in html  # the library and the data are inline
        assert "script-src 'unsafe-inline'" in html and "default-src 'none'" in html


def test_size_of_60s_report_is_small() -> None:
    """A 60 s log at 500 Hz (30k steps, every column) stays under the 3 MB target."""
    df = synthetic_traces(60.0, 500.0, seed=9)
    assert len(render_report(synthetic_summary(df), df).encode("utf-8")) < 3_000_000


def test_decimation_note_and_altitude_lines(full) -> None:
    s, df, html = full
    assert "decimated" in html and "for 12000 steps" in html
    alt = parse_figures(html)["plot-altitude"]
    g = s["config"]["controller"]["gamma"]
    sd = -s["config"]["controller"]["s_d"][2]
    assert f"gamma = {g:g} m" in alt and f"-s_d_z = {sd:g} m" in alt
    ch = [p for p in spec_of(html)["panels"] if p["panel"] == "plot-altitude"][0]["charts"][0]
    assert {r["label"]: r["y"] for r in ch["refs"]} == {"-s_d_z": sd, "gamma": g}


def test_short_log_is_embedded_at_full_resolution() -> None:
    df = synthetic_traces(5.0, 200.0, seed=6)
    html = render_report(synthetic_summary(df), df)
    assert "decimated" not in html
    ch = [p for p in spec_of(html)["panels"] if p["panel"] == "plot-u-z"][0]["charts"][0]
    y = decode(html, 0, ch["series"][0]["runs"]["0"]["y"][0])
    np.testing.assert_array_equal(y, df["U_z"].to_numpy(np.float32))


def test_minimal_log_says_what_is_missing(minimal) -> None:
    s, df, html = minimal
    c = check(html)
    assert c.errors == [] and c.stack == []
    figs = panels_html(html)
    assert set(ALWAYS) == set(figs)
    det = missing(html, "plot-detection")
    assert det and "n_tags" in det
    # the top view falls back to the relative position
    assert "relative position" in figs["plot-top-view"] and "<polyline" in figs["plot-top-view"]
    cmp_ = html[html.index('id="commands"'):]
    cmp_ = cmp_[:cmp_.index("</div>")]
    assert "no logged commands" in cmp_ and "<table" not in cmp_
    drawn = charted(html)
    assert drawn["plot-thrust"] == [["f recomputed"]]  # no logged side, no difference chart
    assert "no mixer handed to the report" in (missing(html, "plot-motors") or "")
    assert drawn["plot-observer"] == [["M_b (eq. 20)", "tight bound (ERRATA)"]]
    vision = html[html.index('<section id="sec-vision"'):]
    vision = vision[:vision.index("</section>")]
    assert "Not drawn here" in vision and '<li id="plot-detection"' in vision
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
    drawn = charted(html)
    assert "plot-altitude" in drawn and "plot-thrust" in drawn
    assert drawn["plot-attitude-errors"] == [["e_R_x", "e_R_z"]]  # e_R_y: no data
    kf = html[html.index('id="key-figures"'):html.index('id="warnings"')]
    row = re.search(r"Minimum clearance \|s_z\| - gamma \(estimate\)</th><td[^>]*>(.*?)</td>", kf)
    assert row and row.group(1) == "n/a"
    assert "[n/a, n/a, 0.5] N m" in kf
    assert "1234" in html
    text = re.sub(r"<script.*?</script>", "", html, flags=re.S).lower()
    assert "nan" not in text.replace("nan_steps", "")


@pytest.mark.parametrize("traces", [pd.DataFrame(), None, "columns-no-rows"])
def test_empty_traces(tmp_path: Path, traces) -> None:
    if isinstance(traces, str):
        traces = synthetic_traces(1.0).iloc[0:0]
    out = write_report(tmp_path / "r", {"warnings": ["replay aborted at step 0"]}, traces)
    html = out.read_text(encoding="utf-8")
    c = check(html)
    assert c.errors == [] and c.stack == []
    assert "<figure" not in html
    assert all(missing(html, pid) for pid in ALWAYS)
    assert "qd-data" not in html  # nothing to draw: no script at all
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


def test_a_failing_panel_does_not_lose_the_report(monkeypatch) -> None:
    def panel_altitude(ctx):
        """Relative altitude above the target."""
        raise RuntimeError("unexpected shape")

    panels = list(P.PANELS)
    panels[0] = panel_altitude
    monkeypatch.setattr(P, "PANELS", panels)
    df = synthetic_traces(2.0, 200.0)
    html = render_report(synthetic_summary(df), df)
    fig = missing(html, "plot-altitude") or ""
    assert "could not be drawn" in fig and "unexpected shape" in fig
    assert "plot-u-z" in charted(html)


def test_adding_a_panel_is_adding_one_function(monkeypatch) -> None:
    panels = list(P.PANELS)
    monkeypatch.setattr(P, "PANELS", panels)

    @P.panel
    def panel_qp_iterations(ctx: P.Ctx) -> P.Panel:
        """QP iterations."""
        return P.Panel("plot-qp-iter", "QP iterations", "per step",
                       [P.Chart("iterations", [P.Series("qp_iter", P.c("qp_iter"), "#000000")])])

    df = synthetic_traces(2.0, 200.0)
    html = render_report(synthetic_summary(df), df)
    assert charted(html)["plot-qp-iter"] == [["qp_iter"]]
    assert 'data-section="control"' in parse_figures(html)["plot-qp-iter"] or \
        '<figure id="plot-qp-iter" class="plot" data-plot="plot-qp-iter" data-section="control"' \
        in html  # a panel that names no section goes to Control
    html = render_report(synthetic_summary(df), df.drop(columns=["qp_iter"]))
    assert "plot-qp-iter" not in charted(html)  # drawn only when the data exists
    assert "no data in the traces for qp_iter" in (missing(html, "plot-qp-iter") or "")


def test_config_table_highlights_non_defaults() -> None:
    df = synthetic_traces(2.0, 200.0)
    s = synthetic_summary(df)
    s["config"]["controller"]["gamma"] = 0.55
    html = render_report(s, df)
    changed = html[html.index('id="params-changed"'):]
    changed = changed[:changed.index("</table>")]
    assert "controller.gamma" in changed and "0.55" in changed and "0.7" in changed
    assert "controller.kp" not in changed  # a default value is not listed as changed
    rows = re.findall(r'<tr class=nondefault><th scope="row"><code>([^<]+)</code>', html)
    assert "controller.gamma" in rows


def test_diverged_run_is_flagged_and_shaded() -> None:
    df = synthetic_traces(10.0, 100.0, seed=3)
    s = synthetic_summary(df)
    s["commands"]["diverged_t_s"] = 4.25
    html = render_report(s, df)
    sp = spec_of(html)
    assert sp["runs"][0]["diverged_at_s"] == 4.25
    assert {"t": 4.25, "label": "diverged", "color": "#000000"} in sp["runs"][0]["events"]
    box = html[html.index('id="warnings"'):]
    box = box[:box.index("</div>")]
    assert "diverged at t = 4.250 s" in box
    # a ``diverged`` trace column says the same
    df2 = df.assign(diverged=df["t_s"] >= 7.0)
    sp2 = spec_of(render_report(synthetic_summary(df2), df2))
    assert sp2["runs"][0]["diverged_at_s"] == pytest.approx(7.0)


def test_comparison_report_overlays_runs(tmp_path: Path) -> None:
    logged = synthetic_traces(10.0, 100.0, seed=1)
    base = synthetic_traces(8.0, 50.0, seed=2)  # its own length and rate
    cand = synthetic_traces(10.0, 100.0, seed=3).drop(columns=["f_log"])
    table = pd.DataFrame({"run": ["baseline", "kp=4"], "min clearance [m]": [0.1, -0.05]})
    out = render_comparison_report(
        tmp_path / "whatif" / "whatif.html", "What if: kp", [("logged", logged),
                                                             ("baseline", base), ("kp=4", cand)],
        tables=[("Candidates", table)],
        summaries={"logged": synthetic_summary(logged)}, diverged_at_s={"kp=4": 6.5})
    html = out.read_text(encoding="utf-8")
    c = check(html)
    assert c.errors == [] and c.stack == [] and c.external == []
    sp = spec_of(html)
    assert [r["name"] for r in sp["runs"]] == ["logged", "baseline", "kp=4"]
    assert len({r["color"] for r in sp["runs"]}) == 3
    assert sp["runs"][2]["diverged_at_s"] == 6.5 and sp["runs"][0]["diverged_at_s"] is None
    alt = [p for p in sp["panels"] if p["panel"] == "plot-altitude"][0]["charts"][0]
    est = alt["series"][0]
    assert set(est["runs"]) == {"0", "1", "2"}  # every run on the same chart
    th = [p for p in sp["panels"] if p["panel"] == "plot-thrust"][0]["charts"][0]
    assert set(th["series"][0]["runs"]) == {"0", "1"}  # f_log absent from the candidate
    assert "Candidates" in html and "-0.05" in html
    assert "kp=4 diverged at t = 6.500 s" in html
    with pytest.raises(ValueError):
        render_comparison_report(tmp_path / "x.html", "none", [])


def test_frames_are_drawn_with_their_corners() -> None:
    from quadlog.report.frames import png_bytes

    img = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
    corners = [np.array([[10.0, 10], [30, 10], [30, 30], [10, 30]])]
    df = synthetic_traces(2.0, 200.0)
    html = render_report(synthetic_summary(df), df, extras={"frames": [
        {"label": "min clearance", "t_s": 1.5, "image": img, "corners": corners},
        {"label": "worst vision error", "t_s": 0.5, "image": png_bytes(img), "corners": []}]})
    fig = parse_figures(html)["plot-frames"]
    assert fig.count("data:image/png;base64,") == 2
    assert '<polygon points="10.0,10.0 30.0,10.0 30.0,30.0 10.0,30.0"' in fig
    assert "1 detection drawn" in fig and "0 detections drawn" in fig
    assert 'viewBox="0 0 64 48"' in fig


def test_non_numeric_columns_are_treated_as_missing() -> None:
    df = synthetic_traces(2.0, 200.0, mocap=False)
    df["s_z"] = "garbage"
    html = render_report(synthetic_summary(df, mocap=False), df)
    assert missing(html, "plot-altitude")
    assert "plot-altitude" not in charted(html)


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


def test_motor_panel_shades_below_the_motor_floor(tmp_path: Path) -> None:
    """The actuator range is [motor_thrust_min, motor_thrust_max]: a motor asked for less
    than the floor (idle thrust) is saturated, though it is above 0 N."""
    from quadlog.config import VehicleConfig
    from quadlog.sim.plant import QuadXMixer

    veh = VehicleConfig(motor_thrust_min=1.5)
    mixer = QuadXMixer(veh)
    df = synthetic_traces(4.0, 100.0, seed=4)
    late = df["t_s"] >= 2.0  # from t = 2 s: 4 x 1.0 N, inside [0, 8] but below the floor
    df.loc[late, "f"] = 4.0
    df.loc[late, ["tau_x", "tau_y", "tau_z"]] = 0.0
    df.loc[~late, "f"] = 4 * 3.0
    df.loc[~late, ["tau_x", "tau_y", "tau_z"]] = 0.0
    extras = {"mixer": {"allocation": mixer.A_inv, "motor_thrust_min": mixer.t_min,
                        "motor_thrust_max": mixer.t_max}}
    html = render_comparison_report(tmp_path / "m.html", "floor", [("run", df)],
                                    extras=extras).read_text(encoding="utf-8")
    ch = [p for p in spec_of(html)["panels"] if p["panel"] == "plot-motors"][0]["charts"][0]
    assert {"y": 1.5, "label": "T min", "color": ch["refs"][0]["color"]} in ch["refs"]
    iv = ch["shades"][0]["iv"]
    assert iv and iv[0][0] == pytest.approx(2.0, abs=0.011) and iv[-1][1] >= 3.9
    assert "motor_thrust_min = 1.5 N" in html


def test_comparison_page_says_what_each_candidate_changed(tmp_path: Path) -> None:
    """The what-if page named no candidate's change ("4.5" and "cbf = false" appeared
    nowhere), had no delta to the baseline and four empty "Not available" boxes."""
    from quadlog.report.compare import judge

    logged = synthetic_traces(6.0, 100.0, seed=1)
    base = synthetic_traces(6.0, 100.0, seed=2)
    kp = synthetic_traces(6.0, 100.0, seed=3)
    off = synthetic_traces(6.0, 100.0, seed=4)
    figs = [("min true clearance [m]", "higher", {"logged": 0.09, "baseline": 0.1,
                                                  "kp=4.5": 0.2, "off": -0.3}),
            ("settling time [s]", "lower", {"baseline": 2.0, "kp=4.5": 1.5, "off": 2.0})]
    out = render_comparison_report(
        tmp_path / "c.html", "what if", [("logged", logged), ("baseline", base),
                                         ("kp=4.5", kp), ("off", off)],
        changes={"kp=4.5": {"controller.kp": {"baseline": 3.0, "candidate": 4.5}},
                 "off": {"controller.cbf": {"baseline": True, "candidate": False}}},
        fidelity=("Fidelity of the counterfactual", ([ "position RMSE [m]"], [[0.002]])),
        figures=figs, baseline="baseline", extras={"fidelity": {
            "logged": "logged", "baseline": "baseline", "threshold_m": 0.05}})
    html = out.read_text(encoding="utf-8")
    c = check(html)
    assert c.errors == [] and c.stack == [] and c.external == []
    rows = dict(re.findall(r'<tr data-candidate="([^"]+)">(.*?)</tr>', html, flags=re.S))
    cells = {k: re.findall(r"<td[^>]*>(.*?)</td>", v) for k, v in rows.items()}
    assert cells["kp=4.5"] == ["<code>controller.kp</code>", "3", "4.5"]
    assert cells["off"] == ["<code>controller.cbf</code>", "true", "false"]
    # reading order: the changes, then the fidelity, then the figures with their deltas
    assert html.index('id="changes"') < html.index("Fidelity of the counterfactual") < \
        html.index('id="figures-delta"')
    judged = re.findall(r'data-judge="([a-z]*)">([^<]*)</td>', html)
    assert judged[:4] == [("better", "0.1 (\u25b2 better)"), ("worse", "-0.4 (\u25bc worse)"),
                          ("better", "-0.5 (\u25b2 better)"), ("same", "0 (= same)")]
    assert judge(1.0, 2.0, "lower") == "worse" and judge(None, 2.0, "lower") == ""
    # no empty boxes: a panel without data is listed once with why, never drawn empty
    assert "Not available" not in html and 'class="placeholder"' not in html
    assert html.count('<li id="plot-raw-imu" class="missing"') == 1
    # the fidelity panel comes first, and the captions are the comparison's
    figs_ = parse_figures(html)
    assert list(figs_)[0] == "plot-fidelity"
    assert "distance baseline - recorded" in charted(html)["plot-fidelity"][0]
    assert "every run in its colour" in figs_["plot-thrust"]
    assert "this replay's recomputation" not in html


def test_world_frame_position_and_velocity_setpoint_estimate_truth() -> None:
    df = synthetic_traces(4.0, 100.0, seed=5)
    html = render_report(synthetic_summary(df), df)
    drawn = charted(html)
    assert drawn["plot-world-position"][0] == ["p_x setpoint (p_t + s_d)", "p_x estimate (p_t + s)",
                                               "p_x truth"]
    assert drawn["plot-world-velocity"][2][2] == "v_z truth"
    sp = spec_of(html)
    ch = [p for p in sp["panels"] if p["panel"] == "plot-world-position"][0]["charts"][0]
    est = decode(html, 0, ch["series"][1]["runs"]["0"]["y"][0])
    np.testing.assert_allclose(est, (df["p_target_x"] + df["s_x"]).to_numpy(np.float32),
                               rtol=1e-6)
    ch = [p for p in sp["panels"] if p["panel"] == "plot-world-velocity"][0]["charts"][1]
    truth = decode(html, 0, ch["series"][2]["runs"]["0"]["y"][0])
    v = np.gradient(df["p_vehicle_y"].to_numpy(), df["t_s"].to_numpy())
    np.testing.assert_allclose(truth[5:-5], v[5:-5].astype(np.float32), rtol=1e-5, atol=1e-6)
    dm = synthetic_traces(4.0, 100.0, seed=5, mocap=False)
    html = render_report(synthetic_summary(dm, mocap=False), dm)
    assert "no world-frame positions" in (missing(html, "plot-world-position") or "")


def test_flight_phases_are_bands_on_the_time_charts() -> None:
    """The summary's phases are on the log's clock; the charts' t = 0 is the first replayed
    step: the bands are shifted by the offset the traces' t_log_s gives."""
    df = synthetic_traces(6.0, 100.0, seed=6).assign(
        t_log_s=lambda d: d["t_s"] + 2.5)
    s = synthetic_summary(df)
    s["phases"] = {"source": "PX4 vehicle_status", "known": True, "end_s": 9.0,
                   "spans": [{"phase": "disarmed", "start_s": 0.0, "end_s": 2.0},
                             {"phase": "on_ground", "start_s": 2.0, "end_s": 3.0},
                             {"phase": "airborne", "start_s": 3.0, "end_s": 9.0}],
                   "modes": [{"mode": "posctl", "start_s": 0.0, "end_s": 4.0},
                             {"mode": "offboard", "start_s": 4.0, "end_s": 9.0}]}
    html = render_report(s, df)
    ph = spec_of(html)["runs"][0]["phases"]
    assert ph["spans"] == [[-2.5, -0.5, "disarmed"], [-0.5, 0.5, "on_ground"],
                           [0.5, 6.5, "airborne"]]
    assert ph["modes"][1] == [1.5, 6.5, "offboard"]
    safety = html[html.index('<section id="sec-safety"'):]
    safety = safety[:safety.index("</section>")]
    assert "Flight phases" in safety and "on the ground (armed)" in safety and "offboard" in safety
    assert "= log time - 2.500 s" in spec_of(html)["panels"][0]["charts"][0]["xlabel"]
    assert "phases" not in spec_of(render_report(synthetic_summary(df), df))["runs"][0] or \
        spec_of(render_report(synthetic_summary(df), df))["runs"][0]["phases"] is None


def test_spectrogram_finds_a_vibration_line() -> None:
    """A 62.5 Hz vibration on the gyro's x axis from t = 4 s: the spectrogram's strongest
    frequency after 4 s is 62.5 Hz, before it the floor; the panel draws both sensors."""
    from quadlog.report.panels_sensors import colour_map
    from quadlog.report.spectra import imu_spectrogram

    fs, n = 500.0, 5000
    t = np.arange(n) / fs
    rng = np.random.default_rng(0)
    gyro = rng.normal(0, 1e-3, (n, 3))
    gyro[:, 0] += np.where(t >= 4.0, 0.2 * np.sin(2 * np.pi * 62.5 * t), 0.0)
    acc = rng.normal(0, 1e-2, (n, 3))
    ns = (1_700_000_000_000_000_000 + t * 1e9).astype(np.int64)
    sg = imu_spectrogram(ns, acc, gyro)
    assert sg is not None and sg["gyro_psd"].shape == (len(sg["f_hz"]), len(sg["t_ns"]))
    tc = (sg["t_ns"] - ns[0]) * 1e-9
    late = sg["gyro_psd"][:, tc > 5.0]
    early = sg["gyro_psd"][:, tc < 3.0]
    assert sg["f_hz"][np.argmax(late.mean(axis=1))] == pytest.approx(62.5, abs=2.0)
    k = int(np.argmin(np.abs(sg["f_hz"] - 62.5)))
    assert late[k].mean() > 1e3 * early[k].mean()
    assert colour_map(np.array([[0.0, 1.0, np.nan]])).tolist() == [[[68, 1, 84], [253, 231, 37],
                                                                   [255, 255, 255]]]
    df = synthetic_traces(10.0, 100.0, seed=7).assign(
        stamp_ns=lambda d: ns[0] + (d["t_s"] * 1e9).astype(np.int64))
    html = render_report(synthetic_summary(df), df, extras={"spectrogram": sg})
    fig = parse_figures(html)["plot-spectrogram"]
    assert fig.count("<svg class=\"specgram\"") == 2 and "data:image/png;base64," in fig


def test_kalman_health_panel_and_the_line_when_no_filter_ran() -> None:
    df = synthetic_traces(6.0, 100.0, seed=8)
    html = render_report(synthetic_summary(df), df)
    assert charted(html)["plot-kalman"] == [["y_x", "y_y", "y_z"], ["NIS"],
                                            ["tr P (position)"], ["tr P (velocity)"]]
    fig = parse_figures(html)["plot-kalman"]
    n = int(np.isfinite(df["kf_nis"]).sum())
    assert f"{n} position updates; mean NIS" in fig and "consistent" in fig  # chi-square(3)
    nis = [c for p in spec_of(html)["panels"] if p["panel"] == "plot-kalman"
           for c in p["charts"]][1]
    assert nis["log"] and [r["y"] for r in nis["refs"]] == [0.2158, 3.0, 9.3484]
    too_small = df.assign(kf_nis=df["kf_nis"] * 1e-3)
    assert "too small" in parse_figures(render_report(synthetic_summary(df), too_small))[
        "plot-kalman"]
    # a logged-source replay ran no filter: one line says so, no panel and no "not drawn"
    s = synthetic_summary(df)
    s["state_source"] = "logged"
    html = render_report(s, df.drop(columns=[c for c in df.columns if c.startswith("kf_")]))
    est = html[html.index('<section id="sec-estimation"'):]
    est = est[:est.index("</section>")]
    assert "No Kalman filter ran in this replay: the state source is logged" in est
    assert "plot-kalman" not in est
