"""`quadlog` entry point.

Each command lives in its own module ``quadlog/cli/cmd_<name>.py`` exposing ``register(app)``;
heavy libraries (cv2, mcap, rosbags, dask) are imported inside the command functions so that
``quadlog --help`` stays fast.

Errors: a :class:`~quadlog.errors.QuadlogError` prints one line on stderr and exits with its code;
``--debug`` (anywhere on the command line, or QUADLOG_DEBUG=1) shows the traceback instead.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
import typer.core

try:  # typer >= 0.2x vendors its own click (and does not install click)
    from typer._click import exceptions as _tcx
except ImportError:  # pragma: no cover - older typer on top of click
    from click import exceptions as _tcx  # type: ignore[no-redef]

from quadlog import __version__
from quadlog.errors import EXIT_BAD_INPUT, EXIT_OK, QuadlogError

EXIT_CODES_HELP = (
    "Exit codes: 0 ok; 1 a check failed (regression, verdict); "
    "2 unreadable input or bad usage; 3 internal error (a bug: rerun with --debug and report it)."
)
EXIT_INTERNAL = 3

app = typer.Typer(
    name="quadlog",
    help=(
        "Replay, report and regression-check vision-based safety-critical quadrotor landings "
        "(EEQ observer, saturated PBVS, CBF-QP, geometric RISE) on MCAP and ROS bags.\n\n"
        + EXIT_CODES_HELP
    ),
    epilog="Add --debug anywhere for a traceback.",  # the exit codes: once, in the help
    no_args_is_help=True,
    # shell completion: `quadlog --install-completion` (bash, zsh, fish, PowerShell), or
    # `quadlog --show-completion` to copy the script (README "Shell completion")
    add_completion=True,
    # markdown, not rich markup: help texts are full of [m], [regress], [camera] that rich
    # markup would take for style tags and drop
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

def _plain_flags() -> None:
    """Flags (``--json``, ``--quiet``) shown as flags in the help, not as ``<bool>`` options
    taking a value (typer >= 0.2x prints every parameter's type)."""
    opt = getattr(getattr(typer, "core", None), "TyperOption", None)
    orig = getattr(opt, "display_type_rich", None)
    if opt is None or orig is None or getattr(orig, "_quadlog", False):
        return

    def display_type_rich(self: Any, ctx: Any) -> str | None:
        if getattr(self, "is_flag", False) and self.metavar is None:
            return None
        return orig(self, ctx)

    display_type_rich._quadlog = True  # type: ignore[attr-defined]
    opt.display_type_rich = display_type_rich


def _wide_help_when_piped() -> None:
    """Help piped into a file or pager keeps its lines (rich's default is 80 columns)."""
    try:
        import typer.rich_utils as ru
    except ImportError:  # pragma: no cover - typer without rich
        return
    if getattr(ru, "MAX_WIDTH", 0) is None and not sys.stdout.isatty():
        ru.MAX_WIDTH = 120


#: typer's internal type names -> what the help shows ("<list[Path]>", "<float range>" leaked)
_TYPE_WORDS = {"path": "PATH", "str": "TEXT", "text": "TEXT", "float": "NUMBER",
               "float range": "NUMBER", "int": "INTEGER", "int range": "INTEGER",
               "integer": "INTEGER", "integer range": "INTEGER", "bool": "BOOL"}


def _plain_type(text: str | None) -> str | None:
    """``<list[Path]>`` -> ``PATH...``, ``<float range>`` -> ``NUMBER``; others unchanged."""
    if text is None:
        return None
    t = str(text).strip()
    dots = t.endswith("...")
    t = t[:-3] if dots else t
    if t.startswith("<") and t.endswith(">"):
        t = t[1:-1]
    many = t.startswith("list[") and t.endswith("]")
    if many:
        t = t[5:-1]
    word = _TYPE_WORDS.get(t.lower(), t.upper() if t.isidentifier() else t)
    return word + ("..." if many or dots else "")


def _plain_types() -> None:
    """Help without internal type names: option and argument types as PATH, NUMBER, TEXT;
    the usage line's arguments as LOG (not ``{log}``)."""
    core = getattr(typer, "core", None)
    for cls_name in ("TyperOption", "TyperArgument"):
        cls = getattr(core, cls_name, None)
        orig = getattr(cls, "display_type_rich", None)
        if cls is None or orig is None or getattr(orig, "_quadlog_types", False):
            continue

        def rich(self: Any, ctx: Any, _orig: Any = orig, _arg: bool = cls_name ==
                 "TyperArgument") -> str | None:
            v = _orig(self, ctx)  # an option's metavar is shown as given
            return v if not _arg and getattr(self, "metavar", None) is not None \
                else _plain_type(v)

        rich._quadlog_types = True  # type: ignore[attr-defined]
        cls.display_type_rich = rich
    arg = getattr(core, "TyperArgument", None)
    if arg is not None and hasattr(arg, "_usage_display_name") and not getattr(
            arg._usage_display_name, "_quadlog_types", False):
        def usage(self: Any) -> str:
            name = str(self.metavar) if self.metavar else str(self.display_name_raw).upper()
            name = name if self.required else f"[{name}]"
            return name + ("..." if self.nargs != 1 and not name.endswith("...") else "")

        usage._quadlog_types = True  # type: ignore[attr-defined]
        arg._usage_display_name = usage


_plain_flags()
_plain_types()

#: command modules, registered in this order (a missing module is skipped so that partial
#: checkouts still start).
COMMAND_MODULES = (
    "cmd_replay",
    "cmd_info",
    "cmd_simulate",
    "cmd_detect",
    "cmd_batch",
    "cmd_config",
    "cmd_check",
    "cmd_init",
    "cmd_whatif",
    "cmd_tune",
)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"quadlog {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", callback=_version_callback, is_eager=True,
                                 help="Print the version and exit."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
) -> None:
    """quadlog."""


