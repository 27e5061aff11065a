"""Pose to state: frame conventions of DESIGN.md, IPPE on exact corners, the ambiguity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.records import State
from controller.vision.camera import Camera
from controller.vision.pose import (
    PoseEstimator,
    camera_pose_to_state,
    marker_corners_target,
    state_distance,
    state_to_camera_pose,
    wrap_angle,
)

CAM = Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)


def _to_cam(x: State, p_target: np.ndarray) -> np.ndarray:
    r, t = state_to_camera_pose(x)
    out: np.ndarray = p_target @ r.T + t
    return out


def test_camera_axes_are_body_y_z_x() -> None:
    # At psi = 0 the body axes are the target axes: body x = +chi, y = +y, z = +z.
    x = State(-1.0, 0.0, 0.0, 0.0)
    ahead, right, down = (
        _to_cam(x, np.array(p)) for p in ([0.0, 0, 0], [-1.0, 1, 0], [-1.0, 0, 1])
    )
    np.testing.assert_allclose(ahead, [0.0, 0.0, 1.0], atol=1e-15)  # camera z forward
    np.testing.assert_allclose(right, [1.0, 0.0, 0.0], atol=1e-15)  # camera x right
    np.testing.assert_allclose(down, [0.0, 1.0, 0.0], atol=1e-15)  # camera y down


def test_image_moves_the_way_the_conventions_say() -> None:
    centre = np.zeros((1, 3))
    straight = CAM.project(_to_cam(State(-1.0, 0.0, 0.0, 0.0), centre))[0]
    np.testing.assert_allclose(straight, [CAM.cx, CAM.cy], atol=1e-12)
    # Turning right (psi > 0) moves the marker left in the image, by fx tan(psi).
    turned = CAM.project(_to_cam(State(-1.0, 0.0, 0.0, 0.1), centre))[0]
    assert turned[0] == pytest.approx(CAM.cx - CAM.fx * math.tan(0.1), abs=1e-9)
    # The vehicle right of the marker (y > 0) sees it on the left; below it (z > 0), above.
    offset = CAM.project(_to_cam(State(-1.0, 0.2, 0.1, 0.0), centre))[0]
    assert offset[0] == pytest.approx(CAM.cx - CAM.fx * 0.2, abs=1e-9)
    assert offset[1] == pytest.approx(CAM.cy - CAM.fy * 0.1, abs=1e-9)


def test_corner_order_is_arucos() -> None:
    px = CAM.project(_to_cam(State(-1.0, 0.0, 0.0, 0.0), marker_corners_target(0.1, 0.1)))
    tl, tr, br, bl = px
    assert tl[0] < tr[0] and tl[1] == pytest.approx(tr[1])  # top edge, left to right
    assert br[1] > tr[1] and br[0] == pytest.approx(tr[0])  # then down the right edge
    assert bl[0] < br[0] and bl[1] == pytest.approx(br[1])
    # A 0.2 m marker at 1 m spans 0.2 fx pixels.
    assert tr[0] - tl[0] == pytest.approx(0.2 * CAM.fx, rel=1e-12)


states = st.builds(
    State,
    st.floats(-3.0, -0.2),
    st.floats(-1.0, 1.0),
    st.floats(-0.5, 0.5),
    st.floats(-math.pi + 1e-6, math.pi - 1e-6),
)


@settings(max_examples=60, deadline=None)
@given(x=states)
def test_state_to_camera_pose_round_trips(x: State) -> None:
    r, t = state_to_camera_pose(x)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    back = camera_pose_to_state(r, t)
    np.testing.assert_allclose(back[:3], x[:3], atol=1e-12)
    assert wrap_angle(back.psi - x.psi) == pytest.approx(0.0, abs=1e-12)


visible = st.builds(
    State,
    st.floats(-2.0, -0.4),
    st.floats(-0.3, 0.3),
    st.floats(-0.15, 0.15),
    st.floats(-0.3, 0.3),
)


@settings(max_examples=60, deadline=None)
@given(x=visible)
def test_exact_corners_give_the_state_back(x: State) -> None:
    corners = CAM.project(_to_cam(x, marker_corners_target(0.1, 0.1)))
    if not CAM.inside(corners):
        return
    est = PoseEstimator(CAM, half_width=0.1, half_height=0.1).estimate(corners, prior=x)
    assert est is not None
    got = est.chosen.state
    np.testing.assert_allclose(got[:3], x[:3], atol=2e-6)
    assert abs(wrap_angle(got.psi - x.psi)) < 2e-6
    assert est.chosen.reprojection_error_px < 1e-4


def test_rectangular_marker_uses_generic_ippe() -> None:
    x = State(-1.1, 0.1, -0.05, 0.15)
    corners = CAM.project(_to_cam(x, marker_corners_target(0.15, 0.1)))
    est = PoseEstimator(CAM, half_width=0.15, half_height=0.1).estimate(corners)
    assert est is not None
    np.testing.assert_allclose(est.chosen.state, x, atol=1e-6)


def test_prior_picks_between_the_two_ippe_solutions() -> None:
    x = State(-1.4, 0.05, 0.02, 0.03)
    corners = CAM.project(_to_cam(x, marker_corners_target(0.1, 0.1)))
    corners = corners + np.array([[0.3, -0.2], [-0.25, 0.1], [0.2, 0.3], [-0.1, -0.3]])
    est = PoseEstimator(CAM, half_width=0.1, half_height=0.1, pose_model="full")
    cands = est.candidates(corners)
    assert len(cands) == 2
    assert cands[0].reprojection_error_px <= cands[1].reprojection_error_px
    a, b = cands[0].state, cands[1].state
    assert state_distance(a, b) > 1e-3  # two distinct solutions
    no_prior = est.estimate(corners)
    assert no_prior is not None
    assert (no_prior.chosen.state, no_prior.by) == (a, "reprojection")
    # With a prior next to each solution in turn, that solution is kept.
    for target, other in ((a, b), (b, a)):
        chosen = est.estimate(corners, prior=target)
        assert chosen is not None
        assert chosen.by == "prior"
        assert chosen.chosen.state == target
        assert chosen.alternative is not None and chosen.alternative.state == other


def test_wrap_angle() -> None:
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-0.2) == pytest.approx(-0.2)
    assert state_distance((0, 0, 0, 0.1), (0.3, 0.4, 0, -0.1), 2.0) == pytest.approx(0.5 + 0.4)


def test_level_model_merges_the_ippe_pair_and_resists_frontal_tilt() -> None:
    x = State(-1.4, 0.05, 0.02, 0.03)
    corners = CAM.project(_to_cam(x, marker_corners_target(0.1, 0.1)))
    # An aspect-ratio error of 0.3 px (the marker 0.3 px shorter than wide), as corner
    # refinement leaves it: the full pose explains it by a tilt, the level one cannot.
    squeezed = corners + np.array([[0.0, 0.15], [0.0, 0.15], [0.0, -0.15], [0.0, -0.15]])
    full = PoseEstimator(CAM, half_width=0.1, half_height=0.1, pose_model="full")
    level = PoseEstimator(CAM, half_width=0.1, half_height=0.1)
    assert len(full.candidates(squeezed)) == 2
    (only,) = level.candidates(squeezed)
    full_est = full.estimate(squeezed, prior=x)
    assert full_est is not None
    full_err = math.dist(full_est.chosen.state[:3], x[:3])
    level_err = math.dist(only.state[:3], x[:3])
    # Measured: full 9.4 cm (a 4.6 degree pitch), level 1.3 cm (a little range and yaw).
    assert full_err > 0.05
    assert level_err < 0.02
    assert level_err < full_err / 5
    # The level fit is the least-squares optimum: no nearby level pose reprojects better.
    best = level.reprojection_error(only.state, squeezed)
    for delta in np.eye(4) * 1e-4:
        for sign in (1.0, -1.0):
            moved = State(*(np.array(only.state) + sign * delta))
            assert level.reprojection_error(moved, squeezed) >= best


def test_a_pitched_camera_reads_as_a_depth_offset_in_the_level_model() -> None:
    x = State(-1.0, 0.1, 0.0, -0.1)
    r_ct, t_ct = state_to_camera_pose(x)
    pitch = math.radians(5.0)  # nose up: rotate the camera about its x axis
    c, s = math.cos(pitch), math.sin(pitch)
    r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    pts = (marker_corners_target(0.1, 0.1) @ r_ct.T + t_ct) @ r_pitch.T
    corners = CAM.project(pts)
    full = PoseEstimator(CAM, half_width=0.1, half_height=0.1, pose_model="full")
    level = PoseEstimator(CAM, half_width=0.1, half_height=0.1)
    full_est, level_est = full.estimate(corners), level.estimate(corners)
    assert full_est is not None and level_est is not None
    assert full_est.chosen.reprojection_error_px < 1e-3
    np.testing.assert_allclose(full_est.chosen.state[:3], x[:3], atol=1e-6)
    # The level model cannot pitch: it moves the camera up by about d tan(pitch) instead, and
    # the corners barely tell (measured 0.66 px at 5 degrees and 1 m).
    got = level_est.chosen.state
    assert got.z == pytest.approx(-1.0 * math.tan(pitch), rel=0.05)
    assert 0.1 < level_est.chosen.reprojection_error_px < 1.0


def test_unknown_pose_model() -> None:
    with pytest.raises(ValueError, match="tilted"):
        PoseEstimator(CAM, half_width=0.1, half_height=0.1, pose_model="tilted")
