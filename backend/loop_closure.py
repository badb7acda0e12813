"""Loop closure: Scan Context place recognition, ICP verification, a loop constraint.

Every `keyframe_every`-th keyframe gets a Scan Context descriptor (Kim and Kim 2018: the
maximum height per ring x sector bin of the scan around the sensor) and a ring key (the
rotation-invariant mean per ring). A new keyframe looks for candidates among keyframes at least
`min_separation_s` older, within `search_radius_m` of its estimated position (drift keeps a
true revisit near its estimate), nearest in ring key; the best column-shifted descriptor
distance below `sc_threshold` goes to point-to-point ICP from the descriptor's yaw. A loop is
verified when ICP's inlier ratio and RMSE pass and the correction it implies is no larger than
the drift the odometry can have built up since, and accepted once another verified loop close in
time closes a consistent cycle with it (the pairwise consistency of Mangelson et al. 2018, PCM): a
look-alike street, or ICP sliding along one, gives loops that disagree with each other. Every
candidate, accepted or not, is kept with its reason in `candidates`.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from a2do_slam import geometry
from a2do_slam.config import LoopClosureConfig
from backend.mapping import voxel_downsample
from backend.scan_store import ScanStore

log = logging.getLogger(__name__)


@dataclass
class LoopCandidate:
    query: int  # the new keyframe
    match: int  # the older keyframe
    stamp_ns: int
    sc_distance: float
    yaw_rad: float = 0.0
    inlier_ratio: float = 0.0
    rmse_m: float = float("inf")
    correction_m: float = float("inf")
    accepted: bool = False
    reason: str = ""
    T_match_query: list | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def scan_context(points_xyz: np.ndarray, rings: int, sectors: int, max_range_m: float, z_offset_m: float) -> np.ndarray:
    """(rings, sectors) maximum height above the lowest bin level, 0 where empty."""
    r = np.hypot(points_xyz[:, 0], points_xyz[:, 1])
    keep = (r < max_range_m) & (r > 1.0)
    r, p = r[keep], points_xyz[keep]
    ring = np.minimum((r / max_range_m * rings).astype(int), rings - 1)
    theta = np.arctan2(p[:, 1], p[:, 0]) + np.pi
    sector = np.minimum((theta / (2 * np.pi) * sectors).astype(int), sectors - 1)
    desc = np.zeros(rings * sectors)
    np.maximum.at(desc, ring * sectors + sector, np.maximum(p[:, 2] + z_offset_m, 0.0))
    return desc.reshape(rings, sectors)


def sc_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Minimum over column shifts of the mean cosine distance between non-empty columns, and the
    shift of b that attains it."""
    best, best_shift = 1.0, 0
    na = np.linalg.norm(a, axis=0)
    for shift in range(a.shape[1]):
        bs = np.roll(b, shift, axis=1)
        nb = np.linalg.norm(bs, axis=0)
        valid = (na > 0) & (nb > 0)
        if valid.sum() < 0.2 * a.shape[1]:
            continue
        cos = np.sum(a[:, valid] * bs[:, valid], axis=0) / (na[valid] * nb[valid])
        d = float(np.mean(1.0 - cos))
        if d < best:
            best, best_shift = d, shift
    return best, best_shift


def icp_point_to_point(source: np.ndarray, target: np.ndarray, T_init: np.ndarray, schedule_m=(3.0, 1.5, 0.75), iterations: int = 10) -> tuple[np.ndarray, float, float]:
    """T_target_source by point-to-point ICP (Kabsch per iteration) with a shrinking correspondence
    distance; returns the pose, the inlier ratio and the inlier RMSE at the last distance."""
    tree = cKDTree(target)
    T = T_init.copy()
    for max_d in schedule_m:
        for _ in range(iterations):
            moved = geometry.transform_points(T, source)
            d, idx = tree.query(moved, distance_upper_bound=max_d)
            ok = np.isfinite(d)
            if ok.sum() < 10:
                return T, 0.0, float("inf")
            p, q = moved[ok], target[idx[ok]]
            mp, mq = p.mean(0), q.mean(0)
            U, _, Vt = np.linalg.svd((p - mp).T @ (q - mq))
            S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
            R = Vt.T @ S @ U.T
            delta = geometry.make_pose(R, mq - R @ mp)
            T = delta @ T
            if np.linalg.norm(delta[:3, 3]) < 1e-3 and geometry.rotation_angle_rad(delta[:3, :3]) < 1e-4:
                break
    d, _ = tree.query(geometry.transform_points(T, source), distance_upper_bound=schedule_m[-1])
    ok = np.isfinite(d)
    ratio = float(ok.mean())
    rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("inf")
    return T, ratio, rmse


