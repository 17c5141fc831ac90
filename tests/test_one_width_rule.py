"""One width rule for every table quadlog prints (quadlog._console).

Finding: piped, replay and regress printed 200 columns and whatif's reconstruction 80, and a
what-if sweep's headers were cut to "controller.k…" (a column too narrow for its header was
truncated with an ellipsis): the names a user needs to tell the candidates apart were lost.
Now every table is made by quadlog._console.table / add_column (headers and cells fold over
lines, never truncate) and printed on quadlog._console.console (the terminal's width, 200
columns piped).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from quadlog._console import PIPED_WIDTH

PKG = Path(__file__).resolve().parents[1] / "quadlog"


def _columns(lines: list[str], sep: str) -> list[str]:
    """Each column's text over ``lines`` of a rich table (cells split at ``sep``), its
    wrapped lines joined: what the reader sees once the folds are read."""
    cols: list[str] = []
    for ln in lines:
        cells = [c.strip() for c in ln.strip().strip(sep).split(sep)]
        cols = [a + b for a, b in zip(cols or [""] * len(cells), cells, strict=True)]
    return cols


def _header_cells(out: str) -> list[str]:
    """The header of the first rich table in ``out`` (heavy box: between ┏ and ┡)."""
    lines = out.splitlines()
    top = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("┏"))
    bottom = next(i for i, ln in enumerate(lines) if i > top and ln.lstrip().startswith("┡"))
    return _columns(lines[top + 1:bottom], "┃")


def _body_cells(out: str) -> list[str]:
    """The rows of a one-row rich table in ``out`` (between ┡ and └), per column."""
    lines = out.splitlines()
    top = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("┡"))
    bottom = next(i for i, ln in enumerate(lines) if i > top and ln.lstrip().startswith("└"))
    return _columns(lines[top + 1:bottom], "│")


def _whatif_doc(names: list[str]) -> dict:
    runs = [{"name": n, "status": "ok", "verdicts": {"overall": {"status": "pass"}}}
            for n in names]
    return {"log": {"name": "flight.mcap"}, "estimator": "ideal", "warnings": [],
            "fidelity": {"status": "n/a", "note": "no recorded positions"},
            "baseline": runs[0], "candidates": runs[1:]}


def test_a_piped_sweep_table_keeps_every_header_whole(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    """14 sweep candidates do not fit 200 columns with their names on one line: the headers
    wrap, whole, and no line is wider than the piped width."""
    from quadlog.cli.cmd_whatif import _print

    names = ["baseline"] + [f"controller.kp={0.5 + 0.25 * i:g}" for i in range(13)]
    _print(_whatif_doc(names), tmp_path, {})
    out = capsys.readouterr().out  # captured: not a terminal, as when piped
    assert "…" not in out and "..." not in out, out
    assert _header_cells(out) == ["figure", *names]
    widths = [len(ln) for ln in out.splitlines()]
    assert max(widths) <= PIPED_WIDTH and max(widths) > 80  # the piped rule, not rich's 80


def test_regress_and_whatif_use_the_same_rule(capsys: pytest.CaptureFixture[str]) -> None:
    """regress's table, printed without a console of the caller's, is as wide as the rule
    says (it had its own copy of it)."""
    from quadlog.batch.regress import Check, Comparison, print_table

    metric = "tracking.steady_position_rmse_m_" + "x" * 150
    comp = Comparison(checks=[Check(key=("log", "mocap"), metric=metric, baseline=1.0,
                                    candidate=2.0, delta=1.0, allowed=0.1,
                                    status="fail", direction="lower", detail="worse")])
    print_table(comp)
    out = capsys.readouterr().out
    assert "…" not in out and _body_cells(out)[1] == metric  # folded, whole
    assert max(len(ln) for ln in out.splitlines()) == PIPED_WIDTH


def test_no_table_or_console_of_its_own() -> None:
    """Every rich Table comes from quadlog._console.table, every Console for output from
    quadlog._console.console; a Console elsewhere is a progress bar's on stderr."""
    for f in sorted(PKG.rglob("*.py")):
        if f.name == "_console.py":
            continue
        text = f.read_text()
        assert "from rich.table import Table" not in text, f
        for m in re.finditer(r"\bConsole\(([^)]*)\)", text):
            assert m.group(1) == "stderr=True", f"{f}: Console({m.group(1)})"
