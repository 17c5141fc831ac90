"""`quadlog check DIR`: is a results folder (one replay) or a batch folder complete?"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from quadlog.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError


def register(app: typer.Typer) -> None:
    @app.command("check")
    def check_cmd(
        folder: Annotated[Path, typer.Argument(
            help="A replay's output folder (summary.json ...), a what-if's (whatif.json ...) "
                 "or a batch's (index.json).")],
        no_hash: Annotated[bool, typer.Option(
            "--no-hash", help="Check sizes only, not the files' sha256.")] = False,
    ) -> int:
        """Say whether FOLDER holds complete results: exit 0 complete, 1 incomplete or partial
        (a run killed, a file missing or changed, a replay that stopped early), 2 not a quadlog
        results folder."""
        from quadlog.batch.check import check_batch_dir
        from quadlog.replay.outputs import OUTPUT_NAMES, STALE_PATTERNS, check_run_dir
        from quadlog.whatif.outputs import check_whatif_dir, is_whatif_dir

        d = folder
        if not d.is_dir():
            raise UsageError("is not a folder", path=d)
        if (d / "index.json").exists() or (d / "runs").is_dir():
            kind = "batch folder"
            status, why = check_batch_dir(d, hashes=not no_hash)
        elif is_whatif_dir(d):
            kind = "what-if folder"
            status, why = check_whatif_dir(d, hashes=not no_hash)
        elif any((d / n).exists() for n in OUTPUT_NAMES) or any(
                any(d.glob(p)) for p in STALE_PATTERNS):
            kind = "results folder"
            status, why = check_run_dir(d, hashes=not no_hash)
        else:
            raise UsageError("is not a quadlog results folder (no summary.json, whatif.json or "
                             "index.json)", path=d)
        typer.echo(f"{d}: {kind} {status}")
        for w in why:
            typer.echo(f"  {w}")
        return EXIT_OK if status == "complete" else EXIT_CHECK_FAILED
