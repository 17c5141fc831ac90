"""The search of ``quadlog tune``: trials (one candidate config re-flown on every searched
flight), their evaluation through the shared executor, the resume store, and the optimisers.

A trial's candidate is each flight's flown config with the searched keys set to the trial's
values (a value set the config rejects makes an infeasible trial with the reason). Its
re-flights run as tasks of :class:`quadlog.executor.TaskPool`: local processes (one per core)
or a Dask cluster; a task returns the re-flight's compact figures only
(:func:`quadlog.tune.constraints.flight_figures`), never its traces.

Resume: every re-flight's figures are appended to ``DIR/trials.jsonl`` under a key of the
flight (its log's path, size and change time, the estimator, the flown config) and the
candidate config's hash. The optimisers are seeded and ask for a fixed number of trials at a
time (``batch``, whatever the worker count), so a rerun with the same inputs asks for the same
trials in the same order: those already in the store are not flown again.

Optimisers (docs/tune.md "Choosing the optimiser"):

* ``tpe`` (default): Optuna's TPE sampler, ask/tell, constrained (the constraint violations
  of each trial are told with it), ``constant_liar`` so that a batch asked before its results
  spreads out, started from a seeded Latin hypercube (its startup trials);
* ``de``: scipy's differential evolution on the unit cube (choices by equal shares,
  log-scaled ranges on their log), population evaluated a generation at a time, infeasible
  trials scored by a penalty above every feasible one.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quadlog.config import Config, config_hash
from quadlog.errors import QuadlogError
from quadlog.tune.constraints import Constraints, flight_figures, requirements_gamma
from quadlog.tune.flights import Flight
from quadlog.tune.objective import Objective
from quadlog.tune.space import Space, unit_to_value

OPTIMIZERS = ("tpe", "de")
DEFAULT_BATCH = 8
STORE = "trials.jsonl"
#: modules the executor's forkserver imports once for the trial workers
PRELOAD = ("quadlog.tune.search", "quadlog.whatif.reflight", "quadlog.controllers.stack",
           "quadlog.whatif.figures")
#: the penalty floor of an infeasible trial for differential evolution (feasible scores are
#: normalised: the baseline scores the sum of the weights)
PENALTY = 1e3
#: the constraint values told to Optuna (Trial.constraint_values)
CONSTRAINT_NAMES = ("clearance_shortfall_m", "inside_shortfall", "diverged_or_unsettled")


# ---------------------------------------------------------------------------------------------
# one re-flight of a trial (run in the executor's workers)


@dataclass(frozen=True)
class TrialTask:
    task_id: str
    inputs: Any  # quadlog.whatif.reflight.ReflightInputs
    config: Config
    estimator: str
    limits: bool
    plant_hz: float
    gamma_req: float
    #: the baseline's tracking reference (kind, s_ref) the figures are measured against
    reference: tuple[str, tuple[float, ...]] | None = None

    def failed(self, reason: str, elapsed_s: float = 0.0) -> FlightOutcome:
        return FlightOutcome(self.task_id, "failed", {"status": "failed", "detail": reason},
                             reason, elapsed_s)


@dataclass
class FlightOutcome:
    task_id: str
    status: str  # "ok" (flown: completed or diverged) | "failed" (could not run)
    figures: dict[str, Any]
    reason: str | None = None
    elapsed_s: float = 0.0


def fly(task: TrialTask) -> Any:
    """The re-flight of one task (quadlog.whatif.reflight.Reflight)."""
    from quadlog.whatif.reflight import reflight

    return reflight(task.inputs, task.config, name=task.task_id, estimator=task.estimator,
                    actuator_limits=task.limits, plant_hz=task.plant_hz)


def run_trial_task(task: TrialTask) -> FlightOutcome:
    """Fly one task and keep its figures; an exception is a failed outcome with its reason."""
    from quadlog.executor import error_reason

    t0 = time.perf_counter()
    try:
        r = fly(task)
        figs = flight_figures(r.traces, task.config, task.gamma_req, r.status,
                              r.diverged_t_s, r.diverged_detail, task.reference)
        return FlightOutcome(task.task_id, "ok", figs, None, time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - one re-flight's failure must not stop the others
        return task.failed(error_reason(err), time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# trials


@dataclass
class Trial:
    number: int
    values: dict[str, Any]
    status: str = "flown"  # "flown" | "rejected" (the config refused the values)
    reason: str | None = None
    flights: dict[str, dict[str, Any]] = field(default_factory=dict)
    violations: dict[str, list[str]] = field(default_factory=dict)
    scores: dict[str, float | None] = field(default_factory=dict)
    objective: float | None = None
    clearance_m: float | None = None  # the worst flight's min true clearance vs gamma [m]
    flown: int = 0  # re-flights flown now (the others came from the store)

    @property
    def feasible(self) -> bool:
        return (self.status == "flown" and self.objective is not None
                and not any(self.violations.values()))

    def to_dict(self) -> dict[str, Any]:
        return {"number": self.number, "values": self.values, "status": self.status,
                "reason": self.reason, "feasible": self.feasible,
                "objective": self.objective, "clearance_m": self.clearance_m,
                "scores": self.scores, "violations": self.violations,
                "resumed": self.status == "flown" and self.flown == 0,
                "flights": self.flights}

    def constraint_values(self, cons: Constraints) -> list[float]:
        """Optuna's constraint values (<= 0 feasible): the clearance shortfall [m], the
        attainable-share shortfall, and the number of flights that diverged or never
        settled (or 1 for a trial that could not fly)."""
        if self.status != "flown" or not self.flights:
            return [1.0, 1.0, 1.0]
        figs = list(self.flights.values())
        clr = [f.get("min_clearance_req_m") for f in figs]
        ins = [f.get("inside_fraction") for f in figs]
        bad = sum(1 for f in figs if f.get("status") != "ok"
                  or f.get("settling_time_s") is None)
        c_short = max((cons.margin_m - c if c is not None else 1.0) for c in clr)
        i_short = max((cons.min_inside - i if i is not None else 1.0) for i in ins)
        return [float(c_short), float(i_short), float(bad)]


class Store:
    """The resume store: ``DIR/trials.jsonl``, one line per re-flight (key, figures)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.data: dict[str, dict[str, Any]] = {}
        self.skipped = 0
        if path is not None and path.is_file():
            for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
                try:
                    row = json.loads(line)
                    self.data[str(row["key"])] = dict(row["figures"])
                except (ValueError, KeyError, TypeError):
                    self.skipped += 1  # a line cut by a kill: flown again

    def get(self, key: str) -> dict[str, Any] | None:
        return self.data.get(key)

    def add(self, rows: Sequence[tuple[str, dict[str, Any]]]) -> None:
        for k, v in rows:
            self.data[k] = v
        if self.path is None or not rows:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a", encoding="utf-8") as fh:
                for k, v in rows:
                    fh.write(json.dumps({"key": k, "figures": v}, default=_jsonable) + "\n")
        except OSError as err:
            raise QuadlogError(f"cannot write the resume store: {err.strerror or err}",
                               path=self.path) from None


