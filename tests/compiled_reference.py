"""Reference values of the compiled core (tests/test_compiled_reference.py), produced through the
public API only: the controller stack in every mode the configs allow, the plant, the motors,
the mixer, short closed-loop simulations of every built-in scenario and re-flights.

``python tests/compiled_reference.py OUT.npz`` writes them. The committed
tests/data/compiled_reference.npz was written by the interpreted implementation that the
compiled one replaced (the same equations in float arithmetic): the test holds the compiled
code to it within 1e-12 relative.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numpy as np

from quadlog.config import Config, VehicleConfig, load_config

#: stack modes: (name, controller overrides)
STACK_MODES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("cbf", {}),
    ("cbf_tight", {"mb_bound": "tight"}),
    ("apf", {"apf": True}),
    ("off", {"cbf": False}),
    ("exact", {"scheme": "exact"}),
    ("exact_sub3", {"scheme": "exact", "exact_substeps": 3}),
    ("psi_guard", {"psi_guard_tol": 0.7, "psi_d": 0.4}),
    ("rise_minus", {"rise_sign": -1}),
)
SCENARIOS = ("landing", "landing_flyable", "landing_cbf_off", "sim_a", "sim_b_flyable", "sim_c",
             "sim_c_apf", "exp_figure8", "exp_line_flyable", "exp_stationary")


def config_with(**controller: Any) -> Config:
    cfg = load_config()
    return dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, **controller))


def _rot(rng: np.random.Generator) -> np.ndarray:
    from quadlog.geometry.so3 import exp_so3

    return np.asarray(exp_so3(rng.normal(scale=1.0, size=3)))


def stack_inputs(seed: int, n: int = 160) -> dict[str, np.ndarray]:
    """Random inputs of n steps (a slowly moving vehicle plus noise, some large tilts)."""
    rng = np.random.default_rng(seed)
    s = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0) + [0.3, -0.2, -1.5]
    ev = rng.normal(scale=0.5, size=(n, 3))
    R = np.array([_rot(rng) if k % 7 == 0 else np.eye(3) @ _rot(rng) * 1.0 for k in range(n)])
    om = rng.normal(scale=1.0, size=(n, 3))
    dt = rng.uniform(0.001, 0.01, size=n)
    t = np.cumsum(dt) - dt[0]
    Ua = rng.normal(scale=3.0, size=(n, 3)) + [0.0, 0.0, -9.81]
    return {"s": s, "ev": ev, "R": R, "om": om, "dt": dt, "t": t, "Ua": Ua}


def run_stack(cfg: Config, inp: dict[str, np.ndarray], U_applied: bool, resync_at: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step a stack over the inputs; at ``resync_at`` its state is copied into a fresh stack
    through to_dict/from_dict/set_state (what --resync does) which then continues. Returns
    (float columns (n, 47), flags (n, 3): cbf_active, psi_guard, status index, final state)."""
    from quadlog.controllers.stack import ControllerStack, StackState

    stack = ControllerStack(cfg)
    rows, flags = [], []
    for k in range(inp["t"].shape[0]):
        if k == resync_at:
            st = StackState.from_dict(stack.state.to_dict())
            stack = ControllerStack(cfg)
            stack.set_state(st)
        kw = {"U_applied": inp["Ua"][k]} if U_applied else {}
        out = stack.step(float(inp["t"][k]), float(inp["dt"][k]), inp["s"][k], inp["ev"][k],
                         inp["R"][k], inp["om"][k], **kw)
        v = out.as_values()
        rows.append([float(x) for x in v[:47]])
        flags.append([float(v[47]), float(v[48]),
                      float(("solved", "infeasible", "apf", "off").index(v[50]))])
    st = stack.state
    fin = np.concatenate([st.z, st.x1.ravel(), st.x2.ravel(), st.x3.ravel(), st.V_T,
                          st.R_d_prev.ravel(), [st.t_reset]])
    return np.array(rows), np.array(flags), fin


