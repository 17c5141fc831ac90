"""Read what :func:`quadlog.whatif.reconstruct.reconstruct` needs from a log (bagio at the edge;
the reconstruction itself imports no I/O library)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.whatif.reconstruct import APPLIED, Reconstruction, reconstruct

#: the roles a reconstruction reads (missing ones are skipped; reconstruct() says what it needs)
ROLES = ("command", "mocap_vehicle", "mocap_target", "imu", "relative_state")
#: the simulator's applied wrench (quadlog.sim.runner.APPLIED_TOPIC; WrenchStamped, FLU)
APPLIED_TOPIC = "/sim/actuator/wrench"


def read_applied(log: Any, stamps: str = "header") -> Any | None:
    """The simulator's applied wrench (/sim/actuator/wrench, written with actuator limits on) as
    a :class:`quadlog.bagio.streams.CommandStream` in paper frames (tau FRD = diag(1, -1, -1)
    tau FLU, f = force.z), or None when the log has none."""
    from quadlog.bagio.streams import CommandStream

    if APPLIED_TOPIC not in (getattr(log, "topics", None) or {}):
        return None
    rows: list[tuple[int, int, float, float, float, float]] = []
    for log_ns, msg in log.iter_messages(APPLIED_TOPIC):
        st = msg.header.stamp
        hdr = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
        w = msg.wrench
        rows.append((hdr, int(log_ns), float(w.force.z), float(w.torque.x),
                     -float(w.torque.y), -float(w.torque.z)))
    if not rows:
        return None
    a = np.array(rows, dtype=np.float64)
    hdr_ns = np.array([r[0] for r in rows], dtype=np.int64)
    log_ns_a = np.array([r[1] for r in rows], dtype=np.int64)
    stamp = hdr_ns if stamps == "header" else log_ns_a
    o = np.argsort(stamp, kind="stable")
    return CommandStream(stamp_ns=stamp[o], log_ns=log_ns_a[o], header_ns=hdr_ns[o],
                         topic=APPLIED_TOPIC, role=APPLIED, f=a[o, 2], tau=a[o, 3:6])


def read_streams(log: Any, stamps: str = "header") -> dict[str, Any]:
    """``{role: stream}`` for :func:`reconstruct`: :data:`ROLES` read in one pass (roles the
    log lacks are left out) plus ``"applied"`` when the log has /sim/actuator/wrench."""
    out = dict(log.read_many(ROLES, stamps=stamps, missing="skip"))
    applied = read_applied(log, stamps)
    if applied is not None:
        out[APPLIED] = applied
    return out


def log_roles(log: Any) -> list[str]:
    """The roles the log has (decodable), "image" standing for raw or compressed images."""
    roles = [r for r in (getattr(log, "roles", None) or {}) if log.has(r)]
    if "image_compressed" in roles and "image" not in roles:
        roles.append("image")
    return roles


def reconstruct_log(log_path: str | Path, config: Config | str | Path | None = None, *,
                    log: Any = None, **kwargs: Any) -> tuple[Reconstruction, Config, list[str]]:
    """Open a log, resolve its config (:func:`quadlog.replay.configs.resolve_config`: the given
    one, else the log's /sim/config, else the defaults) and reconstruct it. Returns
    (reconstruction, config, notes on where the config came from). ``kwargs`` go to
    :func:`reconstruct` (t0_s, t1_s, sg_window_s, bandwidth_hz, actuators, accel_bias)."""
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    own = log is None
    lg = open_log(log_path) if own else log
    try:
        cfg, notes = resolve_config(lg, log_path, config)
        streams = read_streams(lg, stamps=cfg.replay.stamps)
        rec = reconstruct(streams, cfg, roles=log_roles(lg), path=str(log_path), **kwargs)
    finally:
        if own:
            lg.close()
    return rec, cfg, notes
