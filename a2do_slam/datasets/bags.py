"""ROS 1 bags, ROS 2 bag folders (sqlite3 or mcap storage) and plain ROS 2 MCAP files.

Topics are found by message type (one point cloud, one image, one IMU, optionally one
odometry/pose topic as ground truth) unless named; a preset names them for a known dataset.
Frames are the point clouds (the images when there is no LiDAR), stamped with the header stamp
(or the record time on request); images and IMU samples are matched to them by time. Extrinsics
come from a calibration YAML, else from /tf_static when it holds the frames.

Presets (neither dataset can be fetched here, so they follow the datasets' documentation):
- carla_loc: CARLA-Loc ROS 1 bags, `/velodyne` (x y z intensity, no per-point time), `/imu`,
  `/cam0_raw` (its `/cam1_raw` twin is the right camera, unused). A run comes as a `LIO_*` and a
  `VIO_*` bag: give either and its partner is opened too.
- snail_radar: Snail-Radar ROS 1 bag per sequence, `/hesai/pandar` (x y z intensity timestamp
  ring; a PandarXT-32, whose geometry the preset gives the LiDAR prior), `/x36d/imu_raw`,
  `/zed2i/zed_node/left_raw/image_raw_gray/compressed` (the format page's; else
  `/zed2i/zed_node/left/image_rect_color/compressed`).
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from a2do_slam import geometry
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets.imu_noise import KALIBR_NOISE_KEYS
from a2do_slam.datasets.registry import register_reader
from a2do_slam.datasets.ros_messages import (
    MessageError, decode_compressed_image, decode_image, decode_pointcloud2, pose_to_matrix, stamp_ns, transform_to_matrix,
)
from a2do_slam.datasets.spill import SpillFile
from a2do_slam.errors import DataError
from a2do_slam.trajectory import Trajectory
from a2do_slam.trajectory_io import read_trajectory
from a2do_slam.types import PANDAR_XT32, CameraIntrinsics, Calibration, Frame, ImuNoise, ImuSamples, LidarModel, Sequence

log = logging.getLogger(__name__)

CLOUD_TYPES = {"sensor_msgs/msg/PointCloud2"}
IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}
IMU_TYPES = {"sensor_msgs/msg/Imu"}
GT_TYPES = {"nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"}
INFO_TYPES = {"sensor_msgs/msg/CameraInfo"}
TF_TYPES = {"tf2_msgs/msg/TFMessage"}
# A preset's topic is one name or several, the first the bag has taken.
PRESETS = {
    "carla_loc": {"lidar_topic": "/velodyne", "imu_topic": "/imu", "image_topic": "/cam0_raw"},
    "snail_radar": {
        "lidar_topic": "/hesai/pandar", "imu_topic": "/x36d/imu_raw",
        # The left camera as the dataset's format page lists it (grey JPEG), then a colour name seen for it.
        "image_topic": ("/zed2i/zed_node/left_raw/image_raw_gray/compressed", "/zed2i/zed_node/left/image_rect_color/compressed"),
        "lidar": PANDAR_XT32,
    },
}
LIDAR_KEYS = ("beams", "fov_up_deg", "fov_down_deg", "horizontal_resolution", "max_range_m", "scan_rate_hz")
# With dataset.max_frames a bag is read until this much record time past the first frame not
# wanted: the last wanted frame's images and IMU samples, recorded a little late, come before it.
READ_PAST_FRAMES_NS = 2_000_000_000


def normalize_type(msgtype: str) -> str:
    """'sensor_msgs/PointCloud2' (ROS 1) -> 'sensor_msgs/msg/PointCloud2'."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


def _is_plain_mcap(path: Path) -> bool:
    return path.is_file() and path.suffix == ".mcap"


def _is_bag(path: Path) -> bool:
    return (path.is_file() and path.suffix == ".bag") or _is_plain_mcap(path) or (path.is_dir() and (path / "metadata.yaml").is_file())


