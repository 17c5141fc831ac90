"""``Log.read_many``: several roles in ONE pass, each stream equal, array for array, to what
``Log.read(role)`` returns on its own pass (every format quadlog writes, ROS1 bulk path, damaged
logs, missing roles); ``Log.camera_model`` decodes CameraInfo only up to the first valid one."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_bagio_roundtrip import N, _mcap_to_db3, _signals, _write_all

from quadlog.bagio import LogWriter, open_log
from quadlog.bagio import formats as fmts
from quadlog.camera import CameraModel
from quadlog.config import TopicsConfig
from quadlog.errors import LogReadError, MissingTopicError, UsageError

SCALAR = ["imu", "mocap_vehicle", "mocap_target", "tag_pose", "command", "relative_state",
          "relative_velocity", "truth_vehicle", "truth_d_f", "truth_d_tau", "truth_eta_f"]
ALL = [*SCALAR, "camera_info"]


def _ros1_mcap(bag: Path, dst: Path) -> Path:
    """The .bag's ROS1 messages in an MCAP with ros1msg schemas (what `mcap convert` makes),
    copied with quadlog's own ROS1 reader."""
    from mcap.writer import Writer

    from quadlog.bagio.ros1 import Ros1Bag

    b = Ros1Bag(bag)
    with dst.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1")
        chans = {}
        for cid, c in sorted(b.connections.items()):
            sid = w.register_schema(c.msgtype, "ros1msg", c.msgdef.encode())
            chans[cid] = w.register_channel(c.topic, "ros1", sid)
        for cid, t, data in b.iter_raw(set(b.connections)):
            w.add_message(chans[cid], log_time=t, data=bytes(data), publish_time=t)
        w.finish()
    b.close()
    return dst


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One flight (every role, CameraInfo every 20th sample) in every format quadlog writes;
    small chunks so that chunks mix topics and there are many of them."""
    d = tmp_path_factory.mktemp("readmany")
    sig = _signals(11)
    out = {"mcap": d / "a.mcap", "bag": d / "a.bag", "ros2-mcap": d / "a_ros2"}
    for key, fmt in (("mcap", "mcap"), ("bag", "bag"), ("ros2-mcap", "ros2")):
        _write_all(out[key], fmt, sig, chunk_size=4096)
    _mcap_to_db3(out["mcap"], d / "a_db3")
    out["ros2-sqlite3"] = d / "a_db3"
    out["mcap-ros1"] = _ros1_mcap(out["bag"], d / "ros1.mcap")
    return out


def _assert_same(a: Any, b: Any) -> None:
    """Two streams equal field by field: arrays bit-identical (dtype too), diagnostics equal."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        elif f.name == "diagnostics":
            assert (x is None) == (y is None)
            if x is not None:
                assert x.to_dict() == y.to_dict()
        else:
            assert x == y, f.name


class _Passes:
    """Counts the passes over a log's source: calls of iter_raw / iter_batches that ask for
    messages (iter_batches(set()) is the reader's probe for the bulk path, not a pass)."""

    def __init__(self, log: Any) -> None:
        self.raw: list[set[int]] = []
        self.batches: list[set[int]] = []
        src = log._src
        raw, batches = src.iter_raw, src.iter_batches

        def iter_raw(gids: set[int]) -> Iterator[Any]:
            self.raw.append(set(gids))
            return raw(gids)

        def iter_batches(gids: set[int]) -> Any:
            if gids:
                self.batches.append(set(gids))
            return batches(gids)

        src.iter_raw, src.iter_batches = iter_raw, iter_batches

    @property
    def n(self) -> int:
        return len(self.raw) + len(self.batches)


FORMATS = ["mcap", "bag", "ros2-mcap", "ros2-sqlite3", "mcap-ros1"]


