"""``open_log`` and ``Log``: one reader over MCAP, ROS1 .bag, rosbag2 folders and split logs.

Reading is role by role (``Log.read(role)``: only the chunks holding that role's topic are
decompressed) or several roles in one pass (``Log.read_many(roles)``: each chunk decompressed
once for all of them, which matters when chunks mix topics). The hot message types are decoded
by fixed-layout ``struct`` decoders (quadlog.bagio.decode), rows are gathered in blocks and
stacked into columnar numpy arrays, and the frames are converted once, here, into the paper's
(world NED-like z down, body FRD) with quadlog.geometry.so3. Images are decoded lazily, one at a
time (``iter_images``).

Damage policy: a damaged or truncated file raises ``LogReadError`` naming the file, what is
wrong and how many messages precede the damage. ``open_log(..., recover=True)`` (the CLI's
``--recover``) instead keeps the messages before the damage (a cut file) or skips the damaged
chunk and reads on (a corrupt chunk of an indexed file), and records a warning.
"""

from __future__ import annotations

from array import array
from collections.abc import Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadlog.bagio import decode as dec
from quadlog.bagio import logset
from quadlog.bagio.formats import (
    LIB_ERRORS,
    Conn,
    Damage,
    MultiSource,
    Source,
)
from quadlog.bagio.profiles import (
    PROFILE_NAMES,
    PROFILES,
    ROLE_TYPES,
    ROLES,
    MappingError,
    detect_profile,
    resolve,
)
from quadlog.bagio.rows import (
    _attr,
    _CameraInfoRows,
    _fan_out,
    _quat_rows_to_R,
    _RoleRows,
    _ScalarRows,
    _UlogRows,
)
from quadlog.bagio.streams import ROLE_STREAM, ImageFrame, Stream
from quadlog.bagio.timing import StampDiagnostics, diagnose
from quadlog.config import CameraConfig, Config, TopicsConfig, VehicleConfig
from quadlog.errors import (
    DataLoss,
    LogReadError,
    MissingTopicError,
    UsageError,
    lost_to_damage,
)
from quadlog.geometry import so3


@dataclass
class TopicInfo:
    """One topic of the log. ``stamps`` is filled by ``Log.check_stamps()`` or by reading it."""

    name: str
    msgtype: str
    count: int | None
    encoding: str
    role: str | None = None
    rate_hz: float | None = None
    stamps: StampDiagnostics | None = None
    decodable: bool = True
    skip_reason: str = ""
    n_connections: int = 1

    @property
    def native_type(self) -> str:
        """The type as the log's own ecosystem spells it: ``sensor_msgs/Imu`` in a ROS1 bag
        (quadlog normalises every name to ROS 2's ``pkg/msg/Type`` internally)."""
        if self.encoding == "ros1":
            return self.msgtype.replace("/msg/", "/", 1)
        return self.msgtype

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "type": self.native_type, "type_normalised": self.msgtype,
            "count": self.count,
            "encoding": self.encoding, "role": self.role, "rate_hz": self.rate_hz,
            "stamps": self.stamps.to_dict() if self.stamps else None,
            "decodable": self.decodable, "skip_reason": self.skip_reason or None,
        }


def _as_paths(path_or_paths: Any) -> list[Path]:
    if isinstance(path_or_paths, (str, Path)):
        return [Path(path_or_paths)]
    return [Path(p) for p in path_or_paths]


