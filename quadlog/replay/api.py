"""``replay()``: the library entry behind ``quadlog replay``.

    from quadlog.replay import replay
    r = replay("flight.mcap", state_source="logged")
    r.traces            # pandas DataFrame, one row per controller step (docs/INTERFACES.md)
    r.summary.to_dict() # summary.json (schema "quadlog.summary/4")

With ``out_dir`` it writes summary.json, traces.parquet, replay.mcap (overlay) and report.html
there; ``out_dir=None`` writes nothing. Whatever fails after the loop (a metric, the overlay,
the report) becomes a warning in the summary: partial results are always written.

The replay's parts, each in its own module:

- :mod:`quadlog.replay.configs`: which config runs (the user's, the log's /sim/config, defaults);
- :mod:`quadlog.replay.inputs`: the state source, the streams read in one pass, the step grid;
- :mod:`quadlog.replay.loop`: the loop over the steps (:func:`run_loop`);
- :mod:`quadlog.replay.summary`: summary.json's figures from the traces;
- :mod:`quadlog.replay.outputs`: the trace sink, replay.mcap, report.html, summary.json;
- :mod:`quadlog.replay.results`: :class:`Summary` and :class:`ReplayResult`.

This module ties them together.
"""

from __future__ import annotations

import collections
import warnings as _warnings
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap
from quadlog._spill import Spill
from quadlog.config import Config
from quadlog.errors import DataLoss, MissingTopicError, UsageError, lost_to_damage
from quadlog.replay.configs import (  # noqa: F401 - re-exported
    CONFIG_TOPIC,
    _config_diff,
    _embedded_config,
    _resolve_config,
    flown_estimator,
    resolve_config,
)
from quadlog.replay.inputs import (  # noqa: F401 - re-exported
    DEFAULT_RATE_HZ,
    VISION_WINDOW,
    _early_pipeline,
    _encoded_frames,
    _EncodedFrame,
    _make_source,
    _setup,
    _stream_roles,
    _Streams,
    available_sources,
    choose_source,
    fixed_target,
)
from quadlog.replay.loop import run_loop
from quadlog.replay.outputs import OVERLAY_BLOCK_ROWS, _make_sink, _write_outputs  # noqa: F401
from quadlog.replay.progress import Phases
from quadlog.replay.results import SCHEMA, ReplayResult, Summary, _jsonable  # noqa: F401
from quadlog.replay.summary import (  # noqa: F401 - re-exported
    _col3,
    _dedupe_jump_warnings,
    _log_size,
    _reproduces_onboard,
    _skipped_dict,
    _summarise,
)
from quadlog.replay.truth import Truth

# ---------------------------------------------------------------------------------------------
# the replay


class ReplayWarning(UserWarning):
    """A warning of the replay's summary, also emitted through :mod:`warnings`."""



