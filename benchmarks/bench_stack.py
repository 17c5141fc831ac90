"""Microseconds per ControllerStack.step, beside a plain per-step numpy implementation.

Run:  python benchmarks/bench_stack.py [--steps N] [--repeat K]

``PlainNumpyStack`` below is the same controller written the obvious way (numpy 3-vectors and
3x3 matrices, quadlog.geometry.so3 for Log and C(e_R), np.tanh, np.sign, a loop-free
differentiator on a 3x3 array), in exactly the ERRATA order. It is also the independent
reference that tests/test_controllers_stack.py compares the fast stack against.

Both run the same closed-loop-like input sequence (a recorded landing from a tiny plant), in
the same process, several repeats, and the best time of each is reported with the ratio.
Numbers on a busy 2-core machine are indicative; rerun on a quiet one.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadlog.config import Config  # noqa: E402
from quadlog.geometry.so3 import C_inv_right_jacobian, exp_so3, hat, log_so3, vee  # noqa: E402

E3 = np.array([0.0, 0.0, 1.0])


class PlainNumpyStack:
    """The paper's stack, one step per call, numpy everywhere (euler scheme, closed-form QP)."""

    def __init__(self, cfg: Config) -> None:
        self.c = cfg.controller
        self.m, self.g = cfg.vehicle.m, cfg.vehicle.g
        self.J = cfg.vehicle.J_array
        self.s_d = cfg.controller.s_d_array
        self.initialized = False

    def _outer(self, t, s, e_v, eta_hat):
        c, g = self.c, self.g
        e_p = s - self.s_d                                                         # (21)
        U = (-c.b1 * np.tanh(c.kp * e_p + c.kv * e_v) - c.b2 * np.tanh(c.kv * e_v)
             - eta_hat - g * E3)                                                   # (23)
        tr = max(t - self.t_reset, 0.0)
        ss = (c.eta_dot_bound / c.alpha) ** 2
        M_b = np.sqrt((c.eta_err0_bound ** 2 - ss) * np.exp(-c.alpha * tr) + ss)  # (20)
        M_t = ((c.eta_err0_bound - c.eta_dot_bound / c.alpha) * np.exp(-c.alpha * tr)
               + c.eta_dot_bound / c.alpha)
        Mb_used = M_t if c.mb_bound == "tight" else M_b
        sz, vz = s @ E3, e_v @ E3
        A = -2.0 * sz * E3                                                         # (43)
        B = ((c.k1 * c.k2 - 1) * sz ** 2 + 2 * vz ** 2 - Mb_used ** 2 - c.k1 * c.k2 * c.gamma ** 2
             + 2 * (c.k1 + c.k2) * sz * vz + 2 * sz * E3 @ (g * E3 + eta_hat))
        if c.cbf and A @ A > 0:
            U_c = U - max(0.0, A @ U - B) * A / (A @ A)
        else:
            U_c = U.copy()
        return e_p, U, U_c, M_b, M_t, A, B

    def _R_d(self, U_c):
        r3 = -U_c / np.linalg.norm(U_c)                                            # (25)
        Psi = np.array([np.cos(self.c.psi_d), np.sin(self.c.psi_d), 0.0])
        r2 = np.cross(r3, Psi)
        r2 = r2 / np.linalg.norm(r2)
        r1 = np.cross(r2, r3)
        return np.column_stack([r1, r2, r3])

    def reset(self, s, e_v, R, t=0.0):
        self.z = -self.c.alpha * np.asarray(e_v, float)
        self.t_reset = t
        _, _, U_c, *_ = self._outer(t, np.asarray(s, float), np.asarray(e_v, float),
                                    np.zeros(3))
        self.x1 = self._R_d(U_c)
        self.x2 = np.zeros((3, 3))
        self.x3 = np.zeros((3, 3))
        self.V_T = np.zeros(3)
        self.initialized = True

    def step(self, t, dt, s, e_v, R, Omega):
        c, g, J = self.c, self.g, self.J
        s, e_v, R, Omega = (np.asarray(x, float) for x in (s, e_v, R, Omega))
        if not self.initialized:
            self.reset(s, e_v, R, t)
        eta_hat = self.z + c.alpha * e_v                                           # (13)
        e_p, U, U_c, M_b, M_t, A, B = self._outer(t, s, e_v, eta_hat)
        f = -self.m * U_c @ (R @ E3)                                               # (24)
        R_d = self._R_d(U_c)                                                       # (25)
        W = R_d.T @ self.x2
        Omega_d = vee(0.5 * (W - W.T))                                             # (26)
        M = hat(Omega_d).T @ W + R_d.T @ self.x3
        dOmega_d = vee(0.5 * (M - M.T))                                            # (27)
        R_e = R.T @ R_d
        e_R = log_so3(R_e)                                                         # (29)
        e_O = R_e @ Omega_d - Omega                                                # (30)
        ebar = e_O + c.kr1 * e_R                                                   # (33)
        D = -hat(Omega) @ R_e @ Omega_d + R_e @ dOmega_d                           # (32)
        tau = ((c.kr3 + c.kr2) * ebar + np.cross(Omega, J @ Omega)
               + J @ (D + c.kr1 * C_inv_right_jacobian(e_R) @ e_O) + self.V_T)     # (35)
        V_T = self.V_T
        # integrators (forward Euler, ERRATA order step 6)
        self.z = self.z + dt * (-c.alpha * (U_c + g * E3 + self.z + c.alpha * e_v))
        e = R_d - self.x1
        sg = np.sign(e)
        ae = np.abs(e)
        x1 = self.x1 + dt * (c.kx1 * ae ** (2 / 3) * sg + self.x2)                 # (28)
        x2 = self.x2 + dt * (c.kx2 * ae ** (1 / 3) * sg + self.x3)
        x3 = self.x3 + dt * (c.kx3 * sg)
        self.x1, self.x2, self.x3 = x1, x2, x3
        self.V_T = V_T + dt * (c.kr3 * c.kr2 * ebar + c.rise_sign * c.beta * np.sign(ebar))  # (36)
        return {"f": f, "tau": tau, "U": U, "U_c": U_c, "eta_hat": eta_hat, "M_b": M_b,
                "M_b_tight": M_t, "h": s[2] ** 2 - c.gamma ** 2, "qp_slack": B - A @ U_c,
                "R_d": R_d, "Omega_d": Omega_d, "dOmega_d": dOmega_d, "e_R": e_R,
                "e_Omega": e_O, "ebar": ebar, "V_T": V_T, "e_p": e_p}


