"""Coverage against the flight, not the replayed steps.

Finding: when the command and estimator streams stopped after 0.8 s of a 4 s flight that
entered the collision radius, the replay ran 75 of 395 steps, reported coverage share 1.0,
safety "pass" (+0.083 m where the full truth says -0.335 m), exited 0, and `quadlog check`
said complete; the same after `--recover` skipped a chunk. Each stream a verdict needs is now
measured over the analysis window from its own rate and span."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.cli.main import run
from quadlog.metrics.coverage import apply_stream_coverage, stream_coverage

CUT_S = 0.8


def test_stream_coverage_rules() -> None:
    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    full = stream_coverage(t, 0.0, 4.0, "commands")
    assert full["share"] == pytest.approx(1.0) and full["reason"] == ""
    cut = stream_coverage(t[t <= CUT_S], 0.0, 4.0, "commands")
    assert cut["share"] == pytest.approx(81 / 401, rel=1e-6)
    assert cut["reason"] == "commands end at 0.80 s of 0.00-4.00 s"
    gap = stream_coverage(t[(t < 1.0) | (t > 2.5)], 0.0, 4.0, "commands")
    assert gap["share"] < 0.7 and "gaps" in gap["reason"]
    late = stream_coverage(t[t > 1.0], 0.0, 4.0, "imu")
    assert late["reason"].startswith("imu start at 1.01 s of")
    v = {"safety": {"status": "pass", "detail": "minimum clearance 0.08 m"},
         "tracking_converged": {"status": "fail", "detail": "does not settle"},
         "observer_bound": {"status": "n/a", "detail": "no eta_f"},
         "overall": {"status": "pass", "detail": ""}}
    out, why = apply_stream_coverage(v, {"commands": cut, "truth": full}, 0.9)
    assert out["safety"]["status"] == "partial"
    assert out["safety"]["detail"].startswith("n/a (partial: commands end at 0.80 s of 0.00-4.00 "
                                              "s) minimum clearance")
    assert out["tracking_converged"]["status"] == "fail"
    assert out["observer_bound"]["status"] == "n/a"
    assert out["overall"]["status"] == "fail" and why == ["commands end at 0.80 s of 0.00-4.00 s"]


class _CutSink:
    """A LogWriter whose command and estimator streams stop after CUT_S (a recorder that lost
    them), everything else kept."""

    def __init__(self, w: Any, t0_ns: int) -> None:
        self.w, self.cut = w, t0_ns + int(CUT_S * 1e9)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.w, name)

    def _cut(self, encode: Any, stamp_ns: Any, *a: Any, log_ns: Any = None) -> Any:
        import dataclasses

        import numpy as np

        keep = np.flatnonzero(np.asarray(stamp_ns) <= self.cut)
        enc = encode(np.asarray(stamp_ns)[keep], *(np.asarray(x)[keep] for x in a),
                     log_ns=None if log_ns is None else np.asarray(log_ns)[keep])
        return dataclasses.replace(enc, kept=keep)  # the rows kept: their push-order keys

    def encode_command(self, stamp_ns: Any, *a: Any, log_ns: Any = None) -> Any:
        return self._cut(self.w.encode_command, stamp_ns, *a, log_ns=log_ns)

    def encode_relative_state(self, stamp_ns: Any, *a: Any, log_ns: Any = None) -> Any:
        return self._cut(self.w.encode_relative_state, stamp_ns, *a, log_ns=log_ns)


def _flight(path: Path, cut: bool, **writer: Any) -> Path:
    """4 s of the CBF-off landing (it enters the collision radius), noisy-truth estimate."""
    from quadlog.bagio import LogWriter
    from quadlog.config import to_toml
    from quadlog.sim import get_scenario, simulate

    sc = get_scenario("landing_cbf_off").with_overrides(
        {"duration_s": 4.0, "rates": {"control_hz": 100.0},
         "sensors": {"estimator": "noisy_truth", "camera": {"enabled": False}}})
    t0 = int(round(sc.recording.start_time_s * 1e9))
    with LogWriter(path, fmt="mcap", **writer) as w:
        w.generic("/sim/config", "std_msgs/msg/String", {"data": to_toml(sc.config)},
                  stamp_ns=t0)
        res = simulate(sc, sink=_CutSink(w, t0) if cut else w)
    assert res.clearance_true_m.min() < -0.1  # the full truth enters the radius
    return path


@pytest.fixture(scope="module")
def cut_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _flight(tmp_path_factory.mktemp("cut") / "cut.mcap", cut=True)


def test_streams_that_stop_early_are_partial(cut_log: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert run(["replay", str(cut_log), "-s", "logged", "-q", "-o", str(out), "--no-report",
                "--no-overlay"]) == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    cov = d["coverage"]
    assert cov["share"] == 1.0  # every step the commands allowed was replayed ...
    c = cov["streams"]["commands"]
    assert c["share"] < 0.25 and c["last_s"] == pytest.approx(CUT_S, abs=0.02)
    assert "commands end at 0.80 s of 0.00-4.00 s" in cov["partial"]
    st = {k: v["status"] for k, v in d["verdicts"].items()}
    assert "pass" not in st.values(), st  # ... but no verdict passes on them
    assert st["safety"] == "partial"
    assert d["verdicts"]["safety"]["detail"].startswith("n/a (partial: commands end at 0.80 s")
    assert any(w.startswith("partial: commands end at 0.80 s") for w in d["warnings"])
    # quadlog check says partial (exit 1)
    assert run(["check", str(out)]) == 1
    text = capsys.readouterr()
    assert "partial" in text.out + text.err and "commands end at 0.80 s" in text.out + text.err


def test_batch_row_of_a_cut_log_is_partial(cut_log: Path, tmp_path: Path) -> None:
    from quadlog.bagio import open_log
    from quadlog.batch.executor import ReplayTask, run_replay_task
    from quadlog.replay.configs import resolve_config

    with open_log(cut_log) as lg:
        cfg, _notes = resolve_config(lg, cut_log, None)
    t = ReplayTask(task_id="cut", log_path=str(cut_log), config=cfg, state_source="logged",
                   out_dir=str(tmp_path / "b"))
    res = run_replay_task(t)
    assert res.status == "partial" and "commands end at 0.80 s" in res.reason


def test_a_chunk_skipped_by_recover_is_partial(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    # chunks of about a second of flight: the one damaged loses about a quarter of it
    good = _flight(tmp_path / "ok.mcap", cut=False, chunk_size=320 * 1024)
    data = bytearray(good.read_bytes())
    data[int(0.4 * len(data))] ^= 0xFF  # inside a compressed chunk, 40 % in
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "o"
    assert run(["replay", str(bad), "-s", "logged", "-q", "-o", str(out), "--no-report",
                "--no-overlay"]) == 2  # damaged: --recover needed
    capsys.readouterr()
    run(["replay", str(bad), "-s", "logged", "-q", "-o", str(out), "--no-report",
         "--no-overlay", "--recover"])
    d = json.loads((out / "summary.json").read_text())
    streams = d["coverage"]["streams"]
    assert min(s["share"] for s in streams.values()) < 0.9, streams
    assert d["coverage"]["partial"]
    assert "pass" not in {v["status"] for v in d["verdicts"].values()}
    assert run(["check", str(out)]) == 1
