"""The what-if's files in its output folder:

- ``whatif.json`` (schema ``quadlog.whatif/1``): the fidelity first, the reconstruction's
  sources, noise and assumptions, the logged flight's true clearance, then ``baseline`` and
  each entry of ``candidates`` (name, config_hash, status, safety, tracking, effort,
  verdicts), and ``outputs``: the other files of this what-if with their size and sha256, and
  whether every one could be written;
- ``traces/<run>.parquet``: the rows of each run (``traces/logged.parquet``: the logged
  flight as reconstructed);
- ``whatif.mcap``: an overlay with each re-flown trajectory under ``/quadlog/whatif/<run>/...``
  on the log's timeline (header stamps and log times of the log's commands), written with
  quadlog.bagio's LogWriter, so that Foxglove shows it beside the original log;
- ``report.html`` (:func:`write_report`): logged, baseline and candidates compared.

As for a replay's folder (quadlog.replay.outputs): what a previous what-if left is removed
first (whatif.json first), each file is written under a temporary name and renamed, and
whatif.json comes last: it is the completion marker, so a killed what-if never leaves a
folder that :func:`check_whatif_dir` (``quadlog check``) takes for complete. A file that
cannot be written is a warning and ``write_error`` (the CLI exits 2); the rest is kept.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog._parquet import write_frame
from quadlog.errors import UsageError
from quadlog.geometry.so3 import PAPER_FRAMES

WHATIF_JSON = "whatif.json"
OVERLAY = "whatif.mcap"
REPORT = "report.html"
TRACES = "traces"
NAMESPACE = "/quadlog/whatif"
#: what a killed what-if leaves behind: the temporary names of its files and the report's
STALE_PATTERNS = (f".{WHATIF_JSON}.*.tmp", f".{OVERLAY}.*.tmp", ".report-*.html",
                  f"{TRACES}/.*.parquet.*.tmp")


def clear_previous(out: Path) -> None:
    """Remove what a previous what-if left in ``out``: whatif.json first (the folder is then
    never taken for complete meanwhile), the overlay, the report, the traces (also those
    this one will not write) and the temporary files of a killed one. Links are removed, not
    followed (a link at traces/ goes before its parquet files are looked for)."""
    from quadlog.replay import outputs as ro

    ro.clear_previous(out, (WHATIF_JSON,), ())  # the marker first
    tr = out / TRACES
    if tr.is_symlink():
        tr.unlink()
    ro.clear_previous(out, (OVERLAY, REPORT),
                      (*STALE_PATTERNS, f"{TRACES}/*.parquet"))


def is_whatif_dir(d: Path) -> bool:
    """Does ``d`` hold a what-if's files (complete or not): its marker, its overlay, their
    temporary names, or a traces/ folder without a replay's summary.json beside it."""
    return ((d / WHATIF_JSON).exists() or (d / OVERLAY).exists()
            or any(d.glob(f".{WHATIF_JSON}.*.tmp")) or any(d.glob(f".{OVERLAY}.*.tmp"))
            or ((d / TRACES).is_dir() and not (d / "summary.json").exists()))


def _present(out: Path) -> list[str]:
    """The what-if outputs in ``out`` besides whatif.json (relative names)."""
    names = [n for n in (OVERLAY, REPORT) if (out / n).is_file()]
    tr = out / TRACES
    if tr.is_dir() and not tr.is_symlink():
        names += sorted(f"{TRACES}/{p.name}" for p in tr.glob("*.parquet") if p.is_file())
    return names


#: ``--traces``: every row, one row in DECIMATE (and the last), none
TRACE_MODES = ("all", "decimated", "none")
DECIMATE = 10


def traces_mode(traces: bool | str | None, n_candidates: int) -> str:
    """The traces written: ``traces`` as given ("all" | "decimated" | "none"; True is "all",
    False "none"), or by default "all" for a single candidate and "decimated" for a sweep (so
    that a hundred runs do not write a gigabyte)."""
    if traces is None:
        return "all" if n_candidates <= 1 else "decimated"
    if traces is True:
        return "all"
    if traces is False:
        return "none"
    if traces not in TRACE_MODES:
        raise UsageError(f"traces must be one of {', '.join(TRACE_MODES)}, got {traces!r}")
    return str(traces)


def decimated(df: Any) -> Any:
    """One row in DECIMATE, and the last (the run's end, a divergence's time)."""
    n = len(df)
    if n <= 1:
        return df
    idx = list(range(0, n, DECIMATE))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    return df.iloc[idx].reset_index(drop=True)


