"""The simulator's compiled event loop (quadlog.sim.loop): where it hands data to Python, the
draws made before it (the same values as the models' one-at-a-time draws), and the log it
writes in bulk (the per-message path's order)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.sim import get_scenario
from quadlog.sim.runner import simulate, simulate_to_log


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    import quadlog.sim.loop as L

    codes: list[int] = []
    real = L.run

    def run(*a: Any) -> tuple[int, int]:
        out = real(*a)
        codes.append(int(out[0]))
        return out
    monkeypatch.setattr(L, "run", run)
    return codes


def test_noisy_truth_without_frames_runs_in_compiled_segments(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """No camera, noisy-truth estimate: one compiled call per 1 s segment, none per event
    (the loop returns to Python only between segments, to hand the log its rows)."""
    import quadlog.sim.loop as L

    sc = get_scenario("sim_b").with_overrides(
        {"duration_s": 1.0, "sensors": {"estimator": "noisy_truth",
                                        "camera": {"enabled": False}}})
    codes = _counting(monkeypatch)
    res = simulate(sc)
    assert len(res.f) == 501 and codes == [L.DONE] * 2  # [0, 1), [1, 2)


def test_camera_frames_and_vision_estimates_call_back(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the camera each frame is handed to Python once; the vision estimator is asked at
    each control step it could estimate."""
    import quadlog.sim.loop as L

    sc = get_scenario("landing_flyable").with_overrides({"duration_s": 0.5})
    codes = _counting(monkeypatch)
    simulate(sc, estimator="noisy_truth", render_frames=True)
    assert L.NEED_FRAME not in codes  # no sink and no vision: the frames feed nothing
    codes.clear()
    res = simulate(sc)  # vision
    assert codes.count(L.NEED_FRAME) == res.counts["frames"] + res.counts["frames_lost"] > 0
    assert codes.count(L.NEED_ESTIMATE) >= len(res.f)
    assert L.NEED_STACK not in codes


def test_stamp_model_many_is_its_stamps_in_turn() -> None:
    from quadlog.sim.scenario import Recording
    from quadlog.sim.sensors import StampModel

    t = np.arange(0, 2_000_000_000, 2_500_000, dtype=np.int64)
    for rec in (Recording(), Recording(jitter_s=0.001, drop_prob=0.2, clock_offset_s=0.3)):
        a = StampModel(rec, np.random.default_rng(3))
        b = StampModel(rec, np.random.default_rng(3))
        st, lg, ok = a.many(t, offset=True)
        one = [b.stamps(int(x), offset=True) for x in t]
        assert ok.tolist() == [o is not None for o in one]
        assert [(int(s), int(g)) for s, g in zip(st[ok], lg[ok], strict=True)] == [
            o for o in one if o is not None]


def test_noisy_truth_noise_rows_are_its_estimates_in_turn() -> None:
    from quadlog.sim.scenario import NoisyTruth
    from quadlog.sim.sensors import NoisyTruthEstimator

    for corr in (0.3, 0.0):
        cfg = NoisyTruth(correlation_s=corr)
        a = NoisyTruthEstimator(cfg, np.random.default_rng(5), 0.002)
        b = NoisyTruthEstimator(cfg, np.random.default_rng(5), 0.002)
        rows = a.noise(700)
        one = np.array([np.concatenate(b.estimate([0.0] * 3, [0.0] * 3)) for _ in range(700)])
        assert np.array_equal(rows, one)


def test_log_is_the_per_message_order(tmp_path: Path) -> None:
    """The bulk-written log holds, per topic, the messages in stamp order (ROS1 header seq
    counting up, as the per-message path numbered them), every stream complete, and log
    times non-decreasing (nothing later than the reorder window)."""
    from mcap.reader import make_reader

    sc = get_scenario("sim_b_flyable").with_overrides(
        {"duration_s": 0.6, "recording": {"jitter_s": 0.0005, "drop_prob": 0.05}})
    res, stats = simulate_to_log(sc, tmp_path / "s.mcap", images="none",
                                 estimator="noisy_truth")
    assert stats.late == 0
    with (tmp_path / "s.mcap").open("rb") as fh:
        msgs = [(c.topic, m.log_time, m.sequence)
                for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]
    logs = [m[1] for m in msgs]
    assert logs == sorted(logs)
    seqs: dict[str, list[int]] = {}
    for topic, _, seq in msgs:
        seqs.setdefault(topic, []).append(seq)
    assert all(v == list(range(len(v))) for v in seqs.values())
    assert len(seqs["/controller/command"]) == len(res.f) == res.counts["commands"]
    assert len(seqs["/sim/controller/state"]) == len(res.f)
    assert len(seqs["/imu/data"]) == res.counts["imu"]