def _jsonable(v: Any) -> Any:
    import numpy as np

    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(type(v).__name__)


def _clean(v: Any) -> Any:
    """A space value as JSON and TOML write it (numpy scalars to Python)."""
    if hasattr(v, "item"):
        v = v.item()
    return v


@dataclass
class Problem:
    """What a trial is evaluated against: the searched flights, the space, the objective and
    the constraints, the executor (``pool``) and the resume store."""

    flights: list[Flight]
    space: Space
    objective: Objective
    constraints: Constraints
    estimator: str
    plant_hz: float
    pool: Any  # quadlog.executor.TaskPool
    store: Store
    bar: Any = None
    trials: list[Trial] = field(default_factory=list)

    def candidate(self, f: Flight, values: dict[str, Any]) -> Config:
        return f.config.with_overrides(self.space.overrides(values), source="quadlog tune")

    def evaluate(self, batch: Sequence[dict[str, Any]]) -> list[Trial]:
        """Fly every trial of ``batch`` on every flight (those not in the store), in one round
        of the pool; the trials, numbered in order after the ones before."""
        from quadlog.executor import error_reason

        out: list[Trial] = []
        tasks: list[TrialTask] = []
        where: dict[str, tuple[Trial, Flight, str]] = {}
        for values in batch:
            tr = Trial(len(self.trials) + len(out), {k: _clean(v) for k, v in values.items()})
            out.append(tr)
            cfgs: dict[str, Config] = {}
            try:
                for f in self.flights:
                    cfgs[f.name] = self.candidate(f, tr.values)
            except QuadlogError as err:
                tr.status, tr.reason = "rejected", f"the config rejects it: {error_reason(err)}"
                continue
            for f in self.flights:
                cfg = cfgs[f.name]
                key = hashlib.sha256(f"{f.key}|{config_hash(cfg)}".encode()).hexdigest()[:24]
                hit = self.store.get(key)
                if hit is not None:
                    tr.flights[f.name] = hit
                    continue
                tid = f"t{tr.number}-{f.name}"
                where[tid] = (tr, f, key)
                tasks.append(TrialTask(tid, f.inputs, cfg, self.estimator, f.limits,
                                       self.plant_hz, requirements_gamma(cfg), f.reference))
        if self.bar is not None:
            self.bar.expect(len(tasks))
        results = self.pool.run(tasks, run_trial_task, bar=self.bar) if tasks else []
        rows = []
        for res in results:
            tr, f, key = where[res.task_id]
            tr.flights[f.name] = res.figures
            tr.flown += 1
            if res.status == "ok":  # a failure to run is not stored: it is retried
                rows.append((key, res.figures))
        self.store.add(rows)
        for tr in out:
            self._score(tr)
        self.trials.extend(out)
        if self.bar is not None:
            self.bar.trials_done(self.trials)
        return out

    def _score(self, tr: Trial) -> None:
        if tr.status != "flown":
            return
        tr.flights = {f.name: tr.flights[f.name] for f in self.flights}
        for f in self.flights:
            fig = tr.flights[f.name]
            tr.violations[f.name] = self.constraints.violations(fig)
            tr.scores[f.name] = self.objective.flight_score(fig, f.normalisers)
        tr.objective = self.objective.combine([tr.scores[f.name] for f in self.flights])
        clr = [fig.get("min_clearance_req_m") for fig in tr.flights.values()]
        tr.clearance_m = (None if any(c is None for c in clr)
                          else float(min(c for c in clr if c is not None)))


