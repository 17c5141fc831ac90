"""Corruption anywhere: a flipped byte or a cut at any offset either reads or gives a
QuadlogError — never another exception (which the CLI would report as an internal bug)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.errors import QuadlogError

ROLES = ("imu", "mocap_vehicle", "command", "camera_info")


@pytest.fixture(scope="module", params=["mcap", "bag", "ros2", "db3"])
def small(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from quadlog.camera import CameraModel
    from quadlog.config import CameraConfig

    fmt = request.param
    d = tmp_path_factory.mktemp("fuzz")
    p = d / {"mcap": "s.mcap", "bag": "s.bag", "ros2": "s_ros2", "db3": "s.mcap"}[fmt]
    rng = np.random.default_rng(2)
    with LogWriter(p, fmt="mcap" if fmt == "db3" else fmt, chunk_size=2048) as w:
        for i in range(60):
            t = 10**9 + i * 10_000_000
            w.imu(t, np.eye(3), rng.normal(size=3), rng.normal(size=3))
            w.pose("mocap_vehicle", t, rng.normal(size=3), np.eye(3))
            w.command(t, 14.0, np.zeros(3))
            if i % 20 == 0:
                w.image(t, np.zeros((8, 8), np.uint8))
                w.camera_info(t, CameraModel.from_config(CameraConfig()))
    if fmt == "db3":
        from test_bagio_roundtrip import _mcap_to_db3

        _mcap_to_db3(p, d / "s_db3")
        return d / "s_db3"
    return p


def _exercise(path: Path, recover: bool) -> None:
    try:
        with open_log(path, recover=recover) as log:
            log.check_stamps()
            for role in ROLES:
                if role in log.roles:
                    log.read(role)
            for _ in log.iter_images() if log.has("image") else ():
                pass
    except QuadlogError as err:
        assert "\n" not in str(err)


def _file_of(p: Path) -> Path:
    return next(f for f in p.iterdir() if f.suffix in (".mcap", ".db3")) if p.is_dir() else p


@pytest.mark.parametrize("recover", [False, True])
def test_flipped_bytes_anywhere(small: Path, tmp_path: Path, recover: bool) -> None:
    import shutil

    rng = np.random.default_rng(11)
    target = tmp_path / small.name
    for _ in range(40):
        if small.is_dir():
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(small, target)
        else:
            shutil.copy(small, target)
        f = _file_of(target)
        data = bytearray(f.read_bytes())
        for _k in range(int(rng.integers(1, 4))):
            data[int(rng.integers(0, len(data)))] ^= int(rng.integers(1, 256))
        f.write_bytes(bytes(data))
        _exercise(target, recover)


def test_cuts_anywhere(small: Path, tmp_path: Path) -> None:
    import shutil

    src = _file_of(small)
    data = src.read_bytes()
    target = tmp_path / small.name
    if small.is_dir():
        shutil.copytree(small, target)
    f = _file_of(target) if small.is_dir() else target
    for cut in np.linspace(0, len(data) - 1, 25).astype(int):
        f.write_bytes(data[:cut])
        _exercise(target, recover=False)
        _exercise(target, recover=True)
