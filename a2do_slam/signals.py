"""How a long job stops: SIGTERM raised as a Ctrl-C is (errors.Terminated), and the sections a
stop waits for (a checkpoint and the files that describe it, written together)."""

from __future__ import annotations

import os
import signal
from contextlib import contextmanager

from a2do_slam.errors import Terminated

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def stopped_by(err: KeyboardInterrupt) -> str:
    """What stopped a job, for its log: "terminated (SIGTERM)" or "interrupted" (Ctrl-C)."""
    return "terminated (SIGTERM)" if isinstance(err, Terminated) else "interrupted"


_sigterm_received = False


def sigterm_received() -> bool:
    """Whether raise_on_sigterm's handler has raised Terminated in this process."""
    return _sigterm_received


def raise_on_sigterm() -> None:
    """From now on SIGTERM raises Terminated in this process's main thread, once: a second
    SIGTERM, or one in a process forked from this one, ends the process as it did before."""
    pid = os.getpid()

    def handler(signum, frame):
        global _sigterm_received
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if os.getpid() != pid:  # a forked worker (the simulator's renderers): the default end
            os.kill(os.getpid(), signal.SIGTERM)
            return
        _sigterm_received = True
        raise Terminated()

    signal.signal(signal.SIGTERM, handler)


@contextmanager
def stops_deferred():
    """A Ctrl-C or SIGTERM that arrives inside the block takes effect as it ends (in the main
    thread; elsewhere the block runs as it is)."""
    arrived: list[int] = []
    try:
        previous = {s: signal.signal(s, lambda signum, frame: arrived.append(signum)) for s in STOP_SIGNALS}
    except ValueError:  # (not the main thread: signals cannot be handled here)
        previous = None
    if previous is None:
        yield
        return
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if arrived:
            signal.raise_signal(arrived[0])
