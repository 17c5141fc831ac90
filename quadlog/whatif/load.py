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


def read_streams(log: Any, stamps: str = "header") -> dict[str, Any]:
    """``{role: stream}`` for :func:`reconstruct`: :data:`ROLES` read in one pass (roles the
    log lacks are left out), with the simulator's applied wrench (role truth_applied,
    /sim/actuator/wrench: a CommandStream in paper frames) as ``"applied"`` when the log has
    it."""
    out = dict(log.read_many((*ROLES, "truth_applied"), stamps=stamps, missing="skip"))
    applied = out.pop("truth_applied", None)
    if applied is not None and len(applied.stamp_ns):
        out[APPLIED] = applied
    return out


def pad_target(vehicle: Any, p_pad: np.ndarray) -> Any:
    """A fixed landing pad as the target's mocap stream: at ``p_pad`` [m, paper world frame]
    with the identity attitude, on the vehicle's mocap stamps (so the target's smoothing
    differentiator sees the same rate; its velocity and acceleration are then zero)."""
    from quadlog.bagio.streams import PoseStream

    n = len(vehicle.stamp_ns)
    return PoseStream(stamp_ns=np.asarray(vehicle.stamp_ns), log_ns=np.asarray(vehicle.log_ns),
                      header_ns=np.asarray(vehicle.header_ns), topic="[replay] target_position",
                      role="mocap_target", p=np.repeat(np.asarray(p_pad, float)[None], n, 0),
                      R=np.repeat(np.eye(3)[None], n, 0))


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
