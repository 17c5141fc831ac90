"""The page around the report's tables and charts: the sections with their sticky navigation
(Summary, Safety, Tracking, Control, Actuators, Estimation, Vision, IMU, Log, Config), the charts
of a section in a responsive grid (one column below about 1300 px, two at 1400 px, more on wider
screens), the event-marker legend once per section, the embedded data and the inlined assets
(CSS, the vendored uPlot, report.js).

A panel without data is not drawn as an empty box: its section lists it once, with the reason,
under "Not drawn here" (the list item keeps the panel's id, so links to it still land).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from quadlog.report import model as PN

#: (key, title) of the page's sections, in reading order; a panel's ``section`` is a key
SECTIONS = (("summary", "Summary"), ("safety", "Safety"), ("tracking", "Tracking"),
            ("control", "Control"), ("actuators", "Actuators"), ("estimation", "Estimation"),
            ("vision", "Vision"), ("imu", "IMU"), ("log", "Log"), ("config", "Config"))
SECTION_KEYS = tuple(k for k, _ in SECTIONS)

HELP = ("Drag across a chart to zoom in time (all charts follow), mouse wheel to zoom about the "
        "cursor, shift + drag to pan, double-click or \u201creset zoom\u201d for the whole run; "
        "click a legend entry to hide or show its line, \u201c+N more\u201d shows the rest of a "
        "legend. The legends read the values under the cursor.")


def asset(name: str) -> str:
    return (Path(__file__).parent / name).read_text(encoding="utf-8")


def nav(extra_links: Sequence[tuple[str, str]] = ()) -> str:
    """The sticky navigation: one link per section, the zoom reset and the chart help."""
    li = "".join(f'<li><a href="#sec-{k}">{escape(t)}</a></li>' for k, t in SECTIONS)
    li += "".join(f'<li><a href="#{a}">{escape(t)}</a></li>' for a, t in extra_links)
    return (f'<nav id="nav" class="secnav" aria-label="Sections"><ol>{li}</ol>'
            '<button type="button" id="reset-zoom">reset zoom</button>'
            f'<details class="help"><summary>charts: how to</summary><p>{escape(HELP)}</p>'
            "</details></nav>")


def figure_html(p: PN.Panel) -> str:
    notes = "".join(f'<p class="fignote">{escape(n)}</p>' for n in p.notes)
    cap = (f"<figcaption><strong>{escape(p.title)}.</strong> {escape(p.caption)}</figcaption>"
           f"{notes}")
    cls = "plot wide" if p.wide else "plot"
    body = p.html if p.html is not None else \
        (f'<div class="charts{" cols2" if p.chart_cols == 2 else ""}" id="{p.id}-charts" '
         f'role="img" aria-label="{escape(p.title)}"></div>')
    return (f'<figure id="{p.id}" class="{cls}" data-plot="{p.id}" data-section="{p.section}">'
            f"{body}{cap}</figure>")


def event_key(spec: Mapping[str, Any]) -> str:
    """The event markers' legend (once per section): colour, name and time of each event."""
    runs = spec.get("runs", [])
    items = []
    for r in runs:
        for ev in r.get("events", []):
            who = f"{r['name']}: " if len(runs) > 1 else ""
            items.append(f'<span class="key"><i class="ev" style="border-color:'
                         f'{escape(str(ev["color"]))}"></i>{escape(who + ev["label"])} at '
                         f'{ev["t"]:.3g} s</span>')
    bands = ""
    ph = next((r["phases"] for r in runs if r.get("phases")), None)
    if ph:
        seen = list(dict.fromkeys(sp[2] for sp in ph["spans"]))
        keys = " ".join(f'<span class="key"><i style="background:'
                        f'{escape(ph["colors"].get(p, "#ddd"))}"></i>'
                        f"{escape(PN.PHASE_LABELS.get(p, p))}</span>" for p in seen)
        modes = ", ".join(dict.fromkeys(escape(m[2]) for m in ph["modes"]))
        bands = ('<span class="evkey-h">Flight phases (band along the top of each time chart'
                 + (", modes below it" if modes else "") + f"):</span> {keys}"
                 + (f" modes: {modes}" if modes else "")
                 + f' <span class="note">({escape(ph.get("source", ""))})</span>')
    msgs = next((r["messages"] for r in runs if r.get("messages")), None)
    if msgs:
        bands += (("<br>" if bands else "") + '<span class="evkey-h">Log messages:</span> '
                  f"▲ along the bottom of each time chart: {len(msgs)} at warning level or "
                  'worse (<a href="#plot-log-messages">the messages</a>)')
    if not items and not bands:
        return ""
    ev = ('<span class="evkey-h">Event markers on the time charts:</span> ' + " ".join(items)
          if items else "")
    return f'<p class="evkey">{ev}{"<br>" if ev and bands else ""}{bands}</p>'


