"""``whatif()``: the library entry behind ``quadlog whatif`` (closed-loop counterfactual replay).

    from quadlog.whatif import whatif
    r = whatif("flight.mcap", candidates=["kp_up.toml"], out_dir="reports/kp_up")
    r.fidelity                 # how far the counterfactual can be trusted (baseline vs log)
    r.figures                  # pandas DataFrame: one row per run (baseline, candidates)
    r.candidates[0].traces     # the re-flown run, one row per command stamp
    r.to_dict()                # whatif.json (schema "quadlog.whatif/1")

Steps: the log's flown config (:func:`quadlog.replay.configs.resolve_config`, the one replay
and batch use; or ``baseline_config``) and the reconstruction from the log
(:mod:`quadlog.whatif.prepare`, :mod:`quadlog.whatif.reconstruct`); one re-flight per run
(:mod:`quadlog.whatif.reflight`): the baseline (the flown config) and each candidate, in
parallel processes through the shared executor (:mod:`quadlog.executor`); the baseline's
agreement with the log (the fidelity, :mod:`quadlog.whatif.fidelity`); the figures of each run
(:func:`quadlog.whatif.figures.run_figures`) and their verdicts; the files
(:mod:`quadlog.whatif.outputs`).

A candidate is a Config, a TOML file of the keys that change (applied on top of the baseline
config, validated: an unknown key is a ConfigError, exit 2), ``(name, Config)``, ``(name,
{section: {key: value}})`` (changed keys, on the baseline config) or a :class:`Candidate`;
``sweep="controller.kp=2,3,4.5"`` adds one candidate per value.
"""

from __future__ import annotations

import datetime as _dt
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog.config import Config, config_hash, to_dict
from quadlog.errors import MissingTopicError, QuadlogError, UsageError
from quadlog.whatif.columns import LazyFrame, columns_of
from quadlog.whatif.fidelity import (  # noqa: F401 - re-exported
    DEPARTURE_M,
    FIDELITY_MIN_S,
    RAW_MOCAP,
    _R_at,
    fidelity,
    recorded_positions,
)
from quadlog.whatif.prepare import (  # noqa: F401 - re-exported
    Candidate,
    LogInputs,
    _baseline,
    _reconstruct,
    _safe_name,
    _window,
    build_candidates,
    flown_controller,
    parse_sweep,
)
from quadlog.whatif.reflight import (
    ESTIMATORS,
    DivergenceRule,
    Reflight,
    ReflightInputs,
    reflight,
)

SCHEMA = "quadlog.whatif/1"
#: modules the executor's forkserver imports once for the re-flight workers
PRELOAD = ("quadlog.whatif.api", "quadlog.whatif.reflight", "quadlog.controllers.stack",
           "quadlog.whatif.loop")


# ---------------------------------------------------------------------------------------------
# the re-flight tasks (run in the executor's workers)


@dataclass(frozen=True)
class ReflightTask:
    """One re-flight: picklable (the reconstruction, not its disturbance closure, travels)."""

    task_id: str
    source: Any  # a Reconstruction or ReflightInputs
    config: Config
    estimator: str
    actuator_limits: bool
    plant_hz: float = 1000.0
    divergence: DivergenceRule = field(default_factory=DivergenceRule)

    def failed(self, reason: str, elapsed_s: float = 0.0) -> TaskOutcome:
        return TaskOutcome(self.task_id, "failed", None, reason, elapsed_s)


@dataclass
class TaskOutcome:
    task_id: str
    status: str  # "ok" (the run completed or diverged) | "failed" (it could not run)
    reflight: Reflight | None
    reason: str | None = None
    elapsed_s: float = 0.0


def as_inputs(source: Any) -> ReflightInputs:
    """ReflightInputs from a Reconstruction (quadlog.whatif.reconstruct) or as given."""
    if isinstance(source, ReflightInputs):
        return source
    return _inputs_of(source)


def _sharing_inputs(tasks: list[ReflightTask]) -> list[ReflightTask]:
    """The tasks with one ReflightInputs per reconstruction as their source: the runs flown in
    this process share it, and the re-flight keeps what it prepares from it on it
    (quadlog.whatif.reflight._prepared: a sweep's candidates prepare the inputs once)."""
    import dataclasses

    built: dict[int, tuple[Any, ReflightInputs]] = {}
    out = []
    for t in tasks:
        hit = built.get(id(t.source))
        if hit is None or hit[0] is not t.source:
            hit = built[id(t.source)] = (t.source, as_inputs(t.source))
        out.append(t if hit[1] is t.source else dataclasses.replace(t, source=hit[1]))
    return out


def _inputs_of(rec: Any) -> ReflightInputs:
    notes: list[str] = []
    return ReflightInputs(  # the disturbance as knots: the re-flight flies KnotDist on them
        stamps_ns=np.asarray(rec.stamp_ns, dtype=np.int64), p0=np.asarray(rec.x0.p),
        v0=np.asarray(rec.x0.v), R0=np.asarray(rec.x0.R), omega0=np.asarray(rec.x0.omega),
        p_t=np.asarray(rec.target_p), v_t=np.asarray(rec.target_v), dist=None,
        dist_time_only=True, s_err=rec.est_err_s, e_v_err=rec.est_err_ev,
        R_err=getattr(rec, "est_err_R", None), omega_err=getattr(rec, "est_err_omega", None),
        R_t=rec.target_R, notes=notes,
        dist_knots=(np.asarray(rec.t_s), np.hstack([rec.d_f, rec.d_tau])))


