"""A small explicit registry of dataset readers, and `open_sequence` that picks one."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from a2do_slam.config import DatasetConfig
from a2do_slam.errors import DataError
from a2do_slam.types import LIDAR_SENSORS, Sequence


@dataclass(frozen=True)
class Reader:
    name: str
    detect: Callable[[Path], bool]
    open: Callable[..., Sequence]  # (path, config, progress) -> Sequence
    description: str


READERS: dict[str, Reader] = {}


def register_reader(name: str, detect: Callable[[Path], bool], description: str):
    """Decorator: register `open(path, config, progress) -> Sequence` under `name` (progress:
    see open_sequence; a reader that opens quickly ignores it)."""

    def wrap(open_fn: Callable[..., Sequence]):
        READERS[name] = Reader(name, detect, open_fn, description)
        return open_fn

    return wrap


def detect_kind(path: Path) -> str:
    for reader in READERS.values():
        if reader.detect(path):
            return reader.name
    known = ", ".join(f"{r.name} ({r.description})" for r in READERS.values())
    raise DataError(path, f"no reader recognises this layout; known: {known}")


def reader_kind(path: Path | str, config: DatasetConfig | None = None) -> str:
    """The reader that would open `path` (config.kind, or detected from the layout), without
    opening it; DataError where the path is missing or no reader knows it."""
    from a2do_slam.datasets import bags, euroc, kitti  # noqa: F401  (registers the readers)

    config = config or DatasetConfig()
    path = Path(path)
    if not path.exists():
        raise DataError(path, "no such file or directory")
    kind = detect_kind(path) if config.kind == "auto" else config.kind
    if kind not in READERS:
        raise DataError(path, f"unknown dataset kind '{kind}'; known: {', '.join(READERS)}")
    return kind


def open_sequence(path: Path | str, config: DatasetConfig | None = None, progress: Callable[[int, int | None], None] | None = None) -> Sequence:
    """Open the sequence at `path` with the reader named in config (or detected); a LiDAR named
    in config.lidar_sensor replaces the model the reader found. progress(done, total): how far a
    reader that goes through the whole container on opening (a bag) is, in messages (total None
    where the container does not say)."""
    config = config or DatasetConfig()
    sequence = READERS[reader_kind(path, config)].open(Path(path), config, progress)
    if config.lidar_sensor != "auto" and sequence.calibration.lidar is not None:
        sequence.calibration = dataclasses.replace(sequence.calibration, lidar=LIDAR_SENSORS[config.lidar_sensor])
    return sequence
