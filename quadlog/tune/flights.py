"""The flights of a tune: each log reconstructed for re-flights (as ``quadlog whatif`` does:
the same flown-config rules, the same reconstruction), then its baseline re-flight's fidelity.

:func:`load_flights` reads every log before anything flies, so a log without what the
re-flight needs fails the command (exit 2) before the first flight; :func:`judge_fidelity`
then decides from the baseline re-flight whether the flight can be used:

* flown by the paper's controller (a WrenchStamped of f and tau): excluded when its baseline
  re-flight departs from the logged trajectory (the fidelity's departure time, 5 cm, before
  half the window) or its position RMSE is over 5 cm, with the reason;
* flown by another controller (PX4's, mavros': quadlog.replay.summary.other_controller): the
  baseline re-flight flies the paper's stack, not what flew, so there is no fidelity to
  measure; such a flight is used only with ``allow_foreign``, and the result says that its
  re-flights rest on the reconstruction alone.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlog.config import Config, config_hash
from quadlog.errors import MissingTopicError, UsageError

#: the fidelity limits of a usable flight: position RMSE [m], departure before this share of
#: the window
MAX_POSITION_RMSE_M = 0.05
MIN_TRUSTED_SHARE = 0.5


@dataclass
class Flight:
    """One log, ready to be re-flown: ``inputs`` (quadlog.whatif.reflight.ReflightInputs),
    the flown ``config`` (the baseline), whether the motor limits clip the re-flight."""

    name: str
    path: str
    config: Config
    inputs: Any
    limits: bool
    limits_why: str
    foreign: str | None
    notes: list[str]
    reconstruction: dict[str, Any]
    p_log: np.ndarray | None
    R_log: np.ndarray | None
    window_s: float
    role: str = "search"  # "search" | "holdout"
    key: str = ""
    fidelity: dict[str, Any] = field(default_factory=dict)
    excluded: str | None = None
    baseline: dict[str, Any] = field(default_factory=dict)
    normalisers: dict[str, float] = field(default_factory=dict)
    #: the baseline re-flight's tracking reference (kind, s_ref): every candidate is measured
    #: against it, as the what-if measures its candidates
    reference: tuple[str, tuple[float, ...]] | None = None

    @property
    def used(self) -> bool:
        return self.excluded is None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "path": self.path, "role": self.role,
                "used": self.used, "excluded": self.excluded,
                "flown_by": self.foreign or "the paper's controller (quadlog's stack)",
                "config_hash": config_hash(self.config), "window_s": self.window_s,
                "actuator_limits": {"applied": self.limits, "why": self.limits_why},
                "fidelity": self.fidelity, "baseline": self.baseline,
                "normalisers": self.normalisers, "reconstruction": self.reconstruction,
                "notes": list(dict.fromkeys(self.notes))}


def _identity(path: Path) -> str:
    """The log's identity for the resume cache (its resolved path, size and change time)."""
    try:
        st = path.stat()
        return f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}"
    except OSError:
        return str(path)


def load_flight(log: str | Path, baseline_config: Config | str | Path | None, *,
                estimator: str, profile: str = "auto", plant_hz: float = 1000.0,
                adjust: Callable[[Config], Config] | None = None,
                config_base: str = "flown") -> Flight:
    """Open ``log``, resolve its flown config and reconstruct it (quadlog.whatif.api's steps
    and rules: the log's flown config, else ``baseline_config``, else an error unless
    ``config_base = "defaults"``, an assumed baseline); UsageError / ConfigError /
    MissingTopicError (exit 2) when it cannot be re-flown."""
    from quadlog.bagio import open_log
    from quadlog.replay.summary import log_stem, other_controller
    from quadlog.whatif.api import _baseline, _limits, _reconstruct, as_inputs

    p = Path(log)
    if not p.exists():
        raise UsageError("no such file or folder", path=p)
    cfg0 = _baseline(baseline_config)
    if adjust is not None:
        cfg0 = adjust(cfg0)
    lg = open_log(str(p), profile=profile, topics=cfg0.topics,
                  origins=cfg0.user_set("topics"), vehicle=cfg0.vehicle)
    try:
        foreign = other_controller(lg)
        rec, cfg, _c, notes, p_log, R_log, roles, _l = _reconstruct(
            lg, p, baseline_config, profile, {"path": str(p), "name": log_stem(p)}, [], None,
            adjust, config_base)
    finally:
        lg.close()
    why = (rec.estimators or {}).get(estimator)
    if why:
        others = [k for k, v in rec.estimators.items() if not v]
        raise MissingTopicError(f"estimator {estimator!r} is not possible: {why}; "
                                f"available: {', '.join(others) or 'none'}", path=p)
    limits, lim_why = _limits(None, cfg, rec, roles)
    if baseline_config is None and config_base == "defaults":
        notes.insert(0, "assumed baseline: the defaults (--config-base defaults), not the "
                        "config the flight ran: the objective's normalisation and the "
                        "fidelity rest on that assumption")
    t = np.asarray(rec.t_s, dtype=float)
    key = hashlib.sha256("|".join([_identity(p), estimator, str(limits), f"{plant_hz:g}",
                                   config_hash(cfg)]).encode()).hexdigest()[:16]
    return Flight(name=log_stem(p), path=str(p), config=cfg, inputs=as_inputs(rec),
                  limits=limits, limits_why=lim_why, foreign=foreign, notes=list(notes),
                  reconstruction={"sources": dict(rec.sources),
                                  "assumptions": list(rec.assumptions),
                                  "bandwidth_hz": float(rec.bandwidth_hz)},
                  p_log=p_log, R_log=R_log, window_s=float(t[-1] - t[0]) if t.size else 0.0,
                  key=key)