def _register() -> None:
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"quadlog.cli.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"quadlog.cli.{name}":
                continue
            raise
        mod.register(app)


_register()


#: the folder that holds the quadlog package (a checkout, or site-packages)
_ROOT = Path(__file__).resolve().parents[2]


@contextlib.contextmanager
def _runtime_warnings_as_lines() -> Iterator[None]:
    """numpy's RuntimeWarnings (a division by zero, an invalid value, an overflow) raised while
    a command runs become quadlog warning lines naming the place, printed once each with a
    count when the command ends, instead of Python's two-line warning text on stderr. Those of
    the worker processes (batch, whatif, tune) come back with each task's result and are
    counted here the same way (quadlog.executor.WorkerWarning)."""
    from quadlog._warn import runtime_warnings_to

    seen: dict[tuple[str, str], int] = {}

    def count(message: str, filename: str, lineno: int, n: int) -> None:
        # the place relative to the folder holding the package (quadlog/bagio/x.py, or
        # tests/x.py in a checkout), whatever that folder is called; else the file's name
        f = Path(filename).resolve()
        place = f.relative_to(_ROOT).as_posix() if f.is_relative_to(_ROOT) else f.name
        key = (" ".join(message.split()), f"{place}:{lineno}")
        seen[key] = seen.get(key, 0) + n

    with runtime_warnings_to(count):
        try:
            yield
        finally:
            for (msg, place), k in seen.items():
                times = f", {k} times" if k > 1 else ""
                print(f"quadlog: warning: {msg} (at {place}{times})", file=sys.stderr)


def run(argv: list[str] | None = None) -> int:
    """Console-script entry: returns (and exits with) the documented exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    # pyarrow's default allocator (mimalloc) keeps the memory it freed: the replay writes and
    # reads traces.parquet a row group / a column at a time, and with it the process's peak
    # memory grew with the log's length. The system allocator returns it. Read by
    # pyarrow at its import (the commands import it lazily); a user's setting wins.
    os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")
    debug = os.environ.get("QUADLOG_DEBUG", "") not in ("", "0") or "--debug" in args
    args = [a for a in args if a != "--debug"]
    _wide_help_when_piped()
    command = typer.main.get_command(app)
    code = EXIT_OK
    try:
        with _runtime_warnings_as_lines():
            rv = command.main(args=args, prog_name="quadlog", standalone_mode=False)
        code = rv if isinstance(rv, int) else EXIT_OK
    except typer.Exit as err:
        code = err.exit_code
    except typer.Abort:
        print("quadlog: aborted", file=sys.stderr)
        code = 130
    except _tcx.ClickException as err:
        # Click's own usage and range errors in quadlog's one-line format (exit 2), naming
        # the command: "quadlog: error: replay: No such option: --nope"
        if debug:
            traceback.print_exc()
        ctx = getattr(err, "ctx", None)
        where = ""
        if ctx is not None and getattr(ctx, "info_name", None) not in (None, "quadlog"):
            where = f"{ctx.command_path.removeprefix('quadlog ')}: "
        msg = " ".join(err.format_message().split())
        print(f"quadlog: error: {where}{msg} (see quadlog {where[:-2] + ' ' if where else ''}"
              "--help)", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except QuadlogError as err:
        if debug:
            traceback.print_exc()
        print(f"quadlog: error: {err}", file=sys.stderr)
        code = err.exit_code
    except KeyboardInterrupt:
        print("quadlog: interrupted", file=sys.stderr)
        code = 130
    except OSError as err:
        # a file-system error (a missing folder, no permission, a full disk) is bad input:
        # one line naming the path, exit 2 (`init -o missing_dir/q.toml` exited 3)
        if debug:
            traceback.print_exc()
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        print(f"quadlog: error: {where}{err.strerror or err}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except Exception as err:  # noqa: BLE001 - the one place where everything is caught
        if debug:
            traceback.print_exc()
        print(f"quadlog: internal error: {type(err).__name__}: {err} "
              "(a bug; rerun with --debug and report it)", file=sys.stderr)
        code = EXIT_INTERNAL
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    run()
