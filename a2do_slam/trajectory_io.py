"""Trajectory files: KITTI (12 floats a line), KITTI with a leading frame index, and TUM.

KITTI lines are the row-major top 3x4 of T_world_body. TUM lines are
`t x y z qx qy qz qw` with t in seconds. Writes are atomic: a file is either complete or absent.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.errors import DataError, TrajectoryFormatError
from a2do_slam.trajectory import Trajectory

FORMATS = ("kitti", "kitti-indexed", "tum")
NS_PER_S = 1_000_000_000


def seconds_to_ns(seconds: np.ndarray | float) -> np.ndarray:
    """Seconds (float or decimal text already parsed) to integer nanoseconds, rounded."""
    return np.round(np.asarray(seconds, dtype=np.float64) * NS_PER_S).astype(np.int64)


def ns_to_seconds(stamps_ns: np.ndarray) -> np.ndarray:
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    return (stamps_ns // NS_PER_S).astype(np.float64) + (stamps_ns % NS_PER_S).astype(np.float64) / NS_PER_S


def parse_seconds_ns(text: str) -> int:
    """Decimal seconds text ('1403715273.26214') to integer nanoseconds, exactly."""
    text = text.strip()
    sign = -1 if text.startswith("-") else 1
    whole, _, frac = text.lstrip("+-").partition(".")
    if "e" in text.lower():
        return int(round(float(text) * NS_PER_S))
    return sign * (int(whole or "0") * NS_PER_S + int((frac + "000000000")[:9]))


def _read_rows(path: Path) -> list[tuple[int, list[float], str]]:
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "trajectory file not found")
    rows = []
    with open(path) as f:
        for line_no, line in enumerate(f, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            try:
                values = [float(v) for v in text.replace(",", " ").split()]
            except ValueError:
                raise TrajectoryFormatError(path, f"line {line_no}: not a list of numbers") from None
            if not np.all(np.isfinite(values)):
                raise TrajectoryFormatError(path, f"line {line_no}: NaN or Inf value")
            rows.append((line_no, values, text.replace(",", " ").split()[0]))
    if not rows:
        raise TrajectoryFormatError(path, "no poses in file")
    return rows


def detect_format(path: Path) -> str:
    """'kitti', 'kitti-indexed' or 'tum', from the number of columns of the first pose line."""
    _, first, _ = _read_rows(path)[0]
    by_width = {12: "kitti", 13: "kitti-indexed", 8: "tum"}
    if len(first) not in by_width:
        raise TrajectoryFormatError(path, f"{len(first)} columns: expected 12 (KITTI), 13 (indexed KITTI) or 8 (TUM)")
    return by_width[len(first)]


def _check_width(path: Path, rows: list[tuple[int, list[float], str]], width: int, fmt: str) -> np.ndarray:
    for line_no, values, _ in rows:
        if len(values) != width:
            raise TrajectoryFormatError(path, f"line {line_no}: {len(values)} columns, {fmt} needs {width}")
    return np.array([v for _, v, _ in rows], dtype=np.float64)


def _poses_from_3x4(flat: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (flat.shape[0], 1, 1))
    poses[:, :3, :4] = flat.reshape(-1, 3, 4)
    return poses


def read_kitti_times(path: Path) -> np.ndarray:
    """A KITTI `times.txt` (seconds, one per line) as stamps_ns."""
    rows = _read_rows(Path(path))
    _check_width(Path(path), rows, 1, "times.txt")
    return np.array([parse_seconds_ns(token) for _, _, token in rows], dtype=np.int64)


def read_trajectory(path: Path | str, fmt: str = "auto", times_path: Path | str | None = None) -> Trajectory:
    """Read a trajectory file. KITTI files get stamps from `times_path` when given."""
    path = Path(path)
    if fmt == "auto":
        fmt = detect_format(path)
    rows = _read_rows(path)
    if fmt == "kitti":
        data = _check_width(path, rows, 12, "KITTI")
        traj = Trajectory(_poses_from_3x4(data), None, np.arange(len(data)))
    elif fmt == "kitti-indexed":
        data = _check_width(path, rows, 13, "indexed KITTI")
        indices = data[:, 0]
        if np.any(indices != np.round(indices)) or np.any(np.diff(indices) <= 0):
            raise TrajectoryFormatError(path, "frame indices must be increasing integers")
        traj = Trajectory(_poses_from_3x4(data[:, 1:]), None, indices.astype(np.int64))
    elif fmt == "tum":
        data = _check_width(path, rows, 8, "TUM")
        stamps_ns = np.array([parse_seconds_ns(token) for _, _, token in rows], dtype=np.int64)
        if np.any(np.diff(stamps_ns) <= 0):
            bad = int(np.argmax(np.diff(stamps_ns) <= 0)) + 1
            raise TrajectoryFormatError(path, f"line {rows[bad][0]}: timestamps must increase")
        poses = np.tile(np.eye(4), (len(data), 1, 1))
        poses[:, :3, 3] = data[:, 1:4]
        poses[:, :3, :3] = geometry.quat_wxyz_to_rotation(geometry.quat_xyzw_to_wxyz(data[:, 4:8]))
        traj = Trajectory(poses, stamps_ns, None)
    else:
        raise ValueError(f"unknown trajectory format {fmt!r}; expected one of {FORMATS}")
    if times_path is not None and traj.stamps_ns is None:
        stamps_ns = read_kitti_times(Path(times_path))
        if stamps_ns.shape[0] <= int(traj.frame_indices.max()):
            raise DataError(times_path, f"{stamps_ns.shape[0]} times for frame indices up to {int(traj.frame_indices.max())}")
        traj.stamps_ns = stamps_ns[traj.frame_indices]
    return traj


def _umask() -> int:
    """The process's file-mode creation mask (reading it means setting it: set back at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: Path, text: str) -> None:
    """Write text so that the file is either complete or absent."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        # mkstemp makes the file private (0600); the written file gets what open() would give.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def format_kitti_line(T_world_body: np.ndarray, frame_index: int | None = None) -> str:
    values = " ".join(f"{v:.9e}" for v in T_world_body[:3, :4].reshape(-1))
    return values if frame_index is None else f"{frame_index} {values}"


def format_tum_line(stamp_ns: int, T_world_body: np.ndarray) -> str:
    seconds = f"{stamp_ns // NS_PER_S}.{stamp_ns % NS_PER_S:09d}"
    quat_xyzw = geometry.quat_wxyz_to_xyzw(geometry.rotation_to_quat_wxyz(T_world_body[:3, :3]))
    return f"{seconds} " + " ".join(_decimal9(v) for v in (*T_world_body[:3, 3], *quat_xyzw))


def _decimal9(value: float) -> str:
    """`value` with 9 decimals; one that rounds to zero is 0.000000000 whatever its sign (a
    coordinate of 1e-16 m, whose sign is rounding noise, does not make a rerun's file differ)."""
    text = f"{value:.9f}"
    return "0.000000000" if text == "-0.000000000" else text


def write_trajectory(path: Path | str, traj: Trajectory, fmt: str) -> None:
    """Write `traj` as 'kitti', 'kitti-indexed' or 'tum' (atomically)."""
    if fmt == "kitti":
        lines = [format_kitti_line(T) for T in traj.poses_T_world_body]
    elif fmt == "kitti-indexed":
        if traj.frame_indices is None:
            raise ValueError("an indexed KITTI file needs frame indices")
        lines = [format_kitti_line(T, int(i)) for i, T in zip(traj.frame_indices, traj.poses_T_world_body)]
    elif fmt == "tum":
        if traj.stamps_ns is None:
            raise ValueError("a TUM file needs stamps")
        lines = [format_tum_line(int(s), T) for s, T in zip(traj.stamps_ns, traj.poses_T_world_body)]
    else:
        raise ValueError(f"unknown trajectory format {fmt!r}; expected one of {FORMATS}")
    header = "# timestamp tx ty tz qx qy qz qw\n" if fmt == "tum" else ""
    atomic_write_text(Path(path), header + "\n".join(lines) + "\n")