def replay(log_path: str | Path, config: Any = None,
           state_source: str = "auto", out_dir: str | Path | None = None,
           profile: str = "auto", rate_hz: float | None = None, progress: bool = False,
           *, report: bool = True, overlay: bool = True, observer_input: str = "auto",
           stack_factory: Any = None, log: Any = None, recover: bool = False,
           adjust: Callable[[Config], Config] | None = None,
           resync_s: float | None = None, from_: str | float | None = None,
           to: str | float | None = None, whole_log: bool = False,
           config_base: str = "flown") -> ReplayResult:
    """Replay a log through the ControllerStack and compute the summary figures.

    Args:
        log_path: the log (MCAP, ROS1 .bag, rosbag2 folder).
        config: overlays on the base config: a TOML path, a dict of sections, or a list of
            those, each changing only the keys it names (quadlog.config_overlay); None: the
            base alone. A :class:`Config` is a whole config, used as it is.
        config_base: "flown": the config the flight ran when the log carries it
            (/sim/config, written by ``quadlog simulate``), else the defaults (said in one
            line); "defaults": the defaults.
        state_source: "auto" | "vision" | "detections" | "logged" | "mocap" ("auto": the
            config's [replay] state_source, then the estimator the flight ran
            (/sim/estimator: noisy_truth -> logged, vision -> vision), then vision when
            images exist, else logged, detections, mocap).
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
        adjust: applied to the config wherever it comes from (the user's, the log's
            /sim/config, the defaults): the CLI's --topic / --camera-info
            (quadlog.cli.options.apply_flags), so a flag keeps a simulated log's own config.
        resync_s: every this many seconds set the replayed stack's internal states (z, x1-x3,
            V_T) to the onboard controller's, from the log's /sim/controller/state (a k-step-
            ahead comparison of long inexact replays; UsageError when the log has none).
        from_, to, whole_log: the analysis window (quadlog.replay.phases.flight_window):
            by default the airborne time (takeoff to landing); ``from_`` / ``to`` seconds from
            the log start or an event name (takeoff, landing, arm, disarm, the log's modes);
            ``whole_log`` the whole log. The stack runs over every step (so that commands
            keep matching); the figures and verdicts are judged on the window
            (summary.window, traces' ``t_log_s``).

    Raises:
        MissingTopicError: the requested state source, or the IMU, is not in the log (exit 2).
        LogReadError: the log cannot be read (exit 2).
    """
    from quadlog._blas import single_threaded

    # the summary's numpy / scipy calls on columns of the flight's length: one BLAS thread
    # (quadlog._blas: a thread pool made a 60 s replay 2.7x slower on a loaded 2-core machine)
    with single_threaded():
        return _replay(log_path, config, state_source, out_dir, profile, rate_hz, progress,
                       report=report, overlay=overlay, observer_input=observer_input,
                       stack_factory=stack_factory, log=log, recover=recover, adjust=adjust,
                       resync_s=resync_s, from_=from_, to=to, whole_log=whole_log,
                       config_base=config_base)


def _replay(log_path: str | Path, config: Any, state_source: str, out_dir: str | Path | None,
            profile: str, rate_hz: float | None, progress: bool, *, report: bool,
            overlay: bool, observer_input: str, stack_factory: Any, log: Any, recover: bool,
            adjust: Callable[[Config], Config] | None, resync_s: float | None,
            from_: str | float | None, to: str | float | None, whole_log: bool,
            config_base: str) -> ReplayResult:
    from quadlog.config_overlay import as_overlays, check_base

    check_base(config_base)
    if not isinstance(config, Config):
        try:
            as_overlays(config)
        except UsageError:
            raise UsageError(f"replay(config=...) takes a Config, a TOML path, a dict of "
                             f"sections or a list of those, got {type(config).__name__}"
                             ) from None
    cfg = _resolve_config(config)
    if adjust is not None:
        cfg = adjust(cfg)
    log_path = Path(log_path)
    own_log = log is None
    if own_log:
        from quadlog.bagio import open_log

        log = open_log(str(log_path), profile=profile, topics=cfg.topics, recover=recover,
                       origins=cfg.user_set("topics"), vehicle=cfg.vehicle)
    try:
        sources: dict[str, Any] = {}
        cfg, notes = resolve_config(log, log_path, config, config_base=config_base,
                                    sources=sources)
        if adjust is not None:
            cfg = adjust(cfg)
        result = _replay_open(log, log_path, cfg, state_source, out_dir, rate_hz, progress,
                              report, overlay, stack_factory, observer_input, notes,
                              resync_s=resync_s, sources=sources,
                              window_spec=(from_, to, whole_log))
        # a notebook user sees them too (the CLI prints them from the summary and filters these)
        for w in result.summary.warnings:
            _warnings.warn(w, ReplayWarning, stacklevel=3)
        return result
    finally:
        if own_log:
            log.close()