def open_log(path_or_paths: str | Path | Sequence[str | Path], profile: str = "auto",
             topics: TopicsConfig | None = None, *, recover: bool = False,
             origins: dict[str, str] | None = None,
             vehicle: VehicleConfig | None = None) -> Log:
    """Open a log: an MCAP file, ROS1 .bag, rosbag2 folder (.db3/.mcap) or several files that
    form one recording (a split bag, read as one log in start-time order; quadlog.bagio.logset:
    files that do not, or a folder of several logs, raise UsageError with the reason).

    profile: "auto" (detected from topic names/types), "default", "mavros" or "px4"; a
    ``topics`` config may also name it and override single roles' topics, the frames and
    per-topic clock offsets [s]. A role mapped to a topic that is not in the log, or of a type
    the role cannot take, raises MissingTopicError naming the role, the topic and the log's
    topics of a matching type. ``origins``: role -> where its topic came from (a config file,
    ``--topic``; ``Config.user_set("topics")``), named in messages and in ``Log.role_why``.
    ``recover``: keep the messages before a damage instead of raising. ``vehicle``: the
    [vehicle] section whose thrust_scale / torque_scale turn normalised commands (mavros
    AttitudeTarget, PX4 setpoints) into N and N m (default: the default VehicleConfig's motor
    model). Raises LogReadError (one line naming the file) when the log cannot be read.
    """
    paths = _as_paths(path_or_paths)
    if not paths:
        raise UsageError("no log given")
    if profile not in ("auto", *PROFILE_NAMES):
        raise UsageError(f"unknown profile {profile!r}; choose auto, {', '.join(PROFILE_NAMES)}")
    folder: Path | None = None
    if len(paths) == 1 and paths[0].is_dir() and not logset.is_rosbag2_folder(paths[0]):
        held = logset.logs_in_folder(paths[0])
        if len(held) >= 2:  # a folder of logs: one log only where they are one recording
            folder, paths = paths[0], held
    srcs = logset.open_sources(paths, recover)
    if len(srcs) == 1:
        source = srcs[0]
    else:
        why, order = logset.one_recording(paths, srcs)
        if why:
            for s in srcs:
                s.close()
            if folder is not None:
                raise UsageError(logset.folder_error(folder, paths, why), path=folder)
            raise UsageError(logset.files_error(paths, why))
        if folder is not None and all(p.suffix in (".db3", ".mcap") for p in paths):
            for s in srcs:  # a rosbag2 folder that lost its metadata.yaml: read it as one
                s.close()
            srcs = logset.open_sources([folder], recover)
            source = srcs[0]
        else:
            source = MultiSource(str(folder or paths[order[0]]), "multi",
                                 [srcs[i] for i in order])
            source.warnings.insert(0, (f"{folder}: no metadata.yaml; " if folder else "") + (
                f"{len(srcs)} files read as one recording (the same topics, time spans that "
                f"abut within {logset.ABUT_S:g} s), in start-time order: "
                + ", ".join(paths[i].name for i in order)))
    try:
        return Log(source, profile, topics or TopicsConfig(), recover, origins=origins,
                   vehicle=vehicle)
    except BaseException:
        source.close()
        raise


