"""``tune()``: the library entry behind ``quadlog tune`` (choose the gains that would have flown
every recorded flight safely and best).

    from quadlog.tune import tune
    r = tune(["a.mcap", "b.mcap", "c.mcap"], "space.toml", trials=100, seed=1, out_dir="t")
    r.best                     # the best feasible trial (values, objective, per-flight figures)
    r.front                    # the Pareto front: worst-case clearance margin vs objective
    r.to_dict()                # tune.json (schema "quadlog.tune/1")

Steps: the space and the objective are checked; every log is reconstructed as ``quadlog
whatif`` does (the same flown-config rules: the log's /sim/config or ``baseline_config``) before
anything flies (quadlog.tune.flights); each flight's baseline re-flight is flown and its
fidelity decides whether the flight is used; the search flies the trials on the used flights
through one pool of the shared executor (quadlog.tune.search); the best feasible trial is
flown on the held-out flights; the files are written (quadlog.tune.outputs).
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from quadlog.config import Config
from quadlog.errors import QuadlogError, UsageError
from quadlog.tune.constraints import Constraints, flight_figures, requirements_gamma
from quadlog.tune.flights import Flight, judge_fidelity, load_flights
from quadlog.tune.objective import FrontPoint, Objective, pareto_front, parse_objective
from quadlog.tune.search import (
    DEFAULT_BATCH,
    OPTIMIZERS,
    PRELOAD,
    STORE,
    Problem,
    Store,
    Trial,
    TrialTask,
    best_trial,
    fly,
    run_search,
    run_trial_task,
)
from quadlog.tune.space import Space, load_space

SCHEMA = "quadlog.tune/1"


@dataclass
class TuneResult:
    space: Space
    objective: Objective
    constraints: Constraints
    search: dict[str, Any]
    estimator: str
    flights: list[Flight]
    trials: list[Trial]
    best: Trial | None
    front: list[FrontPoint]
    baseline: dict[str, Any]
    holdout: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    created_utc: str = ""
    files: dict[str, Path] = field(default_factory=dict)
    #: traces of the baseline and the best re-flown on one flight (the report's charts)
    report_runs: list[tuple[str, pd.DataFrame]] = field(default_factory=list)
    report_flight: str | None = None
    write_error: str | None = None

    @property
    def searched(self) -> list[Flight]:
        return [f for f in self.flights if f.role == "search" and f.used]

    def best_overrides(self) -> dict[str, dict[str, Any]]:
        return {} if self.best is None else self.space.overrides(self.best.values)

    def to_dict(self) -> dict[str, Any]:
        from quadlog import __version__
        from quadlog.replay.results import _jsonable

        assumptions = sorted({a for f in self.flights
                              for a in f.reconstruction.get("assumptions", [])})
        return _jsonable({
            "schema": SCHEMA, "quadlog_version": __version__, "created_utc": self.created_utc,
            "space": self.space.to_dict(), "objective": self.objective.to_dict(),
            "constraints": self.constraints.to_dict(), "search": self.search,
            "estimator": self.estimator,
            "flights": [f.to_dict() for f in self.flights],
            "assumptions": assumptions,
            "baseline": self.baseline,
            # each trial's config: every flight's flown config with these overrides
            "trials": [{**t.to_dict(), "overrides": self.space.overrides(t.values)}
                       for t in self.trials],
            "feasible": [t.number for t in self.trials if t.feasible],
            "pareto_front": [{"trial": p.trial, "clearance_m": p.clearance_m,
                              "objective": p.objective, "values": p.values}
                             for p in self.front],
            "best": None if self.best is None else {
                **self.best.to_dict(), "overrides": self.best_overrides(),
                "improvement": _improvement(self.best.objective,
                                            self.baseline.get("objective"))},
            "holdout": self.holdout,
            "warnings": list(dict.fromkeys(self.warnings)),
        })


def _improvement(best: float | None, base: float | None) -> float | None:
    """1 - best / baseline (the objective's relative improvement; > 0 is better)."""
    if best is None or base is None or base <= 0:
        return None
    return 1.0 - best / base


def _check_args(trials: int, batch: int, optimizer: str, margin: float) -> None:
    if trials < 1:
        raise UsageError(f"--trials must be at least 1, got {trials}")
    if batch < 1:
        raise UsageError(f"--batch must be at least 1, got {batch}")
    if optimizer not in OPTIMIZERS:
        raise UsageError(f"--optimizer must be one of {', '.join(OPTIMIZERS)}, "
                         f"got {optimizer!r}")
    if not margin == margin:  # NaN
        raise UsageError("--margin must be a number")


def tune(logs: Sequence[str | Path], space: Space | str | Path, *,
         baseline_config: Config | str | Path | None = None, objective: str | None = None,
         robust: str = "worst", trials: int = 50, seed: int = 0, holdout: int = 0,
         workers: int | None = None, scheduler: str | None = None,
         out_dir: str | Path | None = None, optimizer: str = "tpe",
         batch: int = DEFAULT_BATCH, margin: float = 0.0,
         estimator: str = "replayed-error", config_base: str = "flown",
         allow_foreign: bool = False,
         search_requirements: bool = False, progress: bool = False, profile: str = "auto",
         plant_hz: float = 1000.0, report: bool = True,
         adjust: Callable[[Config], Config] | None = None,
         on_stage: Callable[[str], None] | None = None) -> TuneResult:
    """Search ``space`` for the config that flies every flight of ``logs`` (but the last
    ``holdout``) within the constraints and best by the objective (module docstring).

    Raises UsageError / ConfigError / MissingTopicError (exit 2) on a bad space, objective or
    argument, or a log that cannot be re-flown, before any flight is flown; QuadlogError (exit
    2) when no flight is left to search on (tune.json then says why each was excluded).
    """
    from quadlog.executor import TaskPool, default_workers
    from quadlog.tune.progress import TuneProgress
    from quadlog.whatif.reflight import ESTIMATORS

    if estimator not in ESTIMATORS:
        raise UsageError(f"--estimator must be one of {', '.join(ESTIMATORS)}, "
                         f"got {estimator!r}")
    from quadlog.config_overlay import check_base

    check_base(config_base)
    sp = space if isinstance(space, Space) else load_space(
        space, search_requirements=search_requirements)
    obj = parse_objective(objective, robust)
    _check_args(trials, batch, optimizer, margin)
    cons = Constraints(margin_m=float(margin))
    say = on_stage or (lambda _s: None)
    flights = load_flights(list(logs), baseline_config, estimator=estimator, holdout=holdout,
                           profile=profile, plant_hz=plant_hz, adjust=adjust,
                           progress=lambda p: say(f"reconstructing {p}"),
                           config_base=config_base)
    # every value of the space must apply to every flight's config (a cross-check between
    # keys is a trial's rejection, a bad key is refused here)
    out = Path(out_dir) if out_dir is not None else None
    store = Store(out / STORE if out is not None else None)
    warnings: list[str] = []
    if store.skipped:
        warnings.append(f"{store.skipped} unreadable lines of {STORE} skipped (flown again)")
    n_workers = workers or default_workers()
    search_info = {"optimizer": optimizer, "trials": trials, "seed": seed, "batch": batch,
                   "workers": n_workers if not scheduler else None, "scheduler": scheduler,
                   "holdout": holdout, "resumed_from": len(store.data),
                   "baseline_config": (str(baseline_config)
                                       if isinstance(baseline_config, (str, Path)) else None),
                   "config_base": "given" if baseline_config is not None else config_base}
    with TaskPool(n_workers, scheduler, preload=PRELOAD) as pool:
        say("flying the baselines")
        _baselines(flights, pool, estimator, plant_hz, obj, cons, allow_foreign, warnings)
        used = [f for f in flights if f.role == "search" and f.used]
        base_scores = [obj.flight_score(f.baseline, f.normalisers) for f in used]
        baseline: dict[str, Any] = {"objective": obj.combine(base_scores),
                    "scores": {f.name: s for f, s in zip(used, base_scores, strict=True)},
                    "violations": {f.name: cons.violations(f.baseline) for f in used}}
        res = TuneResult(sp, obj, cons, search_info, estimator, flights, [], None, [],
                         baseline, {}, warnings,
                         _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
        if not used:
            why = "; ".join(f"{f.name}: {f.excluded}" for f in flights
                            if f.role == "search" and f.excluded) or "all held out"
            _write(res, out, report=False)
            raise QuadlogError(f"no flight left to search on ({why})",
                               path=out / "tune.json" if out is not None else None)
        for f in used:
            for v in baseline["violations"][f.name]:
                warnings.append(f"{f.name}: the baseline itself breaks a constraint: {v}")
        say(f"searching: {trials} trials ({optimizer}, seed {seed}) on {len(used)} flights")
        with TuneProgress(trials, progress) as bar:
            prob = Problem(used, sp, obj, cons, estimator, plant_hz, pool, store, bar)
            res.trials = run_search(prob, optimizer, trials, seed, batch)
        res.best = best_trial(res.trials)
        res.front = pareto_front([FrontPoint(t.number, t.clearance_m, t.objective, t.values)
                                  for t in res.trials if t.feasible
                                  and t.clearance_m is not None and t.objective is not None])
        if res.best is None:
            warnings.append("no feasible trial: no candidate met every constraint on every "
                            "flight (tune.json lists what each broke)")
        res.holdout = _holdout(res, prob, pool)
        if report and out is not None:
            _report_runs(res, used[0], estimator, plant_hz)
    _write(res, out, report=report)
    return res


def _baselines(flights: list[Flight], pool: Any, estimator: str, plant_hz: float,
               obj: Objective, cons: Constraints, allow_foreign: bool,
               warnings: list[str]) -> None:
    """Fly each flight's baseline (its flown config), judge its fidelity, keep its figures
    and the objective's normalisers."""
    from quadlog.whatif.api import ReflightTask, run_reflight_task

    tasks = [ReflightTask(f"baseline-{i}", f.inputs, f.config, estimator, f.limits, plant_hz)
             for i, f in enumerate(flights)]
    outs = pool.run(tasks, run_reflight_task)
    for f, oc in zip(flights, outs, strict=True):
        r = oc.reflight
        judge_fidelity(f, r, allow_foreign=allow_foreign)
        if r is None:
            f.baseline = {"status": "failed", "detail": oc.reason}
            f.excluded = f.excluded or f"the baseline re-flight failed: {oc.reason}"
        else:
            f.baseline = flight_figures(r.traces, f.config, requirements_gamma(f.config),
                                        r.status, r.diverged_t_s, r.diverged_detail)
            ref = f.baseline.get("reference")
            f.reference = (str(ref[0]), tuple(ref[1])) if ref else None
            f.normalisers, notes = obj.normalisers(f.baseline)
            f.notes.extend(notes)
        if f.excluded:
            warnings.append(f"{f.name} excluded: {f.excluded}")


def _holdout(res: TuneResult, prob: Problem, pool: Any) -> dict[str, Any]:
    """The best config flown on the held-out flights: constraints, J_f of the best and of
    the baseline, and the objective's improvement."""
    held = [f for f in res.flights if f.role == "holdout"]
    if not held:
        return {}
    out: dict[str, Any] = {"flights": [f.name for f in held],
                           "excluded": {f.name: f.excluded for f in held if f.excluded}}
    usable = [f for f in held if f.used]
    if res.best is None or not usable:
        out["note"] = ("no feasible best trial" if res.best is None
                       else "every held-out flight is excluded")
        return out
    tasks = []
    per: dict[str, Any] = {}
    for f in usable:
        try:
            cfg = prob.candidate(f, res.best.values)
        except QuadlogError as err:
            per[f.name] = {"violations": [f"the config rejects the best values: {err}"]}
            continue
        tasks.append(TrialTask(f"holdout-{f.name}", f.inputs, cfg, prob.estimator, f.limits,
                               prob.plant_hz, requirements_gamma(cfg), f.reference))
    by = {r.task_id: r for r in pool.run(tasks, run_trial_task)}
    best_s: list[float | None] = []
    base_s: list[float | None] = []
    for f in usable:
        if f.name in per:
            best_s.append(None)
            base_s.append(res.objective.flight_score(f.baseline, f.normalisers))
            continue
        fig = by[f"holdout-{f.name}"].figures
        sb = res.objective.flight_score(fig, f.normalisers)
        s0 = res.objective.flight_score(f.baseline, f.normalisers)
        best_s.append(sb)
        base_s.append(s0)
        per[f.name] = {"figures": fig, "violations": res.constraints.violations(fig),
                       "baseline_violations": res.constraints.violations(f.baseline),
                       "score": sb, "baseline_score": s0,
                       "improvement": _improvement(sb, s0)}
    ob, o0 = res.objective.combine(best_s), res.objective.combine(base_s)
    out.update({"per_flight": per, "objective": ob, "baseline_objective": o0,
                "improvement": _improvement(ob, o0),
                "constraints_broken": sum(len(p.get("violations", [])) for p in per.values())})
    return out


def _report_runs(res: TuneResult, f: Flight, estimator: str, plant_hz: float) -> None:
    """Re-fly the baseline and the best on one searched flight, keeping the traces (the
    report's charts; trials keep figures only)."""
    res.report_flight = f.name
    runs = [("baseline", f.config)]
    if res.best is not None:
        runs.append(("best", f.config.with_overrides(res.best_overrides(), source="best")))
    for name, cfg in runs:
        t = TrialTask(name, f.inputs, cfg, estimator, f.limits, plant_hz,
                      requirements_gamma(cfg))
        try:
            res.report_runs.append((name, fly(t).traces))
        except Exception as err:  # noqa: BLE001 - the report then says it has no chart
            res.warnings.append(f"report: the {name} re-flight on {f.name} failed: {err}")


def _write(res: TuneResult, out: Path | None, *, report: bool) -> None:
    if out is None:
        return
    from quadlog.tune.outputs import write_outputs

    write_outputs(res, out, report=report)


__all__ = ["SCHEMA", "TuneResult", "tune"]
