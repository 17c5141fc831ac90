"""The paper's claims, checked on the simulator (ideal measurements as in the paper's
simulations; noisy_truth estimator; no images). Each flight is short: 8-12 s."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.sim import get_scenario, simulate
from quadlog.sim.compare import IDEAL_SENSORS, compare_sim_c


def _fly(name: str, duration_s: float = 10.0, seed: int = 0):
    sc = get_scenario(name).with_overrides(IDEAL_SENSORS)
    return sc, simulate(sc, duration_s=duration_s, estimator="noisy_truth", seed=seed)


@pytest.fixture(scope="module")
def sim_a():
    return _fly("sim_a")


@pytest.fixture(scope="module")
def sim_b():
    return _fly("sim_b")


def test_cbf_off_enters_the_collision_radius(sim_a) -> None:
    sc, r = sim_a
    gamma = sc.config.controller.gamma
    below = np.abs(r.s_true[:, 2]) < gamma
    assert below.any()
    assert below.mean() > 0.3  # settles inside: s_d asks for 0.5 m < gamma
    assert r.clearance_true_m.min() < -0.1


def test_cbf_on_never_enters_it_on_the_true_state(sim_b) -> None:
    sc, r = sim_b
    assert r.clearance_true_m.min() >= 0.0
    assert r.cbf_active.mean() > 0.2  # and the filter actually worked for it


def test_cbf_on_landing_holds_and_off_enters() -> None:
    _, on = _fly("landing", 8.0)
    _, off = _fly("landing_cbf_off", 8.0)
    assert on.clearance_true_m.min() >= 0.0
    assert off.clearance_true_m.min() < -0.2


def test_tracking_converges(sim_a, sim_b) -> None:
    sc, r = sim_a
    s_d = np.array(sc.config.controller.s_d)
    err = np.linalg.norm(r.s_true - s_d, axis=1)
    assert err[0] > 0.9
    assert err[r.t_s > 8.0].max() < 0.1  # the target's sin 2t heave leaves a few cm
    assert err[-1] < err[0] / 10
    _, rb = sim_b
    # with the CBF on, the horizontal error converges and the altitude rests near gamma
    horiz = np.linalg.norm(rb.s_true[:, :2], axis=1)
    assert horiz[rb.t_s > 8.0].max() < 0.05 and horiz[-1] < horiz[0] / 10
    assert np.abs(rb.s_true[rb.t_s > 8.0, 2]) == pytest.approx(0.72, abs=0.03)


def test_observer_error_stays_within_M_b(sim_a, sim_b) -> None:
    """(20): ||eta_hat - eta_f|| <= M_b(t), and the ERRATA's tighter bound, on the truth."""
    for _, r in (sim_a, sim_b):
        assert np.all(r.e_eta <= r.M_b)
        assert np.all(r.e_eta <= r.M_b_tight)
        assert r.e_eta[-1] < r.e_eta[0]


def test_finding_M_b_ignores_the_coupling_chi_during_attitude_transients() -> None:
    """Finding: (20) is derived for the nominal outer loop (10), without the coupling chi of
    (7). Started from rest while the target already moves at 3 m/s, the attitude loop needs
    ~0.5 s to turn the thrust; meanwhile the observer absorbs chi and its error exceeds M_b.
    After the transient the bound holds again."""
    sc = get_scenario("sim_a").with_overrides(IDEAL_SENSORS).with_overrides(
        {"initial": {"p": [1.0, 0.5, -1.5], "v": [0.0, 0.0, 0.0]}})
    r = simulate(sc, duration_s=4.0, estimator="noisy_truth")
    early, late = r.t_s < 0.5, r.t_s >= 1.0
    assert np.any(r.e_eta[early] > r.M_b[early])
    assert np.all(r.e_eta[late] <= r.M_b[late])


def test_deterministic_per_seed() -> None:
    _, a = _fly("sim_b", 1.0, seed=5)
    _, b = _fly("sim_b", 1.0, seed=5)
    assert np.array_equal(a.f, b.f) and np.array_equal(a.tau, b.tau)


@pytest.mark.slow
def test_sim_c_table_cbf_smoother_and_no_more_energy() -> None:
    """Sim C (Fig. 5): the CBF trajectory is smoother than the APF's at no more energy.
    Holds on our runs (32 s, ideal sensors) for the RMS jerk after the common 2 s attitude
    transient and for int f^2 dt, by small margins (about 2 % and 0.003 %). Findings printed
    by `quadlog simulate compare`: with the APF gain/influence of the config defaults the APF
    run dips a few cm inside the collision radius, the CBF run does not; the CBF's *peak* jerk
    after 2 s is higher than the APF's (6.1 vs 5.5 m/s^3)."""
    c = compare_sim_c("sim_c", seed=0)
    assert c.cbf_smoother
    assert c.cbf_no_more_energy
    assert c.cbf.min_clearance_m >= 0.0
    assert c.cbf.cbf_active_fraction > 0.2 and c.apf.cbf_active_fraction == 0.0
    lines = c.findings()
    clear = [x for x in lines if "collision radius" in x][0]
    assert clear.startswith("does NOT hold") == (c.apf.min_clearance_m < 0)
    # the energies differ by 0.003 %: a tie, called one; the CBF's peak jerk is higher
    assert [x for x in lines if "thrust energy" in x][0].startswith("tie")
    assert [x for x in lines if "peak jerk" in x][0].startswith("does NOT hold")
