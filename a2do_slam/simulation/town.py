"""A procedural town per seed: streets on a block grid, facades, sidewalks and curbs, uneven
ground, poles, trees, parked cars, and a driving route through the streets.

Every triangle carries a material id (see MATERIALS); the sensors shade and reflect by it.
Styles differ in block size, building height and setback, vegetation and street furniture.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

# Material ids: name, LiDAR reflectivity (0-1), base RGB colour.
MATERIALS = {
    0: ("ground", 0.25, (96, 104, 86)),
    1: ("road", 0.12, (70, 70, 74)),
    2: ("sidewalk", 0.30, (150, 146, 140)),
    3: ("facade", 0.45, (176, 160, 140)),
    4: ("window", 0.08, (60, 72, 90)),
    5: ("pole", 0.55, (90, 90, 96)),
    6: ("trunk", 0.30, (90, 66, 44)),
    7: ("foliage", 0.35, (60, 110, 50)),
    8: ("car", 0.60, (150, 30, 30)),
    9: ("roof", 0.40, (120, 80, 70)),
    10: ("marking", 0.70, (230, 230, 220)),
}
MATERIAL_IDS = {name: mid for mid, (name, _, _) in MATERIALS.items()}
REFLECTIVITY = np.array([MATERIALS[i][1] for i in range(len(MATERIALS))], dtype=np.float32)
BASE_RGB = np.array([MATERIALS[i][2] for i in range(len(MATERIALS))], dtype=np.float32) / 255.0


@dataclass(frozen=True)
class TownStyle:
    name: str
    blocks: tuple[int, int]
    block_m: float
    road_half_width_m: float
    sidewalk_m: float
    building_height_m: tuple[float, float]
    building_width_m: tuple[float, float]
    setback_m: tuple[float, float]
    gap_probability: float
    tree_spacing_m: float
    pole_spacing_m: float
    parked_car_probability: float
    guardrail: bool = False
    verge_bushes_per_100m2: float = 0.0  # scattered bushes beyond the roadside (highway verges)


STYLES = {
    "downtown": TownStyle("downtown", (4, 4), 90.0, 6.0, 3.5, (12.0, 45.0), (8.0, 22.0), (0.0, 1.5), 0.05, 0.0, 22.0, 0.5),
    "suburb": TownStyle("suburb", (4, 3), 120.0, 5.0, 2.5, (5.0, 9.0), (9.0, 16.0), (5.0, 12.0), 0.35, 9.0, 35.0, 0.3),
    "highway": TownStyle("highway", (3, 2), 260.0, 8.0, 1.5, (6.0, 14.0), (20.0, 60.0), (6.0, 20.0), 0.3, 8.0, 25.0, 0.05, guardrail=True, verge_bushes_per_100m2=0.5),
}


@dataclass
class Town:
    style: TownStyle
    seed: int
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    face_material: np.ndarray  # (F,) int8
    face_object: np.ndarray  # (F,) int32: building / object id, for per-object colour
    intersections: np.ndarray  # (I, J, 2) street grid nodes, world x y
    extent_m: tuple[float, float]
    parked_car_boxes: list = field(default_factory=list)

    @property
    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]


_UNIT_BOX = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
_UNIT_BOX_VERTICES = np.asarray(_UNIT_BOX.vertices, dtype=np.float64)
_UNIT_BOX_FACES = np.asarray(_UNIT_BOX.faces, dtype=np.int64)


class _MeshBuilder:
    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.materials: list[np.ndarray] = []
        self.objects: list[np.ndarray] = []
        self.count = 0
        self.next_object = 0

    def add(self, mesh: trimesh.Trimesh, material: str, obj: int | None = None) -> None:
        if obj is None:
            obj = self.next_object
            self.next_object += 1
        self.vertices.append(np.asarray(mesh.vertices, dtype=np.float64))
        self.faces.append(np.asarray(mesh.faces, dtype=np.int64) + self.count)
        self.materials.append(np.full(len(mesh.faces), MATERIAL_IDS[material], dtype=np.int8))
        self.objects.append(np.full(len(mesh.faces), obj, dtype=np.int32))
        self.count += len(mesh.vertices)

    def box(self, center, extents, material: str, yaw: float = 0.0, obj: int | None = None) -> None:
        """An axis-aligned box turned by yaw about z (12 triangles, outward normals)."""
        half = np.asarray(extents, dtype=np.float64) / 2
        c, s_ = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        vertices = (_UNIT_BOX_VERTICES * half) @ R.T + np.asarray(center, dtype=np.float64)
        self.add_arrays(vertices, _UNIT_BOX_FACES, material, obj)

    def add_arrays(self, vertices: np.ndarray, faces: np.ndarray, material: str, obj: int | None = None) -> None:
        if obj is None:
            obj = self.next_object
            self.next_object += 1
        self.vertices.append(vertices)
        self.faces.append(faces + self.count)
        self.materials.append(np.full(len(faces), MATERIAL_IDS[material], dtype=np.int8))
        self.objects.append(np.full(len(faces), obj, dtype=np.int32))
        self.count += len(vertices)

    def build(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (
            np.concatenate(self.vertices).astype(np.float32),
            np.concatenate(self.faces).astype(np.int32),
            np.concatenate(self.materials),
            np.concatenate(self.objects),
        )


def _heightfield(builder: _MeshBuilder, rng, x0, x1, y0, y1, z0: float, roughness_m: float, cell_m: float, material: str) -> None:
    """A rough surface: white roughness on a grid of cell_m around height z0."""
    nx, ny = max(2, int(round((x1 - x0) / cell_m)) + 1), max(2, int(round((y1 - y0) / cell_m)) + 1)
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = z0 + rng.normal(scale=roughness_m, size=X.shape)
    vertices = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    builder.add_arrays(vertices, faces, material)


def _facade_row(builder: _MeshBuilder, rng, style: TownStyle, start, direction, length, outward) -> None:
    """Buildings along one side of a street, fronts facing the street (outward = away from it)."""
    s = 0.0
    yaw = np.arctan2(direction[1], direction[0])
    while s < length - 4.0:
        width = min(rng.uniform(*style.building_width_m), length - s)
        if rng.random() < style.gap_probability:
            s += width
            continue
        height = rng.uniform(*style.building_height_m)
        depth = rng.uniform(8.0, 18.0)
        setback = rng.uniform(*style.setback_m)
        center = start + direction * (s + width / 2) + outward * (setback + depth / 2)
        obj = builder.next_object
        builder.next_object += 1
        builder.box(np.r_[center, height / 2], (width - 0.4, depth, height), "facade", yaw, obj)
        # Irregular roofline: a setback top storey or a parapet.
        if rng.random() < 0.5:
            top = rng.uniform(2.0, 5.0)
            builder.box(np.r_[center + outward * rng.uniform(0.5, 2.5), height + top / 2], (width * rng.uniform(0.4, 0.8), depth * 0.6, top), "roof", yaw, obj)
        # Windows: shallow insets on the street face, in a grid of storeys.
        front = start + direction * (s + width / 2) + outward * (setback - 0.05)
        storey = 3.2
        n_up = int((height - 1.0) / storey)
        n_across = max(1, int((width - 1.0) / 2.6))
        for i in range(n_up):
            for j in range(n_across):
                if rng.random() < 0.15:
                    continue
                along = (j - (n_across - 1) / 2) * 2.6
                c = front + direction * along
                builder.box(np.r_[c, 1.6 + i * storey], (1.4, 0.14, 1.6), "window", yaw, obj)
        # A recessed or protruding entrance now and then.
        if rng.random() < 0.4:
            builder.box(np.r_[front + outward * -0.3, 1.5], (rng.uniform(2.0, 4.0), 0.8, 3.0), "facade", yaw, obj)
        s += width


def generate_town(style_name: str, seed: int, roughness_m: float = 0.03) -> Town:
    """The town for (style, seed): same inputs, same geometry."""
    style = STYLES[style_name]
    rng = np.random.default_rng(seed)
    builder = _MeshBuilder()
    nbx, nby = style.blocks
    B = style.block_m
    xs = np.arange(nbx + 1) * B
    ys = np.arange(nby + 1) * B
    margin = 40.0
    w = style.road_half_width_m
    sw = style.sidewalk_m
    # Open ground below everything, then rough asphalt streets with centre-line dashes.
    _heightfield(builder, rng, -margin, xs[-1] + margin, -margin, ys[-1] + margin, -0.12, roughness_m, 2.0, "ground")
    for x in xs:
        _heightfield(builder, rng, x - w, x + w, -w, ys[-1] + w, 0.0, roughness_m * 0.6, 1.0, "road")
    for y in ys:
        _heightfield(builder, rng, -w, xs[-1] + w, y - w, y + w, 0.005, roughness_m * 0.6, 1.0, "road")
    for x in xs:
        for y0 in np.arange(0, ys[-1], 6.0):
            builder.box((x, y0 + 1.5, 0.045), (0.15, 3.0, 0.01), "marking")
    for y in ys:
        for x0 in np.arange(0, xs[-1], 6.0):
            builder.box((x0 + 1.5, y, 0.045), (3.0, 0.15, 0.01), "marking")
    # Each block: sidewalks raised by a 15 cm curb, then facades, poles, trees, parked cars.
    parked = []
    for i in range(nbx):
        for j in range(nby):
            bx0, bx1, by0, by1 = xs[i] + w, xs[i + 1] - w, ys[j] + w, ys[j + 1] - w
            inner = (bx1 - bx0, by1 - by0)
            builder.box(((bx0 + bx1) / 2, (by0 + by1) / 2, 0.075), (inner[0], inner[1], 0.15), "sidewalk")
            edges = [  # start, direction, length, outward normal (into the block)
                (np.array([bx0 + sw, by0 + sw]), np.array([1.0, 0.0]), inner[0] - 2 * sw, np.array([0.0, 1.0])),
                (np.array([bx1 - sw, by1 - sw]), np.array([-1.0, 0.0]), inner[0] - 2 * sw, np.array([0.0, -1.0])),
                (np.array([bx1 - sw, by0 + sw]), np.array([0.0, 1.0]), inner[1] - 2 * sw, np.array([-1.0, 0.0])),
                (np.array([bx0 + sw, by1 - sw]), np.array([0.0, -1.0]), inner[1] - 2 * sw, np.array([1.0, 0.0])),
            ]
            for start, direction, length, outward in edges:
                _facade_row(builder, rng, style, start, direction, length, outward)
                curb_line = start - outward * (sw - 0.4)
                yaw = np.arctan2(direction[1], direction[0])
                for s in np.arange(rng.uniform(3, 10), length, style.pole_spacing_m):
                    p = curb_line + direction * s
                    pole = trimesh.creation.cylinder(radius=0.12, height=6.0, sections=8)
                    pole.apply_translation([p[0], p[1], 3.15])
                    builder.add(pole, "pole")
                if style.tree_spacing_m > 0:
                    for s in np.arange(rng.uniform(2, 6), length, style.tree_spacing_m):
                        if rng.random() < 0.25:
                            continue
                        p = curb_line + direction * s + outward * 0.6
                        h = rng.uniform(2.5, 4.0)
                        trunk = trimesh.creation.cylinder(radius=0.18, height=h, sections=8)
                        trunk.apply_translation([p[0], p[1], h / 2 + 0.15])
                        builder.add(trunk, "trunk")
                        crown = trimesh.creation.icosphere(subdivisions=1, radius=rng.uniform(1.5, 2.8))
                        crown.apply_scale([1.0, 1.0, rng.uniform(0.8, 1.3)])
                        crown.apply_translation([p[0], p[1], h + 1.5])
                        builder.add(crown, "foliage")
                if style.guardrail:
                    # A guardrail on posts every 4 m, with a sign gantry post now and then.
                    rail = start - outward * (sw - 0.25)
                    mid = rail + direction * length / 2
                    builder.box(np.r_[mid, 0.85], (length if abs(direction[0]) > 0 else 0.1, 0.1 if abs(direction[0]) > 0 else length, 0.3), "pole")
                    for s in np.arange(2.0, length, 4.0):
                        p = rail + direction * s
                        builder.box((p[0], p[1], 0.45), (0.12, 0.12, 0.9), "pole")
                    for s in np.arange(rng.uniform(20, 60), length, rng.uniform(60, 120)):
                        p = rail + direction * s + outward * 1.0
                        builder.box((p[0], p[1], 2.5), (0.4, 0.4, 5.0), "pole")
                        builder.box((p[0], p[1], 5.5), (2.5 if abs(direction[0]) > 0 else 0.2, 0.2 if abs(direction[0]) > 0 else 2.5, 1.2), "facade")
                    # Noise barriers: wall panels of varying height with gaps, a few metres back.
                    s = rng.uniform(0, 20)
                    while s < length - 10:
                        panel = rng.uniform(10, 40)
                        if rng.random() < 0.6:
                            c = rail + direction * (s + panel / 2) + outward * 3.0
                            h = rng.uniform(2.0, 4.0)
                            along = min(panel, length - s)
                            builder.box((c[0], c[1], h / 2), (along if abs(direction[0]) > 0 else 0.3, 0.3 if abs(direction[0]) > 0 else along, h), "facade")
                            # The panels hang between steel posts every 4.5 m, proud of the face.
                            for t in np.arange(0.0, along + 1e-6, 4.5):
                                q = rail + direction * (s + t) + outward * 2.75
                                builder.box((q[0], q[1], (h + 0.3) / 2), (0.25 if abs(direction[0]) > 0 else 0.35, 0.35 if abs(direction[0]) > 0 else 0.25, h + 0.3), "pole")
                        s += panel + rng.uniform(3, 15)
                if style.verge_bushes_per_100m2 > 0:
                    # Verges: bushes scattered 4-30 m from the curb (behind the barriers).
                    area_m2 = length * 26.0
                    for _ in range(rng.poisson(style.verge_bushes_per_100m2 * area_m2 / 100.0)):
                        p = curb_line + direction * rng.uniform(0.0, length) + outward * rng.uniform(4.0, 30.0)
                        r = rng.uniform(0.4, 1.4)
                        bush = trimesh.creation.icosphere(subdivisions=1, radius=r)
                        bush.apply_scale([rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.6), rng.uniform(0.5, 0.9)])
                        bush.apply_translation([p[0], p[1], 0.15 + 0.4 * r])
                        builder.add(bush, "foliage")
                # Parked cars in the lane next to the curb.
                lane = start - outward * (sw + 1.1)
                for s in np.arange(rng.uniform(5, 12), length - 5, 7.0):
                    if rng.random() > style.parked_car_probability:
                        continue
                    c = lane + direction * s
                    obj = builder.next_object
                    builder.next_object += 1
                    builder.box((c[0], c[1], 0.75), (4.3, 1.8, 1.0), "car", yaw, obj)
                    builder.box((c[0], c[1], 1.45), (2.4, 1.6, 0.5), "car", yaw, obj)
                    parked.append((c, yaw))
    # The far side of the perimeter streets is built up too.
    X1, Y1 = xs[-1], ys[-1]
    outer = [
        (np.array([-w, -w - sw]), np.array([1.0, 0.0]), X1 + 2 * w, np.array([0.0, -1.0])),
        (np.array([X1 + w, Y1 + w + sw]), np.array([-1.0, 0.0]), X1 + 2 * w, np.array([0.0, 1.0])),
        (np.array([X1 + w + sw, -w]), np.array([0.0, 1.0]), Y1 + 2 * w, np.array([1.0, 0.0])),
        (np.array([-w - sw, Y1 + w]), np.array([0.0, -1.0]), Y1 + 2 * w, np.array([-1.0, 0.0])),
    ]
    for start, direction, length, outward in outer:
        builder.box(np.r_[start + direction * length / 2 + outward * sw / 2, 0.075], (abs(direction[0]) * length + abs(outward[0]) * sw, abs(direction[1]) * length + abs(outward[1]) * sw, 0.15), "sidewalk")
        _facade_row(builder, rng, style, start + outward * sw, direction, length, outward)
    vertices, faces, materials, objects = builder.build()
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    return Town(style, seed, vertices, faces, materials, objects, grid, (xs[-1], ys[-1]), parked)


def route_waypoints(town: Town, rng: np.random.Generator, length_m: float, lane_offset_m: float = 1.8) -> np.ndarray:
    """A drive through the street grid: a random walk over intersections (no U-turns), in the
    right-hand lane, with corners rounded so the spline through the waypoints stays smooth."""
    grid = town.intersections
    ni, nj = grid.shape[:2]
    node = (0, 0)
    heading = (1, 0)
    nodes = [node]
    travelled = 0.0
    while travelled < length_m:
        options = []
        for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            if d == (-heading[0], -heading[1]):
                continue
            nxt = (node[0] + d[0], node[1] + d[1])
            if 0 <= nxt[0] < ni and 0 <= nxt[1] < nj:
                options.append(d)
        # Prefer going straight, so streets are long enough to reach speed.
        weights = np.array([3.0 if d == heading else 1.0 for d in options])
        d = options[rng.choice(len(options), p=weights / weights.sum())]
        node = (node[0] + d[0], node[1] + d[1])
        heading = d
        nodes.append(node)
        travelled += town.style.block_m
    return waypoints_through(town, nodes, lane_offset_m)


def waypoints_through(town: Town, nodes: list[tuple[int, int]], lane_offset_m: float = 1.8) -> np.ndarray:
    """Lane waypoints (M, 2) along a walk over neighbouring intersections, corners rounded."""
    grid = town.intersections
    points = np.array([grid[n] for n in nodes], dtype=np.float64)
    waypoints = []
    corner = min(12.0, 0.3 * town.style.block_m)
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        direction = (b - a) / np.linalg.norm(b - a)
        right = np.array([direction[1], -direction[0]])
        seg_len = np.linalg.norm(b - a)
        for f in np.arange(corner, seg_len - corner + 1e-6, 15.0):
            waypoints.append(a + direction * f + right * lane_offset_m)
    return np.array(waypoints)
