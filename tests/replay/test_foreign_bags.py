"""``auv-servo replay`` on camera bags that other tools wrote, as a vehicle team would bring them.

Neither bag goes through :class:`replay.bags.BagWriter`: one MCAP is written by ``mcap-ros2``'s
writer with the message definitions ``ros2 bag record`` stores (typed out here), LZ4 chunks,
image_transport's ``"bgr8; jpeg compressed bgr8"`` format, receive times a few milliseconds after
the header stamps, an epoch time base and a second, non-image topic; one ROS 1 bag is written by
``rosbags``' own writer with raw ``bgr8`` ``sensor_msgs/Image`` frames at a camera rate below the
sample rate. The frames are the synthetic camera's pictures of a known slow drift, so what the
vision measured at a trigger can be checked against the pose the frame was rendered at. Such bags
carry no decisions and no configuration: replay runs them under ``--config``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as McapRos2Writer
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from controller.config import Config, load_config
from controller.records import State
from controller.vision.sensor import VisionSensor
from replay.cli import register

T0_NS = 1_700_000_000_123_456_789
DURATION_NS = 4_500_000_000

_TIME = "int32 sec\nuint32 nanosec"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
_SEP = "=" * 80
COMPRESSED_IMAGE_MSGDEF = (
    f"std_msgs/Header header\nstring format\nuint8[] data\n{_SEP}\nMSG: std_msgs/Header\n"
    f"{_HEADER}\n{_SEP}\nMSG: builtin_interfaces/Time\n{_TIME}\n"
)


@dataclass(frozen=True)
class Foreign:
    path: Path
    stamps: list[int]
    truth: list[State]


def _truth(t_ns: int) -> State:
    """A slow drift from the paper's start pose: 0.1 m closer, 0.05 m to the left, a bit of yaw."""
    f = (t_ns - T0_NS) / DURATION_NS
    return State(-1.2 + 0.1 * f, 0.45 - 0.05 * f, 0.1, -0.401 + 0.05 * f)


def _frames(cfg: Config, rate_hz: float) -> tuple[list[int], list[State], list[bytes]]:
    sensor = VisionSensor(cfg)
    period = round(1e9 / rate_hz)
    stamps = list(range(T0_NS, T0_NS + DURATION_NS + 1, period))
    truth = [_truth(t) for t in stamps]
    jpegs = [
        sensor.render(x, seed=i, stamp_ns=t)[0].data
        for i, (t, x) in enumerate(zip(stamps, truth, strict=True))
    ]
    return stamps, truth, jpegs


@pytest.fixture(scope="module")
def paper() -> Config:
    return load_config("paper")


@pytest.fixture(scope="module")
def foreign_mcap(paper: Config, tmp_path_factory: pytest.TempPathFactory) -> Foreign:
    stamps, truth, jpegs = _frames(paper, 15.0)
    path = tmp_path_factory.mktemp("foreign") / "bluerov_2024-05-01.mcap"
    with path.open("wb") as f:
        writer = McapRos2Writer(f, compression=CompressionType.LZ4)
        image = writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE_MSGDEF)
        battery = writer.register_msgdef("std_msgs/msg/Float32", "float32 data\n")
        for i, (stamp, data) in enumerate(zip(stamps, jpegs, strict=True)):
            sec, nsec = divmod(stamp, 1_000_000_000)
            message = {
                "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera_optical"},
                "format": "bgr8; jpeg compressed bgr8",
                "data": data,
            }
            received = stamp + 3_000_000 + 97 * (i % 5)  # transport latency, jittered
            topic = "/bluerov2/camera/image_raw/compressed"
            writer.write_message(topic, image, message, log_time=received, publish_time=received)
            if i % 3 == 0:
                writer.write_message(
                    "/bluerov2/battery", battery, {"data": 15.9}, log_time=received + 1
                )
        writer.finish()  # type: ignore[no-untyped-call]
    return Foreign(path=path, stamps=stamps, truth=truth)


@pytest.fixture(scope="module")
def foreign_ros1(paper: Config, tmp_path_factory: pytest.TempPathFactory) -> Foreign:
    stamps, truth, jpegs = _frames(paper, 5.0)  # slower than the 0.15 s samples
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    path = tmp_path_factory.mktemp("foreign") / "dive.bag"
    with Ros1Writer(path) as writer:
        conn = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=store)
        for seq, (stamp, data) in enumerate(zip(stamps, jpegs, strict=True)):
            bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            assert bgr is not None
            height, width = bgr.shape[:2]
            sec, nsec = divmod(stamp, 1_000_000_000)
            header = types["std_msgs/msg/Header"](
                seq=seq,
                stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                frame_id="camera",
            )
            msg = types["sensor_msgs/msg/Image"](
                header=header,
                height=height,
                width=width,
                encoding="bgr8",
                is_bigendian=0,
                step=width * 3,
                data=np.ascontiguousarray(bgr).reshape(-1),
            )
            writer.write(conn, stamp, store.serialize_ros1(msg, "sensor_msgs/msg/Image"))
    return Foreign(path=path, stamps=stamps, truth=truth)


def _replay(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict[str, object], str]:
    parser = argparse.ArgumentParser(prog="auv-servo")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["replay", *argv, "--json"])
    code: int = args.func(args)
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out else {}, captured.err


@pytest.mark.parametrize("which", ["foreign_mcap", "foreign_ros1"])
def test_a_bag_from_another_tool_replays_and_measures_the_pose_it_shows(
    which: str,
    paper: Config,
    tmp_path: Path,
    request: pytest.FixtureRequest,
    capsys: pytest.CaptureFixture[str],
) -> None:
    bag: Foreign = request.getfixturevalue(which)
    scenario = str(paper.source)
    log = tmp_path / "decisions.jsonl"
    code, first, err = _replay(capsys, str(bag.path), "--config", scenario, "--out", str(log))
    assert code == 0, err
    dt_ns = round(paper.model.dt * 1e9)
    assert first["frames"] == len(bag.stamps)
    assert first["samples"] == (bag.stamps[-1] - bag.stamps[0]) // dt_ns + 1
    assert first["config_source"] == "given"
    assert (first["recorded_mismatches"], first["recorded_config_digest"]) == (None, None)
    triggers = first["triggers"]
    assert isinstance(triggers, int)
    assert triggers >= 2
    # What the vision measured at each trigger is the pose of the frame that sample used: the
    # newest frame stamped at or before the sample time.
    decisions = [json.loads(line) for line in log.read_text(encoding="utf-8").splitlines()]
    measured = 0
    for d in decisions:
        if not d["triggered"] or d["x"] is None:  # lost or rejected: nothing measured
            continue
        i = max(j for j, t in enumerate(bag.stamps) if t <= d["stamp_ns"])
        x, truth = d["x"], bag.truth[i]
        assert math.dist(x[:3], truth[:3]) < 0.03, (d["k"], x, truth)
        assert abs(x[3] - truth.psi) < 0.03, (d["k"], x, truth)
        measured += 1
    assert measured >= 2
    assert decisions[0]["triggered"] and decisions[0]["stamp_ns"] == bag.stamps[0]
    code, second, _ = _replay(capsys, str(bag.path), "--config", scenario)
    assert code == 0
    assert second["decisions_digest"] == first["decisions_digest"]
    assert second["triggers"] == triggers
