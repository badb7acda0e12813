"""Writing sequences as ROS bags: ROS 2 (mcap or sqlite3 storage) for `a2do-slam convert`, and
ROS 1 for tests. Topics: /points (PointCloud2 x y z intensity [+ time]), /image (Image rgb8),
/camera_info (CameraInfo, once), /imu (Imu), /ground_truth (PoseStamped), /tf_static (body -> imu,
body -> camera)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.types import Sequence

FIELD_CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
UNIT_SCALE = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}


class MessageFactory:
    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:
            from rosbags.typesys import get_types_from_msg

            # ROS 1's store lacks tf2_msgs; its definition is one line.
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types

    def serialize(self, msg, msgtype: str) -> bytes:
        return bytes(self.store.serialize_ros1(msg, msgtype) if self.ros1 else self.store.serialize_cdr(msg, msgtype))

    def header(self, stamp_ns: int, frame_id: str):
        t = self.T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=t, frame_id=frame_id)
        return self.T["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)

    def pointcloud2(self, stamp_ns, points, times_s=None, time_field=("t", "f4", "s"), frame_id="lidar", nan_rows=0, absolute=False):
        """points (N, 4); times_s relative to the stamp, written as time_field (name, dtype, unit);
        nan_rows extra NaN points (a non-dense cloud), each with a time too."""
        n = len(points)
        names = ["x", "y", "z", "intensity"]
        formats = ["<f4"] * 4
        if times_s is not None:
            names.append(time_field[0])
            formats.append("<" + time_field[1])
        dtype = np.dtype({"names": names, "formats": formats})
        data = np.zeros(n + nan_rows, dtype)
        for k, name in enumerate(names[:4]):
            data[name][:n] = points[:, k]
        if nan_rows:
            data["x"][n:] = np.nan
            data["y"][n:] = np.nan
            data["z"][n:] = np.nan
        if times_s is not None:
            t = np.concatenate([times_s, np.zeros(nan_rows)]).astype(np.float64)
            if absolute:
                t = t + stamp_ns * 1e-9 if time_field[2] == "s" else t * UNIT_SCALE[time_field[2]] + stamp_ns
            else:
                t = t * UNIT_SCALE[time_field[2]]
            data[time_field[0]] = np.round(t) if time_field[1][0] in "iu" else t
        PF = self.T["sensor_msgs/msg/PointField"]
        fields = [PF(name=name, offset=dtype.fields[name][1], datatype=FIELD_CODES[dtype.fields[name][0].str[1:]], count=1) for name in names]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp_ns, frame_id), height=1, width=n + nan_rows, fields=fields, is_bigendian=False,
            point_step=dtype.itemsize, row_step=dtype.itemsize * (n + nan_rows), data=np.frombuffer(data.tobytes(), np.uint8), is_dense=nan_rows == 0,
        )

    def image(self, stamp_ns, rgb, frame_id="camera"):
        h, w = rgb.shape[:2]
        return self.T["sensor_msgs/msg/Image"](header=self.header(stamp_ns, frame_id), height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=np.ascontiguousarray(rgb).reshape(-1))

    def camera_info(self, stamp_ns, camera, frame_id="camera"):
        """A pinhole camera without distortion (CameraIntrinsics)."""
        K = np.array([camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0])
        P = np.array([camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
        matrices = dict(zip(("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p"), (np.zeros(5), K, np.eye(3).reshape(-1), P)))
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(stamp_ns, frame_id), height=int(camera.height), width=int(camera.width), distortion_model="plumb_bob",
            binning_x=0, binning_y=0, roi=roi, **matrices,
        )

    def imu(self, stamp_ns, gyro, accel, frame_id="imu"):
        V, Q = self.T["geometry_msgs/msg/Vector3"], self.T["geometry_msgs/msg/Quaternion"]
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns, frame_id), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=np.full(9, -1.0),
            angular_velocity=V(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])), linear_acceleration_covariance=np.zeros(9),
        )

    def _pose(self, T):
        q = geometry.rotation_to_quat_wxyz(T[:3, :3])
        P, Q = self.T["geometry_msgs/msg/Point"], self.T["geometry_msgs/msg/Quaternion"]
        return self.T["geometry_msgs/msg/Pose"](position=P(x=T[0, 3], y=T[1, 3], z=T[2, 3]), orientation=Q(x=q[1], y=q[2], z=q[3], w=q[0]))

    def pose_stamped(self, stamp_ns, T, frame_id="world"):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(stamp_ns, frame_id), pose=self._pose(T))

    def tf_static(self, stamp_ns, edges):
        """edges: [(parent, child, T_parent_child)]."""
        V, Q = self.T["geometry_msgs/msg/Vector3"], self.T["geometry_msgs/msg/Quaternion"]
        out = []
        for parent, child, T in edges:
            q = geometry.rotation_to_quat_wxyz(T[:3, :3])
            tf = self.T["geometry_msgs/msg/Transform"](translation=V(x=T[0, 3], y=T[1, 3], z=T[2, 3]), rotation=Q(x=q[1], y=q[2], z=q[3], w=q[0]))
            out.append(self.T["geometry_msgs/msg/TransformStamped"](header=self.header(stamp_ns, parent), child_frame_id=child, transform=tf))
        return self.T["tf2_msgs/msg/TFMessage"](transforms=out)


class BagWriter:
    """Connections by topic; `write(topic, msgtype, record_ns, msg)`."""

    def __init__(self, path: Path, ros1: bool = False, storage: str = "mcap"):
        from rosbags import rosbag1, rosbag2

        self.factory = MessageFactory(ros1)
        path = Path(path)
        if ros1:
            self._writer = rosbag1.Writer(path)
        else:
            plugin = rosbag2.StoragePlugin.MCAP if storage == "mcap" else rosbag2.StoragePlugin.SQLITE3
            self._writer = rosbag2.Writer(path, version=9, storage_plugin=plugin)
        self._connections = {}

    def __enter__(self):
        self._writer.open()
        return self

    def __exit__(self, *exc):
        self._writer.close()

    def write(self, topic: str, msgtype: str, record_ns: int, msg) -> None:
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.factory.store)
        self._writer.write(self._connections[topic], int(record_ns), self.factory.serialize(msg, msgtype))


def write_sequence_bag(seq: Sequence, path: Path, ros1: bool = False, storage: str = "mcap", progress=None) -> Path:
    """Every frame, the IMU stream, the ground truth and the extrinsics of `seq` as a bag."""
    path = Path(path)
    has_lidar = seq.has_lidar
    body = "lidar" if has_lidar else "camera"
    with BagWriter(path, ros1, storage) as w:
        f = w.factory
        t0 = int(seq.stamps_ns[0])
        edges = []
        if seq.calibration.T_body_imu is not None:
            edges.append((body, "imu", seq.calibration.T_body_imu))
        if has_lidar and seq.calibration.T_body_cam is not None:
            edges.append((body, "camera", seq.calibration.T_body_cam))
        if edges:
            w.write("/tf_static", "tf2_msgs/msg/TFMessage", t0, f.tf_static(t0, edges))
        if seq.calibration.camera is not None:
            w.write("/camera_info", "sensor_msgs/msg/CameraInfo", t0, f.camera_info(t0, seq.calibration.camera))
        if seq.imu is not None:
            for s, g, a in zip(seq.imu.stamps_ns, seq.imu.gyro_rad_s, seq.imu.accel_m_s2):
                w.write("/imu", "sensor_msgs/msg/Imu", int(s), f.imu(int(s), g, a))
        for frame in seq.frames:
            if frame.points is not None:
                w.write("/points", "sensor_msgs/msg/PointCloud2", frame.stamp_ns, f.pointcloud2(frame.stamp_ns, frame.points, frame.point_times_s))
            if frame.image is not None:
                w.write("/image", "sensor_msgs/msg/Image", frame.stamp_ns, f.image(frame.stamp_ns, frame.image, "camera"))
            if progress is not None:
                progress(1)
        if seq.ground_truth is not None and seq.ground_truth.stamps_ns is not None:
            for s, T in zip(seq.ground_truth.stamps_ns, seq.ground_truth.poses_T_world_body):
                w.write("/ground_truth", "geometry_msgs/msg/PoseStamped", int(s), f.pose_stamped(int(s), T))
    return path
