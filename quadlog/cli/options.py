"""Options shared by the commands, so that every command spells them the same way.

``-c/--config``, ``-o/--out``, ``-s/--state-source``, ``-j/--json``, ``-q/--quiet``,
``--topic ROLE=TOPIC`` (repeatable), ``--camera-info FILE``, ``-w/--workers``,
``--profile``, ``--recover``: each is an ``Annotated`` type to use as a parameter's annotation,
e.g. ``config: ConfigOpt = None``. ``apply_flags`` turns ``--topic`` / ``--camera-info`` into
config overrides whose origin is the flag (``Config.origins``), so the reader can say where a
mapping came from and a flag's calibration wins over the log's CameraInfo.

Used by info, replay, detect, batch, init and whatif (docs/INTERFACES.md "CLI options").
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from quadlog.errors import UsageError
from quadlog.roles import ROLES

#: state sources of the replay (``auto`` picks per log)
STATE_SOURCES = ("auto", "vision", "detections", "logged", "mocap")
#: onboard estimators of simulate and whatif
ESTIMATORS = ("vision", "noisy_truth")
#: the roles a --topic flag (or [topics]) can map: every role (quadlog.roles, the one list)
TOPIC_ROLES = ROLES

def _complete_roles(incomplete: str) -> list[str]:
    return [f"{r}=" for r in TOPIC_ROLES if r.startswith(incomplete)]


def _complete_sources(incomplete: str) -> list[str]:
    return [s for s in STATE_SOURCES if s.startswith(incomplete)]


ConfigOpt = Annotated[Path | None, typer.Option(
    "--config", "-c", metavar="FILE",
    help="Config TOML of the keys that change, applied on the flown config (the log's "
         "/sim/config), else on the defaults (the paper's Table I; see quadlog config show).")]
ConfigBaseOpt = Annotated[str, typer.Option(
    "--config-base", metavar="BASE",
    help="What --config is applied on: flown (the config the flight ran, from the log; the "
         "defaults when it has none) or defaults.")]
#: whatif and tune: the config the flights ran, and what the candidates are applied on
BaselineConfigOpt = Annotated[Path | None, typer.Option(
    "--baseline-config", metavar="FILE",
    help="The config the flights ran (default: each log's /sim/config; a log without one "
         "needs this or --config-base defaults).")]
FlownBaseOpt = Annotated[str, typer.Option(
    "--config-base", metavar="BASE",
    help="flown (the config each flight ran: its /sim/config or --baseline-config) or "
         "defaults (an assumed baseline, said so in every output).")]
OutOpt = Annotated[Path | None, typer.Option(
    "--out", "-o", metavar="PATH", help="Output folder or file.")]
StateSourceOpt = Annotated[str, typer.Option(
    "--state-source", "-s", metavar="SOURCE", autocompletion=_complete_sources,
    help="Where s and e_v come from: auto, vision (rerun detection on the images), detections "
         "(logged tag poses + Kalman), logged (the onboard estimate), mocap (motion capture).")]
JsonOpt = Annotated[bool, typer.Option("--json", "-j", help="Print JSON for machines.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q",
                                        help="No progress bar and no summary table.")]
TopicOpt = Annotated[list[str] | None, typer.Option(
    "--topic", metavar="ROLE=TOPIC", autocompletion=_complete_roles,
    help="Map a role to a topic, e.g. --topic imu=/mavros/imu/data (repeatable; over "
         "[topics] in the config). A topic without its leading slash matches too. Roles: "
         + ", ".join(TOPIC_ROLES) + ".")]
CameraInfoOpt = Annotated[Path | None, typer.Option(
    "--camera-info", metavar="FILE",
    help="Camera calibration file (ROS camera_info YAML, Kalibr camchain, OpenCV "
         "FileStorage); wins over the log's CameraInfo and [camera].")]
ProfileOpt = Annotated[str, typer.Option(
    "--profile", metavar="NAME", help="Topic profile: auto, default, mavros, px4.")]
RecoverOpt = Annotated[bool, typer.Option(
    "--recover", help="On a damaged log, use the messages before the damage (with a warning) "
                      "instead of failing.")]
WorkersOpt = Annotated[int | None, typer.Option(
    "--workers", "-w", min=0, metavar="N", help="Worker processes (0: one per core).")]


def parse_topics(values: list[str] | None) -> dict[str, str]:
    """``["imu=/imu/data", ...]`` -> ``{"imu": "/imu/data"}``; UsageError naming a bad one."""
    out: dict[str, str] = {}
    for v in values or ():
        role, sep, topic = v.partition("=")
        role, topic = role.strip(), topic.strip()
        if not sep or not role or not topic:
            raise UsageError(f"--topic {v!r}: expected ROLE=TOPIC, e.g. imu=/imu/data")
        if role not in TOPIC_ROLES:
            import difflib

            close = difflib.get_close_matches(role, TOPIC_ROLES, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise UsageError(f"--topic {v!r}: unknown role {role!r}{hint}; roles: "
                             + ", ".join(TOPIC_ROLES))
        if role in out and out[role] != topic:
            raise UsageError(f"--topic {role} given twice ({out[role]}, {topic})")
        out[role] = topic
    return out


def apply_flags(cfg: Any, topics: list[str] | None = None, camera_info: Path | None = None,
                profile: str | None = None) -> Any:
    """``cfg`` with ``--topic``, ``--camera-info`` and ``--profile`` applied as overrides whose
    origin (``Config.origin``) is the flag."""
    mapping = parse_topics(topics)
    if mapping:
        cfg = cfg.with_overrides({"topics": mapping}, source="--topic")
    if camera_info is not None:
        if not camera_info.is_file():
            raise UsageError(f"--camera-info {camera_info}: no such file")
        cfg = cfg.with_overrides({"camera": {"info_file": str(camera_info.resolve())}},
                                 source="--camera-info")
    if profile not in (None, "", "auto"):
        cfg = cfg.with_overrides({"topics": {"profile": profile}}, source="--profile")
    return cfg


def load_with_flags(config: Path | None, topics: list[str] | None = None,
                    camera_info: Path | None = None, profile: str | None = None,
                    base: Any = None) -> Any:
    """``config`` overlaid on ``base`` (default: the defaults; quadlog.config_overlay.overlay),
    then :func:`apply_flags`."""
    from quadlog.config import Config
    from quadlog.config_overlay import overlay

    return apply_flags(overlay(base if base is not None else Config(), config), topics,
                       camera_info, profile)


def check_choice(flag: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise UsageError(f"{flag} {value!r}: choose one of {', '.join(choices)}")
    return value


def console(stderr: bool = False) -> Any:
    """A rich Console for tables and summaries (quadlog._console: the terminal's width, or 200
    columns when piped)."""
    from quadlog._console import console as _console

    return _console(stderr)


# the analysis window (quadlog.replay.phases.flight_window): replay, whatif, batch
FromOpt = Annotated[str | None, typer.Option(
    "--from", metavar="T|EVENT",
    help="Start of the analysis window: seconds from the log start, or an event (takeoff, "
         "landing, arm, disarm, or one of the log's modes, e.g. offboard; quadlog info lists "
         "them). Default: the takeoff.")]
ToOpt = Annotated[str | None, typer.Option(
    "--to", metavar="T|EVENT",
    help="End of the analysis window (seconds from the log start, or the first such event "
         "after --from). Default: the landing.")]
WholeLogOpt = Annotated[bool, typer.Option(
    "--whole-log", help="Judge the whole log, time on the ground included (default: the "
                        "airborne window).")]
