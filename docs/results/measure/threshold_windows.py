"""Marker detection with OpenCV's three adaptive-threshold windows against two, in murky water.

Renders 150 frames (30 visible poses at each of 0.35, 0.6, 1.0, 1.5, 2.0 m) per turbidity and
prints, per window set, how many frames lost the marker, the RMS corner error against the
renderer's exact corners, and the median detection time (back to back). Run from the
repository root::

    .venv/bin/python docs/results/measure/threshold_windows.py
"""

from __future__ import annotations

import time

import numpy as np

from controller.config import Config, VisionConfig
from controller.vision.bench import sample_visible
from controller.vision.detector import MarkerDetector, decode_frame
from controller.vision.sensor import VisionSensor

WINDOWS = ((3, 13, 23), (3, 13))
DISTANCES = (0.35, 0.6, 1.0, 1.5, 2.0)


def main() -> None:
    for turbidity in (1.0, 2.0, 3.0):
        sensor = VisionSensor(Config(vision=VisionConfig(turbidity=turbidity)))
        rng = np.random.default_rng(3)
        detectors = {w: MarkerDetector("DICT_6X6_250", threshold_windows_px=w) for w in WINDOWS}
        errors: dict[tuple[int, ...], list[float]] = {w: [] for w in WINDOWS}
        lost = dict.fromkeys(WINDOWS, 0)
        times: dict[tuple[int, ...], list[float]] = {w: [] for w in WINDOWS}
        for dist in DISTANCES:
            for i, x in enumerate(sample_visible(sensor, rng, dist, 30, margin_px=5.0)):
                frame, truth = sensor.render(x, seed=i, stamp_ns=0)
                gray = decode_frame(frame)
                for w, det in detectors.items():
                    start = time.perf_counter()
                    found = [d for d in det.detect(gray) if d.marker_id == 23]
                    times[w].append((time.perf_counter() - start) * 1e3)
                    if not found:
                        lost[w] += 1
                        continue
                    diff = found[0].corners_px - truth
                    errors[w].append(float(np.sqrt(np.mean(np.sum(diff * diff, axis=1)))))
        for w in WINDOWS:
            e = np.asarray(errors[w])
            print(
                f"turbidity {turbidity:g} windows {list(w)}: lost {lost[w]} of "
                f"{lost[w] + e.size}, corner RMS px median {np.median(e):.3f} "
                f"p95 {np.percentile(e, 95):.3f} max {e.max():.3f}; "
                f"detection ms median {np.median(times[w]):.3f}"
            )


if __name__ == "__main__":
    main()
