"""iSAM2 over a sliding window of keyframes (bounded mode of the smoother).

GTSAM's incremental fixed-lag smoother keeps the keyframes whose index is within `lag` of the
newest and marginalises older ones out of the Bayes tree as they leave (marginalizeLeaves: their
information stays with the remaining variables, exactly, at the current linearisation). Each
keyframe leaves alone, one update after the next: before it goes, its smoothed pose is handed to
`on_leave`, so the written trajectory has every keyframe, each estimated with `lag` keyframes of
data after it.

The interface is the part of gtsam.ISAM2 the smoother uses; keys are gtsam symbols whose index
is the keyframe number.
"""

from __future__ import annotations

from typing import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X


class FixedLagIsam:
    def __init__(self, params: gtsam.ISAM2Params, lag_keyframes: int, on_leave: Callable[[dict[int, np.ndarray]], None]):
        if lag_keyframes < 0:
            raise ValueError(f"lag_keyframes must be >= 0, got {lag_keyframes}")
        self._smoother = gtsam.IncrementalFixedLagSmoother(float(lag_keyframes), params)
        self.lag_keyframes = lag_keyframes
        self._on_leave = on_leave
        self._live: set[int] = set()
        self._newest = -1

    def update(self, graph: gtsam.NonlinearFactorGraph | None = None, values: gtsam.Values | None = None) -> None:
        graph = graph if graph is not None else gtsam.NonlinearFactorGraph()
        values = values if values is not None else gtsam.Values()
        stamps = {}
        for key in values.keys():
            k = int(gtsam.Symbol(key).index())
            stamps[key] = float(k)
            self._newest = max(self._newest, k)
            self._live.add(k)
        # Keyframes this update marginalises: their smoothed poses go out first.
        leaving = sorted(k for k in self._live if k < self._newest - self.lag_keyframes)
        if leaving:
            self._on_leave({k: self._smoother.calculateEstimatePose3(X(k)).matrix() for k in leaving})
            self._live.difference_update(leaving)
        self._smoother.update(graph, values, stamps)

    def calculateEstimate(self) -> gtsam.Values:  # noqa: N802 (the gtsam.ISAM2 names)
        return self._smoother.calculateEstimate()

    calculateBestEstimate = calculateEstimate  # noqa: N815

    def calculateEstimatePose3(self, key: int) -> gtsam.Pose3:  # noqa: N802
        return self._smoother.calculateEstimatePose3(key)

    def calculateEstimateVector(self, key: int) -> np.ndarray:  # noqa: N802
        return self._smoother.calculateEstimateVector(key)

    def calculateEstimateConstantBias(self, key: int) -> gtsam.imuBias.ConstantBias:  # noqa: N802
        return self._smoother.calculateEstimateConstantBias(key)

    def jointMarginalCovariance(self, keys: list[int]) -> gtsam.JointMarginal:  # noqa: N802
        return self._smoother.getISAM2().jointMarginalCovariance(keys)
