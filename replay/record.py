"""Recording a run as a camera bag that ``replay`` can check sample for sample.

A recording holds the camera stream (``/camera/image/compressed``), the true state
(``/sim/ground_truth``, JSON ``{"stamp_ns", "x": [chi, y, z, psi]}``) and the decisions taken
live (``/servo/decision``, one :func:`controller.records.decision_to_dict` JSON per sample), as
MCAP (ROS 2, CDR), ROS 1 bag or rosbag2. Replaying it must reproduce those decisions, which holds
only if the replay's samples fall where the live ones did: replay takes ``t0`` from the first
frame and stops after the last one, so the first frame must be stamped at the first decision and
no frame may come after the last sample's period. :func:`record_run` checks both.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

from controller.records import Decision, Frame, State, decision_to_dict
from replay.bags import BagKind, BagWriter, Rosbag2Storage
from replay.decisions import DECISION_TOPIC, GROUND_TRUTH_TOPIC
from replay.errors import OutputError

__all__ = ["CAMERA_TOPIC", "record_run"]

CAMERA_TOPIC = "/camera/image/compressed"


def record_run(
    path: str | os.PathLike[str],
    *,
    frames: Iterable[Frame],
    decisions: Sequence[Decision],
    dt_ns: int,
    ground_truth: Iterable[tuple[int, State]] = (),
    kind: BagKind | None = None,
    storage: Rosbag2Storage = "sqlite3",
    camera_topic: str = CAMERA_TOPIC,
) -> dict[str, int]:
    """Write a run as one bag, atomically.

    Args:
        path: the bag (``.mcap``, ``.bag``, or a rosbag2 directory; see ``kind``).
        frames: the camera stream in stamp order, at the camera rate; it must contain the frame
            each trigger's VTA saw, stamped at or before that sample.
        decisions: the live decisions, one per sample.
        dt_ns: the sample period.
        ground_truth: ``(stamp_ns, true state)`` pairs.
        kind: the container; by default from the path.
        storage: the rosbag2 storage plugin.
        camera_topic: the camera topic.

    Returns:
        Messages written per topic.

    Raises:
        OutputError: the bag cannot be written, or the frames would not replay on the live
            samples (first frame not at the first decision, a frame after the last period,
            stamps out of order).
    """
    if not decisions:
        raise OutputError(f"{path}: nothing to record, no decisions")
    t0 = decisions[0].stamp_ns
    end = decisions[-1].stamp_ns + dt_ns  # replay would add a sample for any frame from here on
    with BagWriter(path, kind=kind, storage=storage) as bag:
        previous: int | None = None
        for i, frame in enumerate(frames):
            if previous is None and frame.stamp_ns != t0:
                raise OutputError(
                    f"{path}: the first frame is stamped {frame.stamp_ns} ns, the first decision "
                    f"{t0} ns; replay takes t0 from the first frame, they must be equal"
                )
            if previous is not None and frame.stamp_ns < previous:
                raise OutputError(f"{path}: frame {i} is stamped before frame {i - 1}")
            if frame.stamp_ns >= end:
                raise OutputError(
                    f"{path}: frame {i} is stamped {frame.stamp_ns} ns, after the last sample's "
                    f"period ends ({end} ns): replay would decide one sample more than the run"
                )
            previous = frame.stamp_ns
            bag.add_frame(camera_topic, frame)
        if previous is None:
            raise OutputError(f"{path}: nothing to record, no frames")
        for stamp_ns, x in ground_truth:
            bag.add_json(GROUND_TRUTH_TOPIC, stamp_ns, {"stamp_ns": stamp_ns, "x": list(x)})
        for decision in decisions:
            bag.add_json(DECISION_TOPIC, decision.stamp_ns, decision_to_dict(decision))
    return dict(bag.counts)