def record_inputs(cfg: Config, n: int, rate_hz: float = 200.0, seed: int = 0,
                  p0: tuple[float, float, float] = (0.4, -0.3, -1.8)):
    """A landing-like input sequence: a tiny rigid-body plant closed around the fast stack
    (Simulation A/B target and disturbances), so inputs exercise every branch realistically."""
    from quadlog.controllers import ControllerStack

    rng = np.random.default_rng(seed)
    stack = ControllerStack(cfg)
    m, g = cfg.vehicle.m, cfg.vehicle.g
    J = cfg.vehicle.J_array
    Ji = np.linalg.inv(J)
    p = np.array(p0) + 0.1 * rng.standard_normal(3)
    v = np.zeros(3)
    R = np.eye(3)
    Om = np.zeros(3)
    pt = np.zeros(3)
    h = 1e-3
    sub = int(round(1.0 / (rate_hz * h)))
    dtc = sub * h
    t = 0.0
    rows = []
    for _ in range(n):
        vt = np.array([3 * np.cos(0.4 * t), 3 * np.sin(0.4 * t), np.sin(2 * t)])
        rows.append((t, dtc, p - pt, v - vt, R.copy(), Om.copy()))
        out = stack.step(t, dtc, p - pt, v - vt, R, Om)
        f, tau = float(out.f), out.tau
        for _ in range(sub):
            vt = np.array([3 * np.cos(0.4 * t), 3 * np.sin(0.4 * t), np.sin(2 * t)])
            c = np.array([np.cos(t), np.cos(t), np.sin(t)])
            Om = Om + h * (Ji @ (tau - np.cross(Om, J @ Om) + 1.0 * c))
            R = R @ exp_so3(h * Om)
            v = v + h * (-f * R[:, 2] / m + g * E3 + 0.5 * c)
            p = p + h * v
            pt = pt + h * vt
            t += h
    return rows


