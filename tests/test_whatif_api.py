"""`quadlog whatif` and `quadlog.whatif.whatif()` end to end on simulated logs (through the
reconstruction from the log), its files, and its bad-input cases."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from quadlog.cli.main import run

NOISY = ["--estimator", "noisy_truth"]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    """3 s of Sim B (CBF on) with the noisy onboard estimate logged."""
    d = tmp_path_factory.mktemp("whatif_log")
    p = d / "b.mcap"
    assert run(["simulate", "sim_b", "--out", str(p), "--duration", "3", "--seed", "3",
                "--images", "none", *NOISY, "--quiet"]) == 0
    (d / "off.toml").write_text("[controller]\ncbf = false\n")
    (d / "typo.toml").write_text("[controller]\nkpp = 4.5\n")
    return p


def test_cli_writes_every_file_with_the_schema(sim_log, tmp_path, capsys):
    out = tmp_path / "o"
    capsys.readouterr()
    code = run(["whatif", str(sim_log), "-c", str(sim_log.parent / "off.toml"), "-o",
                str(out), "--json"])
    assert code == 0
    d = json.loads((out / "whatif.json").read_text())
    printed = json.loads(capsys.readouterr().out)  # --json: whatif.json on stdout
    assert printed["candidates"][0]["name"] == "off" and printed["fidelity"] == d["fidelity"]
    assert d["schema"] == "quadlog.whatif/1"
    assert list(d)[:9] == ["schema", "quadlog_version", "created_utc", "log", "estimator",
                           "actuators", "fidelity", "reconstruction", "logged"]
    for k in ("position_rmse_m", "attitude_rmse_rad", "departure_t_s"):
        assert k in d["fidelity"]
    assert d["fidelity"]["position_rmse_m"] < 0.01
    assert d["fidelity"]["attitude_rmse_rad"] < 0.05
    assert d["reconstruction"]["assumptions"]
    runs = [d["baseline"], *d["candidates"]]
    assert [r["name"] for r in runs] == ["baseline", "off"]
    assert d["candidates"][0]["changed_keys"] == ["controller.cbf"]
    # with the values: what the baseline flew and what the candidate changed it to
    assert d["candidates"][0]["changed_values"] == {
        "controller.cbf": {"baseline": True, "candidate": False}}
    for r in runs:
        assert len(r["config_hash"]) >= 8
        for key in ("safety.min_clearance_true_m", "safety.time_below_gamma_true_s",
                    "tracking.position_rmse_m", "tracking.steady_position_rmse_m",
                    "tracking.settling_time_s", "effort.energy_N2s", "effort.rms_jerk_mps3",
                    "effort.peak_torque_Nm", "effort.saturated_fraction"):
            sec, name = key.split(".")
            assert name in r[sec], key
        assert r["verdicts"]["overall"]["status"] in ("pass", "fail")
    assert d["baseline"]["config_hash"] != d["candidates"][0]["config_hash"]
    for name in ("baseline", "off", "logged"):
        tr = pd.read_parquet(out / "traces" / f"{name}.parquet")
        assert len(tr) > 100 and "t_s" in tr
    html = (out / "report.html").read_text()
    assert "Fidelity" in html and "<svg" in html and "off" in html
    assert "Frames: the paper's, world z down" in html  # the header names the frames
    # the re-flight's own quad-X mixer goes to the report: each run's motor thrusts are drawn
    from test_report_html import charted

    assert "T1 from the run wrench" in charted(html)["plot-motors"][0]
    # the page says what the candidate changed, with both values
    row = re.search(r'<tr data-candidate="off">(.*?)</tr>', html, flags=re.S)
    assert row and "controller.cbf" in row.group(1)
    assert re.findall(r"<td[^>]*>([^<]*)</td>", row.group(1))[-2:] == ["true", "false"]
    assert "Not available" not in html and 'id="figures-delta"' in html
    assert "http://" not in html.replace("http://www.w3.org", "")

    from quadlog.bagio import open_log

    with open_log(str(out / "whatif.mcap")) as lg:
        topics = set(lg.topics)
        ns = [t for t, _ in lg.iter_messages("/quadlog/whatif/off/pose")]
    assert {"/quadlog/whatif/baseline/pose", "/quadlog/whatif/off/pose",
            "/quadlog/whatif/off/clearance_true", "/quadlog/whatif/baseline/command",
            "/quadlog/whatif/target", "/tf"} <= topics
    # whatif.json and the traces name their frames (the paper's; whatif.mcap: ENU, below)
    import pyarrow.parquet as pq

    assert "z down" in d["frames"]["world"]
    assert json.loads(pq.read_schema(out / "traces" / "off.parquet").metadata[
        b"quadlog.frames"]) == d["frames"]
    with open_log(str(sim_log)) as src:
        cmd = [t for t, _ in src.iter_messages("/controller/command")]
    assert ns[0] == cmd[0] and len(ns) == len(cmd)  # on the log's timeline
    # whatif.mcap says what it is and in which frames (its "quadlog" metadata record)
    from test_overlay_metadata import mcap_metadata

    m = mcap_metadata(out / "whatif.mcap")["quadlog"]
    assert m["kind"] == "whatif" and m["frames"] == "ENU world / FLU body (REP-103)"
    assert m["source_log"] == d["log"]["path"]
    for r in runs:
        p = f"run.{r['name']}"
        assert m[f"{p}.config_hash"] == r["config_hash"] and m[f"{p}.status"] == r["status"]
        assert m[f"{p}.verdict"] == r["verdicts"]["overall"]["status"]
        for name, v in r["verdicts"].items():
            if name != "overall":
                assert m[f"{p}.verdict.{name}"] == v["status"]


def test_api_returns_dataclasses_and_dataframes(sim_log):
    from quadlog.whatif import whatif

    r = whatif(sim_log, sweep="controller.kp=2,4.5", estimator="ideal", workers=1)
    assert [c.name for c in r.candidates] == ["controller.kp=2", "controller.kp=4.5"]
    assert isinstance(r.figures, pd.DataFrame)
    assert list(r.figures.index) == ["baseline", "controller.kp=2", "controller.kp=4.5"]
    assert isinstance(r.candidates[0].traces, pd.DataFrame)
    assert r.candidates[1].config.controller.kp == 4.5
    assert r.baseline.config.controller.cbf  # the flown config (/sim/config)
    assert r.files == {}  # no out_dir: nothing written


def test_identical_candidate_through_the_reconstruction_gives_identical_figures(sim_log):
    from quadlog.whatif import whatif

    r = whatif(sim_log, sweep="controller.kp=3.0", workers=1)  # kp = 3 is the flown gain
    assert r.candidates[0].changed_keys == []
    assert r.candidates[0].figures == r.baseline.figures


def test_unknown_key_in_a_candidate_is_exit_2_naming_file_and_key(sim_log, capsys):
    typo = sim_log.parent / "typo.toml"
    code = run(["whatif", str(sim_log), "-c", str(typo), "-o", "o", "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert "typo.toml" in err and "kpp" in err
    assert "Traceback" not in err
    assert not Path("o/whatif.json").exists()


@pytest.mark.parametrize("args, msg", [
    ([], "no candidate"),
    (["--sweep", "controller.kp"], "--sweep must look like"),
    (["--sweep", "controller.kp=2", "--estimator", "oracle"], "--estimator must be one of"),
    (["--sweep", "controller.kp=-1"], "kp"),
    (["--sweep", "controller.kp=2", "--estimator", "vision"], "vision"),
])
def test_bad_usage_is_exit_2_with_one_line(sim_log, capsys, args, msg):
    code = run(["whatif", str(sim_log), *args, "-o", "o", "-q"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert msg in err and "Traceback" not in err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1


def test_missing_log_is_exit_2(capsys):
    assert run(["whatif", "nope.mcap", "--sweep", "controller.kp=2", "-q"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_knot_dist_gives_the_reconstruction_disturbance_bit_for_bit(sim_log):
    from quadlog.whatif.load import reconstruct_log
    from quadlog.whatif.reconstruct import disturbance_fn
    from quadlog.whatif.reflight import KnotDist

    rec, _, _ = reconstruct_log(sim_log)
    ref = disturbance_fn(rec)
    fast = KnotDist(rec.t_s, np.hstack([rec.d_f, rec.d_tau]))
    h = 1e-3 / 2  # RK4 stages of a 1 kHz plant
    ts = [-0.1, 0.0, *(k * h for k in range(int(rec.t_s[-1] / h) + 3)), 99.0]
    for t in ts:
        assert fast(t, 0.0, 0.0, 0.0, None) == ref(t, 0.0, 0.0, 0.0, None), t
    for a, b in zip(ts[:-1], ts[1:], strict=True):  # RK4's pattern: repeats, one step back
        for t in (a, b, b, a, b):
            assert fast(t, 0.0, 0.0, 0.0, None) == ref(t, 0.0, 0.0, 0.0, None), t
    assert fast(0.5, 0, 0, 0, None) == ref(0.5, 0, 0, 0, None)  # an earlier time restarts
    # at_times, the plant's batch form, from a fresh cursor and then again from a late one
    for d in (KnotDist(rec.t_s, np.hstack([rec.d_f, rec.d_tau])), fast):
        assert d.at_times(ts) == [ref(t, 0.0, 0.0, 0.0, None) for t in ts]
        assert d.at_times(ts[5:40]) == [ref(t, 0.0, 0.0, 0.0, None) for t in ts[5:40]]


@pytest.mark.slow
def test_baseline_reflight_of_an_ideal_estimator_log_is_within_1_cm_over_10_s(tmp_path):
    """Through the log and the reconstruction (mocap noise, the IMU, the smoothing
    differentiator, the low-passed disturbances): the baseline re-flight of a 10 s flight
    with ideal measurements reproduces the logged trajectory to <= 1 cm position RMSE."""
    from quadlog.whatif import whatif

    p = tmp_path / "ideal.mcap"
    assert run(["simulate", "sim_b", "--out", str(p), "--duration", "10", "--seed", "5",
                "--images", "none", *NOISY, "--quiet"]) == 0
    r = whatif(p, estimator="replayed-error", workers=1)
    f = r.fidelity
    assert f["compared_s"] == pytest.approx(10.0, abs=0.01)
    assert f["position_rmse_m"] <= 0.01, f
    assert math.isfinite(f["attitude_rmse_rad"])


@pytest.mark.slow
def test_cbf_off_counterfactual_through_the_log_agrees_with_simulating_it(tmp_path):
    """The CBF-on flight (Sim B, time-only disturbances, noisy estimate) re-flown from its
    log with the CBF off enters gamma, and its minimum clearance agrees within 2 cm with the
    simulated CBF-off flight (same start, disturbances and noise realisation: same seed)."""
    from quadlog.sim.runner import simulate
    from quadlog.sim.scenario import get_scenario
    from quadlog.whatif import whatif

    sc = get_scenario("sim_b").with_overrides(
        {"sensors": {"noisy_truth": {"position_noise": 0.005, "velocity_noise": 0.02}}})
    from quadlog.sim.runner import simulate_to_log

    p = tmp_path / "b.mcap"
    simulate_to_log(sc, p, images="none", seed=7, duration_s=6.5)
    off = sc.config.with_overrides({"controller": {"cbf": False}})
    r = whatif(p, candidates=[("cbf_off", off)], workers=1)
    pred = r.run("cbf_off").figures["safety"]["min_clearance_true_m"]
    direct = simulate(sc.replace(config=off), duration_s=6.5, seed=7)
    assert pred < 0
    assert abs(pred - float(direct.clearance_true_m.min())) <= 0.02


def test_topic_flags_map_a_log_in_another_layout(tmp_path, capsys):
    """A flight whose mocap topics are not the default ones: without a mapping the
    reconstruction says what is missing (exit 2); with --topic it re-flies (exit 0)."""
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario

    sc = get_scenario("sim_b").with_overrides({
        "duration_s": 2.0, "sensors": {"estimator": "noisy_truth"},
        "config": {"topics": {"mocap_vehicle": "/vrpn/quad/pose",
                              "mocap_target": "/vrpn/pad/pose"}}})
    p = tmp_path / "renamed.mcap"
    simulate_to_log(sc, p, images="none")
    from quadlog.bagio import open_log

    with open_log(str(p)) as lg:
        assert "/vrpn/quad/pose" in lg.topics and "mocap_vehicle" not in lg.roles
    assert run(["whatif", str(p), "--sweep", "controller.kp=3.5", "-o", "a", "-q"]) == 2
    assert "mocap" in capsys.readouterr().err
    assert run(["whatif", str(p), "--sweep", "controller.kp=3.5", "-o", "b", "-q",
                "--topic", "mocap_vehicle=/vrpn/quad/pose",
                "--topic", "mocap_target=vrpn/pad/pose"]) == 0
    d = json.loads((tmp_path / "b" / "whatif.json").read_text())
    assert d["fidelity"]["position_rmse_m"] < 0.01


def test_a_fixed_pad_stands_in_for_the_targets_mocap(tmp_path, capsys):
    """A flight over a pad at rest whose log has no target pose: with [replay] target_position
    the what-if flies as with the pad's mocap (same fidelity and clearance to a few mm);
    without it, one line says what is missing and how to give the pad."""
    from quadlog.bagio import open_log
    from quadlog.bagio.writer import LogWriter
    from quadlog.replay.configs import resolve_config
    from quadlog.whatif import whatif

    full = tmp_path / "stat.mcap"
    assert run(["simulate", "exp_stationary", "--out", str(full), "--duration", "3",
                "--seed", "2", "--images", "none", *NOISY, "--quiet"]) == 0
    nopad = tmp_path / "nopad.mcap"
    with open_log(str(full)) as lg, LogWriter(nopad, fmt="mcap") as w:
        cfg, _ = resolve_config(lg, full, None)
        im, c, rs, pv = (lg.read(r) for r in ("imu", "command", "relative_state",
                                               "mocap_vehicle"))
        for t, R, om, a in zip(im.stamp_ns, im.R, im.omega, im.accel, strict=True):
            w.imu(int(t), R, om, a)
        for t, f, tau in zip(c.stamp_ns, c.f, c.tau, strict=True):
            w.command(int(t), float(f), tau)
        for t, s, ev in zip(rs.stamp_ns, rs.s, rs.e_v, strict=True):
            w.relative_state(int(t), s, ev)
        for t, p, R in zip(pv.stamp_ns, pv.p, pv.R, strict=True):
            w.pose("mocap_vehicle", int(t), p, R)
    capsys.readouterr()
    assert run(["whatif", str(nopad), "--sweep", "controller.kp=2", "-q", "-o",
                str(tmp_path / "x"), "--config-base", "defaults"]) == 2
    err = capsys.readouterr().err
    assert "[replay] target_position" in err and err.count("\n") == 1
    pad = cfg.with_overrides({"replay": {"target_position": [0.0, 0.0, 0.0]}})
    a = whatif(full, baseline_config=cfg, workers=1)
    b = whatif(nopad, baseline_config=pad, workers=1)
    assert any("fixed pad" in x for x in b.warnings)
    assert b.fidelity["position_rmse_m"] < 0.02
    assert b.fidelity["position_rmse_m"] == pytest.approx(a.fidelity["position_rmse_m"],
                                                          abs=0.005)
    fa = a.baseline.figures["safety"]["min_clearance_true_m"]
    fb = b.baseline.figures["safety"]["min_clearance_true_m"]
    assert fb == pytest.approx(fa, abs=0.01)


def test_logged_attitude_skips_samples_without_an_orientation():
    """A pose stream with a few non-finite attitudes (a ULog's local position has gaps in
    its orientation): the fidelity's logged attitude is interpolated over the others; with
    fewer than two it is unknown (NaN), never an SVD failure."""
    from quadlog.geometry.so3 import exp_so3
    from quadlog.whatif.api import _R_at

    ns = np.arange(0, 100, dtype=np.int64) * 10_000_000
    R = exp_so3(np.outer(np.linspace(0, 1, 100), [0.0, 0.0, 0.5]))
    R[[10, 11, 50]] = np.nan
    q = ns[5:95] + 5_000_000
    got = _R_at(ns, R, q)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, exp_so3(np.outer((q * 1e-9) / 0.99, [0.0, 0.0, 0.5])),
                               atol=1e-4)
    R[:] = np.nan
    assert np.isnan(_R_at(ns, R, q)).all()


def test_a_full_disk_names_the_file_exits_2_and_keeps_the_rest(sim_log, tmp_path, capsys,
                                                               monkeypatch):
    import errno

    def full(df, path, *a, **k):  # noqa: ANN002, ANN003
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("quadlog.whatif.outputs.write_frame", full)
    out = tmp_path / "o"
    capsys.readouterr()
    code = run(["whatif", str(sim_log), "--sweep", "controller.kp=2", "--workers", "1", "-q",
                "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "No space left on device" in err and ".parquet" in err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1 and "Traceback" not in err
    d = json.loads((out / "whatif.json").read_text())  # the figures are kept
    assert d["outputs"]["complete"] is False and d["candidates"][0]["status"] == "ok"
    assert set(d["outputs"]["files"]) == {"whatif.mcap", "report.html"}
    assert not list((out / "traces").iterdir())  # no temporary file left
    assert run(["check", str(out)]) == 1
    assert "partial" in capsys.readouterr().out


def test_candidate_names_are_file_names_and_not_reserved():
    """A run's name becomes traces/NAME.parquet and a topic segment: a name given through the
    API is made safe (no separator, no leading dot), and "baseline" and "logged" (the flown
    config's run, the logged flight's traces) are refused with exit 2."""
    from quadlog.config import load_config
    from quadlog.errors import UsageError
    from quadlog.whatif.api import build_candidates

    base = load_config()
    got = build_candidates(base, [("../up/kp", base), (".hidden", base), ("a b", base)])
    assert [c.name for c in got] == ["up_kp", "hidden", "a_b"]
    for bad in ("baseline", "logged"):
        with pytest.raises(UsageError, match=f"may not be called '{bad}'") as e:
            build_candidates(base, [(bad, base)])
        assert e.value.exit_code == 2


def test_clearing_a_whatif_folder_never_follows_a_link(tmp_path):
    from quadlog.whatif.outputs import clear_previous

    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.parquet").write_bytes(b"x")
    (outside / "whatif.json").write_text("{}")
    out = tmp_path / "o"
    out.mkdir()
    (out / "traces").symlink_to(outside, target_is_directory=True)
    (out / "whatif.json").symlink_to(outside / "whatif.json")
    (out / ".whatif.mcap.123.tmp").write_bytes(b"partial")
    clear_previous(out)
    assert not (out / "traces").exists() and not (out / "whatif.json").is_symlink()
    assert (outside / "keep.parquet").exists() and (outside / "whatif.json").exists()
    assert list(out.iterdir()) == []


def test_a_sweep_writes_decimated_traces_by_default_and_traces_follow_the_flag(sim_log,
                                                                            tmp_path):
    """Sweeps write one row in 10 (and the last) of each run unless told otherwise; one
    candidate writes every row; --traces none writes no traces/ at all."""
    from quadlog.whatif import whatif
    from quadlog.whatif.outputs import DECIMATE

    kw = {"estimator": "ideal", "workers": 1, "report": False, "overlay": False}
    sweep = whatif(sim_log, sweep="controller.kp=2,4.5", out_dir=tmp_path / "s", **kw)
    full = len(sweep.candidates[0].traces)
    got = pd.read_parquet(tmp_path / "s" / "traces" / "controller.kp=2.parquet")
    assert len(got) == len(range(0, full, DECIMATE)) + (0 if (full - 1) % DECIMATE == 0 else 1)
    assert got["t_s"].iloc[-1] == sweep.candidates[0].traces["t_s"].iloc[-1]
    one = whatif(sim_log, sweep="controller.kp=2", out_dir=tmp_path / "o", **kw)
    assert len(pd.read_parquet(tmp_path / "o" / "traces" / "controller.kp=2.parquet")) == \
        len(one.candidates[0].traces)
    whatif(sim_log, sweep="controller.kp=2,4.5", out_dir=tmp_path / "a", traces="all", **kw)
    assert len(pd.read_parquet(tmp_path / "a" / "traces" / "controller.kp=2.parquet")) == full
    whatif(sim_log, sweep="controller.kp=2", out_dir=tmp_path / "n", traces="none", **kw)
    assert not (tmp_path / "n" / "traces").exists()
    assert run(["whatif", str(sim_log), "--sweep", "controller.kp=2", "--traces", "some",
                "-o", str(tmp_path / "x"), "--quiet"]) == 2


def test_whatif_fidelity_is_against_the_recorded_mocap(sim_log):
    """On a simulated flight: the fidelity figure is the RMSE against the log's raw mocap of
    the vehicle, computed here independently; the reconstruction's track (1 mm mocap noise
    smoothed away) would give another number."""
    from quadlog.bagio import open_log
    from quadlog.whatif import whatif

    log = sim_log
    r = whatif(log, estimator="ideal", workers=1)
    f = r.fidelity
    assert f["status"] == "ok" and f["reference"].startswith("the recorded mocap positions")
    with open_log(log) as lg:
        mv = lg.read("mocap_vehicle")
    tr = r.baseline.traces
    q = tr["stamp_ns"].to_numpy()
    x = (np.asarray(mv.stamp_ns) - q[0]) * 1e-9
    ref = np.column_stack([np.interp((q - q[0]) * 1e-9, x, mv.p[:, i]) for i in range(3)])
    p = tr[[f"p_vehicle_{a}" for a in "xyz"]].to_numpy(float)
    d = np.linalg.norm(p - ref, axis=1)
    inside = ((q - q[0]) * 1e-9 >= x[0]) & ((q - q[0]) * 1e-9 <= x[-1])
    assert f["position_rmse_m"] == pytest.approx(math.sqrt(float(np.mean(d[inside] ** 2))),
                                                 rel=1e-9)
    assert f["n_compared"] == int(inside.sum())
    assert r.reconstruction["mocap_clock_fit_s"] is not None
    assert r.reconstruction["mocap_clock_offset_s"] == 0.0
    assert r.reconstruction["mocap_clock_fit_sigma_s"] > 0


def test_same_named_candidates_give_three_runs_and_three_trace_files(sim_log, tmp_path):
    """c1/kp.toml, c2/kp.toml and kp_2.toml: the second "kp" took the name kp_2 that the third
    file has, and one's traces overwrote the other's. A numeric suffix until the name is free;
    each run keeps its file's path."""
    for sub in ("c1", "c2"):
        (tmp_path / sub).mkdir()
    (tmp_path / "c1" / "kp.toml").write_text("[controller]\nkp = 2.0\n")
    (tmp_path / "c2" / "kp.toml").write_text("[controller]\nkp = 4.0\n")
    (tmp_path / "kp_2.toml").write_text("[controller]\nkp = 5.0\n")
    out = tmp_path / "o"
    assert run(["whatif", str(sim_log), "-c", str(tmp_path / "c1" / "kp.toml"), "-c",
                str(tmp_path / "c2" / "kp.toml"), "-c", str(tmp_path / "kp_2.toml"),
                "--estimator", "ideal", "--workers", "1", "--no-report", "--no-overlay",
                "-q", "-o", str(out)]) == 0
    d = json.loads((out / "whatif.json").read_text())
    names = [c["name"] for c in d["candidates"]]
    assert len(set(names)) == 3 and names == ["kp", "kp_3", "kp_2"]
    assert [c["config_source"] for c in d["candidates"]] == [
        str(tmp_path / "c1" / "kp.toml"), str(tmp_path / "c2" / "kp.toml"),
        str(tmp_path / "kp_2.toml")]
    files = sorted(p.name for p in (out / "traces").glob("*.parquet"))
    assert files == ["baseline.parquet", "kp.parquet", "kp_2.parquet", "kp_3.parquet",
                     "logged.parquet", "reconstruction.parquet"]
    kp = {c["name"]: pd.read_parquet(out / "traces" / f"{c['name']}.parquet")
          for c in d["candidates"]}
    assert not kp["kp_2"].equals(kp["kp_3"])  # kp = 5 and kp = 4: two different runs
    assert run(["check", str(out)]) == 0


