"""Regression checks: compare a candidate's summaries against a baseline's, per metric.

Results folders are batch outputs (index.json) or baselines written by ``quadlog baseline
update`` (manifest.json). Entries are matched on (log id, variant, state source); with
``baseline_variant`` every candidate variant of a log is compared with that one baseline variant
(a gain change against the paper's gains on the same logs).

Tolerances (TOML, docs/batch.md)::

    [metrics."safety.min_clearance_m"]
    direction = "higher_is_better"   # higher_is_better | lower_is_better | both | equal
    abs = 0.02                       # allowed change (one-sided: worsening) in the metric's unit
    rel = 0.05                       # ... as a fraction of |baseline|

    scale = "commands.thrust.rms_N"  # optional: rel is a fraction of this metric's baseline
    sources = ["logged"]             # optional: only runs of these state sources

    [verdicts]
    no_new_failures = true           # a verdict that passed in the baseline must not fail
                                     # (nor become "diverged" or "partial")

Without a tolerance file the documented defaults apply (DEFAULT_TOLERANCES_TOML).

The allowed change is ``max(abs, rel * |baseline|)`` (either given alone is that one; neither:
0, i.e. no worsening at all). One-sided directions only fail on a worsening: an improvement of
any size passes.

What-if runs (``mode = "whatif"`` variants, whatif.json ``quadlog.whatif/1``) are gated inside
their own run: the candidate's figures against the baseline re-flight of the same log in the
same what-if (not against the logged flight, nor a stored baseline), so that the model error of
the counterfactual cancels. The tolerance file names what-if metrics (a run's dotted keys:
``safety.min_clearance_true_m``, ``tracking.settling_time_s``, ``effort.saturated_fraction``).
A "diverged" or "partial" verdict counts as a failure when the baseline's passed.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any
from xml.sax.saxutils import quoteattr

from quadlog import __version__
from quadlog.batch.ids import RUN_ID_RULE, migrate_rows
from quadlog.batch.index import VERDICTS, get_dotted, read_index, verdict_status
from quadlog.config import read_toml
from quadlog.errors import ConfigError, QuadlogError, UsageError

if TYPE_CHECKING:
    from rich.console import JustifyMethod

BASELINE_SCHEMA = "quadlog.baseline/1"
WHATIF_SCHEMA = "quadlog.whatif/1"
#: verdict statuses that fail a gate when the baseline's verdict passed
FAILING = ("fail", "diverged", "partial")
#: the statuses that count as a pass (quadlog.metrics.verdicts.PASSING)
PASSING = ("pass", "pass-assumed")
DIRECTIONS = ("higher_is_better", "lower_is_better", "both", "equal")

Key = tuple[str, str, str]  # (log_id, variant, state_source)


# ---------------------------------------------------------------------------------------------
# tolerances


@dataclass(frozen=True)
class Tolerance:
    """How much one metric may change. ``abs``/``rel`` None: not given.

    ``scale``: ``rel`` is a fraction of the baseline's value of this other metric instead of
    the metric's own (a command RMSE allowed 1e-6 of the command's RMS). ``sources``: the check
    applies only to runs of these state sources (empty: all)."""

    metric: str
    direction: str = "both"
    abs: float | None = None
    rel: float | None = None
    scale: str | None = None
    sources: tuple[str, ...] = ()

    def allowed(self, baseline: float, scale_value: float | None = None) -> float:
        """The allowed change for this baseline value (same unit as the metric)."""
        a = self.abs or 0.0
        ref = baseline if self.scale is None else (scale_value or 0.0)
        r = (self.rel or 0.0) * abs(ref)
        return max(a, r)



#: the tolerances ``quadlog regress`` uses without ``-t`` (docs/batch.md "Default tolerances")
DEFAULT_TOLERANCES_TOML = """\
# logged mode reproduces the onboard commands to round-off: a command RMSE may grow by at most
# 1e-6 of the command's own RMS (thrust; the torque's RMS norm). A rerun of the same code and
# log gives the same bits (the sign(0) effect of the differentiator at step 0 flips only on a
# different numerical path, e.g. another QP solver, and then the torques really differ).
[metrics."commands.thrust.rmse_N"]
direction = "lower_is_better"
abs = 1e-9
rel = 1e-6
scale = "commands.thrust.rms_N"
sources = ["logged"]

