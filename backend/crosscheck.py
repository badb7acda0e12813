"""The learned-versus-geometric cross-check.

Every pair among the keyframe's odometry motions and the IMU-preintegrated prediction is tested
with a chi-square statistic d2 = e^T (S_a + S_b)^-1 e, e = Log(inv(T_a) T_b) in GTSAM's tangent
order. A source that fails against the others while they agree among themselves is dropped for the
keyframe; a lone source that disagrees with the IMU is down-weighted (its covariance inflated by
d2 / threshold, capped); when nothing can arbitrate (two sources, no IMU) both are down-weighted.
The IMU prediction is a witness only: its factor is already in the graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import gtsam
import numpy as np

from a2do_slam.config import CrossCheckConfig
from a2do_slam.types import Motion

IMU_WITNESS = "imu"


def chi2_distance(a: Motion, b: Motion) -> float:
    """Mahalanobis distance squared between two relative motions."""
    error = gtsam.Pose3.Logmap(gtsam.Pose3(a.T_prev_curr).between(gtsam.Pose3(b.T_prev_curr)))
    S = a.covariance + b.covariance
    return float(error @ np.linalg.solve(S, error))


@dataclass
class CrossCheckDecision:
    """What the cross-check did at one keyframe, for logging."""

    stamp_ns: int
    tests: dict[str, float] = field(default_factory=dict)  # "learned|icp" -> d2
    accepted: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    downweighted: dict[str, float] = field(default_factory=dict)  # source -> covariance factor
    missing: list[str] = field(default_factory=list)  # sources seen before, silent now
    reason: str = "consistent"

    @property
    def flagged(self) -> bool:
        return bool(self.dropped or self.downweighted or self.missing)

    def as_dict(self) -> dict:
        return {
            "stamp_ns": self.stamp_ns,
            "tests": self.tests,
            "accepted": self.accepted,
            "dropped": self.dropped,
            "downweighted": self.downweighted,
            "missing": self.missing,
            "reason": self.reason,
        }


def cross_check(
    motions: list[Motion], imu_prediction: Motion | None, config: CrossCheckConfig, stamp_ns: int = 0
) -> tuple[list[Motion], CrossCheckDecision]:
    """The motions to use as factors (some dropped or with inflated covariance) and the decision."""
    decision = CrossCheckDecision(stamp_ns=stamp_ns)
    if not config.enabled or not motions:
        decision.accepted = [m.source for m in motions]
        decision.reason = "disabled" if not config.enabled else "no odometry"
        return list(motions), decision
    candidates = list(motions) + ([imu_prediction] if imu_prediction is not None else [])
    consistent: dict[str, set[str]] = {m.source: set() for m in candidates}
    for a, b in combinations(candidates, 2):
        d2 = chi2_distance(a, b)
        decision.tests[f"{a.source}|{b.source}"] = d2
        if d2 <= config.chi2_threshold:
            consistent[a.source].add(b.source)
            consistent[b.source].add(a.source)
    threshold = config.chi2_threshold
    worst = {m.source: max((v for k, v in decision.tests.items() if m.source in k.split("|")), default=0.0) for m in motions}
    if all(worst[m.source] <= threshold for m in motions) and (
        imu_prediction is None or all(IMU_WITNESS in consistent[m.source] for m in motions)
    ):
        decision.accepted = [m.source for m in motions]
        return list(motions), decision

    def inflate(m: Motion, d2: float) -> Motion:
        factor = float(min(max(d2 / threshold, 1.0), config.downweight_max))
        decision.downweighted[m.source] = factor
        return Motion(m.T_prev_curr, m.covariance * factor, m.source, m.stamp_ns, m.diagnostics)

    kept: list[Motion] = []
    if len(motions) >= 2 or imu_prediction is None:
        others = len(candidates) - 1
        for m in motions:
            agree = consistent[m.source]
            someone_else_agrees = any(consistent[o.source] - {m.source} for o in candidates if o.source != m.source)
            if len(agree) == others:
                kept.append(m)
            elif not agree and someone_else_agrees:
                decision.dropped.append(m.source)
            elif agree and all(o.source in agree for o in motions if o.source != m.source):
                kept.append(m)  # it disagrees with the IMU witness only: the IMU is the suspect
            else:
                kept.append(inflate(m, worst[m.source]))
        decision.reason = "outvoted" if decision.dropped else ("imu suspect" if not decision.downweighted else "unresolved")
    else:
        # One source against the IMU witness.
        m = motions[0]
        kept.append(inflate(m, decision.tests[f"{m.source}|{IMU_WITNESS}"]))
        decision.reason = "disagrees with imu"
    decision.accepted = [m.source for m in kept]
    return kept, decision
