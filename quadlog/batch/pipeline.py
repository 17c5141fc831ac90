"""Pipeline files: which logs, which configs (base + named variants), which state sources.

A pipeline is a TOML file (format documented in docs/batch.md). Every relative path in it is
relative to the pipeline file's folder, so a pipeline can be run from any working directory.

```toml
title = "Gain change"
logs = ["logs/*.mcap",                 # globs; ** recurses
        {name = "logs/gust.mcap", expect = {safety = "fail"}}]  # an expected outcome
config = "base.toml"                   # optional base config (quadlog config TOML)
state_sources = ["logged"]             # one task per log x variant x state source
profile = "auto"                       # topic profile passed to replay
rate_hz = 0.0                          # 0: replay on the command stamps

[variants.paper]                       # a variant with no overrides = the base config
[variants.kp_up]
controller = { kp = 4.5 }              # sections of quadlog.config, validated
[variants.kp_up_closed_loop]
mode = "whatif"                        # re-fly the log closed loop with this candidate (one run
controller = { kp = 4.5 }              # per log, keyed <log>/<variant>/whatif); estimator =
                                       # "replayed-error" | "ideal" | "vision"

[outputs]
dir = "../reports/gain_change"         # where runs and the index go (default reports/<name>)
keep = ["summary.json", "report.html", "traces.parquet", "replay.mcap"]
columns = ["safety.min_clearance_m"]   # extra dotted summary keys shown in the index

[executor]
workers = 0                            # 0: one process per core
scheduler = ""                         # "tcp://host:8786": run on an existing Dask cluster

[simulate]                             # optional: make the logs first
scenarios = [{name = "sim_a", expect = {safety = "fail"}}, "sim_b"]
out = "../reports/logs"
format = "mcap"                        # bag | mcap | ros2
replay_config = "scenario"             # replay with the scenario's own config (or "base")

[regress]
tolerances = "gain_change_tolerances.toml"
baseline_variant = "paper"
```
"""

from __future__ import annotations

import fnmatch
import glob
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quadlog.config import Config, load_config, read_toml
from quadlog.errors import ConfigError

STATE_SOURCES = ("auto", "vision", "detections", "logged", "mocap")
SIM_FORMATS = {"mcap": ".mcap", "bag": ".bag", "ros2": ""}
OUTPUT_FILES = ("summary.json", "report.html", "traces.parquet", "replay.mcap")
DEFAULT_VARIANT = "base"
#: how a variant runs: an open-loop replay per state source, or one closed-loop what-if per log
MODES = ("replay", "whatif")
#: the what-if estimators (quadlog.whatif.reflight.ESTIMATORS)
WHATIF_ESTIMATORS = ("replayed-error", "ideal", "vision")
#: a what-if run's files, by the replay output they stand for in ``[outputs] keep``
WHATIF_FILES = {"summary.json": "whatif.json", "report.html": "report.html",
                "traces.parquet": "traces", "replay.mcap": "whatif.mcap"}

_TOP_KEYS = {"title", "logs", "config", "config_base", "state_sources", "profile", "rate_hz",
             "variants", "outputs", "executor", "simulate", "regress"}
_OUTPUT_KEYS = {"dir", "keep", "columns"}
_EXECUTOR_KEYS = {"workers", "scheduler"}
_SIM_KEYS = {"scenarios", "out", "format", "duration_s", "seed", "images", "estimator", "config",
             "replay_config"}
_REGRESS_KEYS = {"tolerances", "baseline_variant", "baseline"}


@dataclass(frozen=True)
class Variant:
    """A named config: the base config plus ``overrides`` ({section: {key: value}})."""

    name: str
    overrides: Mapping[str, Mapping[str, Any]]
    config: Config
    #: "replay" (one open-loop replay per state source) or "whatif" (one closed-loop re-flight
    #: of each log with this config as the candidate, against the flown config's re-flight)
    mode: str = "replay"
    #: the what-if's estimator (mode "whatif")
    estimator: str = "replayed-error"


@dataclass(frozen=True)
class SimulateStep:
    """[simulate]: run ``quadlog simulate`` for each scenario before the batch."""

    scenarios: tuple[str, ...]
    out_dir: Path
    format: str = "mcap"
    duration_s: float | None = None
    seed: int | None = None
    images: str | None = None
    estimator: str | None = None
    config: Path | None = None
    #: "scenario": replay each simulated log with the config its scenario flew (plus the
    #: variant's overrides); "base": with the pipeline's base config like any other log
    replay_config: str = "scenario"

    def log_path(self, scenario: str) -> Path:
        """Where the simulated log of ``scenario`` is written (``ros2`` logs are folders)."""
        stem = Path(scenario).stem if scenario.endswith(".toml") else scenario
        return self.out_dir / f"{stem}{SIM_FORMATS[self.format]}"


