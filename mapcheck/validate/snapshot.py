"""The small PNG kept per inference frame: the grid beside the prediction with its segments."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from mapcheck.detect.segments import Segment
from mapcheck.errors import LogError
from mapcheck.grid.fusion import GridFrame


def snapshot_png(grid: GridFrame, prob: np.ndarray, detections_ego: Sequence[Segment]) -> bytes:
    """A small PNG, driving direction up: the grid as colour beside the prediction with its segments.

    Colour: red intensity, green occupancy (unknown is black), blue markings; detected segments in green.
    Cheap enough to make for every inference frame.
    """

    def ch(name: str) -> np.ndarray:
        if name not in grid.channels:
            return np.zeros(grid.spec.shape, np.uint8)
        out: np.ndarray = (np.clip(grid.grid[grid.channels.index(name)], 0, 1) * 255).astype(np.uint8)
        return out

    occ = ch("occupancy").astype(np.int16)
    occ = np.clip((occ - 128) * 2, 0, 255).astype(np.uint8)  # 0.5 (unknown) -> black
    inputs = np.dstack([ch("markings"), occ, ch("intensity")])  # BGR
    pred = cv2.applyColorMap((np.clip(prob, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)
    for s in detections_ego:
        rc = grid.spec.ego_to_cell(s.as_array())
        a, b = (int(round(rc[0, 1])), int(round(rc[0, 0]))), (int(round(rc[1, 1])), int(round(rc[1, 0])))
        cv2.line(pred, a, b, (80, 255, 80), 1)
    img = np.concatenate([inputs, np.full((grid.spec.height, 4, 3), 255, np.uint8), pred], axis=1)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise LogError("could not encode a snapshot PNG")
    return bytes(buf.tobytes())