def test_a_run_that_could_not_be_flown_exits_2_and_a_diverged_one_fails_the_verdict(
        sim_log, tmp_path, capsys, monkeypatch):
    """A worker that died left a run without figures and whatif exited 0; now exit 2 naming
    it (the folder is partial). A diverged run is flown: exit 0, or 1 with --fail-on-verdict,
    its figures labelled partial up to the divergence."""
    import quadlog.whatif.api as api

    real = api.run_reflight_task

    def dies(task):
        if task.task_id == "controller.kp=2":
            return task.failed("the worker process died (killed by signal 9)")
        return real(task)

    monkeypatch.setattr(api, "run_reflight_task", dies)
    args = ["whatif", str(sim_log), "--sweep", "controller.kp=2", "--estimator", "ideal",
            "--workers", "1", "--no-report", "--no-overlay", "-q"]
    capsys.readouterr()
    assert run([*args, "-o", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "could not be flown" in err and "controller.kp=2" in err and "partial" in err
    assert len(err.strip().splitlines()) == 1
    assert run(["check", str(tmp_path / "a")]) == 1

    def diverges(task):
        oc = real(task)
        if task.task_id == "controller.kp=2" and oc.reflight is not None:
            oc.reflight.status, oc.reflight.diverged_t_s = "diverged", 0.5
            oc.reflight.traces = oc.reflight.traces[oc.reflight.traces["t_s"] <= 0.5]
        return oc

    monkeypatch.setattr(api, "run_reflight_task", diverges)
    assert run([*args, "-o", str(tmp_path / "b")]) == 0
    d = json.loads((tmp_path / "b" / "whatif.json").read_text())
    c = d["candidates"][0]
    assert c["figures_span"] == "partial: up to the divergence at t = 0.50 s"
    assert c["verdicts"]["overall"] == {"status": "fail", "detail": "diverged at t = 0.50 s"}
    assert d["baseline"]["figures_span"] == "the whole window"
    capsys.readouterr()
    assert run([*args, "--fail-on-verdict", "-o", str(tmp_path / "c")]) == 1
    assert "diverged at t = 0.50 s" in capsys.readouterr().err


def test_reconstruct_only_writes_the_reconstruction_without_flying(sim_log, tmp_path):
    """The reconstructed d_f, d_tau, target motion and x0 were reachable only through the
    Python API (and hidden when every re-flight diverged): traces/reconstruction.parquet
    with units in its column names and whatif.json's reconstruction.summary, also with
    --reconstruct-only (nothing flown, no candidate needed)."""
    from quadlog.whatif.load import reconstruct_log

    out = tmp_path / "r"
    assert run(["whatif", str(sim_log), "--reconstruct-only", "-q", "-o", str(out)]) == 0
    d = json.loads((out / "whatif.json").read_text())
    assert d["reconstruct_only"] is True and d["baseline"] is None and d["candidates"] == []
    sm = d["reconstruction"]["summary"]
    rec, _, _ = reconstruct_log(sim_log)
    np.testing.assert_allclose(sm["d_f_mps2"]["rms"], np.sqrt(np.mean(rec.d_f ** 2, axis=0)))
    np.testing.assert_allclose(sm["x0"]["p_m"], rec.x0.p)
    tr = pd.read_parquet(out / "traces" / "reconstruction.parquet")
    for col in ("d_f_x_mps2", "d_tau_z_Nm", "target_p_y_m", "target_v_x_mps", "f_applied_N",
                "s_true_z_m", "est_err_s_x_m"):
        assert col in tr, col
    np.testing.assert_allclose(tr["d_tau_y_Nm"], rec.d_tau[:, 1])
    assert sorted(p.name for p in (out / "traces").iterdir()) == ["logged.parquet",
                                                                   "reconstruction.parquet"]
    assert run(["check", str(out)]) == 0
