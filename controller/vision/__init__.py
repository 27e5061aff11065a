"""Vision tracking algorithm (VTA): camera model, marker detection, pose to state, and a
synthetic underwater camera. The only part of ``controller`` that imports OpenCV.

The entry point for drivers is :class:`VisionSensor` (``from_frame`` at a trigger, or
``observe`` as a frame arrives and ``measure`` at the trigger; ``render`` / ``measure_true`` in
simulation); the other classes are its parts.
"""

from controller.vision.camera import Camera
from controller.vision.detector import Detection, MarkerDetector, decode_frame, dictionary_names
from controller.vision.pose import (
    PoseCandidate,
    PoseEstimate,
    PoseEstimator,
    camera_pose_to_state,
    state_to_camera_pose,
)
from controller.vision.render import MarkerRenderer, WaterModel
from controller.vision.sensor import FrameView, PoseFit, VisionSensor
from controller.vision.target import TargetModel

__all__ = [
    "Camera",
    "Detection",
    "FrameView",
    "MarkerDetector",
    "MarkerRenderer",
    "PoseCandidate",
    "PoseEstimate",
    "PoseEstimator",
    "PoseFit",
    "TargetModel",
    "VisionSensor",
    "WaterModel",
    "camera_pose_to_state",
    "decode_frame",
    "dictionary_names",
    "state_to_camera_pose",
]
