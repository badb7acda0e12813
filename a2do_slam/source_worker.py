"""An odometry source stepped in a worker process, so that it works on a frame while this process
runs another source's step.

KISS-ICP's registration (C++) holds the GIL for its whole solve, so a thread beside the learned
step would wait for it instead of running alongside; a process does not. The worker builds the
source from a picklable factory and its arguments, takes each frame's fields the source reads
(its points and their times), and sends back the motion, the time the step took there and the
log records it wrote, which this process logs as its own (run.log has them). The worker ends when
told to, or when this process's end of their socket closes (a run killed midway leaves none
behind); it runs in a session of its own, so that a terminal's Ctrl-C reaches the run alone, which
decides how to stop.

Every source the system steps offers `submit(frame)` then `collect() -> Motion | None`;
`InProcess` gives a source stepped here that interface, so the system submits every frame first
and collects in source order. `submit_ahead(frame)` submits the next frame while this process
still works on the current one (a worker starts on it; a source stepped here waits for its turn).
"""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import sys
import time
import traceback
from multiprocessing.connection import Connection

from a2do_slam.types import Frame, Motion

log = logging.getLogger(__name__)

CLOSE_TIMEOUT_S = 10.0


class SourceWorkerError(RuntimeError):
    """The worker process failed to start, failed a step or ended unasked."""


class _Collect(logging.Handler):
    """Keeps the worker's log records, formatted, to send back with the step's result."""

    def __init__(self):
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        record.msg, record.args, record.exc_info, record.exc_text = record.getMessage(), None, None, None
        self.records.append(record)

    def take(self) -> list[logging.LogRecord]:
        records, self.records = self.records, []
        return records


def _serve(conn, factory, args: tuple, level: int) -> None:
    """The worker's loop: build the source, then step it on each frame received until None (or
    until the other end is gone)."""
    collect = _Collect()
    root = logging.getLogger()
    root.handlers[:] = [collect]
    root.setLevel(level)
    try:
        source = factory(*args)
    except Exception as err:
        _send(conn, _failure(err, collect))
        return
    if not _send(conn, ("ready", source.name, None, collect.take())):
        return
    while True:
        try:
            frame = conn.recv()
        except (EOFError, OSError):
            return
        if frame is None:
            return
        t0 = time.perf_counter()
        try:
            motion = source.step(frame)
        except Exception as err:
            _send(conn, _failure(err, collect))
            return
        if not _send(conn, ("ok", motion, (source.last_stamp_ns, time.perf_counter() - t0), collect.take())):
            return


def _failure(err: Exception, collect: _Collect) -> tuple:
    """The message that says the worker failed: the error, its traceback and the records so far."""
    return ("error", f"{type(err).__name__}: {err}", traceback.format_exc(), collect.take())


def _send(conn, message) -> bool:
    """Send to the other end; False where it is gone."""
    try:
        conn.send(message)
    except OSError:
        return False
    return True


