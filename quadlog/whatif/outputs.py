"""The what-if's files in its output folder:

- ``whatif.json`` (schema ``quadlog.whatif/1``): the fidelity first, the reconstruction's
  sources, noise and assumptions, the logged flight's true clearance, then ``baseline`` and
  each entry of ``candidates`` (name, config_hash, status, safety, tracking, effort,
  verdicts);
- ``traces/<run>.parquet``: the rows of each run (``traces/logged.parquet``: the logged
  flight as reconstructed);
- ``whatif.mcap``: an overlay with each re-flown trajectory under ``/quadlog/whatif/<run>/...``
  on the log's timeline (header stamps and log times of the log's commands), written with
  quadlog.bagio's LogWriter, so that Foxglove shows it beside the original log;
- ``report.html`` (:func:`write_report`): logged, baseline and candidates compared.

Whatever fails here becomes a warning in whatif.json (written last): partial results are kept.
"""

from __future__ import annotations

import json
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog.errors import UsageError

WHATIF_JSON = "whatif.json"
OVERLAY = "whatif.mcap"
REPORT = "report.html"
NAMESPACE = "/quadlog/whatif"


def write_outputs(res: Any, out: Path, *, report: bool = True, overlay: bool = True) -> None:
    """Write every file of ``res`` (a :class:`quadlog.whatif.api.WhatifResult`) into ``out``."""
    res.out_dir = out
    try:
        (out / "traces").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot create the output folder: {err.strerror or err}",
                         path=out) from None
    for r in res.runs:
        if not len(r.traces):
            continue
        p = out / "traces" / f"{r.name}.parquet"
        try:
            r.traces.to_parquet(p, engine="pyarrow", index=False)
            res.files[f"traces:{r.name}"] = p
        except Exception as err:  # noqa: BLE001 - one file lost, not the results
            res.warnings.append(f"{p.name} not written: {type(err).__name__}: {err}")
    if res.logged_traces is not None:
        p = out / "traces" / "logged.parquet"
        try:
            res.logged_traces.to_parquet(p, engine="pyarrow", index=False)
            res.files["traces:logged"] = p
        except Exception as err:  # noqa: BLE001
            res.warnings.append(f"{p.name} not written: {type(err).__name__}: {err}")
    if overlay:
        try:
            res.files["overlay"] = write_overlay(out / OVERLAY, res)
        except Exception as err:  # noqa: BLE001
            res.warnings.append(f"{OVERLAY} not written: {type(err).__name__}: {err}")
    if report:
        try:
            res.files["report"] = write_report(out / REPORT, res)
        except Exception as err:  # noqa: BLE001
            res.warnings.append(f"{REPORT} not written: {type(err).__name__}: {err}")
    p = out / WHATIF_JSON
    try:
        p.write_text(json.dumps(res.to_dict(), indent=2, allow_nan=False) + "\n")
        res.files["whatif"] = p
    except OSError as err:
        raise UsageError(f"cannot write {WHATIF_JSON}: {err.strerror or err}", path=p) from None


# ---------------------------------------------------------------------------------------------
# the overlay


def _vec(df: pd.DataFrame, name: str) -> np.ndarray:
    return df[[f"{name}_{a}" for a in "xyz"]].to_numpy(dtype=np.float64)


def write_overlay(path: Path, res: Any, frames: str = "enu_flu") -> Path:
    """``/quadlog/whatif/<run>/pose`` (PoseStamped: the re-flown vehicle), ``.../target``
    (PointStamped-like Vector3Stamped: the target position used), ``.../command``
    (WrenchStamped: commanded f, tau), ``.../applied`` (the applied wrench), ``.../s_true``
    (Vector3Stamped) and ``.../clearance_true`` (Float64Stamped, |s_z| - gamma [m]) for every
    run, on the log's command stamps (a diverged run's topics end where it stopped). Frames:
    ENU world / FLU body (REP 103), as the log's own topics are by default."""
    from quadlog.bagio.writer import LogWriter
    from quadlog.geometry.so3 import (
        R_ned_frd_to_enu_flu,
        frd_to_flu,
        matrix_to_quat_xyzw,
        ned_to_enu,
    )

    conv = frames == "enu_flu"
    world = ned_to_enu if conv else (lambda a: a)
    body = frd_to_flu if conv else (lambda a: a)
    from quadlog.bagio.overlay import F64S, V3S, WRS

    stamps = np.unique(np.concatenate([r.traces["stamp_ns"].to_numpy(np.int64)
                                       for r in res.runs if len(r.traces)] or
                                      [np.zeros(0, np.int64)]))
    n = len(stamps)
    topics: list[tuple[str, str, str]] = []
    values: list[np.ndarray] = []
    oks: list[np.ndarray] = []
    for r in res.runs:
        tr = r.traces
        if not len(tr):
            continue
        idx = np.searchsorted(stamps, tr["stamp_ns"].to_numpy(np.int64))

        def put(suffix: str, msgtype: str, frame: str, v: np.ndarray,
                idx: np.ndarray = idx, run: str = r.name) -> None:
            full = np.full((n, v.shape[1]), np.nan)
            full[idx] = v
            topics.append((f"{NAMESPACE}/{run}/{suffix}", msgtype, frame))
            values.append(full)
            oks.append(np.isfinite(full).all(axis=1))

        R = tr[[f"R_{i}{j}" for i in range(3) for j in range(3)]].to_numpy(float)
        R = R.reshape(-1, 3, 3)
        q = matrix_to_quat_xyzw(R_ned_frd_to_enu_flu(R) if conv else R)
        put("pose", "geometry_msgs/msg/PoseStamped", "world",
            np.column_stack([world(_vec(tr, "p_vehicle")), q]))
        put("target", V3S, "world", world(_vec(tr, "p_target")))
        put("s_true", V3S, "world", world(_vec(tr, "s_true")))
        for suffix, fcol, tcol in (("command", "f", "tau"), ("applied", "f_applied",
                                                             "tau_applied")):
            f = tr[fcol].to_numpy(float)
            z = np.zeros(len(tr))
            put(suffix, WRS, "body", np.column_stack([z, z, f if conv else -f,
                                                      body(_vec(tr, tcol))]))
        put("clearance_true", F64S, "world", tr["clearance_true_m"].to_numpy(float)[:, None])
    with LogWriter(path, "mcap", frames=frames, overwrite=True, reorder_window_s=0.0) as w:
        if n:
            w.floats_rows(topics, stamps, stamps, values, oks)
    return path