@dataclass(frozen=True)
class Pipeline:
    """A parsed, validated pipeline. ``base_dir`` is the folder relative paths refer to."""

    path: Path | None
    base_dir: Path
    title: str
    log_patterns: tuple[str, ...]
    base_config_path: Path | None
    variants: tuple[Variant, ...]
    state_sources: tuple[str, ...]
    out_dir: Path
    keep: tuple[str, ...] = OUTPUT_FILES
    columns: tuple[str, ...] = ()
    profile: str = "auto"
    rate_hz: float | None = None
    workers: int = 0
    scheduler: str | None = None
    simulate: SimulateStep | None = None
    tolerances: Path | None = None
    baseline_variant: str | None = None
    baseline: Path | None = None
    extra_logs: tuple[Path, ...] = field(default_factory=tuple)
    #: expected outcomes: log pattern (as written, relative to ``base_dir``) or simulated
    #: log path -> {verdict: "pass" | "fail" | "n/a"} (see :func:`parse_entries`)
    expect: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    #: what ``config`` and the variants are applied on: "flown" (each log's flown config:
    #: its scenario's, or its /sim/config; the defaults when it has none) or "defaults"
    config_base: str = "flown"
    #: the command line's --topic / --camera-info as (flag, {section: {key: value}}), applied
    #: last on every run's config
    flag_overrides: tuple[tuple[str, Mapping[str, Any]], ...] = ()
    #: the analysis window of every replay: (--from, --to, --whole-log) as the replay takes
    #: them (quadlog.replay.phases; default: the airborne window)
    window: tuple[str | None, str | None, bool] = (None, None, False)

    def expect_for(self, log_path: str | Path) -> dict[str, str]:
        """The expected outcomes of one log (empty: none declared). A log matching several
        entries gets them merged, later entries winning."""
        key = os.path.normpath(str(log_path))
        out: dict[str, str] = {}
        for pat, exp in self.expect.items():
            full = pat if os.path.isabs(pat) else str(self.base_dir / pat)
            full = os.path.normpath(full)
            if key == full or (glob.has_magic(full) and fnmatch.fnmatch(key, full)):
                out.update(exp)
        return out

    def resolve_logs(self) -> list[Path]:
        """Expand the log globs (sorted, de-duplicated) plus the simulated logs.

        A folder without metadata.yaml that holds logs gives each of them (one row per log).
        A path that exists is used as given, even when it holds glob characters
        (``fl[1].mcap``); else a pattern with wildcards that matches is expanded; else the path
        is kept, so that a missing log shows up in the index as a failed row ("not found")
        instead of silently vanishing from the batch.
        """
        out: list[Path] = []
        seen: set[str] = set()

        def add(p: Path) -> None:
            key = os.path.normpath(str(p))
            if key not in seen:
                seen.add(key)
                out.append(Path(key))

        if self.simulate is not None:
            for sc in self.simulate.scenarios:
                add(self.simulate.log_path(sc))
        for pat in self.log_patterns:
            full = pat if os.path.isabs(pat) else str(self.base_dir / pat)
            # a path that exists is used as given (a log named fl[1].mcap is not a pattern);
            # else one with wildcards that matches is expanded; else it is a failed row
            hits = [] if os.path.exists(full) or not glob.has_magic(full) else [
                h for h in sorted(glob.glob(full, recursive=True)) if _looks_like_log(Path(h))]
            for hit in hits or [full]:
                for log in _logs_of(Path(hit)):
                    add(log)
        for p in self.extra_logs:
            for log in _logs_of(p):
                add(log)
        return out


def _logs_of(p: Path) -> list[Path]:
    """A folder of logs without metadata.yaml (not a rosbag2 folder): each log it holds, one
    row each (quadlog.bagio.logset.logs_in_folder; the logs of one folder are several
    flights, never one merged log); else the path itself."""
    from quadlog.bagio.logset import is_rosbag2_folder, logs_in_folder

    if p.is_dir() and not is_rosbag2_folder(p):
        return logs_in_folder(p) or [p]
    return [p]


