"""`quadlog info LOG [-c FILE] [--topic ROLE=TOPIC] [-j] [--profile NAME] [--recover]`: what is
in a log, which topic plays each role and why, and what the log allows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from quadlog.cli.options import (
    ConfigBaseOpt,
    ConfigOpt,
    JsonOpt,
    ProfileOpt,
    RecoverOpt,
    TopicOpt,
    load_with_flags,
)
from quadlog.errors import EXIT_OK, data_loss

if TYPE_CHECKING:
    from rich.console import JustifyMethod

    from quadlog.bagio.reader import Log


def _phases(log: Log, cfg: object) -> dict:
    """The flight phases (quadlog.replay.phases), or why they could not be read."""
    from quadlog.replay.phases import flight_phases

    try:
        return flight_phases(log, cfg).to_dict()  # type: ignore[arg-type]
    except Exception as err:  # noqa: BLE001 - info shows what it can
        return {"source": f"the phases could not be read: {type(err).__name__}: {err}",
                "known": False, "spans": [], "events": [], "modes": [], "notes": []}


def info_dict(log: Log, target_position: bool = False, cfg: object = None) -> dict:
    """The machine-readable summary of an open Log (after check_stamps)."""
    lg = log
    topics = lg.check_stamps()
    why = lg.role_why
    return {
        "schema": "quadlog.info/1",
        "path": str(lg.path),
        "format": lg.format,
        "size_bytes": lg.size_bytes,
        "profile": lg.profile.name,
        "frames": lg.frames,
        "start_ns": lg.start_ns,
        "end_ns": lg.end_ns,
        "duration_s": lg.duration_s,
        "message_count": sum(t.count or 0 for t in topics.values()),
        "topics": [t.to_dict() for t in topics.values()],
        "roles": dict(lg.roles),
        "role_details": [{"role": r, "topic": t, "why": why.get(r, "")}
                         for r, t in lg.roles.items()],
        "state_sources": lg.state_sources(target_position),
        "allows": lg.capabilities(),
        "phases": _phases(lg, cfg),
        "notes": list(lg.notes),
        "warnings": list(lg.warnings),
        "data_loss": data_loss(lg.warnings),  # those that say data was not read
    }


def register(app: typer.Typer) -> None:
    @app.command("info")
    def info(
        log: Annotated[list[Path], typer.Argument(
            help="Log: .mcap, ROS1 .bag, rosbag2 folder, .db3 or PX4 .ulg; several files are "
                 "read as one"
                 " (split bag).")],
        config: ConfigOpt = None,
        config_base: ConfigBaseOpt = "flown",
        topic: TopicOpt = None,
        as_json: JsonOpt = False,
        profile: ProfileOpt = "auto",
        recover: RecoverOpt = False,
    ) -> int:
        """Format, duration, topics (type, count, rate, stamp problems, role), each role's
        topic and why (profile, config, flag, or guessed from the message type), what each
        replay state source needs, and what the log allows. With --config / --topic, shows the
        mapping a replay would use. Exit 2 when the log cannot be read or a mapping is wrong."""
        from quadlog.bagio.reader import open_log
        from quadlog.config_overlay import check_base

        check_base(config_base)  # the roles come from [topics], which a log never sets
        cfg = load_with_flags(config, topic)
        with open_log(log if len(log) > 1 else log[0], profile=profile, topics=cfg.topics,
                      recover=recover, origins=cfg.user_set("topics")) as lg:
            d = info_dict(lg, cfg.origin("replay", "target_position") is not None, cfg)
        if as_json:
            typer.echo(json.dumps(d, indent=2))
            return EXIT_OK
        _print_rich(d)
        return EXIT_OK


def _print_rich(d: dict) -> None:
    from rich.markup import escape
    from rich.markup import escape as e

    from quadlog._console import add_column, console, table

    # every string from the log or the file system is escaped: a topic named "/x[/y]" crashed
    # the CLI (MarkupError), a file named "[red]c.mcap" was shown as "c.mcap"
    # piped output (files, grep) gets a wide table rather than rich's 80-column default
    con = console()
    con.print(f"[bold]{e(str(d['path']))}[/bold]")
    con.print(f"format {e(str(d['format']))}, {d['size_bytes'] / 1e6:.3g} MB, duration "
              f"{d['duration_s']:.3f} s, {d['message_count']} messages, profile "
              f"{e(str(d['profile']))} ({e(str(d['frames']))})")
    tab = table(show_lines=False)
    columns: tuple[tuple[str, JustifyMethod], ...] = (
        ("topic", "left"), ("type", "left"), ("count", "right"), ("rate Hz", "right"),
        ("stamps", "left"), ("role", "left"))
    for col, just in columns:
        # fold, never truncate: a topic name cut with an ellipsis is useless for [topics]
        add_column(tab, col, justify=just)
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
    if d.get("role_details"):
        rt = table("roles", show_lines=False)
        for col in ("role", "topic", "why"):
            add_column(rt, col)
        for r in d["role_details"]:
            rt.add_row(e(str(r["role"])), e(str(r["topic"])), e(str(r["why"])))
        con.print(rt)
    for name, st in d.get("state_sources", {}).items():
        mark = "[green]ok[/green]" if st["ok"] else "[red]missing " + escape(", ".join(
            st["missing"])) + "[/red]"
        con.print(f"state source {name}: needs {escape(st['needs'])}: {mark}")
    for line in d["allows"]:
        con.print(f"- {e(str(line))}")
    _print_phases(con, d.get("phases") or {})
    for line in d["notes"]:
        con.print(f"[dim]note: {e(str(line))}[/dim]")
    for line in d["warnings"]:
        con.print(f"[yellow]warning: {e(str(line))}[/yellow]")


def _print_phases(con: object, ph: dict) -> None:
    """The flight phases: one line per span and the events, seconds from the log start."""
    from rich.markup import escape as e

    if not ph:
        return
    con.print(f"flight phases ({e(str(ph.get('source', '')))}):")  # type: ignore[attr-defined]
    if ph.get("known", True):
        for sp in ph.get("spans", []):
            con.print(f"  {sp['start_s']:9.3f} - {sp['end_s']:9.3f} s  "  # type: ignore[attr-defined]
                      f"{e(str(sp['phase']))}")
        evs = ", ".join(f"{e(str(x['name']))} {x['t_s']:.3f} s" for x in ph.get("events", []))
        con.print(f"  events: {evs or 'none'}")  # type: ignore[attr-defined]
    for n in ph.get("notes", []):
        con.print(f"  [dim]note: {e(str(n))}[/dim]")  # type: ignore[attr-defined]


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
