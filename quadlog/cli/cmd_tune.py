"""`quadlog tune LOG... --space SPACE.toml -o DIR`: search the controller's gains for the config
that would have flown every recorded flight safely and best (re-flown closed loop, as
`quadlog whatif`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from quadlog.cli.options import (
    BaselineConfigOpt,
    CameraInfoOpt,
    FlownBaseOpt,
    ProfileOpt,
    TopicOpt,
    apply_flags,
    parse_topics,
)
from quadlog.errors import EXIT_OK, QuadlogError, UsageError


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _print(res: Any, out_dir: Path) -> None:
    from rich.markup import escape

    from quadlog._console import add_column, console, table

    con = console()
    tab = table("quadlog tune: flights")
    for c in ("flight", "role", "fidelity RMSE [m]", "used", "J baseline", "J best"):
        add_column(tab, escape(c))
    best = res.best
    held = res.holdout.get("per_flight", {})
    for f in res.flights:
        if f.role == "search":
            j0 = res.baseline["scores"].get(f.name)
            j1 = best.scores.get(f.name) if best is not None else None
        else:
            j0 = (held.get(f.name) or {}).get("baseline_score")
            j1 = (held.get(f.name) or {}).get("score")
        tab.add_row(escape(f.name), f.role, _fmt(f.fidelity.get("position_rmse_m")),
                    "yes" if f.used else f"[yellow]no[/]: {escape(str(f.excluded))}",
                    _fmt(j0), _fmt(j1))
    con.print(tab)
    n_feas = sum(1 for t in res.trials if t.feasible)
    con.print(f"{len(res.trials)} trials, {n_feas} feasible; Pareto front: "
              f"{len(res.front)} points")
    if best is None:
        con.print("[red]no feasible trial[/]: no candidate met every constraint on every flight")
    else:
        imp = res.to_dict()["best"]["improvement"]
        vals = ", ".join(f"{k} = {_fmt(v)}" for k, v in best.values.items())
        con.print(f"best: trial {best.number}: {escape(vals)}; J = {_fmt(best.objective)} "
                  f"(flown gains {_fmt(res.baseline.get('objective'))}"
                  + (f", {100 * imp:.1f} % better" if imp is not None else "") + "), "
                  f"worst-case clearance {best.clearance_m:+.3f} m")
    h = res.holdout
    if h.get("per_flight"):
        hi = h.get("improvement")
        con.print(f"held out ({', '.join(h['flights'])}): J {_fmt(h.get('objective'))} vs "
                  f"{_fmt(h.get('baseline_objective'))}"
                  + (f" ({100 * hi:.1f} % better)" if hi is not None else "")
                  + f", {h.get('constraints_broken', 0)} constraints broken")
    for w in dict.fromkeys(res.warnings):
        con.print(f"[yellow]warning:[/] {escape(w)}")
    con.print(f"wrote {escape(str(out_dir))}/ ({', '.join(sorted(res.files))})")


def register(app: typer.Typer) -> None:
    @app.command("tune")
    def tune_cmd(
        logs: Annotated[list[Path], typer.Argument(
            help="Flight logs (.mcap, .bag, rosbag2 folder, .ulg), as for quadlog whatif.")],
        space: Annotated[Path, typer.Option(
            "--space", help="SPACE.toml: the keys to search, [space] \"controller.kp\" = "
                            "{ low = 0.4, high = 1.6 } (log = true; choices = [...]).")],
        out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (resumes the "
                                                                "trials already in it).")],
        baseline_config: BaselineConfigOpt = None,
        config_base: FlownBaseOpt = "flown",
        objective: Annotated[str | None, typer.Option(
            "--objective", help="steady_rmse, or a weighted sum e.g. steady_rmse=1,"
                                "settling=0.5,energy=0.1, each normalised by the baseline "
                                "(default steady_rmse=1,settling=0.5).")] = None,
        robust: Annotated[str, typer.Option(
            "--robust", help="Across flights: worst (default) or mean.")] = "worst",
        trials: Annotated[int, typer.Option("--trials", min=1, help="Trials to run.")] = 50,
        seed: Annotated[int, typer.Option("--seed", help="The optimiser's seed.")] = 0,
        holdout: Annotated[int, typer.Option(
            "--holdout", min=0, help="Keep the last K logs out of the search and check the "
                                     "best on them.")] = 0,
        margin: Annotated[float, typer.Option(
            "--margin", help="Minimum true clearance above gamma every flight must keep "
                             "[m].")] = 0.0,
        optimizer: Annotated[str, typer.Option(
            "--optimizer", help="tpe (Optuna's TPE, default) or de (scipy's differential "
                                "evolution).")] = "tpe",
        batch: Annotated[int, typer.Option(
            "--batch", min=1, help="Trials asked at a time (the result does not depend on "
                                   "the workers).")] = 8,
        estimator: Annotated[str, typer.Option(
            "--estimator", help="What the re-flown controller sees (as quadlog whatif).")
        ] = "replayed-error",
        allow_foreign: Annotated[bool, typer.Option(
            "--allow-foreign", help="Use logs flown by another controller (PX4, mavros) on "
                                    "the reconstruction alone (no fidelity).")] = False,
        search_requirements: Annotated[bool, typer.Option(
            "--search-requirements", help="Allow requirement keys (what the verdicts judge "
                                          "against) in the space.")] = False,
        workers: Annotated[int | None, typer.Option(
            "--workers", "-w", min=0, help="Re-flight processes (0/default: one per core; "
                                           "1: in this process).")] = None,
        scheduler: Annotated[str | None, typer.Option(
            "--scheduler", help="Run the re-flights on the Dask cluster at tcp://HOST:PORT."
        )] = None,
        no_report: Annotated[bool, typer.Option("--no-report", help="Skip report.html.")
                             ] = False,
        as_json: Annotated[bool, typer.Option("--json", "-j", help="Print tune.json on "
                                                                   "stdout.")] = False,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No table, no progress.")
                         ] = False,
        topic: TopicOpt = None,
        camera_info: CameraInfoOpt = None,
        profile: ProfileOpt = "auto",
    ) -> int:
        """Search SPACE for the gains that would have flown every LOG safely and best: each
        trial re-flies every log closed loop (as quadlog whatif) and must keep the true
        clearance above gamma (+ --margin), not diverge, command an attainable wrench on
        99 % of the steps and settle; among those, the lowest objective (normalised by the
        flown gains per flight, worst case across flights) wins. Writes tune.json, best.toml
        (an overlay for quadlog whatif -c), regress.toml (a what-if pipeline for quadlog
        batch + regress) and report.html. Exit 0 when the search ran (even without a
        feasible trial: it says so), 2 bad input or no usable flight."""
        from quadlog.tune.api import tune

        for p in logs:
            if not p.exists():
                raise UsageError(f"{p}: no such file or folder")
        if baseline_config is not None and not baseline_config.is_file():
            raise UsageError(f"{baseline_config}: no such baseline config")
        parse_topics(topic)

        def adjust(c: Any) -> Any:
            return apply_flags(c, topic, camera_info)

        def stage(text: str) -> None:
            if not quiet and not as_json:
                from rich.markup import escape

                from quadlog.cli.options import console

                console(stderr=True).print(f"[dim]{escape(text)}[/]")

        res = tune(logs, space, baseline_config=baseline_config, objective=objective,
                   robust=robust, trials=trials, seed=seed, holdout=holdout,
                   workers=workers or None, scheduler=scheduler, out_dir=out,
                   optimizer=optimizer, batch=batch, margin=margin, estimator=estimator,
                   config_base=config_base,
                   allow_foreign=allow_foreign, search_requirements=search_requirements,
                   progress=not quiet and not as_json, profile=profile,
                   report=not no_report,
                   adjust=adjust if topic or camera_info is not None else None,
                   on_stage=stage)
        if as_json:
            typer.echo(json.dumps(json.loads((out / "tune.json").read_text())
                                  if (out / "tune.json").is_file() else res.to_dict(),
                                  indent=2))
        elif not quiet:
            _print(res, out)
        if res.write_error:
            raise QuadlogError(res.write_error)
        return EXIT_OK
