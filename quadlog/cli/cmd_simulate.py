"""`quadlog simulate SCENARIO --out FILE ...`, `quadlog simulate --list`,
`quadlog simulate compare`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from quadlog.cli.options import ESTIMATORS  # the values whatif's --estimator takes too
from quadlog.errors import EXIT_OK, UsageError

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

FORMATS = ("bag", "mcap", "ros2")
IMAGES = ("raw", "jpeg", "png", "none")


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    def simulate_cmd(
        scenario: str | None = typer.Argument(
            None, metavar="SCENARIO",
            help="Scenario name (see --list) or path to a scenario .toml; 'compare' runs "
                 "Sim C's CBF-vs-APF table."),
        out: Path | None = typer.Option(None, "--out", "-o",  # noqa: B008
                                        help="Output log (.mcap/.bag file, or ros2 folder)."),
        fmt: str | None = typer.Option(None, "--format", "-f",
                                       help="bag | mcap | ros2 (default: by --out's "
                                            "extension, .bag or .mcap; else mcap)."),
        duration: float | None = typer.Option(None, "--duration", help="Flight time in seconds."),
        seed: int | None = typer.Option(None, "--seed", help="Random seed (default: the "
                                        "scenario's); a seed reproduces a log exactly."),
        images: str = typer.Option("jpeg", "--images", help="raw | jpeg | png | none."),
        jpeg_quality: int = typer.Option(90, "--jpeg-quality", min=1, max=100,
                                         help="JPEG quality of the frames (1-100)."),
        estimator: str | None = typer.Option(None, "--estimator", metavar="NAME",
                                             help=" | ".join(ESTIMATORS) + " (default: the "
                                                  "scenario's)."),
        config: Path | None = typer.Option(None, "--config", "-c",  # noqa: B008
                                           help="quadlog config TOML of the keys that "
                                                "change, applied on the scenario's config "
                                                "tables (defaults < scenario < this file)."),
        config_base: str = typer.Option("flown", "--config-base", metavar="BASE",
                                        help="flown (the scenario's config) or defaults (the "
                                             "scenario's config tables are not used)."),
        force: bool = typer.Option(False, "--force", help="Overwrite an existing output."),
        list_: bool = typer.Option(False, "--list", help="List the scenarios and exit."),
        json_out: bool = typer.Option(False, "--json", "-j", help="compare: print JSON."),
        seeds: int = typer.Option(1, "--seeds", min=1,
                                  help="compare: fly each controller on this many seeds with "
                                       "the noisy estimator and judge each difference against "
                                       "its spread (1: ideal sensors, a 1 % tie threshold)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> int:
        """Fly a scenario of the paper in closed loop (plant (4a)-(4d), sensors, onboard
        estimator, the ControllerStack) and write a realistic flight log.

        Deterministic per seed. `quadlog simulate --list` shows the scenarios;
        `quadlog simulate compare` prints Sim C's table (minimum clearance, jerk, thrust
        energy for the CBF-QP vs the APF baseline).
        """
        from quadlog.sim.scenario import list_scenarios

        if list_:
            from quadlog.sim.scenario import load_scenario

            found = list_scenarios()
            width = max((len(n) for n in found), default=0) + 1
            for name, path in found.items():
                try:
                    desc = load_scenario(path).description
                except Exception as err:  # noqa: BLE001 - a broken user file is listed as such
                    desc = f"(invalid: {err})"
                typer.echo(f"{name:<{width}} {desc}  [{path}]")
            return EXIT_OK
        if scenario is None:
            raise UsageError("missing SCENARIO (a name from `quadlog simulate --list`, a path "
                             "to a .toml file, or 'compare')")
        if fmt is not None and fmt not in FORMATS:
            raise UsageError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
        if images not in IMAGES:
            raise UsageError(f"--images {images!r}: choose one of {', '.join(IMAGES)}")
        if estimator is not None and estimator not in ESTIMATORS:
            raise UsageError(f"--estimator {estimator!r}: choose one of {', '.join(ESTIMATORS)}")
        if duration is not None and not duration > 0:
            raise UsageError(f"--duration must be > 0 s, got {duration}")
        from quadlog.config_overlay import check_base

        check_base(config_base)
        if scenario == "compare":
            return _compare(duration, seed, estimator, config, json_out, quiet, seeds)
        if out is None:
            raise UsageError("missing --out FILE")
        fmt = format_for(out, fmt)
        sc = _load(scenario, config, config_base)
        dur = sc.duration_s if duration is None else duration
        if sc.field_flight.enabled:
            return _field(sc, out, fmt, images, seed, duration, force)
        from quadlog.sim.runner import simulate_to_log

        with _Progress(quiet, dur, f"simulating {sc.name}") as prog:
            res, stats = simulate_to_log(sc, out, fmt=fmt, images=images, seed=seed,
                                         duration_s=duration, estimator=estimator,
                                         overwrite=force, progress=prog.update,
                                         jpeg_quality=jpeg_quality)
        c = res.counts
        typer.echo(f"{out}: {dur:g} s of {sc.name} (seed {res.seed}, {res.estimator}, "
                   f"{fmt}, images {images}): {c['commands']} commands, {c['imu']} IMU, "
                   f"{c['frames']} frames, {c['tag_poses']} tag poses; min |s_z| - gamma = "
                   f"{float(res.clearance_true_m.min()):+.3f} m (truth)"
                   + (f"; motor limits on: {c['saturated']} commands outside the mixer's "
                      "authority" if sc.config.vehicle.motor_limits else ""))
        return EXIT_OK

    _ = simulate_cmd


#: the log formats an output extension names
EXTENSIONS = {".bag": "bag", ".mcap": "mcap"}


def format_for(out: Path, fmt: str | None) -> str:
    """The format to write ``out`` in: ``--format`` when given, else the extension's (.bag,
    .mcap), else mcap. A --format that contradicts the extension is a UsageError (exit 2):
    ``--out y.bag`` used to get MCAP bytes."""
    ext = EXTENSIONS.get(out.suffix.lower())
    if fmt is None:
        return ext or "mcap"
    if ext is not None and ext != fmt:
        raise UsageError(f"--out {out} names a {ext} file but --format is {fmt}: change one")
    return fmt


def _field(sc, out: Path, fmt: str, images: str, seed: int | None,  # noqa: ANN001
           duration: float | None, force: bool) -> int:
    """A hardware-like flight ([field_flight] enabled, quadlog.sim.field): the log in a
    mavros + vrpn layout and the config a replay takes beside it."""
    from quadlog.sim.field import simulate_field_to_log

    res, cfg_path = simulate_field_to_log(sc, out, fmt=fmt, seed=seed, duration_s=duration,
                                          overwrite=force, images=images != "none")
    modes = ", ".join(f"{m} {t:.2f} s" for m, t in res.modes)
    typer.echo(f"{out}: {res.end_s:.2f} s of {sc.name} (hardware-like, {fmt}): {modes}; "
               f"lift-off {res.lift_off_s:.2f} s, touchdown "
               + (f"{res.touchdown_s:.2f} s" if res.touchdown_s is not None else "none")
               + f"; {res.counts['commands']} commands; replay config {cfg_path}")
    return EXIT_OK


def _load(scenario: str, config: Path | None,  # noqa: ANN202 - Scenario, lazily imported
          config_base: str = "flown"):
    import dataclasses

    from quadlog.config import Config, read_toml
    from quadlog.sim.scenario import get_scenario

    sc = get_scenario(scenario)
    if config_base == "defaults":  # the scenario's config tables are not used
        sc = dataclasses.replace(sc, config_overrides={}, config=Config())
    if config is not None:
        # merged into the scenario's own [config] overrides (the file wins), so that later
        # scenario overrides (compare's CBF/APF switch) keep it
        sc = sc.with_overrides({"config": read_toml(config)}, source=str(config))
    return sc


def _compare(duration: float | None, seed: int | None, estimator: str | None,
             config: Path | None, json_out: bool, quiet: bool, seeds: int = 1) -> int:
    from quadlog.sim.compare import SETTLE_S, compare_sim_c

    sc = _load("sim_c", config)
    dur = sc.duration_s if duration is None else duration
    with _Progress(quiet or json_out or seeds > 1, 2 * dur, "Sim C: CBF vs APF") as prog:
        def cb(name: str, t: float) -> None:
            prog.update(t + (0.0 if name.startswith("CBF") else dur))

        cmp_ = compare_sim_c(sc, seed=seed, duration_s=duration,
                             estimator=estimator or "noisy_truth", progress=cb,
                             ideal=seeds == 1, seeds=seeds)
    if json_out:
        typer.echo(json.dumps(cmp_.to_dict(), indent=2))
        return EXIT_OK
    from rich.markup import escape

    from quadlog._console import add_column, console, table

    t = table(f"Simulation C ({escape(str(cmp_.scenario))}, {cmp_.duration_s:g} s, "
                    f"seed {cmp_.seed}, "
                    f"{'ideal sensors' if cmp_.ideal else 'noisy sensors'}; jerk after "
                    f"{SETTLE_S:g} s unless 'all')")
    add_column(t, "controller")
    for col in ("min clearance [m]", "RMS jerk [m/s^3]", "max jerk [m/s^3]",
                "RMS jerk, all [m/s^3]", "int f^2 dt [N^2 s]", "mean f [N]", "CBF active"):
        add_column(t, escape(col), justify="right")
    for r in (cmp_.cbf, cmp_.apf):
        t.add_row(r.name, f"{r.min_clearance_m:+.3f}", f"{r.jerk_rms_m_s3:.3f}",
                  f"{r.jerk_max_m_s3:.2f}", f"{r.jerk_rms_all_m_s3:.2f}",
                  f"{r.thrust_energy_N2s:.2f}",
                  f"{r.thrust_mean_N:.3f}", f"{100 * r.cbf_active_fraction:.0f} %")
    con = console()  # piped: 200 columns, as every table
    con.print(t)
    for line in cmp_.findings():
        con.print(escape(f"paper's claim: {line}"))
    return EXIT_OK


class _Progress:
    """A rich progress bar over simulated seconds (silent when quiet)."""

    def __init__(self, quiet: bool, total_s: float, label: str) -> None:
        self.quiet = quiet
        self.total = total_s
        self.label = label
        self._p: Progress | None = None
        self._task: TaskID | None = None

    def __enter__(self) -> _Progress:
        if not self.quiet:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self._p = Progress(TextColumn("{task.description}"), BarColumn(),
                               TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
                               TimeRemainingColumn(), transient=True)
            self._p.start()
            self._task = self._p.add_task(self.label, total=self.total)
        return self

    def update(self, t_s: float) -> None:
        if self._p is not None and self._task is not None:  # set together
            self._p.update(self._task, completed=min(t_s, self.total))

    def __exit__(self, *exc: object) -> None:
        if self._p is not None:
            self._p.stop()
