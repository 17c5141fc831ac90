"""`quadlog batch`, `quadlog regress` and `quadlog baseline update` (docs/batch.md)."""
# ruff: noqa: B008  (typer declares options as call defaults)

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from quadlog.cli.options import CameraInfoOpt, FromOpt, JsonOpt, ToOpt, TopicOpt, WholeLogOpt
from quadlog.errors import EXIT_OK

# the Dask cluster's trust options, the same on batch and regress (docs/batch.md "Trust")
PipelineSchedulerOpt = Annotated[bool, typer.Option(
    "--pipeline-scheduler",
    help="Use the Dask scheduler the pipeline file names (never without this flag).")]
TlsCaOpt = Annotated[Path | None, typer.Option("--tls-ca-file",
                                               help="Dask TLS: CA certificate file.")]
TlsCertOpt = Annotated[Path | None, typer.Option("--tls-cert",
                                                 help="Dask TLS: this client's certificate.")]
TlsKeyOpt = Annotated[Path | None, typer.Option("--tls-key",
                                                help="Dask TLS: this client's private key.")]

_SOURCES_HELP = "State source(s): auto, vision, detections, logged, mocap (repeatable)."


def _is_pipeline(p: str) -> bool:
    return p.endswith(".toml")


def register(app: typer.Typer) -> None:
    @app.command("batch")
    def batch(
        inputs: list[str] = typer.Argument(..., metavar="PIPELINE.toml | LOG...",
                                           help="A pipeline file, or logs (globs allowed)."),
        config: Path | None = typer.Option(None, "--config", "-c",
                                           help="Config TOML of the keys that change, on "
                                                "each log's flown config (ad hoc logs "
                                                "only; a pipeline names its config)."),
        config_base: str | None = typer.Option(None, "--config-base", metavar="BASE",
                                               help="flown (default: each log's flown "
                                                    "config) or defaults."),
        out: Path | None = typer.Option(None, "--out", "-o",
                                        help="Output folder (default: the pipeline's "
                                             "outputs.dir, or reports/batch)."),
        workers: int | None = typer.Option(None, "--workers", "-w", min=0, metavar="N",
                                           help="Local worker processes (0: one per core)."),
        scheduler: str | None = typer.Option(None, "--scheduler",
                                             help="Run on an existing Dask cluster, "
                                                  "e.g. tcp://host:8786."),
        force: bool = typer.Option(False, "--force", help="Rerun even up-to-date runs."),
        state_source: list[str] | None = typer.Option(None, "--state-source", "-s",
                                                      help=_SOURCES_HELP),
        variant: list[str] | None = typer.Option(None, "--variant",
                                                 help="Only these pipeline variants."),
        profile: str | None = typer.Option(None, "--profile", help="Topic profile."),
        rate: float | None = typer.Option(None, "--rate", min=0.0,
                                          help="Fixed replay rate [Hz] for logs without "
                                               "commands."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
        pipeline_scheduler: PipelineSchedulerOpt = False,
        tls_ca_file: TlsCaOpt = None,
        tls_cert: TlsCertOpt = None,
        tls_key: TlsKeyOpt = None,
        topic: TopicOpt = None,
        camera_info: CameraInfoOpt = None,
        as_json: JsonOpt = False,
        from_: FromOpt = None,
        to: ToOpt = None,
        whole_log: WholeLogOpt = False,
    ) -> int:
        """Replay many logs x config variants in parallel and write index.html/json/csv.

        Exit 0 when every run succeeded, 2 when some failed (they are in the index with their
        reason; the others still ran), 1 when every run completed but some verdict contradicts
        an expected outcome of the pipeline (expect = {...}; docs/batch.md).
        """
        from quadlog.batch import run_batch
        from quadlog.errors import QuadlogError

        pipe = _with_flags(_pipeline_from(inputs, config, out, state_source, profile, rate),
                           topic, camera_info, config_base)
        if from_ is not None or to is not None or whole_log:
            from dataclasses import replace

            pipe = replace(pipe, window=(from_, to, whole_log))
        res = run_batch(pipe, force=force, workers=workers, scheduler=scheduler,
                        progress=not quiet and not as_json, variants=variant or None,
                        security=_security(tls_ca_file, tls_cert, tls_key),
                        pipeline_scheduler=pipeline_scheduler)
        if as_json:
            import json

            typer.echo(json.dumps({
                "runs": len(res.results), "failed": res.n_failed, "up_to_date": res.n_cached,
                "elapsed_s": res.elapsed_s, "index": {k: str(v) for k, v in
                                                      res.index_paths.items()},
                "failures": [{"task": r.task_id, "reason": str(r.reason)}
                             for r in res.results if r.status != "ok"]}))
        else:
            _print_batch(res)
        if res.n_failed:
            first = next(r for r in res.results if r.status != "ok")
            raise QuadlogError(f"{res.n_failed} of {len(res.results)} runs failed or are "
                               "partial "
                               f"(see {res.index_paths['html']}); first: {first.task_id}: "
                               f"{first.reason}")
        if res.n_unexpected:
            from quadlog.errors import CheckFailed

            bad = next(r for r in res.rows if str(r.get("outcome") or "").startswith("unexp"))
            raise CheckFailed(f"{res.n_unexpected} runs contradict their expected outcomes "
                              f"(see {res.index_paths['html']}); first: {bad['log']} "
                              f"{bad['variant']}: {bad['outcome']}")
        return EXIT_OK

    @app.command("regress")
    def regress(
        inputs: list[str] = typer.Argument(..., metavar="BASELINE_DIR CANDIDATE_DIR | "
                                                        "PIPELINE.toml | RESULTS_DIR",
                                           help="Two results folders, or a pipeline to replay "
                                                "now (with --baseline; a pipeline of what-if "
                                                "variants needs none), or one results folder "
                                                "of what-if runs (each gated against its own "
                                                "baseline re-flight)."),
        baseline: Path | None = typer.Option(None, "--baseline", "-b",
                                             help="Baseline folder (with a PIPELINE.toml)."),
        tolerances: Path | None = typer.Option(None, "--tolerances", "-t",
                                               help="Tolerance TOML (default: the pipeline's "
                                                    "[regress] tolerances)."),
        baseline_variant: str | None = typer.Option(
            None, "--baseline-variant",
            help="Compare every candidate variant with this baseline variant."),
        junit: Path | None = typer.Option(None, "--junit", help="Write JUnit XML here."),
        show_all: bool = typer.Option(False, "--all", help="List unchanged metrics too."),
        out: Path | None = typer.Option(None, "--out", "-o", help="Candidate output folder "
                                                                  "(pipeline mode)."),
        workers: int | None = typer.Option(None, "--workers", "-w", min=0, metavar="N",
                                           help="Local worker processes (pipeline mode; 0: "
                                                "one per core)."),
        scheduler: str | None = typer.Option(None, "--scheduler",
                                             help="Run on an existing Dask cluster, "
                                                  "e.g. tcp://host:8786 (pipeline mode)."),
        force: bool = typer.Option(False, "--force", help="Rerun even up-to-date runs."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
        allow_unmatched: bool = typer.Option(
            False, "--allow-unmatched", help="A run without a matching row on the other side "
                                             "is n/a instead of a failure."),
        pipeline_scheduler: PipelineSchedulerOpt = False,
        tls_ca_file: TlsCaOpt = None,
        tls_cert: TlsCertOpt = None,
        tls_key: TlsKeyOpt = None,
        as_json: JsonOpt = False,
    ) -> int:
        """Compare a candidate against a baseline: exit 0 pass, 1 regression, 2 bad input."""
        from quadlog.batch import load_pipeline, run_batch
        from quadlog.batch.regress import (
            compare,
            failure_message,
            load_results,
            load_tolerances,
            print_table,
            write_junit,
        )
        from quadlog.errors import CheckFailed, UsageError

        pipe = None
        base_dir: Path | None
        if len(inputs) == 1 and _is_pipeline(inputs[0]):
            pipe = load_pipeline(inputs[0])
            base_dir = baseline or pipe.baseline
            # what-if variants are gated inside their own run (the baseline re-flight)
            only_whatif = all(v.mode == "whatif" for v in pipe.variants)
            if base_dir is None and not only_whatif:
                raise UsageError("regress PIPELINE.toml needs --baseline DIR (or [regress] "
                                 "baseline in the pipeline)")
            tol_path = tolerances or pipe.tolerances
            bvar = baseline_variant or pipe.baseline_variant
        elif len(inputs) == 1:
            # one results folder: its what-if runs, each against its own baseline re-flight
            base_dir = baseline
            tol_path = tolerances
            bvar = None
        elif len(inputs) == 2 and not any(_is_pipeline(i) for i in inputs):
            if baseline is not None:
                raise UsageError("give either BASELINE_DIR CANDIDATE_DIR or --baseline DIR "
                                 "PIPELINE.toml, not both")
            base_dir = Path(inputs[0])
            tol_path = tolerances
            bvar = baseline_variant
        else:
            raise UsageError("usage: quadlog regress BASELINE_DIR CANDIDATE_DIR, or "
                             "quadlog regress --baseline DIR PIPELINE.toml")
        if tol_path is None:
            from quadlog.batch.regress import default_tolerances

            tol = default_tolerances()  # documented in docs/batch.md "Default tolerances"
            typer.echo("regress: default tolerances (docs/batch.md; -t FILE for others)",
                       err=as_json)
        else:
            tol = load_tolerances(tol_path)
        # bad baseline: fail before replaying anything
        base = load_results(base_dir) if base_dir is not None else {}
        if pipe is not None:
            res = run_batch(pipe, force=force, workers=workers, scheduler=scheduler,
                            progress=not quiet, out_dir=out,
                            security=_security(tls_ca_file, tls_cert, tls_key),
                            pipeline_scheduler=pipeline_scheduler)
            _print_batch(res, stderr=as_json)  # -j: stdout holds the JSON alone
            cand = load_results(res.out_dir)
        else:
            cand = load_results(Path(inputs[-1]))
        from quadlog.batch.regress import entry_verdicts, is_whatif

        if base_dir is None and not any(is_whatif(e) for e in cand.values()):
            raise UsageError(f"{inputs[-1]} holds no what-if runs, and a replay needs a "
                             "baseline to be compared with: give BASELINE_DIR CANDIDATE_DIR "
                             "(two batch, baseline or replay folders), or --baseline DIR "
                             "PIPELINE.toml")
        comp = compare(base, cand, tol, baseline_variant=bvar, allow_unmatched=allow_unmatched)
        if as_json:
            import json

            typer.echo(json.dumps({
                "passed": comp.passed, "notes": comp.notes,
                "checks": [{"key": list(c.key) if isinstance(c.key, tuple) else c.key,
                            "metric": c.metric, "status": c.status, "baseline": c.baseline,
                            "candidate": c.candidate, "delta": c.delta, "allowed": c.allowed,
                            "direction": c.direction, "detail": c.detail}
                           for c in comp.checks if show_all or c.status != "pass"]},
                default=str))
        else:
            print_table(comp, show_all=show_all)
        if junit is not None:
            write_junit(comp, junit)
            typer.echo(f"JUnit XML: {junit}")
        from quadlog.metrics.verdicts import count_line

        n_fail = sum(1 for c in comp.checks if c.status == "fail")
        line = (f"regress: {'pass' if comp.passed else 'FAIL'}, {len(comp.checks)} checks, "
                f"{n_fail} regression{'s' if n_fail != 1 else ''}; candidate "
                f"{count_line([entry_verdicts(e) for e in cand.values()])}")
        if not as_json:
            typer.echo(line)
        if not comp.passed:
            raise CheckFailed(failure_message(comp))
        return EXIT_OK

    base_app = typer.Typer(help="Manage regression baselines (written only on purpose).",
                           no_args_is_help=True)

    @base_app.command("update")
    def update(
        results: Path = typer.Argument(..., help="A batch output folder (with index.json)."),
        baseline: Path = typer.Argument(..., help="The baseline folder to (re)write."),
        variant: list[str] | None = typer.Option(None, "--variant",
                                                 help="Only these variants."),
        allow_failed: bool = typer.Option(False, "--allow-failed",
                                          help="Write the baseline even if some runs failed."),
    ) -> int:
        """Copy the summaries of RESULTS into BASELINE with a manifest.json."""
        from quadlog.batch.regress import update_baseline

        man = update_baseline(results, baseline, variants=variant or None,
                              allow_failed=allow_failed)
        typer.echo(f"baseline {baseline}: {len(man['entries'])} runs from {results}")
        return EXIT_OK

    app.add_typer(base_app, name="baseline")


def _security(ca: Path | None, cert: Path | None, key: Path | None) -> dict | None:
    """The Dask client's TLS arguments from the flags (None: Dask's own configuration)."""
    if ca is None and cert is None and key is None:
        return None
    from quadlog.errors import UsageError

    for flag, p in (("--tls-ca-file", ca), ("--tls-cert", cert), ("--tls-key", key)):
        if p is not None and not p.is_file():
            raise UsageError(f"{flag}: no such file", path=p)
    return {"tls_ca_file": str(ca) if ca else None,
            "tls_client_cert": str(cert) if cert else None,
            "tls_client_key": str(key) if key else None}
def _with_flags(pipe, topic: list[str] | None, camera_info: Path | None,
                config_base: str | None = None):
    """The pipeline with --topic / --camera-info applied last on every run's config (their
    origin is the flag, as in replay) and --config-base (when given) as its config_base."""
    from dataclasses import replace

    from quadlog.cli.options import apply_flags, parse_topics
    from quadlog.config import Config
    from quadlog.config_overlay import check_base

    changes: dict = {}
    if config_base is not None:
        changes["config_base"] = check_base(config_base)
    ov: list = []
    mapping = parse_topics(topic)
    if mapping:
        ov.append(("--topic", {"topics": mapping}))
    if camera_info is not None:
        cam = apply_flags(Config(), None, camera_info).camera.info_file  # checked, absolute
        ov.append(("--camera-info", {"camera": {"info_file": cam}}))
    if ov:
        changes["flag_overrides"] = tuple(ov)
        changes["variants"] = tuple(replace(v, config=apply_flags(v.config, topic, camera_info))
                                    for v in pipe.variants)
    return replace(pipe, **changes) if changes else pipe


def _pipeline_from(inputs: list[str], config: Path | None, out: Path | None,
                   state_source: list[str] | None, profile: str | None, rate: float | None):
    """A pipeline file (with command-line overrides) or an ad hoc pipeline over logs."""
    from dataclasses import replace

    from quadlog.batch import adhoc_pipeline, load_pipeline
    from quadlog.batch.pipeline import _state_sources
    from quadlog.errors import UsageError

    if len(inputs) == 1 and _is_pipeline(inputs[0]):
        pipe = load_pipeline(inputs[0])
        if config is not None:
            raise UsageError("--config is for ad hoc logs; a pipeline names its config")
        changes: dict = {}
        if out is not None:
            changes["out_dir"] = out
        if state_source:
            changes["state_sources"] = _state_sources(state_source, "--state-source",
                                                      "the command line")
        if profile is not None:
            changes["profile"] = profile
        if rate is not None:
            changes["rate_hz"] = rate or None
        return replace(pipe, **changes) if changes else pipe
    if any(_is_pipeline(i) for i in inputs):
        raise UsageError("give one PIPELINE.toml, or logs; not both")
    return adhoc_pipeline(inputs, config=config, out_dir=out,
                          state_sources=state_source or ("auto",), profile=profile or "auto",
                          rate_hz=rate or None)


def _print_batch(res, *, stderr: bool = False) -> None:
    """The batch's summary line and its failed runs (on stderr when stdout is JSON)."""
    from rich.markup import escape

    from quadlog._console import console

    con = console(stderr)  # piped (logs of CI jobs): one line per failure, not wrapped at 80
    from quadlog.batch.index import count_rows

    n_exp = sum(1 for r in res.rows if r.get("outcome") == "as expected")
    n_unexp = sum(1 for r in res.rows if str(r.get("outcome") or "").startswith("unexpected"))
    expl = (f"; {n_exp} as expected, {n_unexp} unexpected" if n_exp or n_unexp else "")
    con.print(f"batch: {count_rows(res.rows)}{expl} ({res.n_cached} up to date, "
              f"{res.elapsed_s:.1f} s) -> {escape(str(res.index_paths['html']))}",
              highlight=False)
    for r in res.results:
        if r.status != "ok":
            con.print(f"  [red]{escape(r.status)}[/] {escape(r.task_id)}: "
                      f"{escape(str(r.reason))}", highlight=False)
