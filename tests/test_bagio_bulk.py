"""The writer's bulk path (quadlog.bagio.bulk): messages encoded from arrays and queued with
push-order keys give the file the per-message role methods give, byte for byte, for every
fixed-layout type, in MCAP, ROS1 bag and rosbag2, with messages out of log-time order inside
the reorder window, later than it, and messages already held by the per-message path."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.bagio.writer import LogWriter, RecordingEffects

ROLES = ("imu", "mocap_vehicle", "mocap_target", "tag_pose", "command", "relative_state",
         "relative_velocity", "truth_vehicle", "truth_target", "truth_d_f", "truth_d_tau",
         "truth_eta_f", "floats")
FLOAT_TOPIC = ("/sim/controller/state", "quadlog_msgs/msg/ControllerState", "base_link")


def _rot(rng: np.random.Generator) -> np.ndarray:
    from quadlog.geometry.so3 import exp_so3

    return np.asarray(exp_so3(rng.normal(size=3) * 2.0))


def _messages(n: int, seed: int, late: bool) -> list[tuple[str, int, int, tuple]]:
    """(role, stamp, log, args) in push order: log times jittered (out of order within the
    1 s window), some later than the window when ``late``."""
    rng = np.random.default_rng(seed)
    out = []
    for j in range(n):
        role = ROLES[int(rng.integers(len(ROLES)))]
        stamp = 1_000_000_000 + j * 1_000_000 + int(rng.integers(0, 50_000_000))
        log = stamp + int(rng.integers(0, 3_000_000))
        if late and rng.random() < 0.02:
            log = max(0, log - 1_500_000_000)  # more than the window late
        R = _rot(rng)
        v = rng.normal(size=(4, 3))
        args: tuple
        if role == "imu":
            args = (R, v[0], v[1])
        elif role in ("mocap_vehicle", "mocap_target"):
            args = (v[0], R)
        elif role == "tag_pose":
            args = (v[0], R)
        elif role == "command":
            args = (float(rng.normal()), v[0])
        elif role == "relative_state":
            args = (v[0], v[1])
        elif role == "relative_velocity":
            args = (v[0],)
        elif role in ("truth_vehicle", "truth_target"):
            args = (v[0], v[1], R, v[2])
        elif role == "floats":
            args = (rng.normal(size=33),)
        else:
            args = (v[0],)
        out.append((role, stamp, log, args))
    return out


def _one(w: LogWriter, role: str, stamp: int, log: int, args: tuple) -> None:
    if role == "imu":
        w.imu(stamp, *args, log_ns=log)
    elif role in ("mocap_vehicle", "mocap_target"):
        w.pose(role, stamp, *args, log_ns=log)
    elif role == "tag_pose":
        w.tag_pose(stamp, *args, log_ns=log)
    elif role == "command":
        w.command(stamp, *args, log_ns=log)
    elif role == "relative_state":
        w.relative_state(stamp, *args, log_ns=log)
    elif role == "relative_velocity":
        w.relative_velocity(stamp, *args, log_ns=log)
    elif role in ("truth_vehicle", "truth_target"):
        w.truth_odom(role, stamp, *args, log_ns=log)
    elif role == "floats":
        w.floats(FLOAT_TOPIC[0], FLOAT_TOPIC[1], stamp, FLOAT_TOPIC[2], args[0].tolist(),
                 log_ns=log)
    else:
        w.truth_vector(role, stamp, *args, log_ns=log)


def _bulk(w: LogWriter, msgs: list[tuple[str, int, int, tuple]], key0: int) -> None:
    parts: list[Any] = []
    for role in ROLES:
        js = [j for j, m in enumerate(msgs) if m[0] == role]
        if not js:
            continue
        st = np.array([msgs[j][1] for j in js], dtype=np.int64)
        lg = np.array([msgs[j][2] for j in js], dtype=np.int64)
        cols = [np.array([msgs[j][3][i] for j in js]) for i in range(len(msgs[js[0]][3]))]
        if role == "imu":
            enc = w.encode_imu(st, *cols, log_ns=lg)
        elif role in ("mocap_vehicle", "mocap_target"):
            enc = w.encode_pose(role, st, *cols, log_ns=lg)
        elif role == "tag_pose":
            enc = w.encode_tag_pose(st, *cols, log_ns=lg)
        elif role == "command":
            enc = w.encode_command(st, *cols, log_ns=lg)
        elif role == "relative_state":
            enc = w.encode_relative_state(st, *cols, log_ns=lg)
        elif role == "relative_velocity":
            enc = w.encode_relative_velocity(st, *cols, log_ns=lg)
        elif role in ("truth_vehicle", "truth_target"):
            enc = w.encode_truth_odom(role, st, *cols, log_ns=lg)
        elif role == "floats":
            enc = w.encode_floats(FLOAT_TOPIC[0], FLOAT_TOPIC[1], st, FLOAT_TOPIC[2], cols[0],
                                  log_ns=lg)
        else:
            enc = w.encode_truth_vector(role, st, *cols, log_ns=lg)
        parts.append((enc, key0 + np.array(js)))
    w.push_encoded(parts)


def _write(path: Path, fmt: str, msgs: list, split: list[int], bulk: bool, **kw: Any
           ) -> LogWriter:
    """The messages, the ranges between ``split`` points alternately one by one and (when
    ``bulk``) in bulk."""
    with LogWriter(path, fmt=fmt, compression="none", **kw) as w:
        edges = [0, *split, len(msgs)]
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            if bulk and i % 2 == 1:
                _bulk(w, msgs[a:b], a)
            else:
                for m in msgs[a:b]:
                    _one(w, *m)
    return w


def _bytes(path: Path) -> bytes:
    if path.is_dir():
        return b"".join(p.read_bytes() for p in sorted(path.glob("*.mcap")))
    return path.read_bytes()


@pytest.mark.parametrize("fmt", ["mcap", "bag", "ros2"])
@pytest.mark.parametrize("late", [False, True])
def test_bulk_equals_one_by_one(tmp_path: Path, fmt: str, late: bool) -> None:
    msgs = _messages(900, seed=3 if late else 4, late=late)
    split = [150, 700]  # one by one, in bulk (with messages held), one by one again
    suffix = {"mcap": ".mcap", "bag": ".bag", "ros2": ""}[fmt]
    for d in ("one", "bulk"):  # the same name: a rosbag2 folder's metadata holds it
        (tmp_path / d).mkdir()
    a = _write(tmp_path / "one" / f"log{suffix}", fmt, msgs, split, bulk=False)
    b = _write(tmp_path / "bulk" / f"log{suffix}", fmt, msgs, split, bulk=True)
    assert a.stats.written == b.stats.written and a.stats.late == b.stats.late
    assert a.stats.payload_bytes == b.stats.payload_bytes
    assert (a.stats.late > 0) == late
    assert _bytes(tmp_path / "one" / f"log{suffix}") == _bytes(tmp_path / "bulk" / f"log{suffix}")


@pytest.mark.parametrize("window", [0.0, 0.01])
def test_bulk_equals_one_by_one_with_other_windows(tmp_path: Path, window: float) -> None:
    msgs = _messages(400, seed=5, late=True)
    kw = {"reorder_window_s": window, "chunk_size": 2048}  # many chunks
    a = _write(tmp_path / "one.mcap", "mcap", msgs, [0], bulk=False, **kw)
    b = _write(tmp_path / "bulk.mcap", "mcap", msgs, [0], bulk=True, **kw)
    assert a.stats.written == b.stats.written
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "bulk.mcap").read_bytes()


def test_bulk_with_effects_draws_as_one_by_one(tmp_path: Path) -> None:
    """The effects draw once per message in the block's order: one role's messages in bulk
    are dropped, delayed and jittered as one by one."""
    msgs = [m for m in _messages(600, seed=6, late=False) if m[0] in ("imu", "mocap_vehicle")]
    msgs = [m for m in msgs if m[0] == "imu"]

    def eff() -> RecordingEffects:
        return RecordingEffects(drop_prob={"*": 0.1}, stamp_jitter_s={"imu": 1e-3},
                                latency_s={"imu": 2e-3}, clock_offset_s={"imu": 0.02},
                                rng=np.random.default_rng(9))
    a = _write(tmp_path / "one.bag", "bag", msgs, [0], bulk=False, effects=eff())
    b = _write(tmp_path / "bulk.bag", "bag", msgs, [0], bulk=True, effects=eff())
    assert sum(a.stats.dropped.values()) > 0 and a.stats.dropped == b.stats.dropped
    assert (tmp_path / "one.bag").read_bytes() == (tmp_path / "bulk.bag").read_bytes()


def test_bulk_refuses_bad_arrays(tmp_path: Path) -> None:
    from quadlog.errors import QuadlogError

    with LogWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(QuadlogError, match="imu R must be 2 x 3 x 3"):
            w.encode_imu(np.array([1, 2]), np.zeros((2, 3)), np.zeros((2, 3)),
                         np.zeros((2, 3)))
        with pytest.raises(QuadlogError, match="integer nanoseconds"):
            w.encode_truth_vector("truth_d_f", np.array([1.5]), np.zeros((1, 3)))
        with pytest.raises(QuadlogError, match="integer nanoseconds"):
            w.encode_truth_vector("truth_d_f", np.array([-1]), np.zeros((1, 3)))


def test_quaternions_of_a_stack_equal_one_by_one() -> None:
    from quadlog.geometry.so3 import matrix_to_quat_xyzw

    rng = np.random.default_rng(0)
    Rs = np.array([_rot(rng) for _ in range(3000)])
    Rs[:3] = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    one = np.array([matrix_to_quat_xyzw(R) for R in Rs])
    assert np.array_equal(matrix_to_quat_xyzw(Rs), one)
    assert np.array_equal(matrix_to_quat_xyzw(Rs.reshape(3, 1000, 3, 3)), one.reshape(3, 1000, 4))
    assert np.all(one[:, 3] >= 0) and np.allclose(np.linalg.norm(one, axis=1), 1.0)
