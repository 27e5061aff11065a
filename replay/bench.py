"""Replay speed: real-time factor and frames per second on recorded bags (for ``bench``).

Each bag is replayed ``repeat`` times in self-triggered mode (or whatever rule the config
names) and the median is kept, so a cold first run (imports, first solve) does not decide the
number; bags and config are the caller's (the sample recordings in ``data/``).
"""

from __future__ import annotations

import os
import statistics
from collections.abc import Sequence

from controller.config import Config
from replay.run import replay_bag

__all__ = ["bench_replay"]


def bench_replay(
    bags: Sequence[str | os.PathLike[str]], cfg: Config, *, repeat: int = 3
) -> dict[str, object]:
    """Replay each bag ``repeat`` times; medians of real-time factor and frames per second.

    Returns:
        ``{"realtime_factor": f, "frames_per_s": f, "bags": [{"bag", "samples", "triggers",
        "frames", "realtime_factor", "frames_per_s"}]}`` where the top-level numbers are the
        smallest over the bags (the figure a claim like "at least 50x" must hold for).

    Raises:
        ValueError: no bags, or ``repeat < 1``.
        BagError: a bag is unreadable.
    """
    if not bags:
        raise ValueError("bench_replay needs at least one bag")
    if repeat < 1:
        raise ValueError(f"repeat must be at least 1, got {repeat}")
    rows: list[dict[str, object]] = []
    for bag in bags:
        runs = [replay_bag(bag, cfg) for _ in range(repeat)]
        rows.append(
            {
                "bag": str(bag),
                "samples": runs[0].samples,
                "triggers": runs[0].triggers,
                "frames": runs[0].frames,
                "realtime_factor": statistics.median(r.realtime_factor for r in runs),
                "frames_per_s": statistics.median(r.frames_per_s for r in runs),
            }
        )
    return {
        "realtime_factor": min(float(str(r["realtime_factor"])) for r in rows),
        "frames_per_s": min(float(str(r["frames_per_s"])) for r in rows),
        "bags": rows,
    }
