"""KISS-ICP's sigma: the factors per DoF and the reach, their fit, and what they do on rendered drives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from a2do_slam.config import KissIcpConfig, load_config
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import DataError
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from backend.icp_sigma import IcpSteps, coverage, fit_icp_sigma, icp_steps
from backend.kiss_icp_source import scan_reach_m, sigma_factors
from tests.conftest import FITTED_REACH_EXPONENT


OFF = {"reach_exponent": (0.0,) * 6}


def test_the_factors_are_one_for_a_full_scan_and_grow_below_it():
    config = KissIcpConfig(full_reach_m=20.0, reach_exponent=(0, 0, 0, 2, 1, 0))
    assert sigma_factors(30.0, config).tolist() == [1.0] * 6
    assert sigma_factors(20.0, config).tolist() == [1.0] * 6
    assert sigma_factors(10.0, config) == pytest.approx([1, 1, 1, 4, 2, 1])
    assert np.all(np.isfinite(sigma_factors(0.0, config)))
    assert sigma_factors(5.0, KissIcpConfig(**OFF)).tolist() == [1.0] * 6


def test_an_exponent_per_dof_is_asked_for():
    with pytest.raises(ValidationError):
        KissIcpConfig(reach_exponent=(1.0, 2.0))


def test_the_reach_is_a_quantile_of_the_ranges():
    ranges = np.arange(1.0, 101.0)  # 1 .. 100 m along directions all round
    azimuth = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    xyz = np.stack([ranges * np.cos(azimuth), ranges * np.sin(azimuth), np.zeros(100)], axis=1)
    assert scan_reach_m(xyz, 0.9) == pytest.approx(np.quantile(ranges, 0.9))


def _synthetic_steps(scale: float, exponent: float, full_reach_m: float, n: int = 4000, seed: int = 0) -> IcpSteps:
    """Steps whose forward errors are scale times the stated sigma, times (full / reach) **
    exponent below a full reach; the other DoF's errors are the stated sigma's."""
    rng = np.random.default_rng(seed)
    reach = rng.uniform(5.0, 35.0, n)
    sigmas = np.full((n, 6), 0.01)
    true = sigmas.copy()
    true[:, 3] *= scale * np.maximum(1.0, full_reach_m / reach) ** exponent
    return IcpSteps("synthetic", rng.normal(size=(n, 6)) * true, sigmas, reach)


def test_the_fit_recovers_the_exponent_and_the_level_that_made_the_errors():
    fitted, level = fit_icp_sigma([_synthetic_steps(3.0, 2.0, 20.0)], 20.0)
    assert fitted.full_reach_m == 20.0
    assert fitted.reach_exponent[3] == pytest.approx(2.0, abs=0.2) and level[3] == pytest.approx(3.0, rel=0.1)
    others = [i for i in range(6) if i != 3]
    assert np.allclose(np.array(fitted.reach_exponent)[others], 0.0, atol=0.2)
    assert np.allclose(level[others], 1.0, atol=0.1)


def test_with_the_fitted_exponent_short_and_full_scans_are_covered_alike():
    steps = _synthetic_steps(1.0, 2.0, 20.0)
    fitted, _ = fit_icp_sigma([steps], 20.0)
    short = steps.reach_m < 20.0
    for part in (short, ~short):
        cut = IcpSteps("part", steps.errors[part], steps.sigmas[part], steps.reach_m[part])
        assert coverage(cut, fitted) == pytest.approx([0.683] * 6, abs=0.04)
    cut = IcpSteps("short", steps.errors[short], steps.sigmas[short], steps.reach_m[short])
    assert coverage(cut, KissIcpConfig(**OFF))[3] < 0.4


def test_the_fit_needs_enough_steps():
    with pytest.raises(ValueError, match="steps with KISS-ICP"):
        fit_icp_sigma([_synthetic_steps(1.0, 0.0, 20.0, n=15)], 20.0)


EVERY = KissIcpConfig(covariance_max_surface_variation=0.0, **OFF)
PLANES = KissIcpConfig(covariance_max_surface_variation=0.01, **OFF)


@pytest.fixture(scope="module")
def clear_and_dense_fog(tmp_path_factory):
    """KISS-ICP's steps on 16 frames of the held-out town's static drive, clear and in fog of
    beta 0.15 (visibility about 20 m), LiDAR only; with the covariance from every correspondence
    and from the planar ones only."""
    out = {}
    for name in ("Town05_static_clear_noon", "Town05_static_dense_fog_s2"):
        seq = open_sequence(simulate(SCENARIOS[name], 16, 5, tmp_path_factory.mktemp(name) / "drive", workers=2, camera=False))
        out[name] = icp_steps(seq, EVERY)
        out[name, "planes"] = icp_steps(seq, PLANES)
    return out


FITTED_REACH = KissIcpConfig(full_reach_m=17.0, reach_exponent=FITTED_REACH_EXPONENT)


def dense_fog_config() -> KissIcpConfig:
    return load_config(Path(__file__).resolve().parents[1] / "configs" / "kiss_icp_dense_fog.yaml").kiss_icp


def test_the_default_takes_the_fitted_reach_factors_and_the_dense_fog_config_the_planes_alone():
    assert KissIcpConfig().reach_exponent == FITTED_REACH_EXPONENT and KissIcpConfig().full_reach_m == 17.0
    assert KissIcpConfig().covariance_max_surface_variation == 0.0
    assert dense_fog_config().covariance_max_surface_variation == PLANES.covariance_max_surface_variation
    assert sigma_factors(5.0, dense_fog_config()).tolist() == [1.0] * 6


def test_in_dense_fog_the_reach_falls_and_the_fitted_factors_cover_the_slide(clear_and_dense_fog):
    clear, fog = clear_and_dense_fog["Town05_static_clear_noon"], clear_and_dense_fog["Town05_static_dense_fog_s2"]
    config = FITTED_REACH
    assert sigma_factors(8.0, config)[3] > 10.0
    assert len(clear.reach_m) == len(fog.reach_m) == 15
    assert np.median(fog.reach_m) < 0.6 * np.median(clear.reach_m)
    # A clear scan of this town is a full one: its sigma is left alone.
    assert np.all(clear.reach_m > config.full_reach_m)
    assert coverage(clear, config).tolist() == coverage(clear, KissIcpConfig(**OFF)).tolist()
    # In the fog the fit looks as good as ever and the estimate slides: few forward errors inside
    # the point-to-plane sigma from every correspondence, many more inside the widened one.
    assert coverage(fog, KissIcpConfig(**OFF))[3] < 0.2
    assert coverage(fog, config)[3] > 0.4


def test_in_dense_fog_the_planes_alone_leave_the_forward_motion_open(clear_and_dense_fog):
    # Fog's backscatter is a blob round the sensor whose "normals" seemed to hold every
    # direction; the road and the walls along it do not hold the forward motion.
    fog, fog_planes = clear_and_dense_fog["Town05_static_dense_fog_s2"], clear_and_dense_fog["Town05_static_dense_fog_s2", "planes"]
    np.testing.assert_allclose(fog.errors, fog_planes.errors, atol=1e-9)  # the same registration (threads: last bits)
    assert np.median(fog_planes.sigmas[:, 3]) > 10 * np.median(fog.sigmas[:, 3])
    assert coverage(fog_planes, KissIcpConfig(**OFF))[3] > 0.9
    # A clear street's planes hold it: its forward sigma stays within a few times the old one.
    clear, clear_planes = clear_and_dense_fog["Town05_static_clear_noon"], clear_and_dense_fog["Town05_static_clear_noon", "planes"]
    assert np.median(clear_planes.sigmas[:, 3]) < 5 * np.median(clear.sigmas[:, 3])


def test_the_steps_need_ground_truth(clear_and_dense_fog, tmp_path):
    seq = open_sequence(simulate(SCENARIOS["Town05_static_clear_noon"], 3, 5, tmp_path / "drive", workers=1, camera=False))
    seq.ground_truth = None
    with pytest.raises(DataError, match="no ground truth"):
        icp_steps(seq)
