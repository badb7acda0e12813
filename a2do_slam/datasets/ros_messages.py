"""Decoding and encoding of the ROS messages the bag reader and `convert` use, on plain numpy.

Message objects are duck-typed: rosbags' deserialised dataclasses and mcap-ros2's decoded
messages both expose the fields by attribute.
"""

from __future__ import annotations

import cv2
import numpy as np

from a2do_slam import geometry

# sensor_msgs/PointField datatypes.
POINT_FIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
TIME_FIELD_NAMES = ("t", "time", "timestamp", "offset_time")
INTENSITY_FIELD_NAMES = ("intensity", "reflectivity", "i")
UNIT_TO_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


class MessageError(ValueError):
    """A message that cannot be decoded as its type says."""


def stamp_ns(header) -> int:
    s = header.stamp
    return int(s.sec) * 1_000_000_000 + int(getattr(s, "nanosec", getattr(s, "nsec", 0)))


def decode_pointcloud2(msg, time_unit: str = "auto") -> tuple[np.ndarray, np.ndarray | None, int]:
    """(points (N, 4) float32 x y z intensity, per-point times (N,) s relative to the header
    stamp or None, dropped non-finite count). NaN points are dropped together with their times."""
    fields = {f.name: f for f in msg.fields}
    for axis in ("x", "y", "z"):
        if axis not in fields:
            raise MessageError(f"PointCloud2 without a '{axis}' field (fields: {', '.join(fields)})")
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name, f in fields.items():
        if f.datatype not in POINT_FIELD_DTYPES or f.count != 1:
            continue
        names.append(name)
        formats.append(endian + POINT_FIELD_DTYPES[f.datatype])
        offsets.append(f.offset)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    n = int(msg.width) * int(msg.height)
    raw = msg.data if isinstance(msg.data, (bytes, bytearray, np.ndarray)) else bytes(msg.data)  # (read in place, not copied)
    if memoryview(raw).nbytes < n * int(msg.point_step):
        raise MessageError(f"PointCloud2 data holds {memoryview(raw).nbytes} bytes, its {n} points of {msg.point_step} need {n * int(msg.point_step)}")
    data = np.frombuffer(raw, dtype=dtype, count=n)
    # The points (N, 4) filled field by field from the records: one pass each, one array.
    points = np.empty((n, 4), np.float32)
    for column, name in enumerate(("x", "y", "z")):
        points[:, column] = data[name]
    intensity_name = next((k for k in INTENSITY_FIELD_NAMES if k in fields), None)
    points[:, 3] = data[intensity_name] if intensity_name else 0.0
    time_name = next((k for k in TIME_FIELD_NAMES if k in fields), None)
    times = None
    if time_name is not None:
        times = per_point_times_s(data[time_name], stamp_ns(msg.header), time_unit)
    finite = np.isfinite(points[:, :3]).all(axis=1)
    dropped = int(n - np.count_nonzero(finite))
    if dropped:
        points = points[finite]
        if times is not None:
            times = times[finite]
    return points, times, dropped


def per_point_times_s(raw: np.ndarray, header_stamp_ns: int, unit: str = "auto") -> np.ndarray:
    """Per-point times in seconds relative to the header stamp, whatever their field's unit.

    'auto': floats above 1e9 are absolute seconds, other floats relative seconds; integers above
    1e15 are absolute ns, other integers relative with the unit read off their span (a 0.1 s
    sweep spans 1e8 in ns, 1e5 in us, 100 in ms).
    """
    values = raw.astype(np.float64)
    if len(values) == 0:
        return values.astype(np.float32)
    if unit != "auto":
        rel = values * UNIT_TO_S[unit]
        if np.median(np.abs(rel)) > 1e6:  # absolute
            rel = rel - header_stamp_ns * 1e-9
        return rel.astype(np.float32)
    if raw.dtype.kind == "f":
        if np.nanmedian(np.abs(values)) > 1e9:
            return ((values - header_stamp_ns * 1e-9)).astype(np.float32)
        return values.astype(np.float32)
    if np.median(values) > 1e15:
        return ((values - header_stamp_ns) * 1e-9).astype(np.float32)
    span = float(values.max() - values.min())
    scale = 1e-9 if span > 1e6 else 1e-6 if span > 1e3 else 1e-3
    return (values * scale).astype(np.float32)


def decode_compressed_image(data) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a CompressedImage's data (JPEG, PNG: whatever OpenCV reads)."""
    image = cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise MessageError("CompressedImage does not decode")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def decode_image(msg, msgtype: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from sensor_msgs/Image or CompressedImage."""
    if msgtype.endswith("CompressedImage"):
        return decode_compressed_image(msg.data)
    h, w, enc = int(msg.height), int(msg.width), msg.encoding.lower()
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}
    if enc not in channels:
        raise MessageError(f"image encoding '{msg.encoding}' is not supported (8-bit rgb/bgr/mono)")
    c = channels[enc]
    step = int(msg.step)
    if step < w * c:
        raise MessageError(f"Image step {step} is shorter than a row of {w} {msg.encoding} pixels ({w * c} bytes)")
    if buf.size < h * step:
        raise MessageError(f"Image data holds {buf.size} bytes, its {h} rows of {step} ({w} {msg.encoding} pixels) need {h * step}")
    image = buf[: h * step].reshape(h, step)[:, : w * c].reshape(h, w, c)
    if c == 1:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if enc.startswith("bgr"):
        image = image[..., [2, 1, 0]]
    return np.ascontiguousarray(image[..., :3])


def pose_to_matrix(pose) -> np.ndarray:
    q = pose.orientation
    p = pose.position
    return geometry.make_pose(geometry.quat_wxyz_to_rotation(np.array([q.w, q.x, q.y, q.z])), [p.x, p.y, p.z])


def transform_to_matrix(tf) -> np.ndarray:
    q, t = tf.rotation, tf.translation
    return geometry.make_pose(geometry.quat_wxyz_to_rotation(np.array([q.w, q.x, q.y, q.z])), [t.x, t.y, t.z])
