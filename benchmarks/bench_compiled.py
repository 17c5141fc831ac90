"""The compiled core's figures in one command: each row of the speed table (stack step, one
re-flight, whatif against the replay, a sweep, simulate, the replay), with the ratio to real
time or to the replay measured in the same run. A benchmark, not a test: prints a table.

    python benchmarks/bench_compiled.py [--duration 60] [--sweep 100] [--repeat 3] [--quick]

Rows:
1. the stack step inside a compiled loop (closed-form CBF, the default config): a compiled
   loop of ``kernel.step`` over recorded inputs, per step (the fastest of many chunks of 1000
   steps); ``ControllerStack.step`` from Python (one compiled call per step) for comparison;
   and the structure-of-arrays prototype: 100 candidates (kp values) stepping together, one
   step of all before the next, against the same 100 flown one after the other;
2. one re-flight of ``--duration`` s at 200 Hz (plant at 1 kHz + stack + per-motor limits,
   PX4 desaturation and the motors' lag), in this process, after a warm-up;
3. whatif, 1 candidate, the library call against the logged-state replay of the same log
   (bench_whatif's measurement; both without report and overlay);
4. a whatif sweep of ``--sweep`` candidates (kp values) on the same log, summary only (no
   traces, report or overlay): in this process on one thread per core (the default for
   compiled re-flights: the compiled loop releases the GIL), on one thread (``workers=1``)
   and over 2 worker processes (``workers=2``);
5. ``simulate`` of sim_b_flyable for ``--duration`` s at its 500 Hz control, no images: the
   flight alone and written to its MCAP log (what ``quadlog simulate`` does after start-up);
6. the logged replay (``replay()`` in memory) of the 200 Hz log: wall time and CPU time of the
   process (on a shared machine the CPU time is the steadier figure); in --quick too;
7. with ``--long``: the 60 min logged replay's peak resident memory and time against a 6 min
   one (``quadlog replay --out`` in a fresh process each, logs made by concatenation;
   bench_replay_long.py, which also runs on its own).

The machine's load (os.getloadavg) is printed with the table: on a shared machine the figures
move with it. Compile time is outside the clock (a warm-up call of each path first; the cold
and cached start-up is printed on the first line).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _best(fn, repeat: int) -> float:  # noqa: ANN001
    return min(fn() for _ in range(repeat))


def stack_rows(repeat: int) -> tuple[float, float, float, float]:
    """(us per step in a compiled loop, us per step from Python, us per candidate-step of
    100 candidates stepping together (structure of arrays), us per step of the same 100 one
    after the other). The compiled figures are the fastest of many chunks of 1000 steps (on
    a shared machine a whole 20000-step loop is nearly always pre-empted: the minimum of
    short chunks is the step's own cost)."""
    import numpy as np

    from quadlog._jit import jit
    from quadlog.config import load_config
    from quadlog.controllers import kernel as K
    from quadlog.controllers.stack import ControllerStack

    @jit
    def loop(P, S, t, dt, XS, W, O):  # noqa: ANN001, ANN202
        acc = 0.0
        for i in range(XS.shape[0]):
            K.step(P, S, t[i], dt, XS[i], False, W, O)
            acc += O[0]
        return acc

    @jit
    def soa(PP, SS, t, dt, XS, W, O):  # noqa: ANN001, ANN202
        """The prototype of many candidates stepping together: candidate j's parameters and
        state are row j of PP, SS; every step flies all of them before the next."""
        acc = 0.0
        for i in range(XS.shape[0]):
            for j in range(PP.shape[0]):
                K.step(PP[j], SS[j], t[i], dt, XS[i], False, W, O)
                acc += O[0]
        return acc

    @jit
    def aos(PP, SS, t, dt, XS, W, O):  # noqa: ANN001, ANN202
        acc = 0.0
        for j in range(PP.shape[0]):
            for i in range(XS.shape[0]):
                K.step(PP[j], SS[j], t[i], dt, XS[i], False, W, O)
                acc += O[0]
        return acc

    cfg = load_config()
    n = 20000
    rng = np.random.default_rng(0)
    XS = np.zeros((n, K.NX))
    XS[:, 0:3] = [0.3, -0.2, -1.5] + 0.05 * rng.normal(size=(n, 3))
    XS[:, 3:6] = 0.2 * rng.normal(size=(n, 3))
    XS[:, 6:15] = np.eye(3).ravel()
    XS[:, 15:18] = 0.1 * rng.normal(size=(n, 3))
    t = np.arange(n) * 0.005
    P, W, O = K.params(cfg), np.zeros(K.NW), np.zeros(K.NO)
    S0 = K.new_state()
    loop(P, S0, t, 0.005, XS, W, O)  # compile / load, and a state well into a run
    m, chunks = 1000, max(100, 100 * repeat)

    def compiled() -> float:
        best = math.inf
        for r in range(chunks):
            i = (r * m) % (n - m)
            S = S0.copy()
            t0 = time.perf_counter()
            loop(P, S, t[i:i + m], 0.005, XS[i:i + m], W, O)
            best = min(best, (time.perf_counter() - t0) / m)
        return best * 1e6

    nc = 100
    PP = np.tile(P, (nc, 1))
    PP[:, K.P_KP] *= np.linspace(0.5, 1.5, nc)
    soa(PP, np.tile(S0, (nc, 1)), t[:2], 0.005, XS[:2], W, O)
    aos(PP, np.tile(S0, (nc, 1)), t[:2], 0.005, XS[:2], W, O)
    k = 50

    def together(fn) -> float:  # noqa: ANN001
        best = math.inf
        for r in range(max(20, 10 * repeat)):
            i = (r * k) % (n - k)
            SS = np.tile(S0, (nc, 1))
            t0 = time.perf_counter()
            fn(PP, SS, t[i:i + k], 0.005, XS[i:i + k], W, O)
            best = min(best, (time.perf_counter() - t0) / (k * nc))
        return best * 1e6

    rows = [(float(t[i]), 0.005, XS[i, 0:3].tolist(), XS[i, 3:6].tolist(), np.eye(3),
             XS[i, 15:18].tolist()) for i in range(4000)]

    def python() -> float:
        st = ControllerStack(cfg)
        t0 = time.perf_counter()
        for r in rows:
            st.step(*r)
        return (time.perf_counter() - t0) / len(rows) * 1e6

    return compiled(), _best(python, repeat), together(soa), together(aos)


def reflight_row(duration: float, repeat: int) -> tuple[float, str]:
    """Wall time of one re-flight of ``duration`` s at 200 Hz with the motor model on."""
    import numpy as np

    from quadlog.sim.scenario import get_scenario
    from quadlog.whatif.reflight import ReflightInputs, reflight

    cfg = get_scenario("sim_b_flyable").config  # flyable gains, motor limits and lag on
    assert cfg.vehicle.motor_limits and cfg.vehicle.motor_lag
    n = int(duration * 200) + 1
    stamps = (np.arange(n) * 5_000_000).astype(np.int64)
    t = stamps * 1e-9
    kt = np.linspace(0.0, duration, 601)
    D = np.column_stack([0.3 * np.sin(0.7 * kt), 0.2 * np.cos(0.3 * kt), 0.1 * np.sin(kt),
                         0.01 * np.sin(2 * kt), 0.0 * kt, 0.005 * np.cos(kt)])
    p_t = np.column_stack([0.2 * np.sin(0.2 * t), 0.0 * t, 0.0 * t])
    v_t = np.column_stack([0.04 * np.cos(0.2 * t), 0.0 * t, 0.0 * t])
    p0 = np.asarray(cfg.controller.s_d, dtype=float) + [0.3, -0.2, -0.3]
    inp = ReflightInputs(stamps_ns=stamps, p0=p0, v0=np.zeros(3),
                         R0=np.eye(3), omega0=np.zeros(3), p_t=p_t, v_t=v_t,
                         dist_knots=(kt, D))
    status = reflight(inp, cfg, actuator_limits=True).status  # warm-up

    def once() -> float:
        t0 = time.perf_counter()
        reflight(inp, cfg, actuator_limits=True)
        return time.perf_counter() - t0

    return _best(once, repeat), status


def whatif_rows(duration: float, n_sweep: int, repeat: int) -> dict[str, float]:
    from bench_whatif import _on, make_log

    from quadlog.config import load_config
    from quadlog.replay import replay
    from quadlog.whatif import whatif

    log = make_log(duration, "sim_b_flyable")
    cand = ("kp_up", _on(load_config(), log))
    tmp = Path(tempfile.mkdtemp(prefix="bench_compiled_"))
    out: dict[str, float] = {}
    try:
        def rep_disk() -> float:
            t0 = time.perf_counter()
            replay(log, state_source="logged", out_dir=tmp / "replay", report=False,
                   overlay=False)
            return time.perf_counter() - t0

        def rep_mem() -> float:
            t0 = time.perf_counter()
            replay(log, state_source="logged", report=False, overlay=False)
            return time.perf_counter() - t0

        def one() -> float:
            t0 = time.perf_counter()
            whatif(log, candidates=[cand], out_dir=tmp / "whatif", report=False,
                   overlay=False)
            return time.perf_counter() - t0

        rep_disk(), one()  # warm-up
        out["replay_disk"] = _best(rep_disk, repeat)
        out["replay_mem"] = _best(rep_mem, repeat)
        out["whatif_1"] = _best(one, repeat)
        if n_sweep:
            base = cand[1].controller.kp
            cands = [(f"kp{i:03d}", cand[1].with_overrides(
                {"controller": {"kp": float(base) * (0.5 + i / max(1, n_sweep - 1))}}))
                for i in range(n_sweep)]
            # in process on a thread per core (the default), on one thread, over 2 processes
            for key, w in (("sweep", None), ("sweep_1", 1), ("sweep_par", 2)):
                t0 = time.perf_counter()
                whatif(log, candidates=cands, out_dir=tmp / key, report=False, overlay=False,
                       traces=False, workers=w)
                out[key] = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def replay_row(duration: float, repeat: int) -> tuple[float, float]:
    """(best wall, best CPU) time of ``replay()`` in memory of the 200 Hz log (no report, no
    overlay), after a warm-up call."""
    from bench_whatif import make_log

    from quadlog.replay import replay

    log = make_log(duration, "sim_b_flyable")
    replay(log, state_source="logged", report=False, overlay=False)  # warm-up
    walls, cpus = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        replay(log, state_source="logged", report=False, overlay=False)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


def simulate_row(duration: float, repeat: int) -> tuple[float, float]:
    """(no log, with its MCAP log): the best wall time of `quadlog simulate sim_b_flyable
    --images none` in process, the flight alone and the flight written to an MCAP log (what
    the command does after start-up)."""
    from quadlog.sim.runner import simulate, simulate_to_log
    from quadlog.sim.scenario import get_scenario

    sc = get_scenario("sim_b_flyable")
    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        simulate_to_log(sc, tmp / "w.mcap", images="none", duration_s=1.0)  # warm-up

        def flight() -> float:
            t0 = time.perf_counter()
            simulate(sc, duration_s=duration)
            return time.perf_counter() - t0

        def logged() -> float:
            t0 = time.perf_counter()
            simulate_to_log(sc, tmp / "x.mcap", images="none", duration_s=duration,
                            overwrite=True)
            return time.perf_counter() - t0
        return _best(flight, repeat), _best(logged, repeat)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def startup_row() -> tuple[float, float]:
    """(cold, cached) wall time of a fresh process's first ControllerStack step."""
    code = ("import time; t=time.perf_counter(); import numpy as np; "
            "from quadlog.config import load_config; "
            "from quadlog.controllers.stack import ControllerStack; "
            "ControllerStack(load_config()).step(0.0, 0.005, [0, 0, -1.0], [0, 0, 0], "
            "np.eye(3), [0, 0, 0]); print(time.perf_counter() - t)")
    d = tempfile.mkdtemp(prefix="bench_numba_")
    env = dict(os.environ, NUMBA_CACHE_DIR=d)
    env.pop("QUADLOG_NUMBA_BASE", None)
    try:
        res = [float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout.split()[-1])
               for _ in range(2)]
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return res[0], res[1]


