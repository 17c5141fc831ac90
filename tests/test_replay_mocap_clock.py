"""The replay's mocap clock: the what-if's fit and rule (quadlog.estimation.clock_inputs, the
stages the what-if reconstruction calls, on the same streams and window), reported in
summary.json's ``mocap_clock`` and applied to the mocap truth only when the rule removes it.

A short simulated landing whose mocap (and camera) stamps run +10 ms ahead ([recording]
clock_offset_s) and the same flight without: the replay reads the same fitted offset, to the
bit, as ``quadlog whatif`` on the same log, and removes nothing from the flight without one.
A log the fit cannot use (no IMU, no mocap, too short) replays, its summary saying why.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest


def _flight(tmp: Path, off_s: float) -> Path:
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario

    over: dict[str, Any] = {"duration_s": 4.0, "rates": {"control_hz": 200.0},
                            "sensors": {"estimator": "noisy_truth"},
                            "recording": {"clock_offset_s": off_s}}
    path = tmp / f"landing_{1e3 * off_s:+.0f}ms.mcap"
    simulate_to_log(get_scenario("landing").with_overrides(over), path, images="none", seed=3)
    return path


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[float, Path]:
    tmp = tmp_path_factory.mktemp("replay_clock")
    return {off: _flight(tmp, off) for off in (0.0, 0.010)}


@pytest.fixture(scope="module")
def runs(flights: dict[float, Path], tmp_path_factory: pytest.TempPathFactory
         ) -> dict[float, tuple[dict[str, Any], dict[str, Any]]]:
    from quadlog.replay.api import replay
    from quadlog.whatif.api import whatif

    tmp = tmp_path_factory.mktemp("replay_clock_runs")
    out = {}
    for off, path in flights.items():
        rep = replay(path, state_source="logged", report=False, overlay=False)
        wi = whatif(path, out_dir=tmp / f"wi_{off:g}", reconstruct_only=True, report=False,
                    overlay=False)
        out[off] = (rep.summary.to_dict(), dict(wi.reconstruction))
    return out


@pytest.mark.parametrize("off", [0.0, 0.010])
def test_the_replay_fits_the_mocap_clock_as_whatif_does(
        runs: dict[float, tuple[dict[str, Any], dict[str, Any]]], off: float) -> None:
    summ, rec = runs[off]
    clk = summ["mocap_clock"]
    print(off, clk, rec["mocap_clock_fit_s"], rec["mocap_clock_rule"])
    assert set(clk) >= {"fit_s", "sigma_s", "removed_s", "rule"}
    assert clk["fit_s"] is not None and rec["mocap_clock_fit_s"] is not None
    assert clk["fit_s"] == rec["mocap_clock_fit_s"]  # one fit: the same number
    assert clk["sigma_s"] == rec["mocap_clock_fit_sigma_s"]
    assert clk["removed_s"] == rec["mocap_clock_offset_s"]
    assert clk["rule"].endswith(rec["mocap_clock_rule"])
    # a simulated log's truth columns are the simulator's truth: nothing is shifted there
    assert clk["applied_to"].startswith("nothing")


def test_no_offset_is_removed_on_a_flight_without_one(
        runs: dict[float, tuple[dict[str, Any], dict[str, Any]]]) -> None:
    clk = runs[0.0][0]["mocap_clock"]
    assert clk["removed_s"] == 0.0 and clk["rule"].startswith("not removed")


def test_the_fitted_offset_reads_the_true_one(
        runs: dict[float, tuple[dict[str, Any], dict[str, Any]]]) -> None:
    clk0, clk1 = runs[0.0][0]["mocap_clock"], runs[0.010][0]["mocap_clock"]
    # the same flight, its mocap stamps 10 ms later: the fits differ by the offset
    assert abs((clk1["fit_s"] - clk0["fit_s"]) - 0.010) <= max(0.002, 2 * clk1["sigma_s"])


def test_a_log_without_an_imu_is_not_fitted() -> None:
    from quadlog.replay.clock import replay_clock

    clk, off = replay_clock(None, None, {"mocap_vehicle": "a", "mocap_target": "b",
                                         "command": "c"}, None, None, "header")  # type: ignore
    assert clk == {"fit_s": None, "sigma_s": None, "removed_s": 0.0,
                   "rule": "not fitted (no IMU)"} and off == 0.0


class _Pose:
    def __init__(self, ns: np.ndarray, p: np.ndarray) -> None:
        self.stamp_ns = self.log_ns = ns
        self.p = p


class _Reads:
    def __init__(self, streams: dict[str, Any]) -> None:
        self.streams = streams

    def read(self, role: str, stamps: str | None = None) -> Any:
        return self.streams[role]


def test_the_removed_offset_shifts_the_mocap_truth() -> None:
    """A sample stamped s was taken at s - offset: with the offset removed, the vehicle's mocap
    position at a row's stamp t is the one stamped t + offset."""
    from quadlog.config import Config
    from quadlog.replay.truth import Truth

    ns = np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    t = ns * 1e-9
    pv = np.column_stack([t, 0 * t, 0 * t - 1.0])  # 1 m/s along x
    pt = np.zeros((len(ns), 3))
    reads = _Reads({"mocap_vehicle": _Pose(ns, pv), "mocap_target": _Pose(ns, pt)})
    roles = {"mocap_vehicle": "/v", "mocap_target": "/t"}
    rows = {"stamp_ns": ns[50:60], "t_s": t[50:60], "s_z": np.ones(10), "f": np.ones(10),
            **{f"R_{i}{j}": np.full(10, float(i == j)) for i in range(3) for j in range(3)}}
    cols = {}
    for off in (0.0, 0.02):
        tr = Truth(reads, roles, Config(), "header", 0, False, mocap_offset_s=off)
        assert tr.mode == "mocap"
        cols[off] = tr.columns(rows)["p_vehicle_x"]
    assert np.allclose(cols[0.02] - cols[0.0], 0.02)


