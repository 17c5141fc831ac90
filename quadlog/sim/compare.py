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

Each claim is "holds", "does NOT hold" or "tie" (:func:`claim`): with ideal sensors the runs are
bit-identical across seeds, so there is no spread and a difference below TIE_REL (1 %) is a tie
(the energies differ by 0.003 %); with ``seeds`` > 1 and the noisy estimator each difference is
judged against its spread over the paired seeds.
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


#: with no spread to compare with (ideal sensors: runs are bit-identical across seeds), a
#: relative difference below this is a tie
TIE_REL = 0.01
#: over seeds, a mean paired difference within this many standard errors is a tie
TIE_SE = 2.0


def claim(values_cbf: list[float], values_apf: list[float], *, lower_is_better: bool = True
          ) -> dict[str, Any]:
    """Whether the CBF beats the APF on one figure, with the size of the difference.

    One run each (or paired runs without spread): "tie" when |cbf - apf| < TIE_REL of
    max(|cbf|, |apf|). Paired runs over seeds with a spread: "tie" when the mean paired
    difference is within TIE_SE standard errors of 0, or below TIE_REL (a consistent
    0.003 % is still no difference that matters). Else "holds" (the CBF is better) or
    "does NOT hold". Returns the status, mean difference cbf - apf, its relative size, the
    spread (std of the paired differences, None without) and n."""
    c = np.asarray(values_cbf, dtype=float)
    a = np.asarray(values_apf, dtype=float)
    d = c - a
    n = int(d.size)
    mean = float(np.mean(d))
    scale = max(float(np.mean(np.abs(c))), float(np.mean(np.abs(a))), 1e-300)
    rel = mean / scale
    sd = float(np.std(d, ddof=1)) if n >= 2 else 0.0
    if n >= 2 and sd > 0:
        # a difference must stand out of the spread and be of a size that matters
        tie = abs(mean) <= TIE_SE * sd / np.sqrt(n) or abs(rel) < TIE_REL
        rule = (f"mean of {n} paired seeds within {TIE_SE:g} standard errors, or below "
                f"{100 * TIE_REL:g} %")
    else:
        tie = abs(rel) < TIE_REL
        rule = f"below {100 * TIE_REL:g} % (no spread to compare with)"
    better = mean < 0 if lower_is_better else mean > 0
    status = "tie" if tie else ("holds" if better else "does NOT hold")
    return {"status": status, "difference": mean, "relative": rel,
            "spread": sd if n >= 2 else None, "n": n, "tie_rule": rule}


