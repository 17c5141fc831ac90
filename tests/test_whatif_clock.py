"""The mocap clock fit (quadlog.estimation.mocap_clock) on short simulated landings, and its rule.

A 12 s landing has one 6 s segment's worth of data twice over: the old fit (one segment, the
formal sigma of a residual taken for white) removed -23..+26 ms from stamps without an offset
and read +10 ms as -12 ms. Here one seed of a 12 s landing (the representative case of the
18-case grid of benchmarks/validate_clock_fit.py: 12 s and 20 s, three seeds, no offset /
+10 ms / 5x IMU noise): the fit is within max(3 ms, 2 sigma) of the truth with sigma under
5 ms, and nothing is removed where the truth is 0. The +10 ms case shifts the mocap stamps of
the same flight (what [recording] clock_offset_s does to them), so two simulations serve the
four cases.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.estimation.mocap_clock import (
    MAX_OFFSET_S,
    ClockFit,
    decide,
    segment_length,
)


def _landing(tmp: Path, noise: float, seed: int = 2) -> tuple[dict[str, Any], Any]:
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario
    from quadlog.whatif.load import read_streams

    over: dict[str, Any] = {"duration_s": 12.0, "rates": {"control_hz": 200.0},
                            "sensors": {"estimator": "noisy_truth"}}
    if noise != 1.0:
        over["sensors"]["imu"] = {"accel_noise": 0.05 * noise, "gyro_noise": 0.003 * noise}
    path = tmp / f"landing_{noise:g}.mcap"
    simulate_to_log(get_scenario("landing").with_overrides(over), path, images="none",
                    seed=seed)
    with open_log(path) as lg:
        cfg, _ = resolve_config(lg, path, None)
        return read_streams(lg, stamps=cfg.replay.stamps), cfg


@pytest.fixture(scope="module")
def landings(tmp_path_factory: pytest.TempPathFactory) -> dict[float, tuple[dict[str, Any],
                                                                           Any]]:
    tmp = tmp_path_factory.mktemp("clock")
    return {n: _landing(tmp, n) for n in (1.0, 5.0)}


def _shifted(streams: dict[str, Any], off_s: float) -> dict[str, Any]:
    out = dict(streams)
    for r in ("mocap_vehicle", "mocap_target"):
        s = streams[r]
        out[r] = dataclasses.replace(s, stamp_ns=np.asarray(s.stamp_ns) + int(round(off_s * 1e9)))
    return out


@pytest.mark.parametrize(("noise", "truth_s"), [(1.0, 0.0), (1.0, 0.010), (5.0, 0.0),
                                                (5.0, 0.010)])
def test_a_12_s_landing_cannot_fool_the_clock_fit(
        landings: dict[float, tuple[dict[str, Any], Any]], noise: float, truth_s: float) -> None:
    from quadlog.whatif.reconstruct import reconstruct

    streams, cfg = landings[noise]
    rec = reconstruct(_shifted(streams, truth_s), cfg)
    fit, sig = rec.mocap_clock_fit_s, rec.mocap_clock_fit_sigma_s
    assert fit is not None and sig is not None
    print(f"noise x{noise:g}, truth {1e3 * truth_s:+.0f} ms: {rec.sources['mocap_clock']}")
    assert abs(fit - truth_s) <= max(0.003, 2.0 * sig), (fit, sig)
    assert sig < 0.005
    assert "3 segments" in rec.sources["mocap_clock"]
    if truth_s == 0.0:
        assert rec.mocap_clock_offset_s == 0.0
    elif rec.mocap_clock_offset_s:  # removed: the fitted value, and said
        assert rec.mocap_clock_offset_s == fit
        assert any(a.startswith("mocap clock: +") for a in rec.assumptions)


def test_segments_give_short_logs_three() -> None:
    for span in (6.0, 10.0, 12.0, 18.0, 20.0):
        assert round(span / segment_length(span)) >= 3, span
    assert segment_length(60.0) == 6.0


def test_the_rule_removes_only_a_significant_plausible_offset_that_lowers_the_residual() -> None:
    def rule(off: float, sig: float, span: float = 60.0, lowers: bool = True) -> ClockFit:
        return decide(ClockFit(measured=True, offset_s=off, sigma_s=sig), span, lambda: lowers)

    assert rule(0.02, 0.001).applied
    assert not rule(0.02, 0.0075).applied  # 2.7 sigma
    assert "standard errors" in rule(0.02, 0.0075).why
    assert not rule(0.0015, 0.0001).applied  # below 2 ms
    # a 6.54 s offset on a 6.5 s flight whose streams share a clock: implausible, kept
    big = rule(6.54, 0.01, span=1174.0)
    assert not big.applied and "implausible" in big.why
    assert not rule(MAX_OFFSET_S * 1.01, 0.001, span=1e4).applied
    assert not rule(0.15, 0.001, span=6.5).applied  # > 2 % of the log
    assert rule(0.12, 0.001, span=6.5).applied
    worse = rule(0.02, 0.001, lowers=False)
    assert not worse.applied and "does not lower" in worse.why
    assert rule(0.02, 0.001).removed_s == 0.02 and worse.removed_s == 0.0
