"""How moral-bench's process pools start (the builder's and the scorer's workers)."""

from __future__ import annotations

import os
import sys

FORK = sys.platform == "linux"
"""Workers fork on Linux: they inherit what the parent loaded (the devkit, a split's truth) and
share its pages copy-on-write. Elsewhere fork is unsafe and the builder spawns (the scorer then
stays in one process)."""


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the platform has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
