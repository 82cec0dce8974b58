"""Shared fixtures, and the test-session check that nothing is left behind.

Fixtures: ``paper_scenario`` (the paper's scenario, its whole 1.5 s horizon), ``paper_design``
(its design) and ``paper`` (the pair), built once per session; scenarios are frozen, so a test
derives what it needs with ``with_overrides(horizon=...)``.

At the end of the session, no process of the project (an agent, an orchestrator started as a
subprocess) may remain, and no TCP socket listening on the loopback may remain open in the pytest
process or in a process it started. Anything left is printed and fails the session (exit status
1), and the leftover processes are then killed by pid so that they do not outlive the session.

Only this session's processes are considered, never those of other pytest sessions on the same
machine: descendants of this pytest process (parent links in /proc/<pid>/stat), plus processes
that carry this session's token in their environment (every subprocess inherits it, so an agent
that was orphaned by a SIGKILLed orchestrator and re-parented to init is still found). Linux
/proc only; no third-party dependency.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import uuid

import pytest

#: Set at session start; inherited by every subprocess started during the session.
SESSION_TOKEN_VAR = "FORMATION_COSIM_TEST_SESSION"
#: A process whose command line contains one of these is a process of the project.
PROJECT_PATTERNS = ("-m agent", "agent --connect", "agent/__main__.py", "-m orchestrator",
                    "orchestrator/__main__.py")
#: How long the end-of-session check waits for processes that are on their way out.
GRACE_S = float(os.environ.get("FORMATION_COSIM_LEFTOVER_GRACE", "5.0"))

_LOOPBACK_V4 = ("0100007F", "00000000")  # 127.0.0.1, 0.0.0.0 (which includes the loopback)
_TCP_LISTEN = "0A"


# ---- /proc helpers ------------------------------------------------------------------------------

def _stat(pid: int) -> tuple[int, str] | None:
    """(ppid, state) of pid, or None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read().decode("ascii", "replace")
    except OSError:
        return None
    rest = data[data.rfind(")") + 2:].split()  # the name (field 2) may contain spaces and ')'
    return int(rest[1]), rest[0]


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode("utf-8", "replace").strip()
    except OSError:
        return ""


def _has_token(pid: int, token: str) -> bool:
    try:
        with open(f"/proc/{pid}/environ", "rb") as f:
            env = f.read().split(b"\0")
    except OSError:  # gone, or another user's process
        return False
    return f"{SESSION_TOKEN_VAR}={token}".encode() in env


def _pids() -> list[int]:
    return [int(d) for d in os.listdir("/proc") if d.isdigit()]


def descendants(root: int | None = None) -> set[int]:
    """Every live process below ``root`` (default: this process)."""
    root = os.getpid() if root is None else root
    children: dict[int, list[int]] = {}
    for pid in _pids():
        st = _stat(pid)
        if st is not None:
            children.setdefault(st[0], []).append(pid)
    out: set[int] = set()
    stack = [root]
    while stack:
        for c in children.get(stack.pop(), ()):
            if c not in out:
                out.add(c)
                stack.append(c)
    return out


def session_processes(token: str | None = None) -> set[int]:
    """Live (not zombie) processes of this session: descendants, plus token carriers."""
    token = os.environ.get(SESSION_TOKEN_VAR) if token is None else token
    me = os.getpid()
    pids = descendants(me)
    if token:
        pids |= {p for p in _pids() if p != me and _has_token(p, token)}
    live = set()
    for p in pids:
        st = _stat(p)
        if st is not None and st[1] != "Z":
            live.add(p)
    return live


def _listening_loopback() -> dict[int, str]:
    """inode -> "addr:port" of every TCP socket listening on the loopback (v4 and v6)."""
    out: dict[int, str] = {}
    for path, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            with open(path) as f:
                lines = f.readlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) < 10 or parts[3] != _TCP_LISTEN:
                continue
            addr, port = parts[1].split(":")
            if v6:
                loop = addr in ("00000000000000000000000001000000",  # ::1
                                "00000000000000000000000000000000",  # ::
                                "0000000000000000FFFF00000100007F")  # ::ffff:127.0.0.1
                shown = "[::1]" if addr.endswith("01000000") else f"[{addr}]"
            else:
                loop = addr in _LOOPBACK_V4 or addr.endswith("7F")  # 127.x.x.x (little-endian)
                shown = ".".join(str(int(addr[k:k + 2], 16)) for k in (6, 4, 2, 0))
            if loop:
                out[int(parts[9])] = f"{shown}:{int(port, 16)}"
    return out


def _socket_inodes(pid: int) -> set[int]:
    out = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return out
    for fd in fds:
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            out.add(int(link[8:-1]))
    return out


def is_project_process(cmdline: str) -> bool:
    return any(p in cmdline for p in PROJECT_PATTERNS)


def leftovers(match=is_project_process, token: str | None = None) -> list[str]:
    """What this session left behind, one line each: live processes of the session whose command
    line satisfies ``match``, and loopback listening sockets held by this process or by any
    process of the session. Empty when nothing is left."""
    procs = session_processes(token)
    out = []
    for pid in sorted(procs):
        cmd = _cmdline(pid)
        if match(cmd):
            out.append(f"process {pid}: {cmd}")
    listening = _listening_loopback()
    if listening:
        for pid in [os.getpid(), *sorted(procs)]:
            for inode in sorted(_socket_inodes(pid) & listening.keys()):
                out.append(f"listening socket {listening[inode]} (inode {inode}) held by pid "
                           f"{pid}: {_cmdline(pid)[:120]}")
    return out


def _left_pids(lines: list[str]) -> list[int]:
    return [int(ln.split()[1].rstrip(":")) for ln in lines if ln.startswith("process ")]


# ---- fixtures -----------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def paper_scenario():
    """The paper scenario (``orchestrator/scenarios/paper.toml``: 8 agents, horizon 1.5 s)."""
    from orchestrator.scenario import load_scenario

    return load_scenario("paper")


@pytest.fixture(scope="session")
def paper_design(paper_scenario):
    """The design (K, thresholds, norms) of the paper scenario; it does not depend on the horizon."""
    from orchestrator.design import design

    return design(paper_scenario)


@pytest.fixture(scope="session")
def paper(paper_scenario, paper_design):
    """(scenario, design) of the paper."""
    return paper_scenario, paper_design


# ---- hooks --------------------------------------------------------------------------------------

def pytest_sessionstart(session) -> None:
    os.environ[SESSION_TOKEN_VAR] = f"{os.getpid()}-{uuid.uuid4().hex}"


def pytest_sessionfinish(session, exitstatus) -> None:
    deadline = time.monotonic() + GRACE_S
    left = leftovers()
    while left and time.monotonic() < deadline:  # agents on their way out get a moment
        time.sleep(0.1)
        left = leftovers()
    if not left:
        return
    lines = ["", "LEFT BEHIND at the end of the test session:"]
    lines += [f"  {ln}" for ln in left]
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        for ln in lines:
            reporter.write_line(ln, red=True, bold=True)
    else:
        print("\n".join(lines), file=sys.stderr)
    session.exitstatus = 1
    for pid in _left_pids(left):  # this session's processes only, by pid
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
