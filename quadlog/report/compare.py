"""The comparison page: several runs overlaid on the replay report's panels (the what-if:
the logged flight, the baseline re-flight and the candidates).

Reading order: what each candidate changed (key, baseline value, candidate value), the
fidelity of the counterfactual (recorded flight vs baseline re-flight: how far the comparison
can be trusted), the key figures with a delta-vs-baseline column per candidate and the better
value marked (a word, not only a colour), the verdicts, the warnings; then the same sections
as the replay report with every run in its own colour. A panel no run has data for is left
out, and its section says which and why once; the captions of the panels that read
differently with several runs (thrust, torque, motors) are written for the comparison.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

import pandas as pd

from quadlog.report import page as PG
from quadlog.report import panels as PN
from quadlog.report import sections as SC
from quadlog.report.fmt import _is_num, fmt_num
from quadlog.report.html import _reference, _run, atomic_write

#: a figure's better direction: "lower" (an error, a time below gamma, an effort), "higher"
#: (a clearance) or None (no better: shown without a mark)
Better = str | None


def table_html(caption: str, table: Any, cls: str = "cmp") -> str:
    """A (caption, pandas.DataFrame) or (caption, (columns, rows)) table."""
    if isinstance(table, pd.DataFrame):
        cols: Sequence[Any] = list(table.columns)
        body: Sequence[Sequence[Any]] = [list(r) for r in table.itertuples(index=False)]
    else:
        cols, body = table
    head = "".join(f'<th scope="col">{escape(str(c))}</th>' for c in cols)
    rows = "".join("<tr>" + "".join(
        f'<td class="num">{fmt_num(v)}</td>' if _is_num(v) else f"<td>{fmt_num(v)}</td>"
        for v in r) + "</tr>" for r in body)
    return (f'<table class="{cls}"><caption>{escape(caption)}</caption><thead><tr>{head}</tr>'
            f"</thead><tbody>{rows}</tbody></table>")


def _value(v: Any) -> str:
    """A configuration value as written in a TOML file (numbers, booleans, lists)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if _is_num(v):
        return fmt_num(v, digits=6)
    return escape(json.dumps(v, default=str))


def changes_table(changes: Mapping[str, Any]) -> str:
    """What each candidate changed: one row per (candidate, key) with the baseline's value and
    the candidate's. ``changes``: candidate name -> {key: {"baseline": v, "candidate": v}}."""
    rows = []
    for name, kv in changes.items():
        items = list(kv.items()) if isinstance(kv, Mapping) else []
        if not items:
            rows.append(f'<tr><th scope="row">{escape(name)}</th><td colspan="3">nothing: '
                        "the baseline's configuration</td></tr>")
            continue
        for i, (key, bc) in enumerate(items):
            b = bc.get("baseline") if isinstance(bc, Mapping) else None
            c = bc.get("candidate") if isinstance(bc, Mapping) else bc
            first = (f'<th scope="row" rowspan="{len(items)}">{escape(name)}</th>'
                     if i == 0 else "")
            rows.append(f'<tr data-candidate="{escape(name)}">{first}<td><code>'
                        f"{escape(str(key))}</code></td><td>{_value(b)}</td>"
                        f'<td class="changed">{_value(c)}</td></tr>')
    return ('<table class="cmp changes" id="changes"><caption>What each candidate changed '
            "(every other parameter is the baseline's, see Config)</caption><thead><tr>"
            '<th scope="col">candidate</th><th scope="col">key</th><th scope="col">baseline '
            'value</th><th scope="col">candidate value</th></tr></thead><tbody>'
            + "".join(rows) + "</tbody></table>")


def _num(v: Any) -> float | None:
    return float(v) if _is_num(v) and math.isfinite(float(v)) else None


def judge(base: Any, cand: Any, better: Better, rel_tol: float = 1e-9) -> str:
    """"better" | "worse" | "same" | "" (not comparable) for a candidate's figure against the
    baseline's in the figure's better direction."""
    b, c = _num(base), _num(cand)
    if b is None or c is None or better not in ("lower", "higher"):
        return ""
    if abs(c - b) <= rel_tol * max(abs(b), abs(c), 1e-300):
        return "same"
    return "better" if (c < b) == (better == "lower") else "worse"


