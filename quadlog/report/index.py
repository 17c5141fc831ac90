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
    "fail": ("st-fail", "\u2718"), "failed": ("st-fail", "\u2718"),
    "error": ("st-fail", "\u2718"),
    "n/a": ("st-na", "\u2013"), "skipped": ("st-skip", "\u25cb"),
}

_CSS = """
:root{--line:#d1d9e0;--bg2:#f6f8fa;--muted:#59636e}
body{font:14px/1.4 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
color:#1f2328;margin:0 auto;padding:16px 24px 40px;max-width:1600px}
h1{font-size:1.5em;margin:.2em 0 .3em}.counts{margin:.2em 0 .8em;color:var(--muted)}
.counts b{color:#1f2328}
.tools{margin:.4em 0}.tools input{font:inherit;padding:4px 8px;width:22em}
.wrap{overflow-x:auto}
table{border-collapse:collapse;font-size:.93em}
caption{text-align:left;color:var(--muted);padding:0 0 6px}
th,td{border:1px solid var(--line);padding:4px 8px;text-align:left;vertical-align:top}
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
td.reason{max-width:28em;overflow-wrap:anywhere;color:#7d4e00}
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


def _label(col: str) -> str:
    """Header text: dotted keys may break after each dot (<wbr>)."""
    return "<wbr>".join(escape(p) + ("." if i < col.count(".") else "")
                        for i, p in enumerate(col.split(".")))


def _cell(col: str, v: Any, row: Mapping[str, Any]) -> str:
    if col == "report":
        if v:
            return (f'<td data-s="{escape(str(v))}"><a href="{escape(str(v), quote=True)}">'
                    "report</a></td>")
        return '<td class="empty">\u2014</td>'
    if v is None or (isinstance(v, float) and not math.isfinite(v)) or v == "":
        return '<td class="empty">\u2014</td>'
    if isinstance(v, bool):
        return f'<td data-s="{int(v)}">{"yes" if v else "no"}</td>'
    if _is_num(v):
        text = str(v) if isinstance(v, int) else f"{float(v):.4g}"
        return f'<td class="num" data-v="{v!r}" title="{v!r}">{escape(text)}</td>'
    s = str(v)
    badge = _BADGES.get(s.lower())
    if badge:
        cls, sym = badge
        return (f'<td class="st {cls}" data-s="{escape(s.lower())}">'
                f'<span aria-hidden="true">{sym}</span> {escape(s)}</td>')
    if col == "reason":
        return f'<td class="reason">{escape(s)}</td>'
    return f"<td>{escape(s)}</td>"


def render_index_html(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                      title: str) -> str:
    """The index page as one HTML string (see :func:`write_index_html`)."""
    cols = list(dict.fromkeys(columns))
    for c in REQUIRED:
        if c not in cols:
            cols.append(c)
    n = len(rows)
    by_status: dict[str, int] = {}
    by_overall: dict[str, int] = {}
    for r in rows:
        st = str(r.get("status") or "unknown")
        by_status[st] = by_status.get(st, 0) + 1
        ov = r.get("overall")
        if ov is not None:
            by_overall[str(ov)] = by_overall.get(str(ov), 0) + 1
    counts = ", ".join(f"<b>{k}</b> {v}" for k, v in sorted(by_status.items()))
    overall = ", ".join(f"<b>{escape(k)}</b> {v}" for k, v in sorted(by_overall.items()))
    head = "".join(f'<th scope="col" title="{escape(c)}"><button type="button">{_label(c)}'
                   "</button></th>" for c in cols)
    body = "".join(
        "<tr>" + "".join(_cell(c, r.get(c), r) for c in cols) + "</tr>" for r in rows)
    empty = ("" if rows else
             f'<tr><td colspan="{len(cols)}" class="empty">No runs in this batch.</td></tr>')
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'\">",
        f"<title>{escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{escape(title)}</h1>",
        f'<p class="counts">{n} runs: {counts or "none"}'
        + (f"; overall verdict: {overall}" if overall else "") + "</p>",
        '<p class="tools"><label>Filter rows: <input id="filter" type="search" '
        'placeholder="log, variant, pass, fail..."></label> '
        f'<span aria-live="polite"><span id="shown">{n}</span> shown</span></p>',
        '<div class="wrap"><table id="index"><caption>One row per log, variant and state '
        "source. Click a column header to sort (again to reverse); empty cells sort last. "
        "\u2714 pass/ok, \u2718 fail/error, \u2013 n/a (not enough data), "
        "\u25cb skipped.</caption>",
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
