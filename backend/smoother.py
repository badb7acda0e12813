"""The incremental smoother over gtsam.ISAM2.

One keyframe per call: pose X(k) of the body, and with an IMU velocity V(k) and bias B(k), joined
by a combined IMU preintegration factor; a BetweenFactorPose3 per odometry motion that passes the
cross-check; loop constraints between any two keyframes. Each update gives iSAM2 only the new
factors and values. An update that fails (IndeterminantLinearSystem and the like) is retried
without its odometry and loop factors, and if that fails too the smoother re-anchors on the
latest estimate; every such event is kept in `events`.

Bounded mode (`window_keyframes` > 0) keeps the update cost and memory of iSAM2 flat on long
drives: a fixed-lag smoother (`backend.fixed_lag`) holds the newest window_keyframes - 1
keyframes and marginalises each older one out as it leaves, its pose frozen at its smoothed
estimate. A loop to a frozen keyframe is solved as a pose graph over every keyframe (each step's
motion as first estimated, weighted by the odometry's information, every loop so far, and with an
IMU each keyframe's tilt), which moves the frozen poses; iSAM2 then restarts from the corrected
newest keyframe with the joint marginal of its pose, velocity and bias as its prior.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from a2do_slam import geometry
from a2do_slam.config import CrossCheckConfig, SmootherConfig
from a2do_slam.trajectory import Trajectory
from a2do_slam.types import Calibration, ImuSamples, Motion
from backend import noise
from backend.crosscheck import IMU_WITNESS, CrossCheckDecision, cross_check
from backend.fixed_lag import FixedLagIsam
from backend.imu import ImuIntegrator, gravity_aligned_rotation, preintegration_params

log = logging.getLogger(__name__)


@dataclass
class SmootherState:
    keyframe: int
    stamp_ns: int
    T_world_body: np.ndarray
    velocity_world_m_s: np.ndarray | None = None
    bias_gyro_rad_s: np.ndarray | None = None
    bias_accel_m_s2: np.ndarray | None = None


@dataclass
class KeyframeResult:
    state: SmootherState
    decision: CrossCheckDecision
    update_s: float = 0.0
    events: list[dict] = field(default_factory=list)


class Smoother:
    """Fuses IMU, odometry motions and loop constraints into T_world_body per keyframe."""

    def __init__(
        self,
        calibration: Calibration,
        config: SmootherConfig | None = None,
        crosscheck: CrossCheckConfig | None = None,
        initial_T_world_body: np.ndarray | None = None,
        standstill_accel_m_s2: np.ndarray | None = None,
    ):
        self.initial_T_world_body = initial_T_world_body
        # (3,) the mean specific force, in the IMU's axes, of a standstill the first keyframe is in:
        # the starting tilt from it rather than from the samples the first frame brings.
        self.standstill_accel_m_s2 = None if standstill_accel_m_s2 is None else np.asarray(standstill_accel_m_s2, np.float64)
        self.sources_seen: set[str] = set()
        self.config = config or SmootherConfig()
        if self.config.window_keyframes == 1:
            raise ValueError("smoother.window_keyframes: 0 (unbounded) or at least 2")
        self.crosscheck_config = crosscheck or CrossCheckConfig()
        self.calibration = calibration
        self.use_imu = self.config.use_imu and calibration.T_body_imu is not None
        self._params = preintegration_params(calibration.imu_noise, calibration.T_body_imu, self.config) if self.use_imu else None
        rule = "midpoint" if self.config.imu_sample_rule == "auto" else self.config.imu_sample_rule  # (the run resolves auto from its dataset)
        self._integrator = ImuIntegrator(self._params, gtsam.imuBias.ConstantBias(), self.config.imu_angular_accel_window_s, rule) if self.use_imu else None
        self._pre_init_accel: list[np.ndarray] = []
        self.isam = self._new_isam()
        self.stamps_ns: list[int] = []
        self.events: list[dict] = []
        self._frozen: dict[int, np.ndarray] = {}  # poses of keyframes out of iSAM2 (left the window, or before a re-anchor)
        self._first_live = 0
        # Per keyframe: the motion from the previous one as first estimated, before any loop bent
        # it, and its 1-sigma as measured (rotation first); with every accepted loop, the pose
        # graph of a loop to frozen keyframes is built from these (the current, bent relative
        # poses would count every earlier loop again).
        self._step_motions: list[np.ndarray] = []
        self._step_sigmas: list[np.ndarray] = []
        self.loops: list[tuple[int, int, np.ndarray, np.ndarray, str | None, float]] = []
        self._last: SmootherState | None = None
        self._last_motion = np.eye(4)
        self._imu_gap_keyframes = 0  # keyframes in a row without IMU samples, up to the last
        self._pending_sigmas: np.ndarray | None = None

    @property
    def live_keyframes(self) -> int:
        """How many keyframes iSAM2 holds now."""
        return len(self.stamps_ns) - self._first_live

    def _new_isam(self) -> gtsam.ISAM2 | FixedLagIsam:
        """iSAM2; in bounded mode over the newest window_keyframes - 1 keyframes."""
        params = gtsam.ISAM2Params()
        params.setFactorization(self.config.factorization)
        params.relinearizeSkip = self.config.relinearize_skip
        params.enablePartialRelinearizationCheck = True
        # The newest keyframe sits in the root clique and is always solved exactly; the wildfire
        # threshold only bounds how far back small changes are propagated each update (the final
        # trajectory is back-substituted in full).
        params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(self.config.wildfire_threshold))
        c = self.config
        thresholds = gtsam.ISAM2ThresholdMap()
        thresholds.insert(("x", np.r_[np.full(3, c.relinearize_threshold_rot_rad), np.full(3, c.relinearize_threshold_trans_m)]))
        thresholds.insert(("v", np.full(3, c.relinearize_threshold_velocity_m_s)))
        thresholds.insert(("b", np.full(6, c.relinearize_threshold_bias)))
        params.setRelinearizeThreshold(thresholds)
        if self.config.window_keyframes:
            return FixedLagIsam(params, self.config.window_keyframes - 2, self._keyframes_left)
        return gtsam.ISAM2(params)

    def _keyframes_left(self, poses_T_world_body: dict[int, np.ndarray]) -> None:
        """Bounded mode: keyframes marginalised out of the window keep their last estimate."""
        self._frozen.update(poses_T_world_body)
        self._first_live = max(self._first_live, max(poses_T_world_body) + 1)

    def _event(self, kind: str, quiet: bool = False, **details) -> dict:
        """Record an event; logged as a warning, or for the debug log only where `quiet` (the same
        event again at the next keyframe)."""
        event = {"kind": kind, "keyframe": len(self.stamps_ns), **details}
        self.events.append(event)
        (log.debug if quiet else log.warning)("smoother: %s %s", kind, details)
        return event

    # --- inputs -------------------------------------------------------------------------------

    def add_imu(self, imu: ImuSamples) -> None:
        """IMU samples up to the next keyframe's stamp (any count, including none)."""
        if not self.use_imu or len(imu) == 0:
            return
        if self._last is None:
            finite = np.all(np.isfinite(imu.accel_m_s2), axis=1)
            self._pre_init_accel.extend(imu.accel_m_s2[finite])
        skipped = self._integrator.add(imu)
        if skipped:
            self._event("imu_samples_skipped", count=skipped)

    def add_keyframe(
        self,
        stamp_ns: int,
        motions: list[Motion] | None = None,
        pose_prior: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> KeyframeResult:
        """A new keyframe at stamp_ns with zero or more relative motions from the previous one,
        and optionally an absolute pose measurement (T_world_body, 6x6 covariance), e.g. GNSS."""
        motions = [m for m in (motions or []) if self._valid_motion(m)]
        k = len(self.stamps_ns)
        events_before = len(self.events)
        if self._last is not None and stamp_ns <= self._last.stamp_ns:
            self._event("keyframe_skipped", reason="stamp not after the previous keyframe", stamp_ns=int(stamp_ns))
            return KeyframeResult(self._last, CrossCheckDecision(stamp_ns=int(stamp_ns), reason="skipped"), 0.0, self.events[events_before:])
        t0 = time.perf_counter()
        if self._last is None:
            decision = CrossCheckDecision(stamp_ns=int(stamp_ns), reason="first keyframe")
            self._initialize(stamp_ns, self.initial_T_world_body)
        else:
            decision = self._add_between(k, stamp_ns, motions, pose_prior)
            # A source that has spoken before and is silent now is flagged as missing.
            present = {m.source for m in motions}
            decision.missing = sorted(self.sources_seen - present)
            self.sources_seen |= present
        self.stamps_ns.append(int(stamp_ns))
        self._step_sigmas.append(self._pending_sigmas if self._pending_sigmas is not None else np.zeros(6))
        self._pending_sigmas = None
        previous = self._last
        self._last = self._read_state(k, stamp_ns)
        self._step_motions.append(np.eye(4) if previous is None else geometry.relative(previous.T_world_body, self._last.T_world_body))
        if self.use_imu:
            # Preintegrate the next interval around the newest bias estimate.
            self._integrator.reset(gtsam.imuBias.ConstantBias(self._last.bias_accel_m_s2, self._last.bias_gyro_rad_s))
        return KeyframeResult(self._last, decision, time.perf_counter() - t0, self.events[events_before:])

    def _valid_motion(self, m: Motion) -> bool:
        if m.is_finite() and m.T_prev_curr.shape == (4, 4) and m.covariance.shape == (6, 6):
            return True
        self._event("motion_skipped", source=m.source, reason="non-finite or malformed")
        return False

    def add_loop(self, keyframe_a: int, keyframe_b: int, T_a_b: np.ndarray, covariance: np.ndarray, robust: str | None = "cauchy", robust_k: float = 1.0) -> bool:
        """A loop constraint between two existing keyframes (robust kernel). False if rejected.
        Both in the live graph: one more iSAM2 factor. Otherwise (bounded mode, or after a
        re-anchor): a pose graph over every keyframe moves the frozen poses too."""
        n = len(self.stamps_ns)
        if not (0 <= keyframe_a < n and 0 <= keyframe_b < n) or keyframe_a == keyframe_b:
            self._event("loop_skipped", a=keyframe_a, b=keyframe_b, reason="no such pair of keyframes")
            return False
        robust = None if robust == "none" else robust
        loop = (int(keyframe_a), int(keyframe_b), np.array(T_a_b, dtype=np.float64), self._regularize(covariance), robust, float(robust_k))
        if min(keyframe_a, keyframe_b) < self._first_live:
            accepted = self._close_loop_by_pose_graph(loop)
        else:
            accepted = self._close_loop_in_isam(loop)
        if accepted:
            self.loops.append(loop)
        return accepted

    def _close_loop_in_isam(self, loop) -> bool:
        a, b, T_a_b, covariance, robust, robust_k = loop
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(T_a_b), noise.noise_from_covariance(covariance, robust, robust_k)))
        try:
            self.isam.update(graph, gtsam.Values())
            for _ in range(self.config.extra_iterations + 2):
                self.isam.update()
        except RuntimeError as err:
            self._event("loop_dropped", a=a, b=b, error=str(err).splitlines()[0])
            return False
        self._last = self._read_state(len(self.stamps_ns) - 1, self.stamps_ns[-1])
        return True

    def _close_loop_by_pose_graph(self, loop) -> bool:
        """Levenberg-Marquardt over all keyframe poses, started from the current trajectory: each
        step's first estimated motion with the sigmas it was measured with, every loop so far and
        this one; then the frozen poses take the result and iSAM2 restarts from the corrected
        newest keyframe."""
        poses = self.trajectory().poses_T_world_body
        last = len(poses) - 1
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        c = self.config
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(poses[0]), noise.pose_noise(c.prior_rot_sigma_rad, c.prior_trans_sigma_m)))
        values.insert(X(0), gtsam.Pose3(poses[0]))
        for i in range(1, last + 1):
            sigmas = np.maximum(self._step_sigmas[i], np.r_[np.full(3, c.min_rot_sigma_rad), np.full(3, c.min_trans_sigma_m)])
            graph.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), gtsam.Pose3(self._step_motions[i]), gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
            values.insert(X(i), gtsam.Pose3(poses[i]))
        for a, b, T_a_b, covariance, robust, robust_k in [*self.loops, loop]:
            graph.add(gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(T_a_b), noise.noise_from_covariance(covariance, robust, robust_k)))
        if self.use_imu:
            # Gravity: each keyframe's up direction in its body frame stays as the IMU had it.
            up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
            attitude_noise = gtsam.noiseModel.Isotropic.Sigma(2, c.loop_attitude_sigma_rad)
            for i in range(last + 1):
                graph.add(gtsam.AttitudeFactorPose3(X(i), up, attitude_noise, gtsam.Unit3(poses[i][2, :3])))
        try:
            result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
            information = self._joint_information(last)
        except RuntimeError as err:
            self._event("loop_dropped", a=loop[0], b=loop[1], error=str(err).splitlines()[0])
            return False
        corrected = [result.atPose3(X(i)).matrix() for i in range(last + 1)]
        for i in range(last):
            self._frozen[i] = corrected[i]
        prev = self._last
        R_correction = corrected[last][:3, :3] @ poses[last][:3, :3].T
        log.debug("loop pose graph turned the newest keyframe by %.3f deg, its tilt by %.3f deg", np.degrees(geometry.rotation_angle_rad(R_correction)),
                  np.degrees(np.arccos(np.clip(R_correction[2, 2], -1.0, 1.0))))
        velocity = None if prev.velocity_world_m_s is None else R_correction @ prev.velocity_world_m_s
        self._restart_at(last, corrected[last], velocity, self._bias_of(prev), information)
        self._last = self._read_state(last, self.stamps_ns[last])
        log.info("loop %d -> %d closed through a pose graph of %d keyframes", loop[0], loop[1], last + 1)
        return True

    def _freeze_live(self, k: int, estimate: gtsam.Values | None) -> None:
        """Keep the estimates of the live keyframes before k as fixed poses."""
        for i in range(self._first_live, k):
            if estimate is not None and estimate.exists(X(i)):
                self._frozen[i] = estimate.atPose3(X(i)).matrix()

    @staticmethod
    def _bias_of(state: SmootherState) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(
            state.bias_accel_m_s2 if state.bias_accel_m_s2 is not None else np.zeros(3),
            state.bias_gyro_rad_s if state.bias_gyro_rad_s is not None else np.zeros(3),
        )

    def _keys_at(self, k: int) -> list[int]:
        return [X(k), V(k), B(k)] if self.use_imu else [X(k)]

    def _joint_information(self, k: int) -> np.ndarray:
        """The information (inverse joint marginal covariance) of keyframe k's pose, velocity and
        bias in the live graph, in that order: (15, 15), or (6, 6) without an IMU."""
        keys = self._keys_at(k)
        joint = self.isam.jointMarginalCovariance(keys)
        covariance = np.block([[np.array(joint.at(a, b)) for b in keys] for a in keys])
        return np.linalg.inv(covariance + np.eye(len(covariance)) * 1e-12)

    def _restart_at(self, k: int, T_world_body, velocity, bias, information: np.ndarray) -> None:
        """A fresh iSAM2 holding keyframe k alone, with a Gaussian prior of that information
        (around these values) on its pose, velocity and bias."""
        values = gtsam.Values()
        values.insert(X(k), gtsam.Pose3(T_world_body))
        if self.use_imu:
            values.insert(V(k), np.asarray(velocity, dtype=np.float64))
            values.insert(B(k), bias)
        keys = self._keys_at(k)
        dims = [6, 3, 6][: len(keys)]
        edges = np.cumsum([0, *dims])
        block = lambda i, j: information[edges[i] : edges[i + 1], edges[j] : edges[j + 1]]  # noqa: E731
        if self.use_imu:
            zero = [np.zeros(d) for d in dims]
            hessian = gtsam.HessianFactor(
                keys[0], keys[1], keys[2], block(0, 0), block(0, 1), block(0, 2), zero[0], block(1, 1), block(1, 2), zero[1], block(2, 2), zero[2], 0.0,
            )
        else:
            hessian = gtsam.HessianFactor(keys[0], block(0, 0), np.zeros(6), 0.0)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.LinearContainerFactor(hessian, values))
        self.isam = self._new_isam()
        self._first_live = k
        self.isam.update(graph, values)

    # --- graph building -----------------------------------------------------------------------

    def _regularize(self, covariance: np.ndarray) -> np.ndarray:
        return noise.regularize_covariance(covariance, self.config.min_rot_sigma_rad, self.config.min_trans_sigma_m)

    def _initialize(self, stamp_ns: int, T_world_body: np.ndarray | None = None) -> None:
        c = self.config
        rot_sigma_rad = np.full(3, c.prior_rot_sigma_rad)
        if T_world_body is None:
            T_world_body = np.eye(4)
            if self.use_imu and (self._pre_init_accel or self.standstill_accel_m_s2 is not None):
                accel = self.standstill_accel_m_s2 if self.standstill_accel_m_s2 is not None else np.mean(self._pre_init_accel, axis=0)
                R_world_imu = gravity_aligned_rotation(accel)
                T_world_body = geometry.make_pose(R_world_imu @ self.calibration.T_body_imu[:3, :3].T, np.zeros(3))
                # Roll and pitch (about the body's x and y) as well as gravity gave them.
                rot_sigma_rad[:2] = c.prior_tilt_sigma_rad
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self._add_priors(graph, values, 0, T_world_body, np.zeros(3), gtsam.imuBias.ConstantBias(), c.prior_velocity_sigma_m_s, rot_sigma_rad)
        self.isam.update(graph, values)

    def _add_priors(self, graph, values, k: int, T_world_body, velocity, bias, velocity_sigma: float, rot_sigma_rad=None) -> None:
        c = self.config
        rot_sigma_rad = c.prior_rot_sigma_rad if rot_sigma_rad is None else rot_sigma_rad
        graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(T_world_body), noise.pose_noise(rot_sigma_rad, c.prior_trans_sigma_m)))
        values.insert(X(k), gtsam.Pose3(T_world_body))
        if self.use_imu:
            graph.add(gtsam.PriorFactorVector(V(k), velocity, gtsam.noiseModel.Isotropic.Sigma(3, velocity_sigma)))
            bias_sigmas = np.r_[np.full(3, c.prior_bias_accel_sigma_m_s2), np.full(3, c.prior_bias_gyro_sigma_rad_s)]
            graph.add(gtsam.PriorFactorConstantBias(B(k), bias, gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas)))
            values.insert(V(k), velocity)
            values.insert(B(k), bias)
            self._integrator.reset(bias)

    def _imu_prediction(self, stamp_ns: int) -> tuple[Motion | None, gtsam.NavState | None]:
        """The IMU's relative motion since the last keyframe, as a witness Motion."""
        dt_s = self._integrator.close_interval(stamp_ns)
        if dt_s <= 0.0:
            return None, None
        prev = self._last
        nav_prev = gtsam.NavState(gtsam.Pose3(prev.T_world_body), prev.velocity_world_m_s)
        bias = gtsam.imuBias.ConstantBias(prev.bias_accel_m_s2, prev.bias_gyro_rad_s)
        nav_pred = self._integrator.pim.predict(nav_prev, bias)
        T_prev_curr = geometry.inverse(prev.T_world_body) @ nav_pred.pose().matrix()
        cov = np.array(self._integrator.pim.preintMeasCov())[:6, :6].copy()
        cov[3:6, 3:6] += np.eye(3) * (self.crosscheck_config.imu_velocity_sigma_m_s * dt_s) ** 2
        return Motion(T_prev_curr, self._regularize(cov), IMU_WITNESS, int(stamp_ns)), nav_pred

    def _add_between(self, k: int, stamp_ns: int, motions: list[Motion], pose_prior=None) -> CrossCheckDecision:
        c = self.config
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        prev = self._last
        imu_witness, nav_pred = (None, None)
        if self.use_imu:
            imu_witness, nav_pred = self._imu_prediction(stamp_ns)
        kept, decision = cross_check(motions, imu_witness, self.crosscheck_config, int(stamp_ns))
        # The pose graph of a loop to frozen keyframes bends the steps by these sigmas: the
        # odometry's own, not the IMU witness's (its per-step covariance leaves out the gyro
        # bias, whose drift is what a loop corrects); the witness only where nothing else spoke.
        self._pending_sigmas = self._measured_sigmas(kept, None if kept else imu_witness)
        # Initial value: IMU prediction, else the first kept motion, else constant velocity.
        if nav_pred is not None:
            T_init = nav_pred.pose().matrix()
        elif kept:
            T_init = prev.T_world_body @ kept[0].T_prev_curr
        else:
            T_init = prev.T_world_body @ self._last_motion
        values.insert(X(k), gtsam.Pose3(T_init))
        odometry_factors = gtsam.NonlinearFactorGraph()
        robust = None if c.robust_kernel == "none" else c.robust_kernel
        for m in kept:
            model = noise.noise_from_covariance(self._regularize(m.covariance), robust, c.robust_k)
            odometry_factors.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(m.T_prev_curr), model))
        if self.use_imu:
            bias_prev = gtsam.imuBias.ConstantBias(prev.bias_accel_m_s2, prev.bias_gyro_rad_s)
            if nav_pred is not None:
                graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), self._integrator.pim))
                values.insert(V(k), nav_pred.velocity())
                if self._imu_gap_keyframes > 1:
                    log.info("smoother: IMU samples again at keyframe %d, after %d keyframes without", k, self._imu_gap_keyframes)
                self._imu_gap_keyframes = 0
            else:
                # No IMU samples for this keyframe: keep velocity and bias continuous, loosely
                # (a warning at the first keyframe of a stretch without samples).
                self._event("imu_gap", quiet=self._imu_gap_keyframes > 0, stamp_ns=int(stamp_ns))
                self._imu_gap_keyframes += 1
                dt_s = (stamp_ns - prev.stamp_ns) * 1e-9
                graph.add(gtsam.BetweenFactorVector(V(k - 1), V(k), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, c.imu_gap_velocity_sigma_m_s)))
                rw = self.calibration.imu_noise
                bias_sigmas = np.sqrt(max(dt_s, 1e-3)) * np.r_[np.full(3, rw.accel_random_walk_m_s3_sqrt_hz), np.full(3, rw.gyro_random_walk_rad_s2_sqrt_hz)]
                graph.add(gtsam.BetweenFactorConstantBias(B(k - 1), B(k), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas)))
                values.insert(V(k), prev.velocity_world_m_s)
            values.insert(B(k), bias_prev)
        if pose_prior is not None:
            T_meas, cov = pose_prior
            graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(T_meas), noise.noise_from_covariance(self._regularize(cov))))
        if not kept and pose_prior is None and (not self.use_imu or nav_pred is None):
            # Nothing measured this motion: a loose constant-velocity factor keeps the system posed.
            self._event("odometry_gap", stamp_ns=int(stamp_ns))
            odometry_factors.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(self._last_motion), noise.pose_noise(c.gap_rot_sigma_rad, c.gap_trans_sigma_m)))
        full = gtsam.NonlinearFactorGraph()
        full.push_back(graph)
        full.push_back(odometry_factors)
        self._update(k, full, graph, values, T_init, nav_pred)
        return decision

    def _measured_sigmas(self, kept: list[Motion], imu_witness: Motion | None) -> np.ndarray:
        """The 1-sigma of this step from all its measurements together (summed information), or
        the gap sigmas when nothing measured it."""
        measured = [m.covariance for m in kept] + ([imu_witness.covariance] if imu_witness is not None else [])
        if not measured:
            c = self.config
            return np.r_[np.full(3, c.gap_rot_sigma_rad), np.full(3, c.gap_trans_sigma_m)]
        information = sum(np.linalg.inv(self._regularize(cov)) for cov in measured)
        return np.sqrt(np.diag(np.linalg.inv(information)))

    def _update(self, k, full, without_odometry, values, T_init, nav_pred) -> None:
        """iSAM2 update with recovery: drop the odometry factors, then re-anchor."""
        try:
            self.isam.update(full, values)
            for _ in range(self.config.extra_iterations):
                self.isam.update()
            return
        except RuntimeError as err:
            first_error = str(err).splitlines()[0]
        if without_odometry.size() > 0:
            try:
                self.isam.update(without_odometry, values)
                self._event("recovered", action="dropped the odometry factors", error=first_error)
                return
            except RuntimeError:
                pass
        self._reanchor(k, T_init, nav_pred, first_error)

    def _reanchor(self, k: int, T_init: np.ndarray, nav_pred, error: str) -> None:
        """Start a fresh iSAM2 at keyframe k from the latest estimate; earlier poses are kept."""
        self._freeze_live(k, self._safe_estimate())
        prev = self._last
        velocity = nav_pred.velocity() if nav_pred is not None else (prev.velocity_world_m_s if prev.velocity_world_m_s is not None else np.zeros(3))
        bias = self._bias_of(prev)
        self.isam = self._new_isam()
        self._first_live = k
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self._add_priors(graph, values, k, T_init, velocity, bias, self.config.imu_gap_velocity_sigma_m_s)
        self.isam.update(graph, values)
        self._event("reanchored", error=error)

    def _safe_estimate(self) -> gtsam.Values | None:
        try:
            return self.isam.calculateEstimate()
        except RuntimeError:
            return None

    # --- outputs ------------------------------------------------------------------------------

    def _read_state(self, k: int, stamp_ns: int) -> SmootherState:
        state = self._estimate(k, stamp_ns)
        pose = state.T_world_body
        self._last_motion = geometry.inverse(self._last.T_world_body) @ pose if self._last is not None and k > 0 else np.eye(4)
        if not np.all(np.isfinite(pose)):
            raise FloatingPointError(f"smoother produced a non-finite pose at keyframe {k}")
        return state

    def state_at(self, k: int) -> SmootherState:
        """The smoothed state of a keyframe still in the live graph."""
        return self._estimate(k, self.stamps_ns[k])

    def _estimate(self, k: int, stamp_ns: int) -> SmootherState:
        pose = self.isam.calculateEstimatePose3(X(k)).matrix()
        state = SmootherState(k, int(stamp_ns), pose)
        if self.use_imu:
            state.velocity_world_m_s = np.asarray(self.isam.calculateEstimateVector(V(k)))
            bias = self.isam.calculateEstimateConstantBias(B(k))
            state.bias_accel_m_s2, state.bias_gyro_rad_s = bias.accelerometer(), bias.gyroscope()
        return state

    @property
    def state(self) -> SmootherState | None:
        return self._last

    def trajectory(self) -> Trajectory:
        """The optimised T_world_body of every keyframe so far."""
        estimate = self.isam.calculateBestEstimate()
        poses = []
        for k in range(len(self.stamps_ns)):
            poses.append(self._frozen[k] if k < self._first_live else estimate.atPose3(X(k)).matrix())
        return Trajectory(np.array(poses).reshape(-1, 4, 4), np.array(self.stamps_ns, dtype=np.int64), np.arange(len(self.stamps_ns)))
