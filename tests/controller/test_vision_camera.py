"""Camera model: intrinsics from a field of view and from OpenCV calibration files."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import CameraConfig, Config
from controller.errors import VisionError
from controller.vision.camera import Camera

DATA = Path(__file__).resolve().parent.parent / "data" / "aruco"
TUTORIAL = DATA / "tutorial_camera_params.yml"


def test_fov_camera_puts_the_field_of_view_on_the_image_edges() -> None:
    cam = Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)
    assert cam.fx == pytest.approx(320.0 / math.tan(math.radians(30.0)), rel=1e-12)
    assert cam.fy == pytest.approx(240.0 / math.tan(math.radians(23.4)), rel=1e-12)
    assert (cam.cx, cam.cy) == (319.5, 239.5)
    # A point on the right edge of the field of view lands on the outer edge of the last pixel.
    edge = cam.project(np.array([[math.tan(math.radians(30.0)), 0.0, 1.0]]))
    assert edge[0, 0] == pytest.approx(639.5, abs=1e-9)
    assert cam.hfov_deg == pytest.approx(60.0, abs=1e-9)
    assert cam.vfov_deg == pytest.approx(46.8, abs=1e-9)
    assert not cam.distorted


@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(-0.5, 0.5),
    y=st.floats(-0.4, 0.4),
    z=st.floats(0.3, 3.0),
)
def test_pinhole_projection_matches_opencv(x: float, y: float, z: float) -> None:
    cam = Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)
    pts = np.array([[x, y, z]])
    ours = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.matrix, None)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-9)


def test_tutorial_calibration_file_parses() -> None:
    cam = Camera.from_calibration(TUTORIAL, width=640, height=480)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (628.158, 628.156, 324.099, 260.908)
    assert cam.dist == (0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0)
    assert (cam.width, cam.height) == (640, 480)  # the file has no size: the given one is used
    assert cam.distorted
    assert cam.source == str(TUTORIAL)


def test_distorted_projection_matches_opencv() -> None:
    cam = Camera.from_calibration(TUTORIAL, width=640, height=480)
    pts = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 2.0], [-0.4, 0.3, 1.1]])
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.matrix, cam.dist_coeffs)
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-9)


def _write_calibration(
    path: Path, *, matrix: bool = True, dist: bool = True, size: bool = True
) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if size:
        fs.write("image_width", 800)
        fs.write("image_height", 600)
    if matrix:
        fs.write("camera_matrix", np.array([[700.0, 0, 400.0], [0, 710.0, 300.0], [0, 0, 1]]))
    if dist:
        fs.write("distortion_coefficients", np.array([[0.01, -0.02, 0.0, 0.0, 0.003]]))
    fs.release()


def test_calibration_written_by_opencv_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "cam.yaml"
    _write_calibration(path)
    cam = Camera.from_calibration(path)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (800, 600, 700, 710, 400, 300)
    assert cam.dist == (0.01, -0.02, 0.0, 0.0, 0.003)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"matrix": False}, "camera_matrix"),
        ({"dist": False}, "distortion_coefficients"),
        ({"size": False}, "image_width"),
    ],
)
def test_calibration_missing_a_field_names_file_and_field(
    tmp_path: Path, kwargs: dict[str, bool], field: str
) -> None:
    path = tmp_path / "broken.yaml"
    _write_calibration(path, **kwargs)
    with pytest.raises(VisionError) as err:
        Camera.from_calibration(path)  # no fallback size given
    assert str(path) in str(err.value)
    assert field in str(err.value)


def test_calibration_file_that_is_missing_or_not_opencv(tmp_path: Path) -> None:
    with pytest.raises(VisionError, match="no such calibration file"):
        Camera.from_calibration(tmp_path / "absent.yaml")
    junk = tmp_path / "junk.yaml"
    junk.write_text("this: [is not, closed\n", encoding="utf-8")
    with pytest.raises(VisionError, match=r"junk\.yaml"):
        Camera.from_calibration(junk)


def test_camera_from_config_resolves_the_calibration_next_to_the_config(tmp_path: Path) -> None:
    _write_calibration(tmp_path / "cam.yaml")
    cfg = Config(camera=CameraConfig(calibration="cam.yaml"), source=str(tmp_path / "s.toml"))
    cam = Camera.from_config(cfg)
    assert (cam.width, cam.fx) == (800, 700.0)
    plain = Camera.from_config(Config())
    assert plain == Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)


def test_inside_uses_pixel_edges() -> None:
    cam = Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)
    assert cam.inside(np.array([[-0.5, -0.5], [639.5, 479.5]]))
    assert not cam.inside(np.array([[-0.6, 10.0]]))
    assert not cam.inside(np.array([[5.0, 10.0]]), margin_px=6.0)
    with pytest.raises(VisionError, match="behind the camera"):
        cam.project(np.array([[0.0, 0.0, -1.0]]))
