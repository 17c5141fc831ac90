"""The mocap clock in the replay: the what-if reconstruction's fit and rule
(quadlog.estimation.clock_inputs.fit_mocap_clock, quadlog.estimation.mocap_clock), made on the
same streams and the same window (quadlog.replay.phases.command_window), reported in
summary.json's ``mocap_clock`` and applied to the mocap truth under the same rule, so that the
replay's figures against mocap and the what-if's agree on time (docs/INTERFACES.md,
"summary.json")."""

from __future__ import annotations

from typing import Any

from quadlog.config import Config

#: the roles the fit reads (the applied wrench, when the simulator logged it, is the what-if's
#: default actuator model, so the replay reads it too to make the same fit)
FIT_ROLES = ("command", "mocap_vehicle", "imu")
APPLIED_ROLE = "truth_applied"


def fit_roles(roles: dict[str, str] | list[str]) -> list[str]:
    """The roles to read for the fit: none unless the log has commands (the IMU's prediction
    needs the thrust), mocap of the vehicle and an IMU."""
    if not all(r in roles for r in FIT_ROLES):
        return []
    return [*FIT_ROLES, *([APPLIED_ROLE] if APPLIED_ROLE in roles else [])]


def not_fitted(why: str) -> dict[str, Any]:
    """summary.json's ``mocap_clock`` when no fit was made (``why``: the reason)."""
    return {"fit_s": None, "sigma_s": None, "removed_s": 0.0, "rule": f"not fitted ({why})"}


def _mixer(cfg: Config) -> Any:
    """The config's quad-X mixer model on a series of commands (the what-if's)."""
    from quadlog.sim.plant import QuadXMixer

    return QuadXMixer(cfg.vehicle).saturate_all


def replay_clock(log: Any, reads: Any, roles: dict[str, str] | list[str], cfg: Config,
                 win: Any, which: str) -> tuple[dict[str, Any], float]:
    """(summary.json's ``mocap_clock``, the offset to remove from the mocap stamps [s], 0 for
    none) for a replay. ``reads``: the replay's streams (``read(role, stamps)``); ``win``: the
    analysis window (quadlog.replay.phases.flight_window), whose commands bound the fit's span
    as they bound the what-if's reconstruction."""
    from quadlog.estimation.clock_inputs import APPLIED, NO_ACCELEROMETER, fit_mocap_clock
    from quadlog.replay.phases import command_window

    if "mocap_vehicle" not in roles:
        return not_fitted("no mocap of the vehicle"), 0.0
    if "imu" not in roles:
        return not_fitted("no IMU"), 0.0
    if "command" not in roles:
        return not_fitted("no commands: the IMU's prediction needs the thrust"), 0.0
    streams = {r: reads.read(r, stamps=which) for r in FIT_ROLES}
    if APPLIED_ROLE in roles:
        applied = reads.read(APPLIED_ROLE, stamps=which)
        if applied is not None and len(applied.stamp_ns):
            streams[APPLIED] = applied
    t0, t1 = command_window(log, win, streams["command"])
    path = str(getattr(log, "path", "") or "") or None
    fit = fit_mocap_clock(streams, cfg, t0_s=t0, t1_s=t1, mixer=_mixer(cfg), path=path)
    if not fit.measured:
        return not_fitted("no accelerometer" if fit.why == NO_ACCELEROMETER else fit.why), 0.0
    return ({"fit_s": fit.offset_s, "sigma_s": fit.sigma_s, "removed_s": fit.removed_s,
             "rule": f"{'removed' if fit.applied else 'not removed'}: {fit.why}"},
            fit.removed_s)
