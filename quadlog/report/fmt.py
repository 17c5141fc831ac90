"""Formatting shared by the report's pages: dotted look-ups in a summary, numbers with their
units ("n/a" for anything missing or not finite), verdict cells with a symbol and a word (the
status stays readable without colour)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from html import escape
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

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
STATUS_TEXT = {"pass": ("\u2714", "PASS"), "fail": ("\u2718", "FAIL"), "n/a": ("\u2013", "N/A"),
               "pass-assumed": ("\u2714", "PASS (assumed)")}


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


def clock_line(mc: Any) -> str | None:
    """summary.json's ``mocap_clock`` in one line of plain text (the console's and the
    report's), None when the summary has none."""
    if not isinstance(mc, Mapping):
        return None
    rule = str(mc.get("rule") or "")
    fit, sg = mc.get("fit_s"), mc.get("sigma_s")
    if not (_is_num(fit) and math.isfinite(float(fit))):
        return f"mocap clock: {rule or 'not fitted'}"
    head = f"mocap clock: {1e3 * float(fit):+.2f}"
    if _is_num(sg) and math.isfinite(float(sg)):
        head += f" +- {1e3 * float(sg):.2f}"
    head += " ms against the IMU's clock"
    removed = mc.get("removed_s")
    if _is_num(removed) and float(removed) != 0.0:
        to, why = str(mc.get("applied_to") or "the mocap truth"), rule.removeprefix("removed: ")
        if to.startswith("nothing"):
            return f"{head}, removed ({why}); nothing shifted{to.removeprefix('nothing')}"
        return f"{head}, removed from {to} ({why})"
    return f"{head}, {rule}"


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
    cls = "st-na" if st == "n/a" else "st-pass" if st == "pass-assumed" else f"st-{st}"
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



def _fmt_bytes(v: Any) -> str:
    if not _is_num(v):
        return "n/a"
    b = float(v)
    for unit in ("B", "kB", "MB", "GB"):
        if b < 1000 or unit == "GB":
            return f"{b:.0f} {unit}" if unit == "B" else f"{b:.1f} {unit}"
        b /= 1000.0
    return "n/a"  # pragma: no cover



def _fmt_counts(d: Any) -> str:
    if not isinstance(d, Mapping) or not d:
        return "n/a"
    return escape(", ".join(f"{k}: {v}" for k, v in d.items()))

