"""`quadlog info LOG [--json] [--profile NAME] [--recover]`: what is in a log and what it allows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from quadlog.errors import EXIT_OK


def info_dict(log: object) -> dict:
    """The machine-readable summary of an open Log (after check_stamps)."""
    lg = log  # typed loosely: quadlog.bagio.reader.Log
    topics = lg.check_stamps()  # type: ignore[attr-defined]
    return {
        "schema": "quadlog.info/1",
        "path": str(lg.path),  # type: ignore[attr-defined]
        "format": lg.format,  # type: ignore[attr-defined]
        "size_bytes": lg.size_bytes,  # type: ignore[attr-defined]
        "profile": lg.profile.name,  # type: ignore[attr-defined]
        "frames": lg.frames,  # type: ignore[attr-defined]
        "start_ns": lg.start_ns,  # type: ignore[attr-defined]
        "end_ns": lg.end_ns,  # type: ignore[attr-defined]
        "duration_s": lg.duration_s,  # type: ignore[attr-defined]
        "message_count": sum(t.count or 0 for t in topics.values()),
        "topics": [t.to_dict() for t in topics.values()],
        "roles": dict(lg.roles),  # type: ignore[attr-defined]
        "allows": lg.capabilities(),  # type: ignore[attr-defined]
        "notes": list(lg.notes),  # type: ignore[attr-defined]
        "warnings": list(lg.warnings),  # type: ignore[attr-defined]
    }


def register(app: typer.Typer) -> None:
    @app.command("info")
    def info(
        log: Annotated[list[Path], typer.Argument(
            help="Log: .mcap, ROS1 .bag, rosbag2 folder or .db3; several files are read as one"
                 " (split bag).")],
        as_json: bool = typer.Option(False, "--json", help="Print JSON for machines."),
        profile: str = typer.Option("auto", "--profile",
                                    help="Topic profile: auto, default, mavros, px4."),
        recover: bool = typer.Option(False, "--recover",
                                     help="On a damaged file, show what precedes the damage."),
    ) -> int:
        """Format, duration, topics (type, count, rate, stamp problems, role) and what the log
        allows. Exit 2 when the log cannot be read."""
        from quadlog.bagio.reader import open_log

        with open_log(log if len(log) > 1 else log[0], profile=profile, recover=recover) as lg:
            d = info_dict(lg)
        if as_json:
            typer.echo(json.dumps(d, indent=2))
            return EXIT_OK
        _print_rich(d)
        return EXIT_OK


def _print_rich(d: dict) -> None:
    import sys

    from rich.console import Console
    from rich.markup import escape as e
    from rich.table import Table

    # every string from the log or the file system is escaped: a topic named "/x[/y]" crashed
    # the CLI (MarkupError), a file named "[red]c.mcap" was shown as "c.mcap"
    # piped output (files, grep) gets a wide table rather than rich's 80-column default
    con = Console(highlight=False, width=None if sys.stdout.isatty() else 160)
    con.print(f"[bold]{e(str(d['path']))}[/bold]")
    con.print(f"format {e(str(d['format']))}, {d['size_bytes'] / 1e6:.3g} MB, duration "
              f"{d['duration_s']:.3f} s, {d['message_count']} messages, profile "
              f"{e(str(d['profile']))} ({e(str(d['frames']))})")
    tab = Table(show_lines=False)
    for col, just in (("topic", "left"), ("type", "left"), ("count", "right"),
                      ("rate Hz", "right"), ("stamps", "left"), ("role", "left")):
        # fold, never truncate: a topic name cut with an ellipsis is useless for [topics]
        tab.add_column(col, justify=just, overflow="fold")  # type: ignore[arg-type]
    for t in d["topics"]:
        st = t["stamps"]
        stamps = "-" if st is None else _stamp_text(st)
        role = t["role"] or ""
        if not t["decodable"]:
            role = f"[red]skipped: {e(str(t['skip_reason']))}[/red]"
        else:
            role = e(role)
        rate = f"{t['rate_hz']:.1f}" if t["rate_hz"] else "-"
        tab.add_row(e(str(t["name"])), e(str(t["type"])), str(t["count"]), rate, e(stamps),
                    role)
    con.print(tab)
    for line in d["allows"]:
        con.print(f"- {e(str(line))}")
    for line in d["notes"]:
        con.print(f"[dim]note: {e(str(line))}[/dim]")
    for line in d["warnings"]:
        con.print(f"[yellow]warning: {e(str(line))}[/yellow]")


def _stamp_text(st: dict) -> str:
    parts = []
    for key, label in (("out_of_order", "out-of-order"), ("duplicates", "dup"),
                       ("gaps", "gaps"), ("jumps", "jumps")):
        if st.get(key):
            parts.append(f"{st[key]} {label}")
    text = ", ".join(parts) if parts else "ok"
    if st.get("source") not in (None, "header"):
        text += f" ({st['source']} time)"
    return text