[metrics."commands.torque.norm_rmse_Nm"]
direction = "lower_is_better"
abs = 1e-9
rel = 1e-6
scale = "commands.torque.rms_norm_Nm"
sources = ["logged"]

# safety: the minimum clearance may not shrink by more than 5 mm, nor the time inside gamma
# grow by more than 10 ms
[metrics."safety.min_clearance_m"]
direction = "higher_is_better"
abs = 0.005

[metrics."safety.min_clearance_true_m"]
direction = "higher_is_better"
abs = 0.005

[metrics."safety.time_below_gamma_s"]
direction = "lower_is_better"
abs = 0.01

# tracking: RMSEs may grow by at most 5 mm or 5 %, settling by 0.1 s
[metrics."tracking.position_rmse_m"]
direction = "lower_is_better"
abs = 0.005
rel = 0.05

[metrics."tracking.steady_position_rmse_m"]
direction = "lower_is_better"
abs = 0.005
rel = 0.05

[metrics."tracking.settling_time_s"]
direction = "lower_is_better"
abs = 0.1

[verdicts]
no_new_failures = true
"""


def default_tolerances() -> Tolerances:
    """The documented default tolerances (DEFAULT_TOLERANCES_TOML)."""
    import tomllib

    return parse_tolerances(tomllib.loads(DEFAULT_TOLERANCES_TOML), "<default tolerances>")


@dataclass(frozen=True)
class Tolerances:
    """A parsed tolerance file."""

    metrics: tuple[Tolerance, ...]
    no_new_failures: bool = False
    verdict_names: tuple[str, ...] = (*VERDICTS, "overall")
    source: str = "<tolerances>"


def _num_or_none(v: Any, key: str, path: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ConfigError(f"must be a finite number >= 0, got {v!r}", path=path, key=key)
    return float(v)


def parse_tolerances(data: Mapping[str, Any], source: str = "<tolerances>") -> Tolerances:
    """Validate tolerance data (the parsed TOML). ConfigError naming the key on any problem."""
    for k in data:
        if k not in ("metrics", "verdicts", "defaults"):
            raise ConfigError(f"unknown section [{k}]; known: metrics, verdicts, defaults",
                              path=source, key=k)
    defaults = data.get("defaults", {})
    if not isinstance(defaults, Mapping):
        raise ConfigError("must be a table", path=source, key="defaults")
    for k in defaults:
        if k not in ("direction", "abs", "rel"):
            raise ConfigError(f"unknown key {k!r}; known: direction, abs, rel", path=source,
                              key=f"defaults.{k}")
    mets = data.get("metrics", {})
    if not isinstance(mets, Mapping):
        raise ConfigError('must be a table of [metrics."dotted.key"] tables', path=source,
                          key="metrics")
    out = []
    for name, spec in mets.items():
        key = f'metrics."{name}"'
        if not isinstance(spec, Mapping):
            raise ConfigError("must be a table with direction / abs / rel", path=source, key=key)
        for k in spec:
            if k not in ("direction", "abs", "rel", "scale", "sources"):
                raise ConfigError(f"unknown key {k!r}; known: direction, abs, rel, scale, "
                                  "sources", path=source, key=f"{key}.{k}")
        merged = {**defaults, **spec}
        d = merged.get("direction", "both")
        if d not in DIRECTIONS:
            raise ConfigError(f"= {d!r} is not allowed; allowed: {', '.join(DIRECTIONS)}",
                              path=source, key=f"{key}.direction")
        sc = merged.get("scale")
        if sc is not None and not isinstance(sc, str):
            raise ConfigError("must be a dotted metric name", path=source, key=f"{key}.scale")
        srcs = merged.get("sources", [])
        if not (isinstance(srcs, list) and all(isinstance(x, str) for x in srcs)):
            raise ConfigError("must be a list of state sources", path=source,
                              key=f"{key}.sources")
        out.append(Tolerance(str(name), d, _num_or_none(merged.get("abs"), f"{key}.abs", source),
                             _num_or_none(merged.get("rel"), f"{key}.rel", source), sc,
                             tuple(srcs)))
    ver = data.get("verdicts", {})
    if not isinstance(ver, Mapping):
        raise ConfigError("must be a table", path=source, key="verdicts")
    for k in ver:
        if k not in ("no_new_failures", "names"):
            raise ConfigError(f"unknown key {k!r}; known: no_new_failures, names", path=source,
                              key=f"verdicts.{k}")
    nnf = ver.get("no_new_failures", False)
    if not isinstance(nnf, bool):
        raise ConfigError("must be true or false", path=source, key="verdicts.no_new_failures")
    names = ver.get("names", [*VERDICTS, "overall"])
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        raise ConfigError("must be a list of verdict names", path=source, key="verdicts.names")
    if not out and not nnf:
        raise ConfigError("checks nothing: add [metrics.\"...\"] tables or "
                          "[verdicts] no_new_failures = true", path=source)
    return Tolerances(tuple(out), nnf, tuple(names), source)


def load_tolerances(path: str | Path) -> Tolerances:
    """Read a tolerance TOML file."""
    return parse_tolerances(read_toml(path), str(path))


# ---------------------------------------------------------------------------------------------
# results folders


@dataclass(frozen=True)
class Entry:
    """One stored run: its key, status and summary (None when the run failed)."""

    key: Key
    log: str
    status: str
    reason: str | None
    summary: dict[str, Any] | None


def _read_summary(p: Path) -> dict[str, Any]:
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise QuadlogError("summary.json listed but missing", path=p) from None
    except (OSError, ValueError) as err:
        raise QuadlogError(f"unreadable summary.json: {err}", path=p) from None
    if not isinstance(data, dict):
        raise QuadlogError("summary.json is not a JSON object", path=p)
    return data


def load_results(path: str | Path) -> dict[Key, Entry]:
    """Entries of a batch output folder (index.json) or a baseline (manifest.json)."""
    d = Path(path)
    if not d.is_dir():
        raise UsageError("is not a folder (expected a batch output or a baseline)", path=d)
    if (d / "manifest.json").is_file():
        try:
            man = json.loads((d / "manifest.json").read_text())
        except (OSError, ValueError) as err:
            raise QuadlogError(f"unreadable manifest.json: {err}", path=d) from None
        if not isinstance(man, dict) or man.get("schema") != BASELINE_SCHEMA:
            raise QuadlogError(f"manifest.json is not a quadlog baseline ({BASELINE_SCHEMA})",
                               path=d)
        rows = migrate_rows(man, man.get("entries", []), d / "manifest.json")
    elif (d / "index.json").is_file():
        doc = read_index(d)
        rows = migrate_rows(doc, doc["rows"], d / "index.json")
    elif (d / "summary.json").is_file() or (d / "whatif.json").is_file():
        return _single_run(d)
    else:
        raise UsageError("has neither index.json (batch output), manifest.json (baseline), "
                         "summary.json (a replay) nor whatif.json (a what-if)", path=d)
    out: dict[Key, Entry] = {}
    for r in rows:
        key = (str(r.get("log_id") or r["log"]), str(r["variant"]), str(r["state_source"]))
        summ = None
        if r.get("status") == "ok" and r.get("summary"):
            summ = _read_summary(d / r["summary"])
        out[key] = Entry(key, str(r.get("log", key[0])), str(r.get("status")), r.get("reason"),
                         summ)
    return out


#: the key of a single replay folder's entry: two replay folders are compared with each other
#: whatever their logs are named (the same log replayed by two versions, or two configs)
SINGLE_REPLAY_KEY: Key = ("replay", "replay", "replay")


def _single_run(d: Path) -> dict[Key, Entry]:
    """The one entry of a replay folder (summary.json) or a what-if folder (whatif.json)."""
    if (d / "whatif.json").is_file():
        doc = _read_summary(d / "whatif.json")
        name = str((doc.get("log") or {}).get("name") or d.name)
        key: Key = (name, "whatif", "whatif")
        return {key: Entry(key, name, "ok", None, doc)}
    summ = _read_summary(d / "summary.json")
    name = str((summ.get("log") or {}).get("name") or d.name)
    return {SINGLE_REPLAY_KEY: Entry(SINGLE_REPLAY_KEY, name, "ok", None, summ)}


def entry_verdicts(e: Entry) -> dict[str, Any] | None:
    """An entry's verdicts (a what-if's: its first candidate's), None for a failed run."""
    if e.summary is None:
        return None
    if is_whatif(e):
        cands = e.summary.get("candidates") or []
        return dict((cands[0] if cands else {}).get("verdicts") or {}) or None
    v = e.summary.get("verdicts")
    return dict(v) if isinstance(v, Mapping) else None


