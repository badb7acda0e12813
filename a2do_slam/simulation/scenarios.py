"""Scenario presets mirroring CARLA-Loc: towns x {static, dynamic} x {clear noon, foggy noon,
rainy night}, one town held out for testing, and long drives with revisits for mapping. More
weathers are there for training only: clear night and dusk (the dark without the rain: a camera
that can still see the road by its headlights and the last daylight) and dense fog (a fog bank
thick enough, visibility about 20 m, that the camera loses the road); a LiDAR behind a
partly blocked cover (a sector of 30 degrees, then 90 midway), so that a LiDAR sigma fit sees a
scan emptied by a cover as well as one emptied by fog; and a downpour (heavy rain, then three and
a half times as much midway, where seven eighths of the returns are lost and the LiDAR's
alignment fails), so that the temporal filter sees a LiDAR broken by rain."""

from __future__ import annotations

from dataclasses import dataclass

from a2do_slam.simulation.conditions import CLEAR_NOON, Conditions, Segment, Timeline

# Town name -> (style, seed). Town05 is held out, as CARLA-Loc holds out its map 05.
TOWNS = {
    "Town01": ("downtown", 101),
    "Town02": ("suburb", 102),
    "Town03": ("highway", 103),
    "Town04": ("downtown", 104),
    "Town05": ("suburb", 105),
    "Town06": ("highway", 106),
    "Town07": ("downtown", 107),
}
HELD_OUT_TOWN = "Town05"
TRAINING_TOWNS = tuple(t for t in TOWNS if t != HELD_OUT_TOWN)
WEATHERS = ("clear_noon", "foggy_noon", "rainy_night")
EXTRA_WEATHERS = ("clear_night", "dusk")  # not among CARLA-Loc's six conditions: training drives only
DENSE_FOG = "dense_fog"  # a fog bank for training drives; held constant, the dense-fog suite of the held-out town
LIDAR_BLOCKAGE = "lidar_blockage"  # a blocked cover for training drives; held constant, the severity suite's
DOWNPOUR = "downpour"  # rain past the severity suite's heaviest, for training and validation drives only
MAX_SPEED_M_S = {"downtown": 11.0, "suburb": 13.0, "highway": 20.0}


@dataclass(frozen=True)
class Scenario:
    name: str
    town: str
    style: str
    town_seed: int
    dynamic: bool
    weather: str
    route_length_m: float | None = None  # long drives fix the route length; else it follows the frames
    onset_fraction: float | None = None  # a condition change midway (the demo drive)
    constant: Conditions | None = None  # one degradation held over the whole drive (severity suite)
    parked_s: float = 0.0  # the car stands still this long before it drives off (else it starts rolling)
    gyro_bias_deg_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the gyro's bias at the start, in the IMU's axes

    def timeline(self, duration_s: float) -> Timeline:
        """The weather over the drive, with a denser stretch (a fog bank, a downpour) midway."""
        if self.constant is not None:
            return Timeline(self.constant)
        if self.weather == "clear_noon":
            return Timeline(CLEAR_NOON)
        if self.weather == "foggy_noon":
            base, peak = Conditions(fog_beta_per_m=0.02), Conditions(fog_beta_per_m=0.05)
        elif self.weather == DENSE_FOG:  # visibility about 60 m, then a bank of about 20 m
            base, peak = Conditions(fog_beta_per_m=0.05), Conditions(fog_beta_per_m=0.15)
        elif self.weather == LIDAR_BLOCKAGE:  # 30 degrees of the scan blocked, then 90
            base, peak = Conditions(lidar_blockage=0.25), Conditions(lidar_blockage=0.75)
        elif self.weather == DOWNPOUR:  # heavy rain, then rain that breaks the LiDAR
            base, peak = Conditions(rain=1.0), Conditions(rain=3.5)
        elif self.weather in ("clear_night", "dusk"):  # midway, oncoming headlights
            night = 1.0 if self.weather == "clear_night" else 0.6
            base, peak = Conditions(night=night), Conditions(night=night, glare=0.4)
        else:
            base, peak = Conditions(night=1.0, rain=0.5, glare=0.15), Conditions(night=1.0, rain=1.0, glare=0.4, lens_occlusion=0.3)
        if self.onset_fraction is not None:
            start = self.onset_fraction * duration_s
            return Timeline(CLEAR_NOON, (Segment(start, duration_s + 60.0, base, ramp_s=min(4.0, 0.05 * duration_s)),))
        return Timeline(base, (Segment(0.4 * duration_s, 0.7 * duration_s, peak, ramp_s=min(5.0, 0.05 * duration_s)),))


# Robustness over severity: one degradation at a time, held over a static drive of the held-out
# town, at three severities (fog as beta: meteorological visibility about 300, 100 and 50 m).
SEVERITIES = {
    "fog": ("fog_beta_per_m", (0.01, 0.03, 0.06)),
    "rain": ("rain", (0.33, 0.67, 1.0)),
    "night": ("night", (0.33, 0.67, 1.0)),
    "lidar_blockage": ("lidar_blockage", (0.25, 0.5, 0.75)),
}
# Fog denser than any of the six conditions' (visibility about 30, 20 and 12 m), on the same
# static drive: where the camera's road prior gives way.
DENSE_FOG_BETAS = (0.1, 0.15, 0.25)