@dataclass(frozen=True)
class Comparison:
    cbf: CompareRow
    apf: CompareRow
    scenario: str
    duration_s: float
    seed: int
    estimator: str
    ideal: bool = True
    #: every seed's rows (the first is ``cbf`` / ``apf``)
    cbf_runs: tuple[CompareRow, ...] = ()
    apf_runs: tuple[CompareRow, ...] = ()

    def _vals(self, field: str) -> tuple[list[float], list[float]]:
        cr = self.cbf_runs or (self.cbf,)
        ar = self.apf_runs or (self.apf,)
        return [getattr(r, field) for r in cr], [getattr(r, field) for r in ar]

    def claims(self) -> dict[str, dict[str, Any]]:
        """The paper's claims, each a :func:`claim` (RMS and peak jerk, thrust energy)."""
        return {k: claim(*self._vals(f)) for k, f in (
            ("smoother_rms_jerk", "jerk_rms_m_s3"), ("smoother_peak_jerk", "jerk_max_m_s3"),
            ("lower_energy", "thrust_energy_N2s"))}

    @property
    def cbf_smoother(self) -> bool:
        return self.claims()["smoother_rms_jerk"]["status"] == "holds"

    @property
    def cbf_no_more_energy(self) -> bool:
        return self.claims()["lower_energy"]["status"] in ("holds", "tie")

    def findings(self) -> list[str]:
        """The paper's qualitative claims checked on these runs, one line each: "holds",
        "does NOT hold" or "tie", with each difference's size (relative, and against the
        spread over seeds when there is one)."""
        cl = self.claims()

        def size(c: dict[str, Any], unit: str) -> str:
            out = f"difference {c['difference']:+.3g} {unit} ({100 * c['relative']:+.2g} %"
            if c["spread"] is not None:
                out += f"; spread over {c['n']} seeds {c['spread']:.3g} {unit}"
            return out + f"; tie rule: {c['tie_rule']})"

        cr, ar = self._vals("jerk_rms_m_s3")
        cm, am = self._vals("jerk_max_m_s3")
        ce, ae = self._vals("thrust_energy_N2s")
        out = [
            f"{cl['smoother_rms_jerk']['status']}: CBF smoother than APF by RMS jerk after "
            f"{SETTLE_S:g} s ({np.mean(cr):.4g} vs {np.mean(ar):.4g} m/s^3; "
            f"{size(cl['smoother_rms_jerk'], 'm/s^3')})",
            f"{cl['smoother_peak_jerk']['status']}: CBF smoother than APF by peak jerk after "
            f"{SETTLE_S:g} s ({np.mean(cm):.3g} vs {np.mean(am):.3g} m/s^3; "
            f"{size(cl['smoother_peak_jerk'], 'm/s^3')})",
            f"{cl['lower_energy']['status']}: CBF uses less thrust energy (int f^2 dt "
            f"{np.mean(ce):.6g} vs {np.mean(ae):.6g} N^2 s; {size(cl['lower_energy'], 'N^2 s')})",
        ]
        cmin = min(r.min_clearance_m for r in (self.cbf_runs or (self.cbf,)))
        amin = min(r.min_clearance_m for r in (self.apf_runs or (self.apf,)))
        both = cmin >= 0 and amin >= 0
        out.append(("holds" if both else "does NOT hold")
                   + f": both avoid the collision radius (min clearance {cmin:.3f} / "
                   f"{amin:.3f} m)")
        return out

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return {"scenario": self.scenario, "duration_s": self.duration_s, "seed": self.seed,
                "estimator": self.estimator, "ideal_sensors": self.ideal,
                "cbf": asdict(self.cbf), "apf": asdict(self.apf),
                "seeds": len(self.cbf_runs) or 1, "claims": self.claims(),
                "findings": self.findings()}


def compare_sim_c(scenario: Scenario | str = "sim_c", *, seed: int | None = None,
                  duration_s: float | None = None, estimator: str | None = "noisy_truth",
                  ideal: bool = True, seeds: int = 1,
                  progress: Callable[[str, float], None] | None = None) -> Comparison:
    """Fly ``scenario`` (default sim_c) with the CBF-QP and again with the APF baseline
    (cfg.controller.cbf = false, apf = true; everything else identical, same seed).

    ``ideal``: perfect measurements, as in the paper's simulations (no estimate or IMU noise,
    no gyro bias); the runs are then bit-identical across seeds, so there is no spread and a
    difference below TIE_REL is a tie. ``seeds`` > 1: fly each controller on seeds seed,
    seed + 1, ... (use with ``ideal=False``: the noisy estimator gives the spread the
    differences are judged against, paired by seed)."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if ideal:
        sc = sc.with_overrides(IDEAL_SENSORS)
    cbf_sc = sc.with_overrides({"config": {"controller": {"cbf": True, "apf": False}}})
    apf_sc = sc.with_overrides({"config": {"controller": {"cbf": False, "apf": True}}})
    seed_v = sc.seed if seed is None else int(seed)
    runs: dict[str, list[CompareRow]] = {"cbf": [], "apf": []}
    for k in range(max(1, int(seeds))):
        for key, name, s in (("cbf", "CBF-QP (43)", cbf_sc), ("apf", "APF baseline", apf_sc)):
            cb = (lambda t, n=name: progress(n, t)) if progress is not None else None
            r = simulate(s, seed=seed_v + k, duration_s=duration_s, estimator=estimator,
                         progress=cb)
            runs[key].append(figures(name, r))
    return Comparison(cbf=runs["cbf"][0], apf=runs["apf"][0], scenario=sc.name,
                      duration_s=sc.duration_s if duration_s is None else float(duration_s),
                      seed=seed_v, estimator=estimator or sc.sensors.estimator, ideal=ideal,
                      cbf_runs=tuple(runs["cbf"]), apf_runs=tuple(runs["apf"]))
