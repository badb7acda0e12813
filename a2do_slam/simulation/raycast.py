"""Ray casting with Intel Embree (embreex): a static scene built once, plus moving objects."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

NO_HIT = -1


@dataclass
class Hits:
    """Per ray: range (m, inf on a miss), unit surface normal (world), material, object id."""

    range_m: np.ndarray
    normal: np.ndarray
    material: np.ndarray
    object_id: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.range_m)


class Scene:
    def __init__(self, triangles: np.ndarray, face_material: np.ndarray, face_object: np.ndarray):
        """triangles: (F, 3, 3) world coordinates."""
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, np.ascontiguousarray(triangles, dtype=np.float32))
        self.face_material = face_material
        self.face_object = face_object

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """origins, directions: (N, 3); directions unit length."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        out = self._scene.run(o, d, output=1)
        prim = out["primID"]
        hit = prim >= 0
        range_m = np.where(hit, out["tfar"].astype(np.float64), np.inf)
        normal = out["Ng"].astype(np.float64)
        norm = np.linalg.norm(normal, axis=1, keepdims=True)
        normal = np.where(norm > 0, normal / np.where(norm > 0, norm, 1.0), 0.0)
        # Normals face the ray.
        flip = np.sum(normal * d, axis=1) > 0
        normal[flip] *= -1
        safe = np.where(hit, prim, 0)
        material = np.where(hit, self.face_material[safe], NO_HIT).astype(np.int16)
        obj = np.where(hit, self.face_object[safe], NO_HIT)
        return Hits(range_m, normal, material, obj)


def nearest(a: Hits, b: Hits) -> Hits:
    """Per ray, the nearer of two casts (static scene and moving objects)."""
    take_b = b.range_m < a.range_m
    return Hits(
        np.where(take_b, b.range_m, a.range_m),
        np.where(take_b[:, None], b.normal, a.normal),
        np.where(take_b, b.material, a.material),
        np.where(take_b, b.object_id, a.object_id),
    )
