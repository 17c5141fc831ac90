"""rosbag2 QoS comparison: text in old metadata, a structure in new metadata."""

from __future__ import annotations

import yaml

from quadlog.bagio.formats import _qos_differs

TEXT = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
        "  deadline:\n    sec: 0\n    nsec: 0\n")


def test_text_metadata_compares_as_text() -> None:
    assert not _qos_differs(TEXT, TEXT)
    assert not _qos_differs(TEXT, " ".join(TEXT.split()) + "\n")  # whitespace only
    assert _qos_differs(TEXT, TEXT.replace("durability: 2", "durability: 1"))


def test_structured_metadata_compares_parsed() -> None:
    structured = yaml.safe_load(TEXT)
    assert not _qos_differs(TEXT, structured)  # same profile in two forms: not flagged
    structured[0]["durability"] = 1
    assert _qos_differs(TEXT, structured)
    assert _qos_differs("{unbalanced: [", structured)  # unreadable storage text: flagged
