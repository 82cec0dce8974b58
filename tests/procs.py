"""Process helpers of the tests, from Linux /proc (no third-party dependency)."""

from __future__ import annotations

import os
import signal
import subprocess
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


def sigint_default() -> None:
    """A ``preexec_fn``: the child starts with SIGINT at its default disposition. A process
    started as a background job of a non-interactive shell inherits SIGINT ignored, and Python
    then installs no KeyboardInterrupt handler, so a child that a test interrupts would run on
    to its end; restoring the default here makes SIGINT reach it however pytest was started."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def popen(cmd: list[str], **kwargs) -> subprocess.Popen:
    """`subprocess.Popen` of a child that a test may interrupt (SIGINT at its default)."""
    return subprocess.Popen(cmd, preexec_fn=sigint_default, **kwargs)


def listening(port: int) -> bool:
    """Whether a TCP socket of this network namespace listens on ``port`` (any address)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                rows = [ln.split() for ln in f.readlines()[1:]]
        except OSError:
            continue
        if any(len(r) > 3 and r[3] == "0A" and int(r[1].rsplit(":", 1)[1], 16) == port for r in rows):
            return True
    return False


def wait_listening(port: int, proc: subprocess.Popen, limit: float = 60.0) -> None:
    """Until something listens on ``port``; fails if ``proc`` (the one to listen) exits first or
    nothing listens within ``limit`` seconds (a safety net: it takes a fraction of a second)."""
    import time

    deadline = time.monotonic() + limit
    while not listening(port):
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args[:6]} exited with {proc.returncode} before listening")
        if time.monotonic() > deadline:
            raise AssertionError(f"nothing listens on port {port} after {limit} s")
        time.sleep(0.02)
