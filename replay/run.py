"""One replay: a camera bag through the sampling rule, the vision tracking algorithm and the
scheduler, exactly as ``sim`` and the live service call them.

At each sample ``k`` the scheduler steps with a measurement function that is only called at a
trigger; it decodes the sample's frame (the newest at or before ``t0 + k dt``) then and only
then. Frames between triggers are read from the bag, still compressed, and dropped.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from controller.config import Config
from controller.records import Decision, Frame, Measurement, State
from controller.scheduler import Scheduler
from replay.bags import STRING, open_bag
from replay.decisions import (
    DECISION_TOPIC,
    TriggeredFrame,
    decisions_digest,
    read_recorded_decisions,
)
from replay.progress import ProgressBar
from replay.sampling import Sample, dt_to_ns, sample_frames

__all__ = ["FrameSensor", "ReplayResult", "replay_bag"]

FrameSensor = Callable[[Frame, State | None], Measurement]
"""The VTA on one frame with the scheduler's prior: ``VisionSensor(cfg).from_frame``."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayResult:
    """What a replay decided, and how fast.

    Attributes:
        bag: the bag path as given.
        kind: ``"mcap"``, ``"rosbag1"`` or ``"rosbag2"``.
        topic: the camera topic replayed.
        frames: frames read from the bag (the stream stops early when ``steps`` caps it).
        decisions: one per sample.
        triggered: the frames the VTA ran on, with what it found (when asked to keep them).
        recorded: the decisions the bag carries on ``/servo/decision`` (a ``sim --record``
            recording), ``None`` when it carries none.
        wall_s: wall time of the replay loop.
        dt_s: the sample period.
    """

    bag: str
    kind: str
    topic: str
    frames: int
    decisions: tuple[Decision, ...]
    triggered: tuple[TriggeredFrame, ...]
    recorded: tuple[Decision, ...] | None
    wall_s: float
    dt_s: float

    @property
    def samples(self) -> int:
        """Samples decided."""
        return len(self.decisions)

    @property
    def triggers(self) -> int:
        """Samples at which the VTA and the OCP ran."""
        return sum(1 for d in self.decisions if d.triggered)

    @property
    def digest(self) -> str:
        """:func:`replay.decisions.decisions_digest` of the decisions."""
        return decisions_digest(self.decisions)

    @property
    def realtime_factor(self) -> float:
        """Recorded time replayed per second of wall time (``samples * dt / wall_s``)."""
        return self.samples * self.dt_s / self.wall_s if self.wall_s > 0 else float("inf")

    @property
    def frames_per_s(self) -> float:
        """Frames read per second of wall time."""
        return self.frames / self.wall_s if self.wall_s > 0 else float("inf")

    def summary(self) -> dict[str, Any]:
        """The JSON keys of DESIGN.md's ``replay`` output (without the golden's ``mismatches``)."""
        return {
            "bag": self.bag,
            "kind": self.kind,
            "topic": self.topic,
            "frames": self.frames,
            "samples": self.samples,
            "triggers": self.triggers,
            "decisions_digest": self.digest,
            "wall_s": self.wall_s,
            "realtime_factor": self.realtime_factor,
            "frames_per_s": self.frames_per_s,
        }


def _counted(
    frames: Iterable[Frame], counter: list[int], bar: ProgressBar | None
) -> Iterator[Frame]:
    for frame in frames:
        counter[0] += 1
        if bar is not None:
            bar.update()
        yield frame


def replay_bag(
    path: str | os.PathLike[str],
    cfg: Config,
    *,
    topic: str | None = None,
    sensor: FrameSensor | None = None,
    steps: int | None = None,
    keep_frames: bool = False,
    quiet: bool = True,
    timer: Callable[[], float] = time.perf_counter,
) -> ReplayResult:
    """Replay one bag under ``cfg`` (its trigger rule, OCP, camera and marker).

    Args:
        path: the bag (MCAP, ROS 1, rosbag2).
        cfg: the configuration.
        topic: the camera topic, required when the bag has several.
        sensor: the VTA; by default ``controller.vision.sensor.VisionSensor(cfg).from_frame``.
        steps: the most samples to replay (default: up to the last frame).
        keep_frames: keep the triggered frames and detections (for an MCAP decision log).
        quiet: no progress bar (it draws only on a terminal anyway).
        timer: the clock of the timings in decisions (never used to decide).

    Raises:
        BagError: the bag is unreadable, has no usable image topic, or its stamps go backwards.
        VisionError: the camera or marker configuration is unusable.
        SolverError: the OCP cannot be built.
    """
    if sensor is None:
        from controller.vision.sensor import VisionSensor  # opencv only when replaying

        sensor = VisionSensor(cfg).from_frame
    vta: FrameSensor = sensor
    dt_ns = dt_to_ns(cfg.model.dt)
    decisions: list[Decision] = []
    triggered: list[TriggeredFrame] = []
    counter = [0]
    with open_bag(path) as bag:
        name = bag.image_topic(topic)
        source = f"{bag.path}: topic {name}"
        info = bag.topics.get(DECISION_TOPIC)
        recorded = (
            tuple(read_recorded_decisions(bag))
            if info is not None and info.msgtype == STRING
            else None
        )
        with ProgressBar(
            bag.frame_count(name), label=f"replay {bag.path.name}", quiet=quiet
        ) as bar:
            frames = _counted(bag.frames(name), counter, bar)
            sched: Scheduler | None = None
            start = time.perf_counter()
            for sample in sample_frames(frames, dt_ns, steps=steps, source=source):
                if sched is None:
                    sched = Scheduler(cfg, timer=timer, t0_ns=sample.stamp_ns)
                    start = time.perf_counter()  # the OCP build is not replay time

                def measure(prior: State | None, at: Sample = sample) -> Measurement:
                    measurement = vta(at.frame, prior)  # the only place a frame is decoded
                    if keep_frames:
                        triggered.append(
                            TriggeredFrame(
                                k=at.k,
                                stamp_ns=at.stamp_ns,
                                frame=at.frame,
                                observation=measurement.observation,
                            )
                        )
                    return measurement

                decisions.append(sched.step(sample.k, measure))
            wall_s = time.perf_counter() - start
        kind = bag.kind
    return ReplayResult(
        bag=str(path),
        kind=kind,
        topic=name,
        frames=counter[0],
        decisions=tuple(decisions),
        triggered=tuple(triggered),
        recorded=recorded,
        wall_s=wall_s,
        dt_s=cfg.model.dt,
    )
