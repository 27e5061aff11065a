"""The visible set against a real pinhole projection, the tightening, and the paper's constants."""

from __future__ import annotations

import math

import cv2
import numpy as np

from controller.config import Config
from controller.constraints import (
    Geometry,
    paper_constants,
    tightening_radii,
    visibility,
    visibility_bound,
    visibility_paper,
)


def _pinhole_sees_target(x: np.ndarray, geo: Geometry, width: int = 640, height: int = 480) -> bool:
    """Project the four target corners with OpenCV and check them against the image."""
    chi, y, z, psi = x
    fx = (width / 2) / math.tan(geo.half_a)
    fy = (height / 2) / math.tan(geo.half_b)
    k = np.array([[fx, 0, width / 2], [0, fy, height / 2], [0, 0, 1.0]])
    # World (target frame) -> camera: camera x = body right, y = body down, z = body forward.
    fwd = np.array([math.cos(psi), math.sin(psi), 0.0])
    right = np.array([-math.sin(psi), math.cos(psi), 0.0])
    down = np.array([0.0, 0.0, 1.0])
    rot = np.stack([right, down, fwd])
    pos = np.array([chi, y, z])
    corners = np.array([[0.0, sy * geo.y_t, sz * geo.z_t] for sy in (-1, 1) for sz in (-1, 1)])
    cam = (corners - pos) @ rot.T
    if np.any(cam[:, 2] <= 0):
        return False
    rvec, _ = cv2.Rodrigues(rot)
    tvec = -rot @ pos
    px, _ = cv2.projectPoints(corners, rvec, tvec, k, None)
    px = px.reshape(-1, 2)
    inside = (px[:, 0] >= 0) & (px[:, 0] <= width) & (px[:, 1] >= 0) & (px[:, 1] <= height)
    return bool(np.all(inside)) and chi**2 + y**2 <= geo.range_max**2


def test_visibility_agrees_with_pinhole_projection() -> None:
    geo = Geometry.from_config(Config())
    rng = np.random.default_rng(42)
    lim = math.pi / 2 - geo.half_a
    agree = disagree = visible = 0
    while agree + disagree < 5000:
        x = np.array(
            [
                rng.uniform(-2.0, -0.05),
                rng.uniform(-1.2, 1.2),
                rng.uniform(-0.8, 0.8),
                rng.uniform(-lim, lim),
            ]
        )
        g = np.array(visibility(x, geo))
        if np.min(np.abs(g)) < 1e-9:  # on the boundary: measure zero, skip
            continue
        ours = bool(np.all(g >= 0))
        theirs = _pinhole_sees_target(x, geo)
        visible += theirs
        if ours == theirs:
            agree += 1
        else:
            disagree += 1
    assert disagree == 0
    assert visible > 300  # both outcomes are well represented


def test_paper_8a_8b_match_at_zero_yaw_but_8c_8d_do_not_elsewhere() -> None:
    geo = Geometry.from_config(Config())
    x0 = np.array([-1.0, 0.1, 0.05, 0.0])
    ours, paper = np.array(visibility(x0, geo)), visibility_paper(x0, geo)
    # Same sign at psi = 0 for the horizontal pair; printed 8c-8d use -chi as the depth.
    assert np.all((ours[:2] >= 0) == (paper[:2] >= 0))
    # A yawed pose where the printed vertical constraint says "visible" but the camera does not.
    x = np.array([-0.6, 0.35, 0.1, 0.45])
    assert np.all(visibility_paper(x, geo)[2:4] >= 0)
    assert not _pinhole_sees_target(x, geo)
    assert min(visibility(x, geo)) < 0


def test_tightened_set_keeps_the_whole_ball_visible() -> None:
    geo = Geometry.from_config(Config())
    rng = np.random.default_rng(3)
    checked = 0
    while checked < 300:
        x = np.array(
            [
                rng.uniform(-1.5, -0.3),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.3, 0.3),
                rng.uniform(-0.5, 0.5),
            ]
        )
        radius = rng.uniform(0.001, 0.1)
        g = np.array(visibility(x, geo))
        lip = np.array(visibility_bound(x, geo, radius))
        if np.any(g - lip * radius < 0):
            continue
        checked += 1
        for _ in range(50):
            e = rng.normal(size=4)
            e *= radius * rng.uniform(0, 1) ** 0.25 / np.linalg.norm(e)
            assert min(visibility(x + e, geo)) >= 0


def test_tightening_radii() -> None:
    r = tightening_radii(4, 1.03, 0.0075)
    assert np.allclose(
        r,
        [
            0,
            0.0075,
            0.0075 * 2.03,
            0.0075 * (1 + 1.03 + 1.03**2),
            0.0075 * (1 + 1.03 + 1.03**2 + 1.03**3),
        ],
    )
    assert np.allclose(tightening_radii(4, 3.0, 0.0075, cap=0.05), [0, 0.0075, 0.03, 0.05, 0.05])
    # With the paper's L_f = 3 the radius at step 5 is about 0.9 m (PAPER-NOTES).
    assert 0.9 < tightening_radii(6, 3.0, 0.0075)[5] < 0.92


def test_paper_constants() -> None:
    c = paper_constants(Config())
    assert c.l_f_paper == 3.0
    z_max = 1.5 * math.tan(math.radians(46.8) / 2) - 0.1
    assert math.isclose(c.z_max, z_max)
    assert math.isclose(c.l_F_paper, 2 * math.sqrt(1.5**2 + z_max**2 + (math.pi / 2) ** 2) * 4.5)
    assert c.q_min == 0.1
