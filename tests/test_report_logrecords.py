"""The log's own records in the report: the text messages (ULog logged messages, rosout,
status text) as a table with their warnings marked on the time charts, and the battery, read
on the log's clock and drawn on the charts' time axis."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from quadlog.report import render_report
from quadlog.report.logrecords import _text, log_records
from quadlog.report.synthetic import synthetic_summary, synthetic_traces


class FakeLog:
    """A ROS log with a rosout topic and a BatteryState topic (iter_messages only)."""

    format = "mcap"
    start_ns = 1_700_000_000_000_000_000

    def __init__(self) -> None:
        self.topics = {"/rosout": SimpleNamespace(msgtype="rosgraph_msgs/msg/Log"),
                       "/battery": SimpleNamespace(msgtype="sensor_msgs/msg/BatteryState")}

    def iter_messages(self, topic: str):
        t0 = self.start_ns
        if topic == "/rosout":
            yield t0 + 3_000_000_000, SimpleNamespace(level=8, name="/ctrl", msg="QP failed")
            yield t0 + 1_000_000_000, SimpleNamespace(level=2, name="/ctrl", msg="started")
        else:
            for k in range(20):
                yield t0 + k * 500_000_000, SimpleNamespace(
                    voltage=16.0 - 0.01 * k, current=12.0, percentage=1.0 - 0.01 * k)


def test_ros_messages_and_battery_on_one_level_scale_and_the_log_clock() -> None:
    rec = log_records(FakeLog(), {"log_messages": "/rosout", "battery": "/battery"})
    m = rec["log_messages"]
    assert m["text"] == ["started", "QP failed"]  # time order
    assert m["level"].tolist() == [6, 3]  # ROS1 INFO, ERROR -> syslog info, error
    np.testing.assert_allclose(m["t_log_s"], [1.0, 3.0])
    b = rec["battery"]
    np.testing.assert_allclose(b["voltage_v"][:2], [16.0, 15.99])
    np.testing.assert_allclose(b["t_log_s"][-1], 9.5)
    assert _text(b"ok\x00junk") == "ok" and _text("\x1b[32mReady\x1b[0m") == "Ready"
    # a role on a topic of another type is a note, not an error
    bad = log_records(FakeLog(), {"log_messages": "/battery"})
    assert "log_messages" not in bad and "not a log message type" in bad[
        "log_records_notes"][0]


def test_report_lists_the_messages_marks_the_warnings_and_draws_the_battery() -> None:
    df = synthetic_traces(8.0, 100.0, seed=9).assign(t_log_s=lambda d: d["t_s"] + 0.5)
    rec = log_records(FakeLog(), {"log_messages": "/rosout", "battery": "/battery"})
    html = render_report(synthetic_summary(df), df, extras=rec)
    table = html[html.index('id="log-messages"'):]
    table = table[:table.index("</table>")]
    rows = re.findall(r"<tr class=\"lv(\d)\"><td class=\"num\">([^<]+)</td>", table)
    assert rows == [("6", "0.500"), ("3", "2.500")]  # t on the charts' axis: log time - 0.5
    from test_report_html import charted, spec_of

    run = spec_of(html)["runs"][0]
    assert run["messages"] == [[2.5, 3, "QP failed"]]  # the error is marked, the info is not
    assert charted(html)["plot-battery"] == [["voltage"], ["current"], ["remaining"]]
    bat = [p for p in spec_of(html)["panels"] if p["panel"] == "plot-battery"][0]["charts"][0]
    assert bat["time"] and "log time - 0.500 s" in bat["xlabel"]


def test_a_real_ulog_s_logged_messages_and_battery(shared_dir: Path) -> None:
    from quadlog.bagio import open_log

    p = shared_dir / "data" / "real-logs" / "sample_px4_events.ulg"
    if not p.is_file():
        pytest.skip(f"{p} missing")
    rec = log_records(open_log(p), {})
    m = rec["log_messages"]
    assert len(m["text"]) == 18 and "Takeoff detected" in " ".join(m["text"])
    assert not any("\x1b" in t for t in m["text"])
    assert (m["level"] == 4).sum() == 2  # the two "GPS fix too low" warnings
    assert len(rec["battery"]["t_ns"]) == 157 and 15 < np.nanmean(
        rec["battery"]["voltage_v"]) < 17
