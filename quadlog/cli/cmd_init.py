"""`quadlog init LOG [-o quadlog.toml]`: a starter config for a log recorded in your layout."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from quadlog.cli.options import ProfileOpt, RecoverOpt, TopicOpt, load_with_flags
from quadlog.errors import EXIT_OK, UsageError

#: words in a topic's name that make it a likelier vehicle pose, best first (motion capture and
#: simulator ground truth before odometry; a SLAM or VIO estimate matches none and comes last)
VEHICLE_WORDS = ("groundtruth", "ground_truth", "vrpn", "mocap", "vicon", "optitrack", "odom")


def rank_candidates(role: str, cands: list[str]) -> list[str]:
    """``cands`` best first for ``role``: a vehicle pose by VEHICLE_WORDS (a target-like name,
    pad or platform, last), a target pose target-like names first; ties alphabetically."""
    from quadlog.bagio.profiles import is_target_name

    def key(name: str) -> tuple[int, int, str]:
        low = name.lower().replace("-", "_")
        word = next((i for i, w in enumerate(VEHICLE_WORDS) if w in low), len(VEHICLE_WORDS))
        target = is_target_name(name)
        if role == "mocap_target":
            return (0 if target else 1, word, name)
        if role == "mocap_vehicle":
            return (1 if target else 0, word, name)
        return (0, 0, name)
    return sorted(cands, key=key)


def starter_toml(lg: object) -> str:
    """The [topics] section for an open Log: every role with the topic it resolved to and why,
    commented; roles without a topic listed with the log's candidates of a matching type."""
    from quadlog.bagio.profiles import ROLE_TYPES, topics_of_types
    from quadlog.cli.options import TOPIC_ROLES
    from quadlog.config import _toml_value

    log: Any = lg  # a quadlog.bagio.reader.Log, typed loosely as in cmd_info
    types = {t: i.msgtype for t, i in log.topics.items()}
    why = getattr(log, "role_why", {})
    lines = [
        f"# quadlog starter config for {log.path}",
        "# written by `quadlog init`: the roles were guessed from the topics' names and message",
        "# types. CHECK EVERY LINE, then: quadlog info LOG -c THIS_FILE",
        "",
        "[topics]",
        f"profile = {_toml_value(log.profile.name)}"
        f"  # detected from the topic names; frames {log.frames}",
    ]
    for role in TOPIC_ROLES:
        accepted = " or ".join(ROLE_TYPES[role])
        topic = log.roles.get(role)
        if topic is not None:
            lines.append(f"{role} = {_toml_value(topic)}  # {why.get(role, 'guessed')}; "
                         f"{types[topic]}")
            continue
        cands = rank_candidates(role, topics_of_types(types, ROLE_TYPES[role]))
        if cands:
            lines.append(f"# {role} = {_toml_value(cands[0])}  # not guessed; candidates of "
                         f"type {accepted}, likeliest first: {', '.join(cands)}")
        else:
            lines.append(f"# {role} = \"\"  # no topic of type {accepted} in this log")
    if "mocap_target" not in log.roles:
        enu = log.frames != "ned_frd"
        lines += [
            "",
            "[replay]",
            "# the log has no target pose (mocap_target): a mocap replay needs the landing",
            "# pad's position [m] in quadlog's world frame (NED, z down"
            + ("; this log is ENU: its (x, y, z) is (y, x, -z) here)" if enu else
               ", as this log)"),
            "# target_position = [0.0, 0.0, 0.0]",
        ]
    lines += [
        "",
        "[camera]",
        "# intrinsics used when the log has no CameraInfo (a CameraInfo in the log wins unless",
        "# you set them here, or give --camera-info FILE / info_file = \"FILE\")",
        "# fx = 600.0",
        "# fy = 600.0",
        "# cx = 319.5",
        "# cy = 239.5",
        "# width = 640",
        "# height = 480",
        "# distortion_model = \"plumb_bob\"  # or rational_polynomial, equidistant",
        "# distortion = [0.0, 0.0, 0.0, 0.0, 0.0]",
        "",
        "[vehicle]",
        "# m = 1.5  # mass [kg]; see `quadlog config show` for every key",
        "# thrust_scale_N = 0.0  # [N] of a normalised thrust of 1 (mavros, PX4 logs)",
        "",
    ]
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    @app.command("init")
    def init(
        log: Annotated[Path, typer.Argument(help="A log recorded in your layout (.mcap, .bag, "
                                                 "rosbag2 folder, .ulg).")],
        out: Annotated[Path, typer.Option(
            "--out", "-o", metavar="FILE", help="Where to write the config.")] = Path(
                "quadlog.toml"),
        topic: TopicOpt = None,
        profile: ProfileOpt = "auto",
        force: Annotated[bool, typer.Option("--force", help="Replace an existing FILE.")] =
        False,
        recover: RecoverOpt = False,
    ) -> int:
        """Write a starter config: each role with the topic guessed from the log's message
        types and names (or given by --topic), commented, for you to check."""
        from quadlog.bagio.reader import open_log

        if out.exists() and not force:
            raise UsageError(f"{out} exists already; give --force to replace it")
        cfg = load_with_flags(None, topic)
        with open_log(log, profile=profile, topics=cfg.topics, recover=recover,
                      origins=cfg.user_set("topics")) as lg:
            text = starter_toml(lg)
        out.write_text(text)
        from quadlog.config import load_config

        load_config(out)  # what was written is a valid config
        typer.echo(f"wrote {out}: check the [topics] lines, then quadlog info {log} -c {out}")
        return EXIT_OK
