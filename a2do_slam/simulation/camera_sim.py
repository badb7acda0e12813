"""A pinhole RGB camera shaded from the same scene the LiDAR sees.

Per pixel a ray is cast; the surface colour is the material's, varied per object and textured
with value noise in world coordinates; light is sun (Lambert) plus sky ambient by day, and at night
a little ambient, the car's headlight cones and street lights on the poles. Degradations:
fog by Koschmieder's law I = J t + A (1 - t), t = exp(-beta d); rain as streaks, drops and blur;
glare as a bloom and veil; lens occlusion as a dark blurred blot; shot noise that grows at night.
"""

from __future__ import annotations

import cv2
import numpy as np

from a2do_slam.simulation.conditions import Conditions
from a2do_slam.simulation.town import BASE_RGB, MATERIAL_IDS
from a2do_slam.types import CameraIntrinsics

SUN_DIR = np.array([0.45, 0.35, 0.82]) / np.linalg.norm([0.45, 0.35, 0.82])
AIRLIGHT = np.array([0.78, 0.80, 0.82])
SKY_TOP = np.array([0.35, 0.55, 0.85])
SKY_HORIZON = np.array([0.75, 0.82, 0.90])
BASE_RGB_F32 = BASE_RGB.astype(np.float32)
FACADE_LIKE = [MATERIAL_IDS["facade"], MATERIAL_IDS["car"], MATERIAL_IDS["roof"]]
GAMMA_LEVELS = 16384
GAMMA_TABLE = (np.linspace(0.0, 1.0, GAMMA_LEVELS) ** (1 / 2.2) * 255.0 + 0.5).astype(np.uint8)


def _hash_noise(cells: np.ndarray, seed: int) -> np.ndarray:
    """A deterministic value in [0, 1) per integer cell (N, 3)."""
    h = (cells[:, 0] * 73856093) ^ (cells[:, 1] * 19349663) ^ (cells[:, 2] * 83492791) ^ (seed * 2654435761)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / np.float32(65536.0)