def write_outputs(res: Any, out: Path, *, report: bool = True, overlay: bool = True,
                  traces: bool | str = True) -> None:
    """Write every file of ``res`` (a :class:`quadlog.whatif.api.WhatifResult`) into ``out``
    (module docstring: the previous what-if's files removed, temporary names, whatif.json
    last with the list of the others). ``traces``: :func:`traces_mode` ("decimated": every
    DECIMATE-th row of each run's traces, and the last)."""
    mode = traces_mode(traces, 1)
    traces = mode != "none"
    from quadlog.replay.outputs import (
        discard,
        file_record,
        free_space,
        os_cause,
        write_atomic,
        write_error_text,
        write_through_tmp,
    )

    res.out_dir = out
    try:
        out.mkdir(parents=True, exist_ok=True)
        clear_previous(out)
        if traces:
            (out / TRACES).mkdir(exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot create the output folder: {err.strerror or err}",
                         path=out) from None
    errors: list[str] = []

    def failed(path: Path, err: BaseException) -> None:
        errors.append(write_error_text(path, err))
        res.warnings.append(f"{path.name} not written: {errors[-1]}")

    #: files asked for but not written for another reason than the disk (a fault of the
    #: writer): a warning each, and the folder is not complete
    lost: list[str] = []

    def lose(name: str, line: str) -> None:
        lost.append(name)
        res.warnings.append(line)

    def put(key: str, final: Path, write: Any) -> None:
        if write_through_tmp(final, write, failed,
                             lambda line: lose(str(final.relative_to(out)), line)):
            res.files[key] = final

    if traces:
        frames = [(r.name, r.traces) for r in res.runs if len(r.traces)]
        if res.logged_traces is not None:
            frames.append(("logged", res.logged_traces))
        if getattr(res, "reconstruction_traces", None) is not None:
            frames.append(("reconstruction", res.reconstruction_traces))
        for name, df in frames:
            if mode == "decimated":
                df = decimated(df)
            put(f"traces:{name}", out / TRACES / f"{name}.parquet",
                lambda tmp, df=df: write_frame(df, tmp, {"quadlog.frames": PAPER_FRAMES}))
    flown = not getattr(res, "reconstruct_only", False)  # nothing to overlay or compare
    if overlay and flown:
        put("overlay", out / OVERLAY, lambda tmp: write_overlay(tmp, res))
    if report and flown:
        try:  # atomic by itself (quadlog.report: a temporary file renamed into place)
            res.files["report"] = write_report(out / REPORT, res)
        except Exception as err:  # noqa: BLE001
            oserr = os_cause(err)
            if oserr is not None or "cannot write" in str(err):
                failed(out / REPORT, oserr or err)
            else:
                lose(REPORT, f"{REPORT} not written: {type(err).__name__}: {err}")
        for q in out.glob(".report-*.html"):  # what a failed report write left
            discard(q)
    if errors:
        res.write_error = errors[0] + (f" (and {len(errors) - 1} more)"
                                       if len(errors) > 1 else "")
    doc = res.to_dict()
    doc["outputs"] = {"complete": not errors and not lost,
                      "files": {n: file_record(out / n) for n in _present(out)}}
    if lost:
        doc["outputs"]["not_written"] = lost
    p = out / WHATIF_JSON
    try:
        write_atomic(p, (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode())
        res.files["whatif"] = p
    except OSError as err:
        why = getattr(err, "strerror", None) or f"{type(err).__name__}: {err}"
        raise UsageError(f"cannot write {WHATIF_JSON}: {why} ({free_space(p)})"
                         + (f"; also: {res.write_error}" if res.write_error else ""),
                         path=p) from None


def check_whatif_dir(d: Path, *, hashes: bool = True) -> tuple[str, list[str]]:
    """Whether ``d`` holds the complete results of one what-if: ("complete" | "partial" |
    "incomplete", reasons). Complete: whatif.json (written last) parses and lists this
    what-if's files, each present with its size (and, with ``hashes``, its sha256), and no
    other what-if output lies beside them. Partial: complete, but a file could not be
    written or a run failed (it has no figures). Incomplete: anything else (a what-if killed
    or failed)."""
    from quadlog.replay.outputs import verify_manifest

    doc, problems = verify_manifest(d, WHATIF_JSON, _present(d), "what-if", hashes=hashes)
    if doc is None or problems:
        return "incomplete", problems
    outs = doc["outputs"]
    why = []
    if outs.get("not_written"):
        why.append(f"not written by a fault of the writer: {', '.join(outs['not_written'])} "
                   "(see the warnings in whatif.json)")
    elif outs.get("complete") is False:
        why.append("a file could not be written (see the warnings in whatif.json)")
    failed = [str(r.get("name")) for r in [doc.get("baseline") or {},
                                           *(doc.get("candidates") or [])]
              if isinstance(r, dict) and r.get("status") == "failed"]
    if failed:
        why.append(f"run{'s' if len(failed) > 1 else ''} {', '.join(failed)} failed (no "
                   "figures)")
    return ("partial", why) if why else ("complete", [])


# ---------------------------------------------------------------------------------------------
# the overlay


def _vec(df: pd.DataFrame, name: str) -> np.ndarray:
    return df[[f"{name}_{a}" for a in "xyz"]].to_numpy(dtype=np.float64)


def write_overlay(path: Path, res: Any, frames: str = "enu_flu") -> Path:
    """``/quadlog/whatif/<run>/pose`` (PoseStamped: the re-flown vehicle), ``.../target``
    (PointStamped-like Vector3Stamped: the target position used), ``.../command``
    (WrenchStamped: commanded f, tau), ``.../applied`` (the applied wrench), ``.../s_true``
    (Vector3Stamped) and ``.../clearance_true`` (Float64Stamped, |s_z| - gamma [m]) for every
    run, on the log's command stamps (a diverged run's topics end where it stopped);
    ``/quadlog/whatif/target`` (PoseStamped: the target, with the world frame's axes) and
    ``/tf`` (tf2_msgs/TFMessage: world -> ``<run>/base_link`` per run, world -> target).
    Frames: ENU world / FLU body (REP 103), as the log's own topics are by default; frame ids
    msgdefs.FRAME_IDS."""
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
    F64S = "quadlog_msgs/msg/Float64Stamped"
    V3S = "geometry_msgs/msg/Vector3Stamped"
    WRS = "geometry_msgs/msg/WrenchStamped"

    stamps = np.unique(np.concatenate([r.traces["stamp_ns"].to_numpy(np.int64)
                                       for r in res.runs if len(r.traces)] or
                                      [np.zeros(0, np.int64)]))
    n = len(stamps)
    topics: list[tuple[str, str, str]] = []
    values: list[np.ndarray] = []
    oks: list[np.ndarray] = []
    vehicles: list[tuple[str, np.ndarray]] = []  # (run, (n, 7) pose) for /tf
    target = np.full((n, 3), np.nan)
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
        pose_at = len(values)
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
        vehicles.append((r.name, values[pose_at]))
        full = np.full((n, 3), np.nan)
        full[idx] = _vec(tr, "p_target")
        target = np.where(np.isfinite(target), target, full)  # the first run that has it
    from quadlog.bagio.msgdefs import FRAME_IDS
    from quadlog.bagio.overlay_meta import add_metadata, whatif_metadata
    from quadlog.bagio.ros_types import TF_MSGTYPE, TfSerializer

    # the target as a pose (its orientation is not kept: the world frame's axes) and /tf:
    # world -> <run>/base_link per run, world -> target (Foxglove's 3D panel draws them)
    ids = FRAME_IDS[frames]
    tpose = np.column_stack([world(target), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))])
    topics.append((f"{NAMESPACE}/target", "geometry_msgs/msg/PoseStamped", "world"))
    values.append(tpose)
    oks.append(np.isfinite(tpose).all(axis=1))
    tf = TfSerializer(ids["world"], [*(f"{name}/{ids['body']}" for name, _ in vehicles),
                                     ids["target"]])
    raw = [("/tf", TF_MSGTYPE, tf.rows(stamps, [v for _, v in vehicles] + [tpose]))] \
        if n else []
    with LogWriter(path, "mcap", frames=frames, overwrite=True, reorder_window_s=0.0) as w:
        add_metadata(w, whatif_metadata(res, frames))
        if n:
            w.floats_rows(topics, stamps, stamps, values, oks, raw)
    return path


