"""Streaming: reading a scalar role or iterating images keeps memory flat (bounded by a chunk
and one frame), whatever the log's size; images are decoded one at a time."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log

H, W, FRAMES = 240, 320, 120  # 9.2 MB of raw frames


@pytest.fixture(scope="module", params=["mcap", "bag"])
def big(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    fmt = request.param
    p = tmp_path_factory.mktemp("big") / f"big.{fmt}"
    rng = np.random.default_rng(0)
    with LogWriter(p, fmt=fmt, compression="none" if fmt == "mcap" else None,
                   chunk_size=256 * 1024) as w:
        for i in range(FRAMES * 10):
            t = 10**9 + i * 5_000_000
            w.imu(t, np.eye(3), rng.normal(size=3), rng.normal(size=3))
            if i % 10 == 0:
                w.image(t, rng.integers(0, 255, (H, W), dtype=np.uint8))
    return p


def _peak(fn: object) -> int:
    tracemalloc.start()
    try:
        fn()  # type: ignore[operator]
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_scalar_read_does_not_hold_the_images(big: Path) -> None:
    with open_log(big) as log:
        log.read("imu")  # warm caches (type stores, imports)
        peak = _peak(lambda: log.read("imu"))
    assert peak < 3_000_000, peak  # the frames alone are 9.2 MB


def test_images_are_decoded_one_at_a_time(big: Path) -> None:
    with open_log(big) as log:
        it = log.iter_images()
        first = next(it)
        assert first.gray.shape == (H, W)
        count = [1]

        def rest() -> None:
            for fr in it:
                assert fr.gray.shape == (H, W)
                count[0] += 1
        peak = _peak(rest)
    assert count[0] == FRAMES
    assert peak < 4_000_000, peak
