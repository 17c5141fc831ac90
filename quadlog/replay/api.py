"""``replay()``: the library entry behind ``quadlog replay`` (issue 6).

    from quadlog.replay import replay
    r = replay("flight.mcap", state_source="logged")
    r.traces            # pandas DataFrame, one row per controller step (docs/INTERFACES.md)
    r.summary.to_dict() # summary.json (schema "quadlog.summary/1")

With ``out_dir`` it writes summary.json, traces.parquet, replay.mcap (overlay) and report.html
there; ``out_dir=None`` writes nothing. Whatever fails after the loop (a metric, the overlay,
the report) becomes a warning in the summary: partial results are always written.
"""

from __future__ import annotations

import collections
import datetime as _dt
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap
from quadlog._spill import Spill, allocator
from quadlog.config import Config, config_hash, load_config, to_dict
from quadlog.errors import MissingTopicError, UsageError
from quadlog.replay import sources as src
from quadlog.replay.loop import run_loop
from quadlog.replay.truth import MOCAP_DIFF_WINDOW_S, Truth, _stamps

SCHEMA = "quadlog.summary/1"
DEFAULT_RATE_HZ = 200.0


# ---------------------------------------------------------------------------------------------
# results


@dataclass
class Summary:
    """summary.json as a dataclass; ``to_dict()`` gives the JSON document."""

    log: dict[str, Any]
    config: dict[str, Any]
    config_hash: str
    state_source: str
    n_steps: int
    rate_hz: float | None
    commands: dict[str, Any]
    safety: dict[str, Any]
    observer: dict[str, Any]
    tracking: dict[str, Any]
    verdicts: dict[str, Any]
    skipped: dict[str, int]
    warnings: list[str]
    schema: str = SCHEMA
    quadlog_version: str = ""
    created_utc: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        order = ["schema", "quadlog_version", "created_utc", "log", "config", "config_hash",
                 "state_source", "n_steps", "rate_hz", "commands", "safety", "observer",
                 "tracking", "verdicts", "skipped", "warnings"]
        return _jsonable({k: d[k] for k in order})


class ReplayResult:
    """What :func:`replay` returns: ``summary`` (:class:`Summary`), ``traces`` (a pandas
    DataFrame, one row per step), ``out_dir`` and ``files`` (what was written there).

    When the replay wrote traces.parquet (``out_dir`` given), the traces were not kept in
    memory: ``traces`` reads them from the file on first use."""

    def __init__(self, summary: Summary, traces: pd.DataFrame | None = None,
                 out_dir: Path | None = None, files: dict[str, Path] | None = None, *,
                 traces_file: Path | None = None) -> None:
        self.summary = summary
        self._traces = traces
        self._traces_file = traces_file
        self.out_dir = out_dir
        self.files = files if files is not None else {}

    @property
    def traces(self) -> pd.DataFrame:
        if self._traces is None:
            self._traces = (pd.read_parquet(self._traces_file)
                            if self._traces_file is not None else pd.DataFrame())
        return self._traces

    def __repr__(self) -> str:
        return (f"ReplayResult(state_source={self.summary.state_source!r}, "
                f"n_steps={self.summary.n_steps}, out_dir={self.out_dir!r})")


def _jsonable(x: Any) -> Any:
    """Plain JSON types; NaN/inf -> None (summary.json is strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


# ---------------------------------------------------------------------------------------------
# helpers


def _resolve_config(config: Config | str | Path | None) -> Config:
    if isinstance(config, Config):
        return config
    return load_config(config)


def available_sources(roles: dict[str, str]) -> list[str]:
    """State sources the log's roles allow, in the order ``auto`` prefers them."""
    out = []
    if "image" in roles or "image_compressed" in roles:
        out.append("vision")
    if "relative_state" in roles:
        out.append("logged")
    if "tag_pose" in roles:
        out.append("detections")
    if "mocap_vehicle" in roles and "mocap_target" in roles:
        out.append("mocap")
    return out


def choose_source(requested: str, roles: dict[str, str], log_path: str) -> str:
    """Resolve ``auto`` and check the requested source against the log's topics."""
    avail = available_sources(roles)
    if requested in ("auto", "", None):
        if not avail:
            raise MissingTopicError(
                "no state source: the log has no images, /estimator/relative_state, "
                "/vision/tag_pose or mocap of both vehicle and target", path=log_path)
        return avail[0]
    if requested not in src.SOURCES:
        raise UsageError(f"unknown state source {requested!r}; choose one of "
                         + ", ".join(src.SOURCES))
    if requested not in avail:
        need = {"vision": "camera images (/camera/image_raw or .../compressed)",
                "logged": "the onboard estimate /estimator/relative_state",
                "detections": "tag poses /vision/tag_pose",
                "mocap": "mocap poses of both vehicle and target"}[requested]
        have = ", ".join(avail) if avail else "none"
        raise MissingTopicError(f"state source {requested!r} needs {need}, which the log does "
                                f"not have; available state sources: {have}", path=log_path)
    return requested


def _log_size(path: Path) -> int | None:
    try:
        if path.is_dir():
            return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        return path.stat().st_size
    except OSError:
        return None


