"""Recording a run into one MCAP file that Foxglove (or Lichtblick) opens.

Foxglove well-known protobuf schemas for poses, paths, transforms, point clouds and images; JSON
channels for diagnostics (the network's keep decisions, the cross-check, update times, loops).
Every message is stamped with sensor time. Chunks are small and the file is flushed after every
frame, so a run killed midway leaves a file whose completed chunks read back. `NullRecorder` is the
recorder of runs that record nothing.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from a2do_slam import geometry

log = logging.getLogger(__name__)

WORLD_FRAME = "world"
BODY_FRAME = "body"
CAMERA_FRAME = "camera"
IMU_FRAME = "imu"


def _pose_msg(msg, T: np.ndarray) -> None:
    """Fill a foxglove.Pose from a 4x4 pose."""
    q = geometry.rotation_to_quat_wxyz(T[:3, :3])
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in T[:3, 3])
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = (float(v) for v in q)


def _stamp(msg, stamp_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(stamp_ns), 1_000_000_000)


class NullRecorder:
    """Records nothing; the run loop calls it exactly as it calls a real recorder."""

    path: Path | None = None

    def frame(self, stamp_ns: int, **kwargs) -> None:
        pass

    def json(self, topic: str, stamp_ns: int, payload: dict) -> None:
        pass

    def map(self, stamp_ns: int, points_xyz: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
        pass

    def paths(self, stamp_ns: int, trajectories: dict[str, np.ndarray]) -> None:
        pass

    def close(self) -> None:
        pass


class McapRecorder(NullRecorder):
    """One MCAP per run. Topics:

    /gt/pose, /<source>/pose (PoseInFrame, world), /<source>/path (PosesInFrame, at the end),
    /tf (FrameTransform world->body, body->camera, body->imu), /lidar/points (PointCloud, body,
    decimated), /camera/image (CompressedImage, JPEG), /map (PointCloud, world, at the end, one
    message per map tile), and
    JSON: /frontend/keep, /backend/crosscheck, /backend/timing, /backend/events, /backend/loops.
    """

    def __init__(
        self, path: Path | str, metadata: dict[str, dict[str, str]] | None = None, chunk_size: int = 262_144,
        lidar_every: int = 1, lidar_max_points: int = 20_000, image_every: int = 1, jpeg_quality: int = 80,
        T_body_cam: np.ndarray | None = None, T_body_imu: np.ndarray | None = None,
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="a2do-slam")
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.lidar_every, self.lidar_max_points = max(1, lidar_every), lidar_max_points
        self.image_every, self.jpeg_quality = max(1, image_every), jpeg_quality
        self._static_tf = [(BODY_FRAME, CAMERA_FRAME, T_body_cam), (BODY_FRAME, IMU_FRAME, T_body_imu)]
        self._frames = 0
        self._rng = np.random.default_rng(0)
        self.counts: dict[str, int] = {}

    # --- channels -------------------------------------------------------------------------------

    def _proto_channel(self, topic: str, message_type) -> int:
        if topic not in self._channels:
            name = message_type.DESCRIPTOR.full_name
            if name not in self._schemas:
                fds = build_file_descriptor_set(message_type)
                self._schemas[name] = self._writer.register_schema(name, "protobuf", fds.SerializeToString())
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", self._schemas[name])
        return self._channels[topic]

    def _json_channel(self, topic: str) -> int:
        if topic not in self._channels:
            if "json" not in self._schemas:
                self._schemas["json"] = self._writer.register_schema("a2do_slam.Diagnostics", "jsonschema", json.dumps({"type": "object"}).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas["json"])
        return self._channels[topic]

    def _write(self, channel: int, stamp_ns: int, data: bytes, topic: str) -> None:
        self._writer.add_message(channel, log_time=int(stamp_ns), data=data, publish_time=int(stamp_ns), sequence=self._sequence)
        self._sequence += 1
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _proto(self, topic: str, stamp_ns: int, msg) -> None:
        self._write(self._proto_channel(topic, type(msg)), stamp_ns, msg.SerializeToString(), topic)

    def json(self, topic: str, stamp_ns: int, payload: dict) -> None:
        self._write(self._json_channel(topic), stamp_ns, json.dumps(payload, default=_json_default).encode(), topic)

    # --- messages -------------------------------------------------------------------------------

    def _pose(self, topic: str, stamp_ns: int, T: np.ndarray) -> None:
        msg = PoseInFrame(frame_id=WORLD_FRAME)
        _stamp(msg, stamp_ns)
        _pose_msg(msg.pose, T)
        self._proto(topic, stamp_ns, msg)

    def _tf(self, stamp_ns: int, parent: str, child: str, T: np.ndarray) -> None:
        msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
        _stamp(msg, stamp_ns)
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in T[:3, 3])
        q = geometry.rotation_to_quat_wxyz(T[:3, :3])
        msg.rotation.w, msg.rotation.x, msg.rotation.y, msg.rotation.z = (float(v) for v in q)
        self._proto("/tf", stamp_ns, msg)

    def _cloud(self, topic: str, stamp_ns: int, frame_id: str, xyz: np.ndarray, intensity: np.ndarray | None = None, rgb: np.ndarray | None = None) -> None:
        msg = PointCloud(frame_id=frame_id)
        _stamp(msg, stamp_ns)
        msg.pose.orientation.w = 1.0
        columns = [xyz.astype(np.float32)]
        names = ["x", "y", "z"]
        if intensity is not None:
            columns.append(intensity.reshape(-1, 1).astype(np.float32))
            names.append("intensity")
        if rgb is not None:
            columns.append(rgb.astype(np.float32) / 255.0)
            names += ["red", "green", "blue"]
        packed = np.ascontiguousarray(np.hstack(columns), dtype="<f4")  # (N, fields) float32
        for i, name in enumerate(names):
            msg.fields.append(PackedElementField(name=name, offset=4 * i, type=PackedElementField.FLOAT32))
        msg.point_stride = 4 * len(names)
        msg.data = packed.tobytes()
        self._proto(topic, stamp_ns, msg)

    def frame(
        self, stamp_ns: int, poses: dict[str, np.ndarray] | None = None, T_world_body_gt: np.ndarray | None = None,
        points: np.ndarray | None = None, image: np.ndarray | None = None, diagnostics: dict[str, dict] | None = None,
    ) -> None:
        """One frame: each source's current T_world_body, GT, the scan (body frame), the image and
        the JSON diagnostics (topic -> payload)."""
        if self._frames == 0:
            for parent, child, T in self._static_tf:
                if T is not None:
                    self._tf(stamp_ns, parent, child, T)
        for source, T in (poses or {}).items():
            self._pose(f"/{source}/pose", stamp_ns, T)
        if "fused" in (poses or {}):
            self._tf(stamp_ns, WORLD_FRAME, BODY_FRAME, poses["fused"])
        if T_world_body_gt is not None:
            self._pose("/gt/pose", stamp_ns, T_world_body_gt)
        if points is not None and len(points) and self._frames % self.lidar_every == 0:
            if len(points) > self.lidar_max_points:
                points = points[np.sort(self._rng.choice(len(points), self.lidar_max_points, replace=False))]
            self._cloud("/lidar/points", stamp_ns, BODY_FRAME, points[:, :3], points[:, 3])
        if image is not None and self._frames % self.image_every == 0:
            ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if ok:
                msg = CompressedImage(frame_id=CAMERA_FRAME, format="jpeg", data=jpeg.tobytes())
                _stamp(msg, stamp_ns)
                self._proto("/camera/image", stamp_ns, msg)
        for topic, payload in (diagnostics or {}).items():
            self.json(topic, stamp_ns, payload)
        self._frames += 1
        self._file.flush()

    def paths(self, stamp_ns: int, trajectories: dict[str, np.ndarray]) -> None:
        """Whole paths (N, 4, 4) per source, e.g. the smoothed trajectory at the end."""
        for source, poses in trajectories.items():
            msg = PosesInFrame(frame_id=WORLD_FRAME)
            _stamp(msg, stamp_ns)
            for T in poses:
                _pose_msg(msg.poses.add(), T)
            self._proto(f"/{source}/path", stamp_ns, msg)

    def map(self, stamp_ns: int, points_xyz: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
        self._cloud("/map", stamp_ns, WORLD_FRAME, points_xyz, rgb=colors_rgb)

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()


def _json_default(value: Any):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
