"""The learned odometry source: `A2doOdometry.step(frame) -> Motion | None`.

Keeps the previous frame's processed inputs and the encoded features of the last `context_steps`
steps. Each step runs the filters and the decoder from a zero state over that context, so the
network sees at inference exactly what it saw in training (windows of S - 1 steps, the newest
last); the encoders, which cost most, run once per frame. A model with the translation prior also
keeps the previous scan's full-resolution range image for the LiDAR alignment
(frontend.lidar_prior), one with the camera's prior the previous image (frontend.visual_prior);
their results are in each Motion's diagnostics. A frame without an image or with an empty scan
has that modality dropped (not a crash). The covariance is the per-step one times the
checkpoint's scales (the translation's apart where a prior's is taken and where the network's
own is) and, for the smoother, its factor inflation; with `visual_prior_rescue` a camera the
filter dropped is taken where its calibrated sigma is below the network's, with
`visual_prior_veto` a camera the filter kept is dropped where the step decoded without it has the
smaller calibrated sigma, with `drop_failed_visual_prior` a step whose road solve failed has no
camera, and with `bridge_failed_visual_prior_steps` such a step after one whose camera the
filter kept takes that step's translation again; with `drop_failed_lidar_prior` a step whose
LiDAR alignment failed has no LiDAR. An LVIO that fuses its two priors (`fuse_priors`) says
the LiDAR's share of each axis (`lidar_weight`); without camera geometry it takes the LiDAR's alone.
The network sees the IMU in its own frame, the body's, or where the body has a camera's axes a car's
frame at the body's origin (frontend.network_frame): a level camera's, or, levelled by gravity,
one found from a standstill's mean specific force where the run found one, else when the second
frame's IMU samples say where up is (the first frame held till then);
the priors' diagnostics are in that frame, the Motion in the body's.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import torch

from a2do_slam import geometry
from a2do_slam.types import Calibration, CameraIntrinsics, Frame, LidarModel, Motion
from frontend.imu_prior import StepCoverage, gyro_rotation_prior
from frontend.lidar_prior import INLIER_SHARE as LIDAR_INLIER_SHARE
from frontend.lidar_prior import QUALITY_NAMES, LidarTranslationPrior
from frontend.model import MODALITIES, A2do
from frontend.network_frame import body_is_camera, motion_to_body, R_body_network
from frontend.projection import ProjectionConfig, frame_inputs
from frontend.visual_prior import QUALITY_NAMES as VISUAL_QUALITY_NAMES
from frontend.visual_prior import DEFAULT_CAMERA_HEIGHT_M, VISUAL_INLIER_SHARE, VISUAL_PRIOR_FEATURES, VisualTranslationPrior
from frontend.visual_rotation import CameraRotation

log = logging.getLogger(__name__)

SOURCE_NAME = "learned"
DROPPABLE = {"lidar": "points", "visual": "image"}  # modality -> the Frame field a missing sensor leaves empty
# A step with neither gyro samples nor a LiDAR alignment has no rotation (a model with the rotation
# prior takes the gyro's): its rotation sigma, so that the smoother takes the rotation from any other source.
UNKNOWN_ROTATION_SIGMA_RAD = 0.5


def decode_window(model: A2do, context: list[tuple], state_only: bool = True) -> tuple[dict, tuple | None]:
    """The decoder over a window of (feats, present, rot_prior, lidar_prior, visual_prior) steps
    from a zero state, as training's windows run: the last step's outputs and the state before
    it. With state_only the earlier steps give their state alone (no one reads their heads)."""
    state = state_before = out = None
    for k, (feats, present, rot_prior, lidar_prior, visual_prior) in enumerate(context):
        last = k == len(context) - 1
        state_before = state
        out = model.step(feats, present, state, rot_prior=rot_prior, lidar_prior=lidar_prior, visual_prior=visual_prior, state_only=state_only and not last)
        state = out["state"]
    return out, state_before


class A2doOdometry:
    name = SOURCE_NAME

    def __init__(
        self, model: A2do, covariance_scale: float | list[float] = 1.0, device: str | torch.device = "cpu", projection: ProjectionConfig | None = None,
        context_steps: int = 10, T_body_imu: np.ndarray | None = None, factor_inflation=None, lidar: LidarModel | None = None,
        drop_modalities: tuple[str, ...] = (), camera: CameraIntrinsics | None = None, T_body_cam: np.ndarray | None = None,
        own_translation_scale=None, camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M, level_camera_by_gravity: bool = False,
        gravity_accel_m_s2: np.ndarray | None = None, covariance_scale_without_gyro=None, gyro_rotation_sigma_rad=None,
    ):
        unknown = set(drop_modalities) - set(DROPPABLE)
        if unknown:
            raise ValueError(f"unknown modalities to drop: {', '.join(sorted(unknown))} (droppable: {', '.join(DROPPABLE)})")
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.covariance_scale = np.broadcast_to(np.asarray(covariance_scale, np.float64), (6,)).copy()  # per DoF
        # The translation's scale on the steps where it is the network's own, not a prior's.
        self.own_translation_scale = self.covariance_scale[3:].copy() if own_translation_scale is None else np.asarray(own_translation_scale, np.float64)
        # On a step without gyro samples that took the scans' rotation: the scale fitted on such
        # steps (frontend.train.calibrate, without_gyro), where the model file has one.
        self.covariance_scale_without_gyro = None if covariance_scale_without_gyro is None else np.broadcast_to(np.asarray(covariance_scale_without_gyro, np.float64), (6,)).copy()
        # Where a step's rotation is the gyro's as it is: its sigma per axis, fitted on the gyro's
        # errors (frontend.train.calibrate, gyro_rotation_sigma), where the model file has one; the
        # network's rotation sigma reads what the LiDAR and camera see, which the gyro does not.
        self.gyro_rotation_sigma_rad = None if gyro_rotation_sigma_rad is None else np.asarray(gyro_rotation_sigma_rad, np.float64)
        # Per DoF, times the scale: a Motion's covariance is what the smoother's factor uses, and
        # the network's errors persist from step to step (frontend.train.validate). Ones: per step.
        self.factor_inflation = np.ones(6) if factor_inflation is None else np.asarray(factor_inflation, np.float64)
        c = model.config
        self.projection = projection or ProjectionConfig(height=c.lidar_hw[0], width=c.lidar_hw[1])
        self.context_steps = max(1, int(context_steps))
        self.camera_height_m = float(camera_height_m)
        self.level_camera_by_gravity = bool(level_camera_by_gravity)
        # A standstill's mean specific force (3,) in the IMU frame to level the camera by; None: the first two frames' samples.
        self.gravity_accel_m_s2 = None if gravity_accel_m_s2 is None else np.asarray(gravity_accel_m_s2, np.float64).reshape(1, 3)
        # The LiDAR's translation prior (for models that correct it), from the sensor's own geometry.
        self.lidar_prior = LidarTranslationPrior(lidar, cfg=c.lidar_prior_config) if c.uses_translation_prior else None
        self._set_geometry(camera, T_body_cam, T_body_imu)
        # Sensors treated as missing in every frame (to measure what each one is worth).
        self._blank = {DROPPABLE[m]: None for m in drop_modalities}
        self._prev = None
        self._prev_stamp_ns: int | None = None
        # (features (1, M, D), present (1, M), gyro rotation prior (1, 3), LiDAR prior (1, PRIOR_WIDTH) or
        # None, camera prior (1, 7) or None) of the last steps
        self._context: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]] = []
        # The last step whose camera the filter kept (translation (3,), calibrated variance (3,),
        # its length in s) and how many failed road solves it has bridged since.
        self._camera_step: tuple[np.ndarray, np.ndarray, float] | None = None
        self._bridged = 0
        self._held: Frame | None = None  # a camera body's first frame, until its frame is known
        self._rotation_warned: set[str] = set()  # where a step's rotation came from other than the gyro, once warned
        self._gyro_coverage = StepCoverage()  # where a gap in the stream leaves a step without the gyro's rotation

    def _set_geometry(self, camera: CameraIntrinsics | None, T_body_cam: np.ndarray | None, T_body_imu: np.ndarray | None) -> None:
        """The sequence's camera and extrinsics; the network's frame the body's, or, where the body
        is the camera, one found at the first step (frontend.network_frame)."""
        self.camera = camera
        self.T_body_cam = None if T_body_cam is None else np.asarray(T_body_cam, np.float64)
        self.T_body_imu = None if T_body_imu is None else np.asarray(T_body_imu, np.float64)
        self.camera_body = body_is_camera(self.T_body_cam)
        self._use_network_frame(self._initial_network_frame())

    def _initial_network_frame(self) -> np.ndarray | None:
        """R_body_net: the body's own axes; a level camera's where the body is the camera; where
        that camera is to be levelled by gravity, levelled by the standstill's, or None (found at
        the first step)."""
        if not self.camera_body:
            return np.eye(3)
        if not self.level_camera_by_gravity:
            return R_body_network(self.T_body_imu, None)
        return None if self.gravity_accel_m_s2 is None else R_body_network(self.T_body_imu, self.gravity_accel_m_s2)

    def _use_network_frame(self, R_body_net: np.ndarray | None) -> None:
        """Inputs in the network's frame from here on: the IMU's and the camera's extrinsics into
        it, the camera prior's geometry (None: not known yet)."""
        self.R_body_net = R_body_net
        self.visual_prior = None
        self.camera_rotation = None
        if R_body_net is None:
            return
        T_net_body = np.eye(4)
        T_net_body[:3, :3] = R_body_net.T
        self.T_net_imu = T_net_body if self.T_body_imu is None else T_net_body @ self.T_body_imu
        if self.model.config.rotation_prior and self.camera is not None and self.T_body_cam is not None:
            # For a step with neither gyro samples nor a LiDAR alignment: the camera's rotation.
            self.camera_rotation = CameraRotation(self.camera, T_net_body @ self.T_body_cam)
        if self.model.config.uses_visual_prior and self.camera is not None and self.T_body_cam is not None:
            # A camera body has the camera's height over the road; a LiDAR body the model's own.
            height_m = self.camera_height_m if self.camera_body else None
            self.visual_prior = VisualTranslationPrior(self.camera, T_net_body @ self.T_body_cam, self.model.config.visual_prior_config, height_m=height_m)
        # else a model that needs the camera's geometry says so at its first step

    def use_calibration(self, calibration: Calibration) -> None:
        """Take a sequence's extrinsics and sensor models (and start afresh)."""
        if self.lidar_prior is not None:
            self.lidar_prior = LidarTranslationPrior(calibration.lidar, cfg=self.model.config.lidar_prior_config)
        self._set_geometry(calibration.camera, calibration.T_body_cam, calibration.T_body_imu)
        if self.visual_prior is None and self.R_body_net is not None and self.model.config.fuse_priors:  # (a levelled camera: made at its first step)
            log.warning("no camera intrinsics or T_body_cam in the calibration: the LiDAR's translation is taken alone, without the camera's to fuse it with")
        self.reset()

    @classmethod
    def from_checkpoint(
        cls, path, device="cpu", T_body_imu: np.ndarray | None = None, per_step: bool = False, lidar: LidarModel | None = None,
        drop_modalities: tuple[str, ...] = (), camera: CameraIntrinsics | None = None, T_body_cam: np.ndarray | None = None,
        camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M, level_camera_by_gravity: bool = False, gravity_accel_m_s2: np.ndarray | None = None,
    ) -> "A2doOdometry":
        """The model of a checkpoint; T_body_imu (the sequence's calibration) turns the gyro's
        rotation into the body frame for models that correct it, lidar (the calibration's sensor
        model) sets the LiDAR prior's image, camera and T_body_cam the camera prior's geometry (for
        models that take it). per_step: the per-step covariance, without the
        checkpoint's factor inflation (the default run's; coverage is measured on it).
        drop_modalities: sensors (lidar, visual) treated as missing in every frame. camera_height_m:
        the camera's height over the road where the body is the camera (the road prior's scale);
        level_camera_by_gravity: that camera's up from gravity in the first two frames' IMU
        samples, not its own -y (a camera mounted pitched or rolled); gravity_accel_m_s2: a
        standstill's mean specific force (3,) in the IMU frame to take that up from instead."""
        from frontend.checkpoint import load_checkpoint

        model, blob = load_checkpoint(path, device)
        window = blob.get("extra", {}).get("training_config", {}).get("window", 11)
        inflation = None if per_step else blob.get("factor_inflation")
        return cls(
            model, blob.get("covariance_scale", 1.0), device, context_steps=window - 1, T_body_imu=T_body_imu, factor_inflation=inflation, lidar=lidar,
            drop_modalities=drop_modalities, camera=camera, T_body_cam=T_body_cam, own_translation_scale=blob.get("own_translation_scale"),
            camera_height_m=camera_height_m, level_camera_by_gravity=level_camera_by_gravity, gravity_accel_m_s2=gravity_accel_m_s2,
            covariance_scale_without_gyro=blob.get("covariance_scale_without_gyro"), gyro_rotation_sigma_rad=blob.get("gyro_rotation_sigma_rad"),
        )

    @property
    def last_stamp_ns(self) -> int | None:
        """The stamp of the last frame seen (the start of the next motion)."""
        return self._prev_stamp_ns

    def reset(self) -> None:
        self._prev, self._prev_stamp_ns, self._context = None, None, []
        self._gyro_coverage = StepCoverage()
        self._camera_step, self._bridged, self._held = None, 0, None
        if self.camera_body and self.level_camera_by_gravity:
            self._use_network_frame(self._initial_network_frame())  # the standstill's, or found again from the next frames' IMU
        if self.lidar_prior is not None:
            self.lidar_prior.reset()
        if self.visual_prior is not None:
            self.visual_prior.reset()
        if self.camera_rotation is not None:
            self.camera_rotation.reset()

    def _rescue_camera(self, out: dict, visual_prior: torch.Tensor, pose: np.ndarray, logvar: np.ndarray) -> bool:
        """On a step whose translation is the network's own: put the camera's translation and its
        sigma into pose and logvar (6,) instead if its calibrated variance (summed over the axes)
        is the smaller; True if it did."""
        prior_logvar = out["visual_prior_logvar"][0].double().cpu().numpy()
        if self._translation_variance(prior_logvar, own=False) >= self._translation_variance(logvar[3:], own=True):
            return False
        pose[3:] = visual_prior[0, :3].double().cpu().numpy()
        logvar[3:] = prior_logvar
        return True

    def _translation_variance(self, logvar: np.ndarray, own: bool) -> float:
        """The calibrated translation variance of a step (summed over the axes) from its logvar (3,)."""
        return float(np.sum(np.exp(logvar) * (self.own_translation_scale if own else self.covariance_scale[3:])))

    def _veto_camera(self, out: dict, dropped: dict) -> bool:
        """On a step whose translation is the camera's: True if the same step decoded without the
        camera (`dropped`, its translation the network's own) has the smaller calibrated variance."""
        if bool(dropped["prior_taken"][0] > 0.5):
            return False  # another prior's translation (the LiDAR's): not the comparison made here
        prior_var = self._translation_variance(out["logvar"][0, 3:].double().cpu().numpy(), own=False)
        return self._translation_variance(dropped["logvar"][0, 3:].double().cpu().numpy(), own=True) < prior_var

    def _bridge_camera(self, pose: np.ndarray, logvar: np.ndarray, dt_s: float) -> bool:
        """On a step whose road solve failed: put the last camera step's translation, scaled to
        this step's length in time, and its variance grown for the steps bridged, into pose and
        logvar (6,); False (nothing changed) past the limit or without a camera step to hold."""
        c = self.model.config
        if self._camera_step is None or self._bridged >= c.bridge_failed_visual_prior_steps:
            return False
        t_prev, var_prev, dt_prev_s = self._camera_step
        self._bridged += 1
        # A car's velocity turns with it: the same translation in the body frame of each step.
        pose[3:] = t_prev * (dt_s / max(dt_prev_s, 1e-6))
        var = var_prev + (self._bridged * c.bridge_accel_m_s2 * dt_s**2) ** 2  # (3,) calibrated, m^2
        logvar[3:] = np.log(var / self.covariance_scale[3:])  # the taken-prior scale applies below
        return True

    def step(self, frame: Frame) -> Motion | None:
        if self.R_body_net is None:
            # A camera body levelled by gravity: its first frame is held until the second's IMU samples say where up is.
            if self._held is None:
                self._held, self._prev_stamp_ns = frame, int(frame.stamp_ns)
                return None
            held, self._held, self._prev_stamp_ns = self._held, None, None
            accel = np.concatenate([held.imu.accel_m_s2, frame.imu.accel_m_s2]) if len(held.imu) + len(frame.imu) else None
            self._use_network_frame(R_body_network(self.T_body_imu, accel))
            self._step_network(held)
        motion = self._step_network(frame)
        if motion is None or not self.camera_body:
            return motion
        T_prev_curr, covariance = motion_to_body(motion.T_prev_curr, motion.covariance, self.R_body_net)
        return dataclasses.replace(motion, T_prev_curr=T_prev_curr, covariance=covariance)

    def _say_where_the_rotation_comes_from(self, frame_index: int, rotation_from: str) -> None:
        """A warning the first time a step without gyro samples covering it (a run without an IMU, or
        a gap in it) takes its rotation from elsewhere, or has none."""
        if rotation_from == "network" or rotation_from in self._rotation_warned:
            return
        self._rotation_warned.add(rotation_from)
        if rotation_from == "lidar":
            log.warning("frame %d: no gyro samples covering the step: the learned odometry takes its rotation from the LiDAR's scans (point-to-plane, all six degrees of freedom) on such steps", frame_index)
        elif rotation_from == "camera":
            log.warning("frame %d: no gyro samples covering the step and no LiDAR alignment: the learned odometry takes its rotation from the camera (the essential matrix of tracked corners) on such steps", frame_index)
        else:
            log.warning(
                "frame %d: no gyro samples covering the step, no LiDAR alignment and no camera rotation: the learned odometry has no rotation there (its sigma set to %g rad) on such steps",
                frame_index, UNKNOWN_ROTATION_SIGMA_RAD,
            )

    @torch.no_grad()
    def _step_network(self, frame: Frame) -> Motion | None:
        """One frame's motion in the network's frame."""
        c = self.model.config
        if c.uses_visual_prior and self.visual_prior is None and not c.fuse_priors:
            raise ValueError("this model takes the camera's translation from the road: it needs the camera's intrinsics and T_body_cam")
        if self._blank:
            frame = dataclasses.replace(frame, **self._blank)
        current = frame_inputs(frame, self._prev_stamp_ns, self.projection, c.rgb_hw, c.imu_samples, self.T_net_imu[:3, :3])
        covered_by_gyro = self._gyro_coverage.covers(frame.imu.stamps_ns, int(frame.stamp_ns))
        prev, self._prev = self._prev, current
        step_start_ns, self._prev_stamp_ns = self._prev_stamp_ns, int(frame.stamp_ns)
        if prev is None:
            if self.lidar_prior is not None:
                self.lidar_prior.step(frame.points, np.zeros(3))  # keeps the scan for the next step
            if self.visual_prior is not None:
                self.visual_prior.step(frame.image, np.zeros(3))  # keeps the image
            if self.camera_rotation is not None:
                self.camera_rotation.step(frame.image, solve=False)
            return None
        d = self.device
        # Stack previous and current frames on channels: (1, 6, H, W); IMU (1, 2, S, 6).
        vertex = torch.cat([prev["vertex"], current["vertex"]], 0)[None].to(d)
        normal = torch.cat([prev["normal"], current["normal"]], 0)[None].to(d)
        rgb = torch.cat([prev["rgb"], current["rgb"]], 0)[None].to(d)
        imu = torch.stack([prev["imu"], current["imu"]], 0)[None].to(d)
        present = (prev["present"] * current["present"])[None].to(d)
        dt_s = (int(frame.stamp_ns) - step_start_ns) * 1e-9
        # A gap in the stream inside the step: its samples would hold one rate across it, and are not taken.
        rotvec, from_gyro = gyro_rotation_prior(frame.imu, step_start_ns, int(frame.stamp_ns), self.T_net_imu) if covered_by_gyro else (np.zeros(3), False)
        rotation_from = "gyro" if from_gyro else "none"
        lidar_prior = None
        if self.lidar_prior is not None:
            if from_gyro:  # the gyro's rotation, or the scans' started from it (lidar_prior_rotation)
                row, rotvec, rotation_from = self.lidar_prior.step_with_gyro(frame.points, rotvec, frame.point_times_s, dt_s)
            else:
                # No gyro samples for the step (no IMU, or a gap in it): the rotation from the scans.
                row, scans_rotvec = self.lidar_prior.step_without_gyro(frame.points, frame.point_times_s, dt_s)
                if scans_rotvec is not None:
                    rotvec, rotation_from = scans_rotvec, "lidar"
            lidar_prior = torch.from_numpy(row)[None].to(d)  # (1, PRIOR_WIDTH)
            if c.drop_failed_lidar_prior and not bool(lidar_prior[0, LIDAR_INLIER_SHARE] > 0):
                present = present.clone()
                present[0, MODALITIES.index("lidar")] = 0.0  # a failed alignment: no LiDAR this step
        if self.camera_rotation is not None:
            # Neither the gyro nor the scans gave a rotation: the camera's (each image kept for the next step).
            camera_rotvec = self.camera_rotation.step(frame.image, solve=rotation_from == "none")
            if camera_rotvec is not None:
                rotvec, rotation_from = camera_rotvec, "camera"
        if not c.rotation_prior:
            rotation_from = "network"  # a model that predicts the rotation itself (the prior only aligns the scans)
        if not from_gyro:
            self._say_where_the_rotation_comes_from(frame.index, rotation_from)
        rot_prior = torch.as_tensor(rotvec, dtype=torch.float32)[None].to(d)  # (1, 3)
        visual_prior, failed_solve = None, False
        if c.uses_visual_prior and self.visual_prior is None:  # an LVIO that fuses, without camera geometry: the LiDAR's alone
            visual_prior = torch.zeros(1, VISUAL_PRIOR_FEATURES, device=d)
        if self.visual_prior is not None:
            rotation_sigma = self.camera_rotation.sigma_rad if rotation_from == "camera" else None  # the camera's rotation: its error into the road solve too
            visual_prior = torch.from_numpy(self.visual_prior.step(frame.image, rotvec, rotation_sigma))[None].to(d)  # (1, 7)
            failed_solve = c.drop_failed_visual_prior and not bool(visual_prior[0, VISUAL_INLIER_SHARE] > 0)
            if failed_solve:
                present = present.clone()
                present[0, MODALITIES.index("visual")] = 0.0  # a failed road solve: no camera this step
        self._context.append((self.model.encode(vertex, normal, rgb, imu), present, rot_prior, lidar_prior, visual_prior))
        self._context = self._context[-self.context_steps :]
        out, state_before = decode_window(self.model, self._context)
        feats, present_k, rot_prior_k, lidar_prior_k, visual_prior_k = self._context[-1]
        # A camera the filter kept, dropped all the same where the step without it has the smaller sigma.
        vetoed = False
        if c.visual_prior_veto and bool(out["keep"][0, 1] > 0.5) and bool(out["prior_taken"][0] > 0.5):
            forced = out["keep"].clone()
            forced[:, 1] = 0.0
            dropped = self.model.step(feats, present_k, state_before, forced, rot_prior_k, lidar_prior_k, visual_prior_k)
            vetoed = self._veto_camera(out, dropped)
            out = dropped if vetoed else out
        pose = out["pose"][0].double().cpu().numpy()
        logvar = out["logvar"][0].double().cpu().numpy()
        prior_taken = bool(out["prior_taken"][0] > 0.5)
        # A camera the filter dropped, taken all the same where its sigma is below the network's.
        rescued = c.visual_prior_rescue and not prior_taken and bool(present[0, 1] > 0.5) and self._rescue_camera(out, visual_prior, pose, logvar)
        prior_taken = prior_taken or rescued
        # A failed road solve between good ones: the last camera step held (a bridge, when enabled).
        bridged = bool(c.bridge_failed_visual_prior_steps) and failed_solve and not prior_taken and self._bridge_camera(pose, logvar, dt_s)
        prior_taken = prior_taken or bridged
        # Held for the bridge: a camera translation the filter kept, not one the rescue took (at
        # night in the rain the rescue's rare steps are the failed prior's, and holding one for
        # 20 steps took the held-out static rainy night from 18.6 to 28.8 % t_rel).
        lidar_taken = lidar_prior is not None and bool(out["keep"][0, 0] > 0.5) and bool(lidar_prior[0, LIDAR_INLIER_SHARE] > 0)
        camera_kept = visual_prior is not None and bool(out["keep"][0, 1] > 0.5) and not lidar_taken
        if camera_kept:
            self._camera_step = (pose[3:].copy(), np.exp(logvar[3:]) * self.covariance_scale[3:], dt_s)
            self._bridged = 0
        elif not bridged:
            self._camera_step = None  # a step of the network's own: nothing to hold any more
        T_prev_curr = geometry.make_pose(geometry.so3_exp(pose[:3]), pose[3:])
        step_scale = self.covariance_scale
        if not from_gyro and rotation_from == "lidar" and self.covariance_scale_without_gyro is not None:
            step_scale = self.covariance_scale_without_gyro  # the scans' rotation and a deskewed sweep: errors of their own
        scale = step_scale if prior_taken else np.r_[step_scale[:3], self.own_translation_scale]
        covariance = np.diag(np.exp(logvar) * self.factor_inflation * scale)  # rotation first, as GTSAM
        if rotation_from == "none":
            covariance[:3, :3] = np.eye(3) * UNKNOWN_ROTATION_SIGMA_RAD**2  # the model's rotation is the gyro's (corrected), and there is none
        elif rotation_from == "gyro" and self.gyro_rotation_sigma_rad is not None and not c.rotation_correction:
            covariance[:3, :3] = np.diag(self.gyro_rotation_sigma_rad**2 * self.factor_inflation[:3])  # the gyro's rotation, its own sigma
        elif rotation_from == "camera" and not c.rotation_correction:
            inflation = np.sqrt(self.factor_inflation)
            covariance[:3, :3] = inflation[:3, None] * self.camera_rotation.covariance() * inflation[None, :3]  # the camera's rotation, its sigma
            if prior_taken and self.visual_prior is not None:  # the road's translation, solved with that rotation: its error too
                covariance[3:, 3:] += inflation[3:, None] * self.visual_prior.last_rotation_covariance * inflation[None, 3:]
        keep = out["keep"][0].cpu().numpy()
        keep_prob = out["keep_prob"][0].cpu().numpy()
        diagnostics = {
            "keep_prob": {m: float(keep_prob[i]) for i, m in enumerate(MODALITIES)},
            "keep": {m: bool(keep[i] > 0.5) for i, m in enumerate(MODALITIES)},
            "spatial_keep_ratio": float(out["spatial_keep_ratio"][0]),
            "prior_taken": prior_taken,
            "camera_rescued": rescued,
            "camera_vetoed": vetoed,
            "camera_bridged": bridged,
            "present": {m: bool(present[0, i] > 0.5) for i, m in enumerate(MODALITIES)},
            "rotation_from": rotation_from,
        }
        if rotation_from == "camera":  # the corners the camera's rotation came from
            diagnostics["camera_rotation"] = dict(self.camera_rotation.last_quality)
        if "lidar_weight" in out:  # per axis, the LiDAR prior's share of a translation fused with the camera's
            diagnostics["lidar_weight"] = out["lidar_weight"][0].double().cpu().numpy().tolist()
        if lidar_prior is not None:  # what the LiDAR alignment alone gave, and how well it fitted
            values = lidar_prior[0].double().cpu().numpy()
            diagnostics["lidar_prior"] = {"t_m": values[:3].tolist(), **{k: float(v) for k, v in zip(QUALITY_NAMES, values[3:])}}
        if self.visual_prior is not None:  # what the camera's road alignment alone gave
            values = visual_prior[0].double().cpu().numpy()
            diagnostics["visual_prior"] = {"t_m": values[:3].tolist(), **{k: float(v) for k, v in zip(VISUAL_QUALITY_NAMES, values[3:])}}
        return Motion(T_prev_curr, covariance, SOURCE_NAME, int(frame.stamp_ns), diagnostics)