@pytest.mark.parametrize("actuators", ["commanded", "mixer"])
def test_the_clock_only_path_is_the_reconstructions_fit(flights: dict[float, Path],
                                                        actuators: str) -> None:
    """fit_mocap_clock (the replay's) and reconstruct (the what-if's) on the same streams and
    window: the same fit to the bit, also through the config's mixer model (vehicle.motor_limits
    on, no applied wrench) and on a window that is not the whole log."""
    import dataclasses

    from quadlog.bagio import open_log
    from quadlog.estimation.clock_inputs import fit_mocap_clock
    from quadlog.replay.configs import resolve_config
    from quadlog.sim.plant import QuadXMixer
    from quadlog.whatif.load import read_streams
    from quadlog.whatif.reconstruct import reconstruct

    with open_log(str(flights[0.010])) as lg:
        cfg, _ = resolve_config(lg, flights[0.010], None)
        streams = read_streams(lg, stamps=cfg.replay.stamps)
    streams.pop("applied", None)
    if actuators == "mixer":
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle,
                                                                   motor_limits=True))
    mixer = QuadXMixer(cfg.vehicle).saturate_all
    for t0, t1 in ((None, None), (0.5, 3.5)):
        rec = reconstruct(streams, cfg, t0_s=t0, t1_s=t1)
        assert rec.sources["applied"].startswith(
            "the config's quad-X mixer" if actuators == "mixer" else "the logged commands")
        fit = fit_mocap_clock(streams, cfg, t0_s=t0, t1_s=t1, mixer=mixer)
        assert fit.measured and rec.mocap_clock_fit_s is not None
        assert fit.offset_s == rec.mocap_clock_fit_s
        assert fit.sigma_s == rec.mocap_clock_fit_sigma_s
        assert fit.removed_s == rec.mocap_clock_offset_s and fit.why == rec.mocap_clock_why