def update_baseline(results_dir: str | Path, baseline_dir: str | Path, *,
                    variants: Sequence[str] | None = None,
                    allow_failed: bool = False) -> dict[str, Any]:
    """Write a baseline on purpose: copy the summaries of ``results_dir`` and a manifest.

    Failed runs are not copied; they make this an error unless ``allow_failed`` (a baseline with
    holes is rarely what one wants). An existing baseline at ``baseline_dir`` is replaced; any
    other non-empty folder is refused.
    """
    src = Path(results_dir)
    dst = Path(baseline_dir)
    entries = load_results(src)
    if variants:
        have = {k[1] for k in entries}
        for v in variants:
            if v not in have:
                raise UsageError(f"no variant {v!r} in {src} (variants: {', '.join(sorted(have))})")
        entries = {k: e for k, e in entries.items() if k[1] in set(variants)}
    failed = [e for e in entries.values() if e.summary is None]
    if failed and not allow_failed:
        raise UsageError(f"{len(failed)} run(s) have no result (first: {'/'.join(failed[0].key)}"
                         f": {failed[0].reason}); rerun them or pass --allow-failed", path=src)
    if not any(e.summary is not None for e in entries.values()):
        raise UsageError("no successful runs to make a baseline from", path=src)
    if dst.exists() and any(dst.iterdir()) and not (dst / "manifest.json").is_file():
        raise UsageError("exists and is not a quadlog baseline; refusing to overwrite", path=dst)
    if (dst / "runs").is_dir():
        shutil.rmtree(dst / "runs")
    dst.mkdir(parents=True, exist_ok=True)
    rows = []
    for key in sorted(entries):
        e = entries[key]
        if e.summary is None:
            continue
        rel = Path("runs", *key, "summary.json")
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        (dst / rel).write_text(json.dumps(e.summary, indent=1, sort_keys=True) + "\n")
        rows.append({"log": e.log, "log_id": key[0], "variant": key[1], "state_source": key[2],
                     "status": "ok", "reason": None, "summary": rel.as_posix(),
                     "config_hash": e.summary.get("config_hash"),
                     "quadlog_version": e.summary.get("quadlog_version")})
    man = {"schema": BASELINE_SCHEMA, "run_ids": RUN_ID_RULE,
           "created_utc": datetime.now(UTC).isoformat(),
           "quadlog_version": __version__, "source": str(src.resolve()), "entries": rows}
    (dst / "manifest.json").write_text(json.dumps(man, indent=1) + "\n")
    return man