def run_reflight_task(task: ReflightTask) -> TaskOutcome:
    """Fly one task; an exception becomes a failed outcome with its one-line reason."""
    from quadlog.executor import error_reason

    t0 = time.perf_counter()
    try:
        r = reflight(as_inputs(task.source), task.config, name=task.task_id,
                     estimator=task.estimator, actuator_limits=task.actuator_limits,
                     plant_hz=task.plant_hz, divergence=task.divergence)
        return TaskOutcome(task.task_id, "ok", r, None, time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - one run's failure must not stop the others
        return task.failed(error_reason(err), time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# results


@dataclass
class RunResult:
    """One run of a what-if (the baseline or a candidate), as in whatif.json."""

    name: str
    role: str  # "baseline" | "candidate"
    config: Config
    source: str
    status: str  # "ok" | "diverged" | "failed"
    figures: dict[str, Any]
    verdicts: dict[str, dict[str, str]]
    #: a DataFrame when read; a re-flight's columns until then (quadlog.whatif.columns)
    traces: pd.DataFrame = LazyFrame()
    diverged_t_s: float | None = None
    detail: str | None = None
    changed_keys: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0
    #: each changed key's value in the baseline and in this candidate ({key: {"baseline",
    #: "candidate"}}, whatif.json ``changed_values``, the report's "what each candidate changed")
    changed_values: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def config_hash(self) -> str:
        return config_hash(self.config)

    @property
    def figures_span(self) -> str:
        """What the figures cover: the whole window, up to a divergence (partial), or none."""
        if self.status == "failed":
            return "none: the run could not be flown"
        if self.status == "diverged" and self.diverged_t_s is not None:
            return f"partial: up to the divergence at t = {self.diverged_t_s:.2f} s"
        return "the whole window"

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "config_hash": self.config_hash,
                             "config_source": self.source, "status": self.status,
                             "diverged_t_s": self.diverged_t_s, "detail": self.detail,
                             "n_steps": int(len(columns_of(self))),
                             "figures_span": self.figures_span}
        if self.role == "candidate":
            d["changed_keys"] = list(self.changed_keys)
            d["changed_values"] = {k: dict(v) for k, v in self.changed_values.items()}
        d.update(self.figures)
        d["verdicts"] = self.verdicts
        d["notes"] = list(self.notes)
        return d


@dataclass
class WhatifResult:
    """What :func:`whatif` returns (whatif.json as dataclasses; ``figures`` as a DataFrame)."""

    log: dict[str, Any]
    estimator: str
    actuators: dict[str, Any]
    fidelity: dict[str, Any]
    reconstruction: dict[str, Any]
    logged: dict[str, Any]
    baseline: RunResult
    candidates: list[RunResult]
    warnings: list[str] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)
    logged_traces: pd.DataFrame | None = None
    #: why this estimator flies every run (the choice of --estimator auto, or "given")
    estimator_why: str = "given"
    #: the reconstruction as a table (traces/reconstruction.parquet), None when not built
    #: from a log; ``reconstruct_only``: nothing was flown (``baseline`` is a placeholder)
    reconstruction_traces: pd.DataFrame | None = None
    reconstruct_only: bool = False
    out_dir: Path | None = None
    created_utc: str = ""
    #: the first file that could not be written (full disk, no permission), else None: the
    #: CLI then exits 2 naming it; whatif.json says ``outputs.complete = false``
    write_error: str | None = None
    #: where the baseline's config came from: "flown" (the log's /sim/config), "given" (a
    #: --baseline-config or a Config), "defaults" (assumed: ``config_base="defaults"``)
    config_base: str = "flown"

    @property
    def baseline_assumed(self) -> bool:
        """The baseline is not a flown config but the assumed defaults."""
        return self.config_base == "defaults"

    @property
    def runs(self) -> list[RunResult]:
        return [self.baseline, *self.candidates]

    def run(self, name: str) -> RunResult:
        for r in self.runs:
            if r.name == name:
                return r
        raise KeyError(name)

    @property
    def figures(self) -> pd.DataFrame:
        """One row per run (index: the run's name), columns the dotted figure names
        (``safety.min_clearance_true_m``, ...), ``status`` and ``verdicts.overall``."""
        rows = []
        for r in self.runs:
            row: dict[str, Any] = {"run": r.name, "role": r.role, "status": r.status,
                                   "diverged_t_s": r.diverged_t_s,
                                   "verdicts.overall": r.verdicts.get("overall", {}).get("status")}
            for sec in ("safety", "tracking", "effort"):
                for k, v in r.figures.get(sec, {}).items():
                    if v is None or isinstance(v, (int, float, str, bool)):
                        row[f"{sec}.{k}"] = v
            rows.append(row)
        return pd.DataFrame(rows).set_index("run")

    def to_dict(self) -> dict[str, Any]:
        from quadlog import __version__
        from quadlog.errors import data_loss
        from quadlog.geometry.so3 import PAPER_FRAMES
        from quadlog.replay.results import _jsonable

        return _jsonable({
            "schema": SCHEMA, "quadlog_version": __version__, "created_utc": self.created_utc,
            "log": self.log, "estimator": self.estimator, "actuators": self.actuators,
            "fidelity": self.fidelity, "reconstruction": self.reconstruction,
            "logged": self.logged,
            "baseline_config": {"base": self.config_base, "assumed": self.baseline_assumed},
            "baseline": None if self.reconstruct_only else self.baseline.to_dict(),
            "candidates": [c.to_dict() for c in self.candidates],
            "reconstruct_only": self.reconstruct_only,
            "estimator_choice": self.estimator_why,
            "frames": dict(PAPER_FRAMES),  # whatif.mcap: ENU, said in its metadata record
            "warnings": list(dict.fromkeys(self.warnings)),
            "data_loss": data_loss(list(dict.fromkeys(self.warnings))),
        })


