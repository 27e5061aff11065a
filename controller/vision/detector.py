"""Marker detection with OpenCV's ArUco module, and frame decoding.

Any predefined dictionary of ``cv2.aruco`` is accepted by its OpenCV name (``DICT_6X6_250``,
``DICT_APRILTAG_36h11``, ...). Corners are refined to sub-pixel accuracy by default
(``CORNER_REFINE_SUBPIX``), which brings the corner error from about 0.7 px to 0.2 px.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from controller.errors import VisionError
from controller.records import Frame
from controller.vision.camera import FloatArray

__all__ = [
    "BORDER_MARGIN_PX",
    "COMPRESSED_ENCODINGS",
    "DEFAULT_THRESHOLD_WINDOWS_PX",
    "RAW_ENCODINGS",
    "Detection",
    "MarkerDetector",
    "decode_frame",
    "dictionary_names",
    "get_dictionary",
]

COMPRESSED_ENCODINGS = ("jpeg", "png")
RAW_ENCODINGS = {"mono8": 1, "bgr8": 3, "rgb8": 3}

GrayImage = NDArray[np.uint8]

BORDER_MARGIN_PX = 1.0
"""A marker with a corner nearer than this to the image edge is dropped (it may be cut)."""

DEFAULT_THRESHOLD_WINDOWS_PX = (3, 13, 23)
"""The adaptive-threshold windows, OpenCV's default (and ``[vision] threshold_windows_px``'s).
``(3, 13)`` cuts the detection time by 40-50% (two passes, which OpenCV runs in parallel,
instead of three) and gave the same corner errors (median, p95, max) on 150 rendered frames from
0.35 to 2 m up to turbidity 2, but at turbidity 3 lost one marker that the default found
(``docs/results/measure/threshold_windows.py``); in murky water a lost marker is a failsafe, so
the default stays, and clear-water teams may choose the faster windows."""


def _inside(corners: object, lo: float, hi_x: float, hi_y: float) -> bool:
    pts = np.asarray(corners).reshape(-1, 2)
    return bool(
        np.all(pts[:, 0] >= lo)
        and np.all(pts[:, 0] <= hi_x)
        and np.all(pts[:, 1] >= lo)
        and np.all(pts[:, 1] <= hi_y)
    )


def dictionary_names() -> list[str]:
    """Every predefined dictionary name this OpenCV build knows, sorted."""
    return sorted(
        n
        for n in dir(cv2.aruco)
        if n.startswith("DICT_") and isinstance(getattr(cv2.aruco, n), int)
    )


def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined dictionary ``name``.

    Raises:
        VisionError: naming ``name`` when OpenCV has no such dictionary.
    """
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        raise VisionError(
            f"unknown marker dictionary {name!r} (known: {', '.join(dictionary_names())})"
        )
    return cv2.aruco.getPredefinedDictionary(value)


@dataclass(frozen=True, slots=True, kw_only=True)
class Detection:
    """One detected marker: its id and its four corners ``(4, 2)`` in pixels, ArUco order
    (top-left, top-right, bottom-right, bottom-left of the marker as printed)."""

    marker_id: int
    corners_px: FloatArray


