"""The replay's results: :class:`Summary` (summary.json, schema ``quadlog.summary/4``) and
:class:`ReplayResult` (the summary, the traces, and the files written)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

SCHEMA = "quadlog.summary/4"
#: the summary schemas this quadlog reads: /2 added config_base, the per-key config_sources
#: and the [requirements] (judged thresholds) section; /3 measures tracking.position_rmse_m,
#: position_max_m and position_true_rmse_m against the reachable reference (the CBF-feasible
#: s_d', the APF's settled mean), the raw s_d's under *_sd_m (quadlog.batch.regress compares
#: an older baseline by the figure's meaning); /4 adds mocap_clock (the what-if's mocap clock
#: fit), and the figures against the mocap truth are on the clock its rule sets (the same
#: figures as /3 where it removes nothing)
READ_SCHEMAS = ("quadlog.summary/1", "quadlog.summary/2", "quadlog.summary/3", SCHEMA)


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
    #: the commands against the mixer's attainable set (quadlog.metrics.feasibility)
    feasibility: dict[str, Any] = field(default_factory=dict)
    #: the replayed internal states against their physical bounds (state_divergence)
    divergence: dict[str, Any] = field(default_factory=dict)
    #: how much of the flight the figures cover: {"steps", "grid_steps", "share", "stopped"}
    #: ("stopped": why the replay stopped before the end, else None)
    coverage: dict[str, Any] | None = None
    #: where every config key came from: ``section.key`` -> a user's file or flag, "log" (the
    #: flown config of the log), or "defaults" (quadlog.config_overlay.key_sources)
    config_sources: dict[str, Any] | None = None
    #: the base the -c files were applied on: "flown", "defaults", "defaults (no flown
    #: config)", "<Config>" (quadlog.replay.configs.resolve_config)
    config_base: str | None = None
    #: keys of the log's /sim/config not taken (tolerances, worker counts, requirements ...)
    config_log_ignored: list[str] | None = None
    #: what the verdicts judged against and what the flown controller used
    #: (quadlog.metrics.requirements.Requirements.to_dict)
    requirements: dict[str, Any] | None = None
    #: the span the figures and verdicts are judged on, seconds from the log start:
    #: {"start_s", "end_s", "rule"} (quadlog.metrics.phases.Window)
    window: dict[str, Any] | None = None
    #: the flight phases (quadlog.metrics.phases.FlightPhases.to_dict)
    phases: dict[str, Any] | None = None
    #: the mocap clock fit, the what-if's (quadlog.replay.clock): {"fit_s", "sigma_s",
    #: "removed_s", "rule", "applied_to"} (schema /4)
    mocap_clock: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        from quadlog.errors import data_loss

        d = asdict(self)
        # the warnings that say data the flight recorded was not read (quadlog.errors.DataLoss)
        d["data_loss"] = data_loss(self.warnings)
        from quadlog.geometry.so3 import PAPER_FRAMES

        d["frames"] = dict(PAPER_FRAMES)  # every figure's frame (replay.mcap: ENU, its record)
        order = ["schema", "quadlog_version", "created_utc", "log", "config", "config_hash",
                 "state_source", "frames", "n_steps", "rate_hz", "commands", "safety", "observer",
                 "tracking", "feasibility", "divergence", "verdicts", "skipped", "warnings",
                 "data_loss"]
        if self.coverage is not None:
            order.insert(order.index("verdicts"), "coverage")
        for k in ("requirements", "config_log_ignored", "config_sources", "config_base"):
            if getattr(self, k) is not None:
                order.insert(order.index("config_hash") + 1, k)
        if self.window is not None:
            order.insert(order.index("n_steps"), "window")
        if self.phases is not None:
            order.insert(order.index("n_steps"), "phases")
        if self.mocap_clock is not None:
            order.insert(order.index("commands"), "mocap_clock")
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
        #: why the replay stopped before the end of the log (None: it ran to the end); the
        #: CLI exits 2 then: the input could not be fully used
        self.stopped: str | None = None
        #: a result file that could not be written (the CLI exits 2, naming it)
        self.write_error: str | None = None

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
