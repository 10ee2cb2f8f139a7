"""Module-level builds for test/test_design_takeup.py's process-worker cases (a take-up worker
process imports its build by name). ROS-free."""

from __future__ import annotations

import os
import time
from pathlib import Path


def held_upper(inputs: str, design: str):
    """Wait while the file ``inputs`` exists (the test's outside hold), log ``design`` to
    ``inputs + ".log"``, refuse ``"bad"``; else ``design.upper()`` and this process's pid."""
    hold = Path(inputs)
    while hold.exists():
        time.sleep(0.005)
    with open(f"{inputs}.log", "a") as f:
        f.write(design + "\n")
    if design == "bad":
        raise ValueError("does not assemble")
    return design.upper(), os.getpid()


def quick(inputs, design: int) -> int:
    """Instant: a multiple of 3 is refused."""
    if design % 3 == 0:
        raise ValueError(f"{design} refused")
    return design