def _replay_open(log: Any, log_path: Path, cfg: Config, state_source: str,
                 out_dir: str | Path | None, rate_hz: float | None, progress: bool,
                 report: bool, overlay: bool, stack_factory: Any,
                 observer_input: str = "auto", notes: list[str] | None = None, *,
                 resync_s: float | None = None,
                 sources: dict[str, Any] | None = None,
                 window_spec: tuple[Any, Any, bool] = (None, None, False)) -> ReplayResult:
    warnings: list[str] = list(getattr(log, "warnings", []) or []) + list(notes or [])
    skipped: collections.Counter = collections.Counter()
    roles = dict(log.roles)
    which = cfg.replay.stamps
    resync = _read_resync(log, log_path, resync_s) if resync_s is not None else None
    requested = state_source if state_source not in ("auto", "", None) else cfg.replay.state_source
    try:
        source_name = choose_source(requested, roles, str(log_path), fixed_target(cfg),
                                    flown=flown_estimator(log)[0] if requested in ("auto", "")
                                    else None)
    except MissingTopicError as err:  # a damaged log read in part: what is missing may be lost
        raise MissingTopicError(lost_to_damage(err.detail, warnings), path=err.path) from None
    note = getattr(log, "command_note", "")
    if note and note not in warnings:
        warnings.append(note)  # normalised commands: their scale rests on [vehicle]

    # vision: the detection workers start, and are handed the first frames, before the other
    # streams are read, so that detection overlaps the replay's setup (detection is the floor)
    early = _early_pipeline(log, cfg, which) if source_name == "vision" else None
    # with an output folder, the input streams live in files there (quadlog._spill): the loop
    # walks them in time order, and only the pages of its current block stay in memory
    if out_dir is not None:
        from quadlog.replay.outputs import clear_previous

        # a previous run's files go first (its summary.json before the rest): a folder killed
        # in this run never shows the old summary beside new files (README "promises")
        try:
            clear_previous(Path(out_dir))
        except OSError as err:
            raise UsageError(f"cannot clear the previous run's outputs: {err.strerror or err}",
                             path=out_dir) from None
    spill = Spill(Path(out_dir)) if out_dir is not None else None
    phases = Phases(progress)  # a line per phase on stderr (reading, detection, loop, outputs)
    try:
        with phases.phase("reading the log"):
            streams = _Streams(log, which, *_stream_roles(source_name, roles, cfg), spill=spill)
            from quadlog.replay.phases import flight_window

            # before _setup, which frees the command stream the motion rule may need
            ph, win = flight_window(log, cfg, *window_spec, streams=streams)
            phases_win = (ph, win, _stream_coverage(streams, log, source_name, win),
                          _setpoints(log, streams, win, cfg))
            clock = _clock(log, streams, roles, cfg, win, which, warnings)
            parts = _setup(log, log_path, cfg, which, source_name, roles, rate_hz, warnings,
                           skipped, stack_factory, early, streams,
                           report=bool(report and out_dir is not None))
    except BaseException:
        phases.stop()
        if early is not None:
            early.close()
        if spill is not None:
            spill.discard_dir()
        raise
    for role, n in sorted((getattr(log, "backwards_dropped", None) or {}).items()):
        skipped[f"{role}_out_of_order"] += int(n)  # dropped by the reader (stamps backwards)
    # handed over in a list that the callee empties: the inputs are freed once the loop ran
    inputs = list(parts)
    del parts
    try:
        return _run_and_summarise(streams, log_path, cfg, which, source_name, roles, warnings,
                                  skipped, out_dir, report, overlay, observer_input, inputs,
                                  progress, spill, phases=phases, resync=resync,
                                  sources=sources, flight=phases_win, clock=clock)
    finally:
        phases.stop()


def _clock(log: Any, streams: _Streams, roles: dict[str, str], cfg: Config, win: Any,
           which: str, warnings: list[str]) -> tuple[dict[str, Any], float]:
    """summary.json's ``mocap_clock`` and the offset removed from the mocap truth's stamps
    (quadlog.replay.clock); a fit that cannot be made loses the fit, not the replay."""
    from quadlog.replay.clock import not_fitted, replay_clock

    try:
        return replay_clock(log, streams, roles, cfg, win, which)
    except Exception as err:  # noqa: BLE001 - the replay's figures do not need the fit
        why = f"{type(err).__name__}: {err}"
        warnings.append(f"mocap clock not fitted: {why}")
        return not_fitted(why), 0.0
    finally:
        # the fit's temporaries and the stream pages it touched, before the setup reads more
        trim_heap()


#: the onboard controller's internal states, recorded by ``quadlog simulate``
CONTROLLER_STATE_TOPIC = "/sim/controller/state"


