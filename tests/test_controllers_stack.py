"""ControllerStack: ERRATA order, closed loop on a small in-test plant, state save/restore,
trace naming, and agreement with an independent plain-numpy implementation."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from quadlog.config import Config
from quadlog.controllers import ROW_KEYS, ControllerStack, StackState, StepOutput
from quadlog.controllers import apf as apf_mod
from quadlog.errors import QuadlogError
from quadlog.geometry.so3 import hat

ROOT = Path(__file__).resolve().parents[1]
E3 = np.array([0.0, 0.0, 1.0])


def _bench():
    spec = importlib.util.spec_from_file_location("bench_stack", ROOT / "benchmarks" /
                                                  "bench_stack.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BENCH = _bench()


def _cfg(**controller) -> Config:
    return Config().with_overrides({"controller": controller}) if controller else Config()


def _exp(v: np.ndarray) -> np.ndarray:
    th = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    K = hat(v)
    if th < 1e-8:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(th) / th) * K + ((1 - math.cos(th)) / (th * th)) * (K @ K)


def simulate(cfg: Config, rate_hz: float, T: float, p0=(0.5, -0.3, -2.0), moving=True,
             disturbed=True, h=1e-3):
    """Plant (4a)-(4d) at 1/h Hz with the stack held over each controller period.
    Target and disturbances of Simulations A/B (ERRATA "The paper's scenarios")."""
    stack = ControllerStack(cfg)
    m, g = cfg.vehicle.m, cfg.vehicle.g
    J = cfg.vehicle.J_array
    Ji = np.linalg.inv(J)
    p, v, R, Om, pt = np.array(p0, float), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3)
    sub = int(round(1.0 / (rate_hz * h)))
    dtc = sub * h
    t = 0.0
    hist = {"t": [], "e_p": [], "e_R": [], "s_z": [], "cbf": []}
    for _ in range(int(round(T / dtc))):
        vt = np.array([3 * math.cos(0.4 * t), 3 * math.sin(0.4 * t), math.sin(2 * t)]) \
            if moving else np.zeros(3)
        out = stack.step(t, dtc, p - pt, v - vt, R, Om)
        f, tau = float(out.f), out.tau
        if not (np.all(np.isfinite(tau)) and abs(f) < 1e6 and np.abs(tau).max() < 1e6):
            return {k: np.array(x) for k, x in hist.items()}, False
        hist["t"].append(t)
        hist["e_p"].append(float(np.linalg.norm(out.e_p)))
        hist["e_R"].append(float(np.linalg.norm(out.e_R)))
        hist["s_z"].append(float((p - pt)[2]))
        hist["cbf"].append(out.cbf_active)
        for _ in range(sub):
            vt = np.array([3 * math.cos(0.4 * t), 3 * math.sin(0.4 * t), math.sin(2 * t)]) \
                if moving else np.zeros(3)
            c = np.array([math.cos(t), math.cos(t), math.sin(t)]) if disturbed else np.zeros(3)
            Om = Om + h * (Ji @ (tau - np.cross(Om, J @ Om) + 1.0 * c))
            R = R @ _exp(h * Om)
            v = v + h * (-f * R[:, 2] / m + g * E3 + 0.5 * c)
            p = p + h * v
            pt = pt + h * vt
            t += h
        if not np.all(np.isfinite(p)) or np.linalg.norm(p - pt) > 100:
            return {k: np.array(x) for k, x in hist.items()}, False
    return {k: np.array(x) for k, x in hist.items()}, True


# ----------------------------------------------------------------------------- closed loop


def test_closed_loop_converges_at_200_hz_and_diverges_at_100_hz() -> None:
    """ERRATA "Sample rate": (kr3 + kr2)/J_xx ~ 198 1/s; held for 10 ms the loop diverges
    within a second, at 200 Hz it is stable."""
    h200, ok200 = simulate(_cfg(), 200.0, 5.0)
    assert ok200
    t = h200["t"]
    late = t > 2.0
    assert np.max(h200["e_R"][late]) < 0.05          # attitude tracks R_d
    # Table I's outer loop is overdamped: near e_p = 0, e'' = -b1 kp e - (b1 + b2) kv e',
    # poles at about -0.3 and -100 1/s, so e_p shrinks like e^{-0.3 t}
    assert h200["e_p"][-1] < 0.35 * h200["e_p"][0]
    assert np.all(np.diff(h200["e_p"][late]) < 1e-3)
    h100, ok100 = simulate(_cfg(), 100.0, 2.0)
    assert not ok100 and h100["t"][-1] < 1.0          # diverged within a second


def test_200_and_500_hz_agree() -> None:
    """ERRATA: at 200 Hz and above the summary figures agree to within 1e-3."""
    a, ok_a = simulate(_cfg(), 200.0, 4.0, moving=False, disturbed=True)
    b, ok_b = simulate(_cfg(), 500.0, 4.0, moving=False, disturbed=True)
    assert ok_a and ok_b
    rms = lambda x: math.sqrt(float(np.mean(np.square(x))))   # noqa: E731
    assert abs(rms(a["e_p"]) - rms(b["e_p"])) < 1e-3 * 5      # sampling grids differ
    assert abs(np.min(np.abs(a["s_z"])) - np.min(np.abs(b["s_z"]))) < 1e-3
    assert abs(a["e_p"][-1] - b["e_p"][-1]) < 1e-3


def test_cbf_keeps_clearance_when_the_reference_asks_for_less_than_gamma() -> None:
    """Simulation A vs B: with a landing reference below gamma (s_d = 0.3 m above the target,
    gamma = 0.7 m) the nominal law enters the collision radius; the CBF-QP keeps it out."""
    A, okA = simulate(_cfg(cbf=False, s_d=[0.0, 0.0, -0.3]), 200.0, 6.0, p0=(0.3, 0.2, -1.0))
    B, okB = simulate(_cfg(cbf=True, s_d=[0.0, 0.0, -0.3]), 200.0, 6.0, p0=(0.3, 0.2, -1.0))
    assert okA and okB
    gamma = 0.7
    assert np.min(np.abs(A["s_z"])) < gamma - 0.2              # A violates
    assert np.min(np.abs(B["s_z"])) > gamma - 0.02             # B holds (discrete time)
    assert B["cbf"].any() and not A["cbf"].any()


# ----------------------------------------------------------------------------- one step


def test_cbf_at_hover_depends_on_M_b() -> None:
    """At hover on s_d (e_v = 0, U = -g e3 - eta_hat) the constraint is A U <= B with
    A U - B = M_b^2 - ((k1 k2 - 1) s_z^2 - k1 k2 gamma^2): with Table I and s_z = -1 the filter
    acts while M_b > sqrt(24 - 12.25) = 3.43 m/s^2, i.e. for the first ~30 ms with the
    default eta_err0_bound = 4 (then M_b decays towards eta_dot_bound / alpha)."""
    for E0, active in ((4.0, True), (3.3, False)):
        cfg = _cfg(eta_err0_bound=E0)
        s_d = cfg.controller.s_d_array
        out = ControllerStack(cfg).step(0.0, 0.005, s_d, np.zeros(3), np.eye(3), np.zeros(3))
        assert out.cbf_active is active
        c = cfg.controller
        margin = (c.k1 * c.k2 - 1) * 1.0 - c.k1 * c.k2 * c.gamma**2 - E0**2
        assert out.qp_slack == pytest.approx(max(margin, 0.0), abs=1e-12)


def test_hover_equilibrium() -> None:
    cfg = _cfg(cbf=False)
    st = ControllerStack(cfg)
    s_d = cfg.controller.s_d_array
    st.reset(s_d, np.zeros(3), np.eye(3), t=0.0)
    out = st.step(0.0, 0.005, s_d, np.zeros(3), np.eye(3), np.zeros(3))
    m, g = cfg.vehicle.m, cfg.vehicle.g
    assert out.f == pytest.approx(m * g, rel=1e-15)
    np.testing.assert_array_equal(out.U, [0.0, 0.0, -g])
    np.testing.assert_allclose(out.tau, 0.0, atol=1e-15)
    np.testing.assert_allclose(out.R_d, np.eye(3), atol=1e-15)
    assert not out.cbf_active and not out.psi_guard and out.qp_status == "off"
    assert out.h == pytest.approx(1.0 - 0.49)
    assert out.M_b == pytest.approx(cfg.controller.eta_err0_bound)
    # stays put
    for k in range(1, 50):
        out = st.step(k * 0.005, 0.005, s_d, np.zeros(3), np.eye(3), np.zeros(3))
    assert out.f == pytest.approx(m * g, rel=1e-12)
    np.testing.assert_allclose(out.tau, 0.0, atol=1e-12)


def test_errata_order_and_integrator_updates() -> None:
    """Check one step against the ERRATA sequence computed by hand from the outputs."""
    cfg = _cfg(s_d=[0.0, 0.0, -0.3])        # a landing reference below gamma
    c = cfg.controller
    st = ControllerStack(cfg)
    s, e_v = np.array([0.2, -0.1, -0.8]), np.array([0.1, 0.3, 0.2])   # close and descending
    R = _exp(np.array([0.1, -0.2, 0.05]))
    Om = np.array([0.3, -0.1, 0.2])
    st.reset(s, e_v, R, t=1.0)
    s0 = st.state
    np.testing.assert_array_equal(s0.z, -c.alpha * e_v)               # z(0) = -alpha e_v(0)
    np.testing.assert_array_equal(s0.x2, 0.0)
    np.testing.assert_array_equal(s0.V_T, 0.0)
    dt = 0.005
    out = st.step(1.0, dt, s, e_v, R, Om)
    assert out.cbf_active                                             # the filter acts here
    np.testing.assert_array_equal(out.eta_hat, s0.z + c.alpha * e_v)  # step 1
    np.testing.assert_array_equal(s0.x1, out.R_d)                     # x1(0) = R_d(0)
    np.testing.assert_allclose(out.f, -cfg.vehicle.m * out.U_c @ R[:, 2], rtol=1e-15)
    np.testing.assert_array_equal(out.Omega_d, 0.0)                   # x2 = x3 = 0 at start
    s1 = st.state
    # step 6: z driven by the APPLIED U_c (ERRATA (13)), not by U
    np.testing.assert_allclose(s1.z, s0.z - dt * c.alpha * (out.U_c + cfg.vehicle.g * E3
                                                            + out.eta_hat), rtol=1e-14)
    np.testing.assert_allclose(s1.V_T, dt * (c.kr3 * c.kr2 * out.ebar
                                             + c.beta * np.sign(out.ebar)), rtol=1e-14)
    # M_b counts from t_reset = 1.0
    assert out.M_b == pytest.approx(c.eta_err0_bound)
    out2 = st.step(1.0 + dt, dt, s, e_v, R, Om)
    a = c.alpha
    ss = c.eta_dot_bound / a
    assert out2.M_b_tight == pytest.approx((c.eta_err0_bound - ss) * math.exp(-a * dt) + ss)
    assert out2.M_b >= out2.M_b_tight


def test_matches_the_plain_numpy_implementation() -> None:
    """The benchmark's PlainNumpyStack is an independent, obvious numpy transcription."""
    for overrides in ({}, {"mb_bound": "tight"}, {"rise_sign": -1},
                      {"cbf": False}, {"s_d": [0.0, 0.0, -0.3], "psi_d": 0.7}):
        cfg = _cfg(**overrides)
        rows = BENCH.record_inputs(cfg, 600, p0=(0.3, 0.2, -0.9))
        a, b = ControllerStack(cfg), BENCH.PlainNumpyStack(cfg)
        n_active = 0
        for r in rows:
            oa, ob = a.step(*r), b.step(*r)
            n_active += oa.cbf_active
            for k, vb in ob.items():
                np.testing.assert_allclose(getattr(oa, k), vb, rtol=1e-9, atol=1e-9,
                                           err_msg=f"{k} with {overrides}")
        if overrides.get("s_d"):
            assert n_active > 0


