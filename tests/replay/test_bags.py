"""Readers and writers of camera bags: MCAP (ROS 2), ROS 1 and rosbag2 (sqlite3, mcap)."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap_ros2.writer import Writer as McapRos2Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from controller.records import Frame
from replay.bags import (
    Bag,
    BagWriter,
    McapBag,
    Ros1Bag,
    Rosbag2Bag,
    Rosbag2Storage,
    frames_digest,
    kind_for_path,
    open_bag,
    write_bag,
)
from replay.errors import BagError, OutputError

CAM = "/camera/image/compressed"
# (path, rosbag2 storage (ignored by the file formats), reader class)
KINDS: list[tuple[str, Rosbag2Storage, type[Bag]]] = [
    ("cam.mcap", "sqlite3", McapBag),
    ("cam.bag", "sqlite3", Ros1Bag),
    ("cam_sqlite3", "sqlite3", Rosbag2Bag),
    ("cam_mcap", "mcap", Rosbag2Bag),
]
KIND_IDS = ["mcap", "rosbag1", "rosbag2-sqlite3", "rosbag2-mcap"]


def _key(frame: Frame) -> tuple[Any, ...]:
    return (frame.stamp_ns, frame.encoding, frame.data, frame.width, frame.height, frame.step)


@pytest.mark.parametrize(("name", "storage", "cls"), KINDS, ids=KIND_IDS)
def test_round_trip_of_jpeg_frames_and_json(
    tmp_path: Path, jpeg_frames: Any, name: str, storage: Rosbag2Storage, cls: type[Bag]
) -> None:
    frames = jpeg_frames(12)
    path = tmp_path / name
    with BagWriter(path, storage=storage) as out:
        for i, frame in enumerate(frames):
            out.add_frame(CAM, frame)
            out.add_json("/sim/ground_truth", frame.stamp_ns, {"i": i, "x": [0.1 * i, -2.0]})
    with open_bag(path) as bag:
        assert isinstance(bag, cls)
        assert bag.image_topic() == CAM
        assert bag.frame_count() == 12
        assert bag.topics[CAM].msgtype == "sensor_msgs/msg/CompressedImage"
        assert bag.topics["/sim/ground_truth"].message_count == 12
        back = list(bag.frames())
        strings = list(bag.strings("/sim/ground_truth"))
    assert [_key(f) for f in back] == [_key(f) for f in frames]
    assert all(f.frame_id == "camera_optical" for f in back)
    # Still the recorded JPEG bytes: they decode to the picture size that was encoded.
    img = cv2.imdecode(np.frombuffer(back[3].data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    assert img.shape == (24, 32, 3)
    assert strings[2] == (frames[2].stamp_ns, '{"i":2,"x":[0.2,-2.0]}')


def test_same_frames_in_every_container_read_back_identically(
    tmp_path: Path, jpeg_frames: Any, raw_frames: Any
) -> None:
    frames = jpeg_frames(20, dt_ns=40_000_000)
    # An independent digest of (stamp, bytes) of what was written ...
    independent = hashlib.sha256()
    for f in frames:
        independent.update(f.stamp_ns.to_bytes(8, "big") + f.data)
    digests = {}
    independents = {}
    for (name, storage, _), kind in zip(KINDS, KIND_IDS, strict=True):
        write_bag(tmp_path / name, frames, topic=CAM, storage=storage)
        with open_bag(tmp_path / name) as bag:
            back = list(bag.frames())
        digests[kind] = frames_digest(back)
        h = hashlib.sha256()
        for f in back:
            h.update(f.stamp_ns.to_bytes(8, "big") + f.data)
        independents[kind] = h.hexdigest()
    assert set(digests.values()) == {frames_digest(frames)}
    assert set(independents.values()) == {independent.hexdigest()}


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
@pytest.mark.parametrize(("name", "storage", "cls"), KINDS, ids=KIND_IDS)
def test_raw_images_round_trip(
    tmp_path: Path,
    raw_frames: Any,
    encoding: str,
    name: str,
    storage: Rosbag2Storage,
    cls: type[Bag],
) -> None:
    frames = raw_frames(4, encoding)
    write_bag(tmp_path / name, frames, topic="/camera/image_raw", storage=storage)
    with open_bag(tmp_path / name) as bag:
        assert bag.topics["/camera/image_raw"].msgtype == "sensor_msgs/msg/Image"
        back = list(bag.frames())
    assert [_key(f) for f in back] == [_key(f) for f in frames]
    assert back[0].step == back[0].width * (1 if encoding == "mono8" else 3) + 3


def test_png_frames(tmp_path: Path, jpeg_frames: Any) -> None:
    frames = jpeg_frames(3, fmt=".png")
    write_bag(tmp_path / "p.bag", frames)
    with open_bag(tmp_path / "p.bag") as bag:
        back = list(bag.frames())
    assert [f.encoding for f in back] == ["png"] * 3
    assert [f.data for f in back] == [f.data for f in frames]


def test_frames_are_read_on_demand(tmp_path: Path, jpeg_frames: Any) -> None:
    frames = jpeg_frames(30)
    write_bag(tmp_path / "lazy.mcap", frames)
    with open_bag(tmp_path / "lazy.mcap") as bag:
        stream = bag.frames()
        assert iter(stream) is stream  # an iterator, not a list
        first = next(stream)
        assert first.data == frames[0].data
        assert first.data[:2] == b"\xff\xd8"  # JPEG, not pixels


def test_topic_choice(tmp_path: Path, jpeg_frames: Any) -> None:
    path = tmp_path / "two.mcap"
    with BagWriter(path) as out:
        for f in jpeg_frames(3):
            out.add_frame("/front/image/compressed", f)
            out.add_frame("/down/image/compressed", f)
            out.add_string("/notes", f.stamp_ns, "hello")
    with open_bag(path) as bag:
        with pytest.raises(BagError) as err:
            bag.frames()
        message = str(err.value)
        assert str(path) in message
        assert "several image topics" in message
        assert "/down/image/compressed, /front/image/compressed" in message
        assert len(list(bag.frames("/down/image/compressed"))) == 3
        with pytest.raises(BagError, match=r"no topic '/rear'.*/front/image/compressed"):
            bag.frames("/rear")
        with pytest.raises(BagError, match=r"'/notes' is std_msgs/msg/String, not an image"):
            bag.frames("/notes")


def _mcap_ros2(path: Path, msgtype: str, messages: list[tuple[int, dict[str, Any]]]) -> None:
    """An MCAP written straight with mcap-ros2-support, independent of replay's writer."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    with path.open("wb") as f:
        writer = McapRos2Writer(f)
        schema = writer.register_msgdef(msgtype, text)
        for log_ns, msg in messages:
            writer.write_message("/cam", schema, msg, log_time=log_ns)
        writer.finish()  # type: ignore[no-untyped-call]


