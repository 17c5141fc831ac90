"""The one width rule of every table and summary quadlog prints (rich), in every command.

- Width: the terminal's when the stream is a terminal; :data:`PIPED_WIDTH` columns when it is
  piped (a file, grep, a CI log), not rich's 80 (replay and regress printed 200 columns piped,
  whatif's reconstruction and a few others 80).
- Headers and cells fold, never truncate: a column too narrow for its header ("controller.kp"
  in a what-if sweep) wraps it over lines instead of cutting it to "controller.k...". The
  full names are in the JSON (--json) either way.

Tables are built with :func:`table` and :func:`add_column` (tests/test_one_width_rule.py
checks that no other Console or Table is made for the commands' output).
"""

from __future__ import annotations

import sys
from typing import Any

#: columns of a piped table or summary
PIPED_WIDTH = 200


def console(stderr: bool = False) -> Any:
    """A rich Console for tables and summaries: the terminal's width, or PIPED_WIDTH columns
    when the stream is piped. Highlighting off (numbers keep the colours the caller gives)."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    tty = bool(getattr(stream, "isatty", lambda: False)())
    return Console(stderr=stderr, highlight=False, width=None if tty else PIPED_WIDTH)


def table(title: str | None = None, **kw: Any) -> Any:
    """A rich Table (``title`` and Table keywords) whose columns are added with
    :func:`add_column`."""
    from rich.table import Table

    return Table(title=title, **kw)


def add_column(tab: Any, header: str, justify: Any = "left", **kw: Any) -> None:
    """A column that folds its header and cells over lines instead of truncating them."""
    tab.add_column(header, justify=justify, overflow="fold", **kw)