# ---------------------------------------------------------------------------------------------
# verdicts and fidelity


def _v(status: str, detail: str) -> dict[str, str]:
    return {"status": status, "detail": detail}


def run_verdicts(status: str, figures: dict[str, Any], cfg: Config,
                 diverged_t_s: float | None = None, reason: str | None = None
                 ) -> dict[str, dict[str, str]]:
    """Verdicts of one run (statuses as quadlog.metrics.verdicts, plus "diverged"): safety on
    the true clearance, tracking settled, actuators within their limits; overall fail when any
    verdict fails or the run diverged (a diverged what-if is a fail, not a partial)."""
    names = ("safety", "tracking_converged", "actuators_within_limits")
    if status == "failed":
        out = {k: _v("n/a", f"the run failed: {reason}") for k in names}
        out["overall"] = _v("fail", f"the run failed: {reason}")
        return out
    if status == "diverged":
        d = f"diverged at t = {diverged_t_s:.2f} s" + (f" ({reason})" if reason else "")
        out = {k: _v("diverged", d) for k in names}
        out["overall"] = _v("fail", d)
        return out
    from quadlog.metrics.requirements import Requirements

    gtext = Requirements.of(cfg).gamma_text()
    saf = figures.get("safety", {})
    true = saf.get("min_clearance_true_m")
    out = {}
    if true is None:
        out["safety"] = _v("n/a", "no true relative altitude")
    else:
        from quadlog.metrics.verdicts import _clearance

        req = Requirements.of(cfg)
        both = f"; {gtext}" if req.gamma_differs() else ""
        out["safety"] = _v("pass" if true >= 0 else "fail",
                           f"minimum true clearance {_clearance(true, req.gamma_m)}{both}")
    from quadlog.metrics.verdicts import tracking_verdict

    # the replay's verdict, on the run's reference (the baseline's for a candidate)
    trk = figures.get("tracking", {})
    tv = tracking_verdict(trk, cfg.replay.settle_band_m)
    mg = trk.get("settling_margin_m")
    if tv["status"] == "pass" and mg is not None:  # how firm the settling time is
        tv["detail"] += f"; margin {1e3 * mg:.1f} mm to the band edge"
        if trk.get("settling_fragile"):
            tv["detail"] += " (fragile)"
            tv.setdefault("details", []).append(
                "fragile: the margin over the final window is under a tenth of the band, so "
                "the settling time can move a lot")
    out["tracking_converged"] = tv
    sf = figures.get("effort", {}).get("saturated_fraction")
    if sf is None:
        out["actuators_within_limits"] = _v("n/a", "no actuator model")
    else:
        out["actuators_within_limits"] = _v(
            "pass" if sf == 0 else "fail",
            f"commanded wrench outside the motor limits on {100 * sf:.2f} % of the steps")
    failed = [k for k, v in out.items() if v["status"] == "fail"]
    if failed:
        out["overall"] = _v("fail", "failed: " + ", ".join(failed))
    elif any(v["status"] == "pass" for v in out.values()):
        out["overall"] = _v("pass", "no verdict failed")
    else:
        out["overall"] = _v("n/a", "nothing could be judged")
    return out



# ---------------------------------------------------------------------------------------------
# the what-if


def _changed(a: Config, b: Config, da: dict[str, Any] | None = None) -> list[str]:
    """The dotted keys whose value in ``b`` differs from ``a``'s (``da``: ``to_dict(a)``)."""
    return list(_changed_values(a, b, da))


def _changed_values(a: Config, b: Config, da: dict[str, Any] | None = None
                    ) -> dict[str, dict[str, Any]]:
    """{key: {"baseline": value in ``a``, "candidate": value in ``b``}} of :func:`_changed`
    (``da``: ``to_dict(a)``, when the caller has it: a sweep compares each candidate with one
    baseline)."""
    da, db = (to_dict(a) if da is None else da), to_dict(b)
    return {f"{s}.{k}": {"baseline": da.get(s, {}).get(k), "candidate": db[s][k]}
            for s in db for k in db[s] if da.get(s, {}).get(k) != db[s][k]}


def _logged(rec: Any, cfg: Config) -> tuple[dict[str, Any], pd.DataFrame | None]:
    """The logged flight's own figures that need no controller internals (true clearance from
    mocap), and its traces for the report (t, s_true, p, logged commands)."""
    from quadlog import metrics as M

    if isinstance(rec, ReflightInputs) or not hasattr(rec, "s_true"):
        return {}, None
    s = np.asarray(rec.s_true, dtype=float)
    if s.shape[0] != rec.n:
        return {}, None
    t = np.asarray(rec.t_s, dtype=float)
    saf = M.safety_summary(t, s[:, 2], cfg.requirements.gamma_m, s[:, 2])
    df = pd.DataFrame({"stamp_ns": np.asarray(rec.stamp_ns), "t_s": t,
                       **{f"s_true_{a}": s[:, i] for i, a in enumerate("xyz")},
                       **{f"p_vehicle_{a}": s[:, i] + np.asarray(rec.target_p)[:, i]
                          for i, a in enumerate("xyz")},
                       "f": np.asarray(rec.f_log, dtype=float),
                       **{f"tau_{a}": np.asarray(rec.tau_log)[:, i] for i, a in enumerate("xyz")},
                       "f_applied": np.asarray(rec.applied_f, dtype=float),
                       **{f"tau_applied_{a}": np.asarray(rec.applied_tau)[:, i]
                          for i, a in enumerate("xyz")}})
    df["clearance_true_m"] = np.abs(s[:, 2]) - cfg.requirements.gamma_m
    return {"safety": {"min_clearance_true_m": saf["min_clearance_true_m"],
                       "time_below_gamma_true_s": saf["time_below_gamma_true_s"]},
            "source": "mocap (the reconstruction's s = p - p_t)"}, df