def _read_resync(log: Any, log_path: Path, period_s: float) -> Any:
    """The onboard states for ``--resync``; UsageError (exit 2) when the log has none."""
    from quadlog.replay.loop import Resync

    if not (period_s > 0):
        raise UsageError(f"--resync must be a positive period in seconds, got {period_s!r}")
    topics = getattr(log, "topics", None) or {}
    if CONTROLLER_STATE_TOPIC not in topics:
        raise UsageError(
            f"--resync needs the onboard controller's internal states (z, x1-x3, V_T) on "
            f"{CONTROLLER_STATE_TOPIC} (LOG_FORMAT: optional topics; `quadlog simulate` "
            "writes them); this log has none, and resetting by the initial rule would replay "
            "the start transient each time", path=str(log_path))
    ns, vals = [], []
    for _t, m in log.iter_messages(CONTROLLER_STATE_TOPIC):
        st = m.header.stamp
        ns.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
        vals.append(np.asarray(m.data, dtype=np.float64).reshape(33))
    order = np.argsort(np.asarray(ns, dtype=np.int64), kind="stable")
    return Resync(period_s, np.asarray(ns, dtype=np.int64)[order],
                  np.asarray(vals).reshape(-1, 33)[order])


def _run_and_summarise(streams: _Streams, log_path: Path, cfg: Config, which: str,
                       source_name: str,
                       roles: dict[str, str], warnings: list[str], skipped: collections.Counter,
                       out_dir: str | Path | None, report: bool, overlay: bool,
                       observer_input: str, inputs: list[Any], progress: bool,
                       spill: Any = None, phases: Phases | None = None, *,
                       resync: Any = None,
                       sources: dict[str, Any] | None = None,
                       flight: tuple[Any, Any, Any, Any] | None = None,
                       clock: tuple[dict[str, Any], float] | None = None) -> ReplayResult:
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
            est, where = flown_estimator(log)
            if onboard_repro:
                why = (f"the flight's controller was fed the vision estimator ({where}): the "
                       f"replayed {source_name} pipeline is the onboard one, so its U_c is the "
                       "onboard U_c, which drove the onboard observer")
            elif est is not None:
                why = (f"the flight's controller was fed the {est} estimator ({where}), not "
                       f"this replay's {source_name} estimate, so the replayed U_c is not the "
                       "one that drove the onboard observer")
            else:
                why = (f"which estimator the flight's controller was fed is unknown ({where}): "
                       f"the replayed {source_name} estimate is not assumed to be the onboard "
                       "one")
            warnings.append(f"observer_input auto -> {obs_in}: {why} (auto rule: 'replayed' "
                            "for the logged source, logs without commands and logs flown on "
                            "the vision estimator replayed on detections/vision; 'logged' "
                            "otherwise; pass observer_input to choose)")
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
                      f_log is not None, mocap_offset_s=clock[1] if clock else 0.0)
    except Exception as err:  # noqa: BLE001 - the truth figures are lost, not the replay
        truth = None
        fig_errors.append(f"truth columns could not be computed: {type(err).__name__}: {err}")
    # Truth keeps the arrays it uses (positions, velocities, eta_f), not the streams' others
    streams.release("truth_vehicle", "truth_target", "truth_eta_f", "mocap_vehicle",
                    "mocap_target")
    out = Path(out_dir) if out_dir is not None else None
    sink, files, memory = _make_sink(truth, out, len(grid), fig_errors, spill)
    if getattr(log, "start_ns", None) is not None:
        sink.log_start_ns = int(log.start_ns)
    sink.side_columns = getattr(source, "health_columns", None)  # the Kalman filter's health
    ph = phases if phases is not None else Phases(progress)
    loop_name = f"control loop ({source_name})"
    n_frames = _n_frames(log, roles) if source_name == "vision" else None
    n_grid = len(grid)

    def on_progress(k: int) -> None:
        ph.update(loop_name, k, n_grid)
        if n_frames:  # frames detected and handed to the estimator so far
            ph.update("detection (frames)", len(getattr(source, "frame_stamps_ns", ())),
                      n_frames)

    try:
        res = run_loop(grid, imu_ns, imu_R, imu_w, source, stack, max_dt_s=cfg.replay.max_dt_s,
                       default_dt_s=default_dt, grid_log_ns=grid_log, f_log=f_log,
                       tau_log=tau_log, progress=on_progress if progress else None,
                       observer_drive=drive, sink=sink,
                       on_block=spill.release if spill is not None else None, resync=resync)
    finally:
        ph.done("detection (frames)")
        ph.done(loop_name)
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
    traces_errors = list(sink.write_errors)
    if traces_errors:
        files.pop("traces", None)  # the steps are kept in memory: written after the loop
        warnings.append(f"{traces_errors[0]}: the computed steps were kept in memory")
    # the reader may have added warnings while the replay read (camera_info fallback, frames
    # that could not be decoded): take them over
    warnings.extend(w for w in list(getattr(log, "warnings", []) or []) if w not in warnings)
    skipped.update(res.skipped)
    skipped["source_out_of_order"] += int(getattr(source, "out_of_order", 0))
    warnings.extend(getattr(source, "warnings", []))
    pipe = getattr(source, "pipeline", None)
    if pipe is not None and pipe.bad_frames:
        skipped["bad_frames"] += sum(pipe.bad_frames.values())
        warnings.extend(pipe.bad_frame_notes())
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
    truth_mode = truth.mode if truth is not None else None
    sink.truth = truth = None
    n_grid = len(grid)
    n_grid_win = None  # the grid's steps inside the analysis window
    win0 = flight[1] if flight is not None else None
    if win0 is not None and win0.flying and getattr(log, "start_ns", None) is not None:
        gl = np.asarray(grid_log if grid_log is not None else grid, dtype=np.int64)
        n_grid_win = int(win0.mask((gl - int(log.start_ns)) * 1e-9).sum())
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
    judged, window = _judged(traces, flight, warnings)
    summary = _summarise(judged, log, log_path, cfg, source_name, source, has_cmd,
                         rate_used, eta_src, skipped, warnings + fig_errors, full=traces,
                         truth_mode=truth_mode)
    n_judged = len(judged) if window is not None and window.flying else sink.n_rows
    del judged
    if flight is not None:
        summary.phases = flight[0].to_dict()
    if window is not None:
        summary.window = window.to_dict()
    summary.observer["observer_input"] = obs_in
    if clock is not None:
        mode = truth_mode
        summary.mocap_clock = {**clock[0], "applied_to": (
            "the mocap truth" if mode == "mocap" and clock[1] else
            "nothing: the truth columns are the simulator's truth, not mocap"
            if mode == "truth" else "nothing")}
    if resync is not None:
        summary.commands["resync"] = {"period_s": resync.period_s, "n": resync.n}
        summary.warnings.append(
            f"--resync {resync.period_s:g}: the replayed stack's z, x1-x3, V_T were set to the "
            f"onboard ones {resync.n} times; the command figures are k-step-ahead errors "
            f"(at most {resync.period_s:g} s from onboard states), not an open-loop replay; "
            "closed-loop questions belong to `quadlog whatif`")
    if sources is not None:
        from quadlog.config_overlay import key_sources

        summary.config_base = sources.get("base")
        summary.config_sources = key_sources(cfg)
        if sources.get("log_ignored"):
            summary.config_log_ignored = list(sources["log_ignored"])
    _mark_coverage(summary, n_judged, n_grid_win if n_grid_win is not None else n_grid,
                   res.error, cfg.replay.partial_share)
    if flight is not None and summary.commands.get("controller"):
        _judge_on_setpoints(summary, flight[3], cfg)
    if window is not None and window.flying and flight is not None and flight[2]:
        _mark_stream_coverage(summary, flight[2], cfg.replay.partial_share)
    if window is not None and not window.flying:
        from quadlog.metrics.verdicts import not_flying

        summary.verdicts = not_flying(summary.verdicts, window.rule)
    # in memory: the frame; on disk: read from traces.parquet on first use (None: empty)
    result = ReplayResult(summary=summary,
                          traces=traces if out is None or traces_file is None else None,
                          traces_file=traces_file)
    result.files.update(files)
    result.stopped = res.error if not res.interrupted else None
    if out is not None:
        if report and sink.n_rows:
            with ph.phase("camera frames at key moments"):
                _key_frames(streams, log, traces, result, cfg, which)
        _write_outputs(result, out, report, overlay, traces, traces_errors,
                       streams.report_extras, phases=ph)
    if res.interrupted:
        raise KeyboardInterrupt
    return result


