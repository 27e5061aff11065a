"""The nominal model against hand computations, its Lipschitz constant, and the plant."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import DisturbanceConfig
from controller.model import (
    Plant,
    lipschitz_paper,
    lipschitz_step,
    lipschitz_tight,
    model_jacobian,
    step,
)


def test_one_step_by_hand() -> None:
    # psi = 30 deg: cos = sqrt(3)/2, sin = 1/2; u = 0.2, w = -0.1, r = 0.3, dt = 0.15.
    x = np.array([-1.0, 0.2, 0.05, math.pi / 6])
    v = np.array([0.2, -0.1, 0.3])
    expected = [
        -1.0 + math.sqrt(3) / 2 * 0.2 * 0.15,  # -0.974019...
        0.2 + 0.5 * 0.2 * 0.15,  # 0.215
        0.05 - 0.1 * 0.15,  # 0.035
        math.pi / 6 + 0.3 * 0.15,  # 0.568598...
    ]
    assert np.allclose(step(x, v, 0.15), expected, rtol=0, atol=1e-15)
    assert abs(step(x, v, 0.15)[0] - (-0.9740192378864668)) < 1e-15


def test_paper_constant_is_three() -> None:
    assert lipschitz_paper(0.2, 0.15) == 3.0
    c = 0.2 * 0.15
    assert lipschitz_tight(0.2, 0.15) == (c + math.sqrt(c * c + 4)) / 2
    assert 1.015 < lipschitz_tight(0.2, 0.15) <= 1 + c  # below PAPER-NOTES' 1 + u dt = 1.03


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    st.floats(-0.2, 0.2),
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
)
def test_tight_lipschitz_bounds_finite_differences(
    a: list[float], b: list[float], u: float, w: float, r: float
) -> None:
    x1, x2, v = np.array(a), np.array(b), np.array([u, w, r])
    lhs = np.linalg.norm(step(x1, v, 0.15) - step(x2, v, 0.15))
    assert lhs <= lipschitz_tight(0.2, 0.15) * np.linalg.norm(x1 - x2) + 1e-12


def test_tight_lipschitz_is_attained() -> None:
    # The Jacobian's largest singular value is the constant, at any psi, and finite differences
    # along its right singular vector reach it: the bound is tight, not just valid.
    for psi in (-1.0, 0.0, 0.3, 2.0):
        x = np.array([-1.0, 0.0, 0.0, psi])
        jac = model_jacobian(x, np.array([0.2, 0.0, 0.0]), 0.15)
        _, s, vt = np.linalg.svd(jac)
        assert math.isclose(s[0], lipschitz_step(0.2, 0.15), rel_tol=1e-12)
        h = 1e-6 * vt[0]
        ratio = np.linalg.norm(
            step(x + h, np.array([0.2, 0, 0]), 0.15) - step(x, np.array([0.2, 0, 0]), 0.15)
        )
        assert math.isclose(ratio / np.linalg.norm(h), s[0], rel_tol=1e-5)


def test_plant_is_seeded_and_bounded() -> None:
    dist = DisturbanceConfig(sway_max=0.02, current_speed=0.03, current_variation=0.5)
    x0 = np.array([-1.2, 0.45, 0.1, -0.401])
    runs = []
    for _ in range(2):
        plant = Plant.create(x0, 0.15, dist, seed=7)
        traj = []
        for k in range(200):
            v = np.array([0.1 * math.sin(k / 9), 0.05, 0.1 * math.cos(k / 7)])
            prev = plant.x.copy()
            plant.step(v)
            w = plant.x - step(prev, v, 0.15)
            assert np.linalg.norm(w) <= (0.02 + 0.03) * 0.15 + 1e-15
            traj.append(plant.x.copy())
        runs.append(np.array(traj))
    assert np.array_equal(runs[0], runs[1])
    other = Plant.create(x0, 0.15, dist, seed=8)
    other.step(np.zeros(3))
    assert not np.array_equal(other.x, runs[0][0])


def test_current_direction() -> None:
    # 180 deg azimuth, 10 deg up: along -chi, and up is -z.
    dist = DisturbanceConfig(sway_max=0.0, current_speed=0.03, current_elevation_deg=10.0)
    plant = Plant.create(np.array([-1.0, 0.0, 0.0, 0.0]), 0.15, dist, seed=0)
    vel = plant.current_velocity()
    assert np.allclose(
        vel, [-0.03 * math.cos(math.radians(10)), 0.0, -0.03 * math.sin(math.radians(10)), 0.0]
    )
