"""The two real rosbag2 v4 bags of ros2/rosbag2 (see tests/data/rosbag2/SOURCES.md).

``rosbags``' directory reader yields no message from these bags; replay's reader must read all
of them, agree with what the storage files hold when read by other means (the ``mcap`` library,
Python's ``sqlite3``), and refuse them for replay with the list of topics they do have.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader

from replay.bags import Rosbag2Bag, open_bag
from replay.errors import BagError

DATA = Path(__file__).resolve().parent.parent / "data" / "rosbag2"


@pytest.fixture(params=["talker_mcap", "talker_sqlite3"])
def bag_dir(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    # A copy: sqlite in WAL mode creates -shm/-wal files beside the database when it is opened.
    dst = tmp_path / str(request.param)
    shutil.copytree(DATA / str(request.param), dst)
    return dst


def _cdr_string(data: bytes) -> str:
    """std_msgs/msg/String from CDR by hand: 4-byte encapsulation, uint32 length, text, NUL."""
    assert data[:2] == b"\x00\x01"  # CDR little endian
    (length,) = struct.unpack_from("<I", data, 4)
    return data[8 : 8 + length - 1].decode()


def _independent(bag: Path) -> list[tuple[int, str]]:
    """(log time, text) of /topic, read without rosbags."""
    mcap_file = bag / "talker.mcap"
    if mcap_file.exists():
        with mcap_file.open("rb") as f:
            return [
                (m.log_time, _cdr_string(m.data))
                for _, _, m in make_reader(f).iter_messages(topics=["/topic"])
            ]
    con = sqlite3.connect(bag / "talker.db3")
    try:
        rows = con.execute(
            "SELECT m.timestamp, m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
            "WHERE t.name = '/topic' ORDER BY m.timestamp"
        ).fetchall()
    finally:
        con.close()
    return [(int(ts), _cdr_string(bytes(data))) for ts, data in rows]


def test_reads_every_message_of_a_real_v4_bag(bag_dir: Path) -> None:
    expected = _independent(bag_dir)
    assert len(expected) == 10
    assert expected[0][1] == "Hello, world! 0"
    with open_bag(bag_dir) as bag:
        assert isinstance(bag, Rosbag2Bag)
        assert {n: (t.msgtype, t.message_count) for n, t in bag.topics.items()} == {
            "/topic": ("std_msgs/msg/String", 10),
            "/rosout": ("rcl_interfaces/msg/Log", 10),
            "/parameter_events": ("rcl_interfaces/msg/ParameterEvent", 0),
        }
        assert list(bag.strings("/topic")) == expected


def test_storage_file_alone_reads_the_same(bag_dir: Path) -> None:
    storage = next(p for p in bag_dir.iterdir() if p.suffix in (".mcap", ".db3"))
    with open_bag(storage) as bag:
        assert list(bag.strings("/topic")) == _independent(bag_dir)


def test_no_image_topic_lists_the_topics(bag_dir: Path) -> None:
    with open_bag(bag_dir) as bag, pytest.raises(BagError) as err:
        bag.frames()
    message = str(err.value)
    assert str(bag_dir) in message
    assert "no image topic" in message
    for listed in (
        "/parameter_events (rcl_interfaces/msg/ParameterEvent, 0 messages)",
        "/rosout (rcl_interfaces/msg/Log, 10 messages)",
        "/topic (std_msgs/msg/String, 10 messages)",
    ):
        assert listed in message
