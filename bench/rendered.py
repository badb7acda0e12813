"""The simulated drives rendered on this machine, for benches that measure every one of them."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_ROOTS = [Path("data/sim"), Path("data/demo")]


def add_data_argument(parser: argparse.ArgumentParser) -> None:
    """--data: folders searched for simulated drives (the benches' and the demo's by default)."""
    parser.add_argument("--data", type=Path, nargs="*", default=DEFAULT_ROOTS, help="folders searched for simulated drives (any folder with a scenario.json)")


def rendered_drives(roots: list[Path]) -> list[Path]:
    """Every folder under `roots` with a scenario.json, sorted."""
    return sorted({p.parent for root in roots if root.is_dir() for p in root.rglob("scenario.json")})
