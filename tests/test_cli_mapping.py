"""Topic mapping from the command line: --topic, info -c/--topic, mapping errors in each
format, quadlog init, and the one CLI (usage errors, help texts, flags)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.cli.main import run
from quadlog.cli.options import parse_topics
from quadlog.config import TopicsConfig
from quadlog.errors import MissingTopicError, UsageError
from quadlog.geometry import so3


def _layout(path: Path, fmt: str) -> Path:
    """A log in someone else's layout: the IMU on /drone/imu, a mocap pose on /optitrack/uav."""
    names = {"imu": "/drone/imu", "mocap_vehicle": "/optitrack/uav",
             "mocap_target": "/optitrack/pad"}
    with LogWriter(path, fmt=fmt, topics=names) as w:
        for i in range(20):
            t = 10**9 + i * 10_000_000
            R = so3.exp_so3(np.array([0.0, 0.0, 0.01 * i]))
            w.imu(t, R, np.zeros(3), np.array([0.0, 0.0, 9.81]))
            w.pose("mocap_vehicle", t, np.array([0.0, 0.0, 1.0]), R)
            w.pose("mocap_target", t, np.zeros(3), np.eye(3))
    return path


@pytest.fixture(params=["mcap", "bag", "ros2"])
def other_layout(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    name = {"mcap": "f.mcap", "bag": "f.bag", "ros2": "f_ros2"}[request.param]
    return _layout(tmp_path / name, request.param)


def test_parse_topics() -> None:
    assert parse_topics(["imu=/a", "mocap_vehicle = b"]) == {"imu": "/a", "mocap_vehicle": "b"}
    for bad, match in (("imu", "expected ROLE=TOPIC"), ("imu=", "expected ROLE=TOPIC"),
                       ("imux=/a", "unknown role 'imux' \\(did you mean imu\\?\\)")):
        with pytest.raises(UsageError, match=match):
            parse_topics([bad])


def test_mapping_errors_in_each_format(other_layout: Path) -> None:
    # the right mapping, without the leading slashes
    with open_log(other_layout, topics=TopicsConfig(imu="drone/imu", mocap_vehicle="optitrack/uav",
                                                    mocap_target="/optitrack/pad"),
                  origins={"imu": "--topic"}) as lg:
        assert lg.roles["imu"] == "/drone/imu" and lg.roles["mocap_vehicle"] == "/optitrack/uav"
        assert lg.role_why["imu"] == "--topic" and lg.role_why["mocap_target"] == "config"
        assert lg.read("imu").stamp_ns.size == 20
    # a topic that is not in the log: the role, the topic and the candidates of its type
    with pytest.raises(MissingTopicError) as ei:
        open_log(other_layout, topics=TopicsConfig(mocap_vehicle="/groundtruth"),
                 origins={"mocap_vehicle": "--topic"})
    msg = str(ei.value)
    assert "role mocap_vehicle: topic /groundtruth (--topic) is not in the log" in msg
    assert "/optitrack/pad, /optitrack/uav" in msg
    # a topic of the wrong type
    with pytest.raises(MissingTopicError, match="role imu: topic /optitrack/uav .* has type "
                       "geometry_msgs/msg/PoseStamped, expected sensor_msgs/msg/Imu.*"
                       "in the log: /drone/imu"):
        open_log(other_layout, topics=TopicsConfig(imu="/optitrack/uav"))


def test_info_with_topic_flags_and_config(other_layout: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    toml = tmp_path / "q.toml"
    toml.write_text('[topics]\nmocap_target = "/optitrack/pad"\n')
    assert run(["info", str(other_layout), "-c", str(toml), "--topic",
                "mocap_vehicle=optitrack/uav", "-j"]) == 0
    d = json.loads(capsys.readouterr().out)
    why = {r["role"]: (r["topic"], r["why"]) for r in d["role_details"]}
    assert why["mocap_vehicle"] == ("/optitrack/uav", "--topic")
    assert why["mocap_target"] == ("/optitrack/pad", f"config {toml}")
    assert why["imu"][0] == "/drone/imu" and why["imu"][1].startswith("guessed from the message")
    assert d["state_sources"]["mocap"]["ok"] is True
    assert d["state_sources"]["vision"]["missing"] == ["camera images"]
    # the table shows the same; a wrong mapping is exit 2 with one line
    assert run(["info", str(other_layout), "--topic", "mocap_vehicle=/groundtruth"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "role mocap_vehicle: topic /groundtruth (--topic)" in err


def test_init_writes_a_starter_config(other_layout: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "quadlog.toml"
    assert run(["init", str(other_layout), "-o", str(out)]) == 0
    text = out.read_text()
    assert 'imu = "/drone/imu"  # guessed from the message type' in text
    # the pad, a target-like name, is the vehicle's last candidate
    assert "# mocap_vehicle = " in text and "/optitrack/uav, /optitrack/pad" in text
    # the user uncomments a line: the config maps the role
    out.write_text(text.replace('# mocap_vehicle = "/optitrack/uav"',
                                'mocap_vehicle = "/optitrack/uav"'))
    capsys.readouterr()
    assert run(["info", str(other_layout), "-c", str(out), "-j"]) == 0
    assert json.loads(capsys.readouterr().out)["roles"]["mocap_vehicle"] == "/optitrack/uav"
    assert run(["init", str(other_layout), "-o", str(out)]) == 2  # no overwrite without --force
    assert "--force" in capsys.readouterr().err


def test_click_usage_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", "--nope", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadlog: error: info: No such option: --nope") and err.count("\n") == 1
    assert run(["detect", "--decimate", "0", "x.png"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadlog: error: detect: Invalid value for '--decimate'")
    assert err.count("\n") == 1


@pytest.mark.parametrize("cmd", ["info", "replay", "detect", "batch", "regress", "init",
                                 "simulate"])
def test_help_keeps_brackets_and_shows_flags(cmd: str, capsys: pytest.CaptureFixture[str]
                                             ) -> None:
    assert run([cmd, "--help"]) == 0
    out = capsys.readouterr().out
    assert "<bool>" not in out
    if cmd == "info":
        assert "[topics]" in out
    if cmd == "replay":
        assert "--topic" in out and "--camera-info" in out


def test_help_of_the_root_mentions_completion(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["--help"]) == 0
    assert "--install-completion" in capsys.readouterr().out


def test_every_option_has_help() -> None:
    import typer

    from quadlog.cli.main import app

    missing = []

    def walk(c: object, path: str) -> None:
        for p in getattr(c, "params", []):
            if not getattr(p, "help", None):
                missing.append(f"{path} {p.opts if p.param_type_name == 'option' else p.name}")
        for name, sub in getattr(c, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(typer.main.get_command(app), "quadlog")
    assert missing == []


def test_piped_output_is_not_cut_at_80_columns(other_layout: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", str(other_layout)]) == 0
    out = capsys.readouterr().out
    # the mocap state source line is longer than 80 columns and stays one line
    line = next(x for x in out.splitlines() if x.startswith("state source mocap"))
    assert len(line) > 80 and line.endswith("or [replay] target_position")
    assert run(["replay", "--help"]) == 0
    assert max(len(x) for x in capsys.readouterr().out.splitlines()) > 80


def test_no_python_api_names_in_messages(tmp_path: Path) -> None:
    from quadlog.bagio.writer import LogWriteError

    p = tmp_path / "x.mcap"
    p.write_bytes(b"")
    with pytest.raises(LogWriteError) as ei:
        LogWriter(p, fmt="mcap")
    assert "overwrite" not in str(ei.value).replace("not overwriting", "")
    assert "--force" in str(ei.value)
    from quadlog.config import load_config
    from quadlog.errors import ConfigError

    with pytest.raises(ConfigError) as ce:
        load_config(overrides={"controller": {"kp": -1.0}})
    assert "<command line>" not in str(ce.value)


def test_batch_workers_moved_to_w(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the batch of missing logs writes its index to ./reports/batch
    assert run(["batch", "--help"]) == 0
    out = capsys.readouterr().out
    assert "-w" in out and "--workers" in out
    assert run(["batch", "x.mcap", "-j", "2"]) == 2  # -j is --json now: "2" is a log
    assert run(["regress", "--help"]) == 0
    assert "-w" in capsys.readouterr().out


def test_shell_completion(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    def complete(words: str) -> list[str]:
        env = dict(os.environ, _QUADLOG_COMPLETE="complete_bash", COMP_WORDS=words,
                   COMP_CWORD=str(len(words.split()) - 1))
        r = subprocess.run([sys.executable, "-m", "quadlog"], env=env, capture_output=True,
                           text=True, cwd=tmp_path)
        return r.stdout.split()

    assert "replay" in complete("quadlog rep")
    assert complete("quadlog info x --topic mocap_") == ["mocap_vehicle=", "mocap_target="]
    assert complete("quadlog replay x -s mo") == ["mocap"]