def test_an_accelerometer_that_reads_zero_is_not_fitted(flights: dict[float, Path]) -> None:
    """No accelerometer, no fit: in the replay's words and in the what-if's alike."""
    import dataclasses

    from quadlog.bagio import open_log
    from quadlog.estimation.clock_inputs import fit_mocap_clock
    from quadlog.replay.clock import replay_clock
    from quadlog.replay.configs import resolve_config
    from quadlog.whatif.load import read_streams
    from quadlog.whatif.reconstruct import reconstruct

    with open_log(str(flights[0.0])) as lg:
        cfg, _ = resolve_config(lg, flights[0.0], None)
        streams = read_streams(lg, stamps=cfg.replay.stamps)
    streams["imu"] = dataclasses.replace(streams["imu"],
                                         accel=np.zeros_like(streams["imu"].accel))
    fit = fit_mocap_clock(streams, cfg)
    rec = reconstruct(streams, cfg)
    assert not fit.measured and rec.mocap_clock_fit_s is None
    assert fit.why == rec.mocap_clock_why
    reads = _Reads({"imu": streams["imu"], "command": streams["command"],
                    "mocap_vehicle": streams["mocap_vehicle"]})
    clk, off = replay_clock(None, reads, {"imu": "i", "command": "c", "mocap_vehicle": "v"},
                            cfg, None, "header")
    assert clk["rule"] == "not fitted (no accelerometer)" and off == 0.0


def test_a_log_without_mocap_of_the_vehicle_is_not_fitted() -> None:
    from quadlog.replay.clock import replay_clock

    clk, off = replay_clock(None, None, {"imu": "a", "command": "c"}, None, None,  # type: ignore
                            "header")
    assert clk["fit_s"] is None and clk["rule"] == "not fitted (no mocap of the vehicle)"
    assert off == 0.0


def test_a_short_log_replays_and_says_why_there_is_no_fit(tmp_path: Path) -> None:
    """A 0.3 s landing: too little for the fit (fewer mocap samples than a segment needs);
    the replay runs, summary.json says why, and nothing is shifted."""
    from quadlog.replay.api import replay
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario

    path = tmp_path / "short.mcap"
    over = {"duration_s": 0.3, "rates": {"control_hz": 200.0},
            "sensors": {"estimator": "noisy_truth"}}
    simulate_to_log(get_scenario("landing").with_overrides(over), path, images="none", seed=1)
    summ = replay(path, state_source="logged", report=False, overlay=False).summary.to_dict()
    clk = summ["mocap_clock"]
    assert clk["fit_s"] is None and clk["sigma_s"] is None and clk["removed_s"] == 0.0
    assert clk["rule"].startswith("not fitted (") and "mocap samples" in clk["rule"]
    assert summ["n_steps"] > 0


def test_the_console_and_the_report_say_it_in_one_line() -> None:
    from quadlog.report.fmt import clock_line
    from quadlog.report.sections import _key_figures

    kept = {"fit_s": -0.00055, "sigma_s": 0.00176, "removed_s": 0.0,
            "rule": "not removed: within 3 standard errors", "applied_to": "nothing"}
    removed = {"fit_s": 0.00944, "sigma_s": 0.00175, "removed_s": 0.00944,
               "rule": "removed: significant (5.4 standard errors), plausible and lowering "
                       "the residual", "applied_to": "the mocap truth"}
    assert clock_line(kept) == ("mocap clock: -0.55 +- 1.76 ms against the IMU's clock, not "
                                "removed: within 3 standard errors")
    assert clock_line(removed) == (
        "mocap clock: +9.44 +- 1.75 ms against the IMU's clock, removed from the mocap truth "
        "(significant (5.4 standard errors), plausible and lowering the residual)")
    sim = {**removed, "applied_to": "nothing: the truth columns are the simulator's truth, "
                                    "not mocap"}
    assert clock_line(sim).endswith("; nothing shifted: the truth columns are the simulator's "
                                    "truth, not mocap")
    assert clock_line({"fit_s": None, "sigma_s": None, "removed_s": 0.0,
                       "rule": "not fitted (no IMU)"}) == "mocap clock: not fitted (no IMU)"
    assert clock_line(None) is None
    html = _key_figures({"mocap_clock": removed})
    assert "Mocap clock offset" in html and "9.44 ms" in html
    assert "Mocap clock" not in _key_figures({})


