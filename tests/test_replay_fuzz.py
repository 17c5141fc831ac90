"""Replay fuzz: a few hundred small mutated logs (flipped bits, NaN/Inf/huge float fields, zero
runs, cuts; MCAP, ROS1 bag, rosbag2), each replayed end to end through every stage the library
runs: a summary with strict-JSON numbers and known verdict statuses, or a one-line QuadlogError,
never another exception. The longer run is benchmarks/fuzz_replay.py."""

from __future__ import annotations

import numpy as np
import pytest
import replay_mutants as M

#: mutants per format and state source (3 formats x 2 sources x 2 recover modes x 25 = 300)
N = 25


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return M.base_logs(tmp_path_factory.mktemp("fuzzbase"))


@pytest.mark.parametrize("recover", [False, True])
@pytest.mark.parametrize("source", ["logged", "mocap"])
@pytest.mark.parametrize("fmt", M.FORMATS)
def test_replay_of_mutants_never_crashes(bases, fmt, source, recover, tmp_path):
    import warnings

    cfg = M.config()
    seed = [M.FORMATS.index(fmt), ["logged", "mocap"].index(source), int(recover)]
    rng = np.random.default_rng(seed)
    seen = {"ok": 0, "error": 0}
    for i in range(N):
        dst = tmp_path / f"m{i}{'' if bases[fmt].is_dir() else bases[fmt].suffix}"
        what = M.mutate(bases[fmt], dst, rng)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)  # no numpy warning leaks
                seen[M.check_one(dst, cfg, source, recover)] += 1
        except Exception as err:
            raise AssertionError(f"{fmt} mutant {i} ({what}): {type(err).__name__}: {err}"
                                 ) from err
    assert sum(seen.values()) == N
