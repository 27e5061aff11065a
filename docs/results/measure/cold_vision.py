"""The vision pipeline back to back against after a pause, as at a trigger in the service.

Times decode, detect and pose on 60 frames of ``data/bags/paper-short-seed1.mcap``: back to
back; after a 0.3 s sleep each (caches gone cold, as between triggers); and after the sleep
plus a 10 ms busy spin (if clock frequency were the cause, the spin would restore the speed).
Run from the repository root::

    .venv/bin/python docs/results/measure/cold_vision.py
"""

from __future__ import annotations

import statistics
import time

from controller.config import load_config
from controller.records import Frame
from controller.vision.detector import decode_frame
from controller.vision.sensor import VisionSensor
from replay.bags.open import open_bag


def _run(sensor: VisionSensor, frames: list[Frame], sleep_s: float, spin_s: float) -> None:
    parts: dict[str, list[float]] = {"decode": [], "detect": [], "pose": [], "total": []}
    for frame in frames:
        if sleep_s:
            time.sleep(sleep_s)
        end = time.perf_counter() + spin_s
        while time.perf_counter() < end:
            pass
        t0 = time.perf_counter()
        gray = decode_frame(frame)
        t1 = time.perf_counter()
        found = sensor.detector.detect(gray, sensor.target.ids)
        t2 = time.perf_counter()
        if found:
            sensor.estimator.estimate(found[0].corners_px, None)
        t3 = time.perf_counter()
        for key, value in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0), strict=True):
            parts[key].append(value * 1e3)
    row = ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in parts.items())
    print(f"sleep {sleep_s:g} s, spin {spin_s * 1e3:g} ms: median ms {row}")


def main() -> None:
    sensor = VisionSensor(load_config("paper-short"))
    with open_bag("data/bags/paper-short-seed1.mcap") as bag:
        frames = list(bag.frames())[::3][:60]
    for sleep_s, spin_s in ((0.0, 0.0), (0.3, 0.0), (0.3, 0.01)):
        _run(sensor, frames, sleep_s, spin_s)


if __name__ == "__main__":
    main()
