"""quadlog._spill: file-backed arrays hold what is written through any number of releases,
leave no file behind, leave the resident set when released, and fall back to the heap."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from quadlog import _spill
from quadlog._spill import Spill


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_values_survive_releases_and_no_file_is_left(tmp_path: Path) -> None:
    sp = Spill(tmp_path / "s", release_every=1000)
    a = sp.empty((5000, 3, 3))
    b = sp.empty(7000, dtype=np.int64)
    assert a.shape == (5000, 3, 3) and b.dtype == np.int64 and a.flags.writeable
    rng = np.random.default_rng(0)
    ref = rng.normal(size=a.shape)
    for i in range(0, 5000, 300):  # written piecewise, released in between
        a[i:i + 300] = ref[i:i + 300]
        sp.touch(a[i:i + 300].nbytes)
    b[:] = np.arange(7000)
    sp.release()
    assert np.array_equal(a, ref) and np.array_equal(b, np.arange(7000))
    assert sp.n_files == 2 and sp.n_live == 2 and sp.note is None
    assert list((tmp_path / "s").iterdir()) == []
    del a, b
    assert sp.n_live == 0
    sp.release()  # nothing alive: a no-op


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_release_leaves_the_resident_set(tmp_path: Path) -> None:
    sp = Spill(tmp_path)
    a = sp.empty(8 << 20)  # 64 MB
    before = _rss_mb()
    a[:] = 1.5
    assert _rss_mb() - before > 48  # written pages are resident
    sp.release()
    assert _rss_mb() - before < 16  # ... until released
    assert float(a[::4096].sum()) == 1.5 * a[::4096].size  # and read back from the file


def test_falls_back_to_the_heap_with_a_note(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    sp = Spill(blocker / "sub")  # a directory under a regular file cannot be made
    a = sp.empty((10, 3))
    a[:] = 2.0
    assert a.sum() == 60.0 and sp.n_files == 0
    assert sp.note is not None and str(blocker) in sp.note
    assert Spill(tmp_path).empty(0).size == 0  # zero bytes: a plain empty array


def test_without_madvise_arrays_come_from_the_heap(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_spill, "_CAN", False)
    sp = Spill(tmp_path)
    a = sp.empty(100)
    a[:] = 1
    assert sp.n_files == 0 and a.sum() == 100 and sp.note is None


def test_discard_dir_removes_only_an_empty_folder_it_made(tmp_path: Path) -> None:
    made = Spill(tmp_path / "new" / "out")
    made.empty(10)
    assert (tmp_path / "new" / "out").is_dir()
    made.discard_dir()
    assert not (tmp_path / "new" / "out").exists()
    kept = Spill(tmp_path / "k")
    kept.empty(10)
    (tmp_path / "k" / "summary.json").write_text("{}")
    kept.discard_dir()  # not empty: kept
    assert (tmp_path / "k" / "summary.json").exists()
    (tmp_path / "old").mkdir()
    old = Spill(tmp_path / "old")
    old.empty(10)
    old.discard_dir()  # existed before: kept
    assert (tmp_path / "old").is_dir()


def test_threads_making_and_releasing_arrays(tmp_path: Path) -> None:
    """Replays may share a process (dask workers run tasks in threads): making arrays and
    releasing every spill (trim_heap) at the same time loses no value and raises nothing."""
    from concurrent.futures import ThreadPoolExecutor

    def work(i: int) -> bool:
        sp = Spill(tmp_path / f"s{i}", release_every=1)
        arrays = []
        for k in range(40):
            a = sp.empty(1000 + k)
            a[:] = i * 1000 + k
            sp.touch(a.nbytes)
            _spill.release_all()
            arrays.append(a)
        return all(float(a[-1]) == i * 1000 + k for k, a in enumerate(arrays))

    with ThreadPoolExecutor(4) as pool:
        assert all(pool.map(work, range(8)))