def plant_cases() -> dict[str, np.ndarray]:
    from quadlog.sim.disturbances import DisturbanceModel
    from quadlog.sim.plant import MotorLag, QuadPlant, QuadXMixer, rpy_to_R
    from quadlog.sim.scenario import list_scenarios, load_scenario

    out: dict[str, np.ndarray] = {}
    veh = VehicleConfig(J=((0.0756, 0.004, -0.002), (0.004, 0.09, 0.003),
                           (-0.002, 0.003, 0.1277)))
    land = load_scenario(list_scenarios()["landing"])
    fan_model = DisturbanceModel(land.disturbance, veh.m, np.random.default_rng(3))
    fan_model.fan_on = True

    def time_dist(t: float, x: float, y: float, z: float, R: object) -> tuple[float, ...]:
        return (0.3 * math.sin(3 * t), -0.2, 0.1 * math.cos(t), 0.01 * t, 0.02, -0.03 * t * t)

    rng = np.random.default_rng(11)
    for name, fn, time_only in (("none", None, True), ("time", time_dist, True),
                                ("fan", fan_model.eval, False)):
        states = []
        for trial in range(4):
            p0, v0 = rng.normal(size=3), rng.normal(size=3)
            R0 = rpy_to_R(*rng.uniform(-1.0, 1.0, size=3))
            w0 = rng.normal(scale=2.0, size=3)
            pl = QuadPlant(veh, dist=fn, max_step_s=1e-3)
            pl.dist_time_only = time_only
            pl.set_state(0.1 * trial, p0, v0, R0, w0)
            for k in range(1, 11):
                f = float(rng.uniform(5, 40))
                tau = tuple(float(x) for x in rng.normal(0, 0.3, 3))
                pl.advance(0.1 * trial + 0.0137 * k, f, tau)
                acc, sf = pl.acceleration(f)
                states.append(list(pl.state) + list(acc) + list(sf))
        out[f"plant_{name}"] = np.array(states)
    # motors: the lag's mean wrench per sub-step, and the mixer's saturation in each airmode
    vm = VehicleConfig(motor_limits=True, motor_lag=True)
    mixer = QuadXMixer(vm)
    pl = QuadPlant(vm, dist=time_dist)
    pl.dist_time_only = True
    pl.set_state(0.0, [0.1, 0.2, -1.0], [0.3, -0.1, 0.2], rpy_to_R(0.1, -0.2, 0.3),
                 [0.5, -0.4, 0.2])
    lag = MotorLag.at_hover(vm, mixer)
    rows = []
    for k in range(1, 41):
        fa, ta, _ = mixer.saturate(float(rng.uniform(0, 60)), rng.normal(0, 1.5, 3))
        T_sp = mixer.to_motors(fa, ta)
        pl.advance_motors(0.005 * k, T_sp, lag, mixer)
        rows.append(list(pl.state) + list(lag.T))
    out["motors"] = np.array(rows)
    sat = []
    for airmode in ("roll_pitch", "rpy", "disabled"):
        mx = QuadXMixer(dataclasses.replace(vm, mixer_airmode=airmode))
        for _ in range(200):
            f = float(rng.uniform(-5, 80))
            tau = rng.normal(0, 2.0, 3) * rng.choice([0.01, 0.3, 1.0, 3.0])
            fa, ta, s = mx.saturate(f, tau)
            sat.append([fa, *ta, float(s)])
    out["mixer"] = np.array(sat)
    return out


def sim_cases(duration_s: float = 1.0) -> dict[str, np.ndarray]:
    from quadlog.sim.runner import simulate
    from quadlog.sim.scenario import list_scenarios, load_scenario

    out: dict[str, np.ndarray] = {}
    names = list_scenarios()
    for sc_name in SCENARIOS:
        sc = load_scenario(names[sc_name])
        res = simulate(sc, duration_s=duration_s, estimator="noisy_truth")
        out[f"sim_{sc_name}"] = np.column_stack([res.t_s, res.f, res.tau, res.f_applied,
                                                 res.tau_applied, res.p, res.v, res.U_c,
                                                 res.eta_hat, res.e_R])
    return out


def reflight_cases() -> dict[str, np.ndarray]:
    """Re-flights of 1 s simulated flights from their own truth (tests/whatif_truth.py), in
    each estimator the compiled loop flies, with the limits on and off, and the lag."""
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from whatif_truth import inputs_from_sim  # type: ignore[import-not-found]

    from quadlog.sim.runner import simulate
    from quadlog.sim.scenario import list_scenarios, load_scenario
    from quadlog.whatif.reflight import reflight

    out: dict[str, np.ndarray] = {}
    names = list_scenarios()
    cols = ["t_s", "f", "tau_x", "tau_y", "tau_z", "f_applied", "tau_applied_x",
            "tau_applied_y", "tau_applied_z", "p_vehicle_x", "p_vehicle_y", "p_vehicle_z",
            "U_c_z", "e_R_x", "saturated", "accel_z"]
    for sc_name in ("sim_b", "sim_b_flyable", "sim_a_flyable", "sim_c_apf"):
        sc = load_scenario(names[sc_name])
        res = simulate(sc, duration_s=1.0, estimator="noisy_truth")
        inp = inputs_from_sim(res)
        for est in ("replayed-error", "ideal"):
            for lim in (True, False):
                r = reflight(inp, sc.config, estimator=est, actuator_limits=lim)
                out[f"reflight_{sc_name}_{est}_{int(lim)}"] = r.traces[cols].to_numpy(float)
    return out


def main(path: str) -> None:
    data: dict[str, np.ndarray] = {}
    for j, (name, over) in enumerate(STACK_MODES):
        cfg = config_with(**over)
        inp = stack_inputs(100 + j)
        for ua in (False, True):
            rows, flags, fin = run_stack(cfg, inp, ua, resync_at=80)
            data[f"stack_{name}_{int(ua)}"] = rows
            data[f"stackflags_{name}_{int(ua)}"] = flags
            data[f"stackstate_{name}_{int(ua)}"] = fin
    data.update(plant_cases())
    data.update(sim_cases())
    data.update(reflight_cases())
    np.savez_compressed(path, **data)
    print(f"wrote {len(data)} arrays to {path}")


if __name__ == "__main__":
    main(sys.argv[1])
