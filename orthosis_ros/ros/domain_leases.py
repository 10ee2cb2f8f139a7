"""Test support: ROS domain ids leased with lock files, for the node tests and the benchmarks.

No module of the runtime imports it (``test/test_layers.py`` checks); it ships in the package
so that the tests and ``benchmarks/`` of an installed copy can lease from the same place.

A lease is an exclusive ``flock`` on ``$TMPDIR/orthosis_ros_test_domains/<id>.lock``, held as
long as the returned file stays open (and dropped by the kernel if the process dies). Every
test or benchmark that starts nodes takes its domain here, so two runs on one host never share
one (a shared domain let the dynamics node compute on another run's phase messages and the
monitor see another run's faults).
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
import time
from pathlib import Path
from typing import IO, Iterable

__all__ = ["DOMAINS", "LOCK_DIR", "lease_domain"]

#: Domains handed out: outside the default 0, and outside 100-199, which ad-hoc runs on this
#: host tend to pick; 232 is Fast DDS's highest with its port formula.
DOMAINS: tuple[int, ...] = (*range(1, 100), *range(200, 233))
LOCK_DIR = Path(tempfile.gettempdir()) / "orthosis_ros_test_domains"


def lease_domain(exclude: Iterable[int] = (), domains: Iterable[int] = DOMAINS
                 ) -> tuple[int, IO]:
    """A domain id no other run holds: ``(id, open lock file)``; close the file to release it.

    Raises
    ------
    RuntimeError
        If every domain in ``domains`` (less ``exclude``) is held.
    """
    pool = [d for d in domains if d not in set(exclude)]
    LOCK_DIR.mkdir(exist_ok=True)
    first = random.Random(os.getpid() * 1_000_003 + time.monotonic_ns()).randrange(
        max(len(pool), 1))
    for i in range(len(pool)):
        domain = pool[(first + i) % len(pool)]
        fh = open(LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            continue
        return domain, fh
    raise RuntimeError("no free ROS domain id")
