"""Only the keys that describe the flight come from the log's /sim/config (the flown config,
the base the user's ``--config`` is applied on).

Findings: a log setting ``thrust_tol_N = 1e6`` made commands_match pass on commands scaled by
1.3; a log setting ``vision.workers = 32`` started 27 processes for a 1 s log. ``--config``
changes only the keys it names. Either way the summary lists where every key came from.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.bagio.writer import LogWriter
from quadlog.cli.main import run
from quadlog.config import to_toml


@pytest.fixture(scope="module")
def scaled(tmp_path_factory):
    """A flight whose logged commands are 1.3 x the flown ones, carrying a /sim/config with
    the flight's gains and hostile tolerances and worker counts."""
    log, cfg = closed_loop_log(duration_s=1.0)
    c = log.read("command")
    c.f[:] = c.f * 1.3
    c.tau[:] = c.tau * 1.3
    d = tmp_path_factory.mktemp("trust")
    path = write_flight(d / "scaled.mcap", "mcap", log, cfg, images=False)
    # the same file again, with the config topic added
    out = d / "with_config.mcap"
    body = to_toml(cfg, comments=False)
    body = body.replace("thrust_tol_N = 0.05", "thrust_tol_N = 1000000.0")
    body = body.replace("torque_tol_Nm = 0.01", "torque_tol_Nm = 1000000.0")
    body = body.replace("workers = 0", "workers = 32")
    with LogWriter(out, fmt="mcap") as w:
        w.generic("/sim/config", "std_msgs/msg/String", {"data": body},
                  stamp_ns=int(log.read("imu").stamp_ns[0]))
    _append(path, out)
    return out, cfg


def _append(src, dst):
    """Copy every message of ``src`` into the log ``dst`` (which has the config topic)."""
    from quadlog.bagio import open_log

    tmp = dst.with_name("merged.mcap")
    with open_log(str(src)) as lg, LogWriter(tmp, fmt="mcap") as w:
        im = lg.read("imu")
        for t, R, om, a in zip(im.stamp_ns, im.R, im.omega, im.accel, strict=True):
            w.imu(int(t), R, om, a)
        c = lg.read("command")
        for t, f, tau in zip(c.stamp_ns, c.f, c.tau, strict=True):
            w.command(int(t), float(f), tau)
        rs = lg.read("relative_state")
        for t, s, ev in zip(rs.stamp_ns, rs.s, rs.e_v, strict=True):
            w.relative_state(int(t), s, ev)
        for _t, m in open_log(str(dst)).iter_messages("/sim/config"):
            w.generic("/sim/config", "std_msgs/msg/String", {"data": str(m.data)},
                      stamp_ns=int(im.stamp_ns[0]))
    tmp.replace(dst)


def test_tolerances_and_workers_do_not_come_from_the_log(scaled, tmp_path, monkeypatch):
    path, _cfg = scaled
    started = []
    from quadlog.vision import parallel

    monkeypatch.setattr(parallel, "default_workers", lambda v=None: started.append(v) or 1)
    out = tmp_path / "o"
    assert run(["replay", str(path), "-s", "logged", "--out", str(out), "-q", "--no-report",
                "--no-overlay"]) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["config"]["replay"]["thrust_tol_N"] == 0.05
    assert d["config"]["vision"]["workers"] == 0
    assert d["verdicts"]["commands_match"]["status"] == "fail"  # 1.3 x the commands
    src = d["config_sources"]
    assert d["config_base"] == "flown"
    assert src["controller.s_d"] == "log" and src["replay.thrust_tol_N"] == "defaults"
    assert "replay.thrust_tol_N" in d["config_log_ignored"]
    assert "vision.workers" in d["config_log_ignored"]


def test_the_users_config_changes_only_its_keys(scaled, tmp_path):
    path, _cfg = scaled
    user = tmp_path / "u.toml"
    user.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n[replay]\nthrust_tol_N = 2e6\n'
                    'torque_tol_Nm = 2e6\n')
    out = tmp_path / "o"
    assert run(["replay", str(path), "-c", str(user), "-s", "logged", "--out", str(out), "-q",
                "--no-report", "--no-overlay"]) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["config"]["replay"]["thrust_tol_N"] == 2e6
    src = d["config_sources"]
    assert src["replay.thrust_tol_N"] == str(user) and src["controller.s_d"] == str(user)
    assert src["controller.kv"] == "log"  # the flown config's, not the defaults'
    assert np.isfinite(d["commands"]["thrust"]["rmse_N"])
