"""A log file beside a job's outputs (a run's run.log, a training's train.log): INFO and above
from every logger, whatever the console shows, so a job killed midway leaves a readable account."""

from __future__ import annotations

import logging
from pathlib import Path

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def attach_log_file(path: Path, mode: str = "a") -> logging.Handler:
    """Send INFO and above to `path` ("a" appends, "w" starts it afresh). Where the console took
    everything at its root's level, it keeps showing warnings only."""
    handler = logging.FileHandler(path, mode=mode)
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter(FORMAT))
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level > logging.INFO or root.level == logging.NOTSET:
        root.setLevel(logging.INFO)
        for h in root.handlers:
            if h is not handler and h.level == logging.NOTSET:
                h.setLevel(logging.WARNING)
    return handler


def detach_log_file(handler: logging.Handler) -> None:
    logging.getLogger().removeHandler(handler)
    handler.close()


def write_to_file_only(handler: logging.Handler, logger: logging.Logger, message: str, *args) -> None:
    """An ERROR line in the file alone: for why a job stopped, which its caller reports itself."""
    handler.handle(logger.makeRecord(logger.name, logging.ERROR, __file__, 0, message, args, None))


def last_message(path: Path) -> str | None:
    """The message of the file's last line (the text after the logger's name), None where it is
    missing or empty."""
    if not Path(path).is_file():
        return None
    lines = [line for line in Path(path).read_text().splitlines() if line.strip()]
    if not lines:
        return None
    _, sep, message = lines[-1].partition(": ")
    return message if sep else lines[-1]
