"""Every config input has a size limit and a one-line error.

Findings: 2 kB of 1000 nested ``[`` raised RecursionError (exit 3) in ``config check``,
``replay --config`` and ``batch``; a one-million-element ``distortion`` list gave a 5 MB error
line; a 16 MB ``tag_sizes`` table took 109 s and 287 MB.
"""

from __future__ import annotations

import pytest

from quadlog.cli.main import run
from quadlog.config import MAX_CONFIG_BYTES


def _nested(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("a = " + "[" * 1000 + "]" * 1000 + "\n")
    return p


@pytest.mark.parametrize("argv", [
    ["config", "check", "{p}"],
    ["replay", "{log}", "--config", "{p}", "-q"],
    ["batch", "{p}", "-q"],
])
def test_deeply_nested_toml_is_a_one_line_error(argv, tmp_path, capsys):
    p = _nested(tmp_path)
    deep_pipe = tmp_path / "deep_pipe.toml"
    deep_pipe.write_text(p.read_text())
    log = tmp_path / "x.mcap"
    log.write_bytes(b"\x89MCAP0\r\n")
    args = [a.format(p=deep_pipe if argv[0] == "batch" else p, log=log) for a in argv]
    code = run(args)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "nested too deeply" in err and len(err.strip().splitlines()) == 1


def test_a_huge_value_is_refused_in_one_short_line(tmp_path, capsys):
    p = tmp_path / "big.toml"
    p.write_text("[camera]\ndistortion = [" + ", ".join(["0.0"] * 1_000_000) + "]\n")
    assert run(["config", "check", str(p)]) == 2
    err = capsys.readouterr().err
    assert len(err) < 400 and "larger than" in err


def test_a_long_invalid_value_is_not_echoed_whole(tmp_path, capsys):
    p = tmp_path / "long.toml"
    p.write_text("[camera]\ndistortion = [" + ", ".join(["0.5"] * 20_000) + "]\n")
    assert p.stat().st_size < MAX_CONFIG_BYTES
    assert run(["config", "check", str(p)]) == 2
    err = capsys.readouterr().err
    assert len(err) < 400 and "characters)" in err


def test_a_huge_tag_sizes_table_is_refused_before_parsing(tmp_path, capsys, monkeypatch):
    import quadlog.config as C

    p = tmp_path / "tags.toml"
    rows = "\n".join(f'"{i}" = 0.2' for i in range(2_000_000))
    p.write_text("[vision.tag_sizes]\n" + rows + "\n")

    def never(*a, **k):
        raise AssertionError("parsed a config larger than the limit")

    monkeypatch.setattr(C.tomllib, "loads", never)
    assert run(["config", "check", str(p)]) == 2
    assert "larger than" in capsys.readouterr().err