class _Messages:
    """(topic, normalised type, record time ns, decoded message) from any supported container.
    Reading stops with a warning at a truncated or corrupt end; what came before is kept."""

    def __init__(self, paths: list[Path]):
        self.paths = paths

    def topics(self) -> dict[str, str]:
        out = {}
        for path in self.paths:
            if _is_plain_mcap(path):
                for topic, msgtype, _, _ in self._iter_mcap(path, None, decode=False):
                    out[topic] = msgtype
            elif self._ros1_unindexed(path):
                for topic, msgtype, _, _ in self._iter_ros1_scan(path, None, decode=False):
                    out[topic] = msgtype
            else:
                with self._any_reader(path) as reader:
                    for c in reader.connections:
                        out[c.topic] = normalize_type(c.msgtype)
        return out

    def _ros1_unindexed(self, path: Path, quiet: bool = False) -> bool:
        """A ROS 1 bag whose index cannot be read (cut off before it was closed)."""
        if not (path.is_file() and path.suffix == ".bag"):
            return False
        try:
            with self._any_reader(path):
                return False
        except Exception:
            if not quiet:
                log.warning("%s: the bag's index is missing or damaged; reading it sequentially", path)
            return True

    @staticmethod
    def _iter_ros1_scan(path: Path, topics, decode: bool = True):
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        from a2do_slam.datasets.rosbag1_scan import scan_ros1_bag

        store = get_typestore(Stores.ROS1_NOETIC)
        count = 0
        for topic, msgtype, msgdef, t, raw in scan_ros1_bag(path):
            if topics is not None and topic not in topics:
                continue
            name = normalize_type(msgtype)
            msg = None
            if decode:
                if name not in store.types:
                    store.register(get_types_from_msg(msgdef, name))
                msg = store.deserialize_ros1(raw, name)
            count += 1
            yield topic, name, int(t), msg
        log.warning("%s: read %d messages sequentially up to where the file is cut", path, count)

    @staticmethod
    def _any_reader(path: Path):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        except Exception as err:
            raise DataError(path, f"cannot open as a ROS bag: {err}") from None

    @staticmethod
    def _iter_mcap(path: Path, topics, decode: bool = True):
        """Records in file order (no index needed, so a truncated file reads up to its cut)."""
        from mcap.reader import NonSeekingReader
        from mcap_ros2.decoder import DecoderFactory

        count = 0
        with open(path, "rb") as f:
            reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
            try:
                if decode:
                    for schema, channel, message, ros_msg in reader.iter_decoded_messages(topics=topics, log_time_order=False):
                        yield channel.topic, normalize_type(schema.name), int(message.log_time), ros_msg
                        count += 1
                else:
                    for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
                        yield channel.topic, normalize_type(schema.name), int(message.log_time), None
                        count += 1
            except Exception as err:  # a truncated or corrupt end
                log.warning("%s: stopped after %d messages, the rest is unreadable (%s)", path, count, type(err).__name__)

    def read(self, topics: set[str], progress: Callable[[int, int | None], None] | None = None):
        """The messages of `topics`, every file in turn; progress(done, total) after each
        (total: the indexes' count, None where a file has none to give)."""
        total = self._count(topics)
        done = 0
        if progress is not None:
            progress(0, total)
        for message in self._read(topics):
            yield message
            done += 1
            if progress is not None:
                progress(done, total)

    def _count(self, topics: set[str]) -> int | None:
        total = 0
        for path in self.paths:
            if _is_plain_mcap(path) or self._ros1_unindexed(path, quiet=True):
                return None
            with self._any_reader(path) as reader:
                total += sum(c.msgcount for c in reader.connections if c.topic in topics)
        return total

    def _read(self, topics: set[str]):
        for path in self.paths:
            if _is_plain_mcap(path):
                yield from self._iter_mcap(path, list(topics))
                continue
            if self._ros1_unindexed(path):
                yield from self._iter_ros1_scan(path, topics)
                continue
            count = 0
            try:
                with self._any_reader(path) as reader:
                    conns = [c for c in reader.connections if c.topic in topics]
                    for conn, t, raw in reader.messages(connections=conns):
                        yield conn.topic, normalize_type(conn.msgtype), int(t), reader.deserialize(raw, conn.msgtype)
                        count += 1
            except DataError:
                raise
            except Exception as err:
                log.warning("%s: stopped after %d messages, the rest is unreadable (%s)", path, count, type(err).__name__)


