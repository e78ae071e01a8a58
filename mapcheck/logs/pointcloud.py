"""sensor_msgs/PointCloud2 of any layout <-> LidarSweep, vectorized with numpy structured dtypes.

Decoding reads the blob with one ``np.frombuffer`` over a structured dtype built from the message's fields
(any endianness, point_step, padding, row_step, extra or missing fields, datatypes INT8..FLOAT64), drops points
with a non-finite x, y or z (or one beyond ``MAX_RANGE_M``), and returns float32 arrays. No per-point Python.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mapcheck.errors import LogError
from mapcheck.logs.types import LidarSweep
from mapcheck.typing import AnyArray, Float32Array

# sensor_msgs/PointField datatype constants -> numpy base type (byte order added per message).
POINTFIELD_DTYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_DTYPE_TO_POINTFIELD: dict[str, int] = {v: k for k, v in POINTFIELD_DTYPES.items()}

MAX_RANGE_M = 1e4  # coordinates beyond 10 km are not lidar returns (NaN, inf or corrupt bytes)
INTENSITY_FIELDS: tuple[str, ...] = ("intensity", "intensities", "i", "reflectivity", "reflectance")
RING_FIELDS: tuple[str, ...] = ("ring", "laser_id", "channel", "line", "beam")
# Nominal full-scale values seen in the wild (Luminar 0..2, Velodyne/Hesai 0..255, Ouster 16-bit, ...).
INTENSITY_SCALES: tuple[float, ...] = (1.0, 2.0, 100.0, 255.0, 1000.0, 4095.0, 65535.0)


def estimate_intensity_scale(intensity: Float32Array, datatype: str | None = None) -> float:
    """The sensor's nominal max intensity: 255 for 8-bit fields, else the smallest usual scale >= the 99.9th pct."""
    if datatype in ("u1", "i1"):
        return 255.0
    if intensity.size == 0:
        return 1.0
    step = max(1, intensity.size // 8192)  # a strided sample keeps this O(8k) per sweep
    sample = intensity[::step]
    finite = sample[np.isfinite(sample)]
    if finite.size == 0:
        return 1.0
    k = math.ceil(0.999 * (finite.size - 1))  # 99.9th percentile (upper rank); partition: ~5x faster
    high = float(np.partition(finite, k)[k])
    for scale in INTENSITY_SCALES:
        if high <= scale * (1.0 + 1e-6):
            return scale
    return float(np.max(finite))


def _field_dtype(msg: Any) -> tuple[np.dtype[Any], dict[str, str]]:
    order = ">" if bool(msg.is_bigendian) else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    kinds: dict[str, str] = {}
    point_step = int(msg.point_step)
    for f in msg.fields:
        name = str(f.name)
        base = POINTFIELD_DTYPES.get(int(f.datatype))
        if base is None:
            raise LogError(f"PointCloud2 field {name!r} has unknown datatype {f.datatype}", hint="expected 1..8")
        if name in names or not name:
            continue  # duplicate or unnamed fields (padding) are skipped
        count = max(int(f.count), 1)
        size = np.dtype(base).itemsize * count
        if int(f.offset) < 0 or int(f.offset) + size > point_step:
            raise LogError(
                f"PointCloud2 field {name!r} (offset {f.offset}, {size} bytes) lies outside point_step {point_step}"
            )
        names.append(name)
        formats.append(np.dtype(order + base) if count == 1 else (np.dtype(order + base), (count,)))
        offsets.append(int(f.offset))
        kinds[name] = base
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    return dtype, kinds


def _require_xyz(kinds: dict[str, str]) -> None:
    missing = [c for c in ("x", "y", "z") if c not in kinds]
    if missing:
        raise LogError(
            f"PointCloud2 has no {'/'.join(missing)} field (fields: {', '.join(kinds) or 'none'})",
            hint="only clouds with x, y, z can be used",
        )


def _check_size(msg: Any, size: int) -> tuple[int, int, int]:
    """(row_step, row_bytes, bytes needed) of the layout; LogError when ``size`` data bytes are too few."""
    height, width, point_step = int(msg.height), int(msg.width), int(msg.point_step)
    row_bytes = width * point_step
    row_step = max(int(msg.row_step), row_bytes)
    need = (height - 1) * row_step + row_bytes if height * width and point_step else 0
    if size < need:
        raise LogError(
            f"PointCloud2 data has {size} bytes, layout {height}x{width}x{point_step} (row_step {row_step}) "
            f"needs {need}",
            hint="the message is truncated or its header is wrong",
        )
    return row_step, row_bytes, need


def check_layout(msg: Any) -> None:
    """Raise the LogError ``decode_pointcloud2`` would raise for this message's layout, decoding no points."""
    _require_xyz(_field_dtype(msg)[1])
    _check_size(msg, len(msg.data))


def _records(msg: Any, dtype: np.dtype[Any]) -> AnyArray:
    height, width = int(msg.height), int(msg.width)
    point_step = int(msg.point_step)
    n = height * width
    data = np.asarray(msg.data, dtype=np.uint8) if not isinstance(msg.data, bytes | bytearray) else msg.data
    buf = np.frombuffer(data, dtype=np.uint8)
    if n == 0 or point_step == 0:
        return np.zeros(0, dtype=dtype)
    row_step, row_bytes, need = _check_size(msg, buf.size)
    if row_step == row_bytes or height == 1:
        return np.frombuffer(buf, dtype=dtype, count=n)
    padded = np.zeros(height * row_step, dtype=np.uint8)
    padded[:need] = buf[:need]
    rows = padded.reshape(height, row_step)[:, :row_bytes]
    return np.ascontiguousarray(rows).reshape(-1).view(dtype)


def _first(column: AnyArray) -> AnyArray:
    return column[:, 0] if column.ndim == 2 else column


def decode_pointcloud2(msg: Any, stamp_ns: int | None = None, intensity_scale: float | None = None) -> LidarSweep:
    """Decode a PointCloud2 message into a LidarSweep (non-finite points dropped).

    ``stamp_ns`` defaults to the header stamp; ``intensity_scale`` to ``estimate_intensity_scale``.
    Missing intensity gives zeros (scale 1.0); a ring-like field (``RING_FIELDS``) fills ``ring``.
    """
    dtype, kinds = _field_dtype(msg)
    _require_xyz(kinds)
    rec = _records(msg, dtype)
    cols = [_first(rec[c]) for c in ("x", "y", "z")]
    limit = np.float32(MAX_RANGE_M)
    keep = np.ones(rec.shape[0], dtype=bool)
    with np.errstate(invalid="ignore"):  # per column: ~10x faster than reducing an (N, 3) mask over axis 1
        for col in cols:
            if col.dtype.kind == "f":
                keep &= np.abs(col) < limit
    all_kept = bool(keep.all())
    points = np.empty((int(keep.sum()), 3), dtype=np.float32)
    for i, col in enumerate(cols):
        points[:, i] = col if all_kept else col[keep]
    ifield = next((f for f in INTENSITY_FIELDS if f in kinds), None)
    if ifield is None:
        intensity = np.zeros(points.shape[0], dtype=np.float32)
        scale = 1.0 if intensity_scale is None else float(intensity_scale)
    else:
        raw = _first(rec[ifield]).astype(np.float32)
        intensity = raw if all_kept else raw[keep]
        if kinds[ifield][0] == "f":
            intensity = np.where(np.isfinite(intensity), intensity, np.float32(0.0)).astype(np.float32)
        scale = estimate_intensity_scale(intensity, kinds[ifield]) if intensity_scale is None else intensity_scale
    rfield = next((f for f in RING_FIELDS if f in kinds), None)
    ring = None
    if rfield is not None:
        rr = _first(rec[rfield])
        rr = rr if all_kept else rr[keep]
        ring = np.where(np.isfinite(rr), rr, 0).astype(np.int32) if rr.dtype.kind == "f" else rr.astype(np.int32)
    if stamp_ns is None:
        stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    return LidarSweep(
        stamp_ns=int(stamp_ns),
        frame_id=str(msg.header.frame_id),
        points_sensor=np.ascontiguousarray(points, dtype=np.float32),
        intensity=np.ascontiguousarray(intensity, dtype=np.float32),
        ring=ring,
        intensity_scale=float(scale),
    )


SWEEP_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2"],
        "offsets": [0, 4, 8, 12, 16],
        "itemsize": 20,
    }
)
SWEEP_DTYPE_NO_RING = np.dtype(
    {"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12], "itemsize": 16}
)


def encode_pointcloud2(sweep: LidarSweep, store: Any, header: Any) -> Any:
    """A PointCloud2 (x, y, z, intensity float32; ring uint16 when the sweep has rings) built from ``store``'s types.

    ``header`` is a ready std_msgs/Header of the same typestore (ROS 1 and ROS 2 headers differ).
    """
    types = store.types
    point_field = types["sensor_msgs/msg/PointField"]
    cloud = types["sensor_msgs/msg/PointCloud2"]
    dtype = SWEEP_DTYPE if sweep.ring is not None else SWEEP_DTYPE_NO_RING
    n = sweep.n_points
    rec = np.zeros(n, dtype=dtype)
    rec["x"] = sweep.points_sensor[:, 0]
    rec["y"] = sweep.points_sensor[:, 1]
    rec["z"] = sweep.points_sensor[:, 2]
    rec["intensity"] = sweep.intensity
    if sweep.ring is not None:
        rec["ring"] = np.clip(sweep.ring, 0, 65535).astype(np.uint16)
    layout: Any = dtype.fields or {}
    fields = [
        point_field(name=name, offset=int(layout[name][1]), datatype=_DTYPE_TO_POINTFIELD[layout[name][0].str[1:]],
                    count=1)
        for name in dtype.names or ()
    ]
    return cloud(
        header=header,
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * n,
        data=rec.view(np.uint8).reshape(-1).copy(),
        is_dense=True,
    )