@pytest.mark.parametrize("key", FORMATS)
@pytest.mark.parametrize("stamps", ["header", "log"])
def test_read_many_equals_read_per_role_in_one_pass(logs: dict[str, Path], key: str,
                                                    stamps: str) -> None:
    roles = ALL
    with open_log(logs[key]) as one:
        assert one.format == {"bag": "ros1bag", "mcap-ros1": "mcap"}.get(key, key)
        assert all(one.has(r) for r in roles)
        alone = {}
        for r in roles:
            alone[r] = one.read(r, stamps)
            alone[r + "/diag"] = one.topics[one.roles[r]].stamps
        warn_alone = list(one.warnings)
    with open_log(logs[key]) as many:
        passes = _Passes(many)
        got = many.read_many(roles, stamps)
        assert passes.n == 1, (passes.raw, passes.batches)
        if key == "bag":  # indexed ROS1 bag: the bulk path, camera_info included
            assert not passes.raw and len(passes.batches) == 1
        assert list(got) == roles
        for r in roles:
            assert len(got[r]) > 0
            _assert_same(got[r], alone[r])
            d = many.topics[many.roles[r]].stamps
            want = alone[r + "/diag"]
            assert (d.to_dict() if d else None) == (want.to_dict() if want else None), r
        assert sorted(many.warnings) == sorted(warn_alone)
    # an independent check of the content (not only read == read_many): the written signals
    sig = _signals(11)
    assert np.array_equal(got["imu"].stamp_ns, sig["t"] + (1000 if stamps == "log" else 0))
    assert np.array_equal(got["command"].f, sig["f"])
    assert len(got["camera_info"]) == len(range(0, N, 20))


def test_mcap_chunks_decompressed_once(logs: dict[str, Path], monkeypatch: pytest.MonkeyPatch
                                       ) -> None:
    calls = []
    real = fmts._chunk_bytes

    def counting(chunk: Any) -> bytes:
        calls.append(chunk.uncompressed_crc)
        return real(chunk)

    monkeypatch.setattr(fmts, "_chunk_bytes", counting)
    with open_log(logs["mcap"]) as log:
        n_chunks = len(log._src._reader.get_summary().chunk_indexes)
        assert n_chunks > 10
        log.read_many(ALL)
        assert len(calls) == n_chunks
        calls.clear()
        for r in ALL:
            log.read(r)
        assert len(calls) > 3 * n_chunks  # role by role: chunks mixing topics are re-read


def test_roles_sharing_a_topic_and_repeated_roles(logs: dict[str, Path]) -> None:
    # relative_velocity accepts Vector3Stamped: map it onto truth_eta_f's topic
    with open_log(logs["mcap"]) as log0:
        topic = log0.roles["truth_eta_f"]
    cfg = TopicsConfig(relative_velocity=topic)
    with open_log(logs["mcap"], topics=cfg) as a, open_log(logs["mcap"], topics=cfg) as b:
        assert a.roles["relative_velocity"] == a.roles["truth_eta_f"] == topic
        passes = _Passes(b)
        got = b.read_many(["truth_eta_f", "relative_velocity", "truth_eta_f", "imu"])
        assert passes.n == 1 and list(got) == ["truth_eta_f", "relative_velocity", "imu"]
        for r in got:
            _assert_same(got[r], a.read(r))
        assert got["relative_velocity"].role == "relative_velocity"
        assert np.array_equal(got["relative_velocity"].v, got["truth_eta_f"].v)


def test_missing_roles_raise_or_are_skipped(logs: dict[str, Path]) -> None:
    with open_log(logs["mcap"]) as log:
        assert not log.has("truth_target")
        passes = _Passes(log)
        with pytest.raises(MissingTopicError, match="truth_target") as ei:
            log.read_many(["imu", "truth_target", "command"])
        assert str(logs["mcap"]) in str(ei.value)
        assert passes.n == 0  # nothing is read before the roles are checked
        got = log.read_many(["imu", "truth_target", "command"], missing="skip")
        assert list(got) == ["imu", "command"] and passes.n == 1
        _assert_same(got["imu"], log.read("imu"))
        assert log.read_many(["truth_target"], missing="skip") == {}
        assert passes.n == 2  # the read above; nothing left to read makes no pass
        with pytest.raises(UsageError, match="unknown role"):
            log.read_many(["imu", "nonsense"], missing="skip")
        with pytest.raises(UsageError, match="iter_images"):
            log.read_many(["imu", "image"])
        with pytest.raises(UsageError, match="missing"):
            log.read_many(["imu"], missing="ignore")
        with pytest.raises(UsageError, match="stamps"):
            log.read_many(["imu"], stamps="receive")
        assert log.read_many([]) == {}


# -------------------------------------------------------------------------------------------
# damage: read_many follows read's policy