def test_a_mocap_truth_is_put_on_the_imus_clock_when_the_rule_removes_the_offset(
        flights: dict[float, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """The +10 ms flight replayed with its mocap as the truth (the simulator's truth roles
    taken away, as on a real log): the removed offset puts the mocap truth back on the IMU's
    clock, so its positions are nearer the simulator's truth than the same mocap on its own
    stamps (the rule made to keep the offset: nothing shifted, the rule says so)."""
    import quadlog.estimation.mocap_clock as mc
    from quadlog.bagio import open_log
    from quadlog.replay.api import replay

    path = flights[0.010]
    cols = ["p_vehicle_x", "p_vehicle_y", "p_vehicle_z"]
    sim = replay(path, state_source="logged", report=False, overlay=False).traces[cols]

    def mocap_truth() -> tuple[dict[str, Any], Any]:
        with open_log(str(path)) as lg:
            for role in ("truth_vehicle", "truth_target"):
                lg.roles.pop(role, None)
            r = replay(path, log=lg, state_source="logged", report=False, overlay=False)
        return r.summary.to_dict()["mocap_clock"], r.traces[cols]

    clk, shifted = mocap_truth()
    assert clk["removed_s"] == clk["fit_s"] and clk["applied_to"] == "the mocap truth"
    monkeypatch.setattr(mc, "MIN_SIGMAS", 1e9)  # the rule keeps any offset
    kept, as_stamped = mocap_truth()
    assert kept["fit_s"] == clk["fit_s"] and kept["removed_s"] == 0.0
    assert kept["rule"].startswith("not removed") and kept["applied_to"] == "nothing"

    def rms(x: Any) -> float:
        d = (x - sim).to_numpy()
        d = d[np.isfinite(d).all(axis=1)]
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))

    print(f"mocap truth vs the simulator's: {1e3 * rms(as_stamped):.2f} mm on its stamps, "
          f"{1e3 * rms(shifted):.2f} mm with {1e3 * clk['removed_s']:+.2f} ms removed")
    assert rms(shifted) < 0.5 * rms(as_stamped)


def test_a_long_window_is_fitted_on_its_middle_by_both(
        flights: dict[float, Path], runs: dict[float, tuple[dict[str, Any], dict[str, Any]]],
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The fit uses at most MAX_FIT_SPAN_S of the window, its middle (an hour-long window's
    IMU prediction peaked at 2.1 GB): the replay and the what-if bound it alike, so they still
    read the same fit; here the bound is lowered under the 4 s flight to exercise it."""
    from quadlog.estimation import clock_inputs as CI
    from quadlog.replay.api import replay
    from quadlog.whatif.api import whatif

    assert CI.fit_span((0.0, 100.0)) == (0.0, 100.0)
    assert CI.fit_span((0.0, 300.0)) == (90.0, 210.0)
    monkeypatch.setattr(CI, "MAX_FIT_SPAN_S", 2.0)
    from quadlog.whatif import reconstruct as RC

    calls: list[str] = []
    orig = CI.long_window_fit

    def counted(*a: Any, **k: Any) -> Any:
        calls.append("fit")
        return orig(*a, **k)

    # on the IMU around the fit's span only (never the whole stream), in both
    monkeypatch.setattr(CI, "long_window_fit", counted)
    monkeypatch.setattr(RC, "long_window_fit", counted)
    rep = replay(flights[0.010], state_source="logged", report=False, overlay=False)
    wi = whatif(flights[0.010], out_dir=tmp_path / "wi", reconstruct_only=True, report=False,
                overlay=False)
    clk, rec = rep.summary.to_dict()["mocap_clock"], dict(wi.reconstruction)
    assert calls == ["fit", "fit"]
    assert clk["fit_s"] == rec["mocap_clock_fit_s"]
    assert clk["sigma_s"] == rec["mocap_clock_fit_sigma_s"]
    whole = runs[0.010][0]["mocap_clock"]
    assert clk["sigma_s"] > whole["sigma_s"]  # half the samples: a less certain fit
