"""batch resolves each log's config as replay does; speed-only keys change no hash or note.

Findings: ``quadlog batch landing_cbf_on.mcap landing_cbf_off.bag -s logged`` replayed both
logs with the defaults instead of their /sim/config and reported commands_match fail with thrust
RMSE 772 N and 1056 N (replay on the same logs: 3e-16 N); every batch vision run warned that
"the replay config differs" because batch sets vision.workers = 1.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from quadlog.config import SPEED_ONLY_KEYS, config_hash, load_config, to_dict

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path_factory.mktemp("batchcfg") / "landing.mcap"
    sc = get_scenario("landing").replace(duration_s=1.0)
    simulate_to_log(sc, path, fmt="mcap", images="none", estimator="noisy_truth")
    return path, sc.config


def test_speed_only_keys_do_not_change_the_hash():
    base = load_config(None)
    assert ("vision", "workers") in SPEED_ONLY_KEYS
    for sec, key in SPEED_ONLY_KEYS:
        other = base.with_overrides({sec: {key: 3}})
        assert to_dict(other)[sec][key] == 3
        assert config_hash(other) == config_hash(base)
    assert config_hash(base.with_overrides({"controller": {"kp": 4.0}})) != config_hash(base)


def test_speed_only_keys_raise_no_config_differs_note(sim_log):
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    path, flown = sim_log
    with open_log(str(path)) as log:
        _, notes = resolve_config(log, path, flown.with_overrides({"vision": {"workers": 1}}))
        assert not any("differs" in n for n in notes), notes
        _, notes = resolve_config(log, path, flown.with_overrides({"controller": {"kp": 4.0}}))
        assert any("differs" in n and "controller.kp" in n for n in notes)


def test_batch_plans_each_log_with_its_embedded_config(sim_log, tmp_path):
    from quadlog.batch import plan_tasks
    from quadlog.batch.pipeline import adhoc_pipeline

    path, flown = sim_log
    tasks = plan_tasks(adhoc_pipeline([path], out_dir=tmp_path, state_sources=["logged"]))
    assert len(tasks) == 1
    assert config_hash(tasks[0].config) == config_hash(flown)
    assert config_hash(tasks[0].config) != config_hash(load_config(None))
    assert tasks[0].config_source == "/sim/config"


def test_batch_logged_replay_of_the_samples_matches_and_shows_the_config(tmp_path):
    from quadlog.batch import run_batch
    from quadlog.batch.pipeline import adhoc_pipeline

    logs = [SAMPLES / "landing_cbf_on.mcap"]
    if not logs[0].exists():
        pytest.skip("no bundled sample")
    res = run_batch(adhoc_pipeline(logs, out_dir=tmp_path, state_sources=["logged"]),
                    workers=1)
    row = res.rows[0]
    assert row["commands_match"] == "pass", row
    assert row["config"] == "/sim/config"
    assert not any("differs" in w for w in res.results[0].summary["warnings"])