#: the stream of the estimate each state source reads (detections and vision: their gaps are
#: the detector's dropouts, said by tracking.dropouts, not lost data)
_ESTIMATE_ROLE = {"logged": "relative_state", "mocap": "mocap_vehicle"}


def _stream_coverage(streams: _Streams, log: Any, source_name: str, window: Any
                     ) -> dict[str, Any]:
    """{stream: quadlog.metrics.coverage.stream_coverage} of the commands, the IMU, the
    estimate and the truth over the analysis window (log time from the log start)."""
    from quadlog.metrics.coverage import stream_coverage

    start = getattr(log, "start_ns", None)
    if start is None or window is None or not window.flying:
        return {}
    got = getattr(streams, "_got", {}) or {}
    roles = getattr(log, "roles", {}) or {}
    which = {"commands": "command", "imu": "imu",
             "estimate": _ESTIMATE_ROLE.get(source_name, ""),
             "truth": "truth_vehicle" if "truth_vehicle" in got else
             ("mocap_vehicle" if "mocap_target" in got else "")}
    out: dict[str, Any] = {}
    for name, role in which.items():
        st = got.get(role) if role else None
        if st is None or not hasattr(st, "log_ns"):
            continue
        t = (np.asarray(st.log_ns, dtype=np.int64) - int(start)) * 1e-9
        out[name] = stream_coverage(t, window.start_s, window.end_s, name,
                                    roles.get(role, ""))
    return out


