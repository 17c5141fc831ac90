"""`quadlog config show|check`."""

from __future__ import annotations

from pathlib import Path

import typer

from quadlog.errors import EXIT_OK


def register(app: typer.Typer) -> None:
    cfg_app = typer.Typer(help="Show or validate configuration files (TOML).",
                          no_args_is_help=True)

    @cfg_app.command("show")
    def show(
        file: Path | None = typer.Argument(None, help="Config TOML; omitted: the defaults."),
        plain: bool = typer.Option(False, "--plain", help="Without the per-key comments."),
    ) -> int:
        """Print the effective config (defaults < FILE) as TOML, each key with its doc and range."""
        from quadlog.config import load_config, to_toml

        typer.echo(to_toml(load_config(file), comments=not plain), nl=False)
        return EXIT_OK

    @cfg_app.command("check")
    def check(file: Path = typer.Argument(..., help="Config TOML to validate.")) -> int:
        """Validate FILE: exit 0 when valid, 2 with a one-line reason naming the key otherwise."""
        from quadlog.config import load_config

        load_config(file)
        typer.echo(f"{file}: ok")
        return EXIT_OK

    app.add_typer(cfg_app, name="config")
