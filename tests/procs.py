"""Process helpers of the tests, from Linux /proc (no third-party dependency)."""

from __future__ import annotations

import os
from pathlib import Path

from orchestrator.bench.netns import alive  # noqa: F401  (the one definition, used by the tests)


def children(pid: int) -> list[int]:
    """The living direct children of ``pid``."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid and alive(int(d)):
                out.append(int(d))
    return out


def load_factor() -> float:
    """How many times slower than idle this machine is now, from its load average: 1.0 on an idle
    machine, load / cores above that. A bound on wall time that a requirement gives for an idle
    machine is multiplied by it, so a loaded machine does not turn a test red (an idle one keeps
    the bound as it is)."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        return 1.0
    return max(1.0, load / (os.cpu_count() or 1))