# ---------------------------------------------------------------------------------------------
# comparison


@dataclass(frozen=True)
class Check:
    """One log x metric comparison."""

    key: Key  # the candidate's key
    metric: str
    status: str  # "pass" | "fail" | "n/a"
    baseline: Any = None
    candidate: Any = None
    delta: float | None = None  # candidate - baseline
    allowed: float | None = None
    direction: str = ""
    detail: str = ""

    @property
    def rel_delta(self) -> float | None:
        """delta / |baseline|; None when the baseline is (numerically) zero: a percentage of a
        ~1e-16 baseline is noise, not information."""
        if self.delta is None or not _is_num(self.baseline):
            return None
        b = abs(float(self.baseline))
        if b <= 1e-12 * max(1.0, abs(self.delta)) or b == 0.0:
            return None
        return self.delta / b


@dataclass
class Comparison:
    """All checks of a regress run, plus notes (unmatched entries)."""

    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if c.status == "fail"]

    @property
    def passed(self) -> bool:
        return not self.failures


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _expand(metric: str, base: Any, cand: Any) -> list[tuple[str, Any, Any]]:
    """A list-valued metric (torque per axis) becomes one check per element."""
    if isinstance(base, list) or isinstance(cand, list):
        n = max(len(base) if isinstance(base, list) else 0,
                len(cand) if isinstance(cand, list) else 0)
        return [(f"{metric}[{i}]",
                 base[i] if isinstance(base, list) and i < len(base) else None,
                 cand[i] if isinstance(cand, list) and i < len(cand) else None)
                for i in range(n)]
    return [(metric, base, cand)]