def make_base_log(duration: float) -> Path:
    from bench_whatif import make_log

    return make_log(duration, "sim_b_flyable")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--sweep", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="rows 1-2, 5 and 6 only")
    ap.add_argument("--long", action="store_true",
                    help="also the 60 min replay's memory row (bench_replay_long.py; minutes)")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    cold, cached = startup_row()
    print(f"first stack step of a fresh process: {cold:.1f} s cold (compiling), "
          f"{cached:.2f} s with the cache")
    us_c, us_py, us_soa, us_aos = stack_rows(a.repeat)
    rf, rf_status = reflight_row(a.duration, a.repeat)
    rows = [("stack step in a compiled loop (closed-form CBF)", f"{us_c:.2f} us", ""),
            ("stack step from Python (ControllerStack.step)", f"{us_py:.1f} us", ""),
            ("100 candidates stepping together (SoA prototype), per step", f"{us_soa:.2f} us",
             f"{us_soa / us_aos:.2f}x one after the other ({us_aos:.2f} us)"),
            (f"one {a.duration:g} s re-flight at 200 Hz (motors on; {rf_status})", f"{rf:.3f} s",
             f"{a.duration / rf:.0f}x real time")]
    rw, rc = replay_row(a.duration, a.repeat)
    rows += [(f"replay() in memory, {a.duration:g} s at 200 Hz (wall)", f"{rw:.3f} s",
              f"{a.duration / rw:.0f}x real time"),
             (f"replay() in memory, {a.duration:g} s at 200 Hz (CPU of the process)",
              f"{rc:.3f} s", f"{a.duration / rc:.0f}x real time")]
    if not a.quick:
        w = whatif_rows(a.duration, a.sweep, a.repeat)
        rows += [("replay --state-source logged to disk (no report/overlay)",
                  f"{w['replay_disk']:.2f} s", "1.00x replay"),
                 ("whatif, 1 candidate (library call, no report/overlay)",
                  f"{w['whatif_1']:.2f} s", f"{w['whatif_1'] / w['replay_disk']:.2f}x replay")]
        if "sweep" in w:
            rows.append((f"whatif sweep of {a.sweep} candidates, no traces (threads)",
                         f"{w['sweep']:.1f} s", f"{w['sweep'] / w['replay_disk']:.1f}x replay"))
            rows.append(("the same sweep on one thread (--workers 1)", f"{w['sweep_1']:.1f} s",
                         f"{w['sweep_1'] / w['replay_disk']:.1f}x replay"))
            rows.append(("the same sweep over 2 processes (--workers 2)",
                         f"{w['sweep_par']:.1f} s",
                         f"{w['sweep_par'] / w['replay_disk']:.1f}x replay"))
    sim, sim_log = simulate_row(a.duration, a.repeat)
    rows.append((f"simulate sim_b_flyable {a.duration:g} s (500 Hz control, no images)",
                 f"{sim:.2f} s", f"{a.duration / sim:.0f}x real time"))
    rows.append(("  the same written to its MCAP log (the command's work)", f"{sim_log:.2f} s",
                 f"{a.duration / sim_log:.0f}x real time"))
    if a.long:
        from bench_replay_long import CACHE, concatenated, measure

        base = make_base_log(a.duration)
        res = {}
        for mins in (6, 60):
            copies = max(1, int(round(mins * 60 / a.duration)))
            log = concatenated(base, copies, CACHE / f"{base.stem}_x{copies}.mcap")
            res[mins] = measure(log, [])
        (_c6, w6, c6, r6), (_c60, w60, c60, r60) = res[6], res[60]
        rows.append(("60 min logged replay (quadlog replay --out), peak RSS",
                     f"{r60:.0f} MB", f"6 min: {r6:.0f} MB"))
        rows.append(("60 min logged replay, time against 6 min (10x the log)",
                     f"{w60:.0f} s", f"{w60 / w6:.1f}x wall, {c60 / c6:.1f}x CPU"))
    load1 = os.getloadavg()
    print(f"{'figure':<62}{'time':>12}  ratio")
    for name, val, ratio in rows:
        print(f"{name:<62}{val:>12}  {ratio}")
    print(f"load average (1 min) before/after: {load0[0]:.2f} / {load1[0]:.2f} on "
          f"{os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
