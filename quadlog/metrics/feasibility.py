"""Physical feasibility of commanded wrenches, and divergence of the replayed internal states.
Pure numpy.

Feasibility. A quad-X mixer maps the four motor thrusts T (each in [0, T_max]) to the wrench
``[f, tau_x, tau_y, tau_z] = A T`` (quadlog.sim.plant.QuadXMixer builds A from [vehicle]). A
wrench (f, tau) is attainable iff ``T = A^-1 [f, tau]`` lies inside [0, T_max]^4. The authority
is coupled, not per axis: at hover (f = m g = 14.7 N, T_max = 8 N, arm 0.25 m) it is 2.6 N m
about a body x or y axis but 1.84 N m about the roll-pitch diagonal (only two motors act on it).
:func:`torque_authority` gives, for each step, the largest torque along the commanded
torque's direction at the commanded thrust, so ``||tau|| / authority`` says how far outside
(> 1) or inside (< 1) the attainable set a command is.

Divergence. An open-loop replay whose inputs differ from the onboard ones can integrate the
difference without bound: RISE's V_T (36), the differentiator (28) (whose x2, x3 give Omega_d
and dOmega_d (26)-(27)) and eta_hat (13). :func:`state_divergence` finds the first time any of
them stays beyond a physical bound for a persistence window.
"""

from __future__ import annotations

import math

import numpy as np

#: a step's command is "far" outside the attainable set beyond this authority ratio
FAR_OUTSIDE_RATIO = 2.0
#: the flight is implausible when more than this share of steps is far outside
IMPLAUSIBLE_SHARE = 0.01
#: values beyond this magnitude [N, N m] are not a flight's commands (a corrupted log)
ABSURD_MAGNITUDE = 1e6