def _setpoints(log: Any, streams: _Streams, window: Any, cfg: Config) -> dict[str, Any] | None:
    """Tracking against the log's own setpoints (quadlog.replay.setpoints) when another
    controller flew the log; None otherwise."""
    from quadlog.replay.setpoints import setpoint_tracking
    from quadlog.replay.summary import other_controller

    if other_controller(log) is None:
        return None
    try:
        return setpoint_tracking(log, window, cfg.replay.settle_band_m, streams)
    except Exception as err:  # noqa: BLE001 - the verdict says why it is n/a
        return {"reference": None, "reason": f"{type(err).__name__}: {err}"}


def _judge_on_setpoints(summary: Summary, sp: dict[str, Any] | None, cfg: Config) -> None:
    """tracking_converged of another controller's flight: against the log's own setpoints
    (quadlog.metrics.verdicts.setpoint_tracking_verdict), the figures in tracking.setpoints."""
    from quadlog.metrics.verdicts import overall_of, setpoint_tracking_verdict

    summary.tracking["setpoints"] = sp
    if not summary.verdicts or "tracking_converged" not in summary.verdicts:
        return
    v = dict(summary.verdicts)
    v["tracking_converged"] = setpoint_tracking_verdict(sp, cfg.replay.settle_band_m,
                                                        str(summary.commands["controller"]))
    v["overall"] = overall_of(v)
    summary.verdicts = v


def _mark_stream_coverage(summary: Summary, cov: dict[str, Any], min_share: float) -> None:
    """The verdicts whose streams cover less than ``min_share`` of the window become partial
    (quadlog.metrics.coverage.apply_stream_coverage); coverage gets ``streams``,
    ``window_share`` and ``partial`` (the reason, or None)."""
    from quadlog.metrics.coverage import apply_stream_coverage

    truth_used = {"safety": summary.safety.get("min_clearance_true_m") is not None,
                  "observer_bound": summary.observer.get("eta_f_source") is not None}
    # tracking judged on the log's own setpoints needs the vehicle's pose, not the commands
    sp = (summary.tracking or {}).get("setpoints") or {}
    needs = {"tracking_converged": ("estimate",)} if sp.get("rmse_m") is not None else None
    summary.verdicts, reasons = apply_stream_coverage(summary.verdicts, cov, min_share,
                                                      truth_used, needs)
    share = min((float(c["share"]) for c in cov.values()), default=1.0)
    summary.coverage = dict(summary.coverage or {}, streams=cov, window_share=share,
                            partial="; ".join(reasons) or None)
    if reasons:  # (streams that end early: a loss of data, said even by replay -q)
        summary.warnings.append(DataLoss(
            f"partial: {'; '.join(reasons)}: the streams these verdicts need cover less than "
            f"[replay] partial_share {100 * min_share:.0f} % of the window, so none of them "
            "passes (coverage.streams)"))