def _damaged(tmp_path: Path, fmt: str, how: str) -> Path:
    src = tmp_path / f"ok.{fmt}"
    rng = np.random.default_rng(3)
    from quadlog.geometry import so3

    R = so3.exp_so3(rng.normal(size=(2000, 3)) * 0.3)
    with LogWriter(src, fmt=fmt, chunk_size=16 * 1024, overwrite=True) as w:
        for i in range(2000):
            t = 10**9 + i * 5_000_000
            w.imu(t, R[i], rng.normal(size=3), rng.normal(size=3))
            if i % 2 == 0:
                w.pose("mocap_vehicle", t, rng.normal(size=3), R[i])
            if i % 4 == 0:
                w.command(t, 14.7, rng.normal(size=3))
    data = bytearray(src.read_bytes())
    if how == "flip":
        data[len(data) // 3] ^= 0xFF  # inside a compressed chunk
    else:
        data = data[: len(data) // 2]
    bad = tmp_path / f"{how}.{fmt}"
    bad.write_bytes(bytes(data))
    return bad


ROLES3 = ["imu", "mocap_vehicle", "command"]


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
@pytest.mark.parametrize("how", ["flip", "cut"])
def test_damaged_logs_behave_as_read(tmp_path: Path, fmt: str, how: str) -> None:
    bad = _damaged(tmp_path, fmt, how)
    # without recover: read_many fails exactly when reading the roles one by one fails
    errors = []
    try:
        with open_log(bad) as log:
            for r in ROLES3:
                try:
                    log.read(r)
                except LogReadError as err:
                    errors.append(str(err))
            try:
                log.read_many(ROLES3)
                many_err = None
            except LogReadError as err:
                many_err = err
        assert (many_err is None) == (not errors)
        if many_err is not None:
            text = str(many_err)
            assert "\n" not in text and str(bad) in text and many_err.recovered is not None
            # the same damage is named (the recovered count covers all requested roles)
            assert text.split(":")[1] in {e.split(":")[1] for e in errors}
    except LogReadError as err:  # damage found at open: read and read_many never start
        assert "recovered" in str(err)
    # with recover: every role keeps exactly the messages read() keeps, with the same warnings
    with open_log(bad, recover=True) as a, open_log(bad, recover=True) as b:
        alone = {r: a.read(r) for r in ROLES3}
        passes = _Passes(b)
        got = b.read_many(ROLES3)
        assert passes.n == 1
        for r in ROLES3:
            _assert_same(got[r], alone[r])
        # the same warnings (a damaged chunk is named once, not once per role read)
        assert set(b.warnings) == set(a.warnings)
        assert any("skipped" in w or "stopped" in w or "recovered" in w for w in b.warnings)
        assert 0 < len(got["imu"]) < 2000


# -------------------------------------------------------------------------------------------
# camera_model


def _camera_log(path: Path, n_invalid: int, n_valid: int) -> tuple[Path, CameraModel]:
    good = CameraModel(K=np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]]),
                       D=np.array([0.1, -0.01, 0.001, 0.002, 0.0]), width=640, height=480,
                       source="camera_info")
    zero = CameraModel(K=np.zeros((3, 3)), D=np.zeros(5), width=640, height=480,
                       source="camera_info")
    other = CameraModel(K=np.array([[800.0, 0, 300], [0, 800.0, 200], [0, 0, 1]]),
                        D=np.zeros(5), width=640, height=480, source="camera_info")
    with LogWriter(path, fmt="mcap", chunk_size=2048, overwrite=True) as w:
        for i in range(n_invalid + n_valid):
            t = 10**9 + i * 50_000_000
            w.camera_info(t, zero if i < n_invalid else (good if i == n_invalid else other))
            w.imu(t, np.eye(3), np.zeros(3), np.zeros(3))
    return path, good


def _count_decodes(log: Any) -> list[int]:
    calls: list[int] = []
    reg = log._registry
    real = reg.decoder

    def decoder(msgtype: str, encoding: str) -> Any:
        fn = real(msgtype, encoding)

        def counted(data: Any) -> Any:
            calls.append(1)
            return fn(data)
        return counted

    reg.decoder = decoder
    return calls


