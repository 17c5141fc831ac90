"""What "true" is, said where the figures come from: summary.safety.true_source names the source
of the truth columns (replay.truth.Truth takes the simulator's truth only when it has both
bodies, else mocap of both). Finding: with the vehicle's simulator truth but not the target's,
the truth columns were mocap while true_source said "simulator truth" (and replay.mcap's pose
metadata with it)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def landing(tmp_path_factory):
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path_factory.mktemp("true_source") / "land.mcap"
    simulate_to_log(get_scenario("landing").replace(duration_s=2.0), path, fmt="mcap",
                    images="none")
    return path


def test_both_bodies_simulated_is_simulator_truth(landing):
    from quadlog.replay import replay

    r = replay(landing, state_source="logged", report=False, overlay=False)
    assert r.summary.safety["true_source"] == "simulator truth"


def _without(src, dst, topic: str) -> None:
    """A copy of the MCAP ``src`` without ``topic`` (records copied as they are)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        rd = make_reader(fi)
        w = Writer(fo)
        w.start(profile="ros2", library="test")
        schemas: dict[int, int] = {}
        chans: dict[int, int] = {}
        for sch, ch, msg in rd.iter_messages():
            if ch.topic == topic:
                continue
            if ch.id not in chans:
                if sch.id not in schemas:
                    schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                chans[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                  schemas[sch.id], dict(ch.metadata))
            w.add_message(chans[ch.id], msg.log_time, msg.data, msg.publish_time,
                          msg.sequence)
        w.finish()


def test_the_targets_truth_missing_makes_the_truth_mocap_and_says_so(landing, tmp_path):
    from quadlog.replay import replay

    path = tmp_path / "no_target_truth.mcap"
    _without(landing, path, "/sim/target/odom")
    r = replay(path, state_source="logged", report=False, overlay=False)
    assert r.summary.safety["true_source"] == "mocap"
    assert r.summary.safety["min_clearance_true_m"] is not None
