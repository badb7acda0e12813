"""Arrays kept in memory up to a budget and in a temporary file past it, for a reader that has to
go through a whole container to find its frames (a bag: its clouds and images come in record
order among the other topics, and their stamps decide the frames). Each array is stored once as
it is decoded and read back by its index; past the budget, memory holds only where each one lies
in the file. The file is unnamed (deleted as it is made), so it goes with the object or the
process, however either ends.
"""

from __future__ import annotations

import os
import tempfile
import threading

import numpy as np


class SpillFile:
    """`k = spill.add(array)` while reading; `spill[k]` gives a fresh, writable copy, from any
    thread (positioned reads: the frames-ahead worker reads while the loop runs).
    memory_budget_bytes: how much stays in memory before arrays go to the file (0: none)."""

    def __init__(self, memory_budget_bytes: int = 0, directory: str | None = None):
        self.memory_budget_bytes = int(memory_budget_bytes)
        self.directory = directory or tempfile.gettempdir()
        self._in_memory: dict[int, np.ndarray] = {}
        self._in_memory_bytes = 0
        self._file = None  # made at the first array past the budget
        self._entries: list[tuple[int, np.dtype, tuple[int, ...]] | None] = []  # (offset, dtype, shape) in the file; None: in memory
        self._end = 0
        self._unflushed = False
        self._lock = threading.Lock()  # writing and flushing, and reading where the system has no preadv

    def add(self, array: np.ndarray) -> int:
        array = np.ascontiguousarray(array)
        with self._lock:
            k = len(self._entries)
            if self._in_memory_bytes + array.nbytes <= self.memory_budget_bytes:
                self._in_memory[k] = array  # (the reader keeps no hold on it)
                self._in_memory_bytes += array.nbytes
                self._entries.append(None)
                return k
            if self._file is None:
                self._file = tempfile.TemporaryFile(dir=self.directory)
            if self._file.tell() != self._end:  # a read without preadv moved the position
                self._file.seek(self._end)
            if array.nbytes:
                try:
                    self._file.write(memoryview(array.reshape(-1)).cast("B"))
                except OSError as err:  # a full disk: say where, and what chooses it
                    raise OSError(err.errno, f"{err.strerror} (a bag's frames are kept in a temporary file there; TMPDIR chooses the folder)", self.directory) from err
            self._entries.append((self._end, array.dtype, array.shape))
            self._end += array.nbytes
            self._unflushed = True
            return k

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def file_bytes(self) -> int:
        return self._end

    @property
    def memory_bytes(self) -> int:
        return self._in_memory_bytes

    def __getitem__(self, k: int) -> np.ndarray:
        entry = self._entries[k]
        if entry is None:
            return self._in_memory[k].copy()
        offset, dtype, shape = entry
        out = np.empty(shape, dtype)
        if out.nbytes == 0:
            return out
        view = memoryview(out.reshape(-1)).cast("B")
        with self._lock:
            if self._unflushed:
                self._file.flush()
                self._unflushed = False
            if not hasattr(os, "preadv"):
                self._file.seek(offset)
                self._file.readinto(view)
                return out
        done = 0
        while done < len(view):
            got = os.preadv(self._file.fileno(), [view[done:]], offset + done)
            if got <= 0:
                raise OSError(f"temporary frame store: {len(view) - done} bytes short at entry {k}")
            done += got
        return out

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