def test_osqp_stack_matches_closed_form_stack() -> None:
    cfg = _cfg(s_d=[0.0, 0.0, -0.3])
    rows = BENCH.record_inputs(cfg, 800, p0=(0.3, 0.2, -0.9))
    a = ControllerStack(cfg)
    b = ControllerStack(cfg.with_overrides({"controller": {"qp_solver": "osqp"}}))
    n_active = 0
    for r in rows:
        oa, ob = a.step(*r), b.step(*r)
        np.testing.assert_allclose(ob.U_c, oa.U_c, atol=1e-6)
        np.testing.assert_allclose(ob.f, oa.f, atol=1e-5)
        assert oa.cbf_active == ob.cbf_active
        assert ob.qp_status == "solved" and ob.qp_iter > 0
        n_active += oa.cbf_active
    assert n_active > 20


def test_cbf_off_reports_the_qp_figures_and_apf_adds_its_push() -> None:
    s, e_v = np.array([0.0, 0.0, -0.8]), np.array([0.0, 0.0, 0.2])
    R, Om = np.eye(3), np.zeros(3)
    sd = [0.0, 0.0, -0.3]
    on = ControllerStack(_cfg(s_d=sd)).step(0.0, 0.005, s, e_v, R, Om)
    off = ControllerStack(_cfg(cbf=False, s_d=sd)).step(0.0, 0.005, s, e_v, R, Om)
    assert on.cbf_active and not off.cbf_active and off.qp_status == "off"
    np.testing.assert_array_equal(off.U_c, off.U)
    np.testing.assert_array_equal(off.U, on.U)
    assert off.h == on.h
    assert off.qp_slack < 0.0                                      # the violated constraint
    assert on.qp_slack == pytest.approx(0.0, abs=1e-9)
    cfg_apf = _cfg(cbf=False, apf=True, s_d=sd)
    ap = ControllerStack(cfg_apf).step(0.0, 0.005, s, e_v, R, Om)
    c = cfg_apf.controller
    assert ap.qp_status == "apf" and not ap.cbf_active
    np.testing.assert_array_equal(ap.U_c[:2], ap.U[:2])
    assert ap.U_c[2] == ap.U[2] + apf_mod.apf_accel_z(-0.8, c.apf_gain, c.apf_influence)
    assert ap.U_c[2] < ap.U[2]                                     # pushed up (z down)


