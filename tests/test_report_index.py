"""Batch index page: columns and rows as given, status/verdict badges readable without colour,
relative report links, sortable markup, deterministic bytes, escaping, offline."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from quadlog.errors import QuadlogError
from quadlog.report.index import render_index_html, write_index_html

COLUMNS = ["log", "variant", "status", "overall", "safety", "safety.min_clearance_m",
           "n_steps", "report"]


def rows() -> list[dict]:
    return [
        {"log": "flight_b.mcap", "variant": "base", "status": "ok", "overall": "pass",
         "safety": "pass", "safety.min_clearance_m": 0.25, "n_steps": 12000,
         "report": "runs/flight_b/base/report.html", "reason": None},
        {"log": "flight_a.mcap", "variant": "kp=4", "status": "ok", "overall": "fail",
         "safety": "fail", "safety.min_clearance_m": -0.0312345678, "n_steps": 900,
         "report": "runs/flight_a/kp=4/report.html", "reason": None},
        {"log": "broken <1>.bag", "variant": "base", "status": "failed", "overall": "error",
         "safety": None, "safety.min_clearance_m": None, "n_steps": None, "report": None,
         "reason": "LogReadError: truncated chunk at byte 1234"},
        {"log": "c.mcap", "variant": "base", "status": "skipped", "overall": None,
         "safety": "n/a", "safety.min_clearance_m": float("nan"), "n_steps": 0,
         "report": None, "reason": "no images and --state-source vision"},
    ]


def body_rows(html: str) -> list[str]:
    tbody = html[html.index("<tbody>"):html.index("</tbody>")]
    return re.findall(r"<tr[^>]*>(.*?)</tr>", tbody, flags=re.S)


def cells(row: str) -> list[str]:
    return re.findall(r"<td[^>]*>.*?</td>", row, flags=re.S)


def test_columns_rows_and_required_columns() -> None:
    html = render_index_html(rows(), COLUMNS, "Gain sweep")
    heads = re.findall(r'<th scope="col" class="c\d+" title="([^"]+)"', html)
    # the report link first; status/report given, reason appended
    assert heads == ["report", *[c for c in COLUMNS if c != "report"], "reason"]
    rs = body_rows(html)
    assert len(rs) == 4
    assert all(len(cells(r)) == len(heads) for r in rs)
    assert "<h1>Gain sweep</h1>" in html and "<title>Gain sweep</title>" in html
    assert "4 runs" in html and "<b>failed</b> 1" in html and "<b>ok</b> 2" in html


def test_links_badges_numbers_and_escaping() -> None:
    html = render_index_html(rows(), COLUMNS, "t")
    r0, r1, r2, r3 = body_rows(html)
    assert '<a href="runs/flight_b/base/report.html">report</a>' in r0
    assert 'href="runs/flight_a/kp=4/report.html"' in r1
    assert "<a " not in r2 and "\u2014" in r2  # no report: a dash, and the reason
    assert "truncated chunk at byte 1234" in r2
    assert "broken &lt;1&gt;.bag" in r2 and "<1>" not in html
    # badges carry a word and a symbol, not only a colour
    assert 'st st-pass"' in r0 and "PASS" not in r0 and "pass</td>" in r0
    assert "\u2714" in r0 and "\u2718" in r1 and "\u2718" in r2 and "\u25cb" in r3
    assert 'st st-fail"' in r1 and 'st st-skip"' in r3
    # numbers: short text, exact value for sorting
    assert 'data-v="-0.0312345678"' in r1 and ">-0.03123<" in r1
    assert 'data-v="12000"' in r0 and ">12000<" in r0
    # NaN and None are empty cells (sorted last), never "nan"
    assert "nan" not in r3.lower()
    assert r3.count(' empty"') >= 2


def test_self_contained_and_sortable_markup() -> None:
    html = render_index_html(rows(), COLUMNS, "t")
    assert "<script src" not in html and "<link" not in html
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert "<script>" in html and "addEventListener('click'" in html
    assert html.count('<button type="button">') == len(COLUMNS) + 1
    assert html.count('<input type="checkbox" data-col=') == len(COLUMNS) + 1  # the chooser
    assert 'id="filter"' in html


def test_deterministic_and_written(tmp_path: Path) -> None:
    p = write_index_html(tmp_path / "out" / "index.html", rows(), COLUMNS, "t")
    assert p == tmp_path / "out" / "index.html"
    again = write_index_html(tmp_path / "again.html", rows(), COLUMNS, "t")
    assert p.read_bytes() == again.read_bytes()
    assert not list((tmp_path / "out").glob(".index-*"))


def test_empty_batch(tmp_path: Path) -> None:
    html = render_index_html([], ["log", "status"], "Nothing")
    assert "No runs in this batch" in html and "0 runs" in html


def test_unwritable_path_is_a_quadlog_error(tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(QuadlogError):
        write_index_html(f / "index.html", rows(), COLUMNS, "t")


def test_batch_index_uses_this_page(tmp_path: Path) -> None:
    bi = pytest.importorskip("quadlog.batch.index")
    summary = {"verdicts": {"overall": {"status": "pass", "detail": ""},
                            "safety": {"status": "pass", "detail": ""}},
               "safety": {"min_clearance_m": 0.3}, "n_steps": 10}
    row = bi.make_row(log="a.mcap", variant="base", state_source="logged", status="ok",
                      reason=None, summary=summary, report="runs/a/report.html",
                      config_hash="abc", metrics=["safety.min_clearance_m"])
    paths = bi.write_index(tmp_path, [row], bi.columns_for(["safety.min_clearance_m"]), "B")
    html = paths["html"].read_text(encoding="utf-8")
    assert 'id="filter"' in html  # produced by quadlog.report.index, not the fallback
    assert 'href="runs/a/report.html"' in html and 'data-v="0.3"' in html


def test_readable_labels_units_and_tooltips() -> None:
    from quadlog.report.index import label

    html = render_index_html(rows(), COLUMNS, "t")
    assert ('title="safety.min_clearance_m"><button type="button">Min clearance, estimate [m]'
            in html)
    assert label("tracking.settling_time_s") == "Settling time [s]"
    assert label("commands.torque.rmse_Nm") == "rmse [N m]"  # unknown keys: last part + unit
    assert label("foo.peak_accel_mps2") == "peak accel [m/s^2]"


def test_log_names_not_relative_paths_and_resolved_source() -> None:
    r = rows()[:1]
    r[0] = {**r[0], "log": "../../logs/flight_b.mcap", "state_source": "auto",
            "source_used": "logged", "config_hash": "0123456789abcdef"}
    html = render_index_html(r, [*COLUMNS, "state_source", "config_hash"], "t")
    (row,) = body_rows(html)
    assert ">flight_b.mcap<" in row and 'title="../../logs/flight_b.mcap"' in row
    assert ">../" not in row
    assert "auto \u2192 <b>logged</b>" in row
    assert "<code>01234567</code>" in row and 'title="0123456789abcdef"' in row


def test_failed_rows_stay_one_line_and_columns_can_be_hidden() -> None:
    r = rows()
    r[2]["reason"] = "LogReadError: " + "very long reason " * 40
    html = render_index_html(r, COLUMNS, "t")
    assert "td.reason{max-width:16em;overflow:hidden;text-overflow:ellipsis;white-space:nowrap" \
        in html
    # n_steps and status are hidden by default (the chooser shows them), by a CSS rule
    i = ["report", *[c for c in COLUMNS if c != "report"], "reason"].index("n_steps")
    assert f".c{i}{{display:none}}" in html
    assert f'data-col="{i}">' in html  # unchecked


def test_expected_outcomes() -> None:
    import quadlog.batch.index as bi

    def summ(safety: str, overall: str) -> dict:
        return {"verdicts": {"overall": {"status": overall}, "safety": {"status": safety}}}

    kw = {"variant": "base", "state_source": "logged", "status": "ok", "reason": None,
          "report": "r.html", "config_hash": "h", "metrics": []}
    xfail = bi.make_row(log="sim_a.mcap", summary=summ("fail", "fail"),
                        expect={"safety": "fail"}, **kw)
    xpass = bi.make_row(log="sim_a2.mcap", summary=summ("pass", "pass"),
                        expect={"safety": "fail"}, **kw)
    plain = bi.make_row(log="sim_b.mcap", summary=summ("fail", "fail"), **kw)
    assert xfail["outcome"] == "as expected"
    assert xpass["outcome"] == "unexpected: safety pass (expected fail)"
    assert plain["outcome"] is None and plain["expect"] is None
    html = render_index_html([xfail, xpass, plain], bi.columns_for([]), "t")
    r0, r1, r2 = body_rows(html)
    assert "st-xfail" in r0 and "fail (expected)" in r0 and "st-fail" not in r0
    assert "pass (unexpected)" in r1 and "\u26a0" in r1
    assert "st-xfail" not in r2 and "st st-fail" in r2
    assert "1 expected fail" in html and "1 unexpected" in html


def test_charts_across_runs() -> None:
    html = render_index_html(rows(), COLUMNS + ["tracking.settling_time_s"], "t")
    charts = html[html.index('class="runcharts"'):html.index("</section>")]
    assert "Minimum clearance" in charts and charts.count("<rect") == 2  # two finite values
    assert 'fill="#a40e26"' in charts  # the negative clearance is red


def test_no_two_columns_share_a_label() -> None:
    """A gain-change index had two columns both reading "position rmse": the tracking figure
    and the what-if's fidelity figure."""
    from quadlog.report.index import labels

    cols = ["tracking.position_rmse_m", "fidelity.position_rmse_m", "safety.min_clearance_m",
            "a.x_m", "b.x_m"]
    got = labels(cols)
    assert len({g.lower() for g in got}) == len(got), got
    assert got[0] == "Position RMSE [m]" and got[1] == "Fidelity: position rmse [m]"
    html = render_index_html([{"status": "ok", "reason": None, "report": None,
                               "tracking.position_rmse_m": 0.1,
                               "fidelity.position_rmse_m": 0.02}],
                             ["tracking.position_rmse_m", "fidelity.position_rmse_m"], "t")
    heads = re.findall(r'<th scope="col"[^>]*><button type="button">([^<]+)</button>', html)
    assert len(heads) == len(set(h.lower() for h in heads)), heads