def _pick(topics: dict[str, str], types: set[str], wanted: str | tuple[str, ...] | None, what: str, path: Path, required: bool) -> str | None:
    if isinstance(wanted, tuple):  # a preset's names for it: the first the bag has
        present = [t for t in wanted if t in topics]
        if not present:
            raise DataError(path, f"none of the preset's {what} topics ({', '.join(wanted)}) is in the bag; topics: {', '.join(sorted(topics))}")
        wanted = present[0]
    if wanted is not None:
        if wanted not in topics:
            raise DataError(path, f"no topic '{wanted}' for the {what}; topics: {', '.join(sorted(topics))}")
        if topics[wanted] not in types:
            raise DataError(path, f"topic '{wanted}' is {topics[wanted]}, not a {what} type ({', '.join(sorted(types))})")
        return wanted
    found = sorted(t for t, ty in topics.items() if ty in types)
    if len(found) > 1:
        raise DataError(path, f"{len(found)} candidate {what} topics ({', '.join(found)}): choose one with dataset.{what}_topic")
    if not found and required:
        raise DataError(path, f"no {what} topic; topics: {', '.join(f'{t} ({ty})' for t, ty in sorted(topics.items()))}")
    return found[0] if found else None


def _partner_bags(path: Path) -> list[Path]:
    """CARLA-Loc splits a run into LIO_* and VIO_* bags: open both."""
    name = path.name
    for a, b in (("LIO_", "VIO_"), ("VIO_", "LIO_")):
        if name.startswith(a) and (path.parent / name.replace(a, b, 1)).exists():
            return [path, path.parent / name.replace(a, b, 1)]
    return [path]


def _tf_tree(transforms: list[tuple[str, str, np.ndarray]]):
    """T_parent_child edges -> a function giving T_a_b between any two connected frames."""
    edges = defaultdict(list)
    for parent, child, T in transforms:
        edges[parent].append((child, T))
        edges[child].append((parent, geometry.inverse(T)))

    def lookup(a: str, b: str) -> np.ndarray | None:
        stack = [(a, np.eye(4))]
        seen = {a}
        while stack:
            frame, T_a_frame = stack.pop()
            if frame == b:
                return T_a_frame
            for nxt, T in edges[frame]:
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, T_a_frame @ T))
        return None

    return lookup


def read_calibration_yaml(path: Path) -> dict:
    """T_body_imu / T_body_cam (4x4 nested lists), camera {fx, fy, cx, cy, width, height},
    lidar {beams, fov_up_deg, fov_down_deg[, horizontal_resolution, max_range_m, scan_rate_hz]}
    and imu {gyroscope_noise_density, accelerometer_noise_density, gyroscope_random_walk,
    accelerometer_random_walk} (any of them; Kalibr's and EuRoC's names and units)."""
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise DataError(path, f"cannot read the calibration YAML ({type(err).__name__})") from None
    out = {}
    for key in ("T_body_imu", "T_body_cam"):
        if key in data:
            T = np.asarray(data[key], dtype=np.float64)
            if T.shape != (4, 4):
                raise DataError(path, f"'{key}' must be a 4x4 matrix, got shape {T.shape}")
            out[key] = T
    if "camera" in data:
        c = data["camera"]
        try:
            out["camera"] = CameraIntrinsics(float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]), int(c["width"]), int(c["height"]))
        except KeyError as err:
            raise DataError(path, f"camera needs fx, fy, cx, cy, width, height (missing {err})") from None
    if "lidar" in data:
        out["lidar"] = _lidar_model(path, data["lidar"])
    if "imu" in data:
        out["imu_noise"] = _imu_noise(path, data["imu"])
    return out


def _imu_noise(path: Path, entry) -> ImuNoise:
    """A calibration YAML's imu: block as ImuNoise (the defaults for what it leaves out)."""
    if not isinstance(entry, dict) or not entry:
        raise DataError(path, f"imu needs one or more of {', '.join(KALIBR_NOISE_KEYS)}")
    unknown = sorted(set(entry) - set(KALIBR_NOISE_KEYS))
    if unknown:
        raise DataError(path, f"imu: unknown keys {', '.join(unknown)} (known: {', '.join(KALIBR_NOISE_KEYS)})")
    try:
        values = {KALIBR_NOISE_KEYS[k]: float(v) for k, v in entry.items()}
    except (TypeError, ValueError):
        raise DataError(path, f"imu: every value must be a number, got {entry}") from None
    if not all(np.isfinite(v) and v > 0 for v in values.values()):
        raise DataError(path, f"imu: every noise density and random walk must be positive, got {entry}")
    return ImuNoise(**values)