def compare_value(key: Key, metric: str, base: Any, cand: Any, tol: Tolerance,
                  scale_value: float | None = None) -> Check:
    """Compare one value against its tolerance (see the module docstring for the rule)."""
    d = tol.direction
    if base is None and cand is None:
        return Check(key, metric, "n/a", None, None, direction=d,
                     detail="null in both (not computable for this log)")
    if base is None:
        return Check(key, metric, "pass", None, cand, direction=d,
                     detail="new: null in the baseline")
    if cand is None:
        return Check(key, metric, "fail", base, None, direction=d,
                     detail="null in the candidate but not in the baseline")
    if not (_is_num(base) and _is_num(cand)) or d == "equal":
        ok = base == cand
        return Check(key, metric, "pass" if ok else "fail", base, cand, direction=d,
                     detail="equal" if ok else f"changed from {base!r} to {cand!r}")
    b, c = float(base), float(cand)
    delta = c - b
    allowed = tol.allowed(b, scale_value)
    if d == "higher_is_better":
        worse = -delta
    elif d == "lower_is_better":
        worse = delta
    else:
        worse = abs(delta)
    ok = worse <= allowed
    if ok:
        detail = "unchanged" if delta == 0 else ("improved" if worse < 0 else "within tolerance")
    else:
        word = {"higher_is_better": "decreased", "lower_is_better": "increased"}.get(d, "changed")
        detail = f"{word} by {abs(delta):.6g} (allowed {allowed:.6g})"
    return Check(key, metric, "pass" if ok else "fail", b, c, delta, allowed, d, detail)


#: figures whose meaning changed with quadlog.summary/3: before, they were measured against the
#: raw s_d, which the summary now reports under the *_sd_m name (their new meaning: against the
#: reachable reference, the CBF-feasible s_d' or the APF's settled mean)
MEANING_CHANGED_AT = 3
MEANING_CHANGED = {"tracking.position_rmse_m": "tracking.position_rmse_sd_m",
                   "tracking.position_max_m": "tracking.position_max_sd_m",
                   "tracking.position_true_rmse_m": "tracking.position_true_rmse_sd_m"}


def summary_schema(summary: Mapping[str, Any] | None) -> int | None:
    """N of a summary's ``quadlog.summary/N`` (None: not a replay summary)."""
    s = str((summary or {}).get("schema") or "")
    if not s.startswith("quadlog.summary/"):
        return None
    try:
        return int(s.rsplit("/", 1)[1])
    except ValueError:
        return None


