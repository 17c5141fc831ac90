"""The open-loop regression end to end (pipelines/refactor.toml, the same controller), with the
real replay on simulated logs and the shipped tolerance file: a changed controller trips `quadlog
regress` (exit 1, the metric named); an identical candidate passes (exit 0); a baseline is
written only by `quadlog baseline update`. (Gain changes are gated closed loop:
tests/test_whatif_batch.py.)"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from quadlog.cli.main import run

ROOT = Path(__file__).resolve().parents[1]
TOLERANCES = ROOT / "pipelines" / "refactor_tolerances.toml"
SCENARIO = "sim_b"


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """One 1.5 s simulated flight, the config it flew, and a pipeline with two variants."""
    from quadlog.config import to_toml
    from quadlog.sim.scenario import get_scenario

    d = tmp_path_factory.mktemp("gain_change")
    (d / "logs").mkdir()
    code = run(["simulate", SCENARIO, "--out", str(d / "logs" / "flight.mcap"), "--format",
                "mcap", "--seed", "5", "--duration", "1.5", "--images", "none",
                "--estimator", "noisy_truth"])
    assert code == 0
    (d / "flown.toml").write_text(to_toml(get_scenario(SCENARIO).config, comments=False))
    head = f"""
logs = ["logs/*.mcap"]
config = "flown.toml"
state_sources = ["logged"]
[outputs]
dir = "out"
keep = ["summary.json"]
[regress]
tolerances = "{TOLERANCES}"
baseline_variant = "paper"
[variants.paper]
"""
    (d / "gain.toml").write_text(head + "[variants.kp_up]\ncontroller = { kp = 4.5 }\n")
    (d / "paper_only.toml").write_text(head)
    assert run(["batch", str(d / "gain.toml"), "--variant", "paper", "--quiet"]) == 0
    assert not (d / "baseline").exists()  # batch never writes a baseline
    assert run(["baseline", "update", str(d / "out"), str(d / "baseline"),
                "--variant", "paper"]) == 0
    return d


@pytest.mark.slow
def test_gain_change_trips_the_regression_and_names_the_metric(work, capsys):
    junit = work / "regress.xml"
    capsys.readouterr()
    code = run(["regress", "--baseline", str(work / "baseline"), str(work / "gain.toml"),
                "--junit", str(junit), "--quiet"])
    out = capsys.readouterr()
    assert code == 1
    assert "commands.thrust.rmse_N" in out.out
    assert "regression" in out.err and "kp_up" in out.err
    root = ET.parse(junit).getroot()
    failed = {(c.get("classname"), c.get("name")) for c in root.iter("testcase")
              if c.find("failure") is not None}
    assert ("flight_mcap.kp_up.logged", "commands.thrust.rmse_N") in failed
    # the paper variant against its own baseline: no failures
    assert not [f for f in failed if f[0] == "flight_mcap.paper.logged"]
    # one testcase per run x metric: both runs have the same set of checks
    names = {}
    for c in root.iter("testcase"):
        names.setdefault(c.get("classname"), set()).add(c.get("name"))
    assert names["flight_mcap.kp_up.logged"] == names["flight_mcap.paper.logged"]
    assert "commands.torque.rmse_Nm[0]" in names["flight_mcap.paper.logged"]


@pytest.mark.slow
def test_identical_candidate_passes(work, capsys):
    # replay now with --force: a fresh replay of the same log and config must reproduce the
    # baseline (deterministic replay), so even the ~zero tolerances pass
    base = json.loads((work / "baseline" / "manifest.json").read_text())
    assert [e["variant"] for e in base["entries"]] == ["paper"]
    capsys.readouterr()
    code = run(["regress", "--baseline", str(work / "baseline"), str(work / "paper_only.toml"),
                "--out", str(work / "out_paper"), "--force", "--quiet"])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    assert "regress: pass" in out.out
    # the same comparison on stored results
    assert run(["regress", str(work / "baseline"), str(work / "out_paper"),
                "-t", str(TOLERANCES)]) == 0


def test_shipped_refactor_pipeline_parses():
    from quadlog.batch import load_pipeline

    pipe = load_pipeline(ROOT / "pipelines" / "refactor.toml")
    assert [v.name for v in pipe.variants] == ["paper", "kp_up"]
    assert pipe.variants[1].overrides == {"controller": {"kp": 4.5}}
    assert pipe.tolerances == TOLERANCES and pipe.baseline_variant == "paper"
    assert pipe.simulate is not None and pipe.simulate.scenarios == (SCENARIO,)
