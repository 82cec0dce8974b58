"""``python -m agent.launcher``: a minimal forkserver for agent processes.

It imports what an agent needs once (`agent.preload`: numpy, scipy, zenoh, the agent code), then
forks one agent per request, so that each agent is its own OS process ready in milliseconds
rather than the ~0.5 s of a fresh interpreter. No Zenoh session is ever opened here: each forked
agent opens its own after the fork.

Protocol, one line each way (the orchestrator is the only client, over this process's pipes):

- in:  ``spawn <agent_id> <endpoint> <run> <timeout>``  ->  out: ``pid <agent_id> <pid>``
- out: ``exit <pid> <code>`` when an agent ends (code < 0: killed by that signal)
- end of input (the orchestrator closed the pipe or died): the launcher exits; its agents leave on
  their own when their router goes.
- the launcher's death, however it comes (killed, or at the end of input), sends each of its
  agents still running SIGTERM (``PR_SET_PDEATHSIG``): no agent outlives it unnoticed.

(multiprocessing's forkserver was not used: its children re-import the parent's ``__main__``,
which here is the CLI or pytest.)
"""

from __future__ import annotations

import logging
import os
import select
import signal
import sys


#: prctl(2) of libc, loaded before any fork (None where there is none: no parent-death signal).
_PRCTL = None
PR_SET_PDEATHSIG = 1


def _load_prctl() -> None:
    global _PRCTL
    try:
        import ctypes

        _PRCTL = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        _PRCTL = None


def _child(endpoint: str, run: str, agent_id: int, timeout: float, launcher_pid: int = 0) -> None:
    """In the forked agent: drop the launcher's pipes and state, run the agent, never return."""
    code = 1
    try:
        if _PRCTL is not None:                   # SIGTERM when the launcher dies
            _PRCTL(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
            if launcher_pid and os.getppid() != launcher_pid:   # it died before the prctl
                os._exit(1)
        os.setsid()                              # own session: terminal signals do not reach it
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(2, 1)                            # stdout is the launcher's reply pipe
        os.close(devnull)
        sys.stdin = open(os.devnull)
        sys.stdout = sys.stderr
        from .process import serve

        code = serve(endpoint, run, agent_id, timeout)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException as exc:  # noqa: BLE001 - report, then leave without the parent's atexit
        logging.getLogger(__name__).error(f"agent {agent_id}: {type(exc).__name__}: {exc}")
    finally:
        try:
            sys.stderr.flush()
        finally:
            os._exit(code)


def _reap(out) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        out.write(f"exit {pid} {code}\n")
        out.flush()


def main() -> int:
    from . import preload  # noqa: F401  (the point of this process)

    _load_prctl()
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # the orchestrator handles Ctrl-C
    out = sys.stdout
    out.write("ready\n")
    out.flush()
    stdin = sys.stdin.buffer
    buf = b""
    while True:
        r, _, _ = select.select([stdin], [], [], 0.05)
        _reap(out)
        if not r:
            continue
        chunk = os.read(stdin.fileno(), 65536)
        if not chunk:
            return 0
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            parts = line.decode().split()
            if len(parts) != 5 or parts[0] != "spawn":
                out.write(f"error bad request {line!r}\n")
                out.flush()
                continue
            _, agent_id, endpoint, run, timeout = parts
            me = os.getpid()
            pid = os.fork()
            if pid == 0:
                _child(endpoint, run, int(agent_id), float(timeout), me)
            out.write(f"pid {agent_id} {pid}\n")
            out.flush()


if __name__ == "__main__":
    raise SystemExit(main())