def test_exact_scheme_is_an_option_close_to_euler() -> None:
    h_e, ok_e = simulate(_cfg(scheme="exact"), 200.0, 3.0, moving=False)
    h_r, ok_r = simulate(_cfg(), 200.0, 3.0, moving=False)
    assert ok_e and ok_r
    assert not np.array_equal(h_e["e_p"], h_r["e_p"])
    np.testing.assert_allclose(h_e["e_p"], h_r["e_p"], atol=0.02)


# ----------------------------------------------------------------------------- state & API


def test_state_copy_restore_is_bit_identical() -> None:
    cfg = _cfg(s_d=[0.0, 0.0, -0.5])
    rows = BENCH.record_inputs(cfg, 400)
    a = ControllerStack(cfg)
    for r in rows[:200]:
        a.step(*r)
    snap = a.state
    saved = json.dumps(snap.to_dict())
    cont_a = [a.step(*r).as_row() for r in rows[200:]]
    # restore into the same object, a fresh object, and from the JSON text
    a.set_state(snap)
    cont_b = [a.step(*r).as_row() for r in rows[200:]]
    c = ControllerStack(cfg)
    c.set_state(StackState.from_dict(json.loads(saved)))
    cont_c = [c.step(*r).as_row() for r in rows[200:]]
    assert cont_a == cont_b == cont_c
    # the snapshot is frozen and its arrays read-only
    with pytest.raises(AttributeError):
        snap.t_reset = 3.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        snap.z[0] = 1.0
    assert snap.copy() == snap and a.state != snap