def _looks_like_log(p: Path) -> bool:
    """Glob hits that are logs: files, or ROS 2 bag folders (they hold a metadata.yaml)."""
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return not p.name.endswith((".sim.json", ".json", ".toml"))


def _check_keys(d: Mapping[str, Any], allowed: set[str], where: str, path: str) -> None:
    for k in d:
        if k not in allowed:
            raise ConfigError(f"unknown key {k!r}; known keys: {', '.join(sorted(allowed))}",
                              path=path, key=f"{where}{k}" if where else k)


#: what an expectation may name, and the outcomes it may expect
EXPECT_VERDICTS = ("overall", "commands_match", "safety", "observer_bound", "tracking_converged",
                   "plausibility")
EXPECT_VALUES = ("pass", "fail", "n/a")


def parse_entries(v: Any, key: str, path: str
                  ) -> tuple[tuple[str, ...], dict[str, dict[str, str]]]:
    """A list of entries, each a plain string or a table ``{name = "sim_a", expect =
    {safety = "fail"}}``: (the names, {name: expectations}). ConfigError (exit 2) naming the
    key on anything else, an unknown verdict or an outcome other than pass / fail / n/a."""
    if isinstance(v, (str, Mapping)):
        v = [v]
    if not isinstance(v, list):
        raise ConfigError(f"must be a string or a list of strings / {{name, expect}} tables, "
                          f"got {v!r}", path=path, key=key)
    names: list[str] = []
    expect: dict[str, dict[str, str]] = {}
    for i, e in enumerate(v):
        where = f"{key}[{i}]"
        if isinstance(e, str):
            names.append(e)
            continue
        if not isinstance(e, Mapping):
            raise ConfigError(f"must be a string or a {{name, expect}} table, got {e!r}",
                              path=path, key=where)
        _check_keys(e, {"name", "expect"}, where + ".", path)
        name = e.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError("needs name = \"...\" (a string)", path=path, key=where)
        exp = e.get("expect", {})
        if not isinstance(exp, Mapping):
            raise ConfigError(f"must be a table like {{safety = \"fail\"}}, got {exp!r}",
                              path=path, key=where + ".expect")
        for vk, vv in exp.items():
            if vk not in EXPECT_VERDICTS:
                raise ConfigError(f"{vk!r} is not a verdict; expect one of "
                                  f"{', '.join(EXPECT_VERDICTS)}", path=path,
                                  key=f"{where}.expect")
            if vv not in EXPECT_VALUES:
                raise ConfigError(f"= {vv!r} is not an outcome; allowed: "
                                  f"{', '.join(EXPECT_VALUES)}", path=path,
                                  key=f"{where}.expect.{vk}")
        names.append(name)
        if exp:
            expect[name] = {str(k): str(x) for k, x in exp.items()}
    return tuple(names), expect


def _str_list(v: Any, key: str, path: str) -> tuple[str, ...]:
    if isinstance(v, str):
        return (v,)
    if isinstance(v, list) and all(isinstance(x, str) for x in v):
        return tuple(v)
    raise ConfigError(f"must be a string or a list of strings, got {v!r}", path=path, key=key)


def _rel(base: Path, v: str) -> Path:
    p = Path(os.path.expanduser(v))
    return Path(os.path.normpath(p if p.is_absolute() else base / p))


def _state_sources(v: Any, key: str, path: str) -> tuple[str, ...]:
    srcs = _str_list(v, key, path)
    if not srcs:
        raise ConfigError("must name at least one state source", path=path, key=key)
    for s in srcs:
        if s not in STATE_SOURCES:
            raise ConfigError(f"= {s!r} is not allowed; allowed: {', '.join(STATE_SOURCES)}",
                              path=path, key=key)
    return tuple(dict.fromkeys(srcs))


