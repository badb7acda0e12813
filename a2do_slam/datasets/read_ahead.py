"""Frames read ahead: a worker thread reads (and decodes) the next frames of a sequence while the
loop processes the current one. Reading is file I/O, PNG decoding and array copies, which let the
loop's own work go on beside them; the frames and their order are those of `sequence[i]`."""

from __future__ import annotations

import functools
import os
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterable, Iterator

from a2do_slam.types import Frame, Sequence


class ReadAhead:
    """`for i, read in ReadAhead(sequence, indices, frames_ahead)`: each frame's read started
    `frames_ahead` frames before the loop takes it; `read()` gives the frame (waiting for it) or
    raises what reading it raised (0: `read()` reads it then, in the loop's thread). Only the
    worker reads the sequence while the loop runs. Use as a context manager (the worker stops
    with it)."""

    def __init__(self, sequence: Sequence, indices: Iterable[int], frames_ahead: int = 1):
        self.sequence = sequence
        self.indices = list(indices)
        self.frames_ahead = frames_ahead
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="read-ahead", initializer=_yield_to_the_loop) if frames_ahead > 0 else None

    def __iter__(self) -> Iterator[tuple[int, Callable[[], Frame]]]:
        if self._pool is None:
            for i in self.indices:
                yield i, functools.partial(self.sequence.__getitem__, i)
            return
        pending: deque[tuple[int, Future]] = deque()
        for i in self.indices:
            pending.append((i, self._pool.submit(self.sequence.__getitem__, i)))
            if len(pending) > self.frames_ahead:
                i_next, future = pending.popleft()
                yield i_next, future.result
        while pending:
            i_next, future = pending.popleft()
            yield i_next, future.result

    def close(self) -> None:
        """Stop the worker: reads not begun are dropped, one under way finishes first."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ReadAhead":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


READER_NICENESS = 10  # how much nicer than the loop the worker is (a thread's nice is at most 19)


def _yield_to_the_loop() -> None:
    """The worker runs at a lower priority than the loop that started it (Linux's per-thread
    nice), so that it reads in the time the loop leaves its cores idle rather than taking a core
    from the loop's own threads; where the system has no such thing, at the loop's."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + READER_NICENESS))
    except (AttributeError, OSError):
        pass