# ---------------------------------------------------------------------------------------------
# the report


_FIG_ROWS = (
    ("safety.min_clearance_true_m", "min true clearance", "m"),
    ("safety.time_below_gamma_true_s", "time below gamma (truth)", "s"),
    ("tracking.position_rmse_m", "position RMSE", "m"),
    ("tracking.steady_position_rmse_m", "steady position RMSE", "m"),
    ("tracking.settling_time_s", "settling time", "s"),
    ("effort.energy_N2s", "thrust energy", "N^2 s"),
    ("effort.rms_jerk_mps3", "RMS jerk", "m/s^3"),
    ("effort.peak_torque_Nm", "peak torque", "N m"),
    ("effort.saturated_fraction", "saturated fraction", ""),
)


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}" + (f" {unit}" if unit else "")
    return escape(str(v))


def _get(d: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _plots(res: Any) -> list[str]:
    """SVG panels (matplotlib through quadlog.report.plots' helpers): height above the target
    with gamma, true clearance, tracking error, thrust and torque norm, for the logged flight,
    the baseline re-flight and each candidate."""
    from quadlog.report import plots as P

    P._mpl()
    gamma = float(res.baseline.config.controller.gamma)
    runs = [("logged", res.logged_traces)] + [(r.name, r.traces) for r in res.runs]
    runs = [(n, t) for n, t in runs if t is not None and len(t)]
    colours = [P.C_GREY, P.C_BLUE, P.C_ORANGE, P.C_GREEN, P.C_RED, P.C_PURPLE, P.C_SKY]

    def panel(pid: str, title: str, ylabel: str, fn: Any, hline: float | None = None) -> str:
        fig, axes = P._figure(height_in=2.8)
        ax = axes[0][0]
        for i, (name, tr) in enumerate(runs):
            y = fn(tr)
            if y is None:
                continue
            t = tr["t_s"].to_numpy(float)
            td, yd = P.decimate_minmax(t, y, P.DEFAULT_BINS)
            ax.plot(td, yd, color=colours[i % len(colours)], label=name,
                    linestyle="--" if name == "logged" else "-")
        if hline is not None:
            ax.axhline(hline, color=P.C_DANGER, linewidth=0.9, label=f"{hline:g}")
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t [s]")
        ax.legend(loc="best", ncol=4)
        return P.render(fig, "svg", pid, title, title)

    def col(name: str) -> Any:
        return lambda tr: tr[name].to_numpy(float) if name in tr else None

    def norm3(base: str) -> Any:
        def f(tr: pd.DataFrame) -> Any:
            cols = [f"{base}_{a}" for a in "xyz"]
            return np.linalg.norm(tr[cols].to_numpy(float), axis=1) if all(
                c in tr for c in cols) else None
        return f

    def height(tr: pd.DataFrame) -> Any:
        return -tr["s_true_z"].to_numpy(float) if "s_true_z" in tr else None

    def ep_true(tr: pd.DataFrame) -> Any:
        if "s_true_x" not in tr:
            return None
        sd = np.asarray(res.baseline.config.controller.s_d, dtype=float)
        return np.linalg.norm(_vec(tr, "s_true") - sd, axis=1)

    return [
        panel("height", "Height above the target -s_z (truth) and gamma", "-s_z [m]", height,
              gamma),
        panel("clearance", "True clearance |s_z| - gamma", "[m]", col("clearance_true_m"), 0.0),
        panel("tracking", "True tracking error ||s - s_d||", "[m]", ep_true),
        panel("thrust", "Applied thrust f", "[N]", col("f_applied")),
        panel("torque", "Applied torque ||tau||", "[N m]", norm3("tau_applied")),
    ]


def write_report(path: Path, res: Any) -> Path:
    """report.html: the fidelity, the figures table (logged, baseline, candidates), the
    verdicts, the warnings and the plots; self-contained (inline SVG, no script). The one
    place the what-if's report is drawn (to be switched to the multi-run report)."""
    from quadlog.report.html import CSS

    d = res.to_dict()
    fid = d["fidelity"]
    runs = [d["baseline"], *d["candidates"]]
    head = "".join(f"<th>{escape(r['name'])}</th>" for r in runs)
    rows = []
    for key, label, unit in _FIG_ROWS:
        lg = _get(d.get("logged", {}), key) if key.startswith("safety.") else None
        cells = "".join(f"<td>{_fmt(_get(r, key), unit)}</td>" for r in runs)
        rows.append(f"<tr><th>{escape(label)}</th><td>{_fmt(lg, unit)}</td>{cells}</tr>")
    st = "".join(f"<td>{escape(r['status'])}"
                 + (f" at {r['diverged_t_s']:.2f} s" if r.get("diverged_t_s") is not None
                    else "") + "</td>" for r in runs)
    rows.insert(0, f"<tr><th>status</th><td>logged</td>{st}</tr>")
    vnames = [k for k in runs[0]["verdicts"] if k != "overall"] + ["overall"]
    vrows = []
    for v in vnames:
        cells = "".join(
            f"<td class='{escape(_get(r, f'verdicts.{v}.status') or '')}'>"
            f"{escape(str(_get(r, f'verdicts.{v}.status')))}: "
            f"{escape(str(_get(r, f'verdicts.{v}.detail')))}</td>" for r in runs)
        vrows.append(f"<tr><th>{escape(v)}</th>{cells}</tr>")
    warn = "".join(f"<li>{escape(w)}</li>" for w in d.get("warnings", []))
    assum = "".join(f"<li>{escape(a)}</li>" for a in d["reconstruction"].get("assumptions", []))
    try:
        plots = "".join(f"<figure>{p}</figure>" for p in _plots(res))
    except Exception as err:  # noqa: BLE001 - the tables are still worth having
        plots = f"<p>plots not drawn: {escape(type(err).__name__)}: {escape(str(err))}</p>"
    dep = fid.get("departure_t_s")
    body = f"""<h1>quadlog whatif: {escape(str(d['log'].get('name')))}</h1>
<p>estimator <b>{escape(d['estimator'])}</b>; actuator limits
{'applied' if d['actuators']['limits_applied'] else 'not applied'}
({escape(d['actuators']['why'])})</p>
<h2>Fidelity of the counterfactual (baseline re-flight vs the log)</h2>
<p>position RMSE {_fmt(fid.get('position_rmse_m'), 'm')}, max {_fmt(fid.get('position_max_m'),
'm')}; attitude RMSE {_fmt(fid.get('attitude_rmse_rad'), 'rad')};
departs by more than {_fmt(fid.get('departure_threshold_m'), 'm')}:
{'never' if dep is None else f'at t = {dep:.2f} s'}.</p>
<h2>Figures</h2><table><tr><th></th><th>logged</th>{head}</tr>{''.join(rows)}</table>
<h2>Verdicts</h2><table><tr><th></th>{head}</tr>{''.join(vrows)}</table>
<h2>Warnings</h2><ul>{warn or '<li>none</li>'}</ul>
<h2>Assumptions of the reconstruction</h2><ul>{assum}</ul>
<h2>Plots</h2>{plots}"""
    html = (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>quadlog whatif</title><style>{CSS}</style></head><body>{body}"
            "</body></html>\n")
    path.write_text(html, encoding="utf-8")
    return path


def index_view(doc: dict[str, Any]) -> dict[str, Any]:
    """A what-if run as the batch index shows it (dotted keys like a replay's summary): the
    first candidate's ``safety``, ``tracking``, ``effort``, ``verdicts``, ``status`` and
    ``n_steps`` at the top level, with the ``fidelity`` and the ``baseline`` run beside them."""
    cands = doc.get("candidates") or [{}]
    c = cands[0]
    return {"schema": doc.get("schema"), "mode": "whatif", "estimator": doc.get("estimator"),
            "n_steps": c.get("n_steps"), "status": c.get("status"),
            "diverged_t_s": c.get("diverged_t_s"), "config_hash": c.get("config_hash"),
            "safety": c.get("safety"), "tracking": c.get("tracking"),
            "effort": c.get("effort"), "verdicts": c.get("verdicts"),
            "fidelity": doc.get("fidelity"), "baseline": doc.get("baseline")}
