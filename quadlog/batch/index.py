"""The batch index: one row per log x variant x state source, as index.json, index.csv and
index.html.

The content is deterministic: it depends only on the runs' results (no timings, no cache flags,
no absolute paths), so a batch run through local processes and one through a Dask cluster give
byte-identical index files. Timings live in ``batch-run.json`` beside them.

index.html comes from the report engineer's ``quadlog.report.index.write_index_html`` (sortable,
offline); while that module is absent a minimal self-contained table is written instead.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

INDEX_SCHEMA = "quadlog.batch-index/1"
VERDICTS = ("commands_match", "safety", "observer_bound", "tracking_converged", "plausibility")

#: the summary figures every index shows (dotted keys of summary.json)
DEFAULT_METRICS = (
    "n_steps",
    "commands.thrust.rmse_N",
    "commands.thrust.rel_rmse",
    "safety.min_clearance_m",
    "safety.min_clearance_true_m",
    "safety.time_below_gamma_true_s",
    "safety.cbf_active_fraction",
    "observer.bound_violations",
    "tracking.position_rmse_m",
    "tracking.settling_time_s",
)
ID_COLUMNS = ("log", "variant", "state_source", "status", "overall", "outcome")
TAIL_COLUMNS = ("config", "config_hash", "reason", "report")


def get_dotted(data: Any, key: str) -> Any:
    """``data["a"]["b"]`` for key ``"a.b"``; ``x[1]`` indexes a list. None when absent."""
    cur = data
    for part in key.split("."):
        idx = None
        if part.endswith("]") and "[" in part:
            part, _, rest = part.partition("[")
            try:
                idx = int(rest[:-1])
            except ValueError:
                return None
        if not isinstance(cur, Mapping) or part not in cur:
            return None
        cur = cur[part]
        if idx is not None:
            if not isinstance(cur, list) or not -len(cur) <= idx < len(cur):
                return None
            cur = cur[idx]
    return cur


def verdict_status(summary: Mapping[str, Any] | None, name: str) -> str | None:
    """The status string of a verdict (accepts {status: ...} or a bare string)."""
    v = get_dotted(summary or {}, f"verdicts.{name}")
    if isinstance(v, Mapping):
        v = v.get("status")
    return v if isinstance(v, str) else None


def _scalar(v: Any) -> Any:
    """Index cells are scalars: numbers, strings, bools or None (non-finite floats -> None)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (int, float, str, bool)) or v is None:
        return v
    return json.dumps(v, sort_keys=True)


def outcome(row: Mapping[str, Any], expect: Mapping[str, str] | None) -> str | None:
    """How a row's verdicts meet its expected outcomes (None: nothing expected).

    "as expected", or "unexpected: safety pass (expected fail), ..." naming every verdict that
    differs (an expected fail that passes is flagged like an unexpected fail). A run that did
    not complete is "unexpected: the run failed"."""
    if not expect:
        return None
    if row.get("status") != "ok":
        return "unexpected: the run failed"
    def same(got: Any, want: str) -> bool:  # a pass-assumed meets an expected pass
        return got == want or (want == "pass" and got == "pass-assumed")

    bad = [f"{k} {row.get(k) or 'missing'} (expected {v})" for k, v in expect.items()
           if not same(row.get(k), v)]
    return "unexpected: " + ", ".join(bad) if bad else "as expected"


def row_verdicts(row: Mapping[str, Any]) -> dict[str, Any] | None:
    """A row's ``{verdict: status}`` with ``overall`` (None: the run did not complete)."""
    if row.get("status") not in ("ok", "partial"):
        return None
    names = [*VERDICTS, *(row.get("verdict_names") or []), "overall"]
    return {k: row.get(k) for k in names if isinstance(row.get(k), str)}


def count_rows(rows: Sequence[Mapping[str, Any]]) -> str:
    """The batch's summary line, counted by the rows' verdicts
    (quadlog.metrics.verdicts.count_line): "14 runs: 0 pass, 14 fail (plausibility 14), 0
    errors"."""
    from quadlog.metrics.verdicts import count_line

    return count_line([row_verdicts(r) for r in rows])