def _lidar_model(path: Path, entry) -> LidarModel:
    """A calibration YAML's lidar: block as a LidarModel (KITTI's HDL-64E for what it leaves out)."""
    if not isinstance(entry, dict) or not {"beams", "fov_up_deg", "fov_down_deg"} <= set(entry):
        raise DataError(path, "lidar needs beams, fov_up_deg, fov_down_deg (and may give horizontal_resolution, max_range_m, scan_rate_hz)")
    unknown = sorted(set(entry) - set(LIDAR_KEYS))
    if unknown:
        raise DataError(path, f"lidar: unknown keys {', '.join(unknown)} (known: {', '.join(LIDAR_KEYS)})")
    try:
        values = {k: (int if k in ("beams", "horizontal_resolution") else float)(v) for k, v in entry.items()}
    except (TypeError, ValueError):
        raise DataError(path, f"lidar: every value must be a number, got {entry}") from None
    lidar = LidarModel(**values)
    if lidar.beams < 2 or lidar.fov_up_deg <= lidar.fov_down_deg or lidar.horizontal_resolution < 1 or lidar.max_range_m <= 0 or lidar.scan_rate_hz <= 0:
        raise DataError(path, f"lidar: needs at least 2 beams, fov_up_deg above fov_down_deg and positive resolution, range and rate, got {entry}")
    return lidar


class _Undecodable:
    """Messages of a topic that do not decode (a truncated cloud, a corrupt JPEG): each is left
    out of the sequence, and said once per topic; a topic none of whose messages decodes is an
    error, as it is the format, not one message, that is wrong."""

    def __init__(self, path: Path):
        self.path = path
        self.by_topic: dict[str, list] = {}  # topic -> [count, (index among the decoded, reason) of the first]

    def add(self, topic: str, decoded_before: int, err: MessageError) -> None:
        self.by_topic.setdefault(topic, [0, (decoded_before, err)])[0] += 1

    def report(self, decoded_by_topic: dict) -> None:
        for topic, (count, (first, err)) in self.by_topic.items():
            decoded = decoded_by_topic.get(topic, 0)
            if decoded == 0:
                raise DataError(self.path, f"{topic}: no message decodes ({count} tried; the first: {err})", frame=first)
            log.warning(
                "%s %s: %d of %d messages do not decode and are left out (the first, after %d that decoded: %s)",
                self.path, topic, count, count + decoded, first, err,
            )


