"""PLY point clouds (binary little-endian, x y z float32 and optional red green blue uchar), as
Open3D, CloudCompare and trimesh read them."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np


class PlyWriter:
    """A PLY written in parts (a large map, tile by tile): the rows go to a side file and, on
    close, the header with the final count and the rows become the file, atomically."""

    def __init__(self, path: Path | str, with_colors: bool):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("red", "u1"), ("green", "u1"), ("blue", "u1")] if with_colors else [])
        self.count = 0
        self._body_path = self.path.with_name(f".{self.path.name}.rows")
        self._body = open(self._body_path, "wb")

    def write(self, points_xyz: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
        points_xyz = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
        with_colors = len(self.fields) == 6
        if with_colors != (colors_rgb is not None):
            raise ValueError(f"{self.path}: the file was opened {'with' if with_colors else 'without'} colours")
        rows = np.empty(len(points_xyz), dtype=self.fields)
        rows["x"], rows["y"], rows["z"] = points_xyz.T
        if with_colors:
            colors_rgb = np.asarray(colors_rgb).reshape(-1, 3)
            if len(colors_rgb) != len(points_xyz):
                raise ValueError(f"{len(colors_rgb)} colours for {len(points_xyz)} points")
            rows["red"], rows["green"], rows["blue"] = colors_rgb.astype(np.uint8).T
        self._body.write(rows.tobytes())
        self.count += len(rows)

    def close(self) -> None:
        self._body.close()
        types = {"<f4": "float", "u1": "uchar"}
        header = ["ply", "format binary_little_endian 1.0", f"element vertex {self.count}"]
        header += [f"property {types[t]} {name}" for name, t in self.fields] + ["end_header"]
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "wb") as f, open(self._body_path, "rb") as body:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            shutil.copyfileobj(body, f, 1 << 22)
        os.replace(tmp, self.path)
        self._body_path.unlink()

    def __enter__(self) -> "PlyWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # nothing half-written is left behind
            self._body.close()
            self._body_path.unlink(missing_ok=True)


def write_ply(path: Path | str, points_xyz: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
    """Write atomically: the file is complete or absent."""
    with PlyWriter(path, colors_rgb is not None) as writer:
        writer.write(points_xyz, colors_rgb)


def read_ply(path: Path | str, max_points: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Read what `write_ply` writes: (N, 3) float64 points and (N, 3) uint8 colours or None.
    With max_points, an evenly strided subset of at most that many (the file is memory-mapped,
    so a large map is not read whole)."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(4096)
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    header = head[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: only binary little-endian PLY is read")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    names = [line.split()[2] for line in header if line.startswith("property")]
    dtype = np.dtype([(n, "<f4" if n in "xyz" else "u1") for n in names])
    offset = end + len(b"end_header\n")
    if path.stat().st_size < offset + count * dtype.itemsize:
        raise ValueError(f"{path}: {count} points announced, the file is shorter")
    rows = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(count,)) if count else np.zeros(0, dtype)
    if max_points is not None and count > max_points:
        rows = rows[:: int(np.ceil(count / max_points))]
    xyz = np.stack([rows["x"], rows["y"], rows["z"]], axis=1).astype(np.float64)
    rgb = np.stack([rows["red"], rows["green"], rows["blue"]], axis=1) if "red" in names else None
    return xyz, None if rgb is None else np.array(rgb)