def make_row(*, log: str, variant: str, state_source: str, status: str, reason: str | None,
             summary: Mapping[str, Any] | None, report: str | None, config_hash: str,
             metrics: Sequence[str], log_id: str | None = None,
             summary_path: str | None = None,
             expect: Mapping[str, str] | None = None,
             config_source: str = "") -> dict[str, Any]:
    """One index row. ``report`` and ``summary_path`` are relative to the index folder (or None).

    ``log_id`` (the run folder name, the key regress matches on) and ``summary`` (the path of
    summary.json) are in index.json but not among the displayed columns. ``source_used`` is
    the state source the replay resolved (``auto`` -> ``logged``...), from the summary.
    ``expect`` ({verdict: outcome}, from the pipeline entry) gives ``expect`` and ``outcome``
    (:func:`outcome`).
    """
    row: dict[str, Any] = {"log": log, "variant": variant, "state_source": state_source,
                           "status": status}
    overall = verdict_status(summary, "overall")
    if overall is None and summary is not None:
        # INTERFACES: overall = fail if any verdict fails
        st = [verdict_status(summary, v) for v in VERDICTS]
        overall = "fail" if "fail" in st else (
            "pass" if "pass" in st or "pass-assumed" in st else None)
    row["overall"] = overall if status in ("ok", "partial") else "error"
    for v in verdict_names(summary):
        row[v] = verdict_status(summary, v)
    for m in metrics:
        row[m] = _scalar(get_dotted(summary, m)) if summary is not None else None
    row["config"] = config_source or None  # which config the row ran (batch's resolution)
    row["config_hash"] = config_hash
    row["reason"] = reason
    row["report"] = report
    row["log_id"] = log_id
    row["summary"] = summary_path
    used = get_dotted(summary or {}, "state_source")
    row["source_used"] = used if isinstance(used, str) else None
    row["expect"] = dict(expect) if expect else None
    row["outcome"] = outcome(row, expect)
    row["verdict_names"] = verdict_names(summary)[len(VERDICTS):] or None
    return row


def verdict_names(summary: Mapping[str, Any] | None) -> list[str]:
    """The index's verdict columns of one run: the replay's five, then every other verdict
    its summary has (a what-if's ``actuators_within_limits``), in the summary's order: each
    verdict that decides ``overall`` gets a column."""
    v = get_dotted(summary or {}, "verdicts")
    extra = [k for k in v if k != "overall" and k not in VERDICTS] if isinstance(v, Mapping) \
        else []
    return [*VERDICTS, *extra]


def columns_for(metrics: Sequence[str], rows: Sequence[Mapping[str, Any]] = ()) -> list[str]:
    """The column order of the index: ids, the verdicts (the replay's five and any other a
    row has), the metrics, the tail."""
    known = set(ID_COLUMNS) | set(TAIL_COLUMNS) | set(metrics) | set(VERDICTS)
    extra = [k for r in rows for k in r.get("verdict_names") or () if k not in known]
    return [*ID_COLUMNS, *VERDICTS, *dict.fromkeys(extra), *metrics, *TAIL_COLUMNS]


