"""Simulation C of the paper: the CBF-QP (43) against the APF baseline on the figure eight.

The paper (Section IV-C) claims the CBF trajectory is smoother and avoids collision "at a lower
energy cost". Figures, both on the true state of the simulated flight:

* minimum clearance  min_t |s_z(t)| - gamma  [m] (negative: the collision radius was entered);
* jerk: RMS and max of ||d a / dt|| [m/s^3], a the vehicle's true acceleration (4b) after each
  control step's command, differentiated over the control period, after the first
  ``SETTLE_S`` = 2 s (the initial attitude transient is the same for both and would dominate:
  RMS over the whole run is reported too);
* thrust energy: integral of f^2 dt [N^2 s] (the paper's "energy" is unstated; f^2 is the usual
  effort measure) and the mean thrust [N].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.sim.runner import SimResult, simulate
from quadlog.sim.scenario import Scenario, get_scenario

#: scenario overrides that switch every measurement error off (the paper's simulations)
IDEAL_SENSORS: dict[str, Any] = {"sensors": {
    "noisy_truth": {"position_noise": 0.0, "velocity_noise": 0.0, "tag_position_noise": 0.0},
    "imu": {"gyro_noise": 0.0, "gyro_bias": 0.0, "accel_noise": 0.0, "accel_bias": 0.0,
            "attitude_noise": 0.0},
    "flow_noise": 0.0}}


#: jerk figures skip the first SETTLE_S seconds (common initial attitude transient) [s]
SETTLE_S = 2.0


@dataclass(frozen=True)
class CompareRow:
    """One controller's figures on Sim C."""

    name: str
    min_clearance_m: float
    jerk_rms_m_s3: float
    jerk_max_m_s3: float
    jerk_rms_all_m_s3: float
    thrust_energy_N2s: float
    thrust_mean_N: float
    cbf_active_fraction: float


def figures(name: str, r: SimResult) -> CompareRow:
    """Sim C's figures of one run (see the module docstring)."""
    dt = np.diff(r.t_s)
    jerk = np.linalg.norm(np.diff(r.accel, axis=0), axis=1) / dt
    late = r.t_s[1:] >= r.t_s[0] + SETTLE_S
    if not np.any(late):
        late = np.ones_like(jerk, dtype=bool)
    f = r.f_applied
    energy = float(np.sum(0.5 * (f[1:] ** 2 + f[:-1] ** 2) * dt))
    return CompareRow(name=name, min_clearance_m=float(np.min(r.clearance_true_m)),
                      jerk_rms_m_s3=float(np.sqrt(np.mean(jerk[late] ** 2))),
                      jerk_max_m_s3=float(np.max(jerk[late])),
                      jerk_rms_all_m_s3=float(np.sqrt(np.mean(jerk**2))),
                      thrust_energy_N2s=energy,
                      thrust_mean_N=float(np.mean(f)),
                      cbf_active_fraction=float(np.mean(r.cbf_active)))


@dataclass(frozen=True)
class Comparison:
    cbf: CompareRow
    apf: CompareRow
    scenario: str
    duration_s: float
    seed: int
    estimator: str
    ideal: bool = True

    @property
    def cbf_smoother(self) -> bool:
        return self.cbf.jerk_rms_m_s3 < self.apf.jerk_rms_m_s3

    @property
    def cbf_no_more_energy(self) -> bool:
        return self.cbf.thrust_energy_N2s <= self.apf.thrust_energy_N2s * (1 + 1e-3)

    def findings(self) -> list[str]:
        """The paper's qualitative claims checked on these runs, one line each."""
        out = []
        out.append(("holds" if self.cbf_smoother else "does NOT hold")
                   + f": CBF smoother than APF (RMS jerk after {SETTLE_S:g} s "
                   f"{self.cbf.jerk_rms_m_s3:.4g} vs {self.apf.jerk_rms_m_s3:.4g} m/s^3; peak "
                   f"{self.cbf.jerk_max_m_s3:.3g} vs {self.apf.jerk_max_m_s3:.3g})")
        out.append(("holds" if self.cbf_no_more_energy else "does NOT hold")
                   + ": CBF uses no more thrust energy (int f^2 dt "
                   f"{self.cbf.thrust_energy_N2s:.5g} vs {self.apf.thrust_energy_N2s:.5g} N^2 s)")
        both = self.cbf.min_clearance_m >= 0 and self.apf.min_clearance_m >= 0
        out.append(("holds" if both else "does NOT hold")
                   + ": both avoid the collision radius (min clearance "
                   f"{self.cbf.min_clearance_m:.3f} / {self.apf.min_clearance_m:.3f} m)")
        return out

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return {"scenario": self.scenario, "duration_s": self.duration_s, "seed": self.seed,
                "estimator": self.estimator, "ideal_sensors": self.ideal,
                "cbf": asdict(self.cbf), "apf": asdict(self.apf), "findings": self.findings()}


def compare_sim_c(scenario: Scenario | str = "sim_c", *, seed: int | None = None,
                  duration_s: float | None = None, estimator: str | None = "noisy_truth",
                  ideal: bool = True,
                  progress: Callable[[str, float], None] | None = None) -> Comparison:
    """Fly ``scenario`` (default sim_c) with the CBF-QP and again with the APF baseline
    (cfg.controller.cbf = false, apf = true; everything else identical, same seed).

    ``ideal``: perfect measurements, as in the paper's simulations (no estimate or IMU noise,
    no gyro bias); otherwise the scenario's sensor noise is kept (jerk is then dominated by
    noise, the same for both)."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if ideal:
        sc = sc.with_overrides(IDEAL_SENSORS)
    cbf_sc = sc.with_overrides({"config": {"controller": {"cbf": True, "apf": False}}})
    apf_sc = sc.with_overrides({"config": {"controller": {"cbf": False, "apf": True}}})
    seed_v = sc.seed if seed is None else int(seed)
    rows = []
    for name, s in (("CBF-QP (43)", cbf_sc), ("APF baseline", apf_sc)):
        cb = (lambda t, n=name: progress(n, t)) if progress is not None else None
        r = simulate(s, seed=seed_v, duration_s=duration_s, estimator=estimator, progress=cb)
        rows.append(figures(name, r))
    return Comparison(cbf=rows[0], apf=rows[1], scenario=sc.name,
                      duration_s=sc.duration_s if duration_s is None else float(duration_s),
                      seed=seed_v, estimator=estimator or sc.sensors.estimator, ideal=ideal)