def load_flights(logs: Sequence[str | Path], baseline_config: Config | str | Path | None, *,
                 estimator: str, holdout: int = 0, profile: str = "auto",
                 plant_hz: float = 1000.0, adjust: Callable[[Config], Config] | None = None,
                 progress: Callable[[str], None] | None = None,
                 config_base: str = "flown") -> list[Flight]:
    """Every log as a :class:`Flight` (unique names), the last ``holdout`` of them held out."""
    if not logs:
        raise UsageError("no log given")
    if holdout < 0 or holdout >= len(logs):
        raise UsageError(f"--holdout {holdout} must leave at least one of the {len(logs)} "
                         "logs to search on")
    flights: list[Flight] = []
    seen: dict[str, int] = {}
    for i, log in enumerate(logs):
        if progress is not None:
            progress(str(log))
        f = load_flight(log, baseline_config, estimator=estimator, profile=profile,
                        plant_hz=plant_hz, adjust=adjust, config_base=config_base)
        k = seen.get(f.name, 0)
        seen[f.name] = k + 1
        if k:
            f.name = f"{f.name}_{k + 1}"
        f.role = "holdout" if i >= len(logs) - holdout else "search"
        flights.append(f)
    return flights


def judge_fidelity(f: Flight, reflight: Any, *, allow_foreign: bool,
                   threshold_m: float | None = None) -> None:
    """Fill ``f.fidelity`` from its baseline re-flight and decide ``f.excluded`` (module
    docstring)."""
    from quadlog.whatif.api import DEPARTURE_M, fidelity

    if f.foreign is not None:
        f.fidelity = {"position_rmse_m": None, "departure_t_s": None,
                      "note": f"flown by another controller ({f.foreign}): the baseline "
                              "re-flight flies quadlog's stack, so there is no fidelity"}
        if allow_foreign:
            f.notes.append("flown by another controller: its re-flights rest on the "
                           "reconstruction alone (no fidelity measured)")
        else:
            f.excluded = (f"flown by another controller ({f.foreign}): no fidelity can be "
                          "measured; pass --allow-foreign to use it on the reconstruction "
                          "alone")
        return
    if reflight is None:
        f.excluded = "the baseline re-flight failed"
        return
    stamps = np.asarray(f.inputs.stamps_ns, dtype=np.int64)
    f.fidelity = fidelity(reflight, f.p_log, f.R_log, stamps,
                          DEPARTURE_M if threshold_m is None else threshold_m)
    rmse = f.fidelity.get("position_rmse_m")
    dep = f.fidelity.get("departure_t_s")
    if reflight.status == "diverged":
        f.excluded = f"the baseline re-flight diverged at t = {reflight.diverged_t_s:.2f} s"
    elif rmse is None:
        f.excluded = f"no fidelity: {f.fidelity.get('note', 'nothing compared')}"
    elif dep is not None and dep < MIN_TRUSTED_SHARE * f.window_s:
        f.excluded = (f"the baseline re-flight departs from the log by more than "
                      f"{f.fidelity['departure_threshold_m']:g} m at t = {dep:.2f} s, before "
                      f"half the {f.window_s:.2f} s window")
    elif rmse > MAX_POSITION_RMSE_M:
        f.excluded = (f"the baseline re-flight's position RMSE {rmse:.3f} m is over "
                      f"{MAX_POSITION_RMSE_M:g} m")
