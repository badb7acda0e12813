"""IMU preintegration (GTSAM's combined factor) with input guards and gravity-based attitude."""

from __future__ import annotations

import logging
from collections import deque

import gtsam
import numpy as np

from a2do_slam import geometry
from a2do_slam.config import SmootherConfig
from a2do_slam.datasets.imu_gaps import UsualInterval
from a2do_slam.types import ImuNoise, ImuSamples

log = logging.getLogger(__name__)

# A stream with a sample on the stamp of this many keyframes in a row is sampled at the keyframes
# (KITTI's synced OXTS, EuRoC's IMU and camera): a keyframe past its last sample lacks its own, and
# where that leaves SYNCED_MAX_HOLD of its interval or more unmeasured (the OXTS: a record per
# frame, all of it) nothing is held to it.
SYNCED_KEYFRAMES = 5
SYNCED_MAX_HOLD = 0.5


def preintegration_params(noise: ImuNoise, T_body_imu: np.ndarray, config: SmootherConfig) -> gtsam.PreintegrationCombinedParams:
    """Continuous-time densities squared as covariances; the body-sensor transform maps the IMU
    measurements so that the graph's poses are the body (reference sensor) frame."""
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(config.gravity_m_s2)
    params.setGyroscopeCovariance(np.eye(3) * noise.gyro_noise_density_rad_s_sqrt_hz**2)
    params.setAccelerometerCovariance(np.eye(3) * noise.accel_noise_density_m_s2_sqrt_hz**2)
    params.setBiasOmegaCovariance(np.eye(3) * noise.gyro_random_walk_rad_s2_sqrt_hz**2)
    params.setBiasAccCovariance(np.eye(3) * noise.accel_random_walk_m_s3_sqrt_hz**2)
    params.setIntegrationCovariance(np.eye(3) * config.imu_integration_sigma**2)
    params.setBodyPSensor(gtsam.Pose3(T_body_imu))
    return params


def gravity_aligned_rotation(mean_specific_force_imu: np.ndarray) -> np.ndarray:
    """R_world_imu with world z up and zero yaw, from the specific force of a (near) static IMU."""
    f = np.asarray(mean_specific_force_imu, dtype=np.float64)
    up_imu = f / np.linalg.norm(f)
    # Rotate the IMU's measured "up" onto world z; keep yaw at zero.
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up_imu, z)
    s = np.linalg.norm(axis)
    c = float(np.dot(up_imu, z))
    if s < 1e-12:
        return np.eye(3) if c > 0 else geometry.so3_exp([np.pi, 0.0, 0.0])
    R = geometry.so3_exp(axis / s * np.arctan2(s, c))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return geometry.so3_exp([0.0, 0.0, -yaw]) @ R