def _log_name(path: Path) -> str:
    name = path.name
    for ext in (".mcap", ".bag", ".db3"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return name


# ---------------------------------------------------------------------------------------------
# the replay


def replay(log_path: str | Path, config: Config | str | Path | None = None,
           state_source: str = "auto", out_dir: str | Path | None = None,
           profile: str = "auto", rate_hz: float | None = None, progress: bool = False,
           *, report: bool = True, overlay: bool = True, observer_input: str = "auto",
           stack_factory: Any = None, log: Any = None, recover: bool = False) -> ReplayResult:
    """Replay a log through the ControllerStack and compute the summary figures.

    Args:
        log_path: the log (MCAP, ROS1 .bag, rosbag2 folder).
        config: a Config, a TOML path, or None: the config the flight ran when the log
            carries it (/sim/config, written by ``quadlog simulate``), else the defaults.
        state_source: "auto" | "vision" | "detections" | "logged" | "mocap" ("auto": the
            config's [replay] state_source, then vision when images exist, else logged,
            detections, mocap).
        out_dir: where to write summary.json, traces.parquet, replay.mcap, report.html; None
            writes nothing.
        profile: topic profile for the reader.
        rate_hz: fixed replay rate [Hz] for logs without commands (default cfg.replay.rate_hz,
            0 meaning 200 Hz). Ignored, with a warning, when the log has commands.
        progress: show a rich progress bar on stderr.
        report, overlay: write report.html / replay.mcap (when out_dir is given).
        observer_input: what drives the EEQ observer (13): "replayed" (the replayed U_c, as
            the stack does in closed loop), "logged" (the applied command from the logged
            thrust and IMU attitude), or "auto": "replayed" for the logged source (exact
            reproduction), for logs without commands, and for simulated logs (/sim/config)
            replayed on detections/vision (the shared onboard estimator reproduces the onboard
            estimate, so the replayed U_c is the onboard one); "logged" otherwise (see
            :func:`quadlog.replay.loop.run_loop` for why an open-loop replay needs it).
        stack_factory, log: injection points for tests (a ControllerStack class, an open Log).
        recover: replay a damaged log on the messages before the damage (the reader skips the
            damaged chunks and says how many messages it kept) instead of failing.

    Raises:
        MissingTopicError: the requested state source, or the IMU, is not in the log (exit 2).
        LogReadError: the log cannot be read (exit 2).
    """
    cfg = _resolve_config(config)
    log_path = Path(log_path)
    own_log = log is None
    if own_log:
        from quadlog.bagio import open_log

        log = open_log(str(log_path), profile=profile, topics=cfg.topics, recover=recover)
    try:
        notes: list[str] = []
        embedded = _embedded_config(log, str(log_path), notes)
        if embedded is not None:
            if config is None:
                cfg = embedded
                notes.append(f"using the config the flight's controller ran ({CONFIG_TOPIC} in "
                             "the log); pass --config to replay another one")
            elif config_hash(embedded) != config_hash(cfg):
                notes.append(f"the replay config differs from the one the flight ran "
                             f"({CONFIG_TOPIC}) in {_config_diff(embedded, cfg)}: commands "
                             "are not expected to match")
        return _replay_open(log, log_path, cfg, state_source, out_dir, rate_hz, progress,
                            report, overlay, stack_factory, observer_input, notes)
    finally:
        if own_log:
            log.close()


#: topic on which ``quadlog simulate`` records the effective config (std_msgs/String, TOML)
CONFIG_TOPIC = "/sim/config"


def _embedded_config(log: Any, log_path: str, notes: list[str]) -> Config | None:
    """The config carried by the log on /sim/config, if any (a bad one becomes a note)."""
    import tomllib

    from quadlog.config import config_from_dict

    topics = getattr(log, "topics", None) or {}
    if CONFIG_TOPIC not in topics or not hasattr(log, "iter_messages"):
        return None
    try:
        for _t, m in log.iter_messages(CONFIG_TOPIC):
            return config_from_dict(tomllib.loads(str(m.data)), source=f"{log_path}:{CONFIG_TOPIC}")
    except Exception as err:  # noqa: BLE001 - an unreadable embedded config is only a note
        notes.append(f"{CONFIG_TOPIC} could not be used: {err}")
    return None


def _config_diff(a: Config, b: Config, most: int = 4) -> str:
    da, db = to_dict(a), to_dict(b)
    keys = [f"{sec}.{k}" for sec in da for k in da[sec] if da[sec][k] != db.get(sec, {}).get(k)]
    more = f" and {len(keys) - most} more" if len(keys) > most else ""
    return ", ".join(keys[:most]) + more if keys else "no key (hash only)"


class _Streams:
    """The scalar streams one replay uses, read together in ONE pass over the log
    (``Log.read_many``: a log's chunks mix topics, so each per-role read decompressed and
    CRC-checked the whole file again). ``read(role, stamps)`` answers like ``Log.read``.

    ``essential`` roles (IMU, commands, the state source's) fail the replay as ``Log.read``
    would; ``optional`` ones (truth) must not: if the joint read fails, the essential roles
    are read together and the optional ones later one by one (their errors then reach the
    caller's handling, as before). Logs without ``read_many`` (test fakes) read per role."""

    def __init__(self, log: Any, which: str, essential: list[str], optional: list[str],
                 spill: Any = None) -> None:
        self.log, self.which, self.spill = log, which, spill
        self._got: dict[str, Any] = {}
        many = getattr(log, "read_many", None)
        if many is None:
            return
        kw = {} if spill is None else {"spill": spill}
        try:
            self._got = many([*essential, *optional], stamps=which, missing="skip", **kw)
        except Exception:  # noqa: BLE001 - an optional stream's error is handled where it is used
            self._got = many(essential, stamps=which, missing="skip", **kw)

    def read(self, role: str, stamps: str | None = None) -> Any:
        got = self._got.get(role)
        if got is not None and (stamps is None or stamps == self.which):
            return got
        return self.log.read(role, stamps=stamps or self.which)

    def alloc(self, shape: Any, dtype: Any = np.float64) -> np.ndarray:
        """An array for a stream-length result: file-backed like the streams when they are."""
        return allocator(self.spill)(shape, dtype)

    def release(self, *roles: str) -> None:
        """Forget streams no longer needed (memory)."""
        for r in roles:
            self._got.pop(r, None)


def _stream_roles(source_name: str, roles: dict[str, str], cfg: Config
                  ) -> tuple[list[str], list[str]]:
    """(essential, optional) roles a replay on ``source_name`` reads (see _Streams)."""
    ess = ["imu"] + (["command"] if "command" in roles else [])
    ess += {"logged": ["relative_state"], "mocap": ["mocap_vehicle", "mocap_target"],
            "detections": ["tag_pose"]}.get(source_name, [])
    if source_name in ("detections", "vision") and cfg.kalman.fuse_velocity \
            and "relative_velocity" in roles:
        ess.append("relative_velocity")
    if "truth_vehicle" in roles and "truth_target" in roles:
        opt = ["truth_vehicle", "truth_target"]
    elif "mocap_vehicle" in roles and "mocap_target" in roles:
        opt = ["mocap_vehicle", "mocap_target"]
    else:
        opt = []
    if "truth_eta_f" in roles:
        opt.append("truth_eta_f")
    return ess, [r for r in opt if r not in ess]


def _replay_open(log: Any, log_path: Path, cfg: Config, state_source: str,
                 out_dir: str | Path | None, rate_hz: float | None, progress: bool,
                 report: bool, overlay: bool, stack_factory: Any,
                 observer_input: str = "auto", notes: list[str] | None = None
                 ) -> ReplayResult:
    warnings: list[str] = list(getattr(log, "warnings", []) or []) + list(notes or [])
    skipped: collections.Counter = collections.Counter()
    roles = dict(log.roles)
    which = cfg.replay.stamps
    requested = state_source if state_source not in ("auto", "", None) else cfg.replay.state_source
    source_name = choose_source(requested, roles, str(log_path))
    if "imu" not in roles:
        raise MissingTopicError("replay needs the IMU (/imu/data) for attitude and body rates; "
                                "the log has none", path=str(log_path))

    # vision: the detection workers start, and are handed the first frames, before the other
    # streams are read, so that detection overlaps the replay's setup (detection is the floor)
    early = _early_pipeline(log, cfg, which) if source_name == "vision" else None
    # with an output folder, the input streams live in files there (quadlog._spill): the loop
    # walks them in time order, and only the pages of its current block stay in memory
    spill = Spill(Path(out_dir)) if out_dir is not None else None
    try:
        streams = _Streams(log, which, *_stream_roles(source_name, roles, cfg), spill=spill)
        parts = _setup(log, log_path, cfg, which, source_name, roles, rate_hz, warnings,
                       skipped, stack_factory, early, streams)
    except BaseException:
        if early is not None:
            early.close()
        if spill is not None:
            spill.discard_dir()
        raise
    # handed over in a list that the callee empties: the inputs are freed once the loop ran
    inputs = list(parts)
    del parts
    return _run_and_summarise(streams, log_path, cfg, which, source_name, roles, warnings,
                              skipped, out_dir, report, overlay, observer_input, inputs,
                              progress, spill)


def _early_pipeline(log: Any, cfg: Config, which: str) -> Any:
    """The vision source's detection pipeline, started with its first frames in flight; None
    when the frames are not the encoded ones (raw images: built later, as before)."""
    if _encoded_frames(log, cfg, which) is None:
        return None
    camera = log.camera_model(cfg.camera)
    pipe = src.DetectionPipeline(_encoded_frames(log, cfg, which), cfg.vision, camera,
                                 workers=0, window=VISION_WINDOW, poses=True)
    pipe.prefetch(lambda: _encoded_frames(log, cfg, which))
    return pipe


#: frames in flight in the vision replay: JPEG frames are small (~50 kB), and a deep window
#: lets the workers run ahead through the replay's setup and the consumer's bursts
VISION_WINDOW = 128


def _setup(log: Any, log_path: Path, cfg: Config, which: str, source_name: str,
           roles: dict[str, str], rate_hz: float | None, warnings: list[str],
           skipped: collections.Counter, stack_factory: Any, early: Any,
           streams: _Streams) -> tuple:
    imu = streams.read("imu")
    imu_ns, imu_R, imu_w, imu_acc, ooo = src.sorted_stream(_stamps(imu, which), imu.R,
                                                            imu.omega, imu.accel)
    if imu_ns.size == 0:
        raise MissingTopicError("the IMU topic has no messages", path=str(log_path))
    skipped["imu_out_of_order"] += ooo

    # ---- the step grid: the command stamps, or a fixed rate
    cmd = None
    f_log = tau_log = grid_log = None
    if "command" in roles:
        cmd = streams.read("command")
        if len(cmd.stamp_ns) == 0:
            cmd = None
    if cmd is not None:
        c_ns, c_f, c_tau, c_log, ooo = src.sorted_stream(_stamps(cmd, which), cmd.f, cmd.tau,
                                                         np.asarray(cmd.log_ns, dtype=np.int64))
        skipped["command_out_of_order"] += ooo
        keep = np.concatenate([[True], np.diff(c_ns) > 0])
        n_dup = int((~keep).sum())
        skipped["duplicate_stamps"] += n_dup
        grid, f_log, tau_log, grid_log = ((c_ns, c_f, c_tau, c_log) if n_dup == 0 else
                                          (c_ns[keep], c_f[keep], c_tau[keep], c_log[keep]))
        del keep
        nan_cmd = int(np.sum(~(np.isfinite(f_log) & np.all(np.isfinite(tau_log), axis=1))))
        if nan_cmd:
            skipped["nan_commands"] += nan_cmd
            warnings.append(f"{nan_cmd} logged commands are NaN: left out of the comparison")
        if rate_hz:
            warnings.append(f"--rate {rate_hz:g} ignored: the log has commands, the replay runs "
                            "on their stamps")
        rate_used = None
    else:
        rate_used = float(rate_hz or cfg.replay.rate_hz or DEFAULT_RATE_HZ)
        warnings.append("the log has no commands (/controller/command): no command comparison; "
                        f"replayed at a fixed {rate_used:g} Hz")
        period = int(round(1e9 / rate_used))
        start = int(imu_ns[0])
        end = int(imu_ns[-1])
        grid = np.arange(start, end + 1, period, dtype=np.int64)
        grid_log = grid

    # ---- the state source
    source = _make_source(source_name, log, cfg, which, imu_ns, imu_R, imu_acc, grid, warnings,
                          early, streams)
    streams.release("imu", "command", "relative_state", "tag_pose", "relative_velocity")
    trim_heap()  # what the read pass freed (decompressed chunks, record buffers)
    try:
        StackCls = stack_factory
        if StackCls is None:
            from quadlog.controllers.stack import ControllerStack as StackCls
        stack = StackCls(cfg)
    except BaseException:
        source.close()
        raise
    return imu_ns, imu_R, imu_w, grid, f_log, tau_log, grid_log, rate_used, source, stack


def _run_and_summarise(streams: _Streams, log_path: Path, cfg: Config, which: str,
                       source_name: str,
                       roles: dict[str, str], warnings: list[str], skipped: collections.Counter,
                       out_dir: str | Path | None, report: bool, overlay: bool,
                       observer_input: str, inputs: list[Any], progress: bool,
                       spill: Any = None) -> ReplayResult:
    """The loop, the summary and the outputs. ``inputs``: _setup's (imu_ns, imu_R, imu_w,
    grid, f_log, tau_log, grid_log, rate_used, source, stack), emptied here so that the
    input streams are freed when the loop is done (the summary and the report, where the
    process's memory peaks, do not need them)."""
    imu_ns, imu_R, imu_w, grid, f_log, tau_log, grid_log, rate_used, source, stack = inputs
    inputs.clear()

    log = streams.log
    if observer_input not in ("auto", "replayed", "logged"):
        raise UsageError(f"observer_input must be auto, replayed or logged, got {observer_input!r}")
    obs_in = observer_input
    onboard_repro = _reproduces_onboard(log, source_name)
    if obs_in == "auto":
        obs_in = "replayed" if (source_name == "logged" or f_log is None or onboard_repro) \
            else "logged"
        if f_log is not None and source_name != "logged":
            why = ("the log carries the simulator's config (/sim/config): the replayed "
                   f"{source_name} pipeline is the onboard one, so its U_c is the onboard U_c, "
                   "which drove the simulated observer" if onboard_repro else
                   "the replay's estimate is not the onboard one (no /sim/config in the log)")
            warnings.append(f"observer_input auto -> {obs_in}: {why} (auto rule: 'replayed' "
                            "for the logged source, logs without commands and simulated logs "
                            "replayed on detections/vision; 'logged' otherwise; pass "
                            "observer_input to choose)")
    if obs_in == "logged" and f_log is None:
        warnings.append("observer_input 'logged' needs logged commands: using the replayed U_c")
        obs_in = "replayed"
    if obs_in == "logged":
        warnings.append("the observer (13) is driven by the applied command U = -(f_log/m) R e3 "
                        "from the logged thrust, not by the replayed U_c (open-loop replay on "
                        f"{source_name} inputs; set observer_input='replayed' to change)")
    drive = (cfg.vehicle.m, cfg.controller.alpha) if obs_in == "logged" else None
    default_dt = 1.0 / (rate_used or DEFAULT_RATE_HZ)
    fig_errors: list[str] = []
    try:
        truth = Truth(streams, roles, cfg, which, int(grid[0]) if len(grid) else 0,
                      f_log is not None)
    except Exception as err:  # noqa: BLE001 - the truth figures are lost, not the replay
        truth = None
        fig_errors.append(f"truth columns could not be computed: {type(err).__name__}: {err}")
    # Truth keeps the arrays it uses (positions, velocities, eta_f), not the streams' others
    streams.release("truth_vehicle", "truth_target", "truth_eta_f", "mocap_vehicle",
                    "mocap_target")
    out = Path(out_dir) if out_dir is not None else None
    sink, files, memory = _make_sink(truth, out, len(grid), fig_errors, spill)
    bar = _progress_bar(len(grid), source_name) if progress else None
    try:
        res = run_loop(grid, imu_ns, imu_R, imu_w, source, stack, max_dt_s=cfg.replay.max_dt_s,
                       default_dt_s=default_dt, grid_log_ns=grid_log, f_log=f_log,
                       tau_log=tau_log, progress=bar[1] if bar else None,
                       observer_drive=drive, sink=sink,
                       on_block=spill.release if spill is not None else None)
    finally:
        if bar:
            bar[0].stop()
        source.close()
        if spill is not None:
            spill.release()
            if spill.note:
                warnings.append(spill.note)
    # the last rows, then the files are closed: an error here ends the traces where it came
    try:
        res.pack()
    except Exception as err:  # noqa: BLE001 - partial results must still be written
        res.error = res.error or f"replay stopped at the last rows: {type(err).__name__}: {err}"
    try:
        sink.close()
    except Exception as err:  # noqa: BLE001
        fig_errors.append(f"traces not completely written: {type(err).__name__}: {err}")
    fig_errors.extend(sink.errors)
    # the reader may have added warnings while the replay read (camera_info fallback, frames
    # that could not be decoded): take them over
    warnings.extend(w for w in list(getattr(log, "warnings", []) or []) if w not in warnings)
    skipped.update(res.skipped)
    skipped["source_out_of_order"] += int(getattr(source, "out_of_order", 0))
    warnings.extend(getattr(source, "warnings", []))
    warnings.extend(_dedupe_jump_warnings(res.warnings))
    if res.error:
        warnings.append(f"{res.error}; the results below cover the steps computed before it")
    for key, why in (("no_imu_yet", "before the first IMU sample"),
                     ("no_state_yet", f"before the first {source_name} state estimate"),
                     ("nan_steps", "with non-finite inputs (NaN/inf in s, e_v, R or Omega)")):
        if skipped.get(key):
            warnings.append(f"{skipped[key]} steps skipped {why}")

    # the loop's inputs are freed before the summary and the report (where memory peaks): they
    # need the traces, the source's frame counts, and whether the log had commands
    has_cmd = f_log is not None
    source = SimpleNamespace(frame_stamps_ns=list(getattr(source, "frame_stamps_ns", [])),
                             frame_n_tags=list(getattr(source, "frame_n_tags", [])))
    truth_notes = list(truth.warnings) if truth is not None else []
    eta_src = truth.eta_src if truth is not None and not sink.errors else None
    sink.truth = truth = None
    del imu_ns, imu_R, imu_w, grid, f_log, tau_log, grid_log, stack
    streams.release(*list(streams._got))
    trim_heap()

    # the traces for the summary, the overlay and the report: the sink's columns (with
    # out_dir file-backed, and traces.parquet was written while the loop ran)
    traces_file = files.get("traces")
    traces = pd.DataFrame({"stamp_ns": np.zeros(0, dtype=np.int64), "t_s": np.zeros(0)})
    if sink.n_rows == 0:
        warnings.append("no step could be replayed")
        files.pop("traces", None)
        traces_file = None
    else:
        traces = memory.frame()
    if sink.n_rows:
        warnings.extend(truth_notes)
    summary = _summarise(traces, log, log_path, cfg, source_name, source, has_cmd,
                         rate_used, eta_src, skipped, warnings + fig_errors)
    summary.observer["observer_input"] = obs_in
    # in memory: the frame; on disk: read from traces.parquet on first use (None: empty)
    result = ReplayResult(summary=summary, traces=traces if out is None else None,
                          traces_file=traces_file)
    result.files.update(files)
    if out is not None:
        _write_outputs(result, out, report, overlay, traces)
    if res.interrupted:
        raise KeyboardInterrupt
    return result


def _make_sink(truth: Any, out: Path | None, n_grid: int, errors: list[str],
               spill: Spill | None = None) -> tuple[Any, dict[str, Path], Any]:
    """The trace sink of a replay: (sink, files it writes, the column store). The rows go to
    a MemoryTraces (file-backed arrays with ``spill``) and, with ``out``, to traces.parquet
    while the loop runs. A folder or file that cannot be created leaves the traces to be
    written after the loop (_write_outputs), with a warning."""
    from quadlog.replay import sink as S

    memory = S.MemoryTraces(n_grid, alloc=allocator(spill))
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            path = out / "traces.parquet"
            path.unlink(missing_ok=True)  # an older replay's file is not mistaken for this one's
            return S.TraceSink(truth, [S.ParquetTraces(path), memory]), {"traces": path}, memory
        except OSError as err:
            errors.append(f"cannot write to {out}: {err.strerror or err}; traces kept in memory")
    return S.TraceSink(truth, [memory]), {}, memory


def _reproduces_onboard(log: Any, source_name: str) -> bool:
    """True when the replay is expected to reproduce the onboard pipeline exactly: a simulated
    log (it carries /sim/config, the config the onboard stack flew) replayed on detections or
    vision, which run the simulator's own estimator (quadlog.estimation.onboard)."""
    topics = getattr(log, "topics", None) or {}
    return source_name in ("detections", "vision") and CONFIG_TOPIC in topics


def _dedupe_jump_warnings(ws: list[str], keep: int = 5) -> list[str]:
    if len(ws) <= keep:
        return ws
    return ws[:keep] + [f"... and {len(ws) - keep} more time jumps"]


def _progress_bar(total: int, source: str) -> tuple[Any, Any]:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    p = Progress(TextColumn(f"replay ({source})"), BarColumn(),
                 TextColumn("{task.completed}/{task.total} steps"), TimeRemainingColumn(),
                 transient=True, console=Console(stderr=True))
    task = p.add_task("replay", total=total)
    p.start()
    return p, lambda k: p.update(task, completed=k)


def _make_source(name: str, log: Any, cfg: Config, which: str, imu_ns: np.ndarray,
                 imu_R: np.ndarray, imu_acc: np.ndarray, grid: np.ndarray,
                 warnings: list[str], early: Any = None, streams: Any = None) -> Any:
    reads = streams if streams is not None else log  # .read(role, stamps=...)
    stale = cfg.kalman.stale_after_s
    if name == "logged":
        rs = reads.read("relative_state", stamps=which)
        return src.ZohSource("logged", _stamps(rs, which), rs.s, rs.e_v, stale)
    if name == "mocap":
        pv = reads.read("mocap_vehicle", stamps=which)
        pt = reads.read("mocap_target", stamps=which)
        ns, s, e_v = src.mocap_relative(_stamps(pv, which), pv.p, _stamps(pt, which), pt.p,
                                        MOCAP_DIFF_WINDOW_S)
        return src.ZohSource("mocap", ns, s, e_v, stale)
    # detections / vision: the onboard estimator pipeline, the simulator's own code
    from quadlog.estimation.onboard import ImuHistory, OnboardEstimator, make_pose

    imu = ImuHistory.from_arrays(imu_ns, imu_R, imu_acc,
                                 alloc=getattr(streams, "alloc", np.empty))
    flow = None
    if cfg.kalman.fuse_velocity and "relative_velocity" in log.roles:
        rv = reads.read("relative_velocity", stamps=which)
        flow = (_stamps(rv, which), rv.v)
    if name == "detections":
        tp = reads.read("tag_pose", stamps=which)
        est = OnboardEstimator.from_config(cfg, imu, keep_fixes=False)
        warnings.append("detection rate and dropouts need the images (state source vision)")
        return src.OnboardSource(name, est, src.tag_pose_frames(_stamps(tp, which), tp.p), flow,
                                 tag_poses=True)
    from quadlog.vision import estimate_pose

    if early is not None:
        pipe, camera = early, early.camera
    else:
        camera = log.camera_model(cfg.camera)
        frames = _encoded_frames(log, cfg, which)
        if frames is None:
            frames = log.iter_images(stamps=which)
        pipe = src.DetectionPipeline(frames, cfg.vision, camera, workers=0, poses=True)
    # the target's pose comes solved from the detection workers (the estimator's own choice
    # and make_pose(estimate_pose), bit-identical), so the control loop's process does not
    # spend its time on it; any other detection is solved here by the same function
    est = OnboardEstimator.from_config(
        cfg, imu, pose=pipe.pose_callable(make_pose(estimate_pose, camera, cfg.vision)),
        keep_fixes=False)
    source = src.OnboardSource(name, est, iter(pipe), flow, closer=pipe.close)
    source.warnings = pipe.warnings  # the pipeline's warnings surface through the source
    return source


@dataclass
class _EncodedFrame:
    stamp_ns: int
    log_ns: int
    gray: bytes  # JPEG/PNG bytes: the detection workers decode them


def _encoded_frames(log: Any, cfg: Config, which: str) -> Any:
    """CompressedImage frames as their encoded bytes, so that the detection workers decode them
    instead of the replaying process (it has the control loop to run). None when the log's
    images are raw, or when a clock offset applies to them (the reader's iter_images handles
    that case)."""
    roles = log.roles
    if "image" in roles or "image_compressed" not in roles or cfg.topics.clock_offsets_s:
        return None
    if not hasattr(log, "iter_messages"):
        return None
    topic = roles["image_compressed"]

    def gen() -> Any:
        for t, m in log.iter_messages(topic):
            st = m.header.stamp
            hdr = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
            data = m.data.tobytes() if hasattr(m.data, "tobytes") else bytes(m.data)
            yield _EncodedFrame(hdr if which == "header" else int(t), int(t), data)

    return gen()


def _col3(tr: pd.DataFrame, name: str) -> np.ndarray | None:
    cols = [f"{name}_{a}" for a in "xyz"]
    if not all(c in tr for c in cols):
        return None
    return tr[cols].to_numpy(dtype=float)


def _summarise(tr: pd.DataFrame, log: Any, log_path: Path, cfg: Config, source_name: str,
               source: Any, has_cmd: bool, rate_used: float | None, eta_src: str | None,
               skipped: collections.Counter, warnings: list[str]) -> Summary:
    from quadlog import __version__
    from quadlog import metrics as M

    n = len(tr)
    t = tr["t_s"].to_numpy(dtype=float) if n else np.zeros(0)
    rc = cfg.replay

    def section(name: str, fn: Any, null: dict[str, Any]) -> dict[str, Any]:
        try:
            return fn()
        except Exception as err:  # noqa: BLE001 - one bad figure must not lose the rest
            warnings.append(f"{name} figures could not be computed: {type(err).__name__}: {err}")
            return null
        finally:
            trim_heap()  # a section's temporaries, and the pages of the columns it read

    # commands
    null_cmd = {"present": has_cmd, "n_compared": 0,
                "thrust": dict.fromkeys(("rmse_N", "max_abs_N", "bias_N", "corr", "lag_s",
                                         "first_divergence_s", "rel_rmse")),
                "torque": {k: [None] * 3 for k in ("rmse_Nm", "max_abs_Nm", "bias_Nm", "corr",
                                                   "lag_s", "first_divergence_s", "rel_rmse")}}

    def commands() -> dict[str, Any]:
        if not has_cmd or not n:
            return null_cmd
        d = M.compare_commands(t, tr["f_log"].to_numpy(float), _col3(tr, "tau_log"),
                               tr["f"].to_numpy(float), _col3(tr, "tau"),
                               thrust_tol_N=rc.thrust_tol_N, torque_tol_Nm=rc.torque_tol_Nm,
                               max_lag_s=rc.max_lag_s)
        return {"present": True, **d}

    null_safety = {k: None for k in ("min_clearance_m", "min_clearance_time_s",
                                     "min_clearance_true_m", "time_below_gamma_s",
                                     "fraction_below_gamma", "time_below_gamma_true_s",
                                     "cbf_active_fraction", "correction_max", "correction_mean",
                                     "qp_slack_min", "qp_iter_max")}
    null_safety.update(violations=[], qp_status_counts={})

    def safety() -> dict[str, Any]:
        if not n:
            return null_safety
        st = tr["s_true_z"].to_numpy(float) if "s_true_z" in tr else None
        d = M.safety_summary(t, tr["s_z"].to_numpy(float), cfg.controller.gamma, st)
        d.update(M.cbf_activity(tr["cbf_active"].to_numpy(bool), _col3(tr, "U"),
                                _col3(tr, "U_c"), tr["qp_slack"].to_numpy(float),
                                tr["qp_status"].astype(str).tolist(),
                                tr["qp_iter"].to_numpy(float)))
        if not cfg.controller.cbf:
            warnings.append("the CBF is off in this config: cbf_active_fraction is 0 by design")
        return d

    null_obs = M.observer_summary(np.zeros(0), np.zeros((0, 3)), None, np.zeros(0), np.zeros(0),
                                  None)

    def observer() -> dict[str, Any]:
        if not n:
            return null_obs
        eta = _col3(tr, "eta_f_true") if eta_src else None
        return M.observer_summary(t, _col3(tr, "eta_hat"), eta, tr["M_b"].to_numpy(float),
                                  tr["M_b_tight"].to_numpy(float), eta_src)

    null_trk = {k: None for k in ("position_rmse_m", "position_max_m", "position_true_rmse_m",
                                  "attitude_rmse_rad", "attitude_max_rad", "omega_rmse_rad_s",
                                  "settling_time_s", "settling_reference", "settling_s_d_m",
                                  "vision_rmse_m", "detection_rate",
                                  "dropouts", "longest_dropout_s")}

    def tracking() -> dict[str, Any]:
        if not n:
            return null_trk
        s_true = _col3(tr, "s_true")
        have_true = s_true is not None and np.isfinite(s_true).any()
        e_p_true = (s_true - cfg.controller.s_d_array) if have_true else None
        from quadlog.metrics.tracking import feasible_reference

        # with the CBF on and |s_d_z| < gamma, settle against the reachable reference
        sd_f, clamped = feasible_reference(cfg.controller.s_d_array, cfg.controller.gamma,
                                           bool(cfg.controller.cbf))
        d = M.tracking_summary(t, _col3(tr, "e_p"), _col3(tr, "e_R"), _col3(tr, "e_Omega"),
                               settle_band_m=rc.settle_band_m, e_p_true=e_p_true,
                               s_est=_col3(tr, "s") if have_true else None,
                               s_true=s_true if have_true else None,
                               s=_col3(tr, "s") if clamped else None,
                               s_d_settle=sd_f if clamped else None)
        if source_name == "vision" and source.frame_stamps_ns:
            ft = (np.asarray(source.frame_stamps_ns, dtype=np.int64) - int(tr["stamp_ns"].iloc[0]))
            d.update(M.detection_stats(ft * 1e-9, np.asarray(source.frame_n_tags)))
        else:
            d.update(detection_rate=None, dropouts=None, longest_dropout_s=None)
        return d

    cmd_d = section("command", commands, null_cmd)
    saf_d = section("safety", safety, null_safety)
    obs_d = section("observer", observer, null_obs)
    trk_d = section("tracking", tracking, null_trk)
    body = {"commands": cmd_d, "safety": saf_d, "observer": obs_d, "tracking": trk_d,
            "state_source": source_name}
    if has_cmd and source_name != "logged" and not _reproduces_onboard(log, source_name):
        warnings.append(
            f"open-loop replay on {source_name} inputs: the replayed controller's integrators "
            "(RISE V_T (36), the differentiator (28)) integrate the difference between its "
            "attitude reference and the onboard one, so command differences grow with time; "
            "--state-source logged is the exact check of the controller")
    ver = section("verdict", lambda: M.verdicts(body, gamma=cfg.controller.gamma,
                                                thrust_tol_N=rc.thrust_tol_N,
                                                torque_tol_Nm=rc.torque_tol_Nm,
                                                settle_band_m=rc.settle_band_m), {})
    dur = float(t[-1] - t[0]) if n > 1 else 0.0
    rate = (n - 1) / dur if dur > 0 else rate_used
    logd = {"path": str(log_path), "name": _log_name(log_path),
            "format": getattr(log, "format", None),
            "duration_s": getattr(log, "duration_s", None), "size_bytes": _log_size(log_path)}
    return Summary(
        log=logd, config=to_dict(cfg), config_hash=config_hash(cfg), state_source=source_name,
        n_steps=n, rate_hz=rate, commands=cmd_d, safety=saf_d, observer=obs_d, tracking=trk_d,
        verdicts=ver, skipped=_skipped_dict(skipped),
        warnings=list(dict.fromkeys(warnings)), quadlog_version=__version__,
        created_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))