def motor_thrusts(f_N: np.ndarray, tau_Nm: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Motor thrusts T (N, 4) [N] of the wrenches (f (N,), tau (N, 3)) under ``A`` (4, 4)."""
    w = np.column_stack([np.asarray(f_N, dtype=float).reshape(-1),
                         np.asarray(tau_Nm, dtype=float).reshape(-1, 3)])
    return w @ np.linalg.inv(np.asarray(A, dtype=float)).T


def torque_authority(f_N: np.ndarray, direction: np.ndarray, A: np.ndarray,
                     t_max: float) -> np.ndarray:
    """Largest |k| [N m] with (f, k d) attainable, per row: d (N, 3) unit torque directions.

    T(k) = A^-1 [f, 0] + k A^-1 [0, d] is affine in k; the bound is the smallest k at which a
    motor leaves [0, t_max]. A thrust f outside [0, 4 t_max] has no attainable torque (0)."""
    f = np.asarray(f_N, dtype=float).reshape(-1)
    d = np.asarray(direction, dtype=float).reshape(-1, 3)
    Ai = np.linalg.inv(np.asarray(A, dtype=float))
    T0 = np.outer(f, Ai[:, 0])                  # (N, 4)
    Td = d @ Ai[:, 1:].T                         # (N, 4): dT/dk
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(Td > 0, (t_max - T0) / Td, np.inf)
        dn = np.where(Td < 0, (0.0 - T0) / Td, np.inf)
    k = np.minimum(up, dn).min(axis=1)
    ok = (f >= 0) & (f <= 4 * t_max)
    return np.where(ok, np.maximum(k, 0.0), 0.0)


def hover_authority(m: float, g: float, A: np.ndarray, t_max: float) -> dict[str, float]:
    """Torque authority [N m] at hover thrust m g about body x, y, z and the x-y diagonal."""
    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1 / math.sqrt(2), 1 / math.sqrt(2),
                                                               0]])
    k = torque_authority(np.full(4, m * g), dirs, A, t_max)
    return {"x": float(k[0]), "y": float(k[1]), "z": float(k[2]), "xy_diagonal": float(k[3])}


def wrench_feasibility(t_s: np.ndarray, f_N: np.ndarray, tau_Nm: np.ndarray, A: np.ndarray,
                       t_max: float) -> dict:
    """How the commands (f, tau) sit against the attainable set of the mixer ``A``, ``t_max``.

    Returns ``n``, ``negative_thrust_steps`` (f < 0), ``outside_steps`` (a motor thrust outside
    [0, t_max]: saturation), ``far_outside_steps`` (authority ratio > FAR_OUTSIDE_RATIO or thrust
    outside [0, FAR_OUTSIDE_RATIO * 4 t_max] or non-finite/absurd values), their shares,
    ``first_far_outside_s``, ``max_abs_thrust_N``, ``max_abs_torque_Nm`` (per axis),
    ``max_authority_ratio`` (||tau|| over the authority along it) and ``plausible``: False when
    more than IMPLAUSIBLE_SHARE of the steps are far outside."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    f = np.asarray(f_N, dtype=float).reshape(-1)
    tau = np.asarray(tau_Nm, dtype=float).reshape(-1, 3)
    n = int(f.size)
    out: dict = {"n": n, "negative_thrust_steps": 0, "outside_steps": 0, "far_outside_steps": 0,
                 "outside_share": None, "far_outside_share": None, "first_far_outside_s": None,
                 "max_abs_thrust_N": None, "max_abs_torque_Nm": [None, None, None],
                 "max_authority_ratio": None, "t_max_N": float(t_max), "plausible": None}
    if n == 0:
        return out
    fin = np.isfinite(f) & np.all(np.isfinite(tau), axis=1)
    absurd = ~fin | (np.abs(f) > ABSURD_MAGNITUDE) | np.any(np.abs(tau) > ABSURD_MAGNITUDE, axis=1)
    fs = np.where(absurd, 0.0, f)
    taus = np.where(absurd[:, None], 0.0, tau)
    T = motor_thrusts(fs, taus, A)
    tol = 1e-9 * max(1.0, t_max)
    outside = (T.min(axis=1) < -tol) | (T.max(axis=1) > t_max + tol) | absurd
    tn = np.linalg.norm(taus, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(tn[:, None] > 0, taus / np.where(tn > 0, tn, 1.0)[:, None], 0.0)
    auth = torque_authority(np.clip(fs, 0.0, 4 * t_max), d, A, t_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(tn > 0, tn / np.where(auth > 0, auth, np.nan), 0.0)
    ratio = np.where(np.isnan(ratio), np.inf, ratio)
    far = (absurd | (ratio > FAR_OUTSIDE_RATIO) | (fs < -FAR_OUTSIDE_RATIO * tol)
           | (fs > FAR_OUTSIDE_RATIO * 4 * t_max))
    ok = ~absurd
    mr = float(np.max(ratio[ok])) if ok.any() else None
    out.update(
        negative_thrust_steps=int(np.sum(fs < -tol)), outside_steps=int(outside.sum()),
        far_outside_steps=int(far.sum()), outside_share=float(outside.mean()),
        far_outside_share=float(far.mean()),
        first_far_outside_s=float(t[np.argmax(far)]) if far.any() else None,
        max_abs_thrust_N=float(np.max(np.abs(f[fin]))) if fin.any() else None,
        max_abs_torque_Nm=([float(x) for x in np.max(np.abs(tau[fin]), axis=0)]
                           if fin.any() else [None, None, None]),
        max_authority_ratio=mr if mr is None or math.isfinite(mr) else None,
        absurd_steps=int(absurd.sum()),
        plausible=bool(far.mean() <= IMPLAUSIBLE_SHARE))
    return out


def first_persistent(t_s: np.ndarray, bad: np.ndarray, window_s: float) -> float | None:
    """First stamp [s] that starts a run of ``bad`` samples lasting at least ``window_s`` (or
    lasting to the end of the series); None when there is none."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    b = np.asarray(bad, dtype=bool).reshape(-1)
    if not b.any():
        return None
    edges = np.diff(np.concatenate([[0], b.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # exclusive
    for a, e in zip(starts, ends, strict=True):
        if e >= t.size or t[e - 1] - t[a] >= window_s:
            return float(t[a])
    return None


def state_bounds(m: float, g: float, J_min: float, A: np.ndarray, t_max: float,
                 omega_max: float = 35.0) -> dict[str, float]:
    """Physical bounds on the replayed internal states (see :func:`state_divergence`).

    - ||V_T|| [N m]: V_T converges to -d_tau (ERRATA (36)); a disturbance torque beyond the
      largest torque the mixer can produce (all of one side's motors at t_max) cannot be
      rejected by any command, so 10x that is no physical state.
    - ||Omega_d|| [rad/s] (from x2): omega_max, a gyro's range (2000 deg/s ~ 35 rad/s).
    - ||dOmega_d|| [rad/s^2] (from x3): 10x the largest angular acceleration the motors can
      give, tau_max / J_min.
    - ||eta_hat|| [m/s^2]: eta_f is the target's acceleration plus d_f; the vehicle can follow
      at most 4 t_max / m + g, so 2x that (a margin for noisy estimates) is no physical state.
    """
    k = torque_authority(np.array([2 * t_max] * 3), np.eye(3), A, t_max)
    tau_max = float(np.max(k))
    return {"V_T_Nm": 10 * tau_max, "Omega_d_rad_s": float(omega_max),
            "dOmega_d_rad_s2": 10 * tau_max / J_min,
            "eta_hat_m_s2": 2 * (4 * t_max / m + g)}


def state_divergence(t_s: np.ndarray, states: dict[str, np.ndarray], bounds: dict[str, float],
                     window_s: float = 0.1) -> dict:
    """First time [s] one of the ``states`` ({name: (N, 3)}) stays above its bound (same
    name in ``bounds``, on the row norm) for ``window_s`` or to the end.

    Returns ``diverged`` (bool), ``t_s`` (the earliest time or None), ``state`` (which),
    ``peak`` ({name: largest norm}), ``bounds`` and ``window_s``."""
    first: float | None = None
    which = None
    peak: dict[str, float | None] = {}
    for name, x in states.items():
        nrm = np.linalg.norm(np.asarray(x, dtype=float).reshape(-1, 3), axis=1)
        bad = ~np.isfinite(nrm) | (nrm > bounds[name])
        fin = nrm[np.isfinite(nrm)]
        peak[name] = float(fin.max()) if fin.size else None
        t0 = first_persistent(t_s, bad, window_s)
        if t0 is not None and (first is None or t0 < first):
            first, which = t0, name
    return {"diverged": first is not None, "t_s": first, "state": which, "peak": peak,
            "bounds": dict(bounds), "window_s": float(window_s)}
