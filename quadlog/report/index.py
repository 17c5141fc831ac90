"""The batch index page, ``index.html``: one row per log x variant, verdicts, links to reports.

Self-contained and offline: inline CSS and a tiny inline script that sorts the table when a
header is clicked (again: reverse) and filters rows by a typed text. Without script the table is
still complete and readable. The page depends only on its inputs (no clock, no absolute paths),
so the same batch gives a byte-identical file (quadlog.batch compares index files across
executors).

Row contract (quadlog.batch.index.make_row): ``report`` (a link relative to the index, or None),
``status`` ("ok" | "failed" | "skipped"), ``reason`` (why not ok, or None) and the metric and
verdict columns named in ``columns`` (verdict values "pass" | "fail" | "n/a" | "error").
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

from quadlog.errors import QuadlogError

REQUIRED = ("status", "reason", "report")

# value -> (css class, symbol): the symbol keeps the meaning readable without colour
_BADGES = {
    "pass": ("st-pass", "\u2714"), "ok": ("st-pass", "\u2714"),
    "pass-assumed": ("st-pass", "\u2714"),
    "fail": ("st-fail", "\u2718"), "failed": ("st-fail", "\u2718"),
    "error": ("st-fail", "\u2718"),
    "n/a": ("st-na", "\u2013"), "skipped": ("st-skip", "\u25cb"),
}

_CSS = """
:root{--line:#d1d9e0;--bg2:#f6f8fa;--muted:#59636e}
body{font:13px/1.35 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
color:#1f2328;margin:0 auto;padding:12px 16px 40px;max-width:1600px}
h1{font-size:1.5em;margin:.2em 0 .3em}.counts{margin:.2em 0 .8em;color:var(--muted)}
.counts b{color:#1f2328}
.tools{margin:.4em 0}.tools input{font:inherit;padding:4px 8px;width:22em}
.wrap{overflow-x:auto}
table{border-collapse:collapse;font-size:.93em;width:100%}
caption{text-align:left;color:var(--muted);padding:0 0 6px}
th,td{border:1px solid var(--line);padding:3px 5px;text-align:left;vertical-align:top}
thead th{font-size:.92em;line-height:1.2}td.log{max-width:11em;overflow:hidden;
text-overflow:ellipsis;white-space:nowrap}
thead th{background:var(--bg2);position:sticky;top:0;z-index:1}
th button{all:unset;cursor:pointer;display:block;font-weight:600}
th button:focus-visible{outline:2px solid #0969da}
th button::after{content:" \\21C5";color:#8c959f;font-weight:400}
th[aria-sort=ascending] button::after{content:" \\25B2"}
th[aria-sort=descending] button::after{content:" \\25BC"}
td.num{font-variant-numeric:tabular-nums;text-align:right;white-space:nowrap}
td.st{font-weight:700;white-space:nowrap}
.st-pass{color:#116329;background:#dafbe1}.st-fail{color:#a40e26;background:#ffebe9}
.st-na{color:var(--muted);background:#eff2f5}.st-skip{color:#7d4e00;background:#fff8c5}
td.empty{color:var(--muted)}tr.hidden{display:none}
td.reason{max-width:16em;overflow:hidden;text-overflow:ellipsis;white-space:nowrap;
color:#7d4e00}td.unexp{white-space:normal;max-width:10em}
td.st-xfail,td.st-unexp{white-space:normal;max-width:7.5em}
.st-xfail{color:#3e1f79;background:#e8defa}.st-unexp{color:#7d4e00;background:#ffd8a8}
span.st{padding:0 4px;border-radius:3px;font-weight:600}
.runcharts{display:flex;flex-wrap:wrap;gap:8px 32px;margin:.2em 0 .6em}
.runcharts figure{margin:0}.runcharts svg{max-width:100%;height:auto}
.tools{display:flex;gap:16px;align-items:baseline;flex-wrap:wrap}
.chooser summary{cursor:pointer}.chooser label{display:inline-block;margin:2px 10px 2px 0}
@media print{.tools{display:none}thead th{position:static}
td.st{-webkit-print-color-adjust:exact;print-color-adjust:exact}}
"""

# Sort: numbers numerically (data-v), text with a natural order; empty cells always last.
_JS = """
(function(){
var table=document.getElementById('index');
if(!table){return;}
var tbody=table.tBodies[0];
var heads=table.tHead.rows[0].cells;
function key(td){
  if(!td||td.classList.contains('empty')){return null;}
  var v=td.getAttribute('data-v');
  if(v!==null&&v!==''&&!isNaN(Number(v))){return Number(v);}
  return (td.getAttribute('data-s')||td.textContent).trim().toLowerCase();
}
function cmp(a,b){
  if(a===null&&b===null){return 0;}
  if(a===null){return 1;}
  if(b===null){return -1;}
  if(typeof a==='number'&&typeof b==='number'){return a-b;}
  return String(a).localeCompare(String(b),undefined,{numeric:true});
}
function sortBy(i){
  var th=heads[i];
  var asc=th.getAttribute('aria-sort')!=='ascending';
  for(var j=0;j<heads.length;j++){heads[j].removeAttribute('aria-sort');}
  th.setAttribute('aria-sort',asc?'ascending':'descending');
  var rows=Array.prototype.slice.call(tbody.rows);
  var keyed=rows.map(function(r,n){return {r:r,k:key(r.cells[i]),n:n};});
  keyed.sort(function(x,y){
    if(x.k===null||y.k===null){var e=cmp(x.k,y.k);return e!==0?e:x.n-y.n;}
    var c=cmp(x.k,y.k);
    return c!==0?(asc?c:-c):x.n-y.n;
  });
  keyed.forEach(function(o){tbody.appendChild(o.r);});
}
for(var i=0;i<heads.length;i++){
  (function(i){
    var b=heads[i].querySelector('button');
    if(b){b.addEventListener('click',function(){sortBy(i);});}
  })(i);
}
var hide=document.getElementById('colhide');
var boxes=document.querySelectorAll('.chooser input[data-col]');
function applyCols(){
  var css='';
  Array.prototype.forEach.call(boxes,function(b){
    if(!b.checked){css+='.c'+b.getAttribute('data-col')+'{display:none}';}
  });
  if(hide){hide.textContent=css;}
}
Array.prototype.forEach.call(boxes,function(b){b.addEventListener('change',applyCols);});
var box=document.getElementById('filter');
if(box){
  box.addEventListener('input',function(){
    var q=box.value.trim().toLowerCase();
    var shown=0;
    Array.prototype.forEach.call(tbody.rows,function(r){
      var hit=!q||r.textContent.toLowerCase().indexOf(q)>=0;
      r.classList.toggle('hidden',!hit);
      if(hit){shown++;}
    });
    var c=document.getElementById('shown');
    if(c){c.textContent=shown;}
  });
}
})();
"""


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: dotted key -> readable label with its unit (the key itself is the header's tooltip)
LABELS = {
    "report": "Report", "log": "Log", "variant": "Variant", "state_source": "State source",
    "status": "Run", "overall": "Overall", "outcome": "Expected outcome",
    "commands_match": "Commands", "safety": "Safety", "observer_bound": "Observer bound",
    "tracking_converged": "Tracking", "plausibility": "Plausible", "n_steps": "Steps",
    "actuators_within_limits": "Actuators",
    "commands.thrust.rmse_N": "Thrust RMSE [N]", "commands.thrust.rel_rmse": "Thrust rel. RMSE",
    "safety.min_clearance_m": "Min clearance, estimate [m]",
    "safety.min_clearance_true_m": "Min clearance, truth [m]",
    "safety.time_below_gamma_true_s": "Below gamma, truth [s]",
    "safety.time_below_gamma_s": "Below gamma, estimate [s]",
    "safety.cbf_active_fraction": "CBF active [fraction]",
    "observer.bound_violations": "M_b violations [steps]",
    "tracking.position_rmse_m": "Position RMSE [m]",
    "tracking.settling_time_s": "Settling time [s]",
    "config": "Config from", "config_hash": "Config hash", "reason": "Reason",
}
_UNITS = (("_Nm", "N m"), ("_mps2", "m/s^2"), ("_rad_s", "rad/s"), ("_rad", "rad"),
          ("_hz", "Hz"), ("_N", "N"), ("_m", "m"), ("_s", "s"))
#: hidden until chosen in the column chooser (the page fits 1400 px without them)
HIDDEN = ("status", "n_steps", "commands.thrust.rel_rmse", "safety.time_below_gamma_true_s")


def label(col: str) -> str:
    """Readable header of a column: the known label, else the last part of the dotted key
    with its unit suffix as ``[unit]``."""
    if col in LABELS:
        return LABELS[col]
    last = col.split(".")[-1]
    for suf, unit in _UNITS:
        if last.endswith(suf) and len(last) > len(suf):
            return f"{last[:-len(suf)].replace('_', ' ')} [{unit}]"
    return last.replace("_", " ")


def labels(cols: Sequence[str]) -> list[str]:
    """The headers of ``cols``: :func:`label`, and where two would read the same (e.g.
    ``tracking.position_rmse_m`` and ``fidelity.position_rmse_m``, both "position RMSE [m]"),
    each derived one prefixed with its first key part ("Fidelity: position rmse [m]"); the
    dotted key itself as the last resort. No two columns share a label."""
    out = [label(c) for c in cols]
    for _ in range(2):
        seen: dict[str, list[int]] = {}
        for i, lb in enumerate(out):
            seen.setdefault(lb.lower(), []).append(i)
        clash = [ix for ix in seen.values() if len(ix) > 1]
        if not clash:
            return out
        for ix in clash:
            for i in ix:
                c = cols[i]
                if _ == 0 and c not in LABELS and "." in c:
                    out[i] = f"{c.split('.')[0].replace('_', ' ').capitalize()}: {out[i]}"
                elif _ == 1:
                    out[i] = c
    return out


def _td(i: int, body: str, cls: str = "", attrs: str = "") -> str:
    c = f"c{i}" + (f" {cls}" if cls else "")
    return f'<td class="{c}"{attrs}>{body}</td>'


def _cell(i: int, col: str, v: Any, row: Mapping[str, Any]) -> str:
    raw = row.get("expect")
    expect: Mapping[str, Any] = raw if isinstance(raw, Mapping) else {}
    if col == "report":
        if v:
            return _td(i, f'<a href="{escape(str(v), quote=True)}">report</a>', "",
                       f' data-s="{escape(str(v))}"')
        return _td(i, "\u2014", "empty")
    if v is None or (isinstance(v, float) and not math.isfinite(v)) or v == "":
        return _td(i, "\u2014", "empty")
    if col == "log":
        s = str(v)
        name = s.rstrip("/").rsplit("/", 1)[-1]
        return _td(i, escape(name), "log", f' title="{escape(s)}" data-s="{escape(name)}"')
    if col == "state_source":
        used = row.get("source_used")
        text = escape(str(v)) if not used or used == v else \
            f"{escape(str(v))} \u2192 <b>{escape(str(used))}</b>"
        return _td(i, text, "", f' data-s="{escape(str(used or v))}" title="requested '
                   f'{escape(str(v))}, used {escape(str(used or v))}"')
    if col == "config_hash":
        s = str(v)
        return _td(i, f"<code>{escape(s[:8])}</code>", "", f' title="{escape(s)}"')
    if col == "outcome":
        s = str(v)
        if s == "as expected":
            return _td(i, "\u2714 as expected", "st st-pass", ' data-s="0"')
        return _td(i, f"\u26a0 {escape(s.removeprefix('unexpected: '))}", "st st-unexp unexp",
                   f' data-s="1" title="{escape(s)}"')
    if col == "reason":
        return _td(i, escape(str(v)), "reason", f' title="{escape(str(v))}"')
    if isinstance(v, bool):
        return _td(i, "yes" if v else "no", "", f' data-s="{int(v)}"')
    if _is_num(v):
        text = str(v) if isinstance(v, int) else f"{float(v):.4g}"
        return _td(i, escape(text), "num", f' data-v="{v!r}" title="{v!r}"')
    s = str(v)
    low = s.lower()
    exp = expect.get(col)
    if col == "overall" and expect and row.get("outcome") == "as expected" and low == "fail":
        exp = "fail"
    if exp == "fail" and low == "fail":  # what the pipeline asked for: its own colour
        return _td(i, '<span aria-hidden="true">\u2718</span> fail (expected)', "st st-xfail",
                   ' data-s="fail" title="an expected fail: not counted as a failure"')
    if exp is not None and exp != low and col != "overall":
        sym = _BADGES.get(low, ("", "?"))[1]
        return _td(i, f'<span aria-hidden="true">{sym}</span> {escape(s)} (unexpected)',
                   "st st-unexp", f' data-s="{escape(low)}" title="expected {escape(exp)}"')
    badge = _BADGES.get(low)
    if badge:
        cls, sym = badge
        return _td(i, f'<span aria-hidden="true">{sym}</span> {escape(s)}', f"st {cls}",
                   f' data-s="{escape(low)}"')
    return _td(i, escape(s))


def _bars(title: str, unit: str, items: Sequence[tuple[str, float | None, str]],
          zero_bad: bool) -> str:
    """A horizontal bar chart (inline SVG) of one figure per run; negative bars red when
    ``zero_bad`` (a clearance below zero is a violation)."""
    vals = [v for _, v, _ in items if v is not None]
    if not vals:
        return ""
    lo, hi = min(0.0, min(vals)), max(0.0, max(vals))
    span = (hi - lo) or 1.0
    lw, bw, rh = 210, 230, 18
    h = 26 + rh * len(items)

    def x(v: float) -> float:
        return lw + (v - lo) / span * bw

    out = [f'<figure class="bars"><svg viewBox="0 0 {lw + bw + 70} {h}" width="{lw + bw + 70}" '
           f'height="{h}" role="img" aria-label="{escape(title)}">',
           f'<text x="0" y="13" font-weight="600" font-size="12">{escape(title)} [{unit}]</text>',
           f'<line x1="{x(0):.1f}" y1="18" x2="{x(0):.1f}" y2="{h}" stroke="#8c959f"/>']
    for k, (name, v, tip) in enumerate(items):
        y = 22 + rh * k
        out.append(f'<text x="{lw - 6}" y="{y + 12}" font-size="11" text-anchor="end">'
                   f"<title>{escape(tip)}</title>{escape(name[:34])}</text>")
        if v is None:
            out.append(f'<text x="{x(0) + 4:.1f}" y="{y + 12}" font-size="11" fill="#59636e">'
                       "n/a</text>")
            continue
        a, b = sorted((x(0), x(v)))
        colour = "#a40e26" if zero_bad and v < 0 else "#0072B2"
        out.append(f'<rect x="{a:.1f}" y="{y + 2}" width="{max(b - a, 1):.1f}" height="{rh - 5}" '
                   f'fill="{colour}"><title>{escape(tip)}: {v:.4g} {unit}</title></rect>')
        out.append(f'<text x="{b + 4:.1f}" y="{y + 12}" font-size="11">{v:.3g}</text>')
    out.append("</svg></figure>")
    return "".join(out)


def _charts(rows: Sequence[Mapping[str, Any]]) -> str:
    def name(r: Mapping[str, Any]) -> str:
        log = str(r.get("log") or "").rstrip("/").rsplit("/", 1)[-1]
        return f"{log} {r.get('variant') or ''} {r.get('source_used') or r.get('state_source')}"

    def num(v: Any) -> float | None:
        return float(v) if _is_num(v) and math.isfinite(float(v)) else None

    clr = []
    for r in rows:
        v = num(r.get("safety.min_clearance_true_m"))
        src = "truth"
        if v is None:
            v, src = num(r.get("safety.min_clearance_m")), "estimate"
        clr.append((name(r), v, f"{r.get('log')} / {r.get('variant')} ({src})"))
    st = [(name(r), num(r.get("tracking.settling_time_s")), f"{r.get('log')} / "
           f"{r.get('variant')}") for r in rows]
    body = _bars("Minimum clearance (truth, else estimate)", "m", clr, True) + \
        _bars("Settling time", "s", st, False)
    return (f'<section class="runcharts" aria-label="charts across runs">{body}</section>'
            if body else "")


def render_index_html(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                      title: str) -> str:
    """The index page as one HTML string (see :func:`write_index_html`)."""
    cols = list(dict.fromkeys(columns))
    for c in REQUIRED:
        if c not in cols:
            cols.append(c)
    cols = ["report", *[c for c in cols if c != "report"]]  # the link first
    if not any(r.get("outcome") for r in rows) and "outcome" in cols:
        cols.remove("outcome")  # no expectations in this batch
    n = len(rows)
    by_status: dict[str, int] = {}
    by_overall: dict[str, int] = {}
    n_xfail = n_unexp = 0
    for r in rows:
        st = str(r.get("status") or "unknown")
        by_status[st] = by_status.get(st, 0) + 1
        ov = r.get("overall")
        if ov is not None:
            by_overall[str(ov)] = by_overall.get(str(ov), 0) + 1
        oc = str(r.get("outcome") or "")
        n_unexp += oc.startswith("unexpected")
        n_xfail += oc == "as expected" and ov == "fail"
    counts = ", ".join(f"<b>{k}</b> {v}" for k, v in sorted(by_status.items()))
    overall = ", ".join(f"<b>{escape(k)}</b> {v}" for k, v in sorted(by_overall.items()))
    exp = ""
    if any(r.get("outcome") for r in rows):
        exp = (f'; expected outcomes: <span class="st st-xfail">{n_xfail} expected fail'
               f'{"s" if n_xfail != 1 else ""}</span>, <span class="st '
               f'{"st-fail" if n_unexp else "st-pass"}">{n_unexp} unexpected</span>')
    # (and the reason column when no run failed: it would be an empty column)
    no_reason = not any(r.get("reason") for r in rows)
    # a column no row has a value in (a replay verdict in a what-if batch) starts hidden too
    empty_col = {c for c in cols if c not in REQUIRED and rows and all(
        r.get(c) in (None, "") for r in rows)}
    hidden = [i for i, c in enumerate(cols) if c in HIDDEN or (c == "reason" and no_reason)
              or c in empty_col]
    heads = labels(cols)
    head = "".join(f'<th scope="col" class="c{i}" title="{escape(c)}"><button type="button">'
                   f"{escape(heads[i])}</button></th>" for i, c in enumerate(cols))
    body = "".join(
        f'<tr class="{"failed" if r.get("status") != "ok" else "ok"}">'
        + "".join(_cell(i, c, r.get(c), r) for i, c in enumerate(cols)) + "</tr>"
        for r in rows)
    empty = ("" if rows else
             f'<tr><td colspan="{len(cols)}" class="empty">No runs in this batch.</td></tr>')
    chooser = ('<details class="chooser"><summary>Columns</summary>' + "".join(
        f'<label title="{escape(c)}"><input type="checkbox" data-col="{i}"'
        f'{"" if i in hidden else " checked"}> {escape(heads[i])}</label>'
        for i, c in enumerate(cols)) + "</details>")
    hide_css = "".join(f".c{i}{{display:none}}" for i in hidden)
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'\">",
        f"<title>{escape(title)}</title><style>{_CSS}</style>"
        f'<style id="colhide">{hide_css}</style></head><body>',
        f"<h1>{escape(title)}</h1>",
        f'<p class="counts">{n} runs: {counts or "none"}'
        + (f"; overall verdict: {overall}" if overall else "") + exp + "</p>",
        _charts(rows),
        '<div class="tools"><label>Filter rows: <input id="filter" type="search" '
        'placeholder="log, variant, pass, fail..."></label> '
        f'<span aria-live="polite"><span id="shown">{n}</span> shown</span> {chooser}</div>',
        '<div class="wrap"><table id="index"><caption>One row per log, variant and state '
        "source (requested \u2192 used). Click a column header to sort (again to reverse); empty "
        "cells sort last. \u2714 pass/ok, \u2718 fail/error, \u2013 n/a (not enough data), "
        "\u25cb skipped; <span class=\"st st-xfail\">\u2718 fail (expected)</span>: the "
        "pipeline expects this verdict to fail (not a failure); \u26a0 unexpected: a verdict "
        "contradicts its expectation. Hover a header for its summary key, a log for its "
        "path.</caption>",
        f"<thead><tr>{head}</tr></thead><tbody>{body}{empty}</tbody></table></div>",
        f"<script>{_JS}</script>",
        "</body></html>",
    ])


def write_index_html(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]],
                     columns: Sequence[str], title: str) -> Path:
    """Write the batch index page to ``path`` and return it.

    Args:
        path: the index.html to write (its folder is created when missing); report links in
            ``rows`` are relative to this folder.
        rows: one dict per run; each has "report" (relative link or None), "status"
            ("ok" / "failed" / "skipped"), "reason", and the columns in ``columns``.
        columns: the displayed columns, in order; "status", "reason" and "report" are appended
            when absent. Dotted metric keys (``safety.min_clearance_m``) are fine.
        title: page title and heading.

    The output is deterministic (same input, same bytes). Raises
    :class:`~quadlog.errors.QuadlogError` when the file cannot be written.
    """
    target = Path(path)
    text = render_index_html(rows, columns, title)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".index-", suffix=".html", dir=target.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except OSError as err:
        raise QuadlogError(f"cannot write the batch index: {err.strerror}", path=target) from None
    return target
