"""Moving cars on the street grid, each on its own route at its own speed."""

from __future__ import annotations

import numpy as np

from a2do_slam.simulation.drive import Drive, SpeedProfile
from a2do_slam.simulation.raycast import Scene
from a2do_slam.simulation.town import MATERIAL_IDS, Town, _MeshBuilder, route_waypoints


class Traffic:
    def __init__(self, town: Town, rng: np.random.Generator, count: int = 12, horizon_s: float = 3600.0):
        self.cars = []
        for _ in range(count):
            speed = float(rng.uniform(5.0, 11.0))
            waypoints = route_waypoints(town, rng, speed * horizon_s * 0.02 + 4 * town.style.block_m, lane_offset_m=-1.8 if rng.random() < 0.5 else 1.8)
            drive = Drive(waypoints, SpeedProfile(speed, (), (), ()), 1.0)
            offset_s = float(rng.uniform(0.0, 0.5 * drive.path_length_m / speed))
            self.cars.append((drive, speed, offset_s))

    def scene_at(self, stamp_ns: int) -> Scene:
        builder = _MeshBuilder()
        t_s = stamp_ns * 1e-9
        for k, (drive, speed, offset_s) in enumerate(self.cars):
            # Loop along the route: cars go round and round their own path.
            period_s = drive.path_length_m / speed
            tau = (t_s + offset_s) % max(period_s - 1.0, 1.0)
            pose = drive.poses(np.array([int(tau * 1e9)])).poses_T_world_body[0]
            yaw = float(np.arctan2(pose[1, 0], pose[0, 0]))
            c = pose[:3, 3]
            builder.box((c[0], c[1], 0.75), (4.4, 1.8, 1.0), "car", yaw, 100_000 + k)
            builder.box((c[0], c[1], 1.45), (2.3, 1.6, 0.5), "car", yaw, 100_000 + k)
        vertices, faces, materials, objects = builder.build()
        return Scene(vertices[faces], materials, objects)

    @property
    def material(self) -> int:
        return MATERIAL_IDS["car"]
