"""Target motion and external disturbances, evaluated in plain float arithmetic (hot path).

* Target: v_t(t) = v_const + sum_k A_k cos(w_k t + phi_k) per axis; p_t is its exact integral
  and dv_t/dt its exact derivative, so eta_f = -dv_t/dt + d_f (7) is known exactly for the
  truth topics.
* d_f (world, an acceleration [m/s^2], as (4b) adds it to dv/dt) and d_tau (body FRD, [N m],
  (4d)) are harmonic sums plus the optional fan model (see :class:`quadlog.sim.scenario.Fan`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from quadlog.sim.scenario import Disturbance, Fan, Target, Term

if TYPE_CHECKING:
    from quadlog.sim.dynamics import DistArrays

Vec = tuple[float, float, float]


def _terms(terms: Sequence[Term]) -> tuple[tuple[int, float, float, float], ...]:
    """(axis, amp, omega, cos-phase) for fast evaluation."""
    return tuple((t.index, t.amp, t.omega, t.cos_phase) for t in terms if t.amp != 0.0)


def harmonic(terms: tuple[tuple[int, float, float, float], ...], t: float) -> list[float]:
    """Sum of ``amp cos(omega t + phase)`` per axis at time t [s]."""
    out = [0.0, 0.0, 0.0]
    for ax, a, w, ph in terms:
        out[ax] += a * math.cos(w * t + ph)
    return out


# The target's kinematics on arrays (the one implementation: TargetMotion's methods call these
# in Python, the simulator's compiled loop compiles them, quadlog.sim.loop). TG (K, 4): the
# terms (axis, amplitude, omega, cos-phase); TV (8): p0 (3), v_const (3), heading fixed (1/0),
# yaw0.
def target_velocity(TG: np.ndarray, TV: np.ndarray, t: float) -> tuple[float, float, float]:
    """v_t(t) [m/s], world: the harmonic terms per axis, then v_const."""
    v = [0.0, 0.0, 0.0]
    for k in range(TG.shape[0]):
        v[int(TG[k, 0])] += TG[k, 1] * math.cos(TG[k, 2] * t + TG[k, 3])
    return v[0] + TV[3], v[1] + TV[4], v[2] + TV[5]


def target_acceleration(TG: np.ndarray, TV: np.ndarray, t: float
                        ) -> tuple[float, float, float]:
    """dv_t/dt [m/s^2], world (exact derivative of the harmonic terms)."""
    out = [0.0, 0.0, 0.0]
    for k in range(TG.shape[0]):
        a, w = TG[k, 1], TG[k, 2]
        out[int(TG[k, 0])] -= a * w * math.sin(w * t + TG[k, 3])
    return out[0], out[1], out[2]


def target_position(TG: np.ndarray, TV: np.ndarray, t: float) -> tuple[float, float, float]:
    """p_t(t) = p0 + integral of v_t [m], world."""
    out = [TV[0] + TV[3] * t, TV[1] + TV[4] * t, TV[2] + TV[5] * t]
    for k in range(TG.shape[0]):
        ax, a, w, ph = int(TG[k, 0]), TG[k, 1], TG[k, 2], TG[k, 3]
        if w == 0.0:
            out[ax] += a * math.cos(ph) * t
        else:
            out[ax] += a / w * (math.sin(w * t + ph) - math.sin(ph))
    return out[0], out[1], out[2]


def target_yaw(TG: np.ndarray, TV: np.ndarray, t: float) -> tuple[float, float]:
    """Target yaw [rad] and yaw rate [rad/s] (about world z, down): fixed, or along the
    horizontal velocity."""
    if TV[6] != 0.0:
        return TV[7], 0.0
    v = target_velocity(TG, TV, t)
    a = target_acceleration(TG, TV, t)
    sp2 = v[0] * v[0] + v[1] * v[1]
    if sp2 < 1e-12:
        return TV[7], 0.0
    return math.atan2(v[1], v[0]), (v[0] * a[1] - v[1] * a[0]) / sp2


class TargetMotion:
    """Kinematics of the target (the tag centre): position, velocity, acceleration, yaw
    (:func:`target_position` and the others on :attr:`TG`, :attr:`TV`)."""

    def __init__(self, target: Target, p0: Sequence[float]) -> None:
        self.p0 = tuple(float(x) for x in p0)
        self.v_const = target.v_const
        self.terms = _terms(target.term)
        self.heading = target.heading
        self.yaw0 = math.radians(target.yaw_deg)
        self.TG = np.array([(float(ax), a, w, ph) for ax, a, w, ph in self.terms],
                           dtype=np.float64).reshape(len(self.terms), 4)
        self.TV = np.array([*self.p0, *(float(x) for x in self.v_const),
                            1.0 if self.heading == "fixed" else 0.0, self.yaw0])

    def velocity(self, t: float) -> list[float]:
        """v_t(t) [m/s], world."""
        return [float(x) for x in target_velocity(self.TG, self.TV, t)]

    def acceleration(self, t: float) -> list[float]:
        """dv_t/dt [m/s^2], world (exact derivative of the harmonic terms)."""
        return [float(x) for x in target_acceleration(self.TG, self.TV, t)]

    def position(self, t: float) -> list[float]:
        """p_t(t) = p0 + integral of v_t [m], world."""
        return [float(x) for x in target_position(self.TG, self.TV, t)]

    def yaw(self, t: float) -> tuple[float, float]:
        """Target yaw [rad] and yaw rate [rad/s] (about world z, down)."""
        psi, dpsi = target_yaw(self.TG, self.TV, t)
        return float(psi), float(dpsi)

    def R(self, t: float) -> np.ndarray:
        """Target attitude (target body -> world): a yaw rotation about world z."""
        psi, _ = self.yaw(t)
        c, s = math.cos(psi), math.sin(psi)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class DisturbanceModel:
    """d_f(t, p) [m/s^2, world] and d_tau(t, p, R) [N m, body] of (4b), (4d)."""

    def __init__(self, dist: Disturbance, mass_kg: float, rng: np.random.Generator) -> None:
        self.force_terms = _terms(dist.force)
        self.torque_terms = _terms(dist.torque)
        self.fan: Fan = dist.fan
        self.m = float(mass_kg)
        fan = dist.fan
        n = math.sqrt(sum(x * x for x in fan.direction)) or 1.0
        self.fan_dir = tuple(x / n for x in fan.direction)
        # gusts: 3 sinusoids around gust_hz with random phases and spread frequencies
        freqs = fan.gust_hz * np.array([0.5, 1.0, 1.9]) * (1.0 + 0.2 * rng.uniform(-1, 1, 3))
        phases = rng.uniform(0.0, 2 * math.pi, 3)
        self.gust = tuple((2 * math.pi * float(f), float(p)) for f, p in zip(freqs, phases,
                                                                            strict=True))
        self.fan_on = fan.enabled and fan.speed_ref > 0.0 and fan.drag_coeff > 0.0
        self._cache_t = math.nan
        self._cache = (0.0,) * 6

    def arrays(self) -> DistArrays:
        """The compiled form of this model (quadlog.sim.dynamics: harmonic terms and fan), what
        the plant flies; :meth:`eval` gives the same values from Python."""
        from quadlog.sim import dynamics as _dyn

        rows = [(float(ax), a, w, ph) for ax, a, w, ph in self.force_terms]
        rows += [(3.0 + ax, a, w, ph) for ax, a, w, ph in self.torque_terms]
        harm = np.array(rows, dtype=np.float64).reshape(len(rows), 4)
        fan = np.zeros(_dyn.NFAN)
        f = self.fan
        if self.fan_on:
            fan[0] = 1.0
            fan[1:4] = f.position
            fan[4:10] = (f.max_gain, f.distance_ref, f.speed_ref, f.gust_rel, f.drag_coeff,
                         self.m)
            fan[10:13] = self.fan_dir
            fan[13:16] = f.r_cp
            fan[16:22] = [x for wp in self.gust for x in wp]
        z = _dyn.no_dist()
        return _dyn.DistArrays(z.kt, z.kD, z.tab, harm, fan, not self.fan_on)

    def wind_speed(self, t: float, px: float, py: float, pz: float) -> float:
        """Fan wind speed at the vehicle [m/s] (0 when the fan is off)."""
        if not self.fan_on:
            return 0.0
        f = self.fan
        dx, dy, dz = px - f.position[0], py - f.position[1], pz - f.position[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        gain = f.max_gain if d <= 0.0 else min(f.max_gain, f.distance_ref / d)
        g = 0.0
        for w, ph in self.gust:
            g += math.sin(w * t + ph)
        return f.speed_ref * gain * (1.0 + f.gust_rel * g / 3.0)

    def eval(self, t: float, px: float, py: float, pz: float,
             R: Sequence[float] | None) -> tuple[float, float, float, float, float, float]:
        """(d_f x, y, z [m/s^2, world], d_tau x, y, z [N m, body]) at time t and position p.

        R is the attitude as a row-major 9-tuple (body -> world), needed for the fan torque
        only (may be None when :attr:`time_only`).
        """
        if self.time_only:
            if t == self._cache_t:
                return self._cache
            self._cache_t = t
            self._cache = self._harmonic(t)
            return self._cache
        return self._full(t, px, py, pz, R)

    @property
    def time_only(self) -> bool:
        """True when the disturbances depend on time alone (no fan): the plant then skips the
        attitude and results are cached per time (RK4's two mid-point stages share one)."""
        return not self.fan_on

    def _harmonic(self, t: float) -> tuple[float, float, float, float, float, float]:
        return self._full(t, 0.0, 0.0, 0.0, None)

    def _full(self, t: float, px: float, py: float, pz: float,
              R: Sequence[float] | None) -> tuple[float, float, float, float, float, float]:
        dfx, dfy, dfz = harmonic(self.force_terms, t)
        dtx, dty, dtz = harmonic(self.torque_terms, t)
        if self.fan_on and R is not None:
            u = self.wind_speed(t, px, py, pz)
            k = self.fan.drag_coeff * u
            Fx, Fy, Fz = k * self.fan_dir[0], k * self.fan_dir[1], k * self.fan_dir[2]
            dfx += Fx / self.m
            dfy += Fy / self.m
            dfz += Fz / self.m
            # body force R^T F, torque r_cp x F_b
            bx = R[0] * Fx + R[3] * Fy + R[6] * Fz
            by = R[1] * Fx + R[4] * Fy + R[7] * Fz
            bz = R[2] * Fx + R[5] * Fy + R[8] * Fz
            rx, ry, rz = self.fan.r_cp
            dtx += ry * bz - rz * by
            dty += rz * bx - rx * bz
            dtz += rx * by - ry * bx
        return dfx, dfy, dfz, dtx, dty, dtz
