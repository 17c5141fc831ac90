"""`quadlog replay LOG`: rerun the controller stack on a flight log, compare, report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from quadlog.cli.options import (
    STATE_SOURCES,
    CameraInfoOpt,
    ConfigBaseOpt,
    ConfigOpt,
    FromOpt,
    JsonOpt,
    ProfileOpt,
    QuietOpt,
    RecoverOpt,
    StateSourceOpt,
    ToOpt,
    TopicOpt,
    WholeLogOpt,
    apply_flags,
    parse_topics,
)
from quadlog.errors import EXIT_CHECK_FAILED, EXIT_OK, QuadlogError, UsageError

SOURCES = STATE_SOURCES


def _fmt(x: object, unit: str = "", digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}g}{unit}"
    if isinstance(x, list):
        return "[" + ", ".join(_fmt(v, "", digits) for v in x) + "]" + unit
    return f"{x}{unit}"


def _print_summary(d: dict, out_dir: Path | None, written: dict | None = None) -> None:
    from rich.markup import escape

    from quadlog._console import add_column, console, table

    # every string from the log, the file system or the summary is escaped: rich markup in a
    # file or topic name ("a[/x].mcap") crashed the CLI, "[red]c.mcap" was shown as "c.mcap"
    con = console()
    v = d.get("verdicts", {})
    tab = table(f"quadlog replay: {escape(str(d['log']['name']))} "
                f"({escape(str(d['state_source']))}, {d['n_steps']} steps)", show_lines=False)
    for col in ("verdict", "status", "detail"):
        add_column(tab, col)
    colour = {"pass": "green", "pass-assumed": "green", "fail": "red", "n/a": "yellow",
              "diverged": "red", "partial": "yellow", "info": "cyan"}
    for name in ("overall", "commands_match", "safety", "observer_bound", "tracking_converged",
                 "plausibility"):
        if name in v:
            st = v[name]["status"]
            # "different controller": informative; a divergence is shown as diverged
            shown = st if st in ("diverged", "partial") else (v[name].get("reason") or st)
            tab.add_row(name, f"[{colour.get(st, 'white')}]{escape(str(shown))}[/]",
                        escape(str(v[name]["detail"])))
    con.print(tab)
    if d.get("config_base") and isinstance(d.get("config_sources"), dict):
        from quadlog.config_overlay import sources_line

        con.print(escape(sources_line(d["config_base"], d["config_sources"])))
    win = d.get("window")
    if win:
        con.print(f"window: {win['start_s']:.2f}-{win['end_s']:.2f} s from the log start "
                  f"({escape(str(win['rule']))})")
    from quadlog.report.fmt import clock_line

    clock = clock_line(d.get("mocap_clock"))
    if clock:
        con.print(escape(clock))
    c, s, o, t = d["commands"], d["safety"], d["observer"], d["tracking"]
    if c.get("present"):
        from quadlog.metrics.verdicts import implausible_flag

        upto = c.get("up_to_s")
        label = f" (up to the divergence at t = {upto:.2f} s)" if upto is not None else ""
        con.print(f"commands: thrust RMSE {_fmt(c['thrust']['rmse_N'], ' N')}"
                  f"{escape(implausible_flag(c))}, torque RMSE "
                  f"{_fmt(c['torque']['rmse_Nm'], ' N m')} over {c['n_compared']} steps{label}")
    cbf_to = s.get("cbf_up_to_s")
    con.print(f"safety: min clearance {_fmt(s['min_clearance_m'], ' m')} (truth "
              f"{_fmt(s['min_clearance_true_m'], ' m')}), below gamma "
              f"{_fmt(s['time_below_gamma_s'], ' s')}, CBF active "
              + ("n/a" if s.get("cbf_active_fraction") is None else
                 f"{100 * float(s['cbf_active_fraction']):.3g} % of the steps")
              + (f" (up to the divergence at t = {cbf_to:.2f} s)" if cbf_to is not None else ""))
    con.print(f"observer: {_fmt(o['bound_violations'])} steps above M_b (eta_f from "
              f"{escape(str(o['eta_f_source'] or 'n/a'))}), worst ratio "
              f"{_fmt(o['max_error_over_bound'])}")
    ref = {"cbf_feasible": " (against s_d')", "settled_mean": " (against the settled mean)"
           }.get(str(t.get("position_reference")), "")
    con.print(f"tracking: position RMSE {_fmt(t['position_rmse_m'], ' m')}{ref}, attitude RMSE "
              f"{_fmt(t['attitude_rmse_rad'], ' rad')}, settled at "
              f"{_fmt(t['settling_time_s'], ' s')}")
    for w in d.get("warnings", []):
        con.print(f"[yellow]warning:[/] {escape(str(w))}", markup=True, highlight=False)
    if out_dir is not None:
        names = ", ".join(Path(p).name for p in (written or {}).values())
        con.print(f"wrote {escape(str(out_dir))}/ ({escape(names) or 'nothing'})")


def _check_out(out_dir: Path) -> None:
    """--out must be a folder that exists or can be created, and writable: one clear line
    (exit 2) now rather than after the whole replay."""
    import os

    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out {out_dir}: exists and is not a folder")
    anc = out_dir
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise UsageError(f"--out {out_dir}: {anc} is not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out_dir}: {anc} is not writable")


def register(app: typer.Typer) -> None:
    @app.command("replay")
    def replay_cmd(
        log: Annotated[Path, typer.Argument(
            help="Flight log: .mcap, ROS1 .bag, rosbag2 folder, or PX4 .ulg.")],
        config: ConfigOpt = None,
        config_base: ConfigBaseOpt = "flown",
        topic: TopicOpt = None,
        camera_info: CameraInfoOpt = None,
        profile: ProfileOpt = "auto",
        state_source: StateSourceOpt = "auto",
        out: Annotated[Path | None, typer.Option(
            "--out", "-o", metavar="DIR",
            help="Output folder (default reports/LOG_NAME/).")] = None,
        rate: Annotated[float | None, typer.Option(
            "--rate", min=1.0, metavar="HZ",
            help="Replay rate [Hz] for logs without commands.")] = None,
        observer_input: Annotated[str, typer.Option(
            "--observer-input", metavar="WHAT",
            help="What drives the EEQ observer (13): replayed (the replayed U_c), logged (the "
                 "applied thrust from the log), auto (replayed for --state-source logged, "
                 "logged otherwise).")] = "auto",
        no_report: Annotated[bool, typer.Option("--no-report", help="Skip report.html.")] = False,
        no_overlay: Annotated[bool, typer.Option("--no-overlay",
                                                 help="Skip replay.mcap.")] = False,
        fail_on_verdict: Annotated[bool, typer.Option(
            "--fail-on-verdict", help="Exit 1 when a verdict fails (default: exit 0 for every "
                                      "completed replay).")] = False,
        as_json: JsonOpt = False,
        quiet: QuietOpt = False,
        recover: RecoverOpt = False,
        resync: Annotated[float | None, typer.Option(
            "--resync", min=0.0, help="Every S seconds set the replayed stack's internal "
                                      "states (z, x1-x3, V_T) to the onboard controller's "
                                      "(/sim/controller/state): a k-step-ahead command "
                                      "comparison for long inexact replays.")] = None,
        from_: FromOpt = None,
        to: ToOpt = None,
        whole_log: WholeLogOpt = False,
    ) -> int:
        """Replay LOG through the paper's controller stack on the log's command stamps and write
        summary.json, traces.parquet, replay.mcap and report.html."""
        from quadlog.config_overlay import check_base
        from quadlog.replay import replay
        from quadlog.replay.outputs import default_out_dir

        check_base(config_base)
        if state_source not in SOURCES:
            raise UsageError(f"--state-source must be one of {', '.join(SOURCES)}, "
                             f"got {state_source!r}")
        if not log.exists():
            raise UsageError(f"{log}: no such file or folder")
        out_dir = out if out is not None else default_out_dir(log)
        _check_out(out_dir)  # before the replay, not after it
        extra = {"resync_s": resync} if resync is not None else {}
        # flags become config overrides whose origin is the flag, applied to whichever config
        # runs (a simulated log's own /sim/config too, when no --config is given)
        parse_topics(topic)  # a bad --topic fails before the log is opened

        def adjust(c: Any) -> Any:
            return apply_flags(c, topic, camera_info)

        import warnings

        from quadlog.replay.api import ReplayWarning

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ReplayWarning)  # printed below from the summary
            r = replay(log, config=config, state_source=state_source, out_dir=out_dir,
                       profile=profile, rate_hz=rate, progress=not quiet,
                       report=not no_report, overlay=not no_overlay,
                       observer_input=observer_input, recover=recover,
                       config_base=config_base,
                       adjust=adjust if topic or camera_info is not None else None,
                       from_=from_, to=to, whole_log=whole_log, **extra)
        d = r.summary.to_dict()
        if quiet or as_json:  # no table: a loss of data is still said, on stderr
            for line in d.get("data_loss") or ():
                typer.echo(f"quadlog: data loss: {line}", err=True)
        if as_json:
            import json

            from quadlog.replay.api import _jsonable

            typer.echo(json.dumps(_jsonable(d)))
        elif not quiet:
            _print_summary(d, out_dir, r.files)
        if r.write_error:
            raise QuadlogError(r.write_error)
        if r.stopped:
            cov = d.get("coverage") or {}
            pct = 100.0 * float(cov.get("share") or 0.0)
            raise QuadlogError(f"the replay stopped before the end of the log ({r.stopped}); "
                               f"the partial results in {out_dir} cover {pct:.0f} % of the "
                               "flight and are flagged partial", path=log)
        if fail_on_verdict and d.get("verdicts", {}).get("overall", {}).get("status") == "fail":
            typer.echo("quadlog: a verdict failed (--fail-on-verdict)", err=True)
            return EXIT_CHECK_FAILED
        return EXIT_OK
