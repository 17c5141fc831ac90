"""The ``quadlog`` metadata record of replay.mcap and whatif.mcap.

An MCAP metadata record (name ``quadlog``, string keys and values; Foxglove shows it under the
file's metadata) tells whoever opens the overlay without its summary what it is: the source
log, the config hash, the overall verdict and each verdict's status, and the frame convention
of every topic with its frame ids, so that nobody has to guess whether ``u_c.z`` points up:

==================  ==========================================================================
key                 value
==================  ==========================================================================
kind                ``replay`` or ``whatif``
quadlog_version     the writing quadlog's version
source_log          the replayed log's path
frames              ``ENU world / FLU body (REP-103)`` (the default) or ``NED world / FRD
                    body (the paper's frames, unconverted)``
frame_id.<role>     the frame ids used for world, body, target
poses               what the pose topics and /tf carry: in a replay the truth the verdicts use
                    (``simulator truth`` or ``mocap``, interpolated to the replay steps), in a
                    what-if the re-flown vehicles and the logged target; ``none`` when absent
poses.topics        the pose topics and the transforms of /tf (tf2_msgs/TFMessage)
config_hash         (replay) the replayed config's hash
state_source        (replay) where the replayed state came from
verdict             (replay) the overall verdict's status
verdict.<name>      (replay) each verdict's status
run.<name>.*        (whatif) per run: ``role``, ``status``, ``config_hash``, ``verdict``
                    (overall) and ``verdict.<name>``
==================  ==========================================================================
"""

from __future__ import annotations

from typing import Any

from quadlog import __version__
from quadlog.bagio.msgdefs import FRAME_IDS
from quadlog.errors import UsageError

#: the frame convention of an overlay's topics, by the ``frames`` argument of its writer
FRAME_CONVENTION = {"enu_flu": "ENU world / FLU body (REP-103)",
                    "ned_frd": "NED world / FRD body (the paper's frames, unconverted)"}

#: the metadata record's name
NAME = "quadlog"


def frames_metadata(frames: str) -> dict[str, str]:
    ids = FRAME_IDS[frames]
    return {"frames": FRAME_CONVENTION[frames],
            **{f"frame_id.{k}": ids[k] for k in ("world", "body", "target")}}


def poses_metadata(kind: str, source: str | None, frames: str = "enu_flu") -> dict[str, str]:
    """The ``poses`` keys: where the bodies' poses (PoseStamped topics and /tf) come from."""
    ids = FRAME_IDS[frames]
    w, b, t = ids["world"], ids["body"], ids["target"]
    if kind == "replay":
        what = (f"{source}, interpolated to the replay steps (position and attitude of both "
                "bodies)" if source else "none (no truth of both bodies: no pose topics, no /tf)")
        topics = (f"/quadlog/vehicle_pose, /quadlog/target_pose (PoseStamped, frame_id {w}); "
                  f"/tf: {w} -> {b}, {w} -> {t}")
    else:
        what = ("the re-flown vehicle of each run (simulated truth) and the logged target's "
                f"position (the target's orientation is not kept: {t} is drawn with the axes "
                f"of {w})")
        topics = (f"/quadlog/whatif/<run>/pose, /quadlog/whatif/target (PoseStamped, frame_id "
                  f"{w}); /tf: {w} -> <run>/{b} per run, {w} -> {t}")
    return {"poses": what, "poses.topics": topics}


def _verdicts(verdicts: dict[str, Any] | None, prefix: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for name, v in (verdicts or {}).items():
        status = v.get("status") if isinstance(v, dict) else v
        key = prefix if name == "overall" else f"{prefix}.{name}"
        out[key] = str(status)
    return out


def replay_metadata(summary: Any, frames: str = "enu_flu") -> dict[str, str]:
    """The record of a replay's replay.mcap, from its :class:`~quadlog.replay.results.Summary`."""
    log = summary.log or {}
    return {"kind": "replay", "quadlog_version": __version__,
            "source_log": str(log.get("path", "")), **frames_metadata(frames),
            **poses_metadata("replay", (summary.safety or {}).get("true_source"), frames),
            "config_hash": str(summary.config_hash), "state_source": str(summary.state_source),
            **_verdicts(summary.verdicts, "verdict")}


def whatif_metadata(res: Any, frames: str = "enu_flu") -> dict[str, str]:
    """The record of a what-if's whatif.mcap, from its :class:`~quadlog.whatif.api.WhatifResult`."""
    log = res.log or {}
    out = {"kind": "whatif", "quadlog_version": __version__,
           "source_log": str(log.get("path", "")), **frames_metadata(frames),
           **poses_metadata("whatif", None, frames)}
    for r in [res.baseline, *res.candidates]:
        p = f"run.{r.name}"
        out.update({f"{p}.role": str(r.role), f"{p}.status": str(r.status),
                    f"{p}.config_hash": str(r.config_hash)})
        out.update(_verdicts(r.verdicts, f"{p}.verdict"))
    return out


def add_metadata(writer: Any, data: dict[str, str], name: str = NAME) -> None:
    """Write an MCAP metadata record into an open MCAP :class:`~quadlog.bagio.writer.LogWriter`."""
    mcap = getattr(getattr(writer, "_backend", None), "_w", None)
    if mcap is None or not hasattr(mcap, "add_metadata"):
        raise UsageError("metadata records need an MCAP output", path=writer.path)
    mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