def severity_of(scenario_name: str) -> tuple[str, float] | None:
    """(degradation, severity value) of a severity-suite scenario; ("clear", 0) for its clear
    baseline; None for any other scenario."""
    if scenario_name == f"{HELD_OUT_TOWN}_static_clear_noon":
        return "clear", 0.0
    for kind, (_, levels) in SEVERITIES.items():
        for i, level in enumerate(levels):
            if scenario_name == f"{HELD_OUT_TOWN}_static_{kind}_s{i + 1}":
                return kind, level
    return None


def _build() -> dict[str, Scenario]:
    out = {}
    for town, (style, seed) in TOWNS.items():
        for dynamic in (False, True):
            for weather in WEATHERS + EXTRA_WEATHERS + (DENSE_FOG, LIDAR_BLOCKAGE, DOWNPOUR):
                name = f"{town}_{'dynamic' if dynamic else 'static'}_{weather}"
                out[name] = Scenario(name, town, style, seed, dynamic, weather)
    for town in ("Town01", "Town02", "Town05"):
        style, seed = TOWNS[town]
        name = f"{town}_long_drive"
        out[name] = Scenario(name, town, style, seed, True, "clear_noon", route_length_m=6000.0)
    style, seed = TOWNS[HELD_OUT_TOWN]
    for kind, (field_name, levels) in SEVERITIES.items():
        for i, level in enumerate(levels):
            name = f"{HELD_OUT_TOWN}_static_{kind}_s{i + 1}"
            out[name] = Scenario(name, HELD_OUT_TOWN, style, seed, False, f"{kind}_s{i + 1}", constant=Conditions(**{field_name: level}))
    for town, (style, seed) in TOWNS.items():
        for i, beta in enumerate(DENSE_FOG_BETAS):
            name = f"{town}_static_{DENSE_FOG}_s{i + 1}"
            out[name] = Scenario(name, town, style, seed, False, f"{DENSE_FOG}_s{i + 1}", constant=Conditions(fog_beta_per_m=beta))
    # A car parked for 2 s before it drives off, its gyro biased as a real one's can be: where a
    # run finds the standstill and the bias (a2do_slam.datasets.standstill).
    name = f"{HELD_OUT_TOWN}_parked_clear_noon"
    out[name] = Scenario(name, HELD_OUT_TOWN, style, seed, False, "clear_noon", parked_s=2.0, gyro_bias_deg_s=(0.5, -1.0, 2.0))
    out["demo"] = Scenario("demo", HELD_OUT_TOWN, TOWNS[HELD_OUT_TOWN][0], TOWNS[HELD_OUT_TOWN][1], True, "foggy_noon", onset_fraction=0.5)
    return out


SCENARIOS = _build()

# Named sets of drives: the training set (every training town in every condition), clear nights
# and dusks in the training towns (for the VIO experiment of configs/train_compact_vio_night.yaml),
# dense fog in the training towns (the experiment of configs/train_compact_vio_fog.yaml), a
# blocked LiDAR cover in the training towns (with the dense fog, the fused LVIO's LiDAR sigma fit),
# a validation set (one training-town drive per condition, rendered with another seed), the
# held-out town, the held-out town over severity and in dense fog, and the training towns in the
# same dense fogs (to choose the LiDAR prior's near-return cut away from the held-out town); and
# downpours in the training towns, with two for validation (configs/train_compact_lvio_filter_downpour.yaml).
_CONDITIONS = [(d, w) for d in ("static", "dynamic") for w in WEATHERS]
SUITES = {
    "training": [f"{t}_{d}_{w}" for t in TRAINING_TOWNS for d, w in _CONDITIONS],
    "training-night": [f"{t}_{d}_{w}" for w in EXTRA_WEATHERS for t in TRAINING_TOWNS for d in ("static", "dynamic")],
    "training-dense-fog": [f"{t}_{d}_{DENSE_FOG}" for t in TRAINING_TOWNS for d in ("static", "dynamic")],
    "training-blockage": [f"{t}_{d}_{LIDAR_BLOCKAGE}" for t in TRAINING_TOWNS for d in ("static", "dynamic")],
    "training-downpour": [f"{t}_{d}_{DOWNPOUR}" for t in TRAINING_TOWNS for d in ("static", "dynamic")],
    "validation-downpour": [f"Town02_static_{DOWNPOUR}", f"Town07_dynamic_{DOWNPOUR}"],
    "validation": [f"{t}_{d}_{w}" for t, (d, w) in zip(("Town01", "Town02", "Town04", "Town07", "Town03", "Town06"), _CONDITIONS)],
    "heldout": [f"{HELD_OUT_TOWN}_{d}_{w}" for d, w in _CONDITIONS],
    "robustness": [f"{HELD_OUT_TOWN}_static_clear_noon"] + [f"{HELD_OUT_TOWN}_static_{k}_s{i + 1}" for k, (_, lv) in SEVERITIES.items() for i in range(len(lv))],
    "dense-fog": [f"{HELD_OUT_TOWN}_static_{DENSE_FOG}_s{i + 1}" for i in range(len(DENSE_FOG_BETAS))],
    "training-dense-fog-severity": [f"{t}_static_{DENSE_FOG}_s{i + 1}" for t in TRAINING_TOWNS for i in range(len(DENSE_FOG_BETAS))],
}


def get_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise KeyError(name)
    return SCENARIOS[name]