def _skipped_dict(skipped: collections.Counter) -> dict[str, int]:
    """What was dropped and why: nan_steps, time_jumps and out_of_order always present (the
    latter the sum of the per-stream counts), other causes when they occurred."""
    d = {k: int(v) for k, v in sorted(skipped.items()) if v}
    d["out_of_order"] = sum(v for k, v in d.items() if k.endswith("_out_of_order"))
    for k in ("nan_steps", "time_jumps"):
        d.setdefault(k, 0)
    return dict(sorted(d.items()))


#: rows handed to the overlay writer at a time
OVERLAY_BLOCK_ROWS = 4096


def _write_outputs(result: ReplayResult, out: Path, report: bool, overlay: bool,
                   traces: pd.DataFrame) -> None:
    """What the loop did not write (traces.parquet when the traces stayed in memory), then
    replay.mcap, report.html and summary.json; failures become warnings. ``traces``: the
    sink's columns as a DataFrame (file-backed in ``quadlog replay``: what a block of rows or
    a report panel reads is resident, and released after it)."""
    result.out_dir = out
    warnings = result.summary.warnings
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        warnings.append(f"cannot create {out}: {err.strerror or err}")
    if "traces" not in result.files:
        p = out / "traces.parquet"
        try:
            traces.to_parquet(p, engine="pyarrow", index=False)
            result.files["traces"] = p
        except Exception as err:  # noqa: BLE001
            warnings.append(f"traces.parquet not written: {type(err).__name__}: {err}")
    if overlay and len(traces):
        # after the loop, not during it: the loop shares the cores with the detection workers
        p = out / "replay.mcap"
        try:
            from quadlog.bagio.overlay import OverlayWriter

            log_ns = traces["log_ns"].to_numpy(dtype=np.int64) if "log_ns" in traces else None
            with OverlayWriter(p) as w:
                # a block of rows at a time (the overlay is the same for any blocks)
                for i in range(0, len(traces), OVERLAY_BLOCK_ROWS):
                    w.add(traces.iloc[i:i + OVERLAY_BLOCK_ROWS],
                          None if log_ns is None else log_ns[i:i + OVERLAY_BLOCK_ROWS])
                    trim_heap()
            result.files["overlay"] = p
        except Exception as err:  # noqa: BLE001
            warnings.append(f"replay.mcap not written: {type(err).__name__}: {err}")
    summary = result.summary.to_dict()
    if report:
        try:
            from quadlog.report import write_report

            result.files["report"] = Path(write_report(out, summary, traces))
        except Exception as err:  # noqa: BLE001
            warnings.append(f"report.html not written: {type(err).__name__}: {err}")
            summary = result.summary.to_dict()
    p = out / "summary.json"
    try:
        p.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        result.files["summary"] = p
    except OSError as err:
        raise UsageError(f"cannot write the summary: {err.strerror or err}", path=p) from None