def write_index(out_dir: str | Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                title: str) -> dict[str, Path]:
    """Write index.json, index.csv and index.html into ``out_dir``; returns their paths."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"json": d / "index.json", "csv": d / "index.csv", "html": d / "index.html"}
    n_failed = sum(1 for r in rows if r.get("status") != "ok")
    from quadlog.batch.ids import RUN_ID_RULE

    doc = {"schema": INDEX_SCHEMA, "title": title, "columns": list(columns),
           "n_rows": len(rows), "n_failed": n_failed, "run_ids": RUN_ID_RULE,
           "rows": [dict(r) for r in rows]}
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: _csv_cell(r.get(c)) for c in columns})
    _atomic_write(paths["csv"], buf.getvalue())
    write_index_html(paths["html"], rows, columns, title)
    # index.json last: the batch's completion marker (quadlog check)
    _atomic_write(paths["json"], json.dumps(doc, indent=1, sort_keys=False, allow_nan=False)
                  + "\n")
    return paths


def clear_index(out_dir: str | Path) -> None:
    """Remove a previous batch's index, index.json (the marker) first: a batch killed before
    it writes its own never leaves the old index saying every run is ok."""
    d = Path(out_dir)
    for name in ("index.json", "index.csv", "index.html"):
        p = d / name
        if p.is_symlink() or p.is_file():
            p.unlink()


def _csv_cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, Mapping):
        return json.dumps(v, sort_keys=True)
    if isinstance(v, float):
        return repr(v)  # shortest round-trip text: deterministic and lossless
    return v


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)  # a link at ``path`` is replaced, not followed
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_index_html(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                     title: str) -> Path:
    """index.html through the report package when it provides it, else the fallback table."""
    try:
        from quadlog.report.index import write_index_html as report_index
    except ImportError:
        _atomic_write(path, fallback_html(rows, columns, title))
        return path
    out = report_index(path, [dict(r) for r in rows], list(columns), title)
    return Path(out) if out is not None else path


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


_CLASS = {"pass": "pass", "pass-assumed": "pass", "ok": "pass", "fail": "fail", "failed": "fail",
          "error": "fail", "n/a": "na"}


def fallback_html(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], title: str) -> str:
    """A self-contained, offline, sortable table (click a header). Used until the report
    package's index page exists."""
    head = "".join(f'<th data-col="{i}">{html.escape(c)}</th>' for i, c in enumerate(columns))
    body = []
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c)
            if c == "report" and v:
                cells.append(f'<td><a href="{html.escape(str(v))}">report</a></td>')
                continue
            cls = _CLASS.get(str(v), "") if isinstance(v, str) else ""
            sort = f' data-v="{v!r}"' if isinstance(v, (int, float)) and not isinstance(v, bool) \
                else ""
            cells.append(f'<td class="{cls}"{sort}>{html.escape(_fmt(v))}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body{{font-family:system-ui,sans-serif;margin:1.5em}} table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:.25em .5em;font-size:90%}} th{{cursor:pointer;background:#eee}}
td.pass{{background:#d9f2d9}} td.fail{{background:#f7d4d4}} td.na{{color:#888}}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{len(rows)} runs, {sum(1 for r in rows if r.get("status") != "ok")} failed.
Click a column header to sort.</p>
<table id="index"><thead><tr>{head}</tr></thead><tbody>
{chr(10).join(body)}
</tbody></table>
<script>
document.querySelectorAll('#index th').forEach(function(th){{
  th.addEventListener('click',function(){{
    var i=+th.dataset.col, tb=document.querySelector('#index tbody');
    var asc=th.dataset.dir!=='asc'; th.dataset.dir=asc?'asc':'desc';
    var rs=Array.from(tb.rows);
    rs.sort(function(a,b){{
      var x=a.cells[i], y=b.cells[i];
      var xv=x.dataset.v!==undefined?parseFloat(x.dataset.v):x.textContent;
      var yv=y.dataset.v!==undefined?parseFloat(y.dataset.v):y.textContent;
      var c=(typeof xv==='number'&&typeof yv==='number')?xv-yv:String(xv).localeCompare(yv);
      return asc?c:-c;}});
    rs.forEach(function(r){{tb.appendChild(r);}});
  }});
}});
</script></body></html>
"""


def read_index(path: str | Path) -> dict[str, Any]:
    """Read an index.json (a batch output folder or the file itself)."""
    from quadlog.errors import QuadlogError

    p = Path(path)
    if p.is_dir():
        p = p / "index.json"
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise QuadlogError("no index.json (not a batch output folder)", path=p) from None
    except (OSError, ValueError) as err:
        raise QuadlogError(f"unreadable index.json: {err}", path=p) from None
    if not isinstance(data, dict) or data.get("schema") != INDEX_SCHEMA:
        raise QuadlogError(f"not a quadlog batch index (schema {INDEX_SCHEMA} expected)", path=p)
    return data
