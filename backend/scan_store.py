"""Keyframe point clouds by keyframe index, in memory or on disk.

On disk (`path` given) every cloud is appended as float32 rows to one file and only its offset,
row count and width stay in memory, so the map and the loop detector of a long drive hold a few
bytes per keyframe instead of its points. A cloud is read back when it is needed: for the ICP
check of a loop candidate, and when the map is built.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np


class ScanStore:
    def __init__(self, path: Path | str | None = None):
        self.path = None if path is None else Path(path)
        self._memory: dict[int, np.ndarray] = {}
        self._index: dict[int, tuple[int, int, int]] = {}  # key -> (byte offset, rows, columns)
        self._file = None
        self._size = 0
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")

    def __len__(self) -> int:
        return len(self._index) if self.path is not None else len(self._memory)

    def __contains__(self, key: int) -> bool:
        return int(key) in (self._index if self.path is not None else self._memory)

    def keys(self) -> list[int]:
        return list(self._index if self.path is not None else self._memory)

    def put(self, key: int, rows: np.ndarray) -> None:
        """Store (N, C) values (xyz, or xyz and colours) under key; a key is written once."""
        rows = np.ascontiguousarray(rows, dtype=np.float32)
        if rows.ndim != 2:
            raise ValueError(f"scan {key}: expected (N, C) rows, got shape {rows.shape}")
        key = int(key)
        if key in self:
            raise KeyError(f"scan {key} is already stored")
        if self.path is None:
            self._memory[key] = rows
            return
        self._file.write(rows.tobytes())
        self._file.flush()  # readable at once, by this process and after a crash
        self._index[key] = (self._size, rows.shape[0], rows.shape[1])
        self._size += rows.nbytes

    def columns(self, key: int) -> int:
        """The width of a stored cloud (3: xyz, 6: xyz and colours) without reading it."""
        key = int(key)
        return self._index[key][2] if self.path is not None else self._memory[key].shape[1]

    def get(self, key: int) -> np.ndarray:
        key = int(key)
        if self.path is None:
            return self._memory[key]
        offset, n, c = self._index[key]
        return np.fromfile(self.path, dtype=np.float32, count=n * c, offset=offset).reshape(n, c)

    def items(self) -> Iterator[tuple[int, np.ndarray]]:
        for key in self.keys():
            yield key, self.get(key)

    def close(self, delete: bool = False) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
            if delete and self.path.exists():
                self.path.unlink()