def by_meaning(metric: str, base: Mapping[str, Any], cand: Mapping[str, Any]
               ) -> tuple[Any, Any, str | None]:
    """(baseline value, candidate value, note) of ``metric``, read by the figure's meaning
    across summary schemas: a baseline older than MEANING_CHANGED_AT measured
    ``tracking.position_rmse_m`` against s_d, so the candidate's ``position_rmse_sd_m`` is
    compared with it (and the other way round), the note saying so and how to rebaseline."""
    nb, nc = summary_schema(base), summary_schema(cand)
    old_to_new = MEANING_CHANGED
    new_to_old = {v: k for k, v in MEANING_CHANGED.items()}
    if nb is None or nc is None or (nb < MEANING_CHANGED_AT) == (nc < MEANING_CHANGED_AT):
        return get_dotted(base, metric), get_dotted(cand, metric), None
    old, new = (base, cand) if nb < MEANING_CHANGED_AT else (cand, base)
    if metric in old_to_new:  # the old summary's metric means the new one's *_sd_m
        ov, nv, nk = get_dotted(old, metric), get_dotted(new, old_to_new[metric]), \
            old_to_new[metric]
    elif metric in new_to_old:  # the new *_sd_m is the old summary's metric
        ov, nv, nk = get_dotted(old, new_to_old[metric]), get_dotted(new, metric), metric
    else:
        return get_dotted(base, metric), get_dotted(cand, metric), None
    note = (f"{metric}: the {'baseline' if old is base else 'candidate'} is quadlog.summary/"
            f"{min(nb, nc)}, measured against s_d; compared by meaning with {nk} of the other "
            "(against s_d); `quadlog baseline update` rebaselines to compare the reachable-"
            "reference figure")
    return (ov, nv, note) if old is base else (nv, ov, note)


def compare(baseline: Mapping[Key, Entry], candidate: Mapping[Key, Entry], tol: Tolerances, *,
            baseline_variant: str | None = None, allow_unmatched: bool = False) -> Comparison:
    """Compare every candidate entry with its baseline entry.

    A candidate run that failed, or a baseline entry without a candidate, is a failure of every
    checked metric (a regression is also "this log no longer replays"). A candidate without a
    baseline entry is a failure too ("unmatched": nothing checked it), unless
    ``allow_unmatched``, when it is listed as n/a.
    """
    comp = Comparison()
    whatif = {k: e for k, e in candidate.items() if is_whatif(e)}
    if whatif:
        compare_whatif(whatif, tol, comp)
        candidate = {k: e for k, e in candidate.items() if k not in whatif}
        baseline = {k: e for k, e in baseline.items() if not is_whatif(e)}
        if not candidate:
            return comp
    pairs: list[tuple[Key, Entry | None, Entry | None]] = []
    if baseline_variant is None:
        for k in sorted(set(baseline) | set(candidate)):
            pairs.append((k, baseline.get(k), candidate.get(k)))
    else:
        base_by = {(k[0], k[2]): e for k, e in baseline.items() if k[1] == baseline_variant}
        if not base_by:
            raise UsageError(f"the baseline has no runs of variant {baseline_variant!r}")
        seen = set()
        for k in sorted(candidate):
            b = base_by.get((k[0], k[2]))
            seen.add((k[0], k[2]))
            pairs.append((k, b, candidate[k]))
        for lk, e in sorted(base_by.items()):
            if lk not in seen:
                pairs.append(((lk[0], baseline_variant, lk[1]), e, None))
    if not pairs:
        raise UsageError("nothing to compare: both result sets are empty")

    for k, b, c in pairs:
        label = "/".join(k)
        if b is None:
            if allow_unmatched:
                comp.checks.append(Check(k, "run", "n/a", direction="match",
                                         detail="unmatched: not in the baseline (allowed by "
                                                "--allow-unmatched)"))
                comp.notes.append(f"{label}: not in the baseline (not checked; "
                                  "--allow-unmatched)")
            else:
                comp.checks.append(Check(k, "run", "fail", direction="match",
                                         detail="unmatched: no baseline row for this run, so "
                                                "nothing checked it (--allow-unmatched to "
                                                "accept)"))
            continue
        if b.summary is None:
            comp.notes.append(f"{label}: the baseline run failed ({b.reason}); not checked")
            continue
        if c is None and allow_unmatched:
            comp.checks.append(Check(k, "run", "n/a", direction="match",
                                     detail="unmatched: not in the candidate (allowed by "
                                            "--allow-unmatched)"))
            continue
        if c is None or c.summary is None:
            why = ("unmatched: missing from the candidate" if c is None
                   else f"the candidate run failed: {c.reason}")
            for t in tol.metrics:
                comp.checks.append(Check(k, t.metric, "fail", get_dotted(b.summary, t.metric),
                                         None, direction=t.direction, detail=why))
            if not tol.metrics:
                comp.checks.append(Check(k, "run", "fail", detail=why))
            continue
        for t in tol.metrics:
            if t.sources and k[2] not in t.sources and \
                    str(c.summary.get("state_source")) not in t.sources:
                continue
            bv, cv, meaning = by_meaning(t.metric, b.summary, c.summary)
            if meaning and meaning not in comp.notes:
                comp.notes.append(meaning)
            raw = get_dotted(b.summary, t.scale) if t.scale else None
            sv = float(raw) if isinstance(raw, (int, float)) and not isinstance(raw, bool) \
                else None
            for name, x, y in _expand(t.metric, bv, cv):
                chk = compare_value(k, name, x, y, t, sv)
                if meaning:
                    chk = replace(chk, detail=f"{chk.detail} (by meaning: against s_d)")
                comp.checks.append(chk)
        if tol.no_new_failures:
            for v in tol.verdict_names:
                bs, cs = verdict_status(b.summary, v), verdict_status(c.summary, v)
                status = "fail" if (bs in PASSING and cs in FAILING) else (
                    "n/a" if bs is None and cs is None else "pass")
                detail = f"{bs} -> {cs}" if bs != cs else str(bs)
                comp.checks.append(Check(k, f"verdicts.{v}", status, bs, cs, direction="verdict",
                                         detail=detail))
    return comp