def best_trial(trials: Sequence[Trial]) -> Trial | None:
    """The feasible trial with the lowest objective (the earliest among equals)."""
    ok = [t for t in trials if t.feasible]
    return min(ok, key=lambda t: (t.objective, t.number)) if ok else None


# ---------------------------------------------------------------------------------------------
# optimisers


def run_search(problem: Problem, optimizer: str, n_trials: int, seed: int,
               batch: int = DEFAULT_BATCH) -> list[Trial]:
    """Run ``n_trials`` trials with ``optimizer`` ("tpe" | "de"), seeded."""
    if optimizer == "tpe":
        return _tpe(problem, n_trials, seed, batch)
    if optimizer == "de":
        return _de(problem, n_trials, seed, batch)
    raise ValueError(optimizer)


def _distributions(space: Space) -> dict[str, Any]:
    import optuna

    d: dict[str, Any] = {}
    for p in space.params:
        if p.choices is not None:
            d[p.key] = optuna.distributions.CategoricalDistribution(list(p.choices))
        elif p.integer:
            d[p.key] = optuna.distributions.IntDistribution(int(p.low or 0), int(p.high or 0),
                                                            log=p.log)
        else:
            d[p.key] = optuna.distributions.FloatDistribution(float(p.low or 0.0),
                                                              float(p.high or 0.0), log=p.log)
    return d


def _tpe(problem: Problem, n_trials: int, seed: int, batch: int) -> list[Trial]:
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    cons = problem.constraints
    n_start = min(n_trials, max(4, min(10, n_trials // 5)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        sampler = optuna.samplers.TPESampler(
            seed=seed, multivariate=True, constant_liar=True, n_startup_trials=n_start)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    dists = _distributions(problem.space)
    for values in _start(problem.space, n_start, seed):
        study.enqueue_trial(values, skip_if_exists=False)
    done: list[Trial] = []
    while len(done) < n_trials:
        k = min(batch, n_trials - len(done))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            asked = [study.ask(dists) for _ in range(k)]
        trials = problem.evaluate([{key: t.params[key] for key in dists} for t in asked])
        for ot, tr in zip(asked, trials, strict=True):
            for name, v in zip(CONSTRAINT_NAMES, tr.constraint_values(cons), strict=True):
                ot.set_constraint(name, v)
            value = tr.objective if tr.objective is not None else PENALTY
            study.tell(ot, float(value))
        done.extend(trials)
    return done


def _start(space: Space, n: int, seed: int) -> list[dict[str, Any]]:
    """TPE's start: ``n`` points of a seeded Latin hypercube over the space (each key's range
    cut in ``n`` equal shares, one point in each; docs/tune.md "Choosing the optimiser"),
    instead of independent random draws, which leave parts of a range unvisited."""
    from scipy.stats import qmc

    if n < 1:
        return []
    pts = qmc.LatinHypercube(d=len(space.params), seed=seed).random(n)
    return [{p.key: _clean(unit_to_value(p, u[i])) for i, p in enumerate(space.params)}
            for u in pts]


def _de(problem: Problem, n_trials: int, seed: int, batch: int) -> list[Trial]:
    import numpy as np
    from scipy.optimize import differential_evolution

    params = problem.space.params
    dim = len(params)
    # a population of about one batch (at least 5 per dimension), generations to the budget
    popsize = max(5, math.ceil(batch / dim))
    pop = popsize * dim
    maxiter = max(0, n_trials // pop - 1)
    done: list[Trial] = []
    cons = problem.constraints

    def penalty(tr: Trial) -> float:
        if tr.feasible and tr.objective is not None:
            return float(tr.objective)
        return PENALTY + float(sum(max(0.0, c) for c in tr.constraint_values(cons)))

    def mapper(_fn: Callable[[Any], float], xs: Any) -> list[float]:
        pts = [np.asarray(x, dtype=float) for x in xs]
        trials = problem.evaluate([{p.key: unit_to_value(p, u[i]) for i, p in enumerate(params)}
                                   for u in pts])
        done.extend(trials)
        return [penalty(t) for t in trials]

    differential_evolution(lambda x: 0.0, [(0.0, 1.0)] * dim, popsize=popsize,
                           maxiter=maxiter, seed=seed, workers=mapper, updating="deferred",
                           polish=False, init="latinhypercube", tol=0.0, atol=0.0)
    return done