def whatif(log: str | Path | Any, candidates: Sequence[Any] = (),
           baseline_config: Config | str | Path | None = None,
           estimator: str = "auto", out_dir: str | Path | None = None, *,
           sweep: str | None = None, report: bool = True, overlay: bool = True,
           traces: bool | str | None = None,
           workers: int | None = None, scheduler: str | None = None, profile: str = "auto",
           actuator_limits: bool | None = None, plant_hz: float = 1000.0,
           departure_threshold_m: float = DEPARTURE_M,
           divergence: DivergenceRule | None = None, reconstruction: Any = None,
           logged: tuple[np.ndarray | None, np.ndarray | None] | None = None,
           progress: bool = False, log_info: dict[str, Any] | None = None,
           adjust: Callable[[Config], Config] | None = None,
           from_: str | float | None = None, to: str | float | None = None,
           whole_log: bool = False, config_base: str = "flown",
           reconstruct_only: bool = False, inputs: LogInputs | None = None) -> WhatifResult:
    """Re-fly ``log`` with the flown config (the baseline) and each candidate, closed loop.

    Args:
        log: the log (path, or an open quadlog.bagio Log).
        candidates: Configs, TOML files of changed keys, (name, Config) or Candidate.
        baseline_config: the config the flight ran, whole (a TOML file: defaults < file; a
            Config). Default: the log's /sim/config; a log without one is a UsageError
            (exit 2) unless ``config_base="defaults"``.
        config_base: "flown" (above) or "defaults": the baseline is the defaults, flagged
            "assumed" in whatif.json (``baseline_config.assumed``), its warnings and table.
        estimator: "replayed-error" | "ideal" | "vision" (quadlog.whatif.reflight).
        out_dir: where to write whatif.json, traces/*.parquet, whatif.mcap, report.html.
        sweep: "section.key=v1,v2,..": one candidate per value.
        report, overlay: write report.html, whatif.mcap (with ``out_dir``; whatif.json
            always).
        traces: traces/*.parquet: "all" (every row), "decimated" (one row in 10 and the
            last), "none" (True / False: all / none); default all for one candidate,
            decimated for a sweep (quadlog.whatif.outputs.traces_mode).
        workers: re-flight processes (None: in this process on one thread per core, except
            with the vision estimator: one process per run up to the cores; 1: in this
            process, one thread; N: N process slots, this process one).
        actuator_limits: clip the applied wrench at the motor limits (None: the config's
            ``vehicle.motor_limits`` when it has that key, else on when the log carries the
            simulator's applied wrench, i.e. its vehicle was limited, else on for a real log
            without /sim/config and off for a simulated one).
        departure_threshold_m: the fidelity's departure threshold [m].
        reconstruction, logged: injection points for tests (a Reconstruction or
            ReflightInputs; the logged (p, R) at the stamps for the fidelity).
        adjust: applied to the baseline config before the log is opened and after it is
            resolved, as replay's ``adjust`` (the CLI's ``--topic`` / ``--camera-info``).
        reconstruct_only: reconstruct and write the reconstruction (whatif.json's
            ``reconstruction``, traces/reconstruction.parquet, traces/logged.parquet) without
            flying anything (no candidate needed).
        from_, to, whole_log: the window re-flown, the replay's
            (:func:`quadlog.replay.phases.flight_window`): by default the airborne one, from
            the takeoff to the landing; a log with no airborne time is a UsageError (exit 2)
            unless ``whole_log``.
        inputs: the log read and reconstructed once (:func:`quadlog.whatif.prepare.prepare`,
            with this call's ``baseline_config``, ``config_base``, window and ``profile``,
            which are then not read again): several what-ifs of one log share the
            reconstruction and the baseline re-flight (flown by the first what-if that needs
            it, re-used by the others: the same files as each what-if alone).

    Raises:
        UsageError / ConfigError / MissingTopicError (exit 2): a bad estimator, an unknown
        config key, a log without what the reconstruction needs (the message says what is
        missing and which estimator options remain).
    """
    if estimator != "auto" and estimator not in ESTIMATORS:
        raise UsageError(f"--estimator must be auto or one of {', '.join(ESTIMATORS)}, got "
                         f"{estimator!r}")
    warnings: list[str] = []
    log_path = Path(log) if isinstance(log, (str, Path)) else Path(str(getattr(log, "path", "")))
    from quadlog.replay.summary import log_stem

    linfo = dict(log_info or {"path": str(log_path), "name": log_stem(log_path)})
    rec_info: dict[str, Any] = {}
    p_log = R_log = None
    from quadlog.config_overlay import check_base

    check_base(config_base)
    base_word = "given" if baseline_config is not None else config_base
    if inputs is not None:  # the log read and reconstructed once for several what-ifs
        if reconstruction is not None:
            raise UsageError("give the inputs (prepare) or a reconstruction, not both")
        rec, cfg_base, roles, base_word = (inputs.rec, inputs.cfg_base, inputs.roles,
                                           inputs.base_word)
        p_log, R_log, linfo = inputs.p_log, inputs.R_log, dict(inputs.linfo)
        cands = build_candidates(cfg_base, candidates, sweep)
        warnings.extend(inputs.notes)
    elif reconstruction is None:
        rec, cfg_base, cands, notes, p_log, R_log, roles, linfo = _reconstruct(
            log, log_path, baseline_config, profile, linfo, candidates, sweep, adjust,
            config_base, (from_, to, whole_log))
        warnings.extend(notes)
    else:
        rec, roles = reconstruction, None
        cfg_base = _baseline(baseline_config)
        cands = build_candidates(cfg_base, candidates, sweep)
        if logged is not None:
            p_log, R_log = logged
    if base_word == "defaults":
        warnings.insert(0, "assumed baseline: the defaults (--config-base defaults), not the "
                           "config the flight ran: the fidelity and every comparison rest on "
                           "that assumption")
        if logged is not None:
            p_log, R_log = logged
    estimator, est_why = choose_estimator(estimator, rec, cfg_base, cands)
    if hasattr(rec, "estimators") and rec.estimators:
        why = rec.estimators.get(estimator)
        if why:
            others = [k for k, v in rec.estimators.items() if not v]
            raise MissingTopicError(f"estimator {estimator!r} is not possible: {why}; "
                                    f"available: {', '.join(others) or 'none'}", path=log_path)
    if hasattr(rec, "sources"):
        rec_info = {"sources": dict(rec.sources), "noise": dict(rec.noise),
                    "assumptions": list(rec.assumptions),
                    "bandwidth_hz": float(rec.bandwidth_hz),
                    "sg_window_s": float(rec.sg_window_s),
                    # without an accelerometer: the velocity d_f's acceleration came from
                    # ("logged <topic>" / "differentiated") and the window chosen for it
                    "d_f_smoothing": dict(getattr(rec, "d_f_smoothing", None) or {}),
                    # the mocap clock (quadlog.estimation.mocap_clock): the offset removed
                    # (0: none), the fitted one, removed or not, its standard error, why
                    "mocap_clock_offset_s": float(getattr(rec, "mocap_clock_offset_s", 0.0)),
                    "mocap_clock_fit_s": getattr(rec, "mocap_clock_fit_s", None),
                    "mocap_clock_fit_sigma_s": getattr(rec, "mocap_clock_fit_sigma_s", None),
                    "mocap_clock_rule": getattr(rec, "mocap_clock_why", "") or None,
                    "summary": reconstruction_summary(rec)}
    else:
        rec_info = {"sources": {"all": "given ReflightInputs"}, "noise": {}, "assumptions": [
            "the disturbances are functions of time"]}
    reference = RAW_MOCAP
    if reconstruction is not None and logged is None and hasattr(rec, "s_true"):
        # an injected reconstruction without the logged positions: its own track, said so
        p_log = np.asarray(rec.s_true) + np.asarray(rec.target_p)
        reference = "the reconstruction's track of the vehicle (no recorded positions given)"
    elif reconstruction is None and hasattr(rec, "mocap_clock_offset_s"):
        off = float(rec.mocap_clock_offset_s)
        reference = RAW_MOCAP + (f", the mocap clock offset {1e3 * off:+.2f} ms removed"
                                 if off else "")
    limits, lim_why = _limits(actuator_limits, cfg_base, rec, roles)
    actuators = {"limits_applied": limits, "why": lim_why,
                 "model": "quad-X mixer, per-motor thrust in [0, vehicle.motor_thrust_max] "
                          "with attitude priority (quadlog.sim.plant.QuadXMixer)"}
    if out_dir is not None:  # the inputs are good: a previous what-if's files go now, so that
        # a run killed from here on never leaves a folder that reads as complete
        from quadlog.whatif.outputs import clear_previous

        try:
            clear_previous(Path(out_dir))
        except OSError as err:
            raise UsageError(f"cannot clear the previous what-if's files: "
                             f"{err.strerror or err}", path=out_dir) from None
    rule = divergence or DivergenceRule()
    tasks = [ReflightTask("baseline", rec, cfg_base, estimator, limits, plant_hz, rule)]
    tasks += [ReflightTask(c.name, rec, c.config, estimator, limits, plant_hz, rule)
              for c in cands]
    if reconstruct_only:
        tasks = []
    # the baseline flown on shared inputs for the same estimator, limits, rate and rule: the
    # same re-flight (deterministic), flown once for all the what-ifs of the log
    bkey = (estimator, limits, float(plant_hz), rule)
    shared = inputs.baselines.get(bkey) if inputs is not None and tasks else None
    to_fly = tasks[1:] if shared is not None else tasks
    outcomes = _run(to_fly, workers, scheduler, progress) if to_fly else []
    if shared is not None:  # the same outcome: its columns are read, never written
        outcomes = [shared, *outcomes]
    elif inputs is not None and outcomes:
        inputs.baselines[bkey] = outcomes[0]
        inputs.n_baseline_flights += 1
    stamps = np.asarray(as_stamps(rec), dtype=np.int64)
    runs: list[RunResult] = []
    d_base = to_dict(cfg_base)
    fid: dict[str, Any] = {}
    ref: tuple[str, np.ndarray] | None = None  # the baseline's tracking reference
    for task, oc in zip(tasks, outcomes, strict=True):
        cand = next((c for c in cands if c.name == task.task_id), None)
        role = "baseline" if cand is None else "candidate"
        src = cand.source if cand is not None else _baseline_source(linfo, base_word)
        if oc.reflight is None:
            runs.append(RunResult(task.task_id, role, task.config, src, "failed",
                                  _empty_figures(task.config), run_verdicts(
                                      "failed", {}, task.config, reason=oc.reason),
                                  pd.DataFrame(), detail=oc.reason,
                                  changed_keys=_changed(cfg_base, task.config, d_base)))
            warnings.append(f"run {task.task_id} failed: {oc.reason}")
            continue
        r = oc.reflight
        from quadlog.whatif.figures import run_figures

        figs = run_figures(columns_of(r), task.config, ref)
        if role == "baseline":  # every candidate is measured on the baseline's reference
            trk = figs.get("tracking") or {}
            ref = (str(trk.get("position_reference") or "s_d"),
                   np.asarray(trk.get("position_s_ref_m") or cfg_base.controller.s_d,
                              dtype=float))
        runs.append(RunResult(
            r.name, role, task.config, src, r.status, figs,
            run_verdicts(r.status, figs, task.config, r.diverged_t_s, r.diverged_detail),
            columns_of(r), r.diverged_t_s, r.diverged_detail,
            _changed(cfg_base, task.config, d_base), list(dict.fromkeys(r.notes)),
            oc.elapsed_s))
        if role == "baseline":
            fid = fidelity(r, p_log, R_log, stamps, departure_threshold_m, reference)
            if r.status == "diverged":
                warnings.append(f"the baseline re-flight diverged at t = {r.diverged_t_s:.2f} s:"
                                " the counterfactual cannot be trusted past that")
    for run in runs:
        if run.role == "candidate":
            run.changed_values = _changed_values(cfg_base, run.config, d_base)
    if not fid:
        fid = {"status": "n/a", "position_rmse_m": None, "attitude_rmse_rad": None,
               "departure_t_s": None, "reference": reference,
               "note": "n/a: the baseline re-flight failed"}
    ctl = linfo.get("controller") or {}
    if ctl and not ctl.get("baseline_is_flown", True):
        who = ctl.get("flown_by")
        top = ("the baseline is the paper's controller on this flight's reconstructed "
               "disturbances, not the flown controller ("
               + (f"the flight was flown by {who}" if who != "unknown"
                  else f"the flown controller is unknown: {ctl.get('why')}")
               + "); the candidates are compared with that baseline and with the logged "
               "flight's own figures")
        warnings.insert(0, top)
        if who == "unknown":
            fid = {**fid, "note": "the flown controller is unknown: the baseline's config is "
                   "assumed, and the departure may be the controller's, not the "
                   "reconstruction's"}
        else:
            fid = {**fid, "status": "n/a", "note": f"n/a: the flight was flown by another "
                   f"controller ({who})", **{k: None for k in (
                       "position_rmse_m", "position_max_m", "attitude_rmse_rad",
                       "departure_t_s", "trusted_until_s")}}
    dep = fid.get("departure_t_s")
    if dep is not None:
        warnings.append(f"the baseline re-flight departs from the logged trajectory by more "
                        f"than {departure_threshold_m:g} m at t = {dep:.2f} s: the candidates' "
                        "figures after that rest on the reconstruction's model error")
    logged_d, logged_tr = _logged(rec, cfg_base)
    if logged_tr is not None and p_log is not None and len(p_log) == len(logged_tr):
        # the logged flight's positions as recorded (the fidelity's reference), beside the
        # reconstruction's s_true
        for i, a in enumerate("xyz"):
            logged_tr[f"p_vehicle_{a}"] = np.asarray(p_log)[:, i]
    if reconstruct_only:  # a placeholder: nothing was flown
        runs = [RunResult("baseline", "baseline", cfg_base, "not flown (--reconstruct-only)",
                          "not flown", _empty_figures(cfg_base), {}, pd.DataFrame())]
        fid = {"status": "n/a", "note": "n/a: nothing was flown (--reconstruct-only)",
               "position_rmse_m": None, "reference": reference}
    res = WhatifResult(log=linfo, estimator=estimator, estimator_why=est_why,
                       actuators=actuators, fidelity=fid,
                       reconstruction=rec_info, logged=logged_d, baseline=runs[0],
                       candidates=runs[1:], warnings=warnings, logged_traces=logged_tr,
                       reconstruction_traces=reconstruction_frame(rec),
                       reconstruct_only=reconstruct_only,
                       config_base=base_word,
                       created_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    if out_dir is not None:
        from quadlog.whatif.outputs import traces_mode, write_outputs

        write_outputs(res, Path(out_dir), report=report, overlay=overlay,
                      traces=traces_mode(traces, len(res.candidates)))
    return res


def reconstruction_frame(rec: Any) -> pd.DataFrame | None:
    """The reconstruction as a table, one row per command stamp, units in the column names:
    d_f [m/s^2, world] and d_tau [N m, body] of (4b), (4d); the target's p, v, a; the mocap
    truth of s and e_v; the applied wrench; the replayed estimation error (NaN where
    unknown). traces/reconstruction.parquet."""
    if isinstance(rec, ReflightInputs) or not hasattr(rec, "d_f"):
        return None
    cols: dict[str, Any] = {"stamp_ns": np.asarray(rec.stamp_ns, dtype=np.int64),
                            "t_s": np.asarray(rec.t_s, dtype=float)}

    def put(name: str, x: Any, unit: str) -> None:
        if x is None:
            return
        a = np.asarray(x, dtype=float).reshape(rec.n, -1)
        for i, ax in enumerate("xyz"[:a.shape[1]]):
            cols[f"{name}_{ax}_{unit}"] = a[:, i]

    put("d_f", rec.d_f, "mps2")
    put("d_tau", rec.d_tau, "Nm")
    put("target_p", rec.target_p, "m")
    put("target_v", rec.target_v, "mps")
    put("target_a", rec.target_a, "mps2")
    if len(rec.s_true) == rec.n:
        put("s_true", rec.s_true, "m")
        put("e_v_true", rec.ev_true, "mps")
    cols["f_applied_N"] = np.asarray(rec.applied_f, dtype=float)
    put("tau_applied", rec.applied_tau, "Nm")
    put("est_err_s", rec.est_err_s, "m")
    put("est_err_e_v", rec.est_err_ev, "mps")
    return pd.DataFrame(cols)


def reconstruction_summary(rec: Any) -> dict[str, Any]:
    """whatif.json's ``reconstruction.summary``: x0, and the RMS and largest magnitude per axis
    of d_f [m/s^2], d_tau [N m] and the target's speed [m/s] and acceleration [m/s^2]."""
    def stats(x: np.ndarray) -> dict[str, Any]:
        a = np.asarray(x, dtype=float)
        return {"rms": [float(v) for v in np.sqrt(np.nanmean(a * a, axis=0))],
                "max_abs": [float(v) for v in np.nanmax(np.abs(a), axis=0)]}

    from quadlog.geometry.so3 import log_so3

    x0 = rec.x0
    return {"window_s": [float(rec.t_s[0]), float(rec.t_s[-1])], "n": rec.n,
            "x0": {"p_m": np.asarray(x0.p).tolist(), "v_mps": np.asarray(x0.v).tolist(),
                   "R_rotvec_rad": np.asarray(log_so3(np.asarray(x0.R))).tolist(),
                   "omega_radps": np.asarray(x0.omega).tolist()},
            "d_f_mps2": stats(rec.d_f), "d_tau_Nm": stats(rec.d_tau),
            "target_speed_mps_max": float(np.nanmax(np.linalg.norm(rec.target_v, axis=1))),
            "target_a_mps2": stats(rec.target_a)}


def as_stamps(source: Any) -> np.ndarray:
    return np.asarray(source.stamps_ns if isinstance(source, ReflightInputs)
                      else source.stamp_ns)


def _empty_figures(cfg: Config) -> dict[str, Any]:
    from quadlog.whatif.figures import run_figures

    return run_figures(pd.DataFrame(), cfg)


def _limits(given: bool | None, cfg: Config, rec: Any, roles: Any) -> tuple[bool, str]:
    if given is not None:
        return bool(given), "given"
    ml = getattr(cfg.vehicle, "motor_limits", None)
    if isinstance(ml, bool):
        return ml, "the config's vehicle.motor_limits"
    src = str(getattr(rec, "sources", {}).get("applied", "")) if hasattr(rec, "sources") else ""
    if "/sim/actuator/wrench" in src or "logged applied" in src:
        return True, "the log carries the simulator's applied wrench: its vehicle was limited"
    if roles is not None and "sim_config" in roles:
        return False, "a simulated log without an applied wrench: its vehicle had no limits"
    return True, "a real vehicle's motors have limits"



#: the config sections a candidate changes the camera geometry or the tag layout with: the
#: logged estimation error then no longer applies, and every run flies the vision estimator
VISION_SECTIONS = ("camera", "vision")


def choose_estimator(given: str, rec: Any, base: Config, cands: Sequence[Candidate]
                     ) -> tuple[str, str]:
    """(estimator, why) for every run of a what-if: ``given`` unless "auto". Auto, once per
    what-if so that all runs are comparable: vision when a candidate changes the camera
    geometry or the tag layout ([camera], [vision]) and the log has images; else
    replayed-error when the log has the onboard estimate (the flight's estimation errors),
    else ideal."""
    if given != "auto":
        return given, "given"
    if isinstance(rec, ReflightInputs):  # given inputs: the error is there or not
        return (("replayed-error", "auto: the given inputs carry the estimation error")
                if rec.s_err is not None else
                ("ideal", "auto: the given inputs carry no estimation error"))
    opts = getattr(rec, "estimators", None) or {}
    da = to_dict(base)
    changed = sorted({f"{sec}.{k}" for c in cands for sec in VISION_SECTIONS
                      for k, v in to_dict(c.config).get(sec, {}).items()
                      if da.get(sec, {}).get(k) != v})
    if changed:
        if opts.get("vision", "no options") is None:
            return "vision", (f"auto: a candidate changes {', '.join(changed)} (the camera or "
                              "the tags): every run flies the vision estimator")
        raise MissingTopicError(f"a candidate changes {', '.join(changed)}: the flight's "
                                "estimation errors no longer apply and the vision estimator "
                                f"needs camera images ({opts.get('vision') or 'none'})")
    if opts.get("replayed-error", "no options") is None:
        return "replayed-error", ("auto: the log has the onboard estimate: every run gets the "
                                  "flight's estimation errors")
    return "ideal", ("auto: the log has no onboard estimate of s and e_v ("
                     + str(opts.get("replayed-error") or "none") + "): every run sees the "
                     "truth")


def _baseline_source(linfo: Mapping[str, Any], base_word: str) -> str:
    """The baseline run's config_source: flown, given or assumed, and whether the paper's
    controller flew the log at all."""
    own = {"flown": "the flown config", "given": "the given baseline config",
           "defaults": "assumed: the defaults (--config-base defaults)"}[base_word]
    ctl = linfo.get("controller") or {}
    if ctl.get("baseline_is_flown", True) or ctl.get("flown_by") == "unknown":
        return own
    return f"the paper's controller, not the flown one ({ctl.get('flown_by')}); {own}"



def share_of_slots(n_tasks: int, slots: int) -> tuple[list[int], list[int]]:
    """(this process's task indices, the workers'): the baseline (index 0) and every
    slot-th task after it here, the others to the ``slots - 1`` worker processes; with tasks
    of about the same length every slot has the same number of rounds."""
    mine = list(range(0, n_tasks, slots))
    return mine, [i for i in range(n_tasks) if i % slots]


def _run_threads(tasks: list[ReflightTask], n: int) -> list[TaskOutcome]:
    """The tasks on ``n`` threads of this process, in task order. The first flies alone (on
    a cold cache it compiles the loop once; it prepares the shared inputs: quadlog.whatif.
    reflight._prepared), then the others on the threads."""
    if n <= 1 or len(tasks) <= 2:
        return [run_reflight_task(t) for t in tasks]
    from concurrent.futures import ThreadPoolExecutor

    first = run_reflight_task(tasks[0])
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="whatif") as ex:
        rest = list(ex.map(run_reflight_task, tasks[1:]))
    return [first, *rest]


