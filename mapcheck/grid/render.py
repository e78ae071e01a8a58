"""Draw a GridFrame for a person: every channel as a labelled tile, side by side, stop lines overlaid."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from mapcheck.errors import InputError
from mapcheck.grid.fusion import CHANNEL_GROUPS, GridFrame
from mapcheck.io import atomic_path, write_bytes_atomic
from mapcheck.typing import AnyArray, FloatArray, UInt8Array

_LABEL_H = 22
_COLS = 5


def _gray(a: AnyArray) -> UInt8Array:
    g = np.clip(a * 255.0, 0, 255).astype(np.uint8)
    return np.asarray(cv2.cvtColor(g, cv2.COLOR_GRAY2BGR))


def _signed(a: AnyArray) -> UInt8Array:
    """[-1, 1] -> blue (negative), black (0), red (positive)."""
    out = np.zeros((*a.shape, 3), np.uint8)
    out[..., 2] = np.clip(a, 0, 1) * 255
    out[..., 0] = np.clip(-a, 0, 1) * 255
    return out


def _direction(cos_: AnyArray, sin_: AnyArray, density: AnyArray) -> UInt8Array:
    """Hue = direction of motion relative to the ego, value = density."""
    hue = ((np.degrees(np.arctan2(sin_, cos_)) % 360.0) / 2.0).astype(np.uint8)
    hsv = np.stack([hue, np.full_like(hue, 255), np.clip(density * 255, 0, 255).astype(np.uint8)], axis=-1)
    return np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR))


def tiles(frame: GridFrame) -> list[tuple[str, UInt8Array]]:
    """(label, BGR image) per channel plus a traffic-direction composite."""
    out: list[tuple[str, UInt8Array]] = []
    invalid = {ch for group, chans in CHANNEL_GROUPS.items() if not frame.valid.get(group, False) for ch in chans}
    for name in frame.channels:
        a = frame.channel(name)
        if name in ("traffic_cos", "traffic_sin"):
            img = _signed(a)
        elif name == "elevation":
            img = np.asarray(cv2.applyColorMap(np.clip(a * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS))
        else:
            img = _gray(a)
        note = " (no data)" if name in invalid else ""
        if not note and frame.tracks_derived and name in CHANNEL_GROUPS["tracks"]:
            note = " (from lidar)"
        out.append((name + note, img))
    if {"traffic_cos", "traffic_sin", "traffic_density"} <= set(frame.channels):
        comp = _direction(frame.channel("traffic_cos"), frame.channel("traffic_sin"), frame.channel("traffic_density"))
        out.append(("traffic direction", comp))
    return out


def render(frame: GridFrame, stop_lines_ego: list[FloatArray] | None = None) -> UInt8Array:
    """One BGR image of all channels; ``stop_lines_ego`` ((K, 2) polylines in the ego frame) drawn in red."""
    spec = frame.spec
    mask = spec.rasterize_lines(stop_lines_ego, width_m=0.3) if stop_lines_ego else None
    ego_rc = spec.ego_to_cell(np.array([[0.0, 0.0], [3.0, 0.0]]))
    items = tiles(frame)
    h, w = spec.shape
    n_cols = min(_COLS, len(items))
    n_rows = math.ceil(len(items) / n_cols)
    canvas = np.full((n_rows * (h + _LABEL_H), n_cols * w + (n_cols - 1) * 2, 3), 40, np.uint8)
    for k, (label, img) in enumerate(items):
        img = img.copy()
        if mask is not None:
            img[mask > 0] = (0, 0, 255)
        p0 = (int(ego_rc[0, 1]), int(ego_rc[0, 0]))
        p1 = (int(ego_rc[1, 1]), int(ego_rc[1, 0]))
        cv2.arrowedLine(img, p0, p1, (0, 200, 255), 1, tipLength=0.4)
        r0, c0 = (k // n_cols) * (h + _LABEL_H), (k % n_cols) * (w + 2)
        canvas[r0 + _LABEL_H : r0 + _LABEL_H + h, c0 : c0 + w] = img
        cv2.putText(canvas, label, (c0 + 3, r0 + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230), 1, cv2.LINE_AA)
    return canvas


def save_png(path: str | Path, frame: GridFrame, stop_lines_ego: list[FloatArray] | None = None) -> None:
    """Write ``render`` as PNG atomically."""
    ok, buf = cv2.imencode(".png", render(frame, stop_lines_ego))
    if not ok:
        raise InputError("could not encode the PNG", where=str(path))
    write_bytes_atomic(path, buf.tobytes())


def save_npz(path: str | Path, frame: GridFrame) -> None:
    """Write the tensor with its channels, GridSpec (JSON), pose and validity atomically (compressed npz)."""
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez_compressed(
            fh,
            grid=frame.grid,
            channels=np.array(frame.channels),
            resolution_m=np.float64(frame.spec.resolution_m),
            gridspec=np.array(json.dumps(frame.spec.to_dict())),
            map_T_ego=frame.map_T_ego.matrix,
            stamp_ns=np.int64(frame.stamp_ns),
            valid=np.array(json.dumps(frame.valid)),
            tracks_derived=np.bool_(frame.tracks_derived),
        )