class Log:
    """An open log. See ``open_log``."""

    def __init__(self, source: Source, profile: str, topics_cfg: TopicsConfig,
                 recover: bool, origins: dict[str, str] | None = None,
                 vehicle: VehicleConfig | None = None) -> None:
        self._src = source
        self.vehicle = vehicle or VehicleConfig()
        #: how the logged command is expressed: "wrench" (f [N], tau [N m]) or "normalised"
        #: (scaled by the reader; see command_note)
        self.command_convention = "wrench"
        self.command_note = ""
        source.skip_damaged = recover
        self.path = source.path
        self.format = source.format
        self.size_bytes = source.size_bytes
        self.recover = recover
        self.warnings: list[str] = source.warnings  # shared: sources add read-time warnings
        #: header stamps that run backwards: "drop" them (counted per role in
        #: backwards_dropped) or "sort" them into place
        self.backwards = "drop"
        self.backwards_dropped: dict[str, int] = {}
        if source.damage:
            self._warn(DataLoss(f"{source.damage}: {source.recovered} messages recovered"
                                " before the damage"))
        self._cfg = topics_cfg
        self._registry: dec.TypeRegistry | None = None
        self._conns: dict[str, list[Conn]] = {}
        for c in source.conns:
            self._conns.setdefault(c.topic, []).append(c)
        self.topics: dict[str, TopicInfo] = {}
        for name, cs in self._conns.items():
            types = {c.msgtype for c in cs}
            if len(types) > 1:
                self._warn(f"{name}: several types {sorted(types)}; using {cs[0].msgtype}")
            counts = [c.count for c in cs]
            total = None if any(n is None for n in counts) else sum(n or 0 for n in counts)
            self.topics[name] = TopicInfo(name=name, msgtype=cs[0].msgtype,
                                          encoding=cs[0].encoding, count=total,
                                          n_connections=len(cs))
        # profile and roles
        name = profile if profile != "auto" else (topics_cfg.profile or "auto")
        if name == "auto":
            name = detect_profile({t: i.msgtype for t, i in self.topics.items()})
        if name not in PROFILES:
            raise UsageError(f"unknown profile {name!r}; choose auto, {', '.join(PROFILE_NAMES)}")
        self.profile = PROFILES[name]
        self.frames = topics_cfg.frames or self.profile.frames
        overrides = {r: topics_cfg.override(r) for r in ROLES}
        #: role -> how it was resolved ("--topic", "config FILE", "profile NAME", "guessed from
        #: the message type ...")
        self.role_why: dict[str, str] = {}
        #: role -> (parent, child) frames of a role read from a tf tree (``/tf:world>base``)
        self.frame_pairs: dict[str, tuple[str, str]] = {}
        try:
            self.roles, notes = resolve(
                self.profile, {t: i.msgtype for t, i in self.topics.items()}, overrides,
                origins=origins, strict=True, why=self.role_why, frame_pairs=self.frame_pairs)
        except MappingError as err:
            raise MissingTopicError(lost_to_damage(str(err), self.warnings),
                                    path=self.path) from None
        self.notes = notes + [f"{r}: {why}" for r, why in self.profile.notes.items()
                              if r not in self.roles]
        self._offsets_ns = {t: int(round(s * 1e9)) for t, s in topics_cfg.clock_offsets_s}
        span = source.span()
        self._start_ns: int | None = span[0] if span else None
        self._end_ns: int | None = span[1] if span else None
        self._stamped = False
        for t in self.topics.values():
            reason = self._prepare(t.name)
            if reason:
                t.decodable, t.skip_reason = False, reason
        # a role whose topic cannot be decoded is not offered (callers test `role in roles`)
        for role, topic in list(self.roles.items()):
            if not self.topics[topic].decodable:
                del self.roles[role]
                self.notes.append(f"role {role}: {topic} cannot be decoded"
                                  f" ({self.topics[topic].skip_reason})")
            else:
                self.topics[topic].role = role
        #: where the scale of normalised commands comes from, when not from [vehicle] (a
        #: ULog's hover thrust: quadlog.bagio.ulog_roles.adapt_log)
        self.thrust_scale_from = self.torque_scale_from = ""
        if self.format == "ulog":
            from quadlog.bagio.ulog_roles import adapt_log

            self.notes.extend(n for n in getattr(source, "notes", []) if n not in self.notes)
            adapt_log(self)
        cmd = self.roles.get("command")
        if cmd is not None and self.topics[cmd].msgtype != "geometry_msgs/msg/WrenchStamped":
            v = self.vehicle
            f_src = self.thrust_scale_from or (
                "[vehicle] thrust_scale_N" if v.thrust_scale_N > 0 else
                "4 x [vehicle] motor_thrust_max, a motor model: an assumption")
            tau_src = self.torque_scale_from or (
                "[vehicle] torque_scale_Nm" + ("" if all(x > 0 for x in v.torque_scale_Nm)
                                               else " / quad-X motor model"))
            tau = ", ".join(f"{x:.3g}" for x in v.torque_scale)
            self.command_convention = "normalised"
            self.command_note = (
                f"command {cmd} ({self.topics[cmd].msgtype}) is normalised: thrust scaled by "
                f"{v.thrust_scale:.4g} N ({f_src})"
                + ("" if self.topics[cmd].msgtype == "mavros_msgs/msg/AttitudeTarget" else
                   f", torque by [{tau}] N m ({tau_src})"))
            self.notes.append(self.command_note)

    def _warn(self, msg: str) -> None:
        if msg not in self.warnings:  # reading a role twice must not repeat its warnings
            self.warnings.append(msg)

    def _offset_ns(self, topic: str, role: str) -> int:
        """Clock offset of a topic [ns]; [topics] clock_offsets_s may name the topic or role."""
        return self._offsets_ns.get(topic, self._offsets_ns.get(role, 0))

    # ---------------------------------------------------------------------------------------
    # context manager

    def close(self) -> None:
        self._src.close()

    def __enter__(self) -> Log:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Log({self.path!r}, format={self.format!r}, profile={self.profile.name!r})"

    # ---------------------------------------------------------------------------------------

    @property
    def start_ns(self) -> int | None:
        """First log time [ns]: from the index/summary, else from a scan; None if empty."""
        if self._start_ns is None and not self._stamped:
            self.check_stamps()
        return self._start_ns

    @property
    def end_ns(self) -> int | None:
        """Last log time [ns]."""
        if self._end_ns is None and not self._stamped:
            self.check_stamps()
        return self._end_ns

    @property
    def duration_s(self) -> float:
        """Log-time span [s] (last minus first message); 0 for an empty log."""
        lo, hi = self.start_ns, self.end_ns
        if lo is None or hi is None:
            return 0.0
        return (hi - lo) * 1e-9

    def _prepare(self, topic: str) -> str:
        """Make the topic decodable; "" or the reason it is skipped."""
        cs = self._conns[topic]
        c = cs[0]
        if c.encoding == "ulog":
            return ""  # read as arrays by role (quadlog.bagio.ulog)
        if c.encoding not in ("ros1", "cdr"):
            return f"unsupported serialization format {c.encoding!r}"
        if not c.msgtype:
            return "no schema (message type unknown)"
        if dec.make_fast_decoder(c.msgtype, c.encoding) is not None:
            return ""
        if self._registry is None:
            self._registry = dec.TypeRegistry()
        return self._registry.prepare(c.msgtype, c.encoding, c.msgdef, c.schema_encoding)

    def _iter(self, gids: set[int], batches: bool = False) -> Generator[Any, None, None]:
        """Raw messages (or, with ``batches``, the source's chunk batches) with the damage
        policy applied and library errors turned into LogReadError."""
        try:
            if batches:
                it = self._src.iter_batches(gids)
                assert it is not None
                yield from it
            else:
                yield from self._src.iter_raw(gids)
        except Damage as dmg:
            if not self.recover:
                # a damaged chunk: --recover skips it and reads on (more than the messages
                # before the damage, which is all a cut file has)
                if dmg.recoverable is not None and dmg.recoverable == dmg.recovered:
                    hint = "; --recover reads them" if dmg.recovered else ""
                elif dmg.recoverable is not None:
                    hint = (f"; --recover skips the damaged chunk and keeps {dmg.recoverable}"
                            " messages (per the index)")
                else:
                    hint = "; --recover skips the damaged chunk and reads the rest"
                raise LogReadError(dmg.what + hint, path=self.path,
                                   recovered=dmg.recovered) from None
            self._warn(DataLoss(f"{dmg.what}: stopped reading there"))
        except (*LIB_ERRORS,) as err:
            raise LogReadError(f"cannot be read ({type(err).__name__}: {err})",
                               path=self.path) from None

    def check_stamps(self) -> dict[str, TopicInfo]:
        """One pass over every message (raw bytes only): counts, rates, log-time span and
        header-stamp problems per topic. Returns ``topics``."""
        if self._stamped:
            return self.topics
        readers: dict[int, tuple[str, Any]] = {}
        kinds: dict[str, str] = {}
        for name, cs in self._conns.items():
            kind = (dec.stamp_kind(cs[0].msgtype, cs[0].msgdef) if cs[0].encoding != "ulog"
                    else "log")
            fn = dec.make_stamp_reader(kind, cs[0].encoding) if kind != "log" else None
            kinds[name] = kind if fn is not None else "log"
            for c in cs:
                readers[c.gid] = (name, fn)
        logs: dict[str, array] = {n: array("q") for n in self._conns}
        stamps: dict[str, array] = {n: array("q") for n in self._conns}
        bad: dict[str, int] = {}
        all_ros1 = all(c.encoding == "ros1" for cs in self._conns.values() for c in cs)
        if all_ros1 and readers and self._src.iter_batches(set()) is not None:
            self._stamps_bulk(readers, kinds, logs, stamps, bad)
            readers = {}  # done
        for gid, t, data in self._iter(set(readers)):
            name, fn = readers[gid]
            logs[name].append(t)
            if fn is not None:
                try:
                    stamps[name].append(fn(data))
                except Exception:  # noqa: BLE001 - a message too short for its header
                    bad[name] = bad.get(name, 0) + 1
                    stamps[name].append(t)
        lo, hi = None, None
        for name, info in self.topics.items():
            lt = (np.frombuffer(logs[name], dtype=np.int64) if len(logs[name])
                  else np.zeros(0, np.int64))
            order = np.argsort(lt, kind="stable")
            kind = kinds[name]
            st = (np.frombuffer(stamps[name], dtype=np.int64)[order] if kind != "log"
                  else lt[order])
            info.count = int(lt.size)
            info.stamps = diagnose(st, source=kind)
            if lt.size:
                lo = int(lt.min()) if lo is None else min(lo, int(lt.min()))
                hi = int(lt.max()) if hi is None else max(hi, int(lt.max()))
            span = (st.max() - st.min()) * 1e-9 if st.size >= 2 else 0.0
            info.rate_hz = (st.size - 1) / span if span > 0 else None
            if bad.get(name):
                self._warn(f"{name}: {bad[name]} messages too short for a header stamp")
        if self.format == "ulog" and self._src.span() is not None:
            lo, hi = self._src.span()  # type: ignore[misc]  # (records stamped 0 are no start)
        self._start_ns, self._end_ns = lo, hi
        self._stamped = True
        return self.topics

    def _stamps_bulk(self, readers: dict[int, tuple[str, Any]], kinds: dict[str, str],
                     logs: dict[str, array], stamps: dict[str, array], bad: dict[str, int]
                     ) -> None:
        """check_stamps for indexed ROS1 bags: header stamps gathered per chunk with numpy."""
        from quadlog.bagio.ros1 import u32_at

        gids = np.array(sorted(readers), dtype=np.int64)
        names = [readers[int(g)][0] for g in gids]
        for b in self._iter(set(readers), batches=True):
            if b.conn.size == 0:
                continue
            buf = np.frombuffer(b.data, dtype=np.uint8)
            pos = np.searchsorted(gids, b.conn)
            for k in np.unique(pos):
                sel = pos == k
                name = names[int(k)]
                lt = b.log_ns[sel]
                logs[name].extend(lt.tolist())
                if kinds[name] != "header":
                    continue
                st, en = b.start[sel], b.end[sel]
                ok = st + 12 <= en
                s0 = np.where(ok, st, 0)
                ns = u32_at(buf, s0 + 4) * 1_000_000_000 + u32_at(buf, s0 + 8)
                if not ok.all():
                    bad[name] = bad.get(name, 0) + int((~ok).sum())
                    ns = np.where(ok, ns, lt)
                stamps[name].extend(ns.tolist())

    # ---------------------------------------------------------------------------------------
    # reading scalar streams

    def topic_of(self, role: str) -> str:
        """The topic mapped to ``role``; MissingTopicError if none."""
        if role not in ROLES:
            raise UsageError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        topic = self.roles.get(role)
        if topic is None:
            accepted = " or ".join(ROLE_TYPES[role])
            why = [n for n in self.notes if n.startswith(f"role {role}: ")]
            if why:
                raise MissingTopicError(lost_to_damage(why[0], self.warnings), path=self.path)
            raise MissingTopicError(lost_to_damage(
                f"no topic for role {role} ({accepted}) in this log (profile "
                f"{self.profile.name}; set [topics] {role} to choose one)", self.warnings),
                path=self.path)
        return topic

    def has(self, role: str) -> bool:
        return role in self.roles and self.topics[self.roles[role]].decodable

    def read(self, role: str, stamps: str = "header") -> Any:
        """Read one role as a stream dataclass (see quadlog.bagio.streams) in paper frames,
        sorted by the chosen time base ``stamps`` ("header" stamps or "log" time) plus the
        topic's configured clock offset. ``read_many([role], stamps)[role]``."""
        return self.read_many([role], stamps)[role]

    def read_many(self, roles: Iterable[str], stamps: str = "header", *,
                  missing: str = "raise", spill: Any = None) -> dict[str, Any]:
        """Read several roles in ONE pass over the file: ``{role: stream}``, each stream equal,
        array for array, to what ``read(role, stamps)`` returns (same warnings, same
        ``topics[topic].stamps`` diagnostics). Worth it for MCAP and ROS1 logs, whose chunks mix
        topics: one pass decompresses and CRC-checks each chunk once instead of once per role.

        missing: "raise" (default) raises MissingTopicError for a role without a topic before
        anything is read; "skip" leaves such roles out of the result. Unknown roles and image
        roles raise UsageError either way. Damage follows the log's policy as in ``read``: a
        damaged part raises LogReadError (its ``recovered`` then counts the messages of all the
        requested roles before the damage), or with ``recover`` is skipped/stops the pass with a
        warning, every role keeping its messages before the damage.

        spill: a :class:`quadlog._spill.Spill`: the scalar streams' arrays (values and stamps)
        are then file-backed, and released from memory as the pass fills them (same values;
        the replay's memory does not grow with the log).
        """
        if stamps not in ("header", "log"):
            raise UsageError(f"stamps must be 'header' or 'log', got {stamps!r}")
        if missing not in ("raise", "skip"):
            raise UsageError(f"missing must be 'raise' or 'skip', got {missing!r}")
        accs: dict[str, _RoleRows] = {}
        for role in roles:
            if role in accs:
                continue
            if role in ("image", "image_compressed"):
                raise UsageError("images are read with iter_images(), one frame at a time")
            try:
                topic = self.topic_of(role)
            except MissingTopicError:
                if missing == "skip":
                    continue
                raise
            info = self.topics[topic]
            if not info.decodable:
                raise LogReadError(f"topic {topic} ({info.msgtype}) cannot be decoded:"
                                   f" {info.skip_reason}", path=self.path)
            if info.encoding == "ulog":
                accs[role] = _UlogRows(self, role, topic)
                continue
            accs[role] = (_CameraInfoRows(self, role, topic) if role == "camera_info"
                          else _ScalarRows(self, role, topic, spill))
        self._gather(list(accs.values()))
        return {role: acc.finish(stamps) for role, acc in accs.items()}

    def _gather(self, accs: Sequence[_RoleRows]) -> None:
        """The one pass: every message of the accumulators' connections, dispatched to its
        role(s). Indexed ROS1 bags and MCAP files with a summary (ROS2 CDR or ROS1 encoding,
        rosbag2 folders with mcap storage too) are read chunk batch by chunk batch (bulk numpy
        decoding of the fast types), everything else (.db3, a truncated MCAP read by streaming,
        an unindexed bag) message by message."""
        gids: set[int] = set()
        for a in accs:
            gids |= a.gids
        if not gids:
            return
        if self._src.iter_batches(set()) is not None:
            # per role, a lookup table gid -> wanted (one gather per batch and role)
            # (one spare False entry last: a batch's -1 for an unknown connection hits it)
            top = max(max(gids), max((c.gid for c in self._src.conns), default=0)) + 1
            sel_of = []
            for a in accs:
                lut = np.zeros(top + 1, dtype=bool)
                lut[sorted(a.gids)] = True
                sel_of.append((a, lut))
            for b in self._iter(gids, batches=True):
                if b.conn.size == 0:
                    continue
                for a, lut in sel_of:
                    sel = lut[b.conn]
                    if sel.any():
                        a.add_batch(b, sel)
            return
        by_gid: dict[int, list[_RoleRows]] = {}
        for a in accs:
            for g in a.gids:
                by_gid.setdefault(g, []).append(a)
        add = {g: (lst[0].add if len(lst) == 1 else _fan_out(lst)) for g, lst in by_gid.items()}
        for gid, t, data in self._iter(gids):
            add[gid](t, data)

    def _fields(self, role: str, topic: str, kind: str, V: np.ndarray) -> dict[str, np.ndarray]:
        """The stream's value arrays for rows ``V`` (the decoded values after the stamp), in
        paper frames. Row by row, so a pass converts its rows a batch at a time (the raw rows
        are then never held whole). Raises LogReadError when the role cannot be built from the
        topic's kind of message."""
        enu = self.frames == "enu_flu"
        W = so3.enu_to_ned if enu else (lambda v: np.array(v, dtype=float))
        B = so3.flu_to_frd if enu else (lambda v: np.array(v, dtype=float))

        def RR(q_xyzw: np.ndarray, convert: bool = True) -> np.ndarray:
            R = _quat_rows_to_R(q_xyzw)
            if enu and convert:  # T_W R T_B (so3.R_enu_flu_to_ned_frd), the product into R
                np.matmul(so3.T_W @ R, so3.T_B, out=R)
            return R

        n = V.shape[0]
        if role == "imu":
            if kind == "imu":
                return {"R": RR(V[:, 0:4]), "omega": B(V[:, 4:7]), "accel": B(V[:, 7:10])}
            if kind == "odom":
                return {"R": RR(V[:, 3:7]), "omega": B(V[:, 10:13]),
                        "accel": np.full((n, 3), np.nan)}
            if kind == "pose":
                return {"R": RR(V[:, 3:7]), "omega": np.full((n, 3), np.nan),
                        "accel": np.full((n, 3), np.nan)}
        if role in ("mocap_vehicle", "mocap_target", "tag_pose") and kind in ("pose", "odom"):
            if role == "tag_pose":  # camera optical frame: never converted
                return {"p": V[:, 0:3].copy(), "R": _quat_rows_to_R(V[:, 3:7])}
            if kind == "odom":  # twist.linear: the world velocity (LOG_FORMAT.md's odometry)
                return {"p": W(V[:, 0:3]), "R": RR(V[:, 3:7]), "v": W(V[:, 7:10])}
            return {"p": W(V[:, 0:3]), "R": RR(V[:, 3:7])}
        if role == "command" and kind == "wrench":
            # force.z is the thrust along body +z (FLU: up), positive in hover; in FRD the
            # thrust acts along -z so a ned_frd log carries f as -force.z
            return {"f": V[:, 2].copy() if enu else -V[:, 2], "tau": B(V[:, 3:6])}
        if role == "truth_applied" and kind == "wrench":
            # the simulator writes it in ENU/FLU whatever the log's frames (quadlog.sim.runner):
            # f = force.z, tau FRD = diag(1, -1, -1) tau FLU
            return {"f": V[:, 2].copy(), "tau": so3.flu_to_frd(V[:, 3:6])}
        if role == "relative_state" and kind == "odom":
            return {"s": W(V[:, 0:3]), "e_v": W(V[:, 7:10])}
        if role == "relative_velocity" and kind in ("twist", "vector"):
            return {"v": W(V[:, 0:3])}
        if role in ("truth_vehicle", "truth_target") and kind == "odom":
            return {"p": W(V[:, 0:3]), "v": W(V[:, 7:10]), "R": RR(V[:, 3:7]),
                    "omega": B(V[:, 10:13])}
        if role in ("truth_d_f", "truth_eta_f") and kind == "vector":
            return {"v": W(V[:, 0:3])}
        if role in ("truth_d_tau", "rate_setpoint") and kind == "vector":
            return {"v": B(V[:, 0:3])}
        raise LogReadError(f"topic {topic}: role {role} cannot be built from {kind} messages",
                           path=self.path)

    def _build(self, role: str, topic: str, stamp_ns: np.ndarray, log_ns: np.ndarray,
               header_ns: np.ndarray, fields: dict[str, np.ndarray],
               diag: StampDiagnostics) -> Stream:
        """The role's stream from its sorted stamps and value arrays (:meth:`_fields`)."""
        if role == "imu":
            R = fields["R"]
            bad = int(np.count_nonzero(np.isnan(R[:, 0, 0])))
            if bad and self.topics[topic].msgtype == "px4_ulog/sensor_combined":
                # the attitude is vehicle_attitude's, slerped (quadlog.bagio.ulog_roles)
                self._warn(f"{topic}: {bad} of {R.shape[0]} IMU samples outside "
                           "vehicle_attitude's span or across its gaps: R is NaN there")
            elif bad:
                # REP 145: an IMU without an orientation estimate sends a zero quaternion
                # (orientation_covariance[0] = -1); a NaN one is as unusable
                self._warn(f"{topic}: {bad} of {R.shape[0]} IMU messages carry no usable"
                           " orientation (zero or non-finite quaternion): R is NaN there")
        return ROLE_STREAM[role](stamp_ns=stamp_ns, log_ns=log_ns, header_ns=header_ns,
                                 topic=topic, role=role, diagnostics=diag, **fields)

    def iter_messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """Any topic, decoded generically (rosbags message objects, the log's embedded
        definitions first): yields (log_ns, message) lazily, in file order. The escape hatch
        for topics without a role (tf_static, diagnostics, custom types)."""
        if topic not in self.topics:
            raise MissingTopicError(f"no topic {topic} in this log", path=self.path)
        info = self.topics[topic]
        c0 = self._conns[topic][0]
        if not info.decodable:
            raise LogReadError(f"topic {topic} ({info.msgtype}) cannot be decoded:"
                               f" {info.skip_reason}", path=self.path)
        if c0.encoding == "ulog":
            raise LogReadError(f"topic {topic}: ULog topics are read by role (Log.read); for "
                               "any field use pyulog directly", path=self.path)
        if self._registry is None:
            self._registry = dec.TypeRegistry()
        reason = self._registry.prepare(c0.msgtype, c0.encoding, c0.msgdef, c0.schema_encoding)
        if reason:
            raise LogReadError(f"topic {topic} ({info.msgtype}) cannot be decoded: {reason}",
                               path=self.path)
        decode = self._registry.decoder(c0.msgtype, c0.encoding)
        bad = 0
        for _gid, t, data in self._iter({c.gid for c in self._conns[topic]}):
            try:
                m = decode(data)
            except Exception:  # noqa: BLE001 - a malformed message is skipped and counted
                bad += 1
                continue
            yield t, m
        if bad:
            self._warn(DataLoss(f"{topic}: {bad} malformed messages skipped"))

    # ---------------------------------------------------------------------------------------
    # camera

    def camera_model(self, fallback: CameraConfig | Config | None = None) -> Any:
        """The camera model, in this order (each choice is a note, or a warning for the last):

        1. ``[camera] info_file`` (``--camera-info FILE``): a calibration file
           (quadlog.bagio.calibration), over the log's CameraInfo;
        2. intrinsics a user wrote in ``[camera]`` (fx, fy, cx, ...; known from
           ``Config.origins``: a default value is not an override), over the log's CameraInfo;
        3. the first valid CameraInfo of the log (in receive order);
        4. the config's (default) intrinsics, with a warning.

        ``fallback``: the whole Config (then 1 and 2 apply) or only its [camera] section (then
        only 3 and 4, as before). The model is then checked against the log's first image:
        a frame of another size is an error, unless it is the calibrated size scaled by the
        same factor on both axes (binning, a resized stream), where K is scaled with a warning
        (:meth:`quadlog.camera.CameraModel.scaled_to`).

        The CameraInfo topic's messages are decoded lazily and reading stops at the first valid
        one (K[0,0], K[1,1] > 0, K[2,2] != 0, width > 0)."""
        from quadlog.bagio.camera_source import check_image_size, choose_camera

        cam = choose_camera(self, fallback)
        return check_image_size(self, cam, assumed=cam.source == "config" and not (
            isinstance(fallback, Config) and any(
                k in fallback.user_set("camera") for k in CameraConfig.INTRINSIC_KEYS)))

    def _note(self, msg: str) -> None:
        if msg not in self.notes:
            self.notes.append(msg)

    def iter_images(self, stamps: str = "header", role: str | None = None
                    ) -> Iterator[ImageFrame]:
        """Decode camera frames lazily, one at a time, in receive order: sensor_msgs/Image
        (mono8, mono16, rgb8, bgr8, rgba8, bgra8) or CompressedImage (jpeg, png) into grey uint8.
        Frames that cannot be decoded are skipped with a warning."""
        from quadlog.bagio.images import decode_image

        if role not in (None, "image", "image_compressed"):
            raise UsageError(f"iter_images role must be image or image_compressed, not {role!r}")
        if role is None:
            role = "image" if self.has("image") or not self.has("image_compressed") \
                else "image_compressed"
        topic = self.topic_of(role)
        info = self.topics[topic]
        if not info.decodable:
            raise LogReadError(f"topic {topic} cannot be decoded: {info.skip_reason}",
                               path=self.path)
        c0 = self._conns[topic][0]
        assert self._registry is not None
        decode = self._registry.decoder(c0.msgtype, c0.encoding)
        off = self._offset_ns(topic, role)
        bad: dict[str, int] = {}
        for _gid, t, data in self._iter({c.gid for c in self._conns[topic]}):
            try:
                m = decode(data)
                st = m.header.stamp
                hdr = int(st.sec) * 1_000_000_000 + int(_attr(st, "nanosec", "nsec"))
                gray = decode_image(m, compressed=role == "image_compressed")
            except Exception as err:  # noqa: BLE001 - skip the frame, count why
                key = str(err).split("\n")[0][:80]
                bad[key] = bad.get(key, 0) + 1
                continue
            yield ImageFrame(stamp_ns=(hdr if stamps == "header" else t) + off, log_ns=t,
                             gray=gray, topic=topic)
        for why, n in bad.items():
            self._warn(f"{topic}: {n} frames skipped ({why})")

    # ---------------------------------------------------------------------------------------
    # what the log allows

    def state_sources(self, target_position: bool = False) -> dict[str, dict[str, Any]]:
        """What each replay state source needs and whether this log has it
        (quadlog.bagio.capabilities.state_sources)."""
        from quadlog.bagio.capabilities import state_sources

        return state_sources(self, target_position)

    def capabilities(self) -> list[str]:
        """Plain sentences about what this log allows (quadlog.bagio.capabilities)."""
        from quadlog.bagio.capabilities import capabilities

        return capabilities(self)
