"""A contact sheet: the same place under every condition, plus a LiDAR bird's-eye view."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from a2do_slam import geometry
from a2do_slam.simulation.conditions import CLEAR_NOON, Conditions
from a2do_slam.simulation.scenarios import get_scenario
from a2do_slam.simulation.writer import T_CAM0_VELO, build_world

PREVIEW_CONDITIONS = {
    "clear noon": CLEAR_NOON,
    "foggy noon": Conditions(fog_beta_per_m=0.035),
    "rainy night": Conditions(rain=0.7, night=1.0, glare=0.3),
    "night": Conditions(night=1.0),
    "heavy rain": Conditions(rain=1.0),
    "glare + lens occlusion": Conditions(glare=0.6, lens_occlusion=0.6),
}


def bird_eye_view(points: np.ndarray, size_px: int = 376, extent_m: float = 50.0) -> np.ndarray:
    img = np.zeros((size_px, size_px, 3), np.uint8)
    scale = size_px / (2 * extent_m)
    u = (size_px / 2 - points[:, 1] * scale).astype(int)
    v = (size_px / 2 - points[:, 0] * scale).astype(int)
    ok = (u >= 0) & (u < size_px) & (v >= 0) & (v < size_px)
    z = np.clip((points[ok, 2] + 2.0) / 6.0, 0, 1)
    img[v[ok], u[ok]] = np.stack([255 * (1 - z), 180 * np.ones_like(z), 255 * z], axis=1).astype(np.uint8)
    return img


def contact_sheet(out_png: Path, scenario_name: str = "Town05_dynamic_clear_noon", seed: int = 0, frame: int = 30) -> Path:
    world = build_world(get_scenario(scenario_name), frame + 1, seed)
    stamp = int(world.stamps_ns[frame])
    cast = world.cast_at(stamp)
    tiles = []
    for label, conditions in PREVIEW_CONDITIONS.items():
        rng = np.random.default_rng(seed)
        T_world_lidar = world.T_world_lidar(np.array([stamp]))[0]
        image, _ = world.camera.render(cast, T_world_lidar @ geometry.inverse(T_CAM0_VELO), conditions, rng, world.street_lights)
        points, _ = world.lidar.scan(cast, world.T_world_lidar(stamp + world.lidar.column_offsets_ns()), conditions, rng)
        bev = bird_eye_view(points, image.shape[0])
        tile = np.hstack([image, bev])
        cv2.putText(tile, f"{label}: {len(points)} LiDAR points", (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 0), 2)
        tiles.append(tile)
    sheet = np.vstack(tiles)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out_png
