"""The observer-input "auto" rule looks at which estimator flew, not at /sim/config alone.

Finding: Sims A, B and C fly ``noisy_truth``; a replay of sim_b on the vision/detections
pipeline drove the observer with the replayed U_c, as if the replayed estimate were the onboard
one, and reported eta_hat drifting to ~80 m/s^2, a worst observer ratio of 288 and a thrust
RMSE of 30.9 N.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from quadlog.replay.configs import CONFIG_TOPIC, ESTIMATOR_TOPIC, flown_estimator


@pytest.fixture(scope="module")
def sim_b_log(tmp_path_factory):
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path_factory.mktemp("autorule") / "sim_b.mcap"
    sc = get_scenario("sim_b").replace(duration_s=3.0)
    simulate_to_log(sc, path, fmt="mcap", images="none")
    return path


def _fake_log(msgs: dict[str, str]):
    def iter_messages(topic):
        yield 0, SimpleNamespace(data=msgs[topic])
    return SimpleNamespace(topics=dict.fromkeys(msgs), iter_messages=iter_messages)


def test_the_simulator_records_the_estimator(sim_b_log):
    from quadlog.bagio import open_log

    with open_log(str(sim_b_log)) as log:
        assert flown_estimator(log) == ("noisy_truth", ESTIMATOR_TOPIC)


def test_old_logs_use_the_config_comment_or_say_unknown():
    old = _fake_log({CONFIG_TOPIC: "# quadlog simulate: scenario landing (landing.toml), "
                                   "seed 1, estimator vision\n[vehicle]\nm = 1.5\n"})
    assert flown_estimator(old)[0] == "vision"
    bare = _fake_log({CONFIG_TOPIC: "[vehicle]\nm = 1.5\n"})
    est, why = flown_estimator(bare)
    assert est is None and "no record" in why
    real = _fake_log({})
    assert flown_estimator(real)[0] is None


def test_noisy_truth_log_on_detections_drives_the_observer_with_the_applied_command(sim_b_log):
    from quadlog.replay import replay

    r = replay(sim_b_log, state_source="detections", report=False, overlay=False)
    s = r.summary
    assert s.observer["observer_input"] == "logged"
    assert any("noisy_truth estimator" in w for w in s.warnings)
    # the estimate differs from the onboard one only by the estimators' noise: the observer
    # stays within a few times its bound and the thrust within newtons, not 288x / 30 N
    assert s.observer["max_error_over_bound"] < 5
    assert s.commands["thrust"]["rmse_N"] < 5
    eta = r.traces[[f"eta_hat_{a}" for a in "xyz"]].to_numpy()
    assert np.max(np.linalg.norm(eta, axis=1)) < 20