def _judged(traces: pd.DataFrame, flight: tuple[Any, ...] | None, warnings: list[str]
            ) -> tuple[pd.DataFrame, Any]:
    """The trace rows inside the analysis window (all of them when it covers every step or
    the log is not flying), and the window (None without phases or ``t_log_s``)."""
    if flight is None or "t_log_s" not in traces or not len(traces):
        return traces, None
    window = flight[1]
    if not window.flying:
        warnings.append(f"{window.rule}: the figures cover the whole log and no verdict is "
                        "judged")
        return traces, window
    m = window.mask(traces["t_log_s"].to_numpy(dtype=float))
    if m.all():
        return traces, window
    if not m.any():
        warnings.append(f"no replayed step lies inside the window {window.start_s:.2f}-"
                        f"{window.end_s:.2f} s ({window.rule}): the figures are empty")
    else:
        warnings.append(f"figures and verdicts judged on {int(m.sum())} of {len(m)} steps, "
                        f"{window.start_s:.2f}-{window.end_s:.2f} s from the log start "
                        f"({window.rule}); the controller ran over every step")
    return traces[m].reset_index(drop=True), window


def _mark_coverage(summary: Summary, n_steps: int, n_grid: int, stopped: str | None,
                   min_share: float) -> None:
    """Record how much of the flight the figures cover, and make the verdicts computed on
    less than ``min_share`` of it partial (quadlog.metrics.verdicts.apply_partial)."""
    from quadlog.metrics.verdicts import apply_partial

    share = n_steps / n_grid if n_grid else 0.0
    summary.coverage = {"steps": int(n_steps), "grid_steps": int(n_grid), "share": share,
                        "stopped": stopped}
    if summary.verdicts and share < min_share:
        summary.verdicts = apply_partial(summary.verdicts, share, min_share)
        summary.warnings.append(
            f"the figures cover {100 * share:.0f} % of the flight's steps ({n_steps} of "
            f"{n_grid}), less than [replay] partial_share {100 * min_share:.0f} %: no verdict "
            "passes on them (partial)")
def _n_frames(log: Any, roles: dict[str, str]) -> int | None:
    """Camera frames in the log (the detection phase's total), None when unknown."""
    topic = roles.get("image") or roles.get("image_compressed")
    info = getattr(log, "topics", {}).get(topic) if topic else None
    n = getattr(info, "count", None)
    return int(n) if isinstance(n, int) and n > 0 else None


def _key_frames(streams: _Streams, log: Any, traces: pd.DataFrame, result: ReplayResult,
                cfg: Config, which: str) -> None:
    """Frames at the minimum clearance and the worst vision error, for report.html."""
    try:
        from quadlog.report.keyframes import key_frames

        frames, why = key_frames(log, traces, result.summary.to_dict(), cfg, which)
    except Exception as err:  # noqa: BLE001 - the report's extras must not stop a replay
        frames, why = [], f"frames not extracted: {type(err).__name__}: {err}"
    streams.report_extras["frames"] = frames
    if why:
        streams.report_extras["frames_missing"] = why


def _progress_bar(total: int, source: str) -> tuple[Any, Any]:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    p = Progress(TextColumn(f"replay ({source})"), BarColumn(),
                 TextColumn("{task.completed}/{task.total} steps"), TimeRemainingColumn(),
                 transient=True, console=Console(stderr=True))
    task = p.add_task("replay", total=total)
    p.start()
    return p, lambda k: p.update(task, completed=k)
