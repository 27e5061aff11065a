"""Timing of the vision tracking algorithm on rendered 640x480 JPEG frames, and the pose
sampling that the timing and the accuracy tests share.

Run ``python -m controller.vision.bench [N]`` to print the numbers; ``bench`` of the console
script calls :func:`bench_vision`. The baseline measured in the same run is the naive path
(decode to colour, detect on the colour image): the product decodes straight to grey.
"""

from __future__ import annotations

import math
import statistics
import sys
import time

import cv2
import numpy as np

from controller.config import Config
from controller.records import Frame, State
from controller.vision.detector import decode_frame
from controller.vision.sensor import VisionSensor

__all__ = [
    "bench_frames",
    "bench_vision",
    "main",
    "pose_at",
    "pose_errors",
    "sample_visible",
    "visible",
]


def pose_at(dist: float, off_axis: float, elevation: float, look: float) -> State:
    """The camera ``dist`` m from the target centre, ``off_axis`` rad right of the target's
    normal, ``elevation`` rad below it, heading ``look`` rad right of the line of sight."""
    ce = math.cos(elevation)
    p = (
        -dist * ce * math.cos(off_axis),
        dist * ce * math.sin(off_axis),
        dist * math.sin(elevation),
    )
    return State(p[0], p[1], p[2], math.atan2(-p[1], -p[0]) + look)


def visible(sensor: VisionSensor, x: State, margin_px: float = 10.0) -> bool:
    """Whether every target corner projects ``margin_px`` inside the image at state ``x``."""
    if not x.chi < 0.0:
        return False
    corners = sensor.renderer.corners(x) if _in_front(sensor, x) else None
    return corners is not None and sensor.camera.inside(corners, margin_px)


def _in_front(sensor: VisionSensor, x: State) -> bool:
    from controller.vision.pose import state_to_camera_pose

    r_ct, t_ct = state_to_camera_pose(x)
    return bool(np.all((sensor.target.all_corners @ r_ct.T + t_ct)[:, 2] > 0.0))


def sample_visible(
    sensor: VisionSensor,
    rng: np.random.Generator,
    dist: float,
    n: int,
    *,
    margin_px: float = 10.0,
    max_off_axis_deg: float = 40.0,
    max_elevation_deg: float = 15.0,
    max_look_deg: float = 30.0,
) -> list[State]:
    """``n`` poses ``dist`` m from the target, uniform in off-axis angle, elevation and look
    angle within the bounds, kept when :func:`visible` (rejection sampling)."""
    out: list[State] = []
    for _ in range(1000 * n):
        if len(out) == n:
            break
        x = pose_at(
            dist,
            math.radians(rng.uniform(-max_off_axis_deg, max_off_axis_deg)),
            math.radians(rng.uniform(-max_elevation_deg, max_elevation_deg)),
            math.radians(rng.uniform(-max_look_deg, max_look_deg)),
        )
        if visible(sensor, x, margin_px):
            out.append(x)
    if len(out) < n:
        raise ValueError(f"found only {len(out)} of {n} visible poses at {dist} m")
    return out


def pose_errors(estimate: State, truth: State) -> tuple[float, float]:
    """Position error (m) and yaw error (degrees) of an estimate."""
    yaw = math.degrees(abs((estimate.psi - truth.psi + math.pi) % (2.0 * math.pi) - math.pi))
    return math.dist(estimate[:3], truth[:3]), yaw


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def bench_frames(
    n: int, cfg: Config | None = None
) -> tuple[VisionSensor, list[tuple[Frame, State]], list[float]]:
    """``n`` rendered JPEG frames at poses spread over 0.6 .. 1.5 m, with the true states and
    the render + encode time of each (ms)."""
    cfg = cfg if cfg is not None else Config()
    sensor = VisionSensor(cfg)
    rng = np.random.default_rng(12345)
    frames: list[tuple[Frame, State]] = []
    render_ms: list[float] = []
    while len(frames) < n:
        dist = rng.uniform(0.6, 1.5)
        bearing = rng.uniform(-0.5, 0.5)
        p = (-dist * math.cos(bearing), dist * math.sin(bearing), rng.uniform(-0.1, 0.1) * dist)
        psi = math.atan2(-p[1], -p[0]) + rng.uniform(-0.2, 0.2)
        x = State(p[0], p[1], p[2], psi)
        if not sensor.camera.inside(sensor.renderer.corners(x), 20.0):
            continue
        t = time.perf_counter()
        frame, _ = sensor.render(x, seed=len(frames), stamp_ns=len(frames))
        render_ms.append((time.perf_counter() - t) * 1e3)
        frames.append((frame, x))
    return sensor, frames, render_ms


def bench_vision(n: int = 200) -> dict[str, float]:
    """Decode + detect + pose time per 640x480 JPEG frame (the sensor's ``vta_ms``).

    Returns:
        Milliseconds: ``median`` and ``p99`` of the whole VTA, ``decode_median``,
        ``detect_median`` (detect + pose), ``render_median`` (the synthetic camera, JPEG
        included), ``baseline_median`` (colour decode + detect + pose, the naive path), and
        ``frames`` (how many frames) and ``detected`` (the fraction with a state).
    """
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    sensor, frames, render_ms = bench_frames(n)
    for frame, x in frames[:1]:  # warm the detector's buffers
        sensor.from_frame(frame, x)
    vta: list[float] = []
    decode: list[float] = []
    baseline: list[float] = []
    detected = 0
    for frame, x in frames:
        m = sensor.from_frame(frame, x)
        vta.append(m.vta_ms)
        detected += m.state is not None
        t = time.perf_counter()
        decode_frame(frame)
        decode.append((time.perf_counter() - t) * 1e3)
        t = time.perf_counter()
        colour = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
        sensor.from_image(np.asarray(colour, dtype=np.uint8), x)
        baseline.append((time.perf_counter() - t) * 1e3)
    median_vta = statistics.median(vta)
    median_decode = statistics.median(decode)
    return {
        "median": median_vta,
        "p99": _percentile(vta, 99.0),
        "decode_median": median_decode,
        "detect_median": max(median_vta - median_decode, 0.0),
        "render_median": statistics.median(render_ms),
        "baseline_median": statistics.median(baseline),
        "frames": float(n),
        "detected": detected / n,
    }


def main(argv: list[str] | None = None) -> int:
    """Print :func:`bench_vision`'s numbers; ``argv[0]`` is the frame count (default 200)."""
    args = sys.argv[1:] if argv is None else argv
    n = int(args[0]) if args else 200
    res = bench_vision(n)
    print(f"vision on {n} rendered 640x480 JPEG frames (ms per frame):")
    print(f"  decode + detect + pose   median {res['median']:.3f}  p99 {res['p99']:.3f}")
    print(f"    of which grey decode   median {res['decode_median']:.3f}")
    print(f"  baseline (colour decode) median {res['baseline_median']:.3f}")
    print(f"  render + JPEG encode     median {res['render_median']:.3f}")
    print(f"  detected                 {100 * res['detected']:.1f} %")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
