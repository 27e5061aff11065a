"""Pinhole camera model with OpenCV distortion: from a field of view or a calibration file.

The camera sits at the body origin and looks along body x (DESIGN.md). Its intrinsics follow
OpenCV's conventions: pixel ``(0, 0)`` is the centre of the top-left pixel, ``K = [[fx, 0, cx],
[0, fy, cy], [0, 0, 1]]`` and the distortion coefficients are OpenCV's ``(k1, k2, p1, p2[, k3
...])``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from controller.config import Config
from controller.errors import VisionError

__all__ = ["Camera", "FloatArray"]

FloatArray = NDArray[np.float64]

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)


@dataclass(frozen=True, slots=True, kw_only=True)
class Camera:
    """Intrinsics of one camera.

    Attributes:
        width: image width in pixels.
        height: image height in pixels.
        fx: focal length along x, pixels.
        fy: focal length along y, pixels.
        cx: principal point x, pixels.
        cy: principal point y, pixels.
        dist: OpenCV distortion coefficients; ``()`` for an ideal pinhole.
        source: the calibration file it came from, ``""`` when built from a field of view.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "camera"
        if self.width < 1 or self.height < 1:
            raise VisionError(f"{where}: image size {self.width}x{self.height} is not positive")
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise VisionError(f"{where}: {name} must be finite, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise VisionError(f"{where}: focal lengths must be positive, got {self.fx}, {self.fy}")
        if len(self.dist) not in _DIST_LENGTHS:
            raise VisionError(
                f"{where}: distortion_coefficients must have one of {_DIST_LENGTHS[1:]} values, "
                f"got {len(self.dist)}"
            )
        if not all(math.isfinite(v) for v in self.dist):
            raise VisionError(f"{where}: distortion_coefficients must be finite")

    @classmethod
    def from_fov(cls, *, width: int, height: int, hfov_deg: float, vfov_deg: float) -> Camera:
        """An ideal pinhole with the principal point at the image centre.

        ``fx = (width / 2) / tan(hfov / 2)``: the outer edges of the outer pixels lie on the
        field of view (OpenCV puts pixel centres at integers, so the centre is ``(w - 1) / 2``).
        """
        if not (0.0 < hfov_deg < 180.0 and 0.0 < vfov_deg < 180.0):
            raise VisionError(
                f"field of view must be in (0, 180) degrees, got {hfov_deg}, {vfov_deg}"
            )
        return cls(
            width=width,
            height=height,
            fx=(width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0),
            fy=(height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0),
            cx=(width - 1) / 2.0,
            cy=(height - 1) / 2.0,
        )

    @classmethod
    def from_calibration(
        cls, path: str | Path, *, width: int | None = None, height: int | None = None
    ) -> Camera:
        """Read an OpenCV calibration file (YAML, XML or JSON, as ``cv2.FileStorage`` writes it).

        ``camera_matrix`` and ``distortion_coefficients`` are required; ``image_width`` and
        ``image_height`` are read when present, else ``width``/``height`` are used (OpenCV's
        own sample files leave the size out).

        Raises:
            VisionError: naming the file, and the field when one is missing or malformed.
        """
        path = Path(path)
        if not path.is_file():
            raise VisionError(f"{path}: no such calibration file")
        try:
            storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as err:
            # A parse error inside the constructor reaches Python as a SystemError whose
            # cause is the cv2.error.
            cause = err.__cause__ if isinstance(err.__cause__, cv2.error) else err
            msg = _cv_message(cause)
            raise VisionError(f"{path}: not an OpenCV calibration file: {msg}") from err
        if not storage.isOpened():
            raise VisionError(f"{path}: not an OpenCV calibration file")
        try:
            matrix = _read_matrix(storage, path, "camera_matrix")
            dist = _read_matrix(storage, path, "distortion_coefficients")
            file_width = _read_int(storage, path, "image_width")
            file_height = _read_int(storage, path, "image_height")
        finally:
            storage.release()
        if matrix.shape != (3, 3):
            raise VisionError(f"{path}: camera_matrix must be 3x3, got {matrix.shape}")
        if abs(matrix[0, 1]) > 1e-9 or matrix[2].tolist() != [0.0, 0.0, 1.0]:
            raise VisionError(f"{path}: camera_matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]]")
        w = file_width if file_width is not None else width
        h = file_height if file_height is not None else height
        if w is None or h is None:
            missing = "image_width" if w is None else "image_height"
            raise VisionError(f"{path}: missing field {missing} (and no size given)")
        return cls(
            width=w,
            height=h,
            fx=float(matrix[0, 0]),
            fy=float(matrix[1, 1]),
            cx=float(matrix[0, 2]),
            cy=float(matrix[1, 2]),
            dist=tuple(float(v) for v in dist.ravel()),
            source=str(path),
        )

    @classmethod
    def from_config(cls, cfg: Config) -> Camera:
        """The camera of ``[camera]``: the calibration file when set (relative to the config
        file), else the field of view; the size in the file wins over ``width``/``height``.

        Raises:
            VisionError: when the calibration file is missing, unreadable or lacks a field.
        """
        cam = cfg.camera
        if cam.calibration:
            return cls.from_calibration(
                cfg.resolve(cam.calibration), width=cam.width, height=cam.height
            )
        return cls.from_fov(
            width=cam.width, height=cam.height, hfov_deg=cam.hfov_deg, vfov_deg=cam.vfov_deg
        )

    @property
    def matrix(self) -> FloatArray:
        """The 3x3 intrinsic matrix ``K``."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def dist_coeffs(self) -> FloatArray:
        """The distortion coefficients as OpenCV wants them (zeros for an ideal pinhole)."""
        if not self.dist:
            return np.zeros(5, dtype=np.float64)
        return np.array(self.dist, dtype=np.float64)

    @property
    def distorted(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(v != 0.0 for v in self.dist)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view of the ideal pinhole (distortion ignored), degrees."""
        return math.degrees(2.0 * math.atan((self.width / 2.0) / self.fx))

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view of the ideal pinhole (distortion ignored), degrees."""
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))

    def project(self, points_cam: FloatArray) -> FloatArray:
        """Pixel coordinates ``(n, 2)`` of points ``(n, 3)`` given in camera axes.

        Points must lie in front of the camera (``z > 0``); distortion is applied when set.

        Raises:
            VisionError: when a point is not in front of the camera.
        """
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        if np.any(pts[:, 2] <= 0.0):
            raise VisionError("cannot project a point behind the camera")
        if self.distorted:
            out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.matrix, self.dist_coeffs)
            return np.asarray(out, dtype=np.float64).reshape(-1, 2)
        u = self.fx * pts[:, 0] / pts[:, 2] + self.cx
        v = self.fy * pts[:, 1] / pts[:, 2] + self.cy
        return np.stack([u, v], axis=1)

    def inside(self, pixels: FloatArray, margin_px: float = 0.0) -> bool:
        """Whether every pixel ``(n, 2)`` lies inside the image, ``margin_px`` from its edges."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        lo = margin_px - 0.5
        return bool(
            np.all(px[:, 0] >= lo)
            and np.all(px[:, 0] <= self.width - 0.5 - margin_px)
            and np.all(px[:, 1] >= lo)
            and np.all(px[:, 1] <= self.height - 0.5 - margin_px)
        )


def _cv_message(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[-1] if text else "OpenCV error"


def _read_matrix(storage: cv2.FileStorage, path: Path, name: str) -> FloatArray:
    node = storage.getNode(name)
    if node.empty():
        raise VisionError(f"{path}: missing field {name}")
    mat = node.mat()
    if mat is None:
        raise VisionError(f"{path}: field {name} is not an OpenCV matrix")
    arr = np.asarray(mat, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise VisionError(f"{path}: field {name} has non-finite values")
    return arr


def _read_int(storage: cv2.FileStorage, path: Path, name: str) -> int | None:
    node = storage.getNode(name)
    if node.empty():
        return None
    if not node.isInt():
        raise VisionError(f"{path}: field {name} must be an integer")
    value = int(node.real())
    if value < 1:
        raise VisionError(f"{path}: field {name} must be positive, got {value}")
    return value
