"""--resync S: the replayed stack's internal states set to the onboard ones every S seconds.

Finding: long inexact (non-logged) replays integrate their input differences in V_T (36) and
the differentiator (28), so their command figures measure the drift, not the controller.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.errors import UsageError


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path_factory.mktemp("resync") / "sim_b.mcap"
    simulate_to_log(get_scenario("sim_b").replace(duration_s=3.0), path, fmt="mcap",
                    images="none")
    return path


def test_the_simulator_logs_the_state_before_each_command(sim_log):
    """Stepping a fresh stack from each logged state with the logged inputs gives the logged
    command: the states are the ones that produced it."""
    from quadlog.replay import replay

    r = replay(sim_log, state_source="logged", report=False, overlay=False, resync_s=0.002)
    c = r.summary.commands
    assert c["resync"]["n"] >= 1400  # (almost) every step
    assert c["thrust"]["rmse_N"] < 1e-12 and max(c["torque"]["rmse_Nm"]) < 1e-10
    assert r.summary.verdicts["commands_match"]["status"] == "pass"


def test_resync_bounds_an_inexact_replay(sim_log):
    from quadlog.replay import replay

    base = replay(sim_log, state_source="detections", report=False, overlay=False)
    rs = replay(sim_log, state_source="detections", report=False, overlay=False, resync_s=0.1)
    assert rs.summary.commands["resync"]["n"] == pytest.approx(30, abs=1)
    # over the whole run (a diverged open-loop replay's summary figures stop at the
    # divergence: commands.up_to_s), the torque error with and without --resync

    def rmse(tr):
        e = tr[["tau_x", "tau_y", "tau_z"]].to_numpy() - tr[
            ["tau_log_x", "tau_log_y", "tau_log_z"]].to_numpy()
        return np.linalg.norm(np.sqrt(np.mean(e * e, axis=0)))

    a, b = rmse(base.traces), rmse(rs.traces)
    assert b < 0.5 * a
    assert any("k-step-ahead" in w for w in rs.summary.warnings)


def test_a_log_without_the_states_is_a_clear_error(tmp_path):
    from pathlib import Path

    from quadlog.replay import replay

    sample = Path(__file__).resolve().parents[1] / "data_samples" / "landing_cbf_on.mcap"
    if not sample.exists():
        pytest.skip("no bundled sample")
    with pytest.raises(UsageError, match="/sim/controller/state"):
        replay(sample, state_source="logged", report=False, overlay=False, resync_s=1.0)
