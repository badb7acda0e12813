"""The per-frame SLAM step: one frame in, the fused pose and everything said about it out.

read frame -> learned odometry beside KISS-ICP (in its worker process, kiss_icp.worker_process)
-> cross-check + smoother update -> loop closure -> map -> record. Given the next frame, a source
in a worker process starts on it right after this frame's odometry.
The runner (`a2do_slam.pipeline`) iterates a dataset around it; this module knows nothing of
files or progress bars.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from a2do_slam import geometry
from a2do_slam.config import Config
from a2do_slam.deskew import motion_compensate
from a2do_slam.recording import NullRecorder
from a2do_slam.source_worker import InProcess, SourceWorker
from a2do_slam.types import Calibration, Frame, Motion

log = logging.getLogger(__name__)

MODE_SOURCES = {
    "imu": (),
    "learned": ("learned",),
    "icp": ("icp",),
    "imu_learned": ("learned",),
    "imu_learned_icp": ("learned", "icp"),
}
MODE_USES_IMU = {"imu": True, "learned": False, "icp": False, "imu_learned": True, "imu_learned_icp": True}
STAGES = ("read", "learned", "icp", "odometry", "smoother", "loops", "map", "record")
# A frame's time: its stages one after the other (the odometry's wall time holds its sources',
# which can run side by side).
FRAME_STAGES = ("read", "odometry", "smoother", "loops", "map", "record")


@dataclass
class StepResult:
    index: int
    stamp_ns: int
    T_world_body: np.ndarray  # the fused (filtered) estimate at this frame
    poses: dict[str, np.ndarray]  # T_world_body per source: "fused" and each dead-reckoned source
    motions: dict[str, Motion]
    crosscheck: dict
    timing_s: dict[str, float] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
    loops: list[dict] = field(default_factory=list)


class _DeadReckoning:
    """A source's own trajectory: its motions composed from the shared start pose. A frame the
    source missed repeats its last motion (constant velocity) and is counted."""

    def __init__(self):
        self.T_world_body: np.ndarray | None = None
        self._last_motion = np.eye(4)
        self.missed = 0

    def update(self, motion: Motion | None, T_start: np.ndarray) -> np.ndarray:
        if self.T_world_body is None:
            self.T_world_body = T_start.copy()
            return self.T_world_body
        if motion is None:
            self.missed += 1
        else:
            self._last_motion = motion.T_prev_curr
        self.T_world_body = self.T_world_body @ self._last_motion
        return self.T_world_body


class SlamSystem:
    """Odometry sources (objects with `name`, `step(frame) -> Motion | None`, `last_stamp_ns`),
    the smoother, the keyframe map and a recorder; `step(frame)` runs one frame through them."""

    def __init__(
        self, calibration: Calibration, config: Config, sources: list, smoother, keyframe_map, recorder=None,
        T_world_gt: np.ndarray | None = None, loop_detector=None,
    ):
        self.calibration = calibration
        self.config = config
        self.sources = sources
        self._steppers = [s if isinstance(s, SourceWorker) else InProcess(s) for s in sources]
        self.smoother = smoother
        self.keyframe_map = keyframe_map
        self.recorder = recorder or NullRecorder()
        self.dead_reckoning = {s.name: _DeadReckoning() for s in sources}
        self.stamps_ns: list[int] = []
        self.frame_indices: list[int] = []
        self.T_world_gt = T_world_gt  # maps ground truth into the estimate's world (first poses aligned)
        self.motions_dropped = 0
        # Per odometry source: the steps it gave a motion on, and how the cross-check took them.
        self.crosscheck_tally: dict[str, dict[str, int]] = {}
        self.loop_detector = loop_detector
        self.loops_accepted = 0
        self._poses: list[np.ndarray] = []  # latest estimate per keyframe, for the loop search

    def step(
        self, frame: Frame, read_s: float = 0.0, T_world_body_gt: np.ndarray | None = None, next_frame: Frame | None = None,
    ) -> StepResult:
        """One frame through the system; `next_frame`, where given, is the frame the next step
        takes, sent to the sources in a worker process as soon as this frame's odometry is in."""
        timing = {"read": read_s}
        motions: dict[str, Motion] = {}
        previous_stamp = self.stamps_ns[-1] if self.stamps_ns else None
        t_odometry = time.perf_counter()
        # Every source takes the frame (one in a worker process starts on it at once, or had it from
        # the step before), then each in step order, learned odometry then KISS-ICP, gives the
        # motion since the frame it saw last.
        for source in self._steppers:
            if source.pending_index != frame.index:
                source.submit(frame)
        for source in self._steppers:
            source_last = source.last_stamp_ns
            motion = source.collect()
            timing[source.name] = source.compute_s
            if motion is not None and source_last != previous_stamp:
                log.warning("frame %d: %s motion spans from %s, not the previous keyframe; not used", frame.index, source.name, source_last)
                self.motions_dropped += 1
                motion = None
            if motion is not None:
                motions[source.name] = motion
        timing["odometry"] = time.perf_counter() - t_odometry
        # A source in a worker process starts on the next frame beside this one's remaining stages.
        if next_frame is not None:
            for source in self._steppers:
                source.submit_ahead(next_frame)
        # Cross-check and smoother update (IMU preintegration, iSAM2 with only the new factors).
        t0 = time.perf_counter()
        self.smoother.add_imu(frame.imu)
        result = self.smoother.add_keyframe(int(frame.stamp_ns), list(motions.values()))
        timing["smoother"] = time.perf_counter() - t0
        k = len(self.stamps_ns)
        self.stamps_ns.append(int(frame.stamp_ns))
        self.frame_indices.append(int(frame.index))
        T_fused = result.state.T_world_body
        self._poses.append(T_fused)
        # Loop closure: place recognition, ICP verification, the loop factor.
        t0 = time.perf_counter()
        sweep = self._sweep_motion(frame)
        describes = self.loop_detector is not None and self.loop_detector.describes_next()
        points = self._compensated_points(frame, sweep) if describes else None
        loops = self._close_loops(k, frame, points)
        if any(c.accepted for c in loops):
            T_fused = self.smoother.state.T_world_body
        timing["loops"] = time.perf_counter() - t0
        poses = {"fused": T_fused}
        for source in self.sources:
            poses[source.name] = self.dead_reckoning[source.name].update(motions.get(source.name), T_fused)
        if T_world_body_gt is not None and self.T_world_gt is None:
            self.T_world_gt = T_fused @ geometry.inverse(T_world_body_gt)
        # Keep the keyframe's scan for the map.
        t0 = time.perf_counter()
        if self.config.run.write_map and frame.points is not None and len(frame.points):
            self._add_to_map(k, frame, sweep, points)
        timing["map"] = time.perf_counter() - t0
        # Record poses, sensors and the diagnostics of this frame.
        t0 = time.perf_counter()
        crosscheck = result.decision.as_dict()
        self._tally(result.decision, motions)
        diagnostics = {"/backend/crosscheck": crosscheck, "/backend/timing": {"update_s": result.update_s, **timing}}
        if "learned" in motions and motions["learned"].diagnostics:
            diagnostics["/frontend/keep"] = motions["learned"].diagnostics
        for event in result.events:
            self.recorder.json("/backend/events", int(frame.stamp_ns), event)
        for candidate in loops:
            self.recorder.json("/backend/loops", int(frame.stamp_ns), candidate.as_dict())
        gt = None if T_world_body_gt is None or self.T_world_gt is None else self.T_world_gt @ T_world_body_gt
        self.recorder.frame(int(frame.stamp_ns), poses=poses, T_world_body_gt=gt, points=frame.points, image=frame.image, diagnostics=diagnostics)
        timing["record"] = time.perf_counter() - t0
        return StepResult(frame.index, int(frame.stamp_ns), T_fused, poses, motions, crosscheck, timing, result.events, [c.as_dict() for c in loops])

    def _tally(self, decision, motions: dict[str, Motion]) -> None:
        """Count each source's motion as the cross-check took it: as given, down-weighted, or dropped."""
        for name in motions:
            t = self.crosscheck_tally.setdefault(name, {"motions": 0, "as_given": 0, "downweighted": 0, "dropped": 0})
            t["motions"] += 1
            if name in decision.dropped:
                t["dropped"] += 1
            elif name in decision.downweighted:
                t["downweighted"] += 1
            else:
                t["as_given"] += 1

    def _sweep_motion(self, frame: Frame) -> tuple[np.ndarray, float] | None:
        """The fused motion over the frame interval and its length (s), by which the frame's sweep
        is deskewed; None where the frame has no per-point times or no keyframe came before."""
        times = frame.point_times_s
        if frame.points is None or times is None or len(times) != len(frame.points) or len(self._poses) < 2:
            return None
        T_prev_curr = geometry.relative(self._poses[-2], self._poses[-1])
        return T_prev_curr, (self.stamps_ns[-1] - self.stamps_ns[-2]) * 1e-9

    def _compensated_points(self, frame: Frame, sweep: tuple[np.ndarray, float] | None) -> np.ndarray | None:
        """The scan at the frame's stamp, each point moved back by the fused motion over its
        time in the sweep (where `sweep` gives that motion), for the loop search."""
        if frame.points is None or len(frame.points) == 0:
            return None
        xyz = frame.points[:, :3]
        return xyz if sweep is None else motion_compensate(xyz, frame.point_times_s, *sweep)

    def _add_to_map(self, k: int, frame: Frame, sweep: tuple[np.ndarray, float] | None, points_xyz: np.ndarray | None) -> None:
        """The keyframe's scan, its voxels' centroids deskewed; with run.map_colors only the points
        the camera sees, coloured (the whole scan deskewed first, or `points_xyz` where the loop
        search had it so)."""
        cal = self.calibration
        if not self.config.run.map_colors:
            deskew = None if sweep is None else (lambda xyz, times_s: motion_compensate(xyz, times_s, *sweep))
            self.keyframe_map.add(k, frame.points[:, :3], point_times_s=frame.point_times_s, deskew=deskew)
        elif frame.image is not None and cal.camera is not None and cal.T_body_cam is not None:
            from backend.mapping import camera_colors

            points_xyz = points_xyz if points_xyz is not None else self._compensated_points(frame, sweep)
            seen, rgb = camera_colors(points_xyz, frame.image, cal.T_body_cam, cal.camera.K)
            self.keyframe_map.add(k, points_xyz[seen], rgb)

    def close(self) -> None:
        """End the sources' worker processes; release the scan stores (their files, when on disk,
        are working files: removed)."""
        for source in self._steppers:
            source.close()
        self.keyframe_map.store.close(delete=True)
        if self.loop_detector is not None:
            self.loop_detector.store.close(delete=True)

    def _close_loops(self, k: int, frame: Frame, points_xyz: np.ndarray | None) -> list:
        if self.loop_detector is None:
            return []
        candidates = self.loop_detector.add_keyframe(k, int(frame.stamp_ns), points_xyz, self._poses)
        for c in candidates:
            if c.accepted and self.smoother.add_loop(c.match, c.query, np.array(c.T_match_query), self.loop_detector.covariance(), *self.loop_detector.robust):
                self.loops_accepted += 1
                # The loop bends the trajectory: refresh the estimates the next search uses.
                self._poses = list(self.smoother.trajectory().poses_T_world_body)
            elif c.accepted:
                c.accepted, c.reason = False, "the smoother rejected the loop factor"
        return candidates
