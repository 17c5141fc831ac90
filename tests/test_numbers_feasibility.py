"""Physical feasibility of commands and divergence of open-loop replays.

Findings: non-logged replays of a changed or differently estimated controller gave torque
RMSEs of 1e3-1e4 N m and the verdict called it "integrator drift is expected"; the bundled
sample's logged torques reach +-100 N m on a 1.5 kg quadrotor with 8 N motors, and a
value-mutated log gave a thrust RMSE of 2.4e151 N, all reported as plausible.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlog.config import load_config
from quadlog.metrics.feasibility import (
    first_persistent,
    hover_authority,
    motor_thrusts,
    state_bounds,
    state_divergence,
    torque_authority,
    wrench_feasibility,
)
from quadlog.metrics.verdicts import commands_verdict, plausibility_verdict, verdicts
from quadlog.sim.plant import QuadXMixer


@pytest.fixture(scope="module")
def mixer():
    return QuadXMixer(load_config(None).vehicle)


def test_authority_is_coupled_not_per_axis(mixer):
    # hover: each motor at m g / 4 = 3.68 N, a = L / sqrt(2); about x two motors rise and two
    # fall by up to 3.68 N: tau_x = 4 a 3.68 = 2.60 N m; about the diagonal only the two
    # motors off the diagonal act: 2 * sqrt(2) a * 3.68 / ... = 1.84 N m
    a = 0.25 / math.sqrt(2)
    h = hover_authority(1.5, 9.81, mixer.A, mixer.t_max)
    assert h["x"] == pytest.approx(4 * a * 1.5 * 9.81 / 4, rel=1e-12)
    assert h["x"] == pytest.approx(2.60, abs=0.01)
    assert h["xy_diagonal"] == pytest.approx(1.84, abs=0.01)
    assert h["xy_diagonal"] < h["x"]


def test_authority_agrees_with_the_mixer_inverse(mixer):
    rng = np.random.default_rng(0)
    f = rng.uniform(0, 32, 200)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    k = torque_authority(f, d, mixer.A, mixer.t_max)
    for fi, di, ki in zip(f, d, k, strict=True):
        T_in = motor_thrusts(np.array([fi]), (0.999 * ki * di)[None], mixer.A)[0]
        T_out = motor_thrusts(np.array([fi]), (1.001 * ki * di)[None], mixer.A)[0]
        assert T_in.min() >= -1e-9 and T_in.max() <= mixer.t_max + 1e-9
        assert T_out.min() < 0 or T_out.max() > mixer.t_max


def test_feasible_and_implausible_commands(mixer):
    t = np.arange(100) * 0.01
    hover = wrench_feasibility(t, np.full(100, 14.7), np.zeros((100, 3)), mixer.A, mixer.t_max)
    assert hover["plausible"] and hover["outside_steps"] == 0
    tau = np.zeros((100, 3))
    tau[:, 0] = 100.0  # the sample's +-100 N m
    big = wrench_feasibility(t, np.full(100, 14.7), tau, mixer.A, mixer.t_max)
    assert not big["plausible"] and big["far_outside_share"] == 1.0
    mutated = np.full(100, 14.7)
    mutated[10:20] = 2.4e151
    m = wrench_feasibility(t, mutated, np.zeros((100, 3)), mixer.A, mixer.t_max)
    assert not m["plausible"] and m["absurd_steps"] == 10 and m["first_far_outside_s"] == 0.1
    neg = wrench_feasibility(t, np.full(100, -1.0), np.zeros((100, 3)), mixer.A, mixer.t_max)
    assert neg["negative_thrust_steps"] == 100 and not neg["plausible"]
    v = plausibility_verdict({**big, "of": "the log's commands",
                              "hover_authority_Nm": hover_authority(1.5, 9.81, mixer.A, 8.0)})
    assert v["status"] == "fail" and "implausible" in v["detail"]
    assert any("2.6 N m" in x for x in v["details"])


def test_persistence_window():
    t = np.arange(10) * 0.1
    bad = np.array([0, 1, 0, 0, 1, 1, 1, 0, 0, 0], bool)
    assert first_persistent(t, bad, 0.15) == pytest.approx(0.4)
    assert first_persistent(t, bad, 0.5) is None
    bad[-2:] = True  # a run to the end counts whatever its length
    assert first_persistent(t, bad, 0.5) == pytest.approx(0.8)


def test_divergence_is_a_verdict_of_its_own(mixer):
    b = state_bounds(1.5, 9.81, 0.0756, mixer.A, mixer.t_max)
    t = np.arange(1000) * 0.002
    vt = np.zeros((1000, 3))
    vt[:, 0] = np.exp(t * 5)  # grows past 10x the authority
    div = state_divergence(t, {"V_T_Nm": vt, "eta_hat_m_s2": np.ones((1000, 3))},
                           {k: b[k] for k in ("V_T_Nm", "eta_hat_m_s2")})
    assert div["diverged"] and div["state"] == "V_T_Nm"
    assert div["t_s"] == pytest.approx(math.log(b["V_T_Nm"]) / 5, abs=0.003)
    cmd = {"present": True, "n_compared": 1000,
           "thrust": {"rmse_N": 1.9, "rms_N": 15.0},
           "torque": {"rmse_Nm": [1e3, 1.5e3, 30.0], "rms_norm_Nm": 40.0,
                      "norm_rmse_Nm": 1.8e3}}
    v = commands_verdict(cmd, 0.05, 0.01, "vision", rel_tol=1e-6, divergence=div)
    assert v["status"] == "diverged" and v["detail"].startswith("diverged at t = ")
    assert "drift is expected" not in v["detail"]
    # in logged mode the states are the onboard ones: no divergence verdict
    assert commands_verdict(cmd, 0.05, 0.01, "logged", rel_tol=1e-6,
                            divergence=div)["status"] == "fail"
    s = {"commands": cmd, "state_source": "vision", "divergence": div}
    assert verdicts(s, gamma=0.7, thrust_tol_N=0.05, torque_tol_Nm=0.01, settle_band_m=0.1,
                    command_rel_tol=1e-6)["overall"]["status"] == "fail"


def test_sample_is_flagged_implausible_and_still_exits_0(tmp_path):
    from pathlib import Path

    from typer.testing import CliRunner

    from quadlog.cli.main import app

    sample = Path(__file__).resolve().parents[1] / "data_samples" / "landing_cbf_on.mcap"
    if not sample.exists():
        pytest.skip("no bundled sample")
    res = CliRunner().invoke(app, ["replay", str(sample), "-s", "logged", "--out",
                                   str(tmp_path / "o"), "--no-report", "--no-overlay"])
    assert res.exit_code == 0, res.output
    assert "plausibility" in res.output and "implausible" in res.output
