"""The gyro's bias from a start at rest, removed from a sequence's IMU stream.

The network learned its rotation from simulated gyros whose bias is near zero, so it takes the
gyro's rate as the body's; the smoother's prior lets the bias move by about half a degree per
second. A real gyro can read several degrees per second at rest (EuRoC's reads 4.6 deg/s), which
both then take as turning. Where the body stands still for the first seconds of a run
(`dataset.gyro_bias_at_rest_s`, or as long as a2do_slam.datasets.standstill finds with `auto`),
the mean rate over them is the bias; every sample has it
subtracted before the odometry and the smoother see it, and the smoother's own bias estimate
follows what is left. A vibrating body (a MAV's rotors) is still at rest on average. A window
whose mean specific force is not gravity's (a hard acceleration, above about 3 m/s^2 sideways)
or whose mean rate is more than a bias is refused, and so is one where a GNSS/INS velocity
that comes with the IMU (KITTI's OXTS) says the body moves; a gentler acceleration or turn the IMU alone
cannot tell from a tilted or biased body at rest, so the run warns afterwards where its fused
path moved in the window (a2do_slam.pipeline).

The same window measures the IMU's white noise (a2do_slam.datasets.imu_noise).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from a2do_slam.datasets.imu_noise import MeasuredNoise, deviation_noise
from a2do_slam.errors import DataError
from a2do_slam.types import ImuSamples, Sequence

MIN_SAMPLES = 10
# At rest the mean specific force is gravity: more than this off is an accelerating body.
MAX_SPECIFIC_FORCE_OFFSET_M_S2 = 0.5
# A mean rate above this is a turn, not any gyro's bias.
MAX_BIAS_RAD_S = np.radians(10.0)
# Where the IMU stream has a GNSS/INS velocity (KITTI's OXTS): faster than this is moving.
MAX_REFERENCE_SPEED_M_S = 0.2


@dataclass
class GyroBiasAtRest:
    bias_gyro_rad_s: np.ndarray  # (3,) in the IMU's axes
    samples: int
    window_s: float
    accel_m_s2: np.ndarray  # (3,) the mean specific force over the window, in the IMU's axes
    noise: MeasuredNoise  # the white noise over the window: the samples' deviation from their mean
    moved_m: float | None = None  # how far the run's fused path went in the window (set after the run)
    # The sensors that found the standstill (a2do_slam.datasets.standstill); () where
    # dataset.gyro_bias_at_rest_s gave its length.
    found_by: tuple[str, ...] = ()

    @property
    def given_by(self) -> str:
        """Who says the body stands still in the window, in words."""
        return f"the {' and the '.join(self.found_by)}" if self.found_by else "dataset.gyro_bias_at_rest_s"

    def as_dict(self) -> dict:
        return {
            "bias_gyro_rad_s": [float(b) for b in self.bias_gyro_rad_s],
            "bias_deg_s": float(np.degrees(np.linalg.norm(self.bias_gyro_rad_s))),
            "samples": self.samples,
            "window_s": self.window_s,
            "specific_force_m_s2": float(np.linalg.norm(self.accel_m_s2)),
            "gyro_noise_density_rad_s_sqrt_hz": self.noise.gyro_noise_density_rad_s_sqrt_hz,
            "accel_noise_density_m_s2_sqrt_hz": self.noise.accel_noise_density_m_s2_sqrt_hz,
            "moved_m": self.moved_m,
            "found_by": list(self.found_by),
            "given_by": self.given_by,
        }


def estimate_gyro_bias_at_rest(imu: ImuSamples, start_ns: int, window_s: float, gravity_m_s2: float, path, frame: int) -> GyroBiasAtRest:
    """The mean gyro rate over [start_ns, start_ns + window_s] (start_ns the stamp of the run's
    first frame); DataError naming the dataset and that frame when the window has too few samples
    or the IMU says the body was not at rest."""
    end_ns = int(start_ns + round(window_s * 1e9))
    inside = (imu.stamps_ns >= start_ns) & (imu.stamps_ns <= end_ns)
    n = int(inside.sum())
    if n < MIN_SAMPLES:
        raise DataError(path, f"{n} IMU samples in the first {window_s:g} s from the first frame; the gyro's bias at rest needs at least {MIN_SAMPLES} (dataset.gyro_bias_at_rest_s)", frame)
    bias = imu.gyro_rad_s[inside].mean(axis=0)
    accel = imu.accel_m_s2[inside].mean(axis=0)
    force = float(np.linalg.norm(accel))
    if abs(force - gravity_m_s2) > MAX_SPECIFIC_FORCE_OFFSET_M_S2:
        raise DataError(
            path, f"the mean specific force over the first {window_s:g} s is {force:.2f} m/s^2, not gravity's {gravity_m_s2:g}: "
            "the body is not at rest there (dataset.gyro_bias_at_rest_s)", frame,
        )
    if imu.reference_velocity_m_s is not None:
        speed_m_s = float(np.linalg.norm(imu.reference_velocity_m_s[inside], axis=1).max())
        if speed_m_s > MAX_REFERENCE_SPEED_M_S:
            raise DataError(path, f"the IMU's reference velocity reaches {speed_m_s:.1f} m/s in the first {window_s:g} s: the body is not at rest there (dataset.gyro_bias_at_rest_s)", frame)
    rate = float(np.linalg.norm(bias))
    if rate > MAX_BIAS_RAD_S:
        raise DataError(
            path, f"the gyro reads {np.degrees(rate):.1f} deg/s on average over the first {window_s:g} s, more than a gyro's bias "
            f"({np.degrees(MAX_BIAS_RAD_S):g} deg/s): the body turns there (dataset.gyro_bias_at_rest_s)", frame,
        )
    return GyroBiasAtRest(bias, n, float(window_s), accel, deviation_noise(imu, inside))


def without_gyro_bias(sequence: Sequence, bias_gyro_rad_s: np.ndarray) -> Sequence:
    """A shallow copy of the sequence whose IMU samples have the bias subtracted (the sequence
    given is left as it is)."""
    imu = sequence.imu
    corrected = copy.copy(sequence)
    corrected.imu = ImuSamples(imu.stamps_ns, imu.gyro_rad_s - np.asarray(bias_gyro_rad_s, np.float64), imu.accel_m_s2, imu.reference_velocity_m_s)
    return corrected