def section_html(key: str, title: str, blocks: Sequence[str], panels: Sequence[PN.Panel],
                 spec: Mapping[str, Any], lead: str = "") -> str:
    """One section: its heading, the tables (``blocks``), the event key when it draws a time
    chart, the figures in a grid, and the panels without data listed once with why."""
    drawn = [p for p in panels if p.missing is None]
    missing = [p for p in panels if p.missing is not None]
    charted = {c["panel"] for c in spec.get("panels", []) if any(ch.get("time") for ch in
                                                                   c["charts"])}
    ev = event_key(spec) if any(p.id in charted for p in drawn) else ""
    grid = ('<div class="grid">' + "".join(figure_html(p) for p in drawn) + "</div>"
            if drawn else "")
    ml = ""
    if missing:
        ml = ('<div class="notdrawn"><p><strong>Not drawn here</strong> (no data for them in '
              'this log):</p><ul>' + "".join(
                  f'<li id="{p.id}" class="missing" data-plot="{p.id}"><strong>'
                  f"{escape(p.title)}</strong>: {escape(p.missing or '')}</li>"
                  for p in missing) + "</ul></div>")
    empty = "" if blocks or drawn or missing or lead else \
        '<p class="note">Nothing in this section for this log.</p>'
    lead_html = f'<p class="lead">{escape(lead)}</p>' if lead else ""
    return (f'<section id="sec-{key}" class="sec" aria-labelledby="sec-{key}-h">'
            f'<h2 id="sec-{key}-h">{escape(title)}</h2>{lead_html}{"".join(blocks)}{ev}{grid}'
            f"{ml}{empty}</section>")


def by_section(panels: Sequence[PN.Panel]) -> dict[str, list[PN.Panel]]:
    out: dict[str, list[PN.Panel]] = {k: [] for k in SECTION_KEYS}
    for p in panels:
        out[p.section if p.section in out else "control"].append(p)
    return out


def decimation_note(built: Any, n_rows: int) -> str:
    if not built.decimated:
        return ""
    return ("<p class=\"note\">Long signals are decimated for drawing: each line keeps the "
            "minimum and maximum of every group of consecutive samples, in their order, so "
            "peaks and minima are never hidden; as many groups as the 3 MB size budget "
            f"allows ({built.points} time points over all runs, for {n_rows} steps). Every "
            "figure in the tables uses the full traces.</p>")


def _json_num(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        f = float(v)
        return f if math.isfinite(f) else None
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def data_block(spec: Mapping[str, Any]) -> str:
    text = json.dumps(spec, separators=(",", ":"), allow_nan=False, default=_json_num)
    return ('<script id="qd-data" type="application/json">'
            + text.replace("</", "<\\/") + "</script>")


def page(title: str, header: str, main: Sequence[str], spec: Mapping[str, Any] | None,
         footer: str) -> str:
    scripts = ""
    if spec is not None and spec.get("panels"):
        scripts = (data_block(spec) + f"<script>{asset('vendor/uPlot.iife.min.js')}</script>"
                   f"<script>{asset('report.js')}</script>")
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'; img-src data:\">",
        '<meta name="generator" content="quadlog">',
        f"<title>{escape(title)}</title>",
        f"<style>{asset('vendor/uPlot.min.css')}</style>",
        f"<style>{CSS}</style></head><body>",
        header,
        "<main>", *main, "</main>",
        f"<footer>{footer}</footer>",
        scripts,
        "</body></html>",
    ])


