"""The visual target's geometry: one marker, or a grid board of markers, in the target frame.

The target frame is DESIGN.md's: origin at the target's centre, ``chi`` into the wall, ``y``
right, ``z`` down; every marker corner has ``chi = 0``. Corners are listed per marker in ArUco's
order (top-left, top-right, bottom-right, bottom-left as printed).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.config import TargetConfig
from controller.errors import VisionError
from controller.vision.camera import FloatArray
from controller.vision.detector import Detection, get_dictionary
from controller.vision.pose import marker_corners_target

__all__ = ["TargetModel"]


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class TargetModel:
    """Ids and corner positions of every marker of the target.

    Attributes:
        dictionary: the OpenCV dictionary name.
        ids: marker ids, row by row from the top left (one id for a single marker).
        cols: markers per row.
        rows: rows of markers.
        half_width: half width of the whole target, m.
        half_height: half height of the whole target, m.
        marker_half_width: half width of one marker's black square, m.
        marker_half_height: half height of one marker's black square, m.
        gap: distance between neighbouring markers, m.
        corners: ``id -> (4, 3)`` corners in the target frame.
    """

    dictionary: str
    ids: tuple[int, ...]
    cols: int
    rows: int
    half_width: float
    half_height: float
    marker_half_width: float
    marker_half_height: float
    gap: float
    corners: dict[int, FloatArray] = field(default_factory=dict)

    @classmethod
    def grid(
        cls,
        *,
        dictionary: str,
        first_id: int,
        cols: int,
        rows: int,
        marker_half_width: float,
        marker_half_height: float,
        gap: float,
    ) -> TargetModel:
        """A ``cols x rows`` grid of markers ``gap`` apart, centred on the target origin.

        Raises:
            VisionError: when the dictionary is unknown or lacks an id of the grid.
        """
        n_codes = int(get_dictionary(dictionary).bytesList.shape[0])
        ids = tuple(range(first_id, first_id + cols * rows))
        if ids[0] < 0 or ids[-1] >= n_codes:
            which = f"{ids[0]} is" if len(ids) == 1 else f"ids {ids[0]}..{ids[-1]} are not all"
            raise VisionError(
                f"[target] marker_id: {which} not in {dictionary} (ids 0..{n_codes - 1})"
            )
        if len(ids) > 1 and marker_half_width != marker_half_height:
            raise VisionError("a board's markers must be square")
        hw = cols * marker_half_width + (cols - 1) * gap / 2.0
        hh = rows * marker_half_height + (rows - 1) * gap / 2.0
        base = marker_corners_target(marker_half_width, marker_half_height)
        corners = {}
        for k, marker_id in enumerate(ids):
            r, c = divmod(k, cols)
            y = -hw + marker_half_width + c * (2.0 * marker_half_width + gap)
            z = -hh + marker_half_height + r * (2.0 * marker_half_height + gap)
            corners[marker_id] = base + np.array([0.0, y, z])
        return cls(
            dictionary=dictionary,
            ids=ids,
            cols=cols,
            rows=rows,
            half_width=hw,
            half_height=hh,
            marker_half_width=marker_half_width,
            marker_half_height=marker_half_height,
            gap=gap,
            corners=corners,
        )

    @classmethod
    def from_config(cls, target: TargetConfig) -> TargetModel:
        """The target of ``[target]``: one marker of the full half size, or a board.

        Raises:
            VisionError: when the dictionary is unknown or lacks an id of the target.
        """
        if target.board_cols * target.board_rows == 1:
            return cls.grid(
                dictionary=target.dictionary,
                first_id=target.marker_id,
                cols=1,
                rows=1,
                marker_half_width=target.half_width,
                marker_half_height=target.half_height,
                gap=0.0,
            )
        half = target.marker_side / 2.0
        return cls.grid(
            dictionary=target.dictionary,
            first_id=target.marker_id,
            cols=target.board_cols,
            rows=target.board_rows,
            marker_half_width=half,
            marker_half_height=half,
            gap=target.board_gap,
        )

    @property
    def is_board(self) -> bool:
        """Whether the target has more than one marker."""
        return len(self.ids) > 1

    @property
    def all_corners(self) -> FloatArray:
        """Every corner ``(4 n, 3)``, marker by marker in id order."""
        return np.concatenate([self.corners[i] for i in self.ids])

    def match(self, detections: Sequence[Detection]) -> tuple[FloatArray, FloatArray, list[int]]:
        """Target points ``(m, 3)``, image points ``(m, 2)`` and ids of the detected markers
        that belong to the target (each id once: the first detection of it)."""
        seen: list[int] = []
        obj: list[FloatArray] = []
        img: list[FloatArray] = []
        for det in detections:
            if det.marker_id in self.corners and det.marker_id not in seen:
                seen.append(det.marker_id)
                obj.append(self.corners[det.marker_id])
                img.append(det.corners_px)
        if not seen:
            return np.zeros((0, 3)), np.zeros((0, 2)), []
        return np.concatenate(obj), np.concatenate(img), seen
