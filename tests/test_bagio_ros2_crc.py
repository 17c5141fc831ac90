"""Every MCAP quadlog writes carries CRCs, the rosbag2 folder's too.

Finding: the MCAP of ``simulate --format ros2`` had CRC 0 in its chunks and its summary (rosbags'
rosbag2 MCAP writer hard-codes a zero chunk CRC), so corruption went undetected: a mutant with a
changed byte flipped commands_match with no warning.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.bagio import open_log
from quadlog.errors import QuadlogError


def _records(f):
    import mcap.records as R
    from mcap.stream_reader import StreamReader

    with f.open("rb") as fh:
        recs = list(StreamReader(fh, emit_chunks=True).records)
    return ([r for r in recs if isinstance(r, R.Chunk)],
            [r for r in recs if isinstance(r, R.Footer)][0])


@pytest.fixture(scope="module")
def ros2(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=0.5)
    d = tmp_path_factory.mktemp("ros2crc")
    return write_flight(d / "flight_ros2", "ros2", log, cfg, images=False), log


def test_rosbag2_mcap_has_chunk_and_summary_crcs(ros2):
    path, _ = ros2
    f = next(path.glob("*.mcap"))
    chunks, footer = _records(f)
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)
    assert footer.summary_crc != 0
    # still a rosbag2 folder that rosbags and quadlog read
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as r:
        assert sum(1 for _ in r.messages()) > 0
    with open_log(str(path)) as lg:
        assert lg.format.startswith("ros2") and len(lg.read("command").stamp_ns) == 101


def test_a_changed_byte_in_a_rosbag2_chunk_is_detected(tmp_path):
    from quadlog.bagio.writer import LogWriter

    path = tmp_path / "plain_ros2"
    with LogWriter(path, fmt="ros2", compression="none") as w:  # bytes as they are stored
        for i in range(50):
            w.command(10**9 + i * 10_000_000, 14.5, np.zeros(3))
    f = next(path.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    chunks, _ = _records(f)
    start = bytes(data).find(chunks[0].data)
    # the thrust of one message: force.z of a WrenchStamped is a float64 14.5 in the chunk
    hit = bytes(data).find(np.float64(14.5).tobytes(), start + len(chunks[0].data) // 2)
    assert hit > 0
    data[hit + 6] ^= 0x10  # 14.5 becomes another finite number
    f.write_bytes(bytes(data))
    with pytest.raises(QuadlogError), open_log(str(path)) as lg:
        lg.read("command")
