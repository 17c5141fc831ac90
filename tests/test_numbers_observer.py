"""The observer-bound figures: edge-aware eta_f from mocap, interpolated eta_f from truth, and
the bound's constants measured beside the assumed ones.

Findings: eta_f rebuilt from mocap was off by up to 0.81 m/s^2 in the first and last 0.5 s
(the centred window runs off the edges); eta_f from /sim/eta_f was held (ZOH), off by up to
0.036 m/s^2; the constants eta_err0_bound = 4 and eta_dot_bound = 5 were never checked.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from quadlog.config import load_config
from quadlog.metrics.observer import measured_constants, observer_summary, reconstruct_eta_f
from quadlog.metrics.verdicts import observer_verdict
from quadlog.replay.truth import Truth

NS = 1_000_000_000


def _eta_true(t):
    return np.column_stack([np.cos(3 * t), np.sin(2 * t), 0.5 * np.cos(t)])


def test_mocap_reconstruction_drops_the_edges():
    m, g = 1.5, 9.81
    t = np.arange(0, 4, 0.002)
    # e_v' = U_applied + g e3 + eta_f with U_applied = -(f/m) e3 (level attitude)
    f = 14.0 + np.sin(t)
    eta = _eta_true(t)
    acc = eta.copy()
    acc[:, 2] += g - f / m
    # integrate e_v' exactly enough (trapezoid on a fine grid)
    ev = np.vstack([np.zeros(3), np.cumsum(0.5 * (acc[1:] + acc[:-1]) * 0.002, axis=0)])
    R = np.tile(np.eye(3), (t.size, 1, 1))
    rec = reconstruct_eta_f(t, ev, f, R, m, g, 0.2)
    edge = (t < 0.1) | (t > t[-1] - 0.1)
    assert np.isnan(rec[edge]).all()
    # inside, the window's mean of eta_f: error O(window^2 eta'') ~ 9 * 0.2^2 / 24 = 0.015
    err = np.linalg.norm(rec[~edge] - eta[~edge], axis=1)
    assert err.max() < 0.05
    raw = reconstruct_eta_f(t, ev, f, R, m, g, 0.2, drop_edges=False)
    assert np.linalg.norm(raw[edge] - eta[edge], axis=1).max() > 0.1  # the one-sided bias


class _TruthReads:
    def __init__(self):
        t = np.arange(0, 3, 0.01)  # 100 Hz like the simulator
        self.t = t
        self.ns = (1_700_000_000 * NS + np.round(t * NS)).astype(np.int64)

    def read(self, role, stamps="header"):
        if role == "truth_eta_f":
            return SimpleNamespace(stamp_ns=self.ns, log_ns=self.ns, v=_eta_true(self.t))
        p = np.column_stack([self.t, 0 * self.t, -1 + 0 * self.t])
        return SimpleNamespace(stamp_ns=self.ns, log_ns=self.ns, p=p, v=np.zeros_like(p))


def test_truth_eta_f_is_interpolated_not_held():
    reads = _TruthReads()
    roles = {"truth_vehicle": "/v", "truth_target": "/t", "truth_eta_f": "/sim/eta_f"}
    tr = Truth(reads, roles, load_config(), "header", int(reads.ns[0]), has_cmd=True)
    q = reads.ns[0] + np.arange(10, 1400) * 2_000_000  # 500 Hz steps
    rows = {"stamp_ns": q, "t_s": (q - q[0]) * 1e-9, "s_z": np.full(q.size, -1.0)}
    for a in "xyz":
        rows[f"eta_hat_{a}"] = np.zeros(q.size)
    cols = tr.columns(rows)
    got = np.column_stack([cols[f"eta_f_true_{a}"] for a in "xyz"])
    exact = _eta_true((q - reads.ns[0]) * 1e-9)
    # linear interpolation of a 100 Hz sample: error <= h^2/8 |eta''| = 1.1e-4; ZOH: 0.03
    assert np.abs(got - exact).max() < 2e-4


def test_measured_constants_beside_the_assumed_ones():
    t = np.arange(0, 2, 0.002)
    eta_f = _eta_true(t) * 3  # ||d eta_f/dt|| up to ~10.9 m/s^3 > the assumed 5
    rate = 3 * np.column_stack([-3 * np.sin(3 * t), 2 * np.cos(2 * t), -0.5 * np.sin(t)])
    eta2 = float(np.linalg.norm(rate, axis=1).max())
    eta_hat = np.zeros_like(eta_f)
    mc = measured_constants(t, eta_f, eta_hat)
    assert mc["E0"] == pytest.approx(np.linalg.norm(eta_f[0]))
    assert mc["eta2"] == pytest.approx(eta2, rel=0.01)
    err = eta_f - eta_hat
    e = np.linalg.norm(err, axis=1)
    big = np.full(t.size, 1e3)  # a bound nothing exceeds: the verdict passes on the assumption
    d = observer_summary(t, eta_hat, eta_f, big, big, "truth", alpha=10.0,
                         assumed={"E0": 4.0, "eta2": 5.0})
    assert d["measured_constants"]["eta2"] == pytest.approx(eta2, rel=0.01)
    assert d["measured_constants"]["max_error_over_bound"] is not None
    v = observer_verdict(d)
    assert v["status"] == "pass-assumed" and "assumed eta2" in v["detail"]
    assert e.max() > 0
    d = observer_summary(t, eta_hat, eta_f, big, big, "mocap", alpha=10.0,
                         assumed={"E0": 4.0, "eta2": 5.0})
    assert d["measured_constants"]["eta2"] is None
    assert "third derivative" in d["measured_constants"]["source"]


def test_a_failing_bound_on_an_estimate_says_why_in_one_line():
    d = {"eta_f_source": "truth", "bound_violations": 422, "max_error_over_bound": 1.61,
         "e_v_from": "the vision estimate"}
    v = observer_verdict(d)
    assert v["status"] == "fail" and "not the exact e_v (15)-(20) assume" in v["detail"]
