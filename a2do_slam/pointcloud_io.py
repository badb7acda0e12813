"""PLY point clouds (binary little-endian, x y z float32 and optional red green blue uchar), as
Open3D, CloudCompare and trimesh read them."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def write_ply(path: Path | str, points_xyz: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
    """Write atomically: the file is complete or absent."""
    path = Path(path)
    points_xyz = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors_rgb is not None:
        colors_rgb = np.asarray(colors_rgb).reshape(-1, 3)
        if len(colors_rgb) != len(points_xyz):
            raise ValueError(f"{len(colors_rgb)} colours for {len(points_xyz)} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(len(points_xyz), dtype=fields)
    rows["x"], rows["y"], rows["z"] = points_xyz.T
    if colors_rgb is not None:
        rows["red"], rows["green"], rows["blue"] = colors_rgb.astype(np.uint8).T
    types = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(rows)}"]
    header += [f"property {types[t]} {name}" for name, t in fields] + ["end_header"]
    tmp = path.with_name(f".{path.name}.tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rows.tobytes())
    os.replace(tmp, path)


def read_ply(path: Path | str) -> tuple[np.ndarray, np.ndarray | None]:
    """Read what `write_ply` writes: (N, 3) float64 points and (N, 3) uint8 colours or None."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: only binary little-endian PLY is read")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    names = [line.split()[2] for line in header if line.startswith("property")]
    dtype = [(n, "<f4" if n in "xyz" else "u1") for n in names]
    rows = np.frombuffer(data[end + len(b"end_header\n"):], dtype=dtype, count=count)
    xyz = np.stack([rows["x"], rows["y"], rows["z"]], axis=1).astype(np.float64)
    rgb = np.stack([rows["red"], rows["green"], rows["blue"]], axis=1) if "red" in names else None
    return xyz, rgb
