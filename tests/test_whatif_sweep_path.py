"""The sweep's per-candidate path: the inputs prepared once per ReflightInputs (the same floats
as the plant's own split), the figures from the loop's arrays with no DataFrame built for a
run whose traces are not written (the same figures as from the DataFrame), and the QP status
counts by hash table (the same counts as counting each row's text)."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from whatif_truth import inputs_from_sim

from quadlog.metrics.safety import cbf_activity
from quadlog.sim.plant import QuadPlant
from quadlog.sim.runner import simulate
from quadlog.sim.scenario import get_scenario
from quadlog.whatif.api import whatif
from quadlog.whatif.columns import Columns, LazyFrame, columns_of
from quadlog.whatif.figures import run_figures
from quadlog.whatif.reflight import _prepared, _split_all, reflight


def test_the_split_of_every_stamp_is_the_plants_own_to_the_bit():
    rng = np.random.default_rng(4)
    stamps = np.cumsum(rng.integers(0, 9_000_000, size=3000)).astype(np.int64)
    stamps[500] = stamps[499]  # a stamp that is not ahead: no sub-step
    t = (stamps - stamps[0]) * 1e-9
    for hz in (1000.0, 333.0, 2500.0):
        plant = QuadPlant(get_scenario("sim_b").config.vehicle, None, max_step_s=1.0 / hz)
        nsub, hsub = _split_all(t, 1.0 / hz)
        tl = t.tolist()
        for k in range(1, len(t)):
            want = plant._split(tl[k - 1], tl[k])
            assert (int(nsub[k]), float(hsub[k])) == (want if want is not None else (0, 0.0))


def _flight():
    sc = get_scenario("sim_b")
    res = simulate(sc, duration_s=2.0, seed=3)
    return sc, res, inputs_from_sim(res)


def test_the_inputs_are_prepared_once_and_the_runs_are_unchanged_by_it():
    sc, _, inp = _flight()
    a = reflight(inp, sc.config, estimator="ideal", actuator_limits=False)
    prep = _prepared(inp, "ideal", 1000.0)
    b = reflight(inp, sc.config, estimator="ideal", actuator_limits=False)
    assert _prepared(inp, "ideal", 1000.0) is prep  # kept on the inputs
    assert a.traces.equals(b.traces)
    inp.p_t = np.array(inp.p_t, copy=True)  # a new array for a field: prepared afresh
    assert _prepared(inp, "ideal", 1000.0) is not prep


def test_figures_come_from_the_arrays_and_no_frame_is_built_unless_read():
    sc, res, inp = _flight()
    kp = sc.config.controller.kp
    cands = [(f"kp{i}", sc.config.with_overrides({"controller": {"kp": kp * f}}))
             for i, f in enumerate((0.8, 1.25))]
    r = whatif(None, candidates=cands, baseline_config=sc.config, reconstruction=inp,
               logged=(res.p, None), actuator_limits=False, estimator="ideal")
    for run in r.runs:
        held = run.__dict__[LazyFrame.KEY]
        assert isinstance(held, Columns) and held._frame is None  # no DataFrame yet
        assert run.to_dict()["n_steps"] == len(held) > 0
        assert held._frame is None
    c = r.candidates[1]
    df = c.traces  # read: built now, once
    assert c.traces is df and list(df.columns) == columns_of(c).names
    ref = (c.figures["tracking"]["position_reference"],
           np.asarray(c.figures["tracking"]["position_s_ref_m"], dtype=float))
    assert run_figures(df, c.config, ref) == run_figures(columns_of(c), c.config, ref) \
        == c.figures


def test_qp_status_counts_are_each_rows_text_counted():
    rng = np.random.default_rng(1)
    texts = np.array(["solved", "infeasible", "apf", "solved inaccurate", None, math.nan],
                     dtype=object)
    st = texts[rng.integers(0, len(texts), size=5000)]
    z = np.zeros((5000, 3))
    got = cbf_activity(np.zeros(5000, bool), z, z, np.zeros(5000), st, np.zeros(5000))
    assert got["qp_status_counts"] == dict(sorted(Counter(str(s) for s in st).items()))
    assert list(got["qp_status_counts"]) == sorted(got["qp_status_counts"])


def test_a_sweep_on_threads_flies_the_same_runs_as_one_after_the_other(monkeypatch):
    import threading

    import quadlog.executor
    import quadlog.whatif.api as api

    sc, res, inp = _flight()
    kp = sc.config.controller.kp
    cands = [(f"kp{i}", sc.config.with_overrides({"controller": {"kp": kp * f}}))
             for i, f in enumerate((0.7, 0.9, 1.1, 1.3))]
    kw = dict(baseline_config=sc.config, reconstruction=inp, logged=(res.p, None),
              actuator_limits=False, estimator="ideal")
    serial = whatif(None, candidates=cands, workers=1, **kw)
    monkeypatch.setattr(quadlog.executor, "default_workers", lambda: 2)
    seen: set[str] = set()
    fly = api.run_reflight_task

    def spy(task):  # noqa: ANN001, ANN202
        seen.add(threading.current_thread().name)
        return fly(task)

    monkeypatch.setattr(api, "run_reflight_task", spy)
    threaded = whatif(None, candidates=cands, **kw)  # workers=None: threads, one per core
    assert any(n.startswith("whatif") for n in seen)  # the pool's threads flew runs
    assert [r.name for r in threaded.runs] == [r.name for r in serial.runs]
    for a, b in zip(serial.runs, threaded.runs, strict=True):
        assert a.figures == b.figures and a.verdicts == b.verdicts and a.status == b.status
        assert a.traces.equals(b.traces)


def test_a_reflight_announces_compiling_only_for_the_loop_it_flies(monkeypatch):
    """The notice ("compiling the simulation core") is for what runs: the re-flight's loop,
    not the stack's or the plant's entries it builds but does not call (a warm cache printed
    it for them in every what-if process, and in the replay: the stack and the plant now say
    it at their first compiled call, not when built)."""
    import quadlog._jit as J
    from quadlog.controllers import kernel as K
    from quadlog.whatif import loop as L

    sc, _, inp = _flight()  # the simulator announces its own entries
    asked: list[tuple[object, ...]] = []
    real = J.compiling_notice

    def record(*ds):  # noqa: ANN002, ANN202
        if not J._quiet.get():
            asked.append(ds)
        return real(*ds)

    monkeypatch.setattr(J, "compiling_notice", record)
    reflight(inp, sc.config, estimator="ideal", actuator_limits=False)
    assert asked == [(L.run,)]
    asked.clear()
    osqp = sc.config.with_overrides({"controller": {"qp_solver": "osqp"}})
    reflight(inp, osqp, estimator="ideal", actuator_limits=False)
    assert asked[0] == (L.run, K.call)  # the QP in Python: the stack's entry runs too
    assert set(asked[1:]) <= {(K.call,)}