class LoopDetector:
    """Descriptors and ring keys stay in memory (float32, 5 kB a described keyframe); the clouds
    for ICP go to a ScanStore (on disk for long drives)."""

    def __init__(self, config: LoopClosureConfig | None = None, store: ScanStore | None = None):
        self.config = config or LoopClosureConfig()
        self.store = store if store is not None else ScanStore()
        self._keys: list[int] = []
        self._stamps: list[int] = []
        self._descriptors: list[np.ndarray] = []
        self._ring_keys: list[np.ndarray] = []
        self._distance: list[float] = []  # path length travelled at each described keyframe
        self.candidates: list[LoopCandidate] = []
        self._last_position: np.ndarray | None = None
        self._travelled = 0.0
        self._last_loop_k = -10**9
        self._seen = 0
        self._verified: list[LoopCandidate] = []  # recent loops that passed ICP, for the cycle check

    def describes_next(self) -> bool:
        """Whether the next add_keyframe describes its keyframe (every keyframe_every-th) and so
        reads its scan; the others need none."""
        return self._seen % self.config.keyframe_every == 0

    def add_keyframe(self, k: int, stamp_ns: int, points_xyz_body: np.ndarray | None, poses_T_world_body: dict[int, np.ndarray] | np.ndarray) -> list[LoopCandidate]:
        """Describe keyframe k (when due) and look for a loop to an older one. `poses_T_world_body`
        gives the current estimates by keyframe index. Returns this keyframe's candidates."""
        c = self.config
        T_k = poses_T_world_body[k]
        if self._last_position is not None:
            self._travelled += float(np.linalg.norm(T_k[:3, 3] - self._last_position))
        self._last_position = T_k[:3, 3].copy()
        self._seen += 1
        if points_xyz_body is None or len(points_xyz_body) < 100 or (self._seen - 1) % c.keyframe_every:
            return []
        xyz = np.asarray(points_xyz_body[:, :3], dtype=np.float64)
        desc = scan_context(xyz, c.rings, c.sectors, c.max_range_m, c.sensor_height_m)
        cloud, _ = voxel_downsample(xyz[np.linalg.norm(xyz, axis=1) < c.max_range_m], c.icp_voxel_m)
        found = self._search(k, stamp_ns, desc, cloud, poses_T_world_body)
        self._keys.append(k)
        self._stamps.append(int(stamp_ns))
        self._descriptors.append(desc.astype(np.float32))
        self._ring_keys.append(desc.mean(axis=1).astype(np.float32))
        self.store.put(k, cloud)
        self._distance.append(self._travelled)
        return found

    def _search(self, k, stamp_ns, desc, cloud, poses) -> list[LoopCandidate]:
        c = self.config
        if not self._keys or k - self._last_loop_k < c.min_keyframes_between_loops:
            return []
        old = [i for i, s in enumerate(self._stamps) if (stamp_ns - s) * 1e-9 >= c.min_separation_s]
        p_k = poses[k][:3, 3]
        near = [i for i in old if np.linalg.norm(poses[self._keys[i]][:3, 3] - p_k) <= c.search_radius_m]
        if not near:
            return []
        ring_key = desc.mean(axis=1)
        near.sort(key=lambda i: float(np.linalg.norm(self._ring_keys[i] - ring_key)))
        scored = [(i, *sc_distance(desc, self._descriptors[i])) for i in near[: c.ring_key_candidates]]
        i, dist, shift = min(scored, key=lambda x: x[1])
        cand = LoopCandidate(k, self._keys[i], int(stamp_ns), dist)
        self.candidates.append(cand)
        if dist > c.sc_threshold:
            cand.reason = f"scan context distance {dist:.3f} > {c.sc_threshold}"
            return [cand]
        # Column shift s of the old descriptor matches the new one: the new scan is rotated by
        # -s sectors relative to the old, so the old-from-new yaw is -s * 2 pi / sectors.
        cand.yaw_rad = float(-shift * 2 * np.pi / c.sectors)
        T_init = geometry.make_pose(geometry.so3_exp([0.0, 0.0, cand.yaw_rad]), np.zeros(3))
        T_match_query, ratio, rmse = icp_point_to_point(cloud, self.store.get(self._keys[i]).astype(np.float64), T_init)
        cand.inlier_ratio, cand.rmse_m = ratio, rmse
        T_est = geometry.relative(poses[self._keys[i]], poses[k])
        cand.correction_m = float(np.linalg.norm(T_est[:3, 3] - T_match_query[:3, 3]))
        allowed = c.min_correction_allowance_m + c.drift_fraction * (self._travelled - self._distance[i])
        if ratio < c.min_inlier_ratio:
            cand.reason = f"ICP inlier ratio {ratio:.2f} < {c.min_inlier_ratio}"
        elif rmse > c.max_rmse_m:
            cand.reason = f"ICP RMSE {rmse:.3f} m > {c.max_rmse_m}"
        elif cand.correction_m > allowed:
            cand.reason = f"correction {cand.correction_m:.1f} m exceeds the possible drift {allowed:.1f} m"
        else:
            cand.T_match_query = T_match_query.tolist()
            return self.confirm(cand, poses)
        log.info("loop candidate %d -> %d: %s", k, cand.match, cand.reason)
        return [cand]

    def confirm(self, cand: LoopCandidate, poses) -> list[LoopCandidate]:
        """Accept a verified loop once `min_consistent_loops` recent verified loops (itself
        included) agree pairwise with it; else it waits. Returns the candidates decided now."""
        c = self.config
        self._verified = [v for v in self._verified if cand.query - v.query <= c.consistency_window_keyframes]
        partners = [v for v in self._verified if self.cycle_consistent(v, cand, poses)]
        self._verified.append(cand)
        if len(partners) + 1 < c.min_consistent_loops:
            cand.reason = "verified; waiting for a consistent second loop"
            log.info("loop candidate %d -> %d: %s", cand.query, cand.match, cand.reason)
            return [cand]
        decided = [cand]
        for v in [*partners, cand]:
            if not v.accepted:
                v.accepted = True
                v.reason = "accepted" if v is cand and c.min_consistent_loops <= 1 else f"accepted: {len(partners) + 1} loops agree"
                if v is not cand:
                    decided.insert(0, v)
                log.info("loop candidate %d -> %d: %s", v.query, v.match, v.reason)
        self._last_loop_k = cand.query
        return decided

    def cycle_consistent(self, a: LoopCandidate, b: LoopCandidate, poses) -> bool:
        """Whether loops a and b and the odometry between their ends close as a cycle:
        T_ma_qa T_qa_qb = T_ma_mb T_mb_qb within the tolerances."""
        c = self.config
        T_qa_qb = geometry.relative(poses[a.query], poses[b.query])
        T_ma_mb = geometry.relative(poses[a.match], poses[b.match])
        via_query = np.array(a.T_match_query) @ T_qa_qb
        via_match = T_ma_mb @ np.array(b.T_match_query)
        D = geometry.relative(via_query, via_match)
        allowed_m = c.consistency_trans_m + c.consistency_fraction * (np.linalg.norm(T_qa_qb[:3, 3]) + np.linalg.norm(T_ma_mb[:3, 3]))
        return bool(np.linalg.norm(D[:3, 3]) <= allowed_m and geometry.rotation_angle_rad(D[:3, :3]) <= c.consistency_rot_rad)

    @property
    def robust(self) -> tuple[str, float]:
        return self.config.robust_kernel, self.config.robust_k

    def covariance(self) -> np.ndarray:
        """The loop constraint's covariance (rotation first, as GTSAM)."""
        c = self.config
        return np.diag([c.rot_sigma_rad**2] * 3 + [c.trans_sigma_m**2] * 3)