def figures_table(figures: Sequence[tuple[str, Better, Mapping[str, Any]]], runs: Sequence[str],
                  baseline: str, logged: str | None = None) -> str:
    """The key figures of every run with, for each candidate, its delta to the baseline and
    whether that is better or worse (the better value of the pair in bold, with the word).

    ``figures``: (label, better direction, {run name: value}); ``runs``: the run columns in
    order (the logged flight, when present, first, then the baseline and the candidates)."""
    cands = [r for r in runs if r not in (baseline, logged)]
    head = '<th scope="col">figure</th>' + "".join(
        f'<th scope="col">{escape(r)}</th>' for r in runs if r in (logged, baseline))
    for cnd in cands:
        head += (f'<th scope="col">{escape(cnd)}</th><th scope="col">{escape(cnd)} '
                 "\u2212 baseline</th>")
    body = []
    for label, better, vals in figures:
        b = vals.get(baseline)
        cells = [f'<th scope="row">{escape(label)}'
                 + (f' <span class="note">({better} is better)</span>' if better else "")
                 + "</th>"]
        for r in runs:
            if r not in (logged, baseline):
                continue
            best = r == baseline and any(judge(b, vals.get(cn), better) == "worse"
                                         for cn in cands)
            cells.append(f'<td class="num{" better" if best else ""}">{fmt_num(vals.get(r))}'
                         "</td>")
        for cnd in cands:
            v = vals.get(cnd)
            j = judge(b, v, better)
            d = _num(v) - _num(b) if j else None  # type: ignore[operator]
            cells.append(f'<td class="num{" better" if j == "better" else ""}">{fmt_num(v)}'
                         "</td>")
            mark = {"better": "\u25b2 better", "worse": "\u25bc worse", "same": "= same"}.get(j, "")
            cells.append(f'<td class="num delta {j}" data-judge="{j}">'
                         f'{fmt_num(d) if d is not None else "n/a"}'
                         + (f" ({mark})" if mark else "") + "</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return ('<table class="cmp figs" id="figures-delta"><caption>Key figures of every run; for '
            "each candidate its value minus the baseline re-flight's, and whether that is "
            "better (\u25b2, bold) or worse (\u25bc) in the figure's better direction"
            f"</caption><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>")