CSS = """
:root{--fg:#1f2328;--muted:#59636e;--line:#d1d9e0;--bg2:#f6f8fa;
--pass:#116329;--pass-bg:#dafbe1;--fail:#a40e26;--fail-bg:#ffebe9;--na:#59636e;--na-bg:#eff2f5}
*{box-sizing:border-box}html{scroll-padding-top:52px}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
color:var(--fg);max-width:2600px;margin:0 auto;padding:0 24px 48px;background:#fff}
h1{font-size:1.6em;margin:.5em 0 .4em}h2{font-size:1.35em;margin:1.2em 0 .5em;
border-bottom:2px solid var(--line);padding-bottom:.2em}h3{font-size:1.1em;margin:1em 0 .4em}
.meta{display:grid;grid-template-columns:repeat(auto-fill,minmax(250px,1fr));gap:4px 18px;
margin:0;padding:10px 14px;background:var(--bg2);border:1px solid var(--line);border-radius:6px}
.meta div{display:flex;gap:8px;min-width:0}.meta dt{color:var(--muted);white-space:nowrap}
.meta dd{margin:0;font-weight:600;overflow-wrap:anywhere}.meta .wide{grid-column:span 2}
.secnav{position:sticky;top:0;z-index:20;background:#fffffff2;border-bottom:1px solid var(--line);
display:flex;flex-wrap:wrap;align-items:center;gap:4px 14px;padding:6px 0;margin:0 0 4px}
.secnav ol{display:flex;flex-wrap:wrap;gap:2px 4px;list-style:none;margin:0;padding:0}
.secnav a{display:inline-block;padding:3px 9px;border-radius:5px;text-decoration:none;
color:#0550ae;font-weight:600}.secnav a:hover,.secnav a:focus-visible{background:var(--bg2)}
.secnav button{font:inherit;padding:2px 10px}.secnav .help{font-size:.85em;color:var(--muted)}
.secnav .help p{position:absolute;max-width:560px;background:#fff;border:1px solid var(--line);
padding:8px;margin:4px 0 0;box-shadow:0 4px 12px #0002}
.block{max-width:1400px}
.summary-grid{display:grid;grid-template-columns:1fr;gap:0 28px}
@media (min-width:1400px){.summary-grid{grid-template-columns:minmax(0,1fr) minmax(0,1fr)}}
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
.better{font-weight:700;color:var(--pass)}.worse{color:var(--fail)}
.banner{display:inline-block;font-size:1.2em;font-weight:700;padding:6px 16px;border-radius:6px;
margin:.2em 0 .6em;border:2px solid currentColor}
.notices{border:1px solid var(--line);border-left:6px solid var(--na);border-radius:6px;
padding:4px 16px 8px;background:var(--bg2)}
.notices.warn{border-left-color:#bf8700;background:#fff8c5}
.notices h3{border:0;margin-top:.5em}.notices table{width:auto;background:#fff}
.notices caption{white-space:nowrap}.lead{color:var(--muted);margin:.2em 0 .6em}
.note{color:var(--muted)}tr.flag td.num{color:var(--fail);font-weight:700}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(620px,1fr));gap:4px 28px;
align-items:start}
figure.plot{margin:.6em 0 1.4em;min-width:0;break-inside:avoid;page-break-inside:avoid}
figure.plot.wide{grid-column:1/-1}
figcaption{font-size:.92em;color:var(--fg);margin-top:4px}
.charts{width:100%}
.charts.cols2{display:grid;grid-template-columns:repeat(2,minmax(0,1fr));gap:0 16px}
.chart{margin:0 0 6px;min-width:0}
.chartkey{font-size:.82em;color:var(--muted);margin:0 0 4px 64px}
.key{margin-right:12px;white-space:nowrap}
.key i{display:inline-block;width:14px;height:10px;margin-right:4px;vertical-align:middle}
.key i.ev{width:0;height:12px;border-left:2px dashed}
.evkey{font-size:.85em;color:var(--muted);background:var(--bg2);border:1px solid var(--line);
border-radius:5px;padding:4px 10px;margin:.3em 0 .6em}.evkey-h{font-weight:600;margin-right:8px}
.u-legend{font-size:12px;text-align:left;margin:0 0 0 60px;width:auto;max-width:calc(100% - 60px)}
.u-legend th{font-weight:500}
.u-legend .u-series{padding:0 6px 0 0}.u-legend td{border:0;padding:1px 3px}
.u-legend th,.u-legend td{border:0}.u-legend .u-value{font-variant-numeric:tabular-nums}
.u-legend tr.qd-band{display:none}.u-legend.qd-collapsed tr.qd-more{display:none}
button.qd-more-btn{font:inherit;font-size:11px;margin:0 0 2px 60px;padding:0 6px}
svg.topview{max-width:100%;height:auto;border:1px solid var(--line);background:#fff}
table.params td,table.params th{padding:2px 8px;font-size:.9em}
tr.nondefault{background:#fff8c5}tr.nondefault td:last-child{color:#7d4e00;font-weight:600}
.frames{display:flex;flex-wrap:wrap;gap:16px}.frame{margin:0;max-width:48%}
.framebox{position:relative;display:inline-block;max-width:100%}
.framebox img{display:block;max-width:100%;height:auto}
.framebox svg{position:absolute;left:0;top:0;width:100%;height:100%}
.fignote{font-size:.88em;color:var(--muted);margin:2px 0}
.notdrawn{font-size:.9em;color:var(--muted);border-top:1px dashed var(--line);margin-top:.4em}
.notdrawn ul{margin:.2em 0;padding-left:1.4em}.notdrawn strong{color:var(--fg)}
table.msgs td,table.msgs th{padding:2px 8px;font-size:.88em}
.msgwrap{max-height:420px;overflow:auto;max-width:1400px}
.specgrams{display:grid;grid-template-columns:repeat(auto-fit,minmax(560px,1fr));gap:8px 24px}
svg.specgram{width:100%;height:auto;display:block}
pre{background:var(--bg2);padding:10px;overflow:auto;font-size:.85em;max-height:480px}
footer{margin-top:2em;color:var(--muted);font-size:.85em}
@media print{body{max-width:none;padding:0;font-size:11pt}.secnav{display:none}
.grid{display:block}
.st,.banner,.notices{-webkit-print-color-adjust:exact;print-color-adjust:exact}
details>pre{max-height:none}h2{break-after:avoid}}
"""
