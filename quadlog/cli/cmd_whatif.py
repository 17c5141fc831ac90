"""`quadlog whatif LOG -c CANDIDATE.toml`: re-fly a logged flight closed loop with other
controllers (the flown config as baseline first) and compare."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from quadlog.cli.options import (
    BaselineConfigOpt,
    CameraInfoOpt,
    FlownBaseOpt,
    FromOpt,
    ProfileOpt,
    ToOpt,
    TopicOpt,
    WholeLogOpt,
    apply_flags,
    parse_topics,
)
from quadlog.errors import EXIT_CHECK_FAILED, EXIT_OK, QuadlogError, UsageError

ESTIMATORS = ("auto", "replayed-error", "ideal", "vision")

#: the figures the table shows (dotted keys of a run in whatif.json), with units
TABLE = (("safety.min_clearance_true_m", "m"), ("safety.time_below_gamma_true_s", "s"),
         ("tracking.position_rmse_m", "m"), ("tracking.steady_position_rmse_m", "m"),
         ("tracking.settling_time_s", "s"), ("effort.energy_N2s", "N^2 s"),
         ("effort.rms_jerk_mps3", "m/s^3"), ("effort.peak_torque_Nm", "N m"),
         ("effort.saturated_fraction", ""))


def _fmt(x: Any, unit: str = "") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.4g}" + (f" {unit}" if unit else "")
    return str(x)


def _print(d: dict[str, Any], out_dir: Path, files: dict[str, Path]) -> None:
    from rich.markup import escape

    from quadlog._console import add_column, console, table
    from quadlog.whatif.outputs import _get

    con = console()  # piped: 200 columns like every table (sweep headers kept whole)
    ctl = d.get("log", {}).get("controller") or {}
    warnings = list(d.get("warnings", []))
    if ctl and not ctl.get("baseline_is_flown", True) and warnings:
        con.print(f"[yellow]note:[/] {escape(warnings.pop(0))}")  # said first
    f = d["fidelity"]
    dep = f.get("departure_t_s")
    if f.get("status") == "n/a" or f.get("position_rmse_m") is None:
        con.print(f"fidelity (baseline re-flight vs the recorded positions): "
                  f"{escape(str(f.get('note') or 'n/a'))}")
    else:
        con.print(f"fidelity (baseline re-flight vs the recorded positions): position RMSE "
                  f"{_fmt(f.get('position_rmse_m'), 'm')} over "
                  f"{_fmt(f.get('compared_s'), 's')}, attitude RMSE "
                  f"{_fmt(f.get('attitude_rmse_rad'), 'rad')}, departs by > "
                  f"{_fmt(f.get('departure_threshold_m'), 'm')}: "
                  + ("never" if dep is None else f"at t = {dep:.2f} s"))
    runs = [d["baseline"], *d["candidates"]]
    tab = table(f"quadlog whatif: {escape(str(d['log'].get('name')))} "
                      f"({escape(str(d['estimator']))})")
    if d.get("estimator_choice", "given") != "given":
        con.print(f"estimator {d['estimator']}: {escape(str(d['estimator_choice']))}")
    add_column(tab, "figure")
    assumed = (d.get("baseline_config") or {}).get("assumed")
    for r in runs:
        name = r["name"] + (" (assumed)" if assumed and r is d["baseline"] else "")
        add_column(tab, escape(name), justify="right")
    tab.add_row("status", *[r["status"] + (f" at {r['diverged_t_s']:.2f} s"
                                           if r.get("diverged_t_s") is not None else "")
                            for r in runs])
    if any(r.get("status") != "ok" for r in runs):
        tab.add_row("figures over", *[str(r.get("figures_span", "")).split(":")[0]
                                      for r in runs])
    for key, unit in TABLE:
        tab.add_row(key, *[_fmt(_get(r, key), unit) for r in runs])
    colour = {"pass": "green", "pass-assumed": "green", "fail": "red", "diverged": "red"}
    tab.add_row("overall", *[f"[{colour.get(s, 'yellow')}]{s}[/]" for s in
                             (str(_get(r, "verdicts.overall.status")) for r in runs)])
    con.print(tab)
    from quadlog.metrics.verdicts import count_line

    con.print("whatif: " + escape(count_line(
        [r.get("verdicts") if r.get("status") != "failed" else None for r in runs])))
    for w in warnings:
        con.print(f"[yellow]warning:[/] {escape(w)}")
    names = [n for k, n in (("whatif", "whatif.json"), ("overlay", "whatif.mcap"),
                            ("report", "report.html")) if k in files]
    n_tr = sum(1 for k in files if k.startswith("traces:"))
    if n_tr:
        names.insert(1, f"traces/ ({n_tr} files)")
    con.print(f"wrote {escape(str(out_dir))}/ ({', '.join(names)})")


def _print_reconstruction(d: dict[str, Any], out_dir: Path) -> None:
    from rich.markup import escape

    from quadlog._console import console

    con = console()
    rc = d["reconstruction"]
    sm = rc.get("summary") or {}
    win = sm.get("window_s") or [0.0, 0.0]
    con.print(f"reconstruction of {escape(str(d['log'].get('name')))}: {sm.get('n')} command "
              f"stamps over {_fmt(float(win[-1]) - float(win[0]), 's')}")
    for key, unit in (("d_f_mps2", "m/s^2"), ("d_tau_Nm", "N m"), ("target_a_mps2", "m/s^2")):
        st = sm.get(key) or {}
        con.print(f"  {key}: RMS [{', '.join(f'{x:.3g}' for x in st.get('rms', []))}] "
                  f"{unit}, max |.| [{', '.join(f'{x:.3g}' for x in st.get('max_abs', []))}]")
    con.print(f"  d_f: {escape(str(rc.get('sources', {}).get('d_f', 'n/a')))}")
    con.print(f"  mocap clock: {escape(str(rc.get('sources', {}).get('mocap_clock', 'n/a')))}")
    for w in d.get("warnings", []):
        con.print(f"[yellow]warning:[/] {escape(w)}")
    con.print(f"wrote {escape(str(out_dir))}/ (whatif.json, traces/reconstruction.parquet, "
              "traces/logged.parquet)")


def register(app: typer.Typer) -> None:
    @app.command("whatif")
    def whatif_cmd(
        log: Annotated[Path, typer.Argument(help="Flight log: .mcap, ROS1 .bag, or rosbag2 "
                                                 "folder (needs mocap of both bodies and the "
                                                 "commands).")],
        config: Annotated[list[Path] | None, typer.Option(
            "--config", "-c", help="A candidate: TOML of the keys that change, applied on the "
                                   "flown config (repeat for several).")] = None,
        sweep: Annotated[str | None, typer.Option(
            "--sweep", help="One candidate per value of one key, e.g. "
                            "controller.kp=2,3,4.5.")] = None,
        baseline_config: BaselineConfigOpt = None,
        config_base: FlownBaseOpt = "flown",
        estimator: Annotated[str, typer.Option(
            "--estimator", help="What the re-flown controller sees, the same for every run: "
                                "auto (replayed-error when the log has the onboard estimate, "
                                "else ideal; vision when a candidate changes [camera] or "
                                "[vision]), replayed-error (truth + the flight's estimation "
                                "error), ideal (truth), vision (rendered tag, detection, "
                                "Kalman; slower).")
        ] = "auto",
        out: Annotated[Path | None, typer.Option(
            "--out", "-o", help="Output folder (default reports/LOG-whatif/, LOG the log's "
                                "name).")] = None,
        workers: Annotated[int | None, typer.Option(
            "--workers", "-w", min=0, metavar="N",
            help="Re-flight processes (0/default: in this process on one thread per core, "
                 "where the compiled re-flights are fastest, or one process per run up to "
                 "the cores with the vision estimator; 1: one thread; N: N processes, this "
                 "one included).")] = None,
        no_report: Annotated[bool, typer.Option("--no-report", help="Skip report.html.")
                             ] = False,
        no_overlay: Annotated[bool, typer.Option("--no-overlay", help="Skip whatif.mcap.")
                              ] = False,
        traces: Annotated[str | None, typer.Option(
            "--traces", metavar="MODE",
            help="traces/RUN.parquet: all (every row), decimated (one row in 10 and the "
                 "last) or none (default: all for one candidate, decimated for a sweep).")
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", "-j", help="Print whatif.json on "
                                                                   "stdout.")] = False,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No table, no progress.")
                         ] = False,
        reconstruct_only: Annotated[bool, typer.Option(
            "--reconstruct-only", help="Reconstruct and write the reconstruction (d_f, "
                                       "d_tau, the target's motion, x0: whatif.json and "
                                       "traces/reconstruction.parquet) without flying "
                                       "anything; no candidate needed.")] = False,
        fail_on_verdict: Annotated[bool, typer.Option(
            "--fail-on-verdict", help="Exit 1 when a run's overall verdict fails (a diverged "
                                      "run fails; default: exit 0 when every run was "
                                      "flown).")] = False,
        topic: TopicOpt = None,
        camera_info: CameraInfoOpt = None,
        profile: ProfileOpt = "auto",
        from_: FromOpt = None,
        to: ToOpt = None,
        whole_log: WholeLogOpt = False,
    ) -> int:
        """Re-fly LOG closed loop: the simulator's plant driven by the disturbances, target and
        initial state reconstructed from the log, with the flown controller (the baseline:
        its agreement with the log is the fidelity) and each candidate. Writes whatif.json,
        traces/RUN.parquet (one per run), whatif.mcap and report.html (whatif.json last:
        `quadlog check` tells a complete folder). Exit 0 when every run was flown (diverged
        runs included: they are marked; with --fail-on-verdict 1 when a run's verdict fails or
        it diverged), 2 bad input, a file that could not be written, or a run that could not
        be flown at all (a worker died; the folder is then partial)."""
        from quadlog.config_overlay import check_base
        from quadlog.replay.outputs import default_out_dir
        from quadlog.whatif.api import whatif

        check_base(config_base)
        if traces is not None and traces not in ("all", "decimated", "none"):
            raise UsageError(f"--traces must be all, decimated or none, got {traces!r}")
        if estimator not in ESTIMATORS:
            raise UsageError(f"--estimator must be one of {', '.join(ESTIMATORS)}, "
                             f"got {estimator!r}")
        if not log.exists():
            raise UsageError(f"{log}: no such file or folder")
        if not config and not sweep and not reconstruct_only:
            raise UsageError("no candidate: give --config CANDIDATE.toml or --sweep "
                             "section.key=v1,v2")
        for c in config or []:
            if not c.is_file():
                raise UsageError(f"{c}: no such candidate config")
        if out is None:  # reports/<log name>-whatif, inside reports/ as a replay's folder
            rep = default_out_dir(log)
            out_dir = rep.with_name(f"{rep.name}-whatif")
        else:
            out_dir = out
        parse_topics(topic)  # a bad --topic fails before the log is opened

        def adjust(c: Any) -> Any:
            return apply_flags(c, topic, camera_info)

        r = whatif(log, candidates=list(config or []), baseline_config=baseline_config,
                   estimator=estimator, out_dir=out_dir, sweep=sweep, report=not no_report,
                   overlay=not no_overlay, traces=traces, workers=workers or None,
                   progress=not quiet,
                   profile=profile, config_base=config_base,
                   adjust=adjust if topic or camera_info is not None else None,
                   from_=from_, to=to, whole_log=whole_log,
                   reconstruct_only=reconstruct_only)
        d = r.to_dict()
        if quiet or as_json:  # no table: a loss of data is still said, on stderr
            for line in d.get("data_loss") or ():
                typer.echo(f"quadlog: data loss: {line}", err=True)
        if as_json:
            typer.echo(json.dumps(d, indent=2))
        elif not quiet and reconstruct_only:
            _print_reconstruction(d, out_dir)
        elif not quiet:
            _print(d, out_dir, r.files)
        if r.write_error:
            raise QuadlogError(r.write_error)
        failed = [x for x in r.runs if x.status == "failed"]
        if failed:
            raise QuadlogError(
                f"{len(failed)} run{'s' if len(failed) > 1 else ''} could not be flown ("
                + "; ".join(f"{x.name}: {x.detail}" for x in failed)
                + f"): {out_dir}/ is partial", path=log)
        if fail_on_verdict:
            bad = [x for x in r.runs
                   if x.verdicts.get("overall", {}).get("status") == "fail"]
            if bad:
                typer.echo("quadlog: a verdict failed (--fail-on-verdict): "
                           + "; ".join(f"{x.name}: {x.verdicts['overall']['detail']}"
                                       for x in bad), err=True)
                return EXIT_CHECK_FAILED
        return EXIT_OK