class CameraSimulator:
    def __init__(self, intrinsics: CameraIntrinsics, seed: int = 0):
        self.intrinsics = intrinsics
        self.seed = seed
        u, v = np.meshgrid(np.arange(intrinsics.width) + 0.5, np.arange(intrinsics.height) + 0.5)
        rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], axis=-1)
        # Unit rays in the camera frame (x right, y down, z forward), (H*W, 3).
        self.rays_cam = (rays / np.linalg.norm(rays, axis=-1, keepdims=True)).reshape(-1, 3).astype(np.float32)

    def render(
        self, cast, T_world_cam: np.ndarray, conditions: Conditions, rng: np.random.Generator, lights_world: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB image and (H, W) float32 depth along the ray (inf for sky).
        Shading runs in float32 (the image ends in 8 bits)."""
        H, W = self.intrinsics.height, self.intrinsics.width
        f32 = np.float32
        # (H*W, 3) rays in the world frame (cv2.transform: a 3x3 over many points, fast).
        dirs = cv2.transform(self.rays_cam[:, None, :], T_world_cam[:3, :3].astype(f32))[:, 0, :]
        origin = T_world_cam[:3, 3]
        hits = cast(np.broadcast_to(origin, dirs.shape), dirs)
        depth = hits.range_m.astype(f32)
        hit = hits.hit
        p = origin + dirs.astype(np.float64) * np.where(hit, hits.range_m, 0.0)[:, None]
        mat = np.clip(hits.material, 0, None)
        albedo = np.where(hit[:, None], BASE_RGB_F32[mat], f32(0.0))
        # Per-object tint and texture: coarse and fine value noise in world coordinates.
        obj_tint = f32(0.75) + f32(0.5) * _hash_noise(np.stack([hits.object_id, hits.object_id * 7, np.zeros_like(hits.object_id)], 1).astype(np.int64), self.seed + 1)
        facade_like = np.isin(hits.material, FACADE_LIKE)
        albedo[facade_like] *= obj_tint[facade_like, None] * np.array([1.0, 0.95, 0.9], dtype=f32)
        coarse = _hash_noise(np.floor(p / 0.5).astype(np.int64), self.seed)
        fine = _hash_noise(np.floor(p / 0.08).astype(np.int64), self.seed + 2)
        albedo *= (f32(0.75) + f32(0.3) * coarse + f32(0.2) * fine)[:, None]
        n = hits.normal
        night = f32(conditions.night)
        sun = np.clip(n @ SUN_DIR.astype(f32), 0.0, None)
        light = (f32(1.0) - night) * (f32(0.35) + f32(0.75) * sun)
        if night > 0:
            light = light + night * f32(0.006)
            # Headlights: two cones along the camera's forward axis, falling off with distance.
            forward = T_world_cam[:3, 2].astype(f32)
            cos_angle = dirs @ forward
            cone = np.clip((cos_angle - f32(0.90)) / f32(0.10), 0.0, 1.0) ** 2
            light = light + night * cone * f32(8.0) / np.maximum(depth, f32(2.0)) ** 2 * hit
            if lights_world is not None and len(lights_world):
                near = lights_world[np.linalg.norm(lights_world[:, :2] - origin[:2], axis=1) < 80.0]
                p_hit = p[hit].astype(f32)
                lamp = np.zeros(len(p_hit), dtype=f32)
                for L in near.astype(f32):
                    d2 = np.einsum("ij,ij->i", p_hit - L, p_hit - L)
                    lamp += f32(3.0) / np.maximum(d2, f32(1.0))
                light[hit] += night * lamp
        color = albedo * light[:, None]
        # Sky.
        up = np.clip(dirs[~hit, 2], 0.0, 1.0)[:, None]
        color[~hit] = (SKY_HORIZON.astype(f32) * (1 - up) + SKY_TOP.astype(f32) * up) * (f32(1.0) - f32(0.995) * night)
        # Fog (Koschmieder): transmission t = exp(-beta d) towards the airlight.
        if conditions.fog_beta_per_m > 0:
            t = np.exp(f32(-conditions.fog_beta_per_m) * np.where(hit, depth, f32(1e4)))
            air = (AIRLIGHT * (1.0 - 0.9 * conditions.night)).astype(f32)
            color = color * t[:, None] + air * (1.0 - t[:, None])
        img = color.reshape(H, W, 3)
        img = self._lens_effects(img, conditions, rng).astype(f32, copy=False)
        # Shot noise (photon counts, Gaussian at these counts; relatively stronger in the dark)
        # and read noise.
        photons = 1000.0
        sigma = np.sqrt(np.clip(img, 0.0, 4.0) * f32(1.0 / photons) + f32(0.002**2))
        img = img + sigma * rng.standard_normal(img.shape, dtype=f32)
        # Display gamma 1/2.2 and 8 bits, through a table.
        levels = np.clip(img, 0.0, 1.0) * f32(GAMMA_LEVELS - 1) + f32(0.5)
        return GAMMA_TABLE[levels.astype(np.uint16)], depth.reshape(H, W)

    def _lens_effects(self, img: np.ndarray, c: Conditions, rng: np.random.Generator) -> np.ndarray:
        H, W = img.shape[:2]
        if c.rain > 0:
            streaks = np.zeros((H, W), np.float32)
            for _ in range(int(400 * c.rain)):
                x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
                length = int(rng.integers(8, 30))
                cv2.line(streaks, (x, y), (x + int(rng.integers(-3, 4)), y + length), 1.0, 1)
            streaks = cv2.GaussianBlur(streaks, (3, 3), 0)
            img = img * (1 - 0.35 * streaks[..., None]) + 0.35 * streaks[..., None] * 0.8
            for _ in range(int(12 * c.rain)):
                x, y, r = int(rng.integers(0, W)), int(rng.integers(0, H)), int(rng.integers(8, 25))
                y0, y1, x0, x1 = max(0, y - r), min(H, y + r), max(0, x - r), min(W, x + r)
                if y1 - y0 > 2 and x1 - x0 > 2:
                    img[y0:y1, x0:x1] = cv2.GaussianBlur(img[y0:y1, x0:x1].astype(np.float32), (0, 0), r / 2.0)
            k = int(1 + 4 * c.rain) * 2 + 1
            img = cv2.GaussianBlur(img.astype(np.float32), (k, k), 0)
        if c.glare > 0:
            # By day the low sun with a veil over the image; at night oncoming headlights.
            yy, xx = np.mgrid[0:H, 0:W]
            cx, cy = (W * 0.62, H * 0.35) if c.night < 0.5 else (W * 0.56, H * 0.52)
            width = 0.12 * W if c.night < 0.5 else 0.035 * W
            blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * width**2))
            veil = 0.25 * (1.0 - c.night)
            img = img + c.glare * (2.5 * blob[..., None] + veil)
        if c.lens_occlusion > 0:
            mask = np.zeros((H, W), np.float32)
            cv2.ellipse(mask, (int(W * 0.3), int(H * 0.7)), (int(W * 0.25 * c.lens_occlusion) + 1, int(H * 0.5 * c.lens_occlusion) + 1), 15, 0, 360, 1.0, -1)
            mask = cv2.GaussianBlur(mask, (0, 0), 15)
            img = img * (1 - 0.9 * mask[..., None])
        return img