class SourceWorker:
    """A source built by `factory(*args)` in a worker process; `frame_fields` the Frame fields
    besides index and stamp_ns it is sent. `step(frame)` is submit then collect.

    The worker is a fresh interpreter (`python -m a2do_slam.source_worker`) in a session of its
    own: it neither imports the caller's main module again nor gets a terminal's Ctrl-C (the run
    stops on it and closes the worker)."""

    def __init__(self, factory, args: tuple = (), frame_fields: tuple[str, ...] = ("points", "point_times_s")):
        self.frame_fields = frame_fields
        self.name = getattr(factory, "name", factory.__name__)
        self.last_stamp_ns: int | None = None
        self.compute_s = 0.0
        self._pending: int | None = None
        here, there = socket.socketpair()
        self._process = subprocess.Popen(
            [sys.executable, "-m", "a2do_slam.source_worker", str(there.fileno())], pass_fds=[there.fileno()], start_new_session=True,
        )
        there.close()
        self._conn = Connection(here.detach())
        # This process's import path first (the factory's module may be one only it can import).
        self._conn.send(list(sys.path))
        self._conn.send((factory, args, logging.getLogger().getEffectiveLevel()))
        self._ready = False  # the worker gets ready while this process goes on; the first frame waits for it

    def wait_ready(self) -> None:
        """Wait until the worker has built its source (raises the reason where it could not)."""
        if not self._ready:
            self.name = self._receive("starting")[0]
            self._ready = True

    def submit(self, frame: Frame) -> None:
        """Send the frame's fields the source reads; the worker steps on it at once."""
        if self._pending is not None:
            raise SourceWorkerError(f"{self.name} worker: frame {frame.index} submitted before frame {self._pending} was collected")
        self.wait_ready()
        lean = Frame(frame.index, frame.stamp_ns, **{name: getattr(frame, name) for name in self.frame_fields})
        try:
            self._conn.send(lean)
        except OSError as err:
            raise SourceWorkerError(f"{self.name} worker: frame {frame.index} could not be sent ({err}); the worker exited with {self._process.poll()}") from err
        self._pending = frame.index

    submit_ahead = submit

    @property
    def pending_index(self) -> int | None:
        """The index of the frame submitted and not yet collected."""
        return self._pending

    def collect(self) -> Motion | None:
        """The submitted frame's motion (None where the source gave none), once the worker has it."""
        if self._pending is None:
            raise SourceWorkerError(f"{self.name} worker: nothing submitted to collect")
        motion, (self.last_stamp_ns, self.compute_s) = self._receive(f"frame {self._pending}")
        self._pending = None
        return motion

    def step(self, frame: Frame) -> Motion | None:
        self.submit(frame)
        return self.collect()

    def close(self) -> None:
        """Tell the worker to end and wait for it (killed where it does not end in time)."""
        if self._process.poll() is None:
            try:
                self._conn.send(None)
            except OSError:
                pass
            try:
                self._process.wait(CLOSE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                log.warning("%s worker did not end in %g s; killed", self.name, CLOSE_TIMEOUT_S)
                self._process.kill()
                self._process.wait()
        self._conn.close()

    def _receive(self, what: str):
        try:
            kind, value, extra, records = self._conn.recv()
        except (EOFError, OSError) as err:
            try:
                code = self._process.wait(1.0)
            except subprocess.TimeoutExpired:
                code = None
            raise SourceWorkerError(f"{self.name} worker ended at {what} (exit code {code})") from err
        for record in records:
            logger = logging.getLogger(record.name)
            if logger.isEnabledFor(record.levelno):
                logger.handle(record)
        if kind == "error":
            log.debug("%s worker's traceback:\n%s", self.name, extra)
            raise SourceWorkerError(f"{self.name} worker failed at {what}: {value}")
        return (value, extra)


class InProcess:
    """A source stepped in this process, behind the worker's submit / collect: collect steps it."""

    def __init__(self, source):
        self.source = source
        self.compute_s = 0.0
        self._frame: Frame | None = None

    @property
    def name(self) -> str:
        return self.source.name

    @property
    def last_stamp_ns(self) -> int | None:
        return self.source.last_stamp_ns

    def submit(self, frame: Frame) -> None:
        self._frame = frame

    def submit_ahead(self, frame: Frame) -> None:
        """Nothing to start early: the source steps on its frame at collect, in this process."""

    @property
    def pending_index(self) -> int | None:
        return None if self._frame is None else self._frame.index

    def collect(self) -> Motion | None:
        frame, self._frame = self._frame, None
        t0 = time.perf_counter()
        motion = self.source.step(frame)
        self.compute_s = time.perf_counter() - t0
        return motion

    def close(self) -> None:
        """Nothing to end: the source lives in this process."""


def main(argv: list[str]) -> None:
    """The worker process: its end of the socket from the command line, then the caller's import
    path, then the factory, its arguments and the log level."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(int(argv[1]))
    try:
        sys.path[:] = conn.recv()
        factory, args, level = conn.recv()
    except (EOFError, OSError):
        return
    _serve(conn, factory, args, level)


if __name__ == "__main__":
    main(sys.argv)
