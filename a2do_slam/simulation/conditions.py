"""Weather, light and sensor degradations, and their timeline within a drive.

Each field is a severity: fog as the extinction coefficient beta (1/m; meteorological
visibility is about 3 / beta), the others in [0, 1]. A timeline holds segments that ramp smoothly
in and out, so a drive can enter a fog bank or lose its LiDAR to dirt midway.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace


@dataclass(frozen=True)
class Conditions:
    fog_beta_per_m: float = 0.0
    rain: float = 0.0
    night: float = 0.0
    glare: float = 0.0
    lens_occlusion: float = 0.0
    lidar_blockage: float = 0.0

    def scaled(self, f: float) -> "Conditions":
        return Conditions(**{k.name: getattr(self, k.name) * f for k in fields(self)})

    def plus(self, other: "Conditions") -> "Conditions":
        return Conditions(**{k.name: max(getattr(self, k.name), getattr(other, k.name)) for k in fields(self)})

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Segment:
    start_s: float
    end_s: float
    conditions: Conditions
    ramp_s: float = 3.0


@dataclass(frozen=True)
class Timeline:
    base: Conditions = Conditions()
    segments: tuple[Segment, ...] = field(default_factory=tuple)

    def at(self, t_s: float) -> Conditions:
        """The conditions at time t_s: the base, raised by every active segment (ramped)."""
        out = self.base
        for seg in self.segments:
            if t_s <= seg.start_s - seg.ramp_s or t_s >= seg.end_s + seg.ramp_s:
                continue
            if t_s < seg.start_s:
                w = (t_s - (seg.start_s - seg.ramp_s)) / seg.ramp_s
            elif t_s > seg.end_s:
                w = 1.0 - (t_s - seg.end_s) / seg.ramp_s
            else:
                w = 1.0
            out = out.plus(seg.conditions.scaled(max(0.0, min(1.0, w))))
        return out

    def as_dict(self) -> dict:
        return {
            "base": self.base.as_dict(),
            "segments": [{"start_s": s.start_s, "end_s": s.end_s, "ramp_s": s.ramp_s, "conditions": s.conditions.as_dict()} for s in self.segments],
        }


CLEAR_NOON = Conditions()
FOGGY_NOON = Conditions(fog_beta_per_m=0.035)
RAINY_NIGHT = Conditions(rain=0.7, night=1.0, glare=0.3)


def with_onset(conditions: Conditions, duration_s: float, onset_fraction: float = 0.4) -> Timeline:
    """Clear at first, then the conditions set in (over a few seconds) for the rest of the drive."""
    if conditions == CLEAR_NOON:
        return Timeline()
    start = duration_s * onset_fraction
    return Timeline(Conditions(), (Segment(start, duration_s + 100.0, conditions, ramp_s=min(5.0, 0.1 * duration_s)),))


def replace_conditions(c: Conditions, **changes) -> Conditions:
    return replace(c, **changes)