def build_variants(base_config: Path | None, raw: Mapping[str, Any] | None,
                   path: str) -> tuple[Variant, ...]:
    """Validate every variant now (a typo in a gain must fail before any work starts)."""
    base = load_config(base_config)
    if not raw:
        return (Variant(DEFAULT_VARIANT, {}, base),)
    out = []
    for name, ov in raw.items():
        if not isinstance(ov, Mapping):
            raise ConfigError("must be a table of config sections", path=path,
                              key=f"variants.{name}")
        if not name or any(c in name for c in "/\\:") or name.startswith("."):
            raise ConfigError("variant names must not contain / \\ : or start with '.'",
                              path=path, key=f"variants.{name}")
        ov = dict(ov)
        has_est = "estimator" in ov
        mode = ov.pop("mode", "replay")
        est = ov.pop("estimator", "replayed-error")
        if mode not in MODES:
            raise ConfigError(f"= {mode!r} is not allowed; allowed: {', '.join(MODES)}",
                              path=path, key=f"variants.{name}.mode")
        if est not in WHATIF_ESTIMATORS or (mode != "whatif" and has_est):
            raise ConfigError(f"= {est!r} is not allowed; allowed (mode = 'whatif'): "
                              f"{', '.join(WHATIF_ESTIMATORS)}", path=path,
                              key=f"variants.{name}.estimator")
        cfg = base.with_overrides(ov, source=f"{path} [variants.{name}]") if ov else base
        out.append(Variant(name, _plain(ov), cfg, mode, est))
    return tuple(out)


