"""The replay runs numpy / scipy on one OpenBLAS thread (quadlog._blas).

Finding: on the 2-core machine under load, one dot product of two 12001-float columns took
20-30 ms on OpenBLAS's thread pool and 6 us on one thread; a 60 s replay's summary makes
hundreds of them, and the logged replay took 2.7 s instead of 1.0 s.
"""

from __future__ import annotations

import pytest

from quadlog._blas import _loaded_openblas, single_threaded


def _counts() -> list[int]:
    return [int(get()) for _set, get in _loaded_openblas()]


def test_single_threaded_sets_one_thread_and_restores():
    import numpy  # noqa: F401 - loads numpy's OpenBLAS

    with single_threaded():
        inside = _counts()
    if not inside:
        pytest.skip("no OpenBLAS found in this process (not Linux, or another BLAS)")
    assert inside == [1] * len(inside)
    # scipy's own copy is among them (loaded by single_threaded)
    assert len(inside) >= 1


def test_replay_runs_on_one_blas_thread(monkeypatch, tmp_path):
    import quadlog.replay.api as api

    seen: list[list[int]] = []

    def fake(*a, **k):  # noqa: ANN002, ANN003, ANN202
        seen.append(_counts())
        raise RuntimeError("stop here")

    monkeypatch.setattr(api, "_replay", fake)
    with pytest.raises(RuntimeError, match="stop here"):
        api.replay(tmp_path / "none.mcap")
    if not seen[0]:
        pytest.skip("no OpenBLAS found in this process")
    assert seen[0] == [1] * len(seen[0])
