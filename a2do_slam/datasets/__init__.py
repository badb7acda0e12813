"""Dataset readers. Every reader returns a `Sequence` of `Frame`s in the body frame."""

from a2do_slam.datasets.registry import READERS, open_sequence

__all__ = ["READERS", "open_sequence"]
