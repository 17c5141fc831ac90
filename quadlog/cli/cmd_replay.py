"""`quadlog replay LOG`: rerun the controller stack on a flight log, compare, report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from quadlog.errors import EXIT_CHECK_FAILED, EXIT_OK, QuadlogError, UsageError

SOURCES = ("auto", "vision", "detections", "logged", "mocap")


def _fmt(x: object, unit: str = "", digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}g}{unit}"
    if isinstance(x, list):
        return "[" + ", ".join(_fmt(v, "", digits) for v in x) + "]" + unit
    return f"{x}{unit}"


def _print_summary(d: dict, out_dir: Path | None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    # every string from the log, the file system or the summary is escaped: rich markup in a
    # file or topic name ("a[/x].mcap") crashed the CLI, "[red]c.mcap" was shown as "c.mcap"
    con = Console(stderr=False, highlight=False)
    v = d.get("verdicts", {})
    tab = Table(title=f"quadlog replay: {escape(str(d['log']['name']))} "
                      f"({escape(str(d['state_source']))}, {d['n_steps']} steps)",
                show_lines=False)
    tab.add_column("verdict")
    tab.add_column("status")
    tab.add_column("detail")
    colour = {"pass": "green", "fail": "red", "n/a": "yellow", "partial": "yellow",
              "diverged": "red"}
    for name in ("overall", "commands_match", "safety", "observer_bound", "tracking_converged"):
        if name in v:
            st = v[name]["status"]
            tab.add_row(name, f"[{colour.get(st, 'white')}]{escape(str(st))}[/]",
                        escape(str(v[name]["detail"])))
    con.print(tab)
    c, s, o, t = d["commands"], d["safety"], d["observer"], d["tracking"]
    if c.get("present"):
        con.print(f"commands: thrust RMSE {_fmt(c['thrust']['rmse_N'], ' N')}, torque RMSE "
                  f"{_fmt(c['torque']['rmse_Nm'], ' N m')} over {c['n_compared']} steps")
    con.print(f"safety: min clearance {_fmt(s['min_clearance_m'], ' m')} (truth "
              f"{_fmt(s['min_clearance_true_m'], ' m')}), below gamma "
              f"{_fmt(s['time_below_gamma_s'], ' s')}, CBF active "
              f"{_fmt(s['cbf_active_fraction'])}")
    con.print(f"observer: {_fmt(o['bound_violations'])} steps above M_b (eta_f from "
              f"{escape(str(o['eta_f_source'] or 'n/a'))}), worst ratio "
              f"{_fmt(o['max_error_over_bound'])}")
    con.print(f"tracking: position RMSE {_fmt(t['position_rmse_m'], ' m')}, attitude RMSE "
              f"{_fmt(t['attitude_rmse_rad'], ' rad')}, settled at "
              f"{_fmt(t['settling_time_s'], ' s')}")
    for w in d.get("warnings", []):
        con.print(f"[yellow]warning:[/] {escape(str(w))}", markup=True, highlight=False)
    if out_dir is not None:
        con.print(f"wrote {escape(str(out_dir))}/ (summary.json, traces.parquet, replay.mcap, "
                  "report.html)")


def register(app: typer.Typer) -> None:
    @app.command("replay")
    def replay_cmd(
        log: Annotated[Path, typer.Argument(
            help="Flight log: .mcap, ROS1 .bag, or rosbag2 folder.")],
        config: Annotated[Path | None, typer.Option(
            "--config", "-c", help="Config TOML (defaults: the paper's Table I).")] = None,
        profile: Annotated[str, typer.Option(
            "--profile", help="Topic profile: auto, default, mavros, px4.")] = "auto",
        state_source: Annotated[str, typer.Option(
            "--state-source", "-s",
            help="Where s and e_v come from: vision (rerun detection on the images; the "
                 "default when the log has images), detections (logged tag poses + Kalman), "
                 "logged (/estimator/relative_state), mocap (OptiTrack truth).")] = "auto",
        out: Annotated[Path | None, typer.Option(
            "--out", "-o", help="Output folder (default reports/<log name>/).")] = None,
        rate: Annotated[float | None, typer.Option(
            "--rate", min=1.0, help="Replay rate [Hz] for logs without commands.")] = None,
        observer_input: Annotated[str, typer.Option(
            "--observer-input",
            help="What drives the EEQ observer (13): replayed (the replayed U_c), logged (the "
                 "applied thrust from the log), auto (replayed for --state-source logged, "
                 "logged otherwise).")] = "auto",
        no_report: Annotated[bool, typer.Option("--no-report", help="Skip report.html.")] = False,
        no_overlay: Annotated[bool, typer.Option("--no-overlay",
                                                 help="Skip replay.mcap.")] = False,
        fail_on_verdict: Annotated[bool, typer.Option(
            "--fail-on-verdict", help="Exit 1 when a verdict fails (default: exit 0 for every "
                                      "completed replay).")] = False,
        quiet: Annotated[bool, typer.Option(
            "--quiet", "-q", help="No progress bar and no summary table.")] = False,
        recover: Annotated[bool, typer.Option(
            "--recover", help="Replay a damaged log on the messages before the damage instead "
                              "of failing (the summary's warnings say what was kept).")] = False,
    ) -> int:
        """Replay LOG through the paper's controller stack on the log's command stamps and write
        summary.json, traces.parquet, replay.mcap and report.html."""
        from quadlog.replay import replay
        from quadlog.replay.outputs import default_out_dir

        if state_source not in SOURCES:
            raise UsageError(f"--state-source must be one of {', '.join(SOURCES)}, "
                             f"got {state_source!r}")
        if not log.exists():
            raise UsageError(f"{log}: no such file or folder")
        out_dir = out if out is not None else default_out_dir(log)
        r = replay(log, config=config, state_source=state_source, out_dir=out_dir,
                   profile=profile, rate_hz=rate, progress=not quiet, report=not no_report,
                   overlay=not no_overlay, observer_input=observer_input, recover=recover)
        d = r.summary.to_dict()
        if not quiet:
            _print_summary(d, out_dir)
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