def test_every_verdict_that_decides_overall_has_a_column() -> None:
    """A what-if row failed overall on actuators_within_limits, which had no column: every
    visible verdict read pass."""
    from quadlog.batch.index import columns_for, make_row

    summ = {"verdicts": {"overall": {"status": "fail"}, "safety": {"status": "pass"},
                         "tracking_converged": {"status": "pass"},
                         "actuators_within_limits": {"status": "fail"}}}
    row = make_row(log="a.mcap", variant="kp_up", state_source="auto", status="ok",
                   reason=None, summary=summ, report=None, config_hash="f" * 64, metrics=[])
    cols = columns_for([], [row])
    assert "actuators_within_limits" in cols and row["actuators_within_limits"] == "fail"
    html = render_index_html([row], cols, "gain change")
    th = re.search(r'<th scope="col" class="c(\d+)" title="actuators_within_limits">', html)
    assert th and f".c{th.group(1)}{{display:none}}" not in html  # shown, not hidden
    cell = re.search(rf'<td class="c{th.group(1)} st st-fail"[^>]*>(.*?)</td>', html)
    assert cell and "fail" in cell.group(1)
    # the replay verdicts no row has stay out of the way (hidden until chosen)
    th = re.search(r'<th scope="col" class="c(\d+)" title="commands_match">', html)
    assert th and f".c{th.group(1)}{{display:none}}" in html
