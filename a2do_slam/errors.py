"""Exceptions raised by the library. Only the CLI turns them into exit codes."""

from __future__ import annotations

from pathlib import Path


class A2doError(Exception):
    """Base of every error the user can act on (bad input, bad config)."""


class DataError(A2doError):
    """A dataset file is missing, malformed or inconsistent.

    The message always names the file, and the frame when one is concerned.
    """

    def __init__(self, path: Path | str, problem: str, frame: int | None = None):
        self.path = Path(path)
        self.problem = problem
        self.frame = frame
        where = f"{self.path}" if frame is None else f"{self.path} (frame {frame})"
        super().__init__(f"{where}: {problem}")


class ConfigError(A2doError):
    """A configuration file or override is invalid."""


class TrajectoryFormatError(DataError):
    """A trajectory file cannot be parsed in the expected format."""


class EvaluationError(A2doError):
    """Two trajectories cannot be compared (no overlap, too few poses, ...)."""


class Terminated(KeyboardInterrupt):
    """The process was sent SIGTERM (`kill`, a job scheduler, torchrun stopping its workers),
    raised as a Ctrl-C is (a2do_slam.signals), so a long job stops the way it does on one."""
