"""Ray casting with Intel Embree (embreex): a static scene built once, plus moving objects.

A cast over several scenes keeps, per ray, the nearest hit of any of them; the hit's normal is
normalised and its material looked up once, after the merge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

NO_HIT = -1


@dataclass
class Hits:
    """Per ray: range (m, inf on a miss), unit surface normal (world, facing the ray), material,
    object id."""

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
        self.face_material = np.asarray(face_material)
        self.face_object = np.asarray(face_object)

    def intersect(self, origins32: np.ndarray, directions32: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw hits of float32 rays: range (inf on a miss), primitive id (-1), geometric normal."""
        out = self._scene.run(origins32, directions32, output=1)
        prim = out["primID"]
        range_m = np.where(prim >= 0, out["tfar"], np.float32(np.inf))
        return range_m, prim, out["Ng"]

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """origins, directions: (N, 3); directions unit length."""
        return cast_scenes([self], origins, directions)


def cast_scenes(scenes: list[Scene], origins: np.ndarray, directions: np.ndarray) -> Hits:
    """The nearest hit per ray over all scenes."""
    o = np.ascontiguousarray(origins, dtype=np.float32)
    d = np.ascontiguousarray(directions, dtype=np.float32)
    n = len(d)
    range_m, prim, normal = scenes[0].intersect(o, d)
    which = np.zeros(n, dtype=np.int8)
    for s, scene in enumerate(scenes[1:], start=1):
        r, p, ng = scene.intersect(o, d)
        closer = np.flatnonzero(r < range_m)
        range_m[closer], prim[closer], which[closer], normal[closer] = r[closer], p[closer], s, ng[closer]
    hit = prim >= 0
    # Unit normals facing the ray.
    norm = np.sqrt(np.einsum("ij,ij->i", normal, normal))
    facing = np.where(np.einsum("ij,ij->i", normal, d) > 0, -1.0, 1.0).astype(np.float32)
    normal = normal * (facing / np.where(norm > 0, norm, 1.0))[:, None]
    material = np.full(n, NO_HIT, dtype=np.int16)
    object_id = np.full(n, NO_HIT, dtype=np.int64)
    for s, scene in enumerate(scenes):
        mine = hit & (which == s)
        material[mine] = scene.face_material[prim[mine]]
        object_id[mine] = scene.face_object[prim[mine]]
    return Hits(range_m.astype(np.float64), normal, material, object_id)
