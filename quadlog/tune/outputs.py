"""The files of ``quadlog tune`` in its output folder:

- ``tune.json`` (schema ``quadlog.tune/1``): the space, the objective, the constraints, the
  search's settings, every flight (its fidelity, whether it was used and why not, its
  baseline's figures), the reconstruction's assumptions, every trial with its values and
  per-flight figures, the feasible set, the Pareto front, the best and the held-out check;
  written last (the folder's completion marker);
- ``best.toml``: the best feasible trial's values as a config overlay (``quadlog whatif LOG
  -c best.toml``);
- ``regress.toml`` + ``regress_tolerances.toml``: a what-if pipeline over the searched logs with
  best.toml's keys as its candidate, so that ``quadlog batch regress.toml`` and ``quadlog
  regress regress.toml`` gate it against each flight's baseline re-flight;
- ``report.html`` (:mod:`quadlog.tune.report`);
- ``trials.jsonl``: the resume store (quadlog.tune.search.Store).

Each file is written under a temporary name and renamed (quadlog.replay.outputs); a file the
disk refuses is ``write_error`` (the CLI exits 2), the others are kept.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from quadlog.config import _toml_value

TUNE_JSON = "tune.json"
BEST_TOML = "best.toml"
REGRESS_TOML = "regress.toml"
TOLERANCES_TOML = "regress_tolerances.toml"
REPORT = "report.html"


def best_toml(res: Any) -> str | None:
    """best.toml's text (None without a feasible trial)."""
    b = res.best
    if b is None:
        return None
    imp = res.to_dict()["best"]["improvement"]
    lines = [f"# quadlog tune: trial {b.number} of {len(res.trials)}, the best feasible "
             f"({res.objective.robust} {res.objective.spec} = {b.objective:.4g}; the flown "
             f"gains score {_num(res.baseline.get('objective'))}"
             + (f", {100 * imp:.1f} % better" if imp is not None else "") + ")",
             f"# searched on {', '.join(f.name for f in res.searched)}; worst-case minimum "
             f"true clearance {b.clearance_m:+.3f} m against gamma",
             "# an overlay of the keys that change: quadlog whatif LOG -c best.toml"]
    for sec, keys in res.best_overrides().items():
        lines.append(f"\n[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


def _num(v: Any) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def _inline(keys: dict[str, Any]) -> str:
    return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in keys.items()) + " }"


def regress_files(res: Any, out: Path) -> tuple[str, str] | None:
    """(regress.toml, regress_tolerances.toml) texts (None without a feasible trial)."""
    if res.best is None:
        return None
    from quadlog.tune.objective import TERMS

    logs = [str(Path(f.path).resolve()) for f in res.flights if f.used]
    lines = ["# quadlog tune's best config (best.toml) gated closed loop against the flown "
             "gains:",
             f"#   quadlog batch {out / REGRESS_TOML}",
             f"#   quadlog regress {out / REGRESS_TOML}",
             "# each log re-flown with the candidate beside its baseline re-flight (the flown "
             "config), compared on regress_tolerances.toml (docs/batch.md)",
             'title = "quadlog tune: best.toml against the flown gains, closed loop"',
             "logs = [" + ", ".join(_toml_value(p) for p in logs) + "]"]
    bc = res.search.get("baseline_config")
    if bc:
        lines.append(f"config = {_toml_value(str(Path(bc).resolve()))}")
    lines += ["", "[variants.tuned]", 'mode = "whatif"',
              f"estimator = {_toml_value(res.estimator)}"]
    for sec, keys in res.best_overrides().items():
        lines.append(f"{sec} = {_inline(keys)}")
    lines += ["", "[outputs]", 'dir = "regress"',
              'keep = ["summary.json", "report.html"]', "", "[regress]",
              f'tolerances = "{TOLERANCES_TOML}"', ""]
    tol = ["# tolerances of regress.toml (docs/batch.md \"Tolerance file\"): what quadlog tune",
           "# required of the best, against each flight's baseline re-flight. Safety is the",
           "# safety verdict (true clearance >= 0 against the requirements' gamma: no new",
           "# failure) and no new time inside gamma, not 'no less clearance than the flown",
           "# gains': a tuned config may use the margin the flown gains left (tune's --margin",
           f"# was {res.constraints.margin_m:g} m; a margin above 0 is tune's check, not this",
           "# gate's).",
           "",
           '[metrics."safety.time_below_gamma_true_s"]', 'direction = "lower_is_better"',
           "abs = 0.0", "",
           '[metrics."effort.saturated_fraction"]', 'direction = "lower_is_better"',
           "abs = 0.01                          # tune allowed 1 % of the steps outside", ""]
    for name, _w in res.objective.weights:
        tol += [f'[metrics."{TERMS[name]}"]', 'direction = "lower_is_better"',
                "rel = 0.10                          # an objective term: at most 10 % worse",
                ""]
    tol += ["[verdicts]", "no_new_failures = true", ""]
    return "\n".join(lines), "\n".join(tol)


def write_outputs(res: Any, out: Path, *, report: bool = True) -> None:
    """Write the folder's files (module docstring); ``res.files`` names what was written."""
    from quadlog.replay.outputs import write_through_tmp

    def failed(p: Path, err: OSError) -> None:
        if res.write_error is None:
            res.write_error = f"{p}: cannot write: {err.strerror or err}"

    def text(name: str, body: str) -> None:
        p = out / name
        if write_through_tmp(p, lambda tmp: tmp.write_text(body, encoding="utf-8"), failed,
                             res.warnings.append):
            res.files[name] = p

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        res.write_error = f"{out}: cannot create the folder: {err.strerror or err}"
        return
    for name in (BEST_TOML, REGRESS_TOML, TOLERANCES_TOML):  # no stale best from a rerun
        (out / name).unlink(missing_ok=True)
    bt = best_toml(res)
    if bt is not None:
        text(BEST_TOML, bt)
    rf = regress_files(res, out)
    if rf is not None:
        text(REGRESS_TOML, rf[0])
        text(TOLERANCES_TOML, rf[1])
    if report:
        from quadlog.tune.report import write_report

        p = out / REPORT
        if write_through_tmp(p, lambda tmp: write_report(tmp, res), failed,
                             res.warnings.append):
            res.files[REPORT] = p
    d = res.to_dict()
    d["outputs"] = {"files": sorted([*res.files, TUNE_JSON]),
                    "complete": res.write_error is None}
    text(TUNE_JSON, json.dumps(d, indent=2, allow_nan=False))
