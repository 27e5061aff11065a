"""Camera bags: readers for MCAP (ROS 2), ROS 1 bags and rosbag2, and writers for all three."""

from replay.bags.common import (
    COMPRESSED_IMAGE,
    IMAGE,
    IMAGE_TYPES,
    RAW_ENCODINGS,
    STRING,
    Bag,
    TopicInfo,
    choose_image_topic,
    frames_digest,
)
from replay.bags.mcap_bag import McapBag
from replay.bags.open import open_bag
from replay.bags.rosbags_bag import Ros1Bag, Rosbag2Bag
from replay.bags.writer import BagKind, BagWriter, Rosbag2Storage, kind_for_path, write_bag

__all__ = [
    "COMPRESSED_IMAGE",
    "IMAGE",
    "IMAGE_TYPES",
    "RAW_ENCODINGS",
    "STRING",
    "Bag",
    "BagKind",
    "BagWriter",
    "McapBag",
    "Ros1Bag",
    "Rosbag2Bag",
    "Rosbag2Storage",
    "TopicInfo",
    "choose_image_topic",
    "frames_digest",
    "kind_for_path",
    "open_bag",
    "write_bag",
]