def is_whatif(e: Entry) -> bool:
    """A what-if run (its key's mode, or its whatif.json)."""
    return e.key[2] == "whatif" or (e.summary or {}).get("schema") == WHATIF_SCHEMA


def compare_whatif(entries: Mapping[Key, Entry], tol: Tolerances, comp: Comparison) -> None:
    """Gate each what-if run's (first) candidate against the baseline re-flight of the same
    run (module docstring). A failed run, a run without a candidate or a failed baseline
    re-flight fails every checked metric."""
    for k in sorted(entries):
        e = entries[k]
        doc = e.summary
        base = (doc or {}).get("baseline")
        cands = (doc or {}).get("candidates") or []
        cand = cands[0] if cands else None
        why = (f"the what-if run failed: {e.reason}" if doc is None else
               "the what-if has no candidate" if cand is None else
               "the baseline re-flight failed" if (base or {}).get("status") == "failed"
               else None)
        if why is not None or base is None or cand is None:
            for t in tol.metrics:
                comp.checks.append(Check(k, t.metric, "fail", direction=t.direction,
                                         detail=why or "no baseline re-flight"))
            if not tol.metrics:
                comp.checks.append(Check(k, "run", "fail", detail=why or "no baseline"))
            continue
        for t in tol.metrics:
            bv, cv = get_dotted(base, t.metric), get_dotted(cand, t.metric)
            for name, x, y in _expand(t.metric, bv, cv):
                comp.checks.append(compare_value(k, name, x, y, t))
        if cand.get("status") == "diverged":
            comp.checks.append(Check(k, "status", "fail", base.get("status"), "diverged",
                                     direction="verdict", detail=f"the candidate diverged at "
                                     f"t = {cand.get('diverged_t_s')} s"))
        if tol.no_new_failures:
            names = [*[n for n in (cand.get("verdicts") or {}) if n != "overall"], "overall"]
            if tuple(tol.verdict_names) != (*VERDICTS, "overall"):
                names = list(tol.verdict_names)
            for v in names:
                bs, cs = verdict_status(base, v), verdict_status(cand, v)
                status = "fail" if (bs in PASSING and cs in FAILING) else (
                    "n/a" if bs is None and cs is None else "pass")
                detail = f"{bs} -> {cs}" if bs != cs else str(bs)
                comp.checks.append(Check(k, f"verdicts.{v}", status, bs, cs,
                                         direction="verdict", detail=detail))


