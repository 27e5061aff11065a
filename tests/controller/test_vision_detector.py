"""Marker detection on a real photograph and on rendered frames; frame decoding."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from controller.errors import VisionError
from controller.records import Frame, State
from controller.vision.camera import Camera
from controller.vision.detector import (
    MarkerDetector,
    decode_frame,
    dictionary_names,
    get_dictionary,
)
from controller.vision.render import MarkerRenderer

PHOTO = Path(__file__).resolve().parent.parent / "data" / "aruco" / "singlemarkersoriginal.jpg"
CAM = Camera.from_fov(width=640, height=480, hfov_deg=60.0, vfov_deg=46.8)


def _photo() -> np.ndarray:
    img = cv2.imread(str(PHOTO), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (480, 640, 3)
    return np.asarray(img, dtype=np.uint8)


def test_real_photo_gives_exactly_the_tutorial_ids() -> None:
    found = MarkerDetector("DICT_6X6_250").detect(_photo())
    assert [d.marker_id for d in found] == [23, 40, 62, 98, 124, 203]
    for det in found:
        assert det.corners_px.shape == (4, 2)
        # Corners are a convex quadrilateral in clockwise image order (positive area in image
        # coordinates, where y points down).
        x, y = det.corners_px[:, 0], det.corners_px[:, 1]
        area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
        assert area > 100.0


def test_id_filter_and_grey_input() -> None:
    gray = cv2.cvtColor(_photo(), cv2.COLOR_BGR2GRAY)
    found = MarkerDetector("DICT_6X6_250").detect(np.asarray(gray, np.uint8), ids=(62, 203, 7))
    assert [d.marker_id for d in found] == [62, 203]


def test_subpixel_refinement_moves_corners_off_the_integer_grid() -> None:
    coarse = MarkerDetector("DICT_6X6_250", refine_subpixel=False).detect(_photo())
    fine = MarkerDetector("DICT_6X6_250").detect(_photo())
    assert [d.marker_id for d in coarse] == [d.marker_id for d in fine]
    frac = np.concatenate([np.modf(d.corners_px)[0].ravel() for d in fine])
    assert np.count_nonzero(np.abs(frac) > 1e-3) > frac.size // 2
    moved = max(
        float(np.max(np.abs(a.corners_px - b.corners_px)))
        for a, b in zip(coarse, fine, strict=True)
    )
    assert 0.0 < moved < 3.0


@pytest.mark.parametrize("name", ["DICT_5X5_250", "DICT_7X7_1000", "DICT_APRILTAG_36h11"])
def test_wrong_dictionary_finds_nothing_in_the_photo(name: str) -> None:
    # (DICT_4X4_50 does find a false id 17 inside a 6x6 marker: small dictionaries alias,
    # which is why the sensor filters on the configured id.)
    assert MarkerDetector(name).detect(_photo()) == []


def test_unknown_dictionary_is_named() -> None:
    for bad in ("DICT_7X7_5", "APRILTAG", "DICT_", "DICT_6X6_250 "):
        with pytest.raises(VisionError) as err:
            MarkerDetector(bad)
        assert repr(bad) in str(err.value)
    assert "DICT_APRILTAG_36h11" in dictionary_names()


@pytest.mark.parametrize("name", ["DICT_APRILTAG_36h11", "DICT_4X4_50", "DICT_ARUCO_ORIGINAL"])
def test_any_dictionary_renders_and_detects(name: str) -> None:
    marker_id = int(get_dictionary(name).bytesList.shape[0]) - 1
    renderer = MarkerRenderer.single(
        CAM, dictionary=name, marker_id=marker_id, half_width=0.1, half_height=0.1, effects=False
    )
    image, corners = renderer.render(State(-0.9, 0.05, -0.03, 0.1))
    found = MarkerDetector(name).detect(image)
    assert [d.marker_id for d in found] == [marker_id]
    assert float(np.max(np.abs(found[0].corners_px - corners))) < 0.5


def test_marker_at_the_image_edge_with_its_quiet_zone_cut_is_detected() -> None:
    # The quiet zone's outline reaches the bottom edge; OpenCV's default border check on the
    # grouped contour would drop the marker (it did before minDistanceToBorder = 0).
    renderer = MarkerRenderer.single(
        CAM,
        dictionary="DICT_6X6_250",
        marker_id=23,
        half_width=0.1,
        half_height=0.1,
        effects=False,
    )
    x = State(-0.588, 0.013, -0.12, 0.107)
    image, corners = renderer.render(x)
    assert 450.0 < corners[:, 1].max() < 460.0  # corner inside, quiet zone (25 px) cut
    found = MarkerDetector("DICT_6X6_250").detect(image)
    assert [d.marker_id for d in found] == [23]


def test_decode_frame_all_encodings() -> None:
    bgr = _photo()
    gray = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), np.uint8)
    ok, png = cv2.imencode(".png", gray)
    assert ok
    decoded = decode_frame(Frame(stamp_ns=1, encoding="png", data=png.tobytes()))
    np.testing.assert_array_equal(decoded, gray)
    ok, png = cv2.imencode(".png", bgr)
    assert ok
    decoded = decode_frame(Frame(stamp_ns=1, encoding="png", data=png.tobytes()))
    # libpng's own colour-to-grey rounds differently from cvtColor by at most one level.
    assert int(np.max(np.abs(decoded.astype(int) - gray))) <= 1
    ok, jpg = cv2.imencode(".jpg", bgr)
    assert ok
    from_jpeg = decode_frame(Frame(stamp_ns=1, encoding="jpeg", data=jpg.tobytes()))
    assert from_jpeg.shape == (480, 640)
    assert float(np.mean(np.abs(from_jpeg.astype(float) - gray))) < 3.0
    raw_bgr = Frame(
        stamp_ns=1, encoding="bgr8", data=bgr.tobytes(), width=640, height=480, step=1920
    )
    np.testing.assert_array_equal(decode_frame(raw_bgr), gray)
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    raw_rgb = Frame(stamp_ns=1, encoding="rgb8", data=rgb.tobytes(), width=640, height=480)
    np.testing.assert_array_equal(decode_frame(raw_rgb), gray)
    # mono8 with a padded step: the padding is dropped.
    padded = np.zeros((480, 648), np.uint8)
    padded[:, :640] = gray
    raw_mono = Frame(
        stamp_ns=1, encoding="mono8", data=padded.tobytes(), width=640, height=480, step=648
    )
    np.testing.assert_array_equal(decode_frame(raw_mono), gray)


@pytest.mark.parametrize(
    ("frame", "needle"),
    [
        (Frame(stamp_ns=7, encoding="jpeg", data=b"not a jpeg"), "cannot decode"),
        (Frame(stamp_ns=7, encoding="png", data=b""), "cannot decode"),
        (Frame(stamp_ns=7, encoding="yuv422", data=b"\0" * 16), "unknown encoding 'yuv422'"),
        (Frame(stamp_ns=7, encoding="mono8", data=b"\0" * 10, width=4, height=4), "too short"),
        (
            Frame(stamp_ns=7, encoding="bgr8", data=b"\0" * 48, width=4, height=4, step=8),
            "bad size",
        ),
    ],
)
def test_decode_frame_names_the_bad_frame(frame: Frame, needle: str) -> None:
    with pytest.raises(VisionError) as err:
        decode_frame(frame)
    assert needle in str(err.value)
    assert "frame 7" in str(err.value)


def test_fewer_threshold_windows_find_the_same_markers_in_the_photo() -> None:
    # [vision] threshold_windows_px = [3, 13] is the documented faster choice: on the real
    # photo, also darkened, hazed, noisy, unevenly lit, halved and doubled, it finds the ids
    # the default finds (corners differ by up to 2 px in haze, where the passes see different
    # outlines; the rendered round trip measures accuracy against the truth).
    gray = cv2.cvtColor(_photo(), cv2.COLOR_BGR2GRAY).astype(np.float64)
    rng = np.random.default_rng(0)
    ramp = np.linspace(0.3, 1.2, gray.shape[1])[None, :]
    variants = {
        "photo": gray,
        "dark": gray * 0.2,
        "haze": gray * 0.15 + 0.85 * 128.0,
        "noise": gray + rng.normal(0.0, 15.0, gray.shape),
        "haze and noise": gray * 0.3 + 0.7 * 128.0 + rng.normal(0.0, 6.0, gray.shape),
        "uneven light": gray * ramp,
        "half size": cv2.resize(gray, None, fx=0.5, fy=0.5),
        "double size": cv2.resize(gray, None, fx=2.0, fy=2.0),
    }
    default = MarkerDetector("DICT_6X6_250")
    fast = MarkerDetector("DICT_6X6_250", threshold_windows_px=(3, 13))
    for name, image in variants.items():
        img = np.clip(image, 0, 255).astype(np.uint8)
        ids = [d.marker_id for d in default.detect(img)]
        assert ids == [23, 40, 62, 98, 124, 203], name
        assert [d.marker_id for d in fast.detect(img)] == ids, name


def test_threshold_windows_must_be_odd_and_evenly_spaced() -> None:
    for bad in ((), (4,), (3, 12), (3, 13, 33), (13, 3)):
        with pytest.raises(VisionError, match="threshold windows"):
            MarkerDetector("DICT_6X6_250", threshold_windows_px=bad)