def _run(tasks: list[ReflightTask], workers: int | None, scheduler: str | None,
         progress: bool) -> list[TaskOutcome]:
    """The re-flights, in task order: in this process for one task or ``workers=1``; on Dask
    with ``scheduler``; else over ``workers`` slots (default: one per core, at most one per
    task), this process being one of them: it flies the baseline and every slot-th task
    after it while the shared executor's processes fly the others. A 2-core machine flies a
    baseline and a candidate at once, a sweep of three candidates in two rounds (this
    process had flown the baseline alone, then idled while one worker flew the three), and
    the baseline's inputs and traces never cross a process boundary."""
    import threading

    from quadlog.executor import default_workers, progress_bar, run_tasks

    if not scheduler and ((workers or default_workers()) == 1 or len(tasks) == 1):
        return [run_reflight_task(t) for t in _sharing_inputs(tasks)]
    if not scheduler and workers is None and all(t.estimator != "vision" for t in tasks):
        # compiled re-flights (all but the vision estimator's) run here, on threads: the
        # compiled loop releases the GIL (quadlog._jit.jit: nogil), so one thread per core
        # flies while the others do their Python part, with no inputs or traces shipped
        # between processes and one prepared input for every run (100 candidates on the
        # 60 s Sim B flyable log, summary only, 2 shared cores: 8.3 s here against 12.1 s on
        # one thread at load 5.5, 10.2 s against 9.3 s at load 5 when no core was free;
        # 16.8 s over 2 worker processes; benchmarks/bench_compiled.py). workers=N still asks
        # for processes. Stepping the candidates together (structure of arrays) does not pay
        # either: 0.99x the per-step time of flying them one after the other (the prototype
        # row of bench_compiled)
        return _run_threads(_sharing_inputs(tasks), default_workers())

    if scheduler:
        mine: list[int] = []
        rest = list(range(len(tasks)))
        n = max(1, workers or len(tasks))
    else:
        slots = max(2, min(len(tasks), workers or default_workers()))
        mine, rest = share_of_slots(len(tasks), slots)
        n = slots - 1
    box: dict[str, Any] = {}
    here: dict[int, TaskOutcome] = {}
    local = dict(zip(mine, _sharing_inputs([tasks[i] for i in mine]), strict=True))
    with progress_bar(len(tasks), "whatif", progress) as bar:
        if mine:
            # this process's first run before the others start: on a cold cache it compiles
            # the re-flight loop once (quadlog._jit) and the workers then load the machine
            # code instead of each compiling it at the same time; cached, it takes a blink
            here[mine[0]] = run_reflight_task(local[mine[0]])
            bar.advance(here[mine[0]])

        def pool() -> None:
            try:
                box["out"] = run_tasks([tasks[i] for i in rest], run_reflight_task,
                                       workers=n, scheduler=scheduler, preload=PRELOAD,
                                       bar=bar)
            except BaseException as err:  # noqa: BLE001 - re-raised in the caller's thread
                box["err"] = err

        th = threading.Thread(target=pool, name="whatif-pool", daemon=True)
        th.start()
        for i in mine[1:]:
            here[i] = run_reflight_task(local[i])
            bar.advance(here[i])
        th.join()
    if "err" in box:
        raise box["err"]
    out = {**here, **dict(zip(rest, box["out"], strict=True))}
    return [out[i] for i in range(len(tasks))]


__all__ = ["Candidate", "RunResult", "WhatifResult", "build_candidates", "fidelity",
           "parse_sweep", "run_verdicts", "whatif", "QuadlogError"]