class BagSequence(Sequence):
    def __init__(self, path: Path, config: DatasetConfig, progress: Callable[[int, int | None], None] | None = None):
        """progress(done, total): the messages of the topics taken read so far (registry.open_sequence)."""
        path = Path(path)
        if not _is_bag(path):
            raise DataError(path, "not a ROS 1 .bag, a ROS 2 bag folder (metadata.yaml) or an .mcap file")
        preset = PRESETS.get(config.bag_preset, {})
        paths = _partner_bags(path) if config.bag_preset == "carla_loc" else [path]
        messages = _Messages(paths)
        topics = messages.topics()
        lidar_topic = _pick(topics, CLOUD_TYPES, config.lidar_topic or preset.get("lidar_topic"), "lidar", path, required=False)
        image_topic = _pick(topics, IMAGE_TYPES, config.image_topic or preset.get("image_topic"), "image", path, required=False)
        if lidar_topic is None and image_topic is None:
            raise DataError(path, f"no point cloud topic and no image topic; topics: {', '.join(f'{t} ({ty})' for t, ty in sorted(topics.items()))}")
        imu_topic = _pick(topics, IMU_TYPES, config.imu_topic or preset.get("imu_topic"), "imu", path, required=False)
        gt_topic = _pick(topics, GT_TYPES, config.gt_topic, "gt", path, required=False)
        info_topics = [t for t, ty in topics.items() if ty in INFO_TYPES]
        tf_topics = [t for t, ty in topics.items() if ty in TF_TYPES and t == "/tf_static"]
        wanted = {t for t in (lidar_topic, image_topic, imu_topic, gt_topic) if t} | set(info_topics) | set(tf_topics)
        # Clouds and images are stored as they are decoded, past dataset.bag_frames_memory_mb in a
        # temporary file (a long bag's would not fit in memory); clouds and images hold (stamp, key, ...).
        # Compressed images are stored as they came (a JPEG is far smaller than its pixels) and
        # decoded when their frame is read; the first is decoded here, for the image's size.
        self._spill = SpillFile(config.bag_frames_memory_mb * 2**20)
        self._image_topic = image_topic
        self._images_compressed = image_topic is not None and topics[image_topic].endswith("CompressedImage")
        clouds, images, imu_rows, gt_rows, transforms = [], [], [], [], []
        frame_ids, camera_info, image_shape = {}, None, None
        undecodable = _Undecodable(path)
        frames_wanted, read_until_ns = config.frames_to_open, None
        for topic, msgtype, record_ns, msg in messages.read(wanted, progress):
            if read_until_ns is not None and record_ns > read_until_ns:
                log.info("%s: read up to %.1f s of record time past the first %d frames (dataset.max_frames)", path, READ_PAST_FRAMES_NS * 1e-9, frames_wanted)
                break
            if frames_wanted is not None and read_until_ns is None and len(clouds if lidar_topic else images) > frames_wanted:
                read_until_ns = record_ns + READ_PAST_FRAMES_NS  # a frame past the wanted ones is in
            header_ns = stamp_ns(msg.header) if hasattr(msg, "header") else record_ns
            t_ns = record_ns if config.use_record_time else header_ns
            if topic == lidar_topic:
                try:
                    points, times, dropped = decode_pointcloud2(msg, config.point_time_unit)
                except MessageError as err:
                    undecodable.add(topic, len(clouds), err)
                    continue
                if dropped:
                    log.warning("%s %s (frame %d): dropped %d non-finite points", path, topic, len(clouds), dropped)
                clouds.append((t_ns, self._spill.add(points), None if times is None else self._spill.add(times), dropped))
                frame_ids["lidar"] = msg.header.frame_id
            elif topic == image_topic:
                try:
                    if self._images_compressed:
                        if image_shape is None:  # the first that decodes
                            image_shape = decode_image(msg, msgtype).shape
                        stored = np.frombuffer(bytes(msg.data), np.uint8)
                    else:
                        stored = decode_image(msg, msgtype)
                        image_shape = image_shape or stored.shape
                except MessageError as err:
                    undecodable.add(topic, len(images), err)
                    continue
                images.append((t_ns, self._spill.add(stored)))
                frame_ids["camera"] = msg.header.frame_id
            elif topic == imu_topic:
                w, a = msg.angular_velocity, msg.linear_acceleration
                imu_rows.append((t_ns, w.x, w.y, w.z, a.x, a.y, a.z))
                frame_ids["imu"] = msg.header.frame_id
            elif topic == gt_topic:
                pose = msg.pose.pose if msgtype.endswith("Odometry") else msg.pose
                gt_rows.append((t_ns, pose_to_matrix(pose)))
            elif topic in info_topics and camera_info is None:
                K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64).reshape(3, 3)
                camera_info = CameraIntrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(msg.width), int(msg.height))
            elif topic in tf_topics:
                for tf in msg.transforms:
                    transforms.append((tf.header.frame_id, tf.child_frame_id, transform_to_matrix(tf.transform)))
        undecodable.report({lidar_topic: len(clouds), image_topic: len(images)})
        reference = clouds if lidar_topic else images
        if not reference:
            raise DataError(path, f"topic {lidar_topic or image_topic} has no readable message")
        order = np.argsort([r[0] for r in reference], kind="stable")
        reference = [reference[i] for i in order]
        stamps = np.array([r[0] for r in reference], dtype=np.int64)
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if not keep.all():
            log.warning("%s: %d frames with a stamp not after the previous one skipped", path, int((~keep).sum()))
        reference = [r for r, k in zip(reference, keep) if k][:frames_wanted]
        stamps = stamps[keep][:frames_wanted]
        self._clouds = reference if lidar_topic else None
        self._images_by_frame = self._match_images(images, stamps) if lidar_topic else [img for _, img in reference]
        imu = None
        if imu_rows:
            rows = np.array(sorted(imu_rows, key=lambda r: r[0]))
            s = rows[:, 0].astype(np.int64)
            ok = np.concatenate([[True], np.diff(s) > 0]) & np.all(np.isfinite(rows[:, 1:]), axis=1)
            if not ok.all():
                log.warning("%s: %d IMU samples skipped (non-finite or out of order)", path, int((~ok).sum()))
            imu = ImuSamples(s[ok], rows[ok, 1:4], rows[ok, 4:7])
        gt = None
        if config.gt_file is not None:
            gt = self._ground_truth_file(Path(config.gt_file), gt_topic)
        elif gt_rows:
            gt_rows.sort(key=lambda r: r[0])
            gt = Trajectory(np.array([T for _, T in gt_rows]), np.array([t for t, _ in gt_rows], dtype=np.int64))
        calibration = self._calibration(path, config, lidar_topic is not None, image_shape, frame_ids, transforms, camera_info, imu is not None)
        self.source_path = path
        super().__init__(path.stem, calibration, stamps, imu, gt)

    @staticmethod
    def _ground_truth_file(gt_file: Path, gt_topic: str | None) -> Trajectory:
        """`dataset.gt_file`: the body's poses with stamps (TUM), taken instead of a topic's."""
        if not gt_file.is_file():
            raise DataError(gt_file, "ground-truth file not found")
        traj = read_trajectory(gt_file)
        if traj.stamps_ns is None:
            raise DataError(gt_file, "a bag's ground truth is matched by time: it needs stamps (TUM: t x y z qx qy qz qw)")
        if gt_topic:
            log.info("%s: ground truth from the file, not the bag's %s", gt_file, gt_topic)
        return traj

    @staticmethod
    def _match_images(images: list, stamps: np.ndarray) -> list:
        """Of the (stamp, image) pairs `images`, the image nearest each frame, within half a frame period (else None)."""
        if not images:
            return [None] * len(stamps)
        images = sorted(images, key=lambda r: r[0])
        t = np.array([r[0] for r in images], dtype=np.int64)
        tol = 0.5 * float(np.median(np.diff(stamps))) if len(stamps) > 1 else 5e7
        out = []
        for s in stamps:
            k = int(np.clip(np.searchsorted(t, s), 1, len(t) - 1)) if len(t) > 1 else 0
            best = k if len(t) == 1 or abs(t[k] - s) < abs(t[k - 1] - s) else k - 1
            out.append(images[best][1] if abs(t[best] - s) <= tol else None)
        return out

    @staticmethod
    def _calibration(path, config, has_lidar, image_shape, frame_ids, transforms, camera_info, has_imu) -> Calibration:
        """image_shape: the first image's (None without images)."""
        cal = read_calibration_yaml(Path(config.calib_file)) if config.calib_file else {}
        lookup = _tf_tree(transforms)
        body = frame_ids.get("lidar") if has_lidar else frame_ids.get("camera")
        T_body_imu, T_body_cam = cal.get("T_body_imu"), cal.get("T_body_cam")
        if T_body_imu is None and has_imu and body and frame_ids.get("imu"):
            T_body_imu = np.eye(4) if frame_ids["imu"] == body else lookup(body, frame_ids["imu"])
        if T_body_cam is None and image_shape and body and frame_ids.get("camera"):
            T_body_cam = np.eye(4) if frame_ids["camera"] == body else lookup(body, frame_ids["camera"])
        if has_imu and T_body_imu is None:
            log.warning("%s: no IMU extrinsic in a calibration YAML or /tf_static; the IMU is taken as the body frame", path)
            T_body_imu = np.eye(4)
        camera = cal.get("camera") or camera_info
        if camera is None and image_shape:
            h, w = image_shape[:2]
            camera = None
            log.info("%s: no camera intrinsics (calibration YAML or CameraInfo); image size %dx%d", path, w, h)
        lidar = (cal.get("lidar") or PRESETS.get(config.bag_preset, {}).get("lidar") or LidarModel()) if has_lidar else None
        return Calibration(T_body_imu=T_body_imu, T_body_cam=T_body_cam, camera=camera, lidar=lidar, imu_noise=cal.get("imu_noise") or ImuNoise())

    @property
    def has_camera(self) -> bool:
        return any(img is not None for img in self._images_by_frame)

    def _load_frame(self, i: int) -> Frame:
        frame = Frame(index=i, stamp_ns=int(self.stamps_ns[i]))
        if self._clouds is not None:
            _, points, times, dropped = self._clouds[i]
            frame.points, frame.point_times_s, frame.dropped_points = self._spill[points], None if times is None else self._spill[times], dropped
        image = self._images_by_frame[i]
        if image is not None:
            frame.image = self._spill[image]
            if self._images_compressed:
                try:
                    frame.image = decode_compressed_image(frame.image)
                except MessageError as err:
                    if frame.points is None:
                        raise DataError(self.source_path, f"{self._image_topic}: {err}", frame=i) from None  # nothing of the frame is left to run
                    log.warning("%s %s (frame %d): %s; the frame runs without the camera", self.source_path, self._image_topic, i, err)
                    frame.image = None
        return frame


@register_reader("bag", _is_bag, "ROS 1 .bag, ROS 2 bag folder or .mcap file")
def open_bag(path: Path, config: DatasetConfig, progress=None) -> Sequence:
    return BagSequence(path, config, progress)