def test_state_from_dict_rejects_bad_input() -> None:
    d = ControllerStack(_cfg()).state.to_dict()
    bad = dict(d)
    del bad["x1"]
    with pytest.raises(QuadlogError, match="x1"):
        StackState.from_dict(bad)
    bad = dict(d, z=[1.0, 2.0])
    with pytest.raises(QuadlogError, match="shape"):
        StackState.from_dict(bad)


def test_first_step_implies_reset() -> None:
    cfg = _cfg()
    rows = BENCH.record_inputs(cfg, 30)
    a, b = ControllerStack(cfg), ControllerStack(cfg)
    t, _, s, e_v, R, _ = rows[0]
    b.reset(s, e_v, R, t=t)
    assert [a.step(*r).as_row() for r in rows] == [b.step(*r).as_row() for r in rows]


def test_as_row_naming_and_values() -> None:
    cfg = _cfg()
    rows = BENCH.record_inputs(cfg, 20)
    st = ControllerStack(cfg)
    for r in rows:
        out = st.step(*r)
    assert isinstance(out, StepOutput)
    row = out.as_row()
    assert tuple(row) == ROW_KEYS
    assert row["f"] == out.f
    for name in ("tau", "U", "U_c", "eta_hat", "Omega_d", "dOmega_d", "e_R", "e_Omega", "ebar",
                 "V_T", "e_p"):
        arr = getattr(out, name)
        assert arr.shape == (3,) and arr.dtype == np.float64
        assert [row[f"{name}_{a}"] for a in "xyz"] == arr.tolist()
    assert out.R_d.shape == (3, 3)
    assert [[row[f"R_d_{i}{j}"] for j in range(3)] for i in range(3)] == out.R_d.tolist()
    for k in ("M_b", "M_b_tight", "h", "qp_slack"):
        assert row[k] == getattr(out, k)
    assert isinstance(row["cbf_active"], bool) and isinstance(row["psi_guard"], bool)
    assert isinstance(row["qp_iter"], int) and isinstance(row["qp_status"], str)
    # arrays are fresh copies: mutating one does not touch the output
    out.tau[0] = 1e9
    assert out.tau[0] != 1e9


