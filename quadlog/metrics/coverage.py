"""How much of the flight each stream a verdict needs covers (pure numpy).

The replay's own step count says nothing about a stream that simply stops: when the commands
and the estimate end after 0.8 s of a 4 s flight, the replay runs 0.8 s of steps and every one
of them is "covered". Here each stream is measured against the analysis window instead, from
its own rate and span: ``expected`` = the window's length x the stream's rate (the median of
its sample intervals), ``got`` = its samples inside the window; a stream that ends early,
starts late or lost a chunk (``--recover``) has ``share`` = got / expected below 1.

:func:`apply_stream_coverage` makes each verdict whose streams cover less than
``[replay] partial_share`` "partial" (status "partial", detail "n/a (partial: commands end at
0.80 s of 4.00 s) ..."): never a pass. A fail stays a fail (what failed on part of the flight
failed), its detail saying on how much.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

#: the streams each verdict needs: "steps" the replay's step grid (the commands' stamps, or
#: the estimate's span), "estimate" the state source's input, "truth" what *_true figures use
VERDICT_STREAMS: dict[str, tuple[str, ...]] = {
    "commands_match": ("commands", "estimate", "imu"),
    "safety": ("commands", "estimate", "imu", "truth"),
    "observer_bound": ("commands", "estimate", "imu", "truth"),
    "tracking_converged": ("commands", "estimate", "imu"),
    "plausibility": ("commands",),
}


def stream_coverage(t_s: np.ndarray, start_s: float, end_s: float, name: str = "stream",
                    topic: str = "") -> dict[str, Any]:
    """``t_s``: the stream's stamps [s, the window's clock]. {topic, share, got, expected,
    rate_hz, first_s, last_s, reason} over [start_s, end_s]; ``reason`` "" when the stream
    covers the window (share >= 0.99 and no end missing), else e.g. "commands end at 0.80 s
    of 0.00-4.00 s"."""
    t = np.sort(np.asarray(t_s, dtype=float)[np.isfinite(np.asarray(t_s, dtype=float))])
    span = max(0.0, float(end_s) - float(start_s))
    out: dict[str, Any] = {"topic": topic, "share": 1.0, "got": 0, "expected": 0,
                           "rate_hz": None, "first_s": None, "last_s": None, "reason": ""}
    win = f"{start_s:.2f}-{end_s:.2f} s"
    if t.size == 0:
        out.update(share=0.0, reason=f"{name} has no samples")
        return out
    d = np.diff(t)
    d = d[d > 0]
    dt = float(np.median(d)) if d.size else 0.0
    inside = t[(t >= start_s - 1e-9) & (t <= end_s + 1e-9)]
    out["got"] = int(inside.size)
    if dt <= 0 or span <= 0:
        out["share"] = 1.0 if inside.size else 0.0
        if not inside.size:
            out["reason"] = f"{name} has no samples in {win}"
        return out
    expected = int(np.floor(span / dt + 1e-6)) + 1
    share = min(1.0, inside.size / expected)
    out.update(expected=expected, rate_hz=1.0 / dt, share=share)
    if not inside.size:
        out["reason"] = f"{name} has no samples in {win}"
        return out
    first, last = float(inside[0]), float(inside[-1])
    out.update(first_s=first, last_s=last)
    reasons = []
    slack = max(3.0 * dt, 0.05)
    late, early = first > start_s + slack, last < end_s - slack
    if late and early:
        reasons.append(f"{name} start at {first:.2f} s and end at {last:.2f} s")
    elif late:
        reasons.append(f"{name} start at {first:.2f} s")
    elif early:
        reasons.append(f"{name} end at {last:.2f} s")
    if not reasons and share < 0.99:
        reasons.append(f"{name} have {inside.size} of {expected} samples (gaps)")
    if reasons:
        out["reason"] = " and ".join(reasons) + f" of {win}"
    return out


def verdict_share(cov: Mapping[str, Mapping[str, Any]], verdict: str,
                  needs: Iterable[str] | None = None) -> tuple[float, str]:
    """(the smallest share of the streams ``verdict`` needs, their reasons) from ``cov``
    ({stream: stream_coverage(...)}; streams the log lacks are simply absent)."""
    names = list(needs) if needs is not None else list(VERDICT_STREAMS.get(verdict, ()))
    got = [(n, cov[n]) for n in names if n in cov]
    if not got:
        return 1.0, ""
    share = min(float(c["share"]) for _n, c in got)
    why = "; ".join(dict.fromkeys(str(c["reason"]) for _n, c in got if c.get("reason")))
    return share, why


def apply_stream_coverage(verdicts: Mapping[str, Mapping[str, Any]],
                          cov: Mapping[str, Mapping[str, Any]], min_share: float,
                          truth_used: Mapping[str, bool] | None = None,
                          needs: Mapping[str, tuple[str, ...]] | None = None
                          ) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """(verdicts, the partial reasons): each verdict below ``min_share`` on its streams
    (:data:`VERDICT_STREAMS`, or ``needs[verdict]``; "truth" counted only where
    ``truth_used[verdict]``) is partial
    when it passed, keeps its fail with the coverage said, ``overall`` recomputed."""
    from quadlog.metrics.verdicts import _v, overall_of

    res = {k: dict(v) for k, v in verdicts.items()}
    reasons: list[str] = []
    for name, v in list(res.items()):
        if name == "overall":
            continue
        table = {**VERDICT_STREAMS, **(needs or {})}
        wants = [n for n in table.get(name, ("commands", "estimate", "imu"))
                 if n != "truth" or (truth_used or {}).get(name, True)]
        share, why = verdict_share(cov, name, wants)
        if share >= min_share:
            continue
        text = why or f"{100 * share:.0f} % of the window"
        if text not in reasons:
            reasons.append(text)
        if v.get("status") == "pass":
            new = _v("partial", f"n/a (partial: {text}) {v.get('detail', '')}".rstrip())
        elif v.get("status") == "fail":
            new = _v("fail", f"{v.get('detail', '')} (partial: {text})")
        else:
            continue
        new.update({k: x for k, x in v.items() if k not in ("status", "detail")})
        res[name] = new
    res["overall"] = overall_of(res)
    return res, reasons
