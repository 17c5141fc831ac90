"""report.html of ``quadlog tune``, through the report's multi-run page
(:func:`quadlog.report.render_comparison_report`): each flight's fidelity and whether it was
used, the best against the baseline per flight, the held-out check, the Pareto front (a table
and an inline SVG chart of every flown trial: objective against the worst-case clearance
margin), the trials, and the baseline and the best re-flown on one flight overlaid on the
replay report's panels."""

from __future__ import annotations

import math
from html import escape
from pathlib import Path
from typing import Any

import pandas as pd

#: at most this many trials in the report's trial table (tune.json has them all)
MAX_TRIAL_ROWS = 200


def _fmt(v: Any) -> Any:
    return "n/a" if v is None else v


def _fidelity_table(res: Any) -> pd.DataFrame:
    rows = []
    for f in res.flights:
        fid = f.fidelity or {}
        dep = fid.get("departure_t_s")
        rows.append({"flight": f.name, "role": f.role,
                     "used": "yes" if f.used else f"no: {f.excluded}",
                     "flown by": f.foreign or "quadlog's stack",
                     "position RMSE [m]": _fmt(fid.get("position_rmse_m")),
                     "departs at [s]": "never" if dep is None and f.foreign is None
                     else _fmt(dep),
                     "window [s]": f.window_s})
    return pd.DataFrame(rows)


def _per_flight_table(res: Any) -> pd.DataFrame:
    b = res.best
    rows = []
    for f in res.searched:
        fig = b.flights.get(f.name, {}) if b is not None else {}
        base = f.baseline
        rows.append({
            "flight": f.name,
            "J baseline": _fmt(res.baseline.get("scores", {}).get(f.name)),
            "J best": _fmt(b.scores.get(f.name) if b is not None else None),
            "clearance baseline [m]": _fmt(base.get("min_clearance_req_m")),
            "clearance best [m]": _fmt(fig.get("min_clearance_req_m")),
            "settling baseline [s]": _fmt(base.get("settling_time_s")),
            "settling best [s]": _fmt(fig.get("settling_time_s")),
            "steady RMSE baseline [m]": _fmt(base.get("tracking.steady_position_rmse_m")),
            "steady RMSE best [m]": _fmt(fig.get("tracking.steady_position_rmse_m")),
            "inside attainable best": _fmt(fig.get("inside_fraction"))})
    return pd.DataFrame(rows)


def _holdout_table(res: Any) -> pd.DataFrame | None:
    h = res.holdout or {}
    if not h.get("per_flight"):
        return None
    return pd.DataFrame([{"flight": n, "J baseline": _fmt(p.get("baseline_score")),
                          "J best": _fmt(p.get("score")),
                          "improvement": _fmt(p.get("improvement")),
                          "constraints broken": "; ".join(p.get("violations", [])) or "none"}
                         for n, p in h["per_flight"].items()])


def _trials_table(res: Any) -> pd.DataFrame:
    ts = sorted(res.trials, key=lambda t: (not t.feasible, t.objective is None,
                                           t.objective or 0.0, t.number))[:MAX_TRIAL_ROWS]
    rows = []
    for t in ts:
        broken = sorted({v for vs in t.violations.values() for v in vs})
        rows.append({"trial": t.number, "feasible": "yes" if t.feasible else "no",
                     "J": _fmt(t.objective), "clearance [m]": _fmt(t.clearance_m),
                     **{k: v for k, v in t.values.items()},
                     "why not feasible": t.reason or "; ".join(broken[:3])})
    return pd.DataFrame(rows)


