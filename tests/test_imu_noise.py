"""The IMU's white noise as its samples show it (a2do_slam.datasets.imu_noise), on synthetic streams."""

from __future__ import annotations

import numpy as np
import pytest

from a2do_slam.datasets.gyro_bias import estimate_gyro_bias_at_rest
from a2do_slam.datasets.imu_noise import MeasuredNoise, choose_imu_noise, deviation_density, stream_noise, with_imu_noise
from a2do_slam.types import Calibration, ImuNoise, ImuSamples, Sequence

RATE_HZ = 200
BENCH = ImuNoise(gyro_noise_density_rad_s_sqrt_hz=1.7e-4, accel_noise_density_m_s2_sqrt_hz=2e-3, gyro_random_walk_rad_s2_sqrt_hz=2e-5, accel_random_walk_m_s3_sqrt_hz=3e-3)


def driving_imu(seconds: float, rng, gyro_density: float, accel_density: float, rate_hz: float = RATE_HZ) -> ImuSamples:
    """A body that weaves and brakes (0.5 rad/s and 3 m/s^2 swings every 4 s), its samples with white noise of the given densities."""
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    swing = np.sin(2 * np.pi * t / 4.0)[:, None] * np.ones(3)
    gyro = 0.5 * swing + rng.normal(0.0, gyro_density * np.sqrt(rate_hz), (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + 3.0 * swing + rng.normal(0.0, accel_density * np.sqrt(rate_hz), (n, 3))
    return ImuSamples((t * 1e9).astype(np.int64), gyro, accel)


@pytest.mark.parametrize("seed", range(5))
def test_white_noise_of_a_known_density_reads_within_ten_percent_over_half_a_second(seed):
    rng = np.random.default_rng(10 + seed)
    density, dt_s = 0.002, 1.0 / RATE_HZ
    samples = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, density / np.sqrt(dt_s), (RATE_HZ // 2, 3))
    assert deviation_density(samples, dt_s) == pytest.approx(density, rel=0.1)


def test_the_second_differences_read_the_noise_of_a_moving_body_where_the_deviation_reads_its_motion():
    imu = driving_imu(20.0, np.random.default_rng(0), 1e-3, 1e-2)
    stream = stream_noise(imu, 0, int(20e9))
    assert stream.gyro_noise_density_rad_s_sqrt_hz == pytest.approx(1e-3, rel=0.05)
    assert stream.accel_noise_density_m_s2_sqrt_hz == pytest.approx(1e-2, rel=0.05)
    assert deviation_density(imu.accel_m_s2, 1.0 / RATE_HZ) > 10 * 1e-2  # the swings, not noise
    # Nor are a few spikes (one sample in five hundred knocked by 50 m/s^2).
    knocked = ImuSamples(imu.stamps_ns, imu.gyro_rad_s, imu.accel_m_s2.copy())
    knocked.accel_m_s2[::500, 0] += 50.0
    assert stream_noise(knocked, 0, int(20e9)).accel_noise_density_m_s2_sqrt_hz == pytest.approx(1e-2, rel=0.1)
    # A gap in the stream (a second lost) is not taken as noise.
    keep = np.ones(len(imu), bool)
    keep[1000:1200] = False
    gapped = ImuSamples(imu.stamps_ns[keep], imu.gyro_rad_s[keep], imu.accel_m_s2[keep])
    assert stream_noise(gapped, 0, int(20e9)).accel_noise_density_m_s2_sqrt_hz == pytest.approx(1e-2, rel=0.05)


def test_a_stream_slower_than_50_hz_is_not_measured():
    imu = driving_imu(20.0, np.random.default_rng(1), 1e-3, 1e-2, rate_hz=10.0)
    assert stream_noise(imu, 0, int(20e9)) is None
    assert stream_noise(driving_imu(0.02, np.random.default_rng(1), 1e-3, 1e-2), 0, int(1e9)) is None  # 4 samples


def test_the_loudest_measure_is_taken_only_where_it_is_more_than_twice_the_calibrations():
    standstill = MeasuredNoise(gyro_noise_density_rad_s_sqrt_hz=3e-3, accel_noise_density_m_s2_sqrt_hz=3e-3, samples=100, measure="standstill")
    stream = MeasuredNoise(gyro_noise_density_rad_s_sqrt_hz=1e-3, accel_noise_density_m_s2_sqrt_hz=5e-3, samples=900, measure="stream")
    auto = choose_imu_noise("auto", BENCH, standstill, stream)
    assert (auto.used.gyro_noise_density_rad_s_sqrt_hz, auto.used.accel_noise_density_m_s2_sqrt_hz) == (3e-3, 5e-3)
    assert auto.taken_from == {"gyro": "standstill", "accelerometer": "stream"}
    assert (auto.used.gyro_random_walk_rad_s2_sqrt_hz, auto.used.accel_random_walk_m_s3_sqrt_hz) == (2e-5, 3e-3)  # the calibration's
    # The standstill's accelerometer, 1.5 times the calibration's, is not taken.
    only = choose_imu_noise("standstill", BENCH, standstill, stream)
    assert only.used.accel_noise_density_m_s2_sqrt_hz == 2e-3 and only.taken_from["accelerometer"] == "calibration"
    assert choose_imu_noise("stream", BENCH, standstill, stream).used.gyro_noise_density_rad_s_sqrt_hz == 1e-3
    assert choose_imu_noise("calibration", BENCH, standstill, stream).used == BENCH
    assert choose_imu_noise("auto", BENCH, None, None).used == BENCH
    assert choose_imu_noise("auto", BENCH, None, None).as_dict()["taken_from"] == {"gyro": "calibration", "accelerometer": "calibration"}


def test_a_vibrating_standstill_measures_its_vibration():
    # At rest: gyro 0.06 rad/s and accelerometer 0.8 m/s^2 per sample at 200 Hz.
    rng = np.random.default_rng(6)
    n = 3 * RATE_HZ
    imu = ImuSamples(np.arange(n, dtype=np.int64) * (1_000_000_000 // RATE_HZ), rng.normal(0.0, 0.06, (n, 3)), np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.8, (n, 3)))
    noise = estimate_gyro_bias_at_rest(imu, 0, 1.0, 9.81, "drive", 0).noise
    assert noise.measure == "standstill" and noise.samples == 201
    assert noise.gyro_noise_density_rad_s_sqrt_hz == pytest.approx(0.06 / np.sqrt(RATE_HZ), rel=0.1)
    assert noise.accel_noise_density_m_s2_sqrt_hz == pytest.approx(0.8 / np.sqrt(RATE_HZ), rel=0.1)


def test_the_noise_taken_goes_into_a_copy_of_the_sequence():
    imu = driving_imu(1.0, np.random.default_rng(7), 1e-3, 1e-2)
    sequence = Sequence("drive", Calibration(), imu.stamps_ns[::20], imu)
    noisy = with_imu_noise(sequence, ImuNoise(accel_noise_density_m_s2_sqrt_hz=0.05))
    assert noisy.calibration.imu_noise.accel_noise_density_m_s2_sqrt_hz == 0.05
    assert sequence.calibration.imu_noise == ImuNoise()
    assert noisy.imu is sequence.imu and noisy.name == "drive"
