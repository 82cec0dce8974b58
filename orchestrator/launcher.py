"""Starting agent processes: the orchestrator's end of ``python -m agent.launcher``.

`Launcher` talks to a forkserver preloaded with the agent's imports (numpy, scipy, zenoh), so
an agent starts as a fork in milliseconds instead of a fresh interpreter's ~0.5 s; a
`LaunchedAgent` stands for one such fork with the part of `subprocess.Popen`'s API the swarm
uses. `free_port` finds the embedded router's port.

Each agent is also held by a pidfd (Linux 5.3+) from the moment its pid is known, so that it can
be signalled and waited for safely even when the launcher, its parent, is gone: the launcher's
death is reported (``on_gone``) rather than leaving agents nobody watches; the agents themselves
get SIGTERM from the kernel then (``agent.launcher``).
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Callable

from .errors import RunError

#: What `LaunchedAgent.poll` returns for an agent that has ended after its launcher died: the
#: launcher was its parent, so its exit status is lost.
EXIT_UNKNOWN = 255


def free_port() -> int:
    """A TCP port of 127.0.0.1 that is free now (the router binds it right after)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Launcher:
    """The orchestrator's end of ``python -m agent.launcher`` (a forkserver preloaded with the
    agent's imports): start agents as forks of it, learn when they end."""

    def __init__(self, env: dict[str, str] | None = None, start_timeout: float = 60.0,
                 on_gone: Callable[[str], None] | None = None) -> None:
        self._p = subprocess.Popen([sys.executable, "-m", "agent.launcher"], stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, env=env, text=True, bufsize=1)
        self._cond = threading.Condition()
        self._pids: dict[int, int] = {}
        self._pidfds: dict[int, int] = {}   # pid -> pidfd of each agent whose end is not known yet
        self.exits: dict[int, int] = {}
        self._ready = False
        self._closing = False
        #: Why the launcher is gone, when it went before `close` ("the agent launcher (pid N) was
        #: killed by signal 9"); ``on_gone`` is called with it, from the reader thread.
        self.gone: str | None = None
        self._on_gone = on_gone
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
                    pid = int(parts[2])
                    try:  # at once: the agent cannot have been reaped and its pid reused yet
                        self._pidfds[pid] = os.pidfd_open(pid)
                    except (OSError, AttributeError):  # ended already (its exit line follows)
                        pass
                    self._pids[int(parts[1])] = pid
                elif len(parts) == 3 and parts[0] == "exit":
                    self.exits[int(parts[1])] = int(parts[2])
                    fd = self._pidfds.pop(int(parts[1]), None)
                    if fd is not None:
                        os.close(fd)
                self._cond.notify_all()
        reason = None
        if not self._closing:
            try:
                rc = self._p.wait(2.0)
            except subprocess.TimeoutExpired:  # closed its output but lives on: as good as gone
                rc = None
            how = (f"was killed by signal {-rc}" if rc is not None and rc < 0 else
                   f"exited with code {rc}" if rc is not None else "stopped answering")
            reason = f"the agent launcher (pid {self._p.pid}) {how}"
        with self._cond:
            self._ready = None  # type: ignore[assignment]  (the launcher is gone)
            self.gone = reason
            self._cond.notify_all()
        if reason is not None and self._on_gone is not None:
            self._on_gone(reason)

    def _ended(self, pid: int, timeout: float = 0.0) -> bool:
        """Whether agent ``pid`` has ended, waiting up to ``timeout`` s on its pidfd (once the
        launcher is gone, the only way to learn it). Call with ``_cond`` released."""
        with self._cond:
            if pid in self.exits:
                return True
            fd = self._pidfds.get(pid)
        if fd is None:
            return True
        try:
            return bool(select.select([fd], [], [], max(0.0, timeout))[0])
        except (OSError, ValueError):  # closed meanwhile: its exit line came
            return True

    def send_signal(self, pid: int, sig: int) -> None:
        """Signal agent ``pid`` if it is still running, through its pidfd (never another
        process that took its pid)."""
        with self._cond:
            if pid in self.exits:
                return
            fd = self._pidfds.get(pid)
            try:
                if fd is not None:
                    signal.pidfd_send_signal(fd, sig)
                elif self._ready is not None:  # no pidfd (not Linux?): the launcher still reaps it
                    os.kill(pid, sig)
            except (ProcessLookupError, OSError):
                pass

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

    def spawn_many(self, agents: list[int], endpoint: str, run: str,
                   timeout: float) -> dict[int, "LaunchedAgent"]:
        """`spawn` for several agents, the requests written at once: the launcher forks them
        back to back instead of one per round trip (a start-up of 64 agents on a loaded machine
        waited for 64 wake-ups of each end in turn)."""
        assert self._p.stdin is not None
        with self._cond:
            for i in agents:
                self._pids.pop(i, None)
        try:
            self._p.stdin.write("".join(f"spawn {i} {endpoint} {run} {timeout!r}\n" for i in agents))
            self._p.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise RunError(f"the agent launcher is gone ({exc})") from None
        deadline = time.monotonic() + self.start_timeout
        with self._cond:
            while not all(i in self._pids for i in agents):
                if self._ready is None or time.monotonic() > deadline:
                    missing = [i for i in agents if i not in self._pids]
                    raise RunError(f"the agent launcher did not start agents {missing[:8]} "
                                   f"(launcher exit code {self._p.poll()})")
                self._cond.wait(0.1)
            return {i: LaunchedAgent(self, self._pids[i]) for i in agents}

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
            self._closing = True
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
        with self._cond:
            for fd in self._pidfds.values():
                os.close(fd)
            self._pidfds.clear()


class LaunchedAgent:
    """An agent forked by the `Launcher`, with the part of `subprocess.Popen`'s API used here."""

    def __init__(self, launcher: Launcher, pid: int) -> None:
        self._l = launcher
        self.pid = pid

    def poll(self) -> int | None:
        """Its exit code (negative: killed by that signal; `EXIT_UNKNOWN`: ended after the
        launcher died), or None while it runs."""
        with self._l._cond:
            code = self._l.exits.get(self.pid)
            gone = self._l._ready is None
        if code is None and gone and self._l._ended(self.pid):
            return EXIT_UNKNOWN
        return code

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            code = self._l.wait_exit(self.pid, timeout if deadline is None else
                                     max(0.0, deadline - time.monotonic()))
            if code is not None:
                return code
            left = None if deadline is None else deadline - time.monotonic()
            if self._l._ready is None:  # the launcher is gone: its pidfd tells the end
                if self._l._ended(self.pid, 0.1 if left is None else min(0.1, max(0.0, left))):
                    code = self.poll()
                    return EXIT_UNKNOWN if code is None else code
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired("agent", timeout or 0.0)

    def _signal(self, sig: int) -> None:
        self._l.send_signal(self.pid, sig)

    def terminate(self) -> None:
        self._signal(signal.SIGTERM)

    def kill(self) -> None:
        self._signal(signal.SIGKILL)


#: How agent processes are started: forks of a preloaded launcher, fresh ``python -m agent``
#: interpreters, or not at all (started by hand, e.g. on other hosts, with the printed command).
LAUNCHERS = ("fork", "exec", "none")
