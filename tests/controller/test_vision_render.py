"""Synthetic underwater camera: exact ground truth, determinism, and each effect's signature."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from controller.errors import VisionError
from controller.records import State
from controller.vision.camera import Camera
from controller.vision.detector import MarkerDetector
from controller.vision.pose import marker_corners_target, state_to_camera_pose
from controller.vision.render import MarkerRenderer, WaterModel

CAM = Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)
TUTORIAL = Path(__file__).resolve().parent.parent / "data" / "aruco" / "tutorial_camera_params.yml"


def _renderer(
    effects: bool, camera: Camera = CAM, water: WaterModel | None = None
) -> MarkerRenderer:
    return MarkerRenderer.single(
        camera,
        dictionary="DICT_6X6_250",
        marker_id=23,
        half_width=0.1,
        half_height=0.1,
        effects=effects,
        water=water,
    )


def _opencv_corners(camera: Camera, x: State) -> np.ndarray:
    r, t = state_to_camera_pose(x)
    rvec, _ = cv2.Rodrigues(r)
    pts, _ = cv2.projectPoints(
        marker_corners_target(0.1, 0.1), rvec, t, camera.matrix, camera.dist_coeffs
    )
    out: np.ndarray = pts.reshape(4, 2)
    return out


def _pixel(camera: Camera, x: State, p_target: list[float]) -> tuple[int, int]:
    r, t = state_to_camera_pose(x)
    u, v = camera.project((np.array([p_target]) @ r.T) + t)[0]
    return round(float(v)), round(float(u))


def test_ground_truth_corners_are_the_exact_projection() -> None:
    x = State(-1.2, 0.45, 0.1, -0.401)
    image, corners = _renderer(True).render(x, seed=3)
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    np.testing.assert_allclose(corners, _opencv_corners(CAM, x), atol=1e-9)


def test_same_seed_same_pixels_other_seed_other_noise() -> None:
    r = _renderer(True)
    x = State(-1.0, 0.1, 0.05, 0.05)
    a, _ = r.render(x, seed=11)
    b, _ = _renderer(True).render(x, seed=11)
    c, _ = r.render(x, seed=12)
    np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(a != c) > a.size // 4
    plain = _renderer(False)
    np.testing.assert_array_equal(plain.render(x, seed=1)[0], plain.render(x, seed=2)[0])


def test_plain_render_is_the_marker_itself() -> None:
    x = State(-0.8, 0.0, 0.0, 0.0)
    image, corners = _renderer(False).render(x)
    # Black border, white quiet zone, exact colours without effects.
    border = _pixel(CAM, x, [0.0, 0.0, -0.1 + 0.0125])
    quiet = _pixel(CAM, x, [0.0, 0.0, -0.1 - 0.0125])
    assert image[border].tolist() == [0, 0, 0]
    assert image[quiet].tolist() == [255, 255, 255]
    found = MarkerDetector("DICT_6X6_250").detect(image)
    assert [d.marker_id for d in found] == [23]
    assert float(np.max(np.abs(found[0].corners_px - corners))) < 0.3


def test_red_fades_first_and_haze_grows_with_distance() -> None:
    r = _renderer(True, water=WaterModel(noise_sigma=0.0))
    ratios, blacks = [], []
    for dist in (0.6, 1.0, 1.5):
        x = State(-dist, 0.0, 0.0, 0.0)
        image, _ = r.render(x, seed=0)
        b, g, red = (float(v) for v in image[_pixel(CAM, x, [0.0, 0.0, -0.1 - 0.0125])])
        assert red < g < b  # on white: red is absorbed most, blue least
        ratios.append(red / b)
        blacks.append(float(image[_pixel(CAM, x, [0.0, 0.0, -0.1 + 0.0125])].mean()))
    assert ratios[0] > ratios[1] > ratios[2]
    assert 0.0 < blacks[0] < blacks[1] < blacks[2]  # the black border fills with haze


def test_blur_and_uneven_light() -> None:
    x = State(-1.0, 0.0, 0.0, 0.0)
    sharp, _ = _renderer(False).render(x)
    soft, _ = _renderer(True, water=WaterModel(noise_sigma=0.0)).render(x, seed=0)

    def sharpness(img: np.ndarray) -> float:
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return float(cv2.Laplacian(gray, cv2.CV_64F).var())

    assert sharpness(soft) < 0.5 * sharpness(sharp)
    # Light falls off away from the lamp's axis: the effect/plain ratio is higher in the
    # middle of the image than in its corners.
    ratio = cv2.blur(soft.astype(np.float64).mean(axis=2) + 1, (31, 31)) / cv2.blur(
        sharp.astype(np.float64).mean(axis=2) + 1, (31, 31)
    )
    middle = float(ratio[200:280, 40:120].mean())  # left of the marker, mid height
    corners = float(np.mean([ratio[:40, :40].mean(), ratio[-40:, -40:].mean()]))
    assert middle > 1.1 * corners


def test_noise_level_matches_the_setting() -> None:
    x = State(-1.0, 0.0, 0.0, 0.0)
    quiet = _renderer(True, water=WaterModel(noise_sigma=0.0)).render(x, seed=5)[0]
    noisy = _renderer(True, water=WaterModel(noise_sigma=4.0)).render(x, seed=5)[0]
    diff = noisy.astype(np.float64) - quiet.astype(np.float64)
    assert float(diff.std()) == pytest.approx(4.0, rel=0.1)
    assert abs(float(diff.mean())) < 0.3


def test_distorted_camera_renders_through_the_distortion() -> None:
    cam = Camera.from_calibration(TUTORIAL, width=640, height=480)
    x = State(-0.7, 0.15, 0.08, -0.35)
    image, corners = _renderer(False, camera=cam).render(x)
    np.testing.assert_allclose(corners, _opencv_corners(cam, x), atol=1e-9)
    found = MarkerDetector("DICT_6X6_250").detect(image)
    assert [d.marker_id for d in found] == [23]
    assert float(np.max(np.abs(found[0].corners_px - corners))) < 0.5


def test_render_refuses_the_far_side_and_unknown_ids() -> None:
    with pytest.raises(VisionError, match="chi"):
        _renderer(False).render(State(0.2, 0.0, 0.0, 0.0))
    with pytest.raises(VisionError, match="marker_id: 250 is not in DICT_6X6_250"):
        MarkerRenderer.single(
            CAM, dictionary="DICT_6X6_250", marker_id=250, half_width=0.1, half_height=0.1
        )
    with pytest.raises(VisionError, match="DICT_NOPE"):
        MarkerRenderer.single(
            CAM, dictionary="DICT_NOPE", marker_id=0, half_width=0.1, half_height=0.1
        )


def test_open_water_beside_the_wall_is_not_a_mirrored_wall() -> None:
    # Turned 75 degrees right at 0.3 m: the right part of the image looks past the wall.
    x = State(-0.3, 0.0, 0.0, 1.31)
    image, _ = _renderer(False).render(x, seed=0)
    right = image[:, -20:].reshape(-1, 3)
    assert np.all(right == right[0])
