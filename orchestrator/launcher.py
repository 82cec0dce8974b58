"""Starting agent processes: the orchestrator's end of ``python -m agent.launcher``.

`Launcher` talks to a forkserver preloaded with the agent's imports (numpy, scipy, zenoh), so
an agent starts as a fork in milliseconds instead of a fresh interpreter's ~0.5 s; a
`LaunchedAgent` stands for one such fork with the part of `subprocess.Popen`'s API the swarm
uses. `free_port` finds the embedded router's port.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

from .errors import RunError


def free_port() -> int:
    """A TCP port of 127.0.0.1 that is free now (the router binds it right after)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Launcher:
    """The orchestrator's end of ``python -m agent.launcher`` (a forkserver preloaded with the
    agent's imports): start agents as forks of it, learn when they end."""

    def __init__(self, env: dict[str, str] | None = None, start_timeout: float = 60.0) -> None:
        self._p = subprocess.Popen([sys.executable, "-m", "agent.launcher"], stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, env=env, text=True, bufsize=1)
        self._cond = threading.Condition()
        self._pids: dict[int, int] = {}
        self.exits: dict[int, int] = {}
        self._ready = False
        self._reader = threading.Thread(target=self._read, name="launcher-reader", daemon=True)
        self._reader.start()
        self.start_timeout = start_timeout

    def _read(self) -> None:
        assert self._p.stdout is not None
        for line in self._p.stdout:
            parts = line.split()
            with self._cond:
                if parts == ["ready"]:
                    self._ready = True
                elif len(parts) == 3 and parts[0] == "pid":
                    self._pids[int(parts[1])] = int(parts[2])
                elif len(parts) == 3 and parts[0] == "exit":
                    self.exits[int(parts[1])] = int(parts[2])
                self._cond.notify_all()
        with self._cond:
            self._ready = None  # type: ignore[assignment]  (the launcher is gone)
            self._cond.notify_all()

    def spawn(self, agent_id: int, endpoint: str, run: str, timeout: float) -> "LaunchedAgent":
        assert self._p.stdin is not None
        with self._cond:
            self._pids.pop(agent_id, None)
        try:
            self._p.stdin.write(f"spawn {agent_id} {endpoint} {run} {timeout!r}\n")
            self._p.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise RunError(f"the agent launcher is gone ({exc})") from None
        deadline = time.monotonic() + self.start_timeout
        with self._cond:
            while agent_id not in self._pids:
                if self._ready is None or time.monotonic() > deadline:
                    raise RunError(f"the agent launcher did not start agent {agent_id} "
                                   f"(launcher exit code {self._p.poll()})")
                self._cond.wait(0.1)
            return LaunchedAgent(self, self._pids[agent_id])

    def wait_exit(self, pid: int, timeout: float | None) -> int | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while pid not in self.exits:
                left = None if deadline is None else deadline - time.monotonic()
                if (left is not None and left <= 0) or self._ready is None:
                    break
                self._cond.wait(left if left is not None else 0.1)
            return self.exits.get(pid)

    def close(self) -> None:
        """Close the launcher's input: it exits (its agents must have been stopped already)."""
        try:
            if self._p.stdin is not None:
                self._p.stdin.close()
        except OSError:
            pass
        try:
            self._p.wait(2.0)
        except subprocess.TimeoutExpired:
            self._p.kill()
            self._p.wait()
        self._reader.join(1.0)


class LaunchedAgent:
    """An agent forked by the `Launcher`, with the part of `subprocess.Popen`'s API used here."""

    def __init__(self, launcher: Launcher, pid: int) -> None:
        self._l = launcher
        self.pid = pid

    def poll(self) -> int | None:
        with self._l._cond:
            return self._l.exits.get(self.pid)

    def wait(self, timeout: float | None = None) -> int:
        code = self._l.wait_exit(self.pid, timeout)
        if code is None:
            raise subprocess.TimeoutExpired("agent", timeout or 0.0)
        return code

    def _signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self._signal(signal.SIGTERM)

    def kill(self) -> None:
        self._signal(signal.SIGKILL)


#: How agent processes are started: forks of a preloaded launcher, fresh ``python -m agent``
#: interpreters, or not at all (started by hand, e.g. on other hosts, with the printed command).
LAUNCHERS = ("fork", "exec", "none")
