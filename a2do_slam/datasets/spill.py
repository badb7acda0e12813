"""Arrays kept in a temporary file rather than in memory, for a reader that has to go through a
whole container to find its frames (a bag: its clouds and images come in record order among the
other topics, and their stamps decide the frames). Each array is written once as it is decoded
and read back by its index; memory holds only where each one lies. The file is unnamed (deleted
as it is made), so it goes with the object or the process, however either ends.
"""

from __future__ import annotations

import os
import tempfile
import threading

import numpy as np


class SpillFile:
    """`k = spill.add(array)` while reading; `spill[k]` gives a fresh, writable copy, from any
    thread (positioned reads; the frames-ahead worker reads while the loop runs)."""

    def __init__(self, directory: str | None = None):
        self.directory = directory or tempfile.gettempdir()
        self._file = tempfile.TemporaryFile(dir=self.directory)
        self._entries: list[tuple[int, np.dtype, tuple[int, ...]]] = []  # (offset, dtype, shape)
        self._end = 0
        self._unflushed = False
        self._lock = threading.Lock()  # flushing, and reading where the system has no pread

    def add(self, array: np.ndarray) -> int:
        array = np.ascontiguousarray(array)
        with self._lock:
            if self._file.tell() != self._end:  # a read without pread moved the position
                self._file.seek(self._end)
            if array.nbytes:
                try:
                    self._file.write(memoryview(array.reshape(-1)).cast("B"))
                except OSError as err:  # a full disk: say where, and what chooses it
                    raise OSError(err.errno, f"{err.strerror} (a bag's frames are kept in a temporary file there; TMPDIR chooses the folder)", self.directory) from err
            self._entries.append((self._end, array.dtype, array.shape))
            self._end += array.nbytes
            self._unflushed = True
            return len(self._entries) - 1

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def nbytes(self) -> int:
        return self._end

    def __getitem__(self, k: int) -> np.ndarray:
        offset, dtype, shape = self._entries[k]
        out = np.empty(shape, dtype)
        if out.nbytes == 0:
            return out
        with self._lock:
            if self._unflushed:
                self._file.flush()
                self._unflushed = False
            if not hasattr(os, "preadv"):
                self._file.seek(offset)
                self._file.readinto(memoryview(out.reshape(-1)).cast("B"))
                return out
        view = memoryview(out.reshape(-1)).cast("B")
        done = 0
        while done < len(view):
            got = os.preadv(self._file.fileno(), [view[done:]], offset + done)
            if got <= 0:
                raise OSError(f"temporary frame store: {len(view) - done} bytes short at entry {k}")
            done += got
        return out

    def close(self) -> None:
        self._file.close()