def _time_once(make, rows, with_row: bool = False) -> float:
    st = make()
    t0 = time.perf_counter()
    if with_row:
        for r in rows:
            st.step(*r).as_row()
    else:
        for r in rows:
            st.step(*r)
    return (time.perf_counter() - t0) / len(rows) * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from quadlog.controllers import ControllerStack
    import_s = time.perf_counter() - t0

    cfg = Config()
    rows = record_inputs(cfg, args.steps)
    cfg_osqp = cfg.with_overrides({"controller": {"qp_solver": "osqp"}})
    cfg_exact = cfg.with_overrides({"controller": {"scheme": "exact"}})

    t0 = time.perf_counter()
    ControllerStack(cfg_osqp)
    osqp_setup_ms = (time.perf_counter() - t0) * 1e3

    # agreement check (same inputs, same order): the fast stack vs the plain one
    a, b = ControllerStack(cfg), PlainNumpyStack(cfg)
    dmax = 0.0
    for r in rows:
        oa, ob = a.step(*r), b.step(*r)
        dmax = max(dmax, abs(float(oa.f) - ob["f"]), float(np.max(np.abs(oa.tau - ob["tau"]))))

    # round-robin repeats so that load from other processes hits every variant alike
    cases = {
        "plain": (lambda: PlainNumpyStack(cfg), False),
        "fast": (lambda: ControllerStack(cfg), False),
        "exact": (lambda: ControllerStack(cfg_exact), False),
        "osqp": (lambda: ControllerStack(cfg_osqp), False),
        "row": (lambda: ControllerStack(cfg), True),
    }
    best = {k: float("inf") for k in cases}
    for _ in range(args.repeat):
        for k, (make, with_row) in cases.items():
            best[k] = min(best[k], _time_once(make, rows, with_row))
    plain, fast, fast_exact = best["plain"], best["fast"], best["exact"]
    fast_osqp, row_us = best["osqp"], best["row"]

    print(f"ControllerStack.step benchmark: {len(rows)} steps at 200 Hz inputs, best of "
          f"{args.repeat} round-robin repeats")
    print(f"{'implementation':<44}{'us/step':>10}{'vs plain':>10}")
    print(f"{'plain numpy (obvious per-step)':<44}{plain:>10.1f}{1.0:>10.1f}x")
    print(f"{'ControllerStack euler + closed form':<44}{fast:>10.1f}{plain / fast:>10.1f}x")
    print(f"{'ControllerStack exact (ZOH observer)':<44}{fast_exact:>10.1f}"
          f"{plain / fast_exact:>10.1f}x")
    print(f"{'ControllerStack euler + OSQP':<44}{fast_osqp:>10.1f}{plain / fast_osqp:>10.1f}x")
    print(f"{'ControllerStack step + as_row()':<44}{row_us:>10.1f}{plain / row_us:>10.1f}x")
    print(f"max |fast - plain| over f, tau: {dmax:.3g}")
    print(f"import quadlog.controllers: {import_s * 1e3:.1f} ms; "
          f"first OSQP setup (incl. import): {osqp_setup_ms:.1f} ms")
    target_ok = fast <= 20.0 and plain / fast >= 10.0
    print(f"target (<= 20 us and >= 10x): {'met' if target_ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
