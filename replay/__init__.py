"""Recorded camera bags (MCAP, ROS 1, rosbag2) through vision and controller, and golden checks."""

from replay.errors import BagError, ReplayError

__all__ = ["BagError", "ReplayError"]