def _header(stamp_ns: int) -> dict[str, Any]:
    return {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": "c"}


def test_image_transport_formats_and_foreign_writer(tmp_path: Path, jpeg_frames: Any) -> None:
    jpeg = jpeg_frames(3)
    msgs = [
        (f.stamp_ns, {"header": _header(f.stamp_ns), "format": fmt, "data": f.data})
        for f, fmt in zip(jpeg, ["bgr8; jpeg compressed bgr8", "JPEG", ""], strict=True)
    ]
    _mcap_ros2(tmp_path / "t.mcap", "sensor_msgs/msg/CompressedImage", msgs)
    with open_bag(tmp_path / "t.mcap") as bag:
        back = list(bag.frames())
    assert [f.encoding for f in back] == ["jpeg"] * 3  # the empty format is told by the magic
    assert [f.data for f in back] == [f.data for f in jpeg]


def test_unknown_compressed_format_is_named(tmp_path: Path) -> None:
    msgs = [(10**9, {"header": _header(10**9), "format": "tiff", "data": b"II*\x00"})]
    _mcap_ros2(tmp_path / "tiff.mcap", "sensor_msgs/msg/CompressedImage", msgs)
    with open_bag(tmp_path / "tiff.mcap") as bag, pytest.raises(BagError) as err:
        list(bag.frames())
    assert str(tmp_path / "tiff.mcap") in str(err.value)
    assert "unknown image format 'tiff'" in str(err.value)


def test_unknown_raw_encoding_is_named(tmp_path: Path) -> None:
    msg = {
        "header": _header(10**9),
        "height": 2,
        "width": 2,
        "encoding": "16UC1",
        "is_bigendian": 0,
        "step": 4,
        "data": bytes(8),
    }
    _mcap_ros2(tmp_path / "depth.mcap", "sensor_msgs/msg/Image", [(10**9, msg)])
    with open_bag(tmp_path / "depth.mcap") as bag, pytest.raises(BagError) as err:
        list(bag.frames())
    assert str(tmp_path / "depth.mcap") in str(err.value)
    assert "unknown image encoding '16UC1'" in str(err.value)


def test_raw_image_with_wrong_size_is_refused(tmp_path: Path) -> None:
    msg = {
        "header": _header(10**9),
        "height": 2,
        "width": 2,
        "encoding": "rgb8",
        "is_bigendian": 0,
        "step": 6,
        "data": bytes(11),
    }
    _mcap_ros2(tmp_path / "short.mcap", "sensor_msgs/msg/Image", [(10**9, msg)])
    with open_bag(tmp_path / "short.mcap") as bag, pytest.raises(BagError, match="11 bytes"):
        list(bag.frames())


@pytest.mark.parametrize(("name", "storage", "cls"), KINDS, ids=KIND_IDS)
def test_backwards_header_stamps(
    tmp_path: Path, jpeg_frames: Any, name: str, storage: Rosbag2Storage, cls: type[Bag]
) -> None:
    frames = jpeg_frames(5, dt_ns=10_000_000)
    # Logged in order, but frame 3's header stamp lies before frame 2's.
    swapped = [frames[0], frames[1], frames[3], frames[2], frames[4]]
    path = tmp_path / name
    with BagWriter(path, storage=storage) as out:
        for i, frame in enumerate(swapped):
            out.add_frame(CAM, frame, log_ns=frames[0].stamp_ns + i * 20_000_000)
    with open_bag(path) as bag:
        stream = bag.frames()
        assert [f.stamp_ns for f in (next(stream), next(stream), next(stream))] == [
            frames[0].stamp_ns,
            frames[1].stamp_ns,
            frames[3].stamp_ns,
        ]
        with pytest.raises(BagError) as err:
            next(stream)
    message = str(err.value)
    assert str(path) in message
    assert f"topic {CAM} message 3" in message
    assert "stamps go backwards" in message
    assert str(frames[2].stamp_ns) in message


def test_kind_for_path() -> None:
    assert kind_for_path("a/b.mcap") == "mcap"
    assert kind_for_path("a/b.BAG") == "rosbag1"
    assert kind_for_path("a/run_2024") == "rosbag2"


def test_writer_refuses_bad_frames_and_leaves_nothing(tmp_path: Path, jpeg_frames: Any) -> None:
    good = jpeg_frames(2)
    bad = Frame(stamp_ns=good[0].stamp_ns, encoding="yuv422", data=b"1234")
    for name, storage, _ in KINDS:
        path = tmp_path / name
        with (
            pytest.raises(OutputError, match="cannot write frame encoding 'yuv422'"),
            BagWriter(path, storage=storage) as out,
        ):
            out.add_frame(CAM, good[0])
            out.add_frame(CAM, bad)
        assert not path.exists()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputError, match="stamp -1 ns"), BagWriter(tmp_path / "n.mcap") as out:
        out.add_frame(CAM, Frame(stamp_ns=-1, encoding="jpeg", data=good[0].data))
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_two_types_on_one_topic(tmp_path: Path, jpeg_frames: Any) -> None:
    with (
        pytest.raises(OutputError, match="carries sensor_msgs/msg/CompressedImage"),
        BagWriter(tmp_path / "x.bag") as out,
    ):
        out.add_frame(CAM, jpeg_frames(1)[0])
        out.add_string(CAM, 1, "oops")
    assert not (tmp_path / "x.bag").exists()


