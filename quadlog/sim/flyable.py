"""What makes a flight "flyable": the bounds a gain set must meet with the motor model on, and
the per-flight figures they are judged on (shared by the side-by-side table
``benchmarks/flyable_table.py`` and ``tests/test_sim_flyable.py``; the gain set itself is
re-derived by ``quadlog tune`` in ``benchmarks/tune_flyable.py``).

Bounds (with ``vehicle.motor_limits`` on):

* the commanded (f, tau) is inside the quad-X mixer's attainable set
  (:meth:`quadlog.sim.plant.QuadXMixer.authority_check`) in >= 95 % of the control steps, and
  f is in [0, 4 motor_thrust_max] in every step;
* in steady state (the second half of the flight) with vision in the loop at 20 Hz, the
  RMS of the roll/pitch torque ||(tau_x, tau_y)|| is <= 20 % of the roll/pitch authority at
  hover (:meth:`QuadXMixer.torque_authority` about a body axis: 2.60 N m with the defaults), and
  the RMS of ||e_R|| is <= 0.05 rad.

Pure numpy (no I/O).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from quadlog.sim.plant import QuadXMixer

#: The flyable gain set ([controller] keys; the rest of [controller] keeps its defaults), chosen
#: by a grid search (re-derived by quadlog tune: benchmarks/tune_flyable.py, docs/tune.md) and
#: flown by every ``*_flyable`` scenario (which also
#: switch on vehicle.motor_limits and motor_lag). Why each differs from Table I:
#: docs/equations.md "A flyable gain set".
FLYABLE_GAINS: dict[str, float] = {
    "alpha": 3.0, "b1": 3.0, "b2": 2.0, "kp": 0.75, "kv": 0.4,
    "kx1": 2.0, "kx2": 2.0, "kx3": 1.0, "kr1": 8.0, "kr2": 1.5, "kr3": 0.5, "beta": 0.3,
}
#: the flyable scenarios and their qualitative result: True = must stay out of gamma
FLYABLE_SCENARIOS: dict[str, bool] = {
    "sim_a_flyable": False, "sim_b_flyable": True, "sim_c_flyable": True,
    "sim_c_apf_flyable": True, "exp_stationary_flyable": True, "exp_line_flyable": True,
    "exp_figure8_flyable": True, "landing_flyable": True, "landing_cbf_off_flyable": False,
}

#: fraction of control steps whose command must be inside the mixer's authority
MIN_INSIDE_AUTHORITY = 0.95
#: steady-state roll/pitch torque RMS, as a fraction of the roll/pitch authority at hover
MAX_TAU_RMS_FRACTION = 0.20
#: steady-state attitude error RMS [rad]
MAX_E_R_RMS_RAD = 0.05
#: settling band on the true relative position [m] (the replay's default settle_band_m)
SETTLE_BAND_M = 0.1


@dataclass(frozen=True)
class FlightFigures:
    """Per-flight figures (see the module docstring for the steady-state window)."""

    scenario: str
    estimator: str
    duration_s: float
    tau_peak_Nm: float          #: max ||tau|| of the commands [N m]
    tau_rms_Nm: float           #: RMS ||tau|| of the commands, whole flight [N m]
    tau_rp_rms_ss_Nm: float     #: RMS ||(tau_x, tau_y)||, steady state [N m]
    e_R_rms_ss_rad: float       #: RMS ||e_R||, steady state [rad]
    outside_fraction: float     #: commands outside the mixer's authority (saturated) [-]
    f_in_range_fraction: float  #: commands with f in [0, 4 T_max] [-]
    min_clearance_m: float      #: min |s_z| - gamma on the truth [m]
    settling_time_s: float      #: see :func:`settling_time` (nan: never settled)
    e_p_rms_ss_m: float         #: RMS ||s_true - s_ref||, steady state [m] (s_ref: as settling)
    rp_authority_Nm: float      #: roll/pitch authority at hover of this vehicle [N m]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def failures(self, vision: bool) -> list[str]:
        """The bounds this flight misses (empty: flyable). ``vision``: judge the chatter
        bounds too (they are stated for vision-in-the-loop flights)."""
        out = []
        if 1.0 - self.outside_fraction < MIN_INSIDE_AUTHORITY:
            out.append(f"only {100 * (1 - self.outside_fraction):.1f} % of the commands inside "
                       f"the authority (< {100 * MIN_INSIDE_AUTHORITY:.0f} %)")
        if self.f_in_range_fraction < 1.0:
            out.append(f"f outside [0, f_max] in {100 * (1 - self.f_in_range_fraction):.2f} % "
                       "of the steps")
        if vision:
            lim = MAX_TAU_RMS_FRACTION * self.rp_authority_Nm
            if not self.tau_rp_rms_ss_Nm <= lim:
                out.append(f"steady-state roll/pitch torque RMS {self.tau_rp_rms_ss_Nm:.3f} N m "
                           f"> {lim:.3f} N m")
            if not self.e_R_rms_ss_rad <= MAX_E_R_RMS_RAD:
                out.append(f"steady-state e_R RMS {self.e_R_rms_ss_rad:.3f} rad > "
                           f"{MAX_E_R_RMS_RAD} rad")
        return out


def settling_time(t_s: np.ndarray, s_true: np.ndarray, s_ref: np.ndarray,
                  band_m: float = SETTLE_BAND_M) -> float:
    """First time [s] after which ||s_true - s_ref|| stays <= band_m (nan if it never does)."""
    err = np.linalg.norm(s_true - s_ref, axis=1)
    out = np.nonzero(err > band_m)[0]
    if len(out) == 0:
        return float(t_s[0])
    if out[-1] == len(err) - 1:
        return float("nan")
    return float(t_s[out[-1] + 1])


def flight_figures(res: Any, steady_from: float = 0.5) -> FlightFigures:
    """Figures of one :class:`quadlog.sim.runner.SimResult`. The steady state is the part of
    the flight after ``steady_from`` x its duration. Settling is judged on the true relative
    position against s_d, with the altitude of a CBF-on flight taken as where it rests (the
    mean s_z over the steady state: s_d asks for less than gamma there, and the CBF holds the
    vehicle above gamma)."""
    sc = res.scenario
    cfg = sc.config
    mixer = QuadXMixer(cfg.vehicle)
    auth = mixer.torque_authority(cfg.vehicle.m * cfg.vehicle.g, (1.0, 0.0, 0.0))
    t = res.t_s
    ss = t >= t[0] + steady_from * (t[-1] - t[0])
    tau_n = np.linalg.norm(res.tau, axis=1)
    rp = np.linalg.norm(res.tau[:, :2], axis=1)
    eR = np.linalg.norm(res.e_R, axis=1) if len(res.e_R) else np.full(len(t), np.nan)
    inside = np.asarray(mixer.authority_check(res.f, res.tau))
    f_max = 4.0 * cfg.vehicle.motor_thrust_max
    s_ref = np.tile(np.array(cfg.controller.s_d, dtype=float), (len(t), 1))
    if cfg.controller.cbf or cfg.controller.apf:
        s_ref[:, 2] = float(np.mean(res.s_true[ss, 2]))
    return FlightFigures(
        scenario=sc.name, estimator=res.estimator, duration_s=float(t[-1] - t[0]),
        tau_peak_Nm=float(tau_n.max()), tau_rms_Nm=float(np.sqrt(np.mean(tau_n**2))),
        tau_rp_rms_ss_Nm=float(np.sqrt(np.mean(rp[ss] ** 2))),
        e_R_rms_ss_rad=float(np.sqrt(np.mean(eR[ss] ** 2))),
        outside_fraction=float(1.0 - inside.mean()),
        f_in_range_fraction=float(np.mean((res.f >= 0.0) & (res.f <= f_max))),
        min_clearance_m=float(res.clearance_true_m.min()),
        settling_time_s=settling_time(t, res.s_true, s_ref),
        e_p_rms_ss_m=float(np.sqrt(np.mean(np.sum((res.s_true[ss] - s_ref[ss]) ** 2, axis=1)))),
        rp_authority_Nm=float(auth))
