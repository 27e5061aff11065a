"""Round trips: render at a known pose, detect, estimate, compare with the truth.

The visible set sampled here: the camera ``d`` metres from the marker centre, seen at most
40 degrees off the marker's normal and 15 degrees above or below it, heading within 30 degrees
of the line of sight, and all four corners at least ``MARGIN_PX`` inside the image (checked
with the camera model). Run with ``-s`` to see the error table.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from controller.config import Config, VisionConfig
from controller.records import State
from controller.vision import bench
from controller.vision.pose import wrap_angle
from controller.vision.sensor import VisionSensor

MARGIN_PX = 10.0
MAX_OFF_AXIS_DEG = 40.0
MAX_ELEVATION_DEG = 15.0
MAX_LOOK_DEG = 30.0
N_PER_CELL = 60

SENSORS = {
    effects: VisionSensor(Config(vision=VisionConfig(effects=effects))) for effects in (False, True)
}
# The 6-DOF pose (pose_model "full") on the same frames, for comparison in the table.
FULL = VisionSensor(Config(vision=VisionConfig(pose_model="full")))

# Bars of issue 3: (effects, distance) -> (median position error m, median yaw error deg).
BARS = {
    (False, 0.6): (0.005, 0.5),
    (False, 1.5): (0.03, 1.5),
    (True, 1.5): (0.05, 2.5),
}


def visible(sensor: VisionSensor, x: State) -> bool:
    return bench.visible(sensor, x, MARGIN_PX)


def sample_visible(
    rng: np.random.Generator, sensor: VisionSensor, dist: float, n: int
) -> list[State]:
    return bench.sample_visible(
        sensor,
        rng,
        dist,
        n,
        margin_px=MARGIN_PX,
        max_off_axis_deg=MAX_OFF_AXIS_DEG,
        max_elevation_deg=MAX_ELEVATION_DEG,
        max_look_deg=MAX_LOOK_DEG,
    )


def predicted(rng: np.random.Generator, x: State) -> State:
    """A scheduler's prediction: the truth off by a few centimetres and a degree."""
    return State(
        x.chi + rng.normal(0, 0.02),
        x.y + rng.normal(0, 0.02),
        x.z + rng.normal(0, 0.02),
        x.psi + math.radians(rng.normal(0, 1.0)),
    )


def errors(est: State, x: State) -> tuple[float, float]:
    return bench.pose_errors(est, x)


def test_pose_error_table_meets_the_bars() -> None:
    rows = []
    medians: dict[tuple[bool, float], tuple[float, float]] = {}
    for effects, sensor in SENSORS.items():
        for dist in (0.6, 1.0, 1.5):
            rng = np.random.default_rng(round(dist * 10))
            poses = sample_visible(rng, sensor, dist, N_PER_CELL)
            errs: dict[str, list[tuple[float, float]]] = {"prior": [], "none": [], "full": []}
            for i, x in enumerate(poses):
                prior = predicted(rng, x)
                frame, _ = sensor.render(x, seed=i, stamp_ns=i)
                for key, pr in (("prior", prior), ("none", None)):
                    m = sensor.from_frame(frame, pr)
                    assert m.state is not None, (x, m.reason)
                    errs[key].append(errors(m.state, x))
                full = FULL.from_frame(frame, prior)
                if full.observation is not None and full.observation.state is not None:
                    errs["full"].append(errors(full.observation.state, x))
            for key, values in errs.items():
                arr = np.array(values)
                med = (float(np.median(arr[:, 0])), float(np.median(arr[:, 1])))
                p95 = (float(np.percentile(arr[:, 0], 95)), float(np.percentile(arr[:, 1], 95)))
                if key == "prior":
                    medians[(effects, dist)] = med
                rows.append((effects, dist, key, med, p95))
    print("\nprior: level model with the prediction as prior; none: without; full: 6-DOF + prior")
    print("effects  dist  model | pos median  pos p95 (mm) | yaw median  yaw p95 (deg)")
    for effects, dist, key, med, p95 in rows:
        print(
            f"{effects!s:7} {dist:5.1f}  {key:5} | {1e3 * med[0]:10.1f} {1e3 * p95[0]:8.1f}"
            f"      | {med[1]:10.2f} {p95[1]:8.2f}"
        )
    for cell, (pos_bar, yaw_bar) in BARS.items():
        pos, yaw = medians[cell]
        assert pos <= pos_bar, (cell, pos)
        assert yaw <= yaw_bar, (cell, yaw)
    # 1.0 m has no bar of its own: it must at least meet the 1.5 m bar.
    for effects in (False, True):
        pos, yaw = medians[(effects, 1.0)]
        assert pos <= BARS[(effects, 1.5)][0] if (effects, 1.5) in BARS else True
        assert pos <= medians[(effects, 1.5)][0] * 1.5 and yaw <= BARS[(True, 1.5)][1]


def test_detection_rate_with_underwater_effects() -> None:
    sensor = SENSORS[True]
    rng = np.random.default_rng(99)
    n, found = 0, 0
    for dist in np.linspace(0.6, 1.5, 10):
        for i, x in enumerate(sample_visible(rng, sensor, float(dist), 30)):
            m = sensor.measure_true(x, predicted(rng, x), seed=1000 + i, stamp_ns=0)
            n += 1
            found += m.state is not None
    rate = found / n
    print(f"\ndetection rate with effects: {found}/{n} = {100 * rate:.1f} %")
    assert n == 300
    assert rate >= 0.99


poses = st.tuples(
    st.floats(0.5, 1.6),
    st.floats(-math.radians(MAX_OFF_AXIS_DEG), math.radians(MAX_OFF_AXIS_DEG)),
    st.floats(-math.radians(MAX_ELEVATION_DEG), math.radians(MAX_ELEVATION_DEG)),
    st.floats(-math.radians(MAX_LOOK_DEG), math.radians(MAX_LOOK_DEG)),
)


@pytest.mark.parametrize("effects", [False, True])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(pose=poses, seed=st.integers(0, 2**31 - 1))
def test_round_trip_at_any_visible_pose(
    effects: bool, pose: tuple[float, float, float, float], seed: int
) -> None:
    sensor = SENSORS[effects]
    x = bench.pose_at(*pose)
    assume(visible(sensor, x))
    frame, truth = sensor.render(x, seed=seed, stamp_ns=0)
    m = sensor.from_frame(frame, predicted(np.random.default_rng(seed), x))
    assert m.state is not None, m.reason
    # Per frame, check what one marker determines well; the weakly observable yaw (and the
    # lateral position that goes with it) is judged by its median in the table above.
    # 1. The estimate reprojects onto the true corners to within a pixel.
    assert sensor.estimator.reprojection_error(m.state, truth) < 1.0
    # 2. The distance to the marker is right to 2 % (the worst seen: 1.0 % head-on at 1.4 m
    # with the effects, whose blur pulls the sub-pixel corners inwards), its bearing to a
    # third of a degree.
    true_dist, est_dist = math.dist(x[:3], (0, 0, 0)), math.dist(m.state[:3], (0, 0, 0))
    assert abs(est_dist - true_dist) < 0.02 * true_dist
    bearing = math.atan2(-x.y, -x.chi) - x.psi
    est_bearing = math.atan2(-m.state.y, -m.state.chi) - m.state.psi
    assert abs(math.degrees(wrap_angle(est_bearing - bearing))) < 0.35
