"""Open any supported bag by looking at what it is, not at its name."""

from __future__ import annotations

import os
from pathlib import Path

from replay.bags.common import Bag
from replay.bags.mcap_bag import MCAP_MAGIC, McapBag
from replay.bags.rosbags_bag import Ros1Bag, Rosbag2Bag
from replay.errors import BagError

__all__ = ["open_bag"]

_ROS1_MAGIC = b"#ROSBAG V"
_SQLITE_MAGIC = b"SQLite format 3\x00"


def open_bag(path: str | os.PathLike[str]) -> Bag:
    """Open an MCAP file, a ROS 1 bag or a rosbag2 directory (or one of its storage files).

    The kind is told by the content: a directory (or its ``metadata.yaml``) is rosbag2, a file
    starting with the MCAP magic is MCAP, one starting with ``#ROSBAG V`` is ROS 1, an SQLite
    file is a rosbag2 storage file.

    Args:
        path: the bag.

    Returns:
        The open bag; close it (or use it as a context manager).

    Raises:
        BagError: naming the path and the problem: missing, empty, not a bag, corrupt, truncated.
    """
    p = Path(path)
    if p.name == "metadata.yaml" and p.is_file():
        p = p.parent
    if not p.exists():
        raise BagError(f"{p}: no such file or directory")
    if p.is_dir():
        return Rosbag2Bag(p)
    try:
        with p.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise BagError(f"{p}: cannot read: {err.strerror}") from err
    if not head:
        raise BagError(f"{p}: empty file, not a bag")
    if head.startswith(MCAP_MAGIC):
        return McapBag(p)
    if head.startswith(_ROS1_MAGIC):
        return Ros1Bag(p)
    if head.startswith(_SQLITE_MAGIC):
        if p.suffix != ".db3":
            raise BagError(f"{p}: an SQLite file; a rosbag2 storage file must be named *.db3")
        return Rosbag2Bag(p)
    raise BagError(
        f"{p}: not a bag (expected MCAP, a ROS 1 bag or a rosbag2 directory); "
        f"it starts with {head!r}"
    )