def _plain(v: Any) -> Any:
    """TOML tables as plain dicts (picklable, JSON-able)."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def load_pipeline(path: str | Path) -> Pipeline:
    """Read and validate a pipeline TOML. Any problem is a one-line ConfigError (exit 2)."""
    p = Path(path)
    data = read_toml(p)
    sp = str(p)
    base = p.resolve().parent
    _check_keys(data, _TOP_KEYS, "", sp)

    logs, expect = parse_entries(data.get("logs", []), "logs", sp)
    cfg_path = _rel(base, data["config"]) if data.get("config") else None
    if cfg_path is not None and not cfg_path.is_file():
        raise ConfigError(f"base config {cfg_path} does not exist", path=sp, key="config")
    variants_raw = data.get("variants")
    if variants_raw is not None and not isinstance(variants_raw, Mapping):
        raise ConfigError("must be a table of [variants.NAME] tables", path=sp, key="variants")
    variants = build_variants(cfg_path, variants_raw, sp)
    cbase = data.get("config_base", "flown")
    if cbase not in ("flown", "defaults"):
        raise ConfigError(f"= {cbase!r} is not allowed; allowed: 'flown', 'defaults'", path=sp,
                          key="config_base")
    sources = _state_sources(data.get("state_sources", ["auto"]), "state_sources", sp)
    profile = data.get("profile", "auto")
    if not isinstance(profile, str):
        raise ConfigError(f"must be a string, got {profile!r}", path=sp, key="profile")
    rate = data.get("rate_hz")
    if rate is not None and (isinstance(rate, bool) or not isinstance(rate, (int, float))
                             or rate < 0):
        raise ConfigError(f"must be a number >= 0, got {rate!r}", path=sp, key="rate_hz")

    outputs = data.get("outputs", {})
    _check_keys(outputs, _OUTPUT_KEYS, "outputs.", sp)
    # default like `quadlog replay`'s: reports/<name> under the current folder
    out_dir = _rel(base, outputs["dir"]) if outputs.get("dir") else Path.cwd() / "reports" / p.stem
    keep = _str_list(outputs.get("keep", list(OUTPUT_FILES)), "outputs.keep", sp)
    for k in keep:
        if k not in OUTPUT_FILES:
            raise ConfigError(f"= {k!r} is not an output; outputs are {', '.join(OUTPUT_FILES)}",
                              path=sp, key="outputs.keep")
    if "summary.json" not in keep:
        keep = ("summary.json", *keep)  # the index and the cache are built from it
    columns = _str_list(outputs.get("columns", []), "outputs.columns", sp)

    ex = data.get("executor", {})
    _check_keys(ex, _EXECUTOR_KEYS, "executor.", sp)
    workers = ex.get("workers", 0)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError(f"must be an integer >= 0 (0: one per core), got {workers!r}",
                          path=sp, key="executor.workers")
    scheduler = ex.get("scheduler") or None
    if scheduler is not None and not isinstance(scheduler, str):
        raise ConfigError("must be a string like 'tcp://host:8786'", path=sp,
                          key="executor.scheduler")

    sim = None
    if "simulate" in data:
        sim, sim_expect = _simulate_step(data["simulate"], base, sp)
        for sc, exp in sim_expect.items():  # keyed by the log the scenario writes
            expect[str(sim.log_path(sc))] = exp
    if not logs and sim is None:
        raise ConfigError("names no logs: give logs = [...] globs or a [simulate] step",
                          path=sp, key="logs")

    reg = data.get("regress", {})
    _check_keys(reg, _REGRESS_KEYS, "regress.", sp)
    tol = _rel(base, reg["tolerances"]) if reg.get("tolerances") else None
    bvar = reg.get("baseline_variant") or None
    if bvar is not None and bvar not in {v.name for v in variants}:
        raise ConfigError(f"= {bvar!r} is not a variant of this pipeline",
                          path=sp, key="regress.baseline_variant")
    bdir = _rel(base, reg["baseline"]) if reg.get("baseline") else None

    return Pipeline(path=p, base_dir=base, title=str(data.get("title", p.stem)),
                    log_patterns=logs, base_config_path=cfg_path, variants=variants,
                    state_sources=sources, out_dir=out_dir, keep=keep, columns=columns,
                    profile=profile, rate_hz=float(rate) if rate else None, workers=workers,
                    scheduler=scheduler, simulate=sim, tolerances=tol, baseline_variant=bvar,
                    baseline=bdir, expect=expect, config_base=cbase)


def _simulate_step(raw: Any, base: Path, sp: str
                   ) -> tuple[SimulateStep, dict[str, dict[str, str]]]:
    if not isinstance(raw, Mapping):
        raise ConfigError("must be a table", path=sp, key="simulate")
    _check_keys(raw, _SIM_KEYS, "simulate.", sp)
    scen, expect = parse_entries(raw.get("scenarios", []), "simulate.scenarios", sp)
    if not scen:
        raise ConfigError("must name at least one scenario", path=sp, key="simulate.scenarios")
    fmt = raw.get("format", "mcap")
    if fmt not in SIM_FORMATS:
        raise ConfigError(f"= {fmt!r} is not allowed; allowed: {', '.join(SIM_FORMATS)}",
                          path=sp, key="simulate.format")
    # a scenario given as a path is relative to the pipeline; a bare name is the simulator's
    scen = tuple(str(_rel(base, s)) if s.endswith(".toml") else s for s in scen)
    stems = [Path(s).stem for s in scen]
    if len(set(stems)) != len(stems):
        raise ConfigError("two scenarios would write the same log name", path=sp,
                          key="simulate.scenarios")
    dur = raw.get("duration_s")
    if dur is not None and (isinstance(dur, bool) or not isinstance(dur, (int, float))
                            or dur <= 0):
        raise ConfigError(f"must be a number > 0, got {dur!r}", path=sp, key="simulate.duration_s")
    seed = raw.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ConfigError(f"must be an integer, got {seed!r}", path=sp, key="simulate.seed")
    for k in ("images", "estimator"):
        if k in raw and not isinstance(raw[k], str):
            raise ConfigError(f"must be a string, got {raw[k]!r}", path=sp, key=f"simulate.{k}")
    cfg = _rel(base, raw["config"]) if raw.get("config") else None
    if cfg is not None and not cfg.is_file():
        raise ConfigError(f"config {cfg} does not exist", path=sp, key="simulate.config")
    rc = raw.get("replay_config", "scenario")
    if rc not in ("scenario", "base"):
        raise ConfigError(f"= {rc!r} is not allowed; allowed: 'scenario', 'base'", path=sp,
                          key="simulate.replay_config")
    return SimulateStep(scenarios=scen, out_dir=_rel(base, raw.get("out", "logs")), format=fmt,
                        duration_s=float(dur) if dur is not None else None, seed=seed,
                        images=raw.get("images"), estimator=raw.get("estimator"), config=cfg,
                        replay_config=rc), expect


def adhoc_pipeline(logs: Sequence[str | Path], *, config: str | Path | None = None,
                   out_dir: str | Path | None = None,
                   state_sources: Sequence[str] = ("auto",), profile: str = "auto",
                   rate_hz: float | None = None, workers: int = 0,
                   scheduler: str | None = None, config_base: str = "flown") -> Pipeline:
    """A pipeline from command-line arguments: ``quadlog batch LOG... [--config FILE]``."""
    cfg_path = Path(config) if config is not None else None
    srcs = _state_sources(list(state_sources), "--state-source", "the command line")
    return Pipeline(path=None, base_dir=Path.cwd(), title="quadlog batch",
                    log_patterns=tuple(str(x) for x in logs), base_config_path=cfg_path,
                    variants=build_variants(cfg_path, None, "the command line"),
                    state_sources=srcs, out_dir=Path(out_dir or "reports/batch"),
                    profile=profile, rate_hz=rate_hz, workers=workers, scheduler=scheduler,
                    config_base=config_base)
