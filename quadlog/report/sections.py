"""The report's tables: header, verdicts, key figures, warnings and skipped data, the command
comparison, the safety violations and the configuration (non-default parameters first)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from html import escape
from typing import Any

import numpy as np

from quadlog.report.fmt import (
    FLAG,
    STATUS_TEXT,
    VERDICT_LABELS,
    VERDICT_ORDER,
    _fmt_bytes,
    _fmt_counts,
    _is_num,
    _log_name,
    clock_line,
    fmt_num,
    fmt_pct,
    get,
    status_cell,
)

# ---------------------------------------------------------------------------------------------
# sections


#: how summary tracking.position_reference reads
_REF = {"s_d": "s_d", "cbf_feasible": "the CBF-feasible s_d'",
        "settled_mean": "the APF's settled mean", "baseline_s_d": "the baseline's s_d"}

def _header(summary: Mapping[str, Any], n_rows: int) -> str:
    from quadlog import __version__

    name = _log_name(summary)
    chash = get(summary, "config_hash")
    items = [
        ("Log", escape(name)),
        ("Path", escape(str(get(summary, "log.path", "n/a")))),
        ("Format", escape(str(get(summary, "log.format", "n/a")))),
        ("Duration", fmt_num(get(summary, "log.duration_s"), "s")),
        ("Size", _fmt_bytes(get(summary, "log.size_bytes"))),
        ("State source", escape(str(get(summary, "state_source", "n/a")))),
        ("Steps", f"{fmt_num(get(summary, 'n_steps', n_rows))} at "
                  f"{fmt_num(get(summary, 'rate_hz'), 'Hz')}"),
        ("quadlog", escape(str(get(summary, "quadlog_version", __version__)))),
        ("Config hash", f'<code title="{escape(str(chash))}">{escape(str(chash)[:16])}</code>'
                        if chash else "n/a"),
        ("Created (UTC)", escape(str(get(summary, "created_utc", "n/a")))),
        # every chart is in the paper's frames; replay.mcap is in ENU/FLU (its own record)
        ("Frames", "the paper's: world z down (NED-like), body FRD; replay.mcap: ENU / FLU"),
    ]
    dl = "".join(f'<div{" class=wide" if k in ("Path", "Created (UTC)", "Frames") else ""}>'
                 f'<dt>{k}</dt>'
                 f"<dd>{v}</dd></div>" for k, v in items)
    return (f'<header><h1>Replay report: {escape(name)}</h1>'
            f'<dl class="meta">{dl}</dl></header>')



def _verdicts(summary: Mapping[str, Any]) -> str:
    v = get(summary, "verdicts", {})
    if not isinstance(v, Mapping) or not v:
        body = ('<p class="note">The summary has no verdicts (the replay stopped before they '
                'were computed).</p>')
        return f'<div class="block" id="verdicts"><h3>Verdicts</h3>{body}</div>'
    names = [k for k in VERDICT_ORDER if k in v] + sorted(
        k for k in v if k not in VERDICT_ORDER and k != "overall")
    rows = []
    overall = v.get("overall")
    if isinstance(overall, Mapping):
        rows.append(_verdict_row("overall", overall, strong=True))
    for k in names:
        if isinstance(v[k], Mapping):
            rows.append(_verdict_row(k, v[k]))
    st = str(overall.get("status", "n/a")).lower() if isinstance(overall, Mapping) else "n/a"
    sym, word = STATUS_TEXT.get(st, ("?", st.upper()))
    cls = "st-na" if st not in ("pass", "fail") else f"st-{st}"
    banner = (f'<p class="banner {cls}" role="status"><span aria-hidden="true">{sym}</span> '
              f"Overall: {word}</p>")
    table = ('<table class="verdicts"><caption>Verdicts (pass / fail / n/a: not enough data to '
             'judge)</caption><thead><tr><th scope="col">Check</th><th scope="col">Result</th>'
             '<th scope="col">Detail</th></tr></thead><tbody>' + "".join(rows)
             + "</tbody></table>")
    return f'<div class="block" id="verdicts"><h3>Verdicts</h3>{banner}{table}</div>'


def _verdict_row(key: str, v: Mapping[str, Any], strong: bool = False) -> str:
    label = escape(VERDICT_LABELS.get(key, key))
    if strong:
        label = f"<strong>{label}</strong>"
    detail = escape(str(v.get("detail") or ""))
    more = [str(x) for x in (v.get("details") or []) + (v.get("flags") or [])
            if isinstance(x, str)]
    if more:  # the sentences beyond the one-line detail, behind an expander
        detail += ("<details><summary>more</summary><ul>"
                   + "".join(f"<li>{escape(x)}</li>" for x in more) + "</ul></details>")
    return (f'<tr id="verdict-{escape(key)}"><th scope="row">{label}</th>'
            f"{status_cell(v.get('status'))}<td>{detail}</td></tr>")


def _key_figures(summary: Mapping[str, Any]) -> str:
    g = lambda k: get(summary, k)  # noqa: E731
    torque = g("commands.torque.rmse_Nm")
    rows: list[tuple[str, str, str]] = [
        ("Minimum clearance |s_z| - gamma (estimate)", fmt_num(g("safety.min_clearance_m"), "m"),
         f"at t = {fmt_num(g('safety.min_clearance_time_s'), 's')}"),
        ("Minimum clearance (truth)", fmt_num(g("safety.min_clearance_true_m"), "m"),
         "mocap / simulator truth"),
        ("Time below gamma (estimate)", fmt_num(g("safety.time_below_gamma_s"), "s"),
         f"{fmt_pct(g('safety.fraction_below_gamma'))} of the replay"),
        ("Time below gamma (truth)", fmt_num(g("safety.time_below_gamma_true_s"), "s"),
         "mocap / simulator truth"),
        ("CBF active fraction", fmt_pct(g("safety.cbf_active_fraction")),
         f"largest correction ||U_c - U|| {fmt_num(g('safety.correction_max'), 'm/s^2')}"),
        ("Thrust RMSE (recomputed vs logged)", fmt_num(g("commands.thrust.rmse_N"), "N"),
         f"max |error| {fmt_num(g('commands.thrust.max_abs_N'), 'N')}, relative "
         f"{fmt_num(g('commands.thrust.rel_rmse'))}"),
        ("Torque RMSE [x, y, z]", fmt_num(torque, "N m") if torque else "n/a",
         f"max |error| {fmt_num(g('commands.torque.max_abs_Nm'), 'N m')}"),
        ("Observer bound violations (M_b, eq. 20)", fmt_num(g("observer.bound_violations"),
                                                            "steps"),
         f"worst ||e_eta|| / M_b = {fmt_num(g('observer.max_error_over_bound'))} at t = "
         f"{fmt_num(g('observer.worst_time_s'), 's')}"),
        ("Tight-bound violations (ERRATA)", fmt_num(g("observer.tight_bound_violations"),
                                                    "steps"),
         f"worst ratio {fmt_num(g('observer.max_error_over_tight_bound'))}; eta_f from "
         f"{escape(str(g('observer.eta_f_source') or 'n/a'))}"),
        ("Tracking RMSE (estimate, reachable reference)",
         fmt_num(g("tracking.position_rmse_m"), "m"),
         f"against {escape(_REF.get(str(g('tracking.position_reference')), 's_d'))}; max "
         f"{fmt_num(g('tracking.position_max_m'), 'm')}; on truth "
         f"{fmt_num(g('tracking.position_true_rmse_m'), 'm')}"
         + (f"; against s_d (unreachable under the CBF) "
            f"{fmt_num(g('tracking.position_rmse_sd_m'), 'm')}"
            if g("tracking.position_reference") == "cbf_feasible" else "")),
        ("Attitude RMSE ||e_R||", fmt_num(g("tracking.attitude_rmse_rad"), "rad"),
         f"max {fmt_num(g('tracking.attitude_max_rad'), 'rad')}; e_Omega RMSE "
         f"{fmt_num(g('tracking.omega_rmse_rad_s'), 'rad/s')}"),
        ("Settling time", fmt_num(g("tracking.settling_time_s"), "s"),
         "first time the position error (same reference) enters the settle band and stays"),
        ("Vision error (estimate vs mocap)", fmt_num(g("tracking.vision_rmse_m"), "m"),
         f"detection rate {fmt_pct(g('tracking.detection_rate'))}, "
         f"{fmt_num(g('tracking.dropouts'))} dropouts, longest "
         f"{fmt_num(g('tracking.longest_dropout_s'), 's')}"),
        ("QP", f"slack min {fmt_num(g('safety.qp_slack_min'))}",
         f"status {_fmt_counts(g('safety.qp_status_counts'))}; max iterations "
         f"{fmt_num(g('safety.qp_iter_max'))}"),
    ]
    clock = clock_line(g("mocap_clock"))
    if clock:  # the mocap clock fit (the what-if's), removed from the mocap truth or not
        fit = g("mocap_clock.fit_s")
        rows.append(("Mocap clock offset (against the IMU)",
                     fmt_num(1e3 * fit, "ms") if _is_num(fit) else "n/a",
                     escape(clock.removeprefix("mocap clock: "))))
    # figures that mean "something went wrong" get a marker (symbol + colour) next to the value
    def bad(key: str, limit: float, below: bool) -> bool:
        v = g(key)
        return _is_num(v) and math.isfinite(float(v)) and bool(v < limit if below else v > limit)

    flagged = {
        0: bad("safety.min_clearance_m", 0.0, True),
        1: bad("safety.min_clearance_true_m", 0.0, True),
        2: bad("safety.time_below_gamma_s", 0.0, False),
        3: bad("safety.time_below_gamma_true_s", 0.0, False),
        7: bad("observer.bound_violations", 0, False),
        8: bad("observer.tight_bound_violations", 0, False),
    }
    trs = "".join(
        f'<tr{" class=flag" if flagged.get(i) else ""}><th scope="row">{escape(a)}</th>'
        f'<td class="num">{FLAG if flagged.get(i) else ""}{b}</td><td>{c}</td></tr>'
        for i, (a, b, c) in enumerate(rows))
    return ('<div class="block" id="key-figures"><h3>Key figures</h3>'
            '<table class="figures"><caption>'
            'Computed on the full traces ("n/a": not computable from this log; see warnings)'
            '</caption><thead><tr><th scope="col">Figure</th><th scope="col">Value</th>'
            f'<th scope="col">Context</th></tr></thead><tbody>{trs}</tbody></table></div>')



def _notices(summary: Mapping[str, Any], extra: Sequence[str]) -> str:
    warnings = get(summary, "warnings", [])
    if not isinstance(warnings, (list, tuple)):
        warnings = [str(warnings)]
    items = [escape(str(w)) for w in warnings] + [escape(e) for e in extra]
    wl = ("<ul>" + "".join(f"<li>{w}</li>" for w in items) + "</ul>") if items else \
        "<p>No warnings.</p>"
    skipped = get(summary, "skipped", {})
    if isinstance(skipped, Mapping) and skipped:
        sk = ('<table class="skipped"><caption>Skipped during the replay</caption><tbody>'
              + "".join(f'<tr><th scope="row">{escape(str(k))}</th>'
                        f'<td class="num">{fmt_num(v)}</td></tr>' for k, v in skipped.items())
              + "</tbody></table>")
    else:
        sk = "<p>Nothing skipped (or not reported).</p>"
    n = len(items)
    cls = "notices warn" if n else "notices"
    return (f'<div id="warnings" class="block {cls}" role="region" aria-labelledby="warnings-h">'
            f'<h3 id="warnings-h">Warnings ({n}) and skipped data</h3>{wl}{sk}</div>')


def _commands_table(summary: Mapping[str, Any]) -> str:
    present = get(summary, "commands.present")
    if not present:
        body = ('<p class="note">The log has no logged commands: there is nothing to compare the '
                'recomputed thrust and torques with (the plots show the recomputed side only).'
                "</p>")
        return f'<div class="block" id="commands"><h3>Command comparison</h3>{body}</div>'
    cols = [("rmse", "RMSE"), ("max_abs", "max |err|"), ("bias", "bias"), ("corr", "corr"),
            ("lag_s", "best lag [s]"), ("first_divergence_s", "first divergence [s]"),
            ("rel_rmse", "rel. RMSE")]
    head = "".join(f'<th scope="col">{escape(lbl)}</th>' for _, lbl in cols)
    rows = []
    th = get(summary, "commands.thrust", {})
    tq = get(summary, "commands.torque", {})
    rows.append(("f [N]", [get(th, "rmse_N"), get(th, "max_abs_N"), get(th, "bias_N"),
                           get(th, "corr"), get(th, "lag_s"), get(th, "first_divergence_s"),
                           get(th, "rel_rmse")]))
    for i, c in enumerate("xyz"):
        vals = []
        for k in ("rmse_Nm", "max_abs_Nm", "bias_Nm", "corr", "lag_s", "first_divergence_s",
                  "rel_rmse"):
            arr = get(tq, k)
            vals.append(arr[i] if isinstance(arr, (list, tuple)) and len(arr) > i else None)
        rows.append((f"tau_{c} [N m]", vals))
    trs = "".join(f'<tr><th scope="row">{escape(n)}</th>'
                  + "".join(f'<td class="num">{fmt_num(v)}</td>' for v in vals) + "</tr>"
                  for n, vals in rows)
    n = fmt_num(get(summary, "commands.n_compared"))
    return ('<div class="block" id="commands"><h3>Command comparison</h3>'
            '<table class="cmp"><caption>'
            f"Recomputed minus logged, per channel, over {n} compared steps ('first divergence':"
            " first time the error exceeds the replay tolerance)</caption><thead><tr>"
            f'<th scope="col">Channel</th>{head}</tr></thead><tbody>{trs}</tbody></table>'
            "</div>")


def _violations(summary: Mapping[str, Any], limit: int = 50) -> str:
    v = get(summary, "safety.violations", [])
    if not isinstance(v, (list, tuple)) or not v:
        return ('<div class="block" id="violations"><h3>Safety violations</h3><p>No interval with '
                "|s_z| &lt; gamma (or no relative altitude to judge).</p></div>")
    rows = []
    for item in list(v)[:limit]:
        if not isinstance(item, Mapping):
            continue
        a, b = item.get("start_s"), item.get("end_s")
        dur = (float(b) - float(a)) if _is_num(a) and _is_num(b) else None
        rows.append(f"<tr><td>{escape(str(item.get('source', 'n/a')))}</td>"
                    f'<td class="num">{fmt_num(a)}</td><td class="num">{fmt_num(b)}</td>'
                    f'<td class="num">{fmt_num(dur)}</td>'
                    f'<td class="num">{fmt_num(item.get("min_clearance_m"))}</td></tr>')
    more = (f"<p>{len(v) - limit} more intervals not shown (see summary.json).</p>"
            if len(v) > limit else "")
    return ('<div class="block" id="violations"><h3>Safety violations</h3>'
            '<table class="viol"><caption>'
            "Intervals with |s_z| &lt; gamma</caption><thead><tr><th scope=\"col\">Source</th>"
            '<th scope="col">start [s]</th><th scope="col">end [s]</th>'
            '<th scope="col">duration [s]</th><th scope="col">min clearance [m]</th></tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table>{more}</div>")



def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    except (TypeError, ValueError):
        return a == b


def _config(summary: Mapping[str, Any]) -> str:
    """The parameter list (Flight Review's "non-default parameters" first): every key of the
    effective configuration, with the default beside it and the changed ones highlighted."""
    cfg = get(summary, "config")
    if not isinstance(cfg, Mapping):
        return ('<div class="block" id="config"><h3>Configuration</h3><p>The summary carries no '
                "configuration.</p></div>")
    from quadlog.config import Config, to_dict

    defaults = _flatten(to_dict(Config()))
    flat = _flatten(cfg)
    rows = []
    changed = 0
    for k in sorted(flat, key=lambda k: (k in defaults and _same(flat[k], defaults[k]), k)):
        v = flat[k]
        d = defaults.get(k, "(not a known key)")
        diff = k not in defaults or not _same(v, d)
        changed += diff
        rows.append(f'<tr{" class=nondefault" if diff else ""}><th scope="row"><code>'
                    f"{escape(k)}</code></th><td>{escape(json.dumps(v, default=str))}</td>"
                    f"<td>{escape(json.dumps(d, default=str))}</td>"
                    f'<td>{"changed" if diff else ""}</td></tr>')
    head = ('<thead><tr><th scope="col">key</th><th scope="col">value</th>'
            '<th scope="col">default</th><th scope="col"></th></tr></thead>')
    return ('<div class="block" id="config"><h3>Configuration</h3>'
            f'<p>{changed} of {len(flat)} parameters differ from the defaults (highlighted). '
            f"Config hash <code>{escape(str(get(summary, 'config_hash', 'n/a')))}</code>.</p>"
            f'<table class="params" id="params-changed"><caption>Non-default parameters'
            f"</caption>{head}<tbody>" + ("".join(rows[:changed]) or
                                         '<tr><td colspan="4">none: the defaults</td></tr>')
            + '</tbody></table><details><summary>All parameters</summary><table class="params">'
            f'{head}<tbody>' + "".join(rows) + "</tbody></table></details></div>")

