"""The IMU's white noise as its samples show it, against its calibration's.

A calibration's noise densities are the sensor's on a bench (EuRoC's accelerometer: 0.002
m/s^2/sqrt(Hz)); on the body the samples carry its vibration too (EuRoC's MAV with its rotors
turning: about 0.03 at rest, 0.09 in flight). A smoother held to the bench's figure trusts the IMU
over every other sensor. Two measures of what the samples carry:

- over a standstill (`dataset.gyro_bias_at_rest_s`), their deviation from the mean;
- over any stretch, their second differences, in which a motion sampled at 50 Hz or more hardly
  shows (the simulated car at 100 Hz reads 0.96-1.03 times its calibration while it drives, over
  113 drives in every condition: bench/imu_noise.py); at KITTI's 10 Hz the car's own braking and turning would, so
  slower streams are not measured.

`dataset.imu_noise` names the measures the smoother may take (by default both, the louder of
them), each density only where it is more than NOISE_TAKEN_RATIO times the calibration's (a
calibration that holds is kept). The random walks stay the calibration's: a stretch of seconds
does not show them.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from a2do_slam.types import ImuNoise, ImuSamples, Sequence

# Measured white noise more than this many times the calibration's is the body's, not the
# bench's: taken (white noise of a calibration's density reads within 10 % of it over half a
# second at 200 Hz).
NOISE_TAKEN_RATIO = 2.0
# Slower streams show their body's motion in the second differences.
MIN_STREAM_RATE_HZ = 50.0
MIN_STREAM_SAMPLES = 10
# Kalibr's and EuRoC's names for an IMU's noise (sensor.yaml, a calibration YAML's imu: block),
# and the ImuNoise field of each.
KALIBR_NOISE_KEYS = {
    "gyroscope_noise_density": "gyro_noise_density_rad_s_sqrt_hz",
    "accelerometer_noise_density": "accel_noise_density_m_s2_sqrt_hz",
    "gyroscope_random_walk": "gyro_random_walk_rad_s2_sqrt_hz",
    "accelerometer_random_walk": "accel_random_walk_m_s3_sqrt_hz",
}
SENSORS = (
    ("gyro", "gyro_noise_density_rad_s_sqrt_hz", "rad/s/sqrt(Hz)"),
    ("accelerometer", "accel_noise_density_m_s2_sqrt_hz", "m/s^2/sqrt(Hz)"),
)


@dataclass(frozen=True)
class MeasuredNoise:
    """White-noise densities the samples of a stretch show, and how they were measured."""

    gyro_noise_density_rad_s_sqrt_hz: float
    accel_noise_density_m_s2_sqrt_hz: float
    samples: int
    measure: str  # "standstill" or "stream"

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def deviation_density(samples: np.ndarray, dt_s: float) -> float:
    """The white-noise density of samples (n, 3) of a signal at rest, taken every dt_s: their
    variance about the mean, averaged over the axes, is density^2 / dt."""
    return float(np.sqrt(np.mean(np.var(samples, axis=0)) * dt_s))


def deviation_noise(imu: ImuSamples, inside: np.ndarray) -> MeasuredNoise:
    """The deviation densities of the samples `inside` (a mask of at least 2), as at rest."""
    stamps_ns = imu.stamps_ns[inside]
    dt_s = float(stamps_ns[-1] - stamps_ns[0]) * 1e-9 / (len(stamps_ns) - 1)
    gyro, accel = (deviation_density(x[inside], dt_s) for x in (imu.gyro_rad_s, imu.accel_m_s2))
    return MeasuredNoise(gyro, accel, len(stamps_ns), "standstill")


# The squares above this quantile (per axis) are left out: a few spikes (a glitch, a knock) do
# not move the estimate; white noise's trimmed mean of squares is TRIMMED_GAUSSIAN_SHARE of its
# variance, divided out.
TRIM_QUANTILE = 0.99
_A = 2.5758293035489  # the standard normal's 99.5th percentile: |x| below it for 99 % of draws
TRIMMED_GAUSSIAN_SHARE = (TRIM_QUANTILE - 2.0 * _A * math.exp(-0.5 * _A**2) / math.sqrt(2.0 * math.pi)) / TRIM_QUANTILE


def second_difference_density(samples: np.ndarray, dt_s: float, valid: np.ndarray | None = None) -> float:
    """The white-noise density of samples (n, 3) taken every dt_s of a signal that changes slowly
    against dt: a second difference of white noise has 6 times its variance (taken per axis from
    the mean of the squares below TRIM_QUANTILE, then averaged over the axes). valid (n - 2,): the
    second differences to use (those of evenly spaced samples)."""
    d2 = samples[2:] - 2.0 * samples[1:-1] + samples[:-2]  # (n - 2, 3)
    if valid is not None:
        d2 = d2[valid]
    squares = d2**2
    below = squares <= np.quantile(squares, TRIM_QUANTILE, axis=0)  # (m, 3)
    variance = np.sum(squares * below, axis=0) / np.sum(below, axis=0) / TRIMMED_GAUSSIAN_SHARE / 6.0  # (3,) of the samples
    return float(np.sqrt(np.mean(variance) * dt_s))


def stream_noise(imu: ImuSamples, start_ns: int, end_ns: int) -> MeasuredNoise | None:
    """The second-difference densities of the samples in [start_ns, end_ns], over the runs of
    evenly spaced samples only (a gap would read as noise); None for a stream slower than
    MIN_STREAM_RATE_HZ or with fewer than MIN_STREAM_SAMPLES such samples."""
    inside = (imu.stamps_ns >= start_ns) & (imu.stamps_ns <= end_ns)
    stamps_ns = imu.stamps_ns[inside]
    if len(stamps_ns) < MIN_STREAM_SAMPLES:
        return None
    steps_ns = np.diff(stamps_ns)
    dt_ns = float(np.median(steps_ns))
    if dt_ns <= 0 or 1e9 / dt_ns < MIN_STREAM_RATE_HZ:
        return None
    even = np.abs(steps_ns - dt_ns) <= 0.25 * dt_ns  # (n - 1,) the step to the next sample is regular
    triples = even[:-1] & even[1:]  # (n - 2,) the sample and its two neighbours are evenly spaced
    if triples.sum() < MIN_STREAM_SAMPLES:
        return None
    gyro, accel = (second_difference_density(x[inside], dt_ns * 1e-9, triples) for x in (imu.gyro_rad_s, imu.accel_m_s2))
    return MeasuredNoise(gyro, accel, int(triples.sum()), "stream")


def with_imu_noise(sequence: Sequence, imu_noise: ImuNoise) -> Sequence:
    """A shallow copy of the sequence whose calibration has these IMU noise densities."""
    noisy = copy.copy(sequence)
    noisy.calibration = dataclasses.replace(sequence.calibration, imu_noise=imu_noise)
    return noisy


@dataclass(frozen=True)
class ImuNoiseChoice:
    """The noise a run's smoother takes (`used`), the calibration's, and what the samples showed."""

    calibrated: ImuNoise
    used: ImuNoise
    standstill: MeasuredNoise | None
    stream: MeasuredNoise | None
    taken_from: dict[str, str]  # sensor (gyro, accelerometer): calibration, standstill or stream

    def as_dict(self) -> dict:
        return {
            "used": dataclasses.asdict(self.used),
            "taken_from": self.taken_from,
            "calibration": dataclasses.asdict(self.calibrated),
            "standstill": None if self.standstill is None else self.standstill.as_dict(),
            "stream": None if self.stream is None else self.stream.as_dict(),
        }


def choose_imu_noise(setting: str, calibrated: ImuNoise, standstill: MeasuredNoise | None, stream: MeasuredNoise | None) -> ImuNoiseChoice:
    """The noise `dataset.imu_noise` asks for: per sensor, the loudest of the measures it names
    (auto: the standstill's and the stream's) where that is more than NOISE_TAKEN_RATIO times the
    calibration's, else the calibration's."""
    named = {"auto": (standstill, stream), "standstill": (standstill,), "stream": (stream,), "calibration": ()}[setting]
    measures = [m for m in named if m is not None]
    used, taken_from = calibrated, {}
    for sensor, key, _ in SENSORS:
        loudest = max(measures, key=lambda m: getattr(m, key), default=None)
        if loudest is not None and getattr(loudest, key) > NOISE_TAKEN_RATIO * getattr(calibrated, key):
            used = dataclasses.replace(used, **{key: getattr(loudest, key)})
            taken_from[sensor] = loudest.measure
        else:
            taken_from[sensor] = "calibration"
    return ImuNoiseChoice(calibrated, used, standstill, stream, taken_from)
