"""Frames read ahead: a worker thread reads (and decodes) the next frames of a sequence while the
loop processes the current one. Reading is file I/O, PNG decoding and array copies, which let the
loop's own work go on beside them; the frames and their order are those of `sequence[i]`."""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Iterable, Iterator

from a2do_slam.types import Frame, Sequence


class ReadAhead:
    """`for i, frame_future in ReadAhead(sequence, indices, frames_ahead)`: each frame's read
    started `frames_ahead` frames before the loop takes it (0: read when taken, in the loop's
    thread); `future.result()` gives the frame or raises what reading it raised. Only the worker
    reads the sequence while the loop runs. Use as a context manager (the worker stops with it)."""

    def __init__(self, sequence: Sequence, indices: Iterable[int], frames_ahead: int = 1):
        self.sequence = sequence
        self.indices = list(indices)
        self.frames_ahead = frames_ahead
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="read-ahead") if frames_ahead > 0 else None

    def __iter__(self) -> Iterator[tuple[int, Future]]:
        if self._pool is None:
            for i in self.indices:
                yield i, _read_now(self.sequence, i)
            return
        pending: deque[tuple[int, Future]] = deque()
        for i in self.indices:
            pending.append((i, self._pool.submit(self.sequence.__getitem__, i)))
            if len(pending) > self.frames_ahead:
                yield pending.popleft()
        while pending:
            yield pending.popleft()

    def close(self) -> None:
        """Stop the worker: reads not begun are dropped, one under way finishes first."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ReadAhead":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_now(sequence: Sequence, i: int) -> Future:
    """sequence[i] read in this thread, as a finished future (its frame or its exception)."""
    future: Future[Frame] = Future()
    try:
        future.set_result(sequence[i])
    except Exception as err:  # (given back by result(), as the worker's are)
        future.set_exception(err)
    return future
