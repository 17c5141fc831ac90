"""`quadlog info`: table and JSON, profiles, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter
from quadlog.cli.main import run
from quadlog.geometry import so3


@pytest.fixture()
def flight(tmp_path: Path) -> Path:
    p = tmp_path / "flight.mcap"
    rng = np.random.default_rng(0)
    with LogWriter(p, fmt="mcap") as w:
        for i in range(50):
            t = 10**9 + i * 10_000_000
            R = so3.exp_so3(rng.normal(size=3) * 0.1)
            w.imu(t, R, rng.normal(size=3), rng.normal(size=3))
            w.pose("mocap_vehicle", t, rng.normal(size=3), R)
            w.pose("mocap_target", t, rng.normal(size=3), np.eye(3))
            w.command(t, 14.7, np.zeros(3))
    return p


def test_info_json(flight: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", str(flight), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["format"] == "mcap" and d["profile"] == "default"
    assert d["duration_s"] == pytest.approx(0.49)
    topics = {t["name"]: t for t in d["topics"]}
    assert topics["/imu/data"]["count"] == 50 and topics["/imu/data"]["role"] == "imu"
    assert topics["/imu/data"]["rate_hz"] == pytest.approx(100.0)
    assert topics["/imu/data"]["stamps"]["problems"] == 0
    assert d["roles"]["command"] == "/controller/command"
    allows = " | ".join(d["allows"])
    assert "no camera: vision replay impossible" in allows
    assert "mocap present (vehicle and target): truth metrics available" in allows
    assert d["message_count"] == 200


def test_info_table(flight: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", str(flight)]) == 0
    out = capsys.readouterr().out
    for needle in ("format mcap", "/imu/data", "imu", "no camera: vision replay impossible"):
        assert needle in out


def test_info_profile_and_errors(flight: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", str(flight), "--json", "--profile", "px4"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["profile"] == "px4" and d["frames"] == "ned_frd"
    # px4 names are absent: only the roles with a unique type are placed, each with a note
    assert d["roles"] == {"imu": "/imu/data", "command": "/controller/command"}
    assert sum("mapped by type" in n for n in d["notes"]) == 2
    assert run(["info", str(flight), "--profile", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown profile" in err and "Traceback" not in err
    bad = tmp_path / "x.bag"
    bad.write_bytes(b"garbage" * 20)
    assert run(["info", str(bad), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "not a ROS1 bag" in err[0]


def test_info_recover(flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(flight.read_bytes()[: flight.stat().st_size * 2 // 3])
    assert run(["info", str(cut)]) == 2
    capsys.readouterr()
    assert run(["info", str(cut), "--recover", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert any("recovered" in w for w in d["warnings"])


def test_info_split_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parts = []
    for k in range(2):
        p = tmp_path / f"split_{k}.bag"
        with LogWriter(p, fmt="bag") as w:
            for i in range(30):
                w.imu(10**9 + (k * 30 + i) * 10_000_000, np.eye(3), np.zeros(3), np.zeros(3))
        parts.append(str(p))
    assert run(["info", *parts, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["format"] == "multi"
    imu = next(t for t in d["topics"] if t["name"] == "/imu/data")
    assert imu["count"] == 60 and imu["stamps"]["problems"] == 0
    assert d["duration_s"] == pytest.approx(0.59)