def render_comparison_report(path: str | os.PathLike[str], title: str,
                             runs: Sequence[tuple[str, pd.DataFrame]],
                             tables: Sequence[tuple[str, Any]] | Mapping[str, Any] | None = None,
                             *, summaries: Mapping[str, Mapping[str, Any]] | None = None,
                             diverged_at_s: Mapping[str, float | None] | None = None,
                             notes: Sequence[str] = (),
                             config: Mapping[str, Any] | None = None,
                             extras: Mapping[str, Any] | None = None,
                             changes: Mapping[str, Any] | None = None,
                             fidelity: tuple[str, Any] | None = None,
                             figures: Sequence[tuple[str, Better, Mapping[str, Any]]] | None
                             = None,
                             baseline: str | None = None,
                             sections: Sequence[str] = (),
                             budget_bytes: int = PN.DATA_BUDGET_BYTES) -> Path:
    """Write one self-contained HTML page overlaying several runs on the same panels.

    For the what-if comparison: e.g. ``runs = [("logged", logged_traces), ("baseline",
    baseline_reflight), ("kp=4", candidate)]``. Every panel of the replay report is drawn with
    each run in its own colour (each series of a chart in its own dash), a cursor linked
    across all charts and runs, and each run's event markers.

    Args:
        path: the HTML file to write (folder created when missing).
        title: page title and heading.
        runs: (name, traces) pairs, traces with the docs/INTERFACES.md "Traces" columns (any
            may be missing; each run has its own time axis ``t_s``, or ``stamp_ns``).
        tables: further tables of the Summary (after the figures): (caption, DataFrame)
            pairs, (caption, (columns, rows)) pairs, or a {caption: DataFrame} mapping (e.g.
            the verdicts).
        summaries: run name -> its summary dict (events: minimum clearance, settling; the
            divergence time; the first run's config gives gamma and s_d).
        diverged_at_s: run name -> time [s] the run diverged (overrides the summary's
            ``diverged_at_s`` / ``commands.diverged_t_s`` and a ``diverged`` trace column).
            A diverged run is shaded and hatched after that time and its legend says so.
        notes: lines shown in the warnings box (e.g. assumptions of the re-flight).
        config: the configuration dict for the reference lines and the parameter table
            (default: the first run's summary's ``config``).
        extras: as :func:`quadlog.report.write_report`'s (e.g. ``{"mixer": {"allocation":
            QuadXMixer(cfg.vehicle).A_inv, "motor_thrust_max": ...}}`` for the motor panel;
            the raw-IMU extras belong to the first run).
        changes: candidate name -> {key: {"baseline": value, "candidate": value}}: the table
            at the top of the page (whatif.json's ``changed_values``).
        fidelity: (caption, table) of the counterfactual's fidelity, shown first of the
            figures.
        figures: (label, better direction "lower" | "higher" | None, {run: value}) rows of the
            key-figures table with its delta-vs-``baseline`` columns.
        baseline: the run the deltas are taken against (default: the first run after a run
            named "logged").
        sections: further HTML blocks of the Summary, already escaped (e.g. an inline SVG
            chart), after the tables.

    Returns the path. Raises :class:`~quadlog.errors.QuadlogError` when it cannot be written,
    ValueError when ``runs`` is empty.
    """
    if not runs:
        raise ValueError("render_comparison_report needs at least one run")
    summaries = summaries or {}
    diverged_at_s = diverged_at_s or {}
    first = summaries.get(runs[0][0], {})
    base: dict[str, Any] = dict(first) if isinstance(first, Mapping) else {}
    if config is not None:
        base["config"] = config
    extra: list[str] = [str(n) for n in notes]
    gamma, s_d, g = _reference(base, extra)
    rs = [_run(name, df, summaries.get(name), diverged_at_s.get(name)) for name, df in runs]
    cfg = base.get("config") if isinstance(base.get("config"), Mapping) else {}
    ctx = PN.Ctx(runs=rs, gamma_m=gamma, s_d_m=s_d, g_mps2=g, config=cfg or {},
                 extras=dict(extras or {}))
    built = PN.build(ctx, budget_bytes=budget_bytes)
    for r in rs:
        if r.diverged_at_s is not None:
            extra.append(f"{r.name} diverged at t = {r.diverged_at_s:.3f} s: shaded after it")
        if len(r.df) == 0:
            extra.append(f"{r.name}: no steps")
    if isinstance(tables, Mapping):
        tables = list(tables.items())
    names = [r.name for r in rs]
    logged = "logged" if "logged" in names else None
    if baseline is None:
        baseline = next((n for n in names if n != logged), names[0])
    summary_blocks = []
    if changes is not None:
        summary_blocks.append(changes_table(changes))
    if fidelity is not None:
        summary_blocks.append(table_html(*fidelity))
    if figures:
        summary_blocks.append(figures_table(figures, names, baseline, logged))
    summary_blocks += [table_html(cap, t) for cap, t in (tables or [])]
    summary_blocks += [str(b) for b in sections]
    summary_blocks.append(table_html("Runs overlaid (colour in the charts)", (
        ["run", "steps", "duration [s]", "diverged at [s]"],
        [[r.name, len(r.df), float(r.t[-1] - r.t[0]) if len(r.t) > 1 else None,
          r.diverged_at_s] for r in rs])))
    summary_blocks.append(SC._notices({}, extra))
    summary_blocks.append(PG.decimation_note(built, max((len(r.df) for r in rs), default=0)))
    blocks = {"summary": summary_blocks, "config": [SC._config({"config": cfg}) if cfg else ""]}
    header = (f"<header><h1>{escape(title)}</h1><p>Each run in its own colour; within a chart "
              "each series in its own dash: " + ", ".join(
                  f'<span style="color:{escape(str(d["color"]))};font-weight:700">\u25a0 '
                  f"{escape(d['name'])}</span>" for d in built.spec["runs"])
              + ". Frames: the paper's, world z down (NED-like), body FRD; whatif.mcap: ENU / "
              "FLU.</p></header>")
    by = PG.by_section(built.panels)
    main = [PG.nav()] + [
        PG.section_html(k, t, [b for b in blocks.get(k, []) if b],
                        [p for p in by[k] if not p.omit], built.spec)
        for k, t in PG.SECTIONS]
    return atomic_write(Path(path), PG.page(title, header, main, built.spec,
                                            "Generated by quadlog (comparison report)."),
                        "comparison report")
