"""A vehicle drive that is smooth enough for an exact IMU.

The path is a quintic spline through planar waypoints, parameterised by its parameter u; the
vehicle moves along it with a speed profile built from C2 "smootherstep" transitions between
speed levels, so position is C2 in time and the IMU (angular rate and specific force, derived
analytically) is continuous. The body heading follows the path tangent; roll and pitch are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import make_interp_spline

from a2do_slam import geometry
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import ImuNoise, ImuSamples

GRAVITY_M_S2 = 9.81


def _smootherstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S(x) = 6x^5 - 15x^4 + 10x^3 on [0, 1] (0 before, 1 after), its derivative, and its integral."""
    x = np.clip(x, 0.0, 1.0)
    value = x**3 * (10 - 15 * x + 6 * x**2)
    slope = 30 * x**2 * (1 - x) ** 2
    integral = x**4 * (2.5 - 3 * x + x**2)
    return value, slope, integral


@dataclass(frozen=True)
class SpeedProfile:
    """Speed v(t) = v0 + sum_i dv_i S((t - t_i) / T_i) with non-overlapping transitions."""

    v0_m_s: float
    starts_s: tuple[float, ...]
    durations_s: tuple[float, ...]
    deltas_m_s: tuple[float, ...]

    def evaluate(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance s(t) from t = 0, speed, acceleration) at times t_s (before 0: the starting speed)."""
        t = np.asarray(t_s, dtype=np.float64)
        speed = np.full_like(t, self.v0_m_s)
        accel = np.zeros_like(t)
        dist = self.v0_m_s * t
        for t0, T, dv in zip(self.starts_s, self.durations_s, self.deltas_m_s):
            x = (t - t0) / T
            value, slope, integral = _smootherstep(x)
            speed += dv * value
            accel += dv * slope / T
            # Integral of dv S over [t0, t]: T * I(x) inside the ramp, then dv (t - t0 - T/2) after.
            dist += dv * np.where(x <= 0, 0.0, np.where(x >= 1, t - t0 - 0.5 * T, T * integral))
        return dist, speed, accel

    @classmethod
    def random(
        cls, duration_s: float, rng: np.random.Generator, max_speed_m_s: float = 14.0, stops: bool = True, v0_m_s: float = 0.0, first_change_s: float = 0.5,
    ) -> "SpeedProfile":
        """Accelerate (from rest unless v0_m_s), cruise at varying speeds, brake (sometimes to a
        stop), go again; the first change of speed at first_change_s."""
        starts, durations, deltas = [], [], []
        t, v = float(first_change_s), float(v0_m_s)
        while t < duration_s:
            if v < 0.5:
                target = rng.uniform(0.5, 1.0) * max_speed_m_s
            elif stops and rng.random() < 0.2:
                target = 0.0
            else:
                target = rng.uniform(0.3, 1.0) * max_speed_m_s
            accel = rng.uniform(1.0, 2.5)
            T = max(abs(target - v) / accel * 1.875, 1.0)  # peak of S' is 1.875: peak accel ~ accel
            starts.append(t)
            durations.append(T)
            deltas.append(target - v)
            v = target
            t += T + rng.uniform(2.0, 8.0) * (0.4 if target == 0.0 else 1.0)
        return cls(float(v0_m_s), tuple(starts), tuple(durations), tuple(deltas))


class Drive:
    """A drive along planar waypoints (M, 2) with a speed profile. Body frame: x forward, z up."""

    def __init__(self, waypoints_xy: np.ndarray, speed: SpeedProfile, duration_s: float, start_ns: int = 0):
        waypoints_xy = np.asarray(waypoints_xy, dtype=np.float64)
        seg = np.linalg.norm(np.diff(waypoints_xy, axis=0), axis=1)
        u = np.concatenate([[0.0], np.cumsum(seg)])
        self._path = make_interp_spline(u, waypoints_xy, k=5)
        # Arc length as a function of u, tabulated finely, to move at the profile's speed.
        u_fine = np.linspace(0.0, u[-1], max(2000, int(u[-1] * 20)))
        arc = cumulative_trapezoid(np.linalg.norm(self._path(u_fine, 1), axis=1), u_fine, initial=0.0)
        self._u_of_arc = (arc, u_fine)
        self.path_length_m = float(arc[-1])
        self.speed = speed
        self.duration_s = duration_s
        self.start_ns = int(start_ns)
        if speed.evaluate(np.array([duration_s]))[0][0] > self.path_length_m:
            raise ValueError("the speed profile drives past the end of the path; give more waypoints or less time")

    def _kinematics(self, t_s: np.ndarray) -> dict[str, np.ndarray]:
        dist, v, a_t = self.speed.evaluate(t_s)
        arc, u_fine = self._u_of_arc
        u = np.interp(dist, arc, u_fine)
        # Before t = 0 (the first LiDAR sweep begins half a sweep early) the vehicle comes from
        # behind at its starting speed: the path runs on backwards instead of standing still.
        before = dist < 0.0
        u[before] = dist[before] * (u_fine[1] - u_fine[0]) / (arc[1] - arc[0])
        d1, d2, d3 = self._path(u, 1), self._path(u, 2), self._path(u, 3)
        norm = np.linalg.norm(d1, axis=1)
        tangent = d1 / norm[:, None]
        # Curvature in the plane (signed, per metre) and its derivative along the arc length.
        cross12 = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        kappa = cross12 / norm**3
        cross13 = d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]
        dnorm_du = np.sum(d1 * d2, axis=1) / norm
        dkappa_du = cross13 / norm**3 - 3 * cross12 * dnorm_du / norm**4
        dkappa_ds = dkappa_du / norm
        yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
        yaw_rate = kappa * v
        yaw_accel = dkappa_ds * v**2 + kappa * a_t
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        accel_xy = a_t[:, None] * tangent + (kappa * v**2)[:, None] * normal
        return {
            "position": np.c_[self._path(u), np.zeros(len(u))],
            "velocity": np.c_[v[:, None] * tangent, np.zeros(len(u))],
            "accel": np.c_[accel_xy, np.zeros(len(u))],
            "yaw": yaw,
            "yaw_rate": yaw_rate,
            "yaw_accel": yaw_accel,
        }

    def times_s(self, stamps_ns: np.ndarray) -> np.ndarray:
        return (np.asarray(stamps_ns, dtype=np.int64) - self.start_ns) / 1e9

    def poses(self, stamps_ns: np.ndarray) -> Trajectory:
        """T_world_body at the stamps."""
        k = self._kinematics(self.times_s(stamps_ns))
        poses = np.tile(np.eye(4), (len(k["yaw"]), 1, 1))
        c, s = np.cos(k["yaw"]), np.sin(k["yaw"])
        poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
        poses[:, :3, 3] = k["position"]
        return Trajectory(poses, np.asarray(stamps_ns, dtype=np.int64), None)

    def velocities_world(self, stamps_ns: np.ndarray) -> np.ndarray:
        return self._kinematics(self.times_s(stamps_ns))["velocity"]

    def imu(
        self,
        rate_hz: float,
        T_body_imu: np.ndarray,
        noise: ImuNoise | None = None,
        rng: np.random.Generator | None = None,
        initial_bias_gyro_rad_s: np.ndarray | None = None,
        initial_bias_accel_m_s2: np.ndarray | None = None,
    ) -> tuple[ImuSamples, np.ndarray, np.ndarray]:
        """IMU samples over the drive in the IMU frame, and the true (N, 3) gyro and accel biases.

        Exact kinematics of the IMU at its lever arm: a_imu = a + R (alpha x r + w x (w x r)).
        With `noise`, white noise of the given densities and a bias random walk are added.
        """
        n = int(np.floor(self.duration_s * rate_hz)) + 1
        stamps_ns = self.start_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)
        k = self._kinematics(self.times_s(stamps_ns))
        R_body_imu = T_body_imu[:3, :3]
        r_body = T_body_imu[:3, 3]
        omega_body = np.c_[np.zeros((n, 2)), k["yaw_rate"]]
        alpha_body = np.c_[np.zeros((n, 2)), k["yaw_accel"]]
        lever_accel_body = np.cross(alpha_body, r_body) + np.cross(omega_body, np.cross(omega_body, r_body))
        c, s = np.cos(k["yaw"]), np.sin(k["yaw"])
        # World acceleration of the IMU, then the specific force f = R_world_imu^T (a - g).
        lever_world = np.stack([c * lever_accel_body[:, 0] - s * lever_accel_body[:, 1], s * lever_accel_body[:, 0] + c * lever_accel_body[:, 1], lever_accel_body[:, 2]], axis=1)
        accel_world = k["accel"] + lever_world + np.array([0.0, 0.0, GRAVITY_M_S2])
        accel_body = np.stack([c * accel_world[:, 0] + s * accel_world[:, 1], -s * accel_world[:, 0] + c * accel_world[:, 1], accel_world[:, 2]], axis=1)
        gyro = omega_body @ R_body_imu
        accel = accel_body @ R_body_imu
        bias_gyro = np.zeros((n, 3))
        bias_accel = np.zeros((n, 3))
        if initial_bias_gyro_rad_s is not None:
            bias_gyro += initial_bias_gyro_rad_s
        if initial_bias_accel_m_s2 is not None:
            bias_accel += initial_bias_accel_m_s2
        if noise is not None:
            rng = rng or np.random.default_rng(0)
            dt = 1.0 / rate_hz
            bias_gyro += np.cumsum(rng.normal(size=(n, 3)) * noise.gyro_random_walk_rad_s2_sqrt_hz * np.sqrt(dt), axis=0)
            bias_accel += np.cumsum(rng.normal(size=(n, 3)) * noise.accel_random_walk_m_s3_sqrt_hz * np.sqrt(dt), axis=0)
            gyro = gyro + bias_gyro + rng.normal(size=(n, 3)) * noise.gyro_noise_density_rad_s_sqrt_hz / np.sqrt(dt)
            accel = accel + bias_accel + rng.normal(size=(n, 3)) * noise.accel_noise_density_m_s2_sqrt_hz / np.sqrt(dt)
        else:
            gyro = gyro + bias_gyro
            accel = accel + bias_accel
        return ImuSamples(stamps_ns, gyro, accel), bias_gyro, bias_accel


def loop_waypoints(rng: np.random.Generator, blocks: int = 4, block_m: float = 120.0) -> np.ndarray:
    """Waypoints of a long drive around rounded city blocks: a square loop, repeated `blocks` times
    with jitter, corners cut so the spline stays smooth."""
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64) * block_m
    pts = []
    for lap in range(blocks):
        for i in range(4):
            a, b = corners[i], corners[(i + 1) % 4]
            for f in (0.15, 0.5, 0.85):
                pts.append(a + f * (b - a) + rng.normal(scale=1.0, size=2))
    pts = np.array(pts)
    return pts - pts[0]


def straight_then_turns(length_m: float = 2000.0, seed: int = 0) -> np.ndarray:
    """Waypoints every ~40 m of a gently winding road (for tests that need a long open path)."""
    rng = np.random.default_rng(seed)
    n = int(length_m / 40.0) + 2
    heading = np.cumsum(rng.normal(scale=0.12, size=n))
    steps = 40.0 * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])


def default_T_body_imu() -> np.ndarray:
    """KITTI-like: the IMU about 0.8 m behind, 0.3 m left of and 0.8 m below the LiDAR."""
    return geometry.make_pose(geometry.so3_exp([0.0, 0.0, 0.0]), [-0.81, 0.32, -0.80])