# ---------------------------------------------------------------------------------------------
# output


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def print_table(comp: Comparison, *, show_all: bool = False, console: Any = None) -> None:
    """A rich table of what changed (and every failure); ``show_all`` lists unchanged ones too."""
    from rich.markup import escape

    from quadlog._console import add_column, table
    from quadlog._console import console as _console

    con = console or _console()  # piped (CI logs): metric names whole, not wrapped at 80
    rows = [c for c in comp.checks
            if show_all or c.status == "fail" or c.direction == "match"
            or (c.delta not in (None, 0.0))
            or (c.delta is None and c.baseline != c.candidate)]
    n_fail = len(comp.failures)
    tab = table(f"quadlog regress: {len(comp.checks)} checks, {n_fail} regression(s)",
                show_lines=False)
    columns: tuple[tuple[str, JustifyMethod], ...] = (
        ("run", "left"), ("metric", "left"), ("baseline", "right"), ("candidate", "right"),
        ("change", "right"), ("change %", "right"), ("allowed", "right"), ("result", "left"))
    for col, just in columns:
        add_column(tab, col, justify=just)
    for c in rows:
        rd = c.rel_delta
        style = {"fail": "bold red", "pass": "green", "n/a": "dim"}[c.status]
        tab.add_row(escape("/".join(c.key)), escape(c.metric), escape(_fmt(c.baseline)),
                    escape(_fmt(c.candidate)),
                    f"{c.delta:+.6g}" if c.delta is not None else "-",
                    f"{100 * rd:+.3g}%" if rd is not None else "-",
                    _fmt(c.allowed), f"[{style}]{c.status}[/] {escape(c.detail)}")
    if rows:
        con.print(tab)
    else:
        con.print(f"quadlog regress: {len(comp.checks)} checks, no changes")
    for n in comp.notes:
        con.print(f"[yellow]note:[/] {escape(n)}")


def write_junit(comp: Comparison, path: str | Path, *, name: str = "quadlog regress") -> Path:
    """JUnit XML: one testcase per log x metric (classname = the run, name = the metric)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    n_fail = len(comp.failures)
    n_skip = sum(1 for c in comp.checks if c.status == "n/a")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f"<testsuites name={quoteattr(name)} tests=\"{len(comp.checks)}\" "
             f"failures=\"{n_fail}\">",
             f"  <testsuite name={quoteattr(name)} tests=\"{len(comp.checks)}\" "
             f"failures=\"{n_fail}\" errors=\"0\" skipped=\"{n_skip}\">"]
    for c in comp.checks:
        cls = ".".join(k.replace(".", "_") for k in c.key)
        head = f"    <testcase classname={quoteattr(cls)} name={quoteattr(c.metric)} time=\"0\""
        msg = (f"{c.metric}: baseline {_fmt(c.baseline)}, candidate {_fmt(c.candidate)}; "
               f"{c.detail}")
        if c.status == "fail":
            lines += [head + ">", f"      <failure message={quoteattr(msg)} type=\"regression\"/>",
                      "    </testcase>"]
        elif c.status == "n/a":
            lines += [head + ">", f"      <skipped message={quoteattr(c.detail)}/>",
                      "    </testcase>"]
        else:
            lines.append(head + "/>")
    lines += ["  </testsuite>", "</testsuites>", ""]
    p.write_text("\n".join(lines), encoding="utf-8")
    return p


def failure_message(comp: Comparison) -> str:
    """One line for CheckFailed: how many regressions and the first few metrics they are in."""
    f = comp.failures
    first = "; ".join(f"{c.metric} on {'/'.join(c.key)} ({c.detail})" for c in f[:3])
    more = f" and {len(f) - 3} more" if len(f) > 3 else ""
    return f"{len(f)} regression(s): {first}{more}"
