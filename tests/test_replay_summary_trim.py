"""The replay's summary and setup, trimmed (profile of a 60 s logged replay at 200 Hz):

- the observer bounds over the trace column run in one compiled loop of the controller's own
  (20) and tight-bound functions, the figures those of the Python functions to the bit (a
  Python call per step was 0.17 s of the summary under the profiler);
- the CBF status counts by np.unique, not a Counter over per-step strings;
- the raw IMU's spectra (report.html only) are not computed when no report is written (12 %
  of the in-memory replay's time)."""

from __future__ import annotations

import numpy as np

from quadlog.controllers.observer import M_b_paper, M_b_tight
from quadlog.metrics.observer import bounds_with
from quadlog.metrics.safety import cbf_activity


def test_bounds_with_equal_the_controllers_functions_to_the_bit():
    rng = np.random.default_rng(3)
    t = np.concatenate([[2.0], 2.0 + np.cumsum(rng.uniform(0, 0.02, 5000)), [1.0]])
    for alpha, eta2, E0 in ((3.0, 2.0, 1.5), (0.7, 10.0, 0.1), (12.0, 0.01, 30.0)):
        a, b = bounds_with(t, alpha, eta2, E0)
        tt = (t - t[0]).tolist()
        assert a.tolist() == [M_b_paper(x, alpha, eta2, E0) for x in tt]
        assert b.tolist() == [M_b_tight(x, alpha, eta2, E0) for x in tt]
    a, b = bounds_with(np.zeros(0), 3.0, 2.0, 1.5)
    assert a.size == b.size == 0


def test_cbf_status_counts_are_sorted_text_counts():
    st = np.array(["solved", "off", "solved", "infeasible", "solved"], dtype=object)
    z = np.zeros((5, 3))
    out = cbf_activity(np.zeros(5, bool), z, z, np.zeros(5), st, np.zeros(5))
    assert out["qp_status_counts"] == {"infeasible": 1, "off": 1, "solved": 3}
    assert list(out["qp_status_counts"]) == ["infeasible", "off", "solved"]
    assert cbf_activity(np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                        np.zeros(0, dtype=object), np.zeros(0))["qp_status_counts"] == {}


def test_the_imu_spectra_are_computed_only_for_a_report(monkeypatch, tmp_path):
    from pathlib import Path

    import pytest

    import quadlog.report.spectra as spectra
    from quadlog.replay import replay

    log = Path(__file__).resolve().parents[1] / "data_samples" / "landing_flyable_cbf_on.mcap"
    if not log.exists() or log.stat().st_size < 1000:
        pytest.skip("data_samples not present")
    calls = {"n": 0}
    real = spectra.imu_extras

    def counting(*a, **k):  # noqa: ANN002, ANN003, ANN202
        calls["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(spectra, "imu_extras", counting)
    replay(log, state_source="logged", report=False, overlay=False)
    replay(log, state_source="logged", out_dir=tmp_path / "a", report=False, overlay=False)
    assert calls["n"] == 0
    r = replay(log, state_source="logged", out_dir=tmp_path / "b", overlay=False)
    assert calls["n"] == 1 and "report" in r.files