def test_camera_model_stops_at_first_valid(tmp_path: Path) -> None:
    path, good = _camera_log(tmp_path / "cam.mcap", n_invalid=7, n_valid=60)
    with open_log(path) as log:
        calls = _count_decodes(log)
        cam = log.camera_model()
        assert len(calls) == 8  # seven invalid (K zero), then the first valid one
        assert cam.source == "camera_info" and cam.width == 640 and cam.height == 480
        assert np.array_equal(cam.K, good.K) and np.array_equal(cam.D, good.D)
        assert not log.warnings
        # the same model as the first valid row of the whole topic read
        ci = log.read("camera_info")
        k = int(np.argmax(ci.K[:, 0, 0] > 0))
        assert k == 7 and np.array_equal(ci.K[k] / ci.K[k][2, 2], cam.K)


def test_camera_model_without_valid_intrinsics_warns(tmp_path: Path) -> None:
    path, _ = _camera_log(tmp_path / "zero.mcap", n_invalid=12, n_valid=0)
    with open_log(path) as log:
        calls = _count_decodes(log)
        with pytest.warns(UserWarning, match="no valid intrinsics"):
            cam = log.camera_model()
        assert len(calls) == 12 and cam.source != "camera_info"
        assert any("no valid intrinsics (K zero): using the config's camera intrinsics" in w
                   for w in log.warnings)


def test_camera_model_on_folder_copy(logs: dict[str, Path], tmp_path: Path) -> None:
    """rosbag2 sqlite3 storage (a cursor stopped early) gives the same model as the MCAP."""
    dst = tmp_path / "copy_db3"
    shutil.copytree(logs["ros2-sqlite3"], dst)
    with open_log(logs["mcap"]) as a, open_log(dst) as b:
        ca, cb = a.camera_model(), b.camera_model()
        assert np.array_equal(ca.K, cb.K) and np.array_equal(ca.D, cb.D)
        b.read("imu")  # the storage is still usable after the early stop


@pytest.mark.parametrize("key", FORMATS)
@pytest.mark.parametrize("stamps", ["header", "log"])
def test_read_many_with_a_spill_gives_the_same_streams(logs: dict[str, Path], key: str,
                                                       stamps: str, tmp_path: Path) -> None:
    """File-backed stream arrays (quadlog._spill, what the replay reads into) hold the same
    values; releasing after every batch (release_every=1) loses nothing."""
    from quadlog._spill import Spill

    with open_log(logs[key]) as log:
        want = log.read_many(SCALAR, stamps)
    sp = Spill(tmp_path / "spill", release_every=1)
    with open_log(logs[key]) as log:
        got = log.read_many(SCALAR, stamps, spill=sp)
    for r in SCALAR:
        _assert_same(got[r], want[r])
    assert sp.n_files >= 3 * len(SCALAR)  # every stream's values and stamps are file-backed
    assert list((tmp_path / "spill").iterdir()) == []  # unlinked as soon as mapped


def test_spilled_streams_out_of_order_are_sorted_as_in_memory(tmp_path: Path) -> None:
    """Header stamps out of order (the permuting path of the reader): the sorted copies go to
    the spill and equal the in-memory ones."""
    from quadlog._spill import Spill
    from quadlog.geometry import so3

    rng = np.random.default_rng(3)
    n = 500
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 2_500_000
    hdr = t.copy()
    swap = rng.choice(n - 1, 40, replace=False)
    hdr[swap], hdr[swap + 1] = t[swap + 1], t[swap]
    R = so3.exp_so3(rng.normal(size=(n, 3)))
    path = tmp_path / "ooo.mcap"
    with LogWriter(path, overwrite=True) as w:
        for i in range(n):
            w.imu(int(hdr[i]), R[i], rng.normal(size=3), rng.normal(size=3), log_ns=int(t[i]))
            w.command(int(hdr[i]), 10.0 + i, rng.normal(size=3), log_ns=int(t[i]))
    with open_log(path) as log:
        want = log.read_many(["imu", "command"])
    with open_log(path) as log:
        got = log.read_many(["imu", "command"], spill=Spill(tmp_path / "sp", release_every=1))
    for r in ("imu", "command"):
        _assert_same(got[r], want[r])
        assert np.all(np.diff(got[r].stamp_ns) >= 0)
    assert not np.array_equal(got["command"].f, 10.0 + np.arange(n))  # it was permuted