def pareto_svg(res: Any, width: int = 640, height: int = 360) -> str:
    """An inline SVG: every flown trial (objective x, worst-case clearance margin y),
    feasible in blue, infeasible in grey, the front joined in red, the best and the baseline
    marked."""
    pts = [(t.objective, t.clearance_m, t.feasible, t.number) for t in res.trials
           if t.objective is not None and t.clearance_m is not None
           and math.isfinite(t.objective) and math.isfinite(t.clearance_m)]
    base_obj = res.baseline.get("objective")
    base_clr = min((f.baseline.get("min_clearance_req_m") for f in res.searched
                    if f.baseline.get("min_clearance_req_m") is not None), default=None)
    xs = [p[0] for p in pts] + ([base_obj] if base_obj is not None else [])
    ys = [p[1] for p in pts] + ([base_clr] if base_clr is not None else [])
    if not xs:
        return ""
    x0, x1 = min(xs), max(xs)
    y0, y1 = min(ys), max(ys)
    x1 = x1 if x1 > x0 else x0 + 1.0
    y1 = y1 if y1 > y0 else y0 + 0.1
    L, R, T, B = 60, 20, 20, 40

    def X(v: float) -> float:
        return L + (v - x0) / (x1 - x0) * (width - L - R)

    def Y(v: float) -> float:
        return height - B - (v - y0) / (y1 - y0) * (height - T - B)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'role="img" aria-label="Pareto front">',
             f'<rect x="{L}" y="{T}" width="{width - L - R}" height="{height - T - B}" '
             'fill="none" stroke="#d1d9e0"/>']
    if y0 < res.constraints.margin_m < y1:
        ym = Y(res.constraints.margin_m)
        parts.append(f'<line x1="{L}" x2="{width - R}" y1="{ym:.1f}" y2="{ym:.1f}" '
                     'stroke="#cf222e" stroke-dasharray="4 3"/>')
    for ox, oy, ok, n in pts:
        parts.append(f'<circle cx="{X(ox):.1f}" cy="{Y(oy):.1f}" r="3" '
                     f'fill="{"#0969da" if ok else "#8c959f"}" fill-opacity="0.7">'
                     f"<title>trial {n}: J {ox:.4g}, clearance {oy:+.3f} m"
                     f"{'' if ok else ' (infeasible)'}</title></circle>")
    if res.front:
        path = " ".join(f"{X(p.objective):.1f},{Y(p.clearance_m):.1f}" for p in res.front)
        parts.append(f'<polyline points="{path}" fill="none" stroke="#cf222e" '
                     'stroke-width="1.5"/>')
    if res.best is not None and res.best.clearance_m is not None:
        parts.append(f'<circle cx="{X(res.best.objective):.1f}" '
                     f'cy="{Y(res.best.clearance_m):.1f}" r="6" fill="none" stroke="#cf222e" '
                     'stroke-width="2"><title>best</title></circle>')
    if base_obj is not None and base_clr is not None:
        bx, by = X(base_obj), Y(base_clr)
        parts.append(f'<rect x="{bx - 4:.1f}" y="{by - 4:.1f}" width="8" height="8" '
                     'fill="#1a7f37"><title>baseline (the flown gains)</title></rect>')
    parts += [f'<text x="{(L + width - R) / 2:.0f}" y="{height - 8}" text-anchor="middle" '
              f'font-size="12">objective ({escape(res.objective.robust)}, lower is better: '
              f'{x0:.3g} .. {x1:.3g})</text>',
              f'<text x="14" y="{(T + height - B) / 2:.0f}" font-size="12" '
              f'transform="rotate(-90 14 {(T + height - B) / 2:.0f})" text-anchor="middle">'
              f"worst-case clearance margin [m] ({y0:+.3f} .. {y1:+.3f})</text>", "</svg>"]
    return "".join(parts)


def write_report(path: Path, res: Any) -> Path:
    from quadlog.config import to_dict
    from quadlog.report import render_comparison_report

    tables: list[tuple[str, Any]] = [
        ("Flights: fidelity of each baseline re-flight, and whether the flight was used",
         _fidelity_table(res)),
        ("Best against the baseline, per searched flight (J: the objective on that flight, "
         "normalised by the baseline)", _per_flight_table(res))]
    ho = _holdout_table(res)
    if ho is not None:
        tables.append(("Held-out flights: the best config on flights the search did not see",
                       ho))
    if res.front:
        tables.append(("Pareto front: worst-case clearance margin against the objective",
                       pd.DataFrame([{"trial": p.trial, "J": p.objective,
                                      "clearance [m]": p.clearance_m, **p.values}
                                     for p in res.front])))
    tables.append((f"Trials (feasible first, by objective; {len(res.trials)} in all)",
                   _trials_table(res)))
    svg = pareto_svg(res)
    sections = ([f'<section id="pareto"><h3>Pareto front</h3><p class="note">Every flown '
                 "trial: blue feasible, grey infeasible; red line the front; circled the "
                 "best; green square the flown gains; dashed the clearance margin.</p>"
                 f"{svg}</section>"] if svg else [])
    b = res.best
    notes = [f"estimator {res.estimator}; objective {res.objective.robust} of "
             f"{res.objective.spec}, each figure normalised by the baseline on the same flight",
             (f"best: trial {b.number}, J = {b.objective:.4g} against the baseline's "
              f"{res.baseline.get('objective')}" if b is not None else "no feasible trial"),
             (f"charts: the baseline and the best re-flown on {res.report_flight}"
              if res.report_runs else "no charts: no re-flight to draw"),
             *res.warnings,
             *(f"assumption: {a}" for a in sorted({a for f in res.flights
                                                   for a in f.reconstruction.get(
                                                       "assumptions", [])}))]
    runs = res.report_runs or [("baseline", pd.DataFrame())]
    cfg = next((f.config for f in res.flights if f.name == res.report_flight),
               res.flights[0].config)
    return render_comparison_report(
        path, f"quadlog tune: {len(res.trials)} trials on "
              f"{', '.join(f.name for f in res.searched) or 'no flight'}", runs, tables,
        notes=notes, config=to_dict(cfg), sections=sections)