def test_step_arrays_equals_the_loop() -> None:
    cfg = _cfg()
    rows = BENCH.record_inputs(cfg, 50)
    t = np.array([r[0] for r in rows])
    cols = ControllerStack(cfg).step_arrays(
        t, rows[0][1], np.array([r[2] for r in rows]), np.array([r[3] for r in rows]),
        np.array([r[4] for r in rows]), np.array([r[5] for r in rows]))
    st = ControllerStack(cfg)
    loop = [st.step(*r).as_row() for r in rows]
    assert set(cols) == set(ROW_KEYS)
    for k in ROW_KEYS:
        assert cols[k].tolist() == [x[k] for x in loop], k


def test_bad_inputs_raise_one_line_errors() -> None:
    st = ControllerStack(_cfg())
    good = (np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
    with pytest.raises(QuadlogError, match="not finite"):
        st.step(0.0, 0.005, np.array([np.nan, 0, 0]), *good[1:])
    with pytest.raises(QuadlogError, match="negative"):
        st.step(0.0, -0.005, *good)
    assert not st.initialized
    st.step(0.0, 0.005, *good)                 # still usable afterwards
    assert st.initialized


def test_psi_guard_flows_through_the_stack() -> None:
    """Make U_c horizontal along Psi (e_p = e_v = 0, so U = -z - g e3) and check the flag,
    a valid R_d, the thrust axis and a finite torque."""
    cfg = _cfg(cbf=False, psi_d=0.0)
    st = ControllerStack(cfg)
    s_d = cfg.controller.s_d_array
    st.reset(s_d, np.zeros(3), np.eye(3))
    d = st.state.to_dict()
    d["z"] = [-5.0, 0.0, -cfg.vehicle.g]             # U = (5, 0, 0): r3d = -e1 = -Psi
    st.set_state(StackState.from_dict(d))
    out = st.step(0.0, 0.005, s_d, np.zeros(3), np.eye(3), np.zeros(3))
    assert out.psi_guard
    np.testing.assert_allclose(out.U_c, [5.0, 0.0, 0.0], atol=1e-12)
    Rd = out.R_d
    np.testing.assert_allclose(Rd @ Rd.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Rd[:, 2], [-1.0, 0.0, 0.0], atol=1e-12)
    assert np.all(np.isfinite(out.tau)) and out.as_row()["psi_guard"] is True


def test_inputs_of_other_types_and_shapes() -> None:
    cfg = _cfg()
    rows = BENCH.record_inputs(cfg, 10)
    a, b = ControllerStack(cfg), ControllerStack(cfg)
    for t, dt, s, e_v, R, Om in rows:
        ra = a.step(t, dt, s, e_v, R, Om).as_row()
        rb = b.step(t, dt, list(s), tuple(e_v), R.tolist(), Om.reshape(3, 1))
        assert ra == rb.as_row()
    with pytest.raises(ValueError, match="3-vector"):
        a.step(1.0, 0.005, np.zeros(4), np.zeros(3), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="3x3"):
        a.step(1.0, 0.005, np.zeros(3), np.zeros(3), np.eye(4), np.zeros(3))


def test_random_inputs_give_finite_consistent_outputs() -> None:
    """Any finite input, including upside-down attitudes and large rates: finite outputs,
    R_d a rotation, |e_R| <= pi, the CBF constraint satisfied when feasible."""
    rng = np.random.default_rng(11)
    cfg = _cfg()
    c = cfg.controller
    st = ControllerStack(cfg)
    t = 0.0
    for k in range(2000):
        s = rng.uniform(-5, 5, 3)
        e_v = rng.uniform(-5, 5, 3)
        R = _exp(rng.uniform(-1, 1, 3) * math.pi / math.sqrt(3))
        Om = rng.uniform(-20, 20, 3)
        if k % 500 == 0:
            st.reset(s, e_v, R, t=t)
        out = st.step(t, 0.005, s, e_v, R, Om)
        t += 0.005
        row = out.as_row()
        assert all(math.isfinite(v) for k_, v in row.items() if k_ != "qp_status")
        Rd = out.R_d
        np.testing.assert_allclose(Rd @ Rd.T, np.eye(3), atol=1e-9)
        assert np.linalg.norm(out.e_R) <= math.pi + 1e-9
        assert out.f == pytest.approx(-cfg.vehicle.m * out.U_c @ R[:, 2], rel=1e-12, abs=1e-12)
        if out.qp_status == "solved":
            assert out.qp_slack >= -1e-9 * (1 + abs(out.qp_slack))
        assert out.M_b_tight <= out.M_b + 1e-12
        assert out.h == pytest.approx(s[2] ** 2 - c.gamma**2)


@pytest.mark.parametrize("scheme", ["euler", "exact"])
def test_observer_can_be_driven_by_an_applied_command(scheme: str) -> None:
    """U_applied replaces U_c in the observer update (13) only."""
    cfg = _cfg(scheme=scheme)
    c, g = cfg.controller, cfg.vehicle.g
    rows = BENCH.record_inputs(cfg, 40)
    a, b = ControllerStack(cfg), ControllerStack(cfg)
    for r in rows[:20]:
        oa = a.step(*r)
        ob = b.step(*r, U_applied=oa.U_c)              # the same command: identical
        assert oa.as_row() == ob.as_row()
    assert a.state == b.state
    t, dt, s, e_v, R, Om = rows[20]
    U_app = np.array([0.5, -0.2, -9.0])
    z0 = a.state.z
    oa = a.step(t, dt, s, e_v, R, Om, U_applied=U_app)
    w = U_app + g * E3 + c.alpha * np.asarray(e_v)
    expect = (z0 - dt * c.alpha * (w + z0) if scheme == "euler"
              else -w + (z0 + w) * math.exp(-c.alpha * dt))
    np.testing.assert_allclose(a.state.z, expect, rtol=1e-13, atol=1e-13)
    ob = b.step(t, dt, s, e_v, R, Om)
    assert oa.as_row() == ob.as_row()                  # this step's outputs do not change
    assert not np.array_equal(a.state.z, b.state.z)
    np.testing.assert_array_equal(a.state.x1, b.state.x1)
