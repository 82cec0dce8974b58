"""CPU time and memory of processes, read from Linux ``/proc``.

The bench charges CPU time to what it measures (all processes of a Zenoh round trip, of an ST
event) because on a machine with few cores the CPU an event needs, over the cores, is a floor
no schedule can beat; and it reports memory per agent as PSS, since forked agents share most
of their pages with the launcher and RSS would overstate them. Every reader returns None where
``/proc`` (or the figure) is not there, so that the bench still runs and reports "-".
"""

from __future__ import annotations

import os
from typing import Iterable


def cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of a process so far, from /proc; None if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def cpu_of(pids: Iterable[int]) -> float | None:
    """Total CPU seconds of the processes (0.0 for none); None if one of them is unknown."""
    total = 0.0
    for pid in pids:
        c = cpu_s(pid)
        if c is None:
            return None
        total += c
    return total


def us_per(before: float | None, after: float | None, count: int) -> float | None:
    """CPU microseconds per unit between two readings in seconds; None if either is unknown."""
    return None if before is None or after is None else 1e6 * (after - before) / count


def _kib_fields(path: str) -> dict[str, int]:
    """The ``Name: <n> kB`` lines of a /proc file, in KiB by name; empty if unreadable."""
    out: dict[str, int] = {}
    try:
        with open(path) as f:
            for line in f:
                name, _, rest = line.partition(":")
                value = rest.split()
                if value and value[0].isdigit():
                    out.setdefault(name, int(value[0]))
    except OSError:
        pass
    return out


def memory_kib(pid: int) -> tuple[int | None, int | None]:
    """(PSS, RSS) of a process in KiB; PSS None when smaps_rollup is unavailable."""
    rollup = _kib_fields(f"/proc/{pid}/smaps_rollup")
    rss = rollup.get("Rss")
    if rss is None:
        rss = _kib_fields(f"/proc/{pid}/status").get("VmRSS")
    return rollup.get("Pss"), rss