class MarkerDetector:
    """``cv2.aruco.ArucoDetector`` for one dictionary, with an optional id filter."""

    def __init__(
        self,
        dictionary: str,
        *,
        refine_subpixel: bool = True,
        threshold_windows_px: Sequence[int] = DEFAULT_THRESHOLD_WINDOWS_PX,
    ) -> None:
        """Detect markers of ``dictionary``; ``refine_subpixel`` turns on corner refinement;
        ``threshold_windows_px`` are the adaptive-threshold window sizes, one pass over the
        image each (odd and evenly spaced, as ``[vision] threshold_windows_px``).

        Raises:
            VisionError: when the dictionary name is unknown or the windows are not odd,
                increasing and evenly spaced.
        """
        self._name = dictionary
        params = cv2.aruco.DetectorParameters()
        windows = [int(w) for w in threshold_windows_px]
        steps = {b - a for a, b in itertools.pairwise(windows)}
        if not windows or any(w < 3 or w % 2 == 0 for w in windows) or len(steps) > 1:
            raise VisionError(f"threshold windows must be odd, >= 3, evenly spaced: {windows}")
        if steps and min(steps) <= 0:
            raise VisionError(f"threshold windows must be increasing: {windows}")
        params.adaptiveThreshWinSizeMin = windows[0]
        params.adaptiveThreshWinSizeMax = windows[-1]
        params.adaptiveThreshWinSizeStep = steps.pop() if steps else 10
        if refine_subpixel:
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # OpenCV groups nested square contours and keeps the outer one; the outline of the
        # marker's white quiet zone is such a contour, and when it touches the image edge the
        # border check drops it and the marker with it (zoloto PR #313 describes the grouping).
        # So the check is made here on the marker's own corners instead, after grouping.
        params.minDistanceToBorder = 0
        self._detector = cv2.aruco.ArucoDetector(get_dictionary(dictionary), params)

    @property
    def dictionary(self) -> str:
        """The dictionary's OpenCV name."""
        return self._name

    def detect(self, image: NDArray[np.uint8], ids: Iterable[int] | None = None) -> list[Detection]:
        """Markers in a grey or BGR image, sorted by id; only ``ids`` when given.

        Raises:
            VisionError: when ``image`` is not an 8-bit grey or BGR image.
        """
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise VisionError(f"image must be 8-bit grey or BGR, got {image.dtype} {image.shape}")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, found, _ = self._detector.detectMarkers(gray)
        if found is None:
            return []
        wanted = None if ids is None else set(ids)
        h, w = gray.shape
        lo, hi_x, hi_y = (
            BORDER_MARGIN_PX - 0.5,
            w - 0.5 - BORDER_MARGIN_PX,
            h - 0.5 - BORDER_MARGIN_PX,
        )
        out = [
            Detection(
                marker_id=int(i),
                corners_px=np.asarray(c, dtype=np.float64).reshape(4, 2),
            )
            for c, i in zip(corners, np.asarray(found).reshape(-1), strict=True)
            if (wanted is None or int(i) in wanted) and _inside(c, lo, hi_x, hi_y)
        ]
        out.sort(key=lambda d: d.marker_id)
        return out


def decode_frame(frame: Frame) -> GrayImage:
    """The grey image of a frame (compressed or raw).

    Raises:
        VisionError: naming the frame's stamp and encoding when it cannot be decoded.
    """
    where = f"frame {frame.stamp_ns} ({frame.encoding})"
    if frame.encoding in COMPRESSED_ENCODINGS:
        buf = np.frombuffer(frame.data, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
        if img is None:
            raise VisionError(f"{where}: cannot decode {len(frame.data)} bytes")
        return np.asarray(img, dtype=np.uint8)
    channels = RAW_ENCODINGS.get(frame.encoding)
    if channels is None:
        known = ", ".join([*COMPRESSED_ENCODINGS, *RAW_ENCODINGS])
        raise VisionError(f"{where}: unknown encoding {frame.encoding!r} (known: {known})")
    w, h = frame.width, frame.height
    step = frame.step or w * channels
    if w < 1 or h < 1 or step < w * channels:
        raise VisionError(f"{where}: bad size {w}x{h} with step {step}")
    if len(frame.data) < step * h:
        raise VisionError(f"{where}: {len(frame.data)} bytes is too short for {h} rows of {step}")
    rows = np.frombuffer(frame.data, dtype=np.uint8, count=step * h)
    pixels = rows.reshape(h, step)[:, : w * channels]
    if channels == 1:
        return np.ascontiguousarray(pixels)
    code = cv2.COLOR_BGR2GRAY if frame.encoding == "bgr8" else cv2.COLOR_RGB2GRAY
    return np.asarray(cv2.cvtColor(pixels.reshape(h, w, 3), code), dtype=np.uint8)