def test_rewriting_a_rosbag2_directory_replaces_it(tmp_path: Path, jpeg_frames: Any) -> None:
    path = tmp_path / "run"
    write_bag(path, jpeg_frames(5))
    write_bag(path, jpeg_frames(2), storage="mcap")
    with open_bag(path) as bag:
        assert bag.frame_count() == 2
        assert len(list(bag.frames())) == 2
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "run.mcap"]


@pytest.mark.parametrize("mode", ["FILE", "MESSAGE"])
@pytest.mark.parametrize("plugin", ["SQLITE3", "MCAP"])
def test_zstd_compressed_rosbag2(tmp_path: Path, jpeg_frames: Any, mode: str, plugin: str) -> None:
    """Compressed bags (as `ros2 bag record --compression-mode file|message`) read the same."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    frames = jpeg_frames(4)
    path = tmp_path / "zstd"
    writer = Ros2Writer(path, version=8, storage_plugin=StoragePlugin[plugin])
    writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    writer.open()
    conn = writer.add_connection(CAM, "sensor_msgs/msg/CompressedImage", typestore=store)
    for f in frames:
        stamp = types["builtin_interfaces/msg/Time"](
            sec=f.stamp_ns // 10**9, nanosec=f.stamp_ns % 10**9
        )
        msg = types["sensor_msgs/msg/CompressedImage"](
            header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="c"),
            format="jpeg",
            data=np.frombuffer(f.data, np.uint8),
        )
        writer.write(conn, f.stamp_ns, store.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))
    writer.close()
    with open_bag(path) as bag:
        assert frames_digest(bag.frames()) == frames_digest(frames)