class ImuIntegrator:
    """Integrates samples into the current preintegrated measurement (`rule` midpoint: the mean
    of two consecutive samples over the interval between them; held: each sample over the interval
    before it, for rates that are that interval's mean; either way the last sample held up to a
    keyframe stamp that falls between samples). Samples that are not finite or not after the last one are skipped with a warning.

    A gap in the stream (samples more than imu_gaps.GAP_FACTOR times its usual interval apart, as
    a2do_slam.datasets.imu_gaps tells them; a keyframe as far past the last sample, a stream that
    stopped; in a stream sampled at the keyframes, a keyframe whose own sample is missing and the
    last one SYNCED_MAX_HOLD of its interval or more before it) is not integrated:
    holding one sample's rates across it would miss a turn or a brake inside it while the
    preintegration's noise, which grows only with the interval's length, claims it measured them.
    The keyframe interval a gap falls in is then broken (`interval_broken`; close_interval gives
    0 s): its preintegrated measurement covers only part of it.

    An IMU away from the body origin (the params' body_P_sensor) feels the body's angular
    acceleration alpha as alpha x r besides the centripetal w x (w x r). GTSAM takes the
    centripetal part out and not the tangential one: on a simulated drive with the KITTI-like
    lever arm (0.87 m across) that left the velocity predicted over 1 s from noiseless samples
    8.8 mm/s RMS off, against 0.73 at the body origin (tests/test_backend_imu.py), which the
    smoother explained by tilting the car. The integrator takes it out: alpha between two
    samples is the change of the gyro's mean over the trailing `angular_accel_window_s` (body
    frame; None: the smoother's default), so that over any stretch alpha integrates to the
    change of that mean and the gyro's white noise does not pile up (0 leaves the term in)."""

    def __init__(self, params: gtsam.PreintegrationCombinedParams, bias: gtsam.imuBias.ConstantBias, angular_accel_window_s: float | None = None, rule: str = "midpoint"):
        if rule not in ("midpoint", "held"):
            raise ValueError(f"IMU sample rule: midpoint or held, not {rule!r}")
        self.rule = rule
        self.pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
        self.last_stamp_ns: int | None = None
        self.last_gyro = None
        self.last_accel = None
        self.skipped = 0
        self.interval_broken = False  # a gap fell inside the keyframe interval being integrated
        self._last_sample_ns: int | None = None
        self._usual_interval = UsualInterval()
        self._keyframes_on_samples = 0  # keyframes in a row with a sample on their stamp
        self._last_keyframe_ns: int | None = None
        body_P_sensor = params.getBodyPSensor()
        T_body_imu = np.eye(4) if body_P_sensor is None else body_P_sensor.matrix()
        self._R_body_imu = T_body_imu[:3, :3]
        self._r_body_m = T_body_imu[:3, 3]
        if angular_accel_window_s is None:
            angular_accel_window_s = SmootherConfig().imu_angular_accel_window_s
        self._window_ns = int(round(angular_accel_window_s * 1e9))
        self._tangential = self._window_ns > 0 and bool(np.any(self._r_body_m != 0.0))
        self._recent: deque[tuple[int, np.ndarray]] = deque()  # (stamp_ns, gyro in the body frame)
        self._sum_gyro_body = np.zeros(3)
        self._mean_gyro_body = None

    def add(self, imu: ImuSamples) -> int:
        """Integrate the samples; returns how many were skipped."""
        skipped = 0
        for stamp, gyro, accel in zip(imu.stamps_ns, imu.gyro_rad_s, imu.accel_m_s2):
            stamp = int(stamp)
            if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel))):
                skipped += 1
                continue
            if self.last_stamp_ns is not None and stamp <= self.last_stamp_ns:
                skipped += 1
                continue
            tangential_imu = self._tangential_accel_imu(stamp, gyro)
            if self._last_sample_ns is not None and self._note_interval(stamp - self._last_sample_ns):
                self.interval_broken = True  # the stream resumes from this sample
            elif self.last_stamp_ns is not None and self.last_gyro is not None:
                dt_s = (stamp - self.last_stamp_ns) * 1e-9
                if self.rule == "held":  # the sample is the interval's mean
                    self.pim.integrateMeasurement(accel - tangential_imu, gyro, dt_s)
                else:  # midpoint rule between consecutive samples (second order in dt)
                    self.pim.integrateMeasurement(0.5 * (self.last_accel + accel) - tangential_imu, 0.5 * (self.last_gyro + gyro), dt_s)
            self.last_stamp_ns, self.last_gyro, self.last_accel = stamp, gyro, accel
            self._last_sample_ns = stamp
        if skipped:
            log.warning("IMU: skipped %d samples (non-finite, or stamp not after the previous one)", skipped)
            self.skipped += skipped
        return skipped

    def _tangential_accel_imu(self, stamp_ns: int, gyro: np.ndarray) -> np.ndarray:
        """alpha x r in the IMU frame between the last sample and this one (zeros before a
        previous sample or without a lever arm)."""
        if not self._tangential:
            return np.zeros(3)
        # Trailing mean of the body-frame gyro over the window, this sample included.
        gyro_body = self._R_body_imu @ np.asarray(gyro, np.float64)
        self._recent.append((stamp_ns, gyro_body))
        self._sum_gyro_body = self._sum_gyro_body + gyro_body
        while self._recent[0][0] <= stamp_ns - self._window_ns:
            self._sum_gyro_body = self._sum_gyro_body - self._recent.popleft()[1]
        mean_gyro_body = self._sum_gyro_body / len(self._recent)
        previous, self._mean_gyro_body = self._mean_gyro_body, mean_gyro_body
        if previous is None or self.last_stamp_ns is None:
            return np.zeros(3)
        a = (mean_gyro_body - previous) / ((stamp_ns - self.last_stamp_ns) * 1e-9)  # alpha, body frame
        r = self._r_body_m
        return self._R_body_imu.T @ np.array([a[1] * r[2] - a[2] * r[1], a[2] * r[0] - a[0] * r[2], a[0] * r[1] - a[1] * r[0]])

    def _note_interval(self, interval_ns: int) -> bool:
        """Take one sample-to-sample interval into the usual one; True where it is a gap."""
        self._usual_interval.add(interval_ns)
        return self._usual_interval.is_gap(interval_ns)

    def close_interval(self, stamp_ns: int) -> float:
        """Integrate the held sample up to the keyframe stamp; returns the interval's length (s),
        0 where a gap broke it (or no sample came)."""
        previous_keyframe_ns, self._last_keyframe_ns = self._last_keyframe_ns, stamp_ns
        if self._last_sample_ns is not None and stamp_ns == self._last_sample_ns:
            self._keyframes_on_samples += 1
        elif self.last_stamp_ns is not None and self.last_gyro is not None and stamp_ns > self.last_stamp_ns:
            hold_ns = stamp_ns - self._last_sample_ns
            if self._keyframes_on_samples >= SYNCED_KEYFRAMES:  # its own sample is missing
                stops = previous_keyframe_ns is not None and hold_ns >= SYNCED_MAX_HOLD * (stamp_ns - previous_keyframe_ns)
            else:  # a keyframe between two samples, unless the stream stopped
                stops, self._keyframes_on_samples = self._usual_interval.is_gap(hold_ns), 0
            if stops:
                self.interval_broken = True  # nothing is held past the last sample
            else:
                self.pim.integrateMeasurement(self.last_accel, self.last_gyro, (stamp_ns - self.last_stamp_ns) * 1e-9)
            self.last_stamp_ns = stamp_ns  # the next interval is integrated from this keyframe on
        return 0.0 if self.interval_broken else float(self.pim.deltaTij())

    def reset(self, bias: gtsam.imuBias.ConstantBias) -> None:
        self.pim.resetIntegrationAndSetBias(bias)
        self.interval_broken = False