# ---------------------------------------------------------------------------------------------
# the report


#: (figure, label, better direction): the report's key figures with their delta to the
#: baseline re-flight
_FIG_ROWS = (
    ("safety.min_clearance_true_m", "min true clearance [m]", "higher"),
    ("safety.time_below_gamma_true_s", "time below gamma, truth [s]", "lower"),
    ("tracking.position_rmse_m", "position RMSE [m]", "lower"),
    ("tracking.steady_position_rmse_m", "steady position RMSE [m]", "lower"),
    ("tracking.settling_time_s", "settling time [s]", "lower"),
    ("effort.energy_N2s", "thrust energy [N^2 s]", "lower"),
    ("effort.rms_jerk_mps3", "RMS jerk [m/s^3]", "lower"),
    ("effort.peak_torque_Nm", "peak torque [N m]", "lower"),
    ("effort.saturated_fraction", "saturated fraction", "lower"),
)


def _get(d: Any, dotted: str) -> Any:
    """``d["a"]["b"]`` for ``"a.b"``; None where a part is missing."""
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def write_report(path: Path, res: Any) -> Path:
    """report.html through the report's multi-run page
    (:func:`quadlog.report.render_comparison_report`): the logged flight, the baseline
    re-flight and each candidate overlaid on the same panels (height above the target with
    gamma, clearance, tracking, thrust and torque, ...), with the fidelity, the figures (the
    effort figures among them) and the verdicts as tables, the warnings and the
    reconstruction's assumptions as notes; a diverged run is shaded after its divergence. The
    one place the what-if's report is drawn."""
    from quadlog.config import to_dict
    from quadlog.report import render_comparison_report
    from quadlog.sim.plant import QuadXMixer  # the motor panel: the re-flight's own mixer

    d = res.to_dict()
    runs_d = [d["baseline"], *d["candidates"]]
    names = [r["name"] for r in runs_d]
    fid = d["fidelity"]
    fid_tbl = pd.DataFrame([{
        "status": fid.get("note") or fid.get("status") or "",
        "position RMSE [m]": fid.get("position_rmse_m"),
        "position max [m]": fid.get("position_max_m"),
        "attitude RMSE [rad]": fid.get("attitude_rmse_rad"),
        f"departs by > {fid.get('departure_threshold_m')} m at [s]":
            fid.get("departure_t_s") if fid.get("departure_t_s") is not None else "never",
        "compared [s]": fid.get("compared_s")}])
    figs: list[tuple[str, str | None, dict[str, Any]]] = [
        (label, better, {"logged": (_get(d.get("logged", {}), key)
                                    if key.startswith("safety.") else None),
                         **{r["name"]: _get(r, key) for r in runs_d}})
        for key, label, better in _FIG_ROWS]
    figs.append(("status", None, {"logged": "logged", **{r["name"]: r["status"]
                                                          for r in runs_d}}))
    changes = {c["name"]: c.get("changed_values", {}) for c in d["candidates"]}
    vnames = [k for k in runs_d[0]["verdicts"] if k != "overall"] + ["overall"]
    verd = pd.DataFrame([{"verdict": v, **{
        r["name"]: f"{_get(r, f'verdicts.{v}.status')}: {_get(r, f'verdicts.{v}.detail')}"
        for r in runs_d}} for v in vnames])
    mixer = QuadXMixer(res.baseline.config.vehicle)
    other = [r.name for r in res.candidates if r.config.vehicle != res.baseline.config.vehicle]
    runs: list[tuple[str, pd.DataFrame]] = []
    if res.logged_traces is not None and len(res.logged_traces):
        runs.append(("logged", res.logged_traces))
    runs += [(r.name, r.traces) for r in res.runs]
    dep = fid.get("departure_t_s")
    notes = [f"estimator {d['estimator']}; actuator limits "
             f"{'applied' if d['actuators']['limits_applied'] else 'not applied'} "
             f"({d['actuators']['why']})",
             (f"fidelity (baseline re-flight vs {fid.get('reference')}): "
              + (str(fid.get("note") or "n/a") if fid.get("position_rmse_m") is None
                 else f"position RMSE {fid.get('position_rmse_m'):.4g} m over "
                      f"{fid.get('compared_s'):.3g} s; departs "
                      + ("never" if dep is None else f"at t = {dep:.2f} s"))),
             *d.get("warnings", []),
             *(f"assumption: {a}" for a in d["reconstruction"].get("assumptions", [])),
             *([f"the motor panel allocates every run with the baseline's [vehicle]; "
                f"{', '.join(other)} changed it (their figures use their own)"] if other else [])]
    return render_comparison_report(
        path, f"quadlog whatif: {d['log'].get('name')} ({', '.join(names)})", runs,
        [("Verdicts", verd)], changes=changes, figures=figs, baseline=d["baseline"]["name"],
        fidelity=("Fidelity of the counterfactual (the baseline re-flight vs the recorded "
                  "flight: how far the comparison can be trusted)", fid_tbl),
        diverged_at_s={r.name: r.diverged_t_s for r in res.runs},
        notes=notes, config=to_dict(res.baseline.config),
        extras={"mixer": {"allocation": mixer.A_inv, "motor_thrust_min": mixer.t_min,
                          "motor_thrust_max": mixer.t_max},
                "fidelity": {"logged": "logged", "baseline": d["baseline"]["name"],
                             "threshold_m": fid.get("departure_threshold_m")}})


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
