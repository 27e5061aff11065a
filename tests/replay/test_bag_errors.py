"""Bad bags give a BagError that names the file and the problem, never a silent empty stream."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from replay.bags import BagWriter, Rosbag2Storage, open_bag, write_bag
from replay.errors import BagError

CAM = "/camera/image/compressed"


def _storage_file(path: Path) -> Path:
    if path.is_file():
        return path
    return next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))


def _read_all(path: Path) -> int:
    with open_bag(path) as bag:
        return sum(1 for _ in bag.frames())


@pytest.mark.parametrize(
    ("name", "storage", "problem"),
    [
        ("t.mcap", "sqlite3", "truncated MCAP file"),
        ("t.bag", "sqlite3", "truncated or corrupt ROS 1 bag"),
        ("t_sqlite3", "sqlite3", "database disk image is malformed"),
        ("t_mcap", "mcap", "truncated or corrupt rosbag2 bag"),
    ],
    ids=["mcap", "rosbag1", "rosbag2-sqlite3", "rosbag2-mcap"],
)
def test_truncated_bag(
    tmp_path: Path, jpeg_frames: Any, name: str, storage: Rosbag2Storage, problem: str
) -> None:
    path = tmp_path / name
    write_bag(path, jpeg_frames(40), storage=storage)
    assert _read_all(path) == 40
    stored = _storage_file(path)
    raw = stored.read_bytes()
    stored.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(BagError) as err:
        _read_all(path)
    assert str(path) in str(err.value)
    assert problem in str(err.value)


def test_corrupt_mcap_chunk_fails_its_crc(tmp_path: Path, jpeg_frames: Any) -> None:
    path = tmp_path / "c.mcap"
    write_bag(path, jpeg_frames(40))
    raw = bytearray(path.read_bytes())
    middle = len(raw) // 2  # inside the one chunk of JPEG payloads
    raw[middle : middle + 32] = b"\xff" * 32
    path.write_bytes(bytes(raw))
    with pytest.raises(BagError) as err:
        _read_all(path)
    assert str(path) in str(err.value)
    assert "crc validation failed" in str(err.value)


def test_mcap_with_garbage_after_the_magic(tmp_path: Path) -> None:
    path = tmp_path / "g.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4 + b"\x89MCAP0\r\n")
    with pytest.raises(BagError, match=r"g\.mcap: truncated or corrupt MCAP file"):
        open_bag(path)


def test_ros1_bag_with_a_damaged_index(tmp_path: Path, jpeg_frames: Any) -> None:
    path = tmp_path / "d.bag"
    write_bag(path, jpeg_frames(10))
    raw = bytearray(path.read_bytes())
    raw[-200:] = b"\x00" * 200  # the index (connections and chunk infos) is at the end
    path.write_bytes(bytes(raw))
    with pytest.raises(BagError, match=r"d\.bag: truncated or corrupt ROS 1 bag"):
        _read_all(path)


def test_directory_that_is_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError) as err:
        open_bag(tmp_path)
    assert str(tmp_path) in str(err.value)
    assert "not a rosbag2 bag, no metadata.yaml" in str(err.value)


def test_rosbag2_directory_without_metadata_hints_at_reindex(
    tmp_path: Path, jpeg_frames: Any
) -> None:
    path = tmp_path / "crashed"
    write_bag(path, jpeg_frames(3))
    (path / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"crashed\.db3: `ros2 bag reindex`"):
        open_bag(path)


def test_rosbag2_metadata_that_promises_more_than_the_storage_holds(
    tmp_path: Path, jpeg_frames: Any
) -> None:
    path = tmp_path / "short"
    write_bag(path, jpeg_frames(6))
    meta = path / "metadata.yaml"
    text = meta.read_text()
    assert text.count("message_count: 6") == 3  # the total, the camera topic, the file
    meta.write_text(text.replace("message_count: 6", "message_count: 9"))
    with open_bag(path) as bag:
        assert bag.frame_count() == 9
        with pytest.raises(BagError) as err:
            list(bag.frames())
    assert str(path) in str(err.value)
    assert f"lists 9 messages on {CAM} but 6 could be read" in str(err.value)


def test_rosbag2_metadata_that_is_not_yaml(tmp_path: Path, jpeg_frames: Any) -> None:
    path = tmp_path / "badmeta"
    write_bag(path, jpeg_frames(2))
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match=r"badmeta: truncated or corrupt rosbag2 bag"):
        open_bag(path)


def test_missing_empty_and_foreign_files(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r"nope\.mcap: no such file or directory"):
        open_bag(tmp_path / "nope.mcap")
    (tmp_path / "empty.bag").write_bytes(b"")
    with pytest.raises(BagError, match=r"empty\.bag: empty file, not a bag"):
        open_bag(tmp_path / "empty.bag")
    (tmp_path / "photo.mcap").write_bytes(b"\xff\xd8\xff\xe0 JFIF not a bag")
    with pytest.raises(BagError, match=r"photo\.mcap: not a bag .* starts with b'\\xff\\xd8"):
        open_bag(tmp_path / "photo.mcap")


@pytest.mark.parametrize("name", ["s.mcap", "s.bag", "s_dir"])
def test_bag_without_an_image_topic(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    with BagWriter(path) as out:
        out.add_json("/sim/ground_truth", 10**9, {"x": [1.0]})
        out.add_string("/chatter", 10**9, "hi")
    with open_bag(path) as bag, pytest.raises(BagError) as err:
        bag.frames()
    message = str(err.value)
    assert str(path) in message
    assert "no image topic" in message
    assert "/chatter (std_msgs/msg/String, 1 messages)" in message
    assert "/sim/ground_truth (std_msgs/msg/String, 1 messages)" in message
