"""`quadlog whatif` on the real PX4 ULogs of ../shared/data/real-logs: each flies its airborne
window or exits 2 with one line saying why it cannot (no vehicle pose, no target, not flying),
never 3. sample_log_small.ulg exited 3 (the clock fit found 6.54 s on a 6.5 s flight whose
streams share one clock and emptied the track); a flight another controller flew is said to
be one, and its fidelity is n/a."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.cli.main import run


@pytest.fixture(scope="module")
def real_logs(shared_dir: Path) -> list[Path]:
    d = shared_dir / "data" / "real-logs"
    logs = sorted(d.glob("*.ulg")) if d.is_dir() else []
    if not logs:
        pytest.skip(f"{d}: no ULog")
    return logs


@pytest.mark.parametrize("pad", [False, True])
def test_whatif_on_every_real_ulog_flies_the_airborne_window_or_says_why(
        real_logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
        pad: bool) -> None:
    cfg = tmp_path / "pad.toml"
    cfg.write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    for log in real_logs:
        out = tmp_path / log.stem
        capsys.readouterr()
        code = run(["whatif", str(log), "--sweep", "controller.kp=2", "--estimator", "ideal",
                    "--workers", "1", "--no-report", "--no-overlay", "-q", "-o", str(out),
                    *(["--baseline-config", str(cfg)] if pad else [])])
        err = capsys.readouterr().err
        print(log.name, code, err.strip()[:300])
        assert code in (0, 2), (log.name, err)
        if code == 2:
            assert len(err.strip().splitlines()) == 1 and "internal error" not in err
            assert log.name in err
            continue
        d = json.loads((out / "whatif.json").read_text())
        win = d["log"]["window"]
        assert win["flying"] and win["start_s"] > 0 and "airborne" in win["rule"]
        assert d["log"]["controller"]["baseline_is_flown"] is False
        assert "not the flown controller" in d["warnings"][0]
        assert d["fidelity"]["status"] == "n/a" and d["fidelity"]["position_rmse_m"] is None
        assert "another controller" in d["fidelity"]["note"]
        assert d["baseline"]["config_source"].startswith("the paper's controller, not")
