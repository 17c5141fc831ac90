"""The self-contained replay report, ``report.html``, and the what-if comparison report.

One HTML file with everything inline: the page's CSS, the vendored uPlot (quadlog/report/vendor,
51 KB, MIT) and the report's own script (report.js), and the data as base64 float32 in a JSON
block; no network reference (the Content-Security-Policy forbids any), so the file opens
offline, from a mail attachment or an archive. Reading order is what a flight-test engineer
needs first: the verdicts, then the key figures, the warnings and what was skipped, then the
interactive panels (quadlog.report.panels: zoom, pan, a cursor linked across every panel with a
value readout in each legend, legend toggles, event markers), the parameter table with the
non-default values highlighted and the camera frames at key moments. Every value that is
missing, null or NaN in the summary is shown as "n/a" rather than failing: the report must
exist even for a log with no commands, no mocap and no images, and says what was missing.

Without script (print, a locked-down viewer) the tables and captions remain; the charts need
JavaScript.

Input contracts: docs/INTERFACES.md "summary.json" (``summary``) and "Traces" (``traces``).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np
import pandas as pd

from quadlog.errors import QuadlogError
from quadlog.report import panels as PN

REPORT_NAME = "report.html"

VERDICT_ORDER = ("commands_match", "safety", "observer_bound", "tracking_converged",
                 "plausibility")
VERDICT_LABELS = {
    "overall": "Overall",
    "commands_match": "Commands match (logged vs recomputed)",
    "safety": "Safety (clearance |s_z| - gamma >= 0)",
    "observer_bound": "Observer error within M_b (eq. 20)",
    "tracking_converged": "Tracking converged (e_p settles)",
    "plausibility": "Plausible for the vehicle (commands inside the motors' authority)",
}
# text symbols make the status readable without colour (print, colour-vision deficiency)
FLAG = '<span class="flag-mark" title="outside the safe or bounded range">\u26a0 </span>'
STATUS_TEXT = {"pass": ("\u2714", "PASS"), "fail": ("\u2718", "FAIL"), "n/a": ("\u2013", "N/A")}


# ---------------------------------------------------------------------------------------------
# small helpers


def get(d: Any, dotted: str, default: Any = None) -> Any:
    """``get(summary, "safety.min_clearance_m")``: None (or default) when any level is missing."""
    cur = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return default
        cur = cur[part]
    return default if cur is None else cur


def _is_num(v: Any) -> TypeGuard[int | float | np.integer | np.floating]:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def fmt_num(v: Any, unit: str = "", digits: int = 4) -> str:
    """A number with ``digits`` significant digits and its unit; "n/a" for None/NaN/inf/junk."""
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (list, tuple)):
        if not v:
            return "n/a"
        inner = ", ".join(fmt_num(x, "", digits) for x in v)
        return f"[{inner}]" + (f" {unit}" if unit else "")
    if not _is_num(v):
        return escape(str(v))
    f = float(v)
    if not math.isfinite(f):
        return "n/a"
    if isinstance(v, (int, np.integer)):
        s = str(int(v))
    else:
        s = f"{f:.{digits}g}"
    return f"{s} {unit}".rstrip() if unit else s


def fmt_pct(v: Any) -> str:
    """A fraction in [0, 1] as a percentage."""
    if not _is_num(v) or not math.isfinite(float(v)):
        return "n/a"
    return f"{100.0 * float(v):.1f} %"


def status_cell(status: Any) -> str:
    """``<td>`` of a verdict status: colour class plus a symbol and a word."""
    st = str(status).lower() if status is not None else "n/a"
    if st not in STATUS_TEXT:
        return f'<td class="st st-na">{escape(str(status))}</td>'
    sym, word = STATUS_TEXT[st]
    cls = "st-na" if st == "n/a" else f"st-{st}"
    return f'<td class="st {cls}"><span aria-hidden="true">{sym}</span> {word}</td>'


def _log_name(summary: Mapping[str, Any]) -> str:
    name = get(summary, "log.name")
    if name:
        return str(name)
    path = get(summary, "log.path")
    return Path(str(path)).name if path else "(unnamed log)"


def _config_value(summary: Mapping[str, Any], dotted: str, default: Any,
                  used_defaults: list[str]) -> Any:
    v = get(summary, "config." + dotted)
    if v is None:
        used_defaults.append(dotted)
        return default
    return v


# ---------------------------------------------------------------------------------------------
# sections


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
    ]
    dl = "".join(f'<div{" class=wide" if k in ("Path", "Created (UTC)") else ""}><dt>{k}</dt>'
                 f"<dd>{v}</dd></div>" for k, v in items)
    return (f'<header><h1>Replay report: {escape(name)}</h1>'
            f'<dl class="meta">{dl}</dl></header>')


def _fmt_bytes(v: Any) -> str:
    if not _is_num(v):
        return "n/a"
    b = float(v)
    for unit in ("B", "kB", "MB", "GB"):
        if b < 1000 or unit == "GB":
            return f"{b:.0f} {unit}" if unit == "B" else f"{b:.1f} {unit}"
        b /= 1000.0
    return "n/a"  # pragma: no cover


def _verdicts(summary: Mapping[str, Any]) -> str:
    v = get(summary, "verdicts", {})
    if not isinstance(v, Mapping) or not v:
        body = ('<p class="note">The summary has no verdicts (the replay stopped before they '
                'were computed).</p>')
        return f'<section id="verdicts"><h2>Verdicts</h2>{body}</section>'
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
    return f'<section id="verdicts"><h2>Verdicts</h2>{banner}{table}</section>'


def _verdict_row(key: str, v: Mapping[str, Any], strong: bool = False) -> str:
    label = escape(VERDICT_LABELS.get(key, key))
    if strong:
        label = f"<strong>{label}</strong>"
    detail = escape(str(v.get("detail") or ""))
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
        ("Tracking RMSE ||e_p|| (estimate)", fmt_num(g("tracking.position_rmse_m"), "m"),
         f"max {fmt_num(g('tracking.position_max_m'), 'm')}; on truth "
         f"{fmt_num(g('tracking.position_true_rmse_m'), 'm')}"),
        ("Attitude RMSE ||e_R||", fmt_num(g("tracking.attitude_rmse_rad"), "rad"),
         f"max {fmt_num(g('tracking.attitude_max_rad'), 'rad')}; e_Omega RMSE "
         f"{fmt_num(g('tracking.omega_rmse_rad_s'), 'rad/s')}"),
        ("Settling time", fmt_num(g("tracking.settling_time_s"), "s"),
         "first time ||e_p|| enters the settle band and stays"),
        ("Vision error (estimate vs mocap)", fmt_num(g("tracking.vision_rmse_m"), "m"),
         f"detection rate {fmt_pct(g('tracking.detection_rate'))}, "
         f"{fmt_num(g('tracking.dropouts'))} dropouts, longest "
         f"{fmt_num(g('tracking.longest_dropout_s'), 's')}"),
        ("QP", f"slack min {fmt_num(g('safety.qp_slack_min'))}",
         f"status {_fmt_counts(g('safety.qp_status_counts'))}; max iterations "
         f"{fmt_num(g('safety.qp_iter_max'))}"),
    ]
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
    return ('<section id="key-figures"><h2>Key figures</h2><table class="figures"><caption>'
            'Computed on the full traces ("n/a": not computable from this log; see warnings)'
            '</caption><thead><tr><th scope="col">Figure</th><th scope="col">Value</th>'
            f'<th scope="col">Context</th></tr></thead><tbody>{trs}</tbody></table></section>')


def _fmt_counts(d: Any) -> str:
    if not isinstance(d, Mapping) or not d:
        return "n/a"
    return escape(", ".join(f"{k}: {v}" for k, v in d.items()))


def _notices(summary: Mapping[str, Any], plots: Sequence[PN.Panel], extra: Sequence[str]) -> str:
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
    missing = [p for p in plots if p.missing]
    if missing:
        ml = ("<p><strong>Not plotted:</strong></p><ul>"
              + "".join(f'<li><a href="#{p.id}">{escape(p.title)}</a>: {escape(p.missing or "")}'
                        "</li>" for p in missing) + "</ul>")
    else:
        ml = ""
    n = len(items)
    cls = "notices warn" if n else "notices"
    return (f'<section id="warnings" class="{cls}" aria-labelledby="warnings-h">'
            f'<h2 id="warnings-h">Warnings ({n}) and skipped data</h2>{wl}{sk}{ml}</section>')


def _commands_table(summary: Mapping[str, Any]) -> str:
    present = get(summary, "commands.present")
    if not present:
        body = ('<p class="note">The log has no logged commands: there is nothing to compare the '
                'recomputed thrust and torques with (the plots show the recomputed side only).'
                "</p>")
        return f'<section id="commands"><h2>Command comparison</h2>{body}</section>'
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
    return ('<section id="commands"><h2>Command comparison</h2><table class="cmp"><caption>'
            f"Recomputed minus logged, per channel, over {n} compared steps ('first divergence':"
            " first time the error exceeds the replay tolerance)</caption><thead><tr>"
            f'<th scope="col">Channel</th>{head}</tr></thead><tbody>{trs}</tbody></table>'
            "</section>")


def _violations(summary: Mapping[str, Any], limit: int = 50) -> str:
    v = get(summary, "safety.violations", [])
    if not isinstance(v, (list, tuple)) or not v:
        return ('<section id="violations"><h2>Safety violations</h2><p>No interval with '
                "|s_z| &lt; gamma (or no relative altitude to judge).</p></section>")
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
    return ('<section id="violations"><h2>Safety violations</h2><table class="viol"><caption>'
            "Intervals with |s_z| &lt; gamma</caption><thead><tr><th scope=\"col\">Source</th>"
            '<th scope="col">start [s]</th><th scope="col">end [s]</th>'
            '<th scope="col">duration [s]</th><th scope="col">min clearance [m]</th></tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table>{more}</section>")


def _figure_html(p: PN.Panel) -> str:
    notes = "".join(f'<p class="fignote">{escape(n)}</p>' for n in p.notes)
    cap = (f"<figcaption><strong>{escape(p.title)}.</strong> {escape(p.caption)}</figcaption>"
           f"{notes}")
    if p.missing is not None:
        return (f'<figure id="{p.id}" class="plot missing" data-plot="{p.id}">'
                f'<div class="placeholder" role="img" aria-label="{escape(p.title)}: not '
                f'available">Not available: {escape(p.missing)}</div>{cap}</figure>')
    body = p.html if p.html is not None else \
        f'<div class="charts" id="{p.id}-charts" role="img" aria-label="{escape(p.title)}"></div>'
    return f'<figure id="{p.id}" class="plot" data-plot="{p.id}">{body}{cap}</figure>'


def _toc(plots: Sequence[PN.Panel]) -> str:
    fixed = [("verdicts", "Verdicts"), ("key-figures", "Key figures"),
             ("warnings", "Warnings and skipped data"), ("commands", "Command comparison"),
             ("violations", "Safety violations"), ("plots", "Plots"),
             ("config", "Configuration")]
    li = "".join(f'<li><a href="#{a}">{escape(t)}</a></li>' for a, t in fixed)
    pl = "".join(f'<li><a href="#{p.id}">{escape(p.title)}</a>'
                 + (' <span class="na">(not available)</span>' if p.missing else "") + "</li>"
                 for p in plots)
    return (f'<nav id="contents" aria-label="Contents"><h2>Contents</h2><div class="toc">'
            f'<div><h3>Sections</h3><ol>{li}</ol></div>'
            f'<div><h3>Plots</h3><ol>{pl}</ol></div></div></nav>')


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
        return ('<section id="config"><h2>Configuration</h2><p>The summary carries no '
                "configuration.</p></section>")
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
    return ('<section id="config"><h2>Configuration</h2>'
            f'<p>{changed} of {len(flat)} parameters differ from the defaults (highlighted). '
            f"Config hash <code>{escape(str(get(summary, 'config_hash', 'n/a')))}</code>.</p>"
            f'<table class="params" id="params-changed"><caption>Non-default parameters'
            f"</caption>{head}<tbody>" + ("".join(rows[:changed]) or
                                         '<tr><td colspan="4">none: the defaults</td></tr>')
            + '</tbody></table><details><summary>All parameters</summary><table class="params">'
            f'{head}<tbody>' + "".join(rows) + "</tbody></table></details></section>")


CSS = """
:root{--fg:#1f2328;--muted:#59636e;--line:#d1d9e0;--bg2:#f6f8fa;
--pass:#116329;--pass-bg:#dafbe1;--fail:#a40e26;--fail-bg:#ffebe9;--na:#59636e;--na-bg:#eff2f5}
*{box-sizing:border-box}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
color:var(--fg);max-width:1280px;margin:0 auto;padding:16px 24px 48px;background:#fff}
h1{font-size:1.6em;margin:.2em 0 .4em}h2{font-size:1.25em;margin:1.4em 0 .5em;
border-bottom:1px solid var(--line);padding-bottom:.2em}
.meta{display:grid;grid-template-columns:repeat(auto-fill,minmax(250px,1fr));gap:4px 18px;
margin:0;padding:10px 14px;background:var(--bg2);border:1px solid var(--line);border-radius:6px}
.meta div{display:flex;gap:8px;min-width:0}.meta dt{color:var(--muted);white-space:nowrap}
.meta dd{margin:0;font-weight:600;overflow-wrap:anywhere}.meta .wide{grid-column:span 2}
table{border-collapse:collapse;width:100%;margin:.4em 0 1em;font-size:.95em}
caption{text-align:left;color:var(--muted);font-size:.9em;padding:2px 0 6px}
th,td{border:1px solid var(--line);padding:5px 9px;text-align:left;vertical-align:top}
thead th{background:var(--bg2)}td.num{font-variant-numeric:tabular-nums;white-space:nowrap}
table.cmp td.num,table.viol td.num,table.skipped td.num{text-align:right}
tbody th{font-weight:500}
.st{font-weight:700;white-space:nowrap;width:7em}
.st-pass{color:var(--pass);background:var(--pass-bg)}
.st-fail{color:var(--fail);background:var(--fail-bg)}
.st-na{color:var(--na);background:var(--na-bg)}
.banner{display:inline-block;font-size:1.2em;font-weight:700;padding:6px 16px;border-radius:6px;
margin:.2em 0 .6em;border:2px solid currentColor}
.notices{border:1px solid var(--line);border-left:6px solid var(--na);border-radius:6px;
padding:4px 16px 8px;background:var(--bg2)}
.notices.warn{border-left-color:#bf8700;background:#fff8c5}
.notices h2{border:0;margin-top:.5em}.notices table{width:auto;background:#fff}
.notices caption{white-space:nowrap}
.note{color:var(--muted)}tr.flag td.num{color:var(--fail);font-weight:700}
.toc{display:grid;grid-template-columns:1fr 2fr;gap:0 32px}
nav h3{font-size:1em;margin:.3em 0}nav ol{margin:.2em 0;padding-left:1.6em}
nav li{margin:1px 0}.na{color:var(--muted)}
figure.plot{margin:1.2em 0 2em;break-inside:avoid;page-break-inside:avoid}
figcaption{font-size:.92em;color:var(--fg);margin-top:4px}
.charts{width:100%}.chart{margin:0 0 6px}.chartkey{font-size:.82em;color:var(--muted);
margin:0 0 4px 64px}.key{margin-right:12px;white-space:nowrap}
.key i{display:inline-block;width:14px;height:10px;margin-right:4px;vertical-align:middle}
.key i.ev{width:0;height:12px;border-left:2px dashed}
.u-legend{font-size:12px;text-align:left;margin-left:60px}.u-legend th{font-weight:500}
.u-legend .u-series{padding:0 6px 0 0}.u-legend td{border:0;padding:1px 3px}
.u-legend th,.u-legend td{border:0}.u-legend .u-value{font-variant-numeric:tabular-nums}
.tools{position:sticky;top:0;background:#fffe;z-index:5;padding:4px 0;font-size:.9em;
color:var(--muted);border-bottom:1px solid var(--line)}
.tools button{font:inherit;padding:2px 10px;margin-right:10px}
svg.topview{max-width:100%;height:auto;border:1px solid var(--line);background:#fff}
table.params td,table.params th{padding:2px 8px;font-size:.9em}
tr.nondefault{background:#fff8c5}tr.nondefault td:last-child{color:#7d4e00;font-weight:600}
.frames{display:flex;flex-wrap:wrap;gap:16px}.frame{margin:0;max-width:48%}
.framebox{position:relative;display:inline-block;max-width:100%}
.framebox img{display:block;max-width:100%;height:auto}
.framebox svg{position:absolute;left:0;top:0;width:100%;height:100%}
.fignote{font-size:.88em;color:var(--muted);margin:2px 0}
.placeholder{border:2px dashed var(--line);color:var(--muted);background:var(--bg2);
padding:28px;text-align:center;border-radius:6px;max-width:1000px}
pre{background:var(--bg2);padding:10px;overflow:auto;font-size:.85em;max-height:480px}
footer{margin-top:2em;color:var(--muted);font-size:.85em}
@media print{body{max-width:none;padding:0;font-size:11pt}nav{display:none}
.st,.banner,.notices{-webkit-print-color-adjust:exact;print-color-adjust:exact}
details>pre{max-height:none}h2{break-after:avoid}}
"""


def _asset(name: str) -> str:
    return (Path(__file__).parent / name).read_text(encoding="utf-8")


def _reference(summary: Mapping[str, Any], extra: list[str]) -> tuple[float, np.ndarray, float]:
    """gamma [m], s_d [m], g [m/s^2] from the summary's config (defaults, and a note, when
    missing or unreadable)."""
    from quadlog.config import ControllerConfig, VehicleConfig

    used_defaults: list[str] = []
    req = summary.get("requirements") if isinstance(summary.get("requirements"), Mapping) \
        else None
    gamma = (req["gamma_m"] if req is not None and req.get("gamma_m") is not None else
             _config_value(summary, "controller.gamma", ControllerConfig().gamma, used_defaults))
    s_d = _config_value(summary, "controller.s_d", ControllerConfig().s_d, used_defaults)
    g = _config_value(summary, "vehicle.g", VehicleConfig().g, used_defaults)
    try:
        s_d_arr = np.asarray(s_d, dtype=float).reshape(3)
        gamma, g = float(gamma), float(g)
    except (TypeError, ValueError):
        used_defaults.append("controller.s_d/gamma, vehicle.g (unreadable)")
        s_d_arr = np.asarray(ControllerConfig().s_d, dtype=float)
        gamma, g = ControllerConfig().gamma, VehicleConfig().g
    if used_defaults:
        extra.append("the summary has no " + ", ".join(f"config.{k}" for k in used_defaults)
                     + ": the plots' reference lines use the default configuration")
    return gamma, s_d_arr, g


def _run(name: str, df: pd.DataFrame | None, summary: Mapping[str, Any] | None,
         diverged_at_s: float | None = None) -> PN.Run:
    d = df if isinstance(df, pd.DataFrame) else pd.DataFrame()
    summ = summary if isinstance(summary, Mapping) else {}
    t0 = None
    if "stamp_ns" in d.columns and len(d) and d["stamp_ns"].dtype.kind in "iu":
        t0 = int(d["stamp_ns"].iloc[0])
    div = diverged_at_s if diverged_at_s is not None else PN.diverged_at(summ, d)
    return PN.Run(name=name, df=d, t=PN.time_axis(d), summary=summ, diverged_at_s=div, t0_ns=t0)


def _data_block(built: PN.Built) -> str:
    text = json.dumps(built.spec, separators=(",", ":"), allow_nan=False, default=_json_num)
    return ('<script id="qd-data" type="application/json">'
            + text.replace("</", "<\\/") + "</script>")


def _json_num(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        f = float(v)
        return f if math.isfinite(f) else None
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _page(title: str, header: str, main: Sequence[str], built: PN.Built | None,
          footer: str) -> str:
    scripts = ""
    if built is not None and built.spec["panels"]:
        scripts = (_data_block(built) + f"<script>{_asset('vendor/uPlot.iife.min.js')}</script>"
                   f"<script>{_asset('report.js')}</script>")
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'; img-src data:\">",
        '<meta name="generator" content="quadlog">',
        f"<title>{escape(title)}</title>",
        f"<style>{_asset('vendor/uPlot.min.css')}</style>",
        f"<style>{CSS}</style></head><body>",
        header,
        "<main>", *main, "</main>",
        f"<footer>{footer}</footer>",
        scripts,
        "</body></html>",
    ])


def _plots_section(built: PN.Built, n_rows: int) -> str:
    decim = ""
    if built.decimated:
        decim = ("<p class=\"note\">Long signals are decimated for drawing: each line keeps the "
                 "minimum and maximum of every group of consecutive samples, in their order, so "
                 "peaks and minima are never hidden; as many groups as the 3 MB size budget "
                 f"allows ({built.points} time points over all runs, for {n_rows} steps). Every "
                 "figure in the tables uses the full traces.</p>")
    tools = ('<div class="tools"><button type="button" id="reset-zoom">reset zoom</button>'
             "Drag across a chart to zoom in time (all charts follow), mouse wheel to zoom about "
             "the cursor, shift + drag to pan, double-click to reset; click a legend entry to "
             "hide or show its line. The legends read the values under the cursor.</div>")
    return (f'<section id="plots"><h2>Plots</h2>{decim}{tools}'
            + "".join(_figure_html(p) for p in built.panels) + "</section>")


def render_report(summary: Mapping[str, Any] | None, traces: pd.DataFrame | None, *,
                  extras: Mapping[str, Any] | None = None,
                  budget_bytes: int = PN.DATA_BUDGET_BYTES) -> str:
    """The report as one HTML string (see :func:`write_report`)."""
    summary = summary if isinstance(summary, Mapping) else {}
    # (the replay passes a DataFrame of file-backed columns, quadlog._spill)
    df = traces if isinstance(traces, pd.DataFrame) else pd.DataFrame()
    extra: list[str] = []
    gamma, s_d, g = _reference(summary, extra)
    run = _run(_log_name(summary), df, summary)
    cfg = get(summary, "config", {})
    ctx = PN.Ctx(runs=[run], gamma_m=gamma, s_d_m=s_d, g_mps2=g,
                 config=cfg if isinstance(cfg, Mapping) else {}, extras=dict(extras or {}))
    built = PN.build(ctx, budget_bytes=budget_bytes)
    if len(df) == 0:
        extra.append("the traces are empty: the replay produced no steps, so nothing is plotted")
    if "t_s" not in df.columns and len(df):
        extra.append("traces have no t_s column: plots use "
                     + ("stamp_ns" if "stamp_ns" in df.columns else "the step index"))
    if run.diverged_at_s is not None:
        extra.append(f"the run diverged at t = {run.diverged_at_s:.3f} s: everything after it is "
                     "shaded in the plots and is not a valid replay of the flight")
    n = len(df)
    name = _log_name(summary)
    main = [
        _verdicts(summary),
        _key_figures(summary),
        _notices(summary, built.panels, extra),
        _toc(built.panels),
        _commands_table(summary),
        _violations(summary),
        _plots_section(built, n),
        _config(summary),
    ]
    footer = (f"Generated by quadlog {escape(str(get(summary, 'quadlog_version', '')))} "
              f"(schema {escape(str(get(summary, 'schema', 'n/a')))}). Frames: paper world z "
              "down, body FRD; altitudes are shown positive up (-s_z). Charts: uPlot 1.6.32 "
              "(MIT), inlined.")
    return _page(f"quadlog replay: {name}", _header(summary, n), main, built, footer)


def _atomic_write(target: Path, text: str, what: str) -> Path:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise QuadlogError(f"cannot create the {what} folder: {err.strerror}",
                           path=target.parent) from None
    try:
        fd, tmp = tempfile.mkstemp(prefix=".report-", suffix=".html", dir=target.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only; a report is meant to be shared
        os.replace(tmp, target)
    except OSError as err:
        raise QuadlogError(f"cannot write the {what}: {err.strerror}", path=target) from None
    return target


def write_report(out_dir: str | os.PathLike[str], summary: Mapping[str, Any] | None,
                 traces: pd.DataFrame | None, *, extras: Mapping[str, Any] | None = None,
                 budget_bytes: int = PN.DATA_BUDGET_BYTES) -> Path:
    """Write ``out_dir/report.html`` and return its path.

    Args:
        out_dir: output folder (created when missing).
        summary: the summary.json dict (docs/INTERFACES.md); any key may be missing or null.
        traces: one row per replay step (docs/INTERFACES.md "Traces"); may be empty or None.
        extras: what the replay computed beside the traces: ``"spectra"`` (the raw-IMU PSD of
            :func:`quadlog.report.spectra.imu_spectra`), ``"imu"`` (``stamp_ns``, ``gyro``,
            ``accel`` arrays at the IMU's rate, drawn as raw-sensor panels), ``"mixer"``
            (``{"allocation": (4, 4) motor thrusts per (f, tau), "motor_thrust_max": N}``, the
            simulator's quad-X mixer) and ``"frames"`` (camera frames with detected corners,
            :mod:`quadlog.report.frames`). Panels whose extra is absent say so.
        budget_bytes: size budget of the embedded chart data.

    The file is written to a temporary name and renamed, so a crash never leaves half a
    report. Raises :class:`~quadlog.errors.QuadlogError` when the folder cannot be written.
    """
    text = render_report(summary, traces, extras=extras, budget_bytes=budget_bytes)
    return _atomic_write(Path(out_dir) / REPORT_NAME, text, "report")


def _table_html(caption: str, table: Any) -> str:
    if isinstance(table, pd.DataFrame):
        head = "".join(f'<th scope="col">{escape(str(c))}</th>' for c in table.columns)
        rows = "".join("<tr>" + "".join(
            f'<td class="num">{fmt_num(v)}</td>' if _is_num(v) else f"<td>{fmt_num(v)}</td>"
            for v in r) + "</tr>" for r in table.itertuples(index=False))
    else:  # (columns, rows)
        cols, body = table
        head = "".join(f'<th scope="col">{escape(str(c))}</th>' for c in cols)
        rows = "".join("<tr>" + "".join(
            f'<td class="num">{fmt_num(v)}</td>' if _is_num(v) else f"<td>{fmt_num(v)}</td>"
            for v in r) + "</tr>" for r in body)
    return (f'<table class="cmp"><caption>{escape(caption)}</caption><thead><tr>{head}</tr>'
            f"</thead><tbody>{rows}</tbody></table>")


def render_comparison_report(path: str | os.PathLike[str], title: str,
                             runs: Sequence[tuple[str, pd.DataFrame]],
                             tables: Sequence[tuple[str, Any]] | Mapping[str, Any] | None = None,
                             *, summaries: Mapping[str, Mapping[str, Any]] | None = None,
                             diverged_at_s: Mapping[str, float | None] | None = None,
                             notes: Sequence[str] = (),
                             config: Mapping[str, Any] | None = None,
                             extras: Mapping[str, Any] | None = None,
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
        tables: tables shown above the plots: (caption, pandas.DataFrame) pairs, (caption,
            (columns, rows)) pairs, or a {caption: DataFrame} mapping (e.g. the candidates'
            metrics and verdicts).
        summaries: run name -> its summary dict (events: minimum clearance, settling; the
            divergence time; the first run's config gives gamma and s_d).
        diverged_at_s: run name -> time [s] the run diverged (overrides the summary's
            ``diverged_at_s`` / ``commands.diverged_t_s`` and a ``diverged`` trace column).
            A diverged run is shaded and hatched after that time and its legend says so.
        notes: lines shown in the warnings box (e.g. assumptions of the re-flight).
        config: the configuration dict for the reference lines and the parameter table
            (default: the first run's summary's ``config``).
        extras: as :func:`write_report`'s (e.g. ``{"mixer": {"allocation":
            QuadXMixer(cfg.vehicle).A_inv, "motor_thrust_max": ...}}`` for the motor panel;
            the raw-IMU extras belong to the first run).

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
    tparts = "".join(_table_html(cap, t) for cap, t in (tables or []))
    runs_tbl = _table_html("Runs overlaid (colour in the charts)", (
        ["run", "steps", "duration [s]", "diverged at [s]"],
        [[r.name, len(r.df), float(r.t[-1] - r.t[0]) if len(r.t) > 1 else None,
          r.diverged_at_s] for r in rs]))
    header = (f"<header><h1>{escape(title)}</h1><p>" + ", ".join(
        f'<span style="color:{escape(str(d["color"]))};font-weight:700">\u25a0 '
        f"{escape(d['name'])}</span>" for d in built.spec["runs"]) + "</p></header>")
    main = [f'<section id="tables"><h2>Comparison</h2>{runs_tbl}{tparts}</section>',
            _notices({}, built.panels, extra), _toc(built.panels),
            _plots_section(built, max((len(r.df) for r in rs), default=0)),
            _config({"config": cfg}) if cfg else ""]
    return _atomic_write(Path(path), _page(title, header, main, built,
                                           "Generated by quadlog (comparison report)."),
                         "comparison report")
