"""Network namespaces standing in for hosts (Linux, root, iproute2): `Net`.

Each namespace is joined to the caller's by a veth pair, with addresses of a private /24 picked
at random among the free ones (10.213.X.0/24, a /30 per veth) and no route anywhere but that /24:
all traffic stays on the loopback or these veths. `Net.close` kills what still runs in the
namespaces (by pid) and deletes them with their veths; `Net` is a context manager, so they go
even on failure. Used by the hosts section of the bench (`.hosts`), ``benchmarks/hosts256.py``
and ``tests/test_hosts.py``.
"""

from __future__ import annotations

import os
import random
import secrets
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .common import BenchError

#: The tree the commands run in (the one this module is from).
ROOT = Path(__file__).resolve().parent.parent.parent


class NetnsUnavailable(BenchError):
    """Namespaces cannot be made here (not Linux, not root, no iproute2, no free /24)."""


def _run(cmd: list[str], check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, check=check)


def unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None if they can."""
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) to create network namespaces"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"fcs-probe-{secrets.token_hex(3)}"
    r = _run(["ip", "netns", "add", probe], check=False)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    _run(["ip", "netns", "del", probe], check=False)
    return None


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def children(pid: int) -> list[int]:
    """The direct children of ``pid`` (from /proc/PID/task/*/children)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tasks:
        try:
            out += [int(x) for x in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
        except (OSError, ValueError):
            pass
    return out


@dataclass
class Host:
    """A namespace standing in for a host: its veth pair and the /30 between them."""

    ns: str
    outer: str      # the veth end in the caller's namespace
    inner: str      # the end inside the namespace
    outer_ip: str
    inner_ip: str


class Net:
    """``n`` namespaces, each joined to this one by a veth pair (see the module's docstring)."""

    def __init__(self, n: int) -> None:
        self.tag = secrets.token_hex(3)
        used = _run(["ip", "-4", "addr"]).stdout + _run(["ip", "-4", "route"]).stdout
        free = [x for x in range(256) if f"10.213.{x}." not in used]
        if not free:
            raise NetnsUnavailable("no free 10.213.X.0/24 for the namespaces")
        self.subnet = random.choice(free)
        self.hosts: list[Host] = []
        try:
            for k in range(1, n + 1):
                h = Host(f"fcs-{self.tag}-h{k}", f"fcs{self.tag}o{k}", f"fcs{self.tag}i{k}",
                         f"10.213.{self.subnet}.{4 * k - 3}", f"10.213.{self.subnet}.{4 * k - 2}")
                _run(["ip", "netns", "add", h.ns])
                self.hosts.append(h)
                _run(["ip", "link", "add", h.outer, "type", "veth", "peer", "name", h.inner])
                _run(["ip", "link", "set", h.inner, "netns", h.ns])
                _run(["ip", "addr", "add", f"{h.outer_ip}/30", "dev", h.outer])
                _run(["ip", "link", "set", h.outer, "up"])
                _run(["ip", "-n", h.ns, "addr", "add", f"{h.inner_ip}/30", "dev", h.inner])
                _run(["ip", "-n", h.ns, "link", "set", h.inner, "up"])
                _run(["ip", "-n", h.ns, "link", "set", "lo", "up"])
                # the /24 only (the other veths' addresses), through this host's veth
                _run(["ip", "-n", h.ns, "route", "add", f"10.213.{self.subnet}.0/24", "via", h.outer_ip])
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> "Net":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def router_ip(self) -> str:
        """Where the orchestrator or router listens: this side of host 1's veth (so host 1 is
        never the one cut off)."""
        return self.hosts[0].outer_ip

    def free_port(self) -> int:
        """A TCP port free now on `router_ip`."""
        import socket

        with socket.socket() as s:
            s.bind((self.router_ip, 0))
            return s.getsockname()[1]

    def start(self, host: Host, args: list[str], log: Path, env: dict | None = None,
              cwd: Path = ROOT) -> subprocess.Popen:
        """``python ARGS`` in ``host``'s namespace (``ip netns exec`` execs it: same pid), its
        output to ``log``."""
        f = open(log, "w")
        try:
            return subprocess.Popen(["ip", "netns", "exec", host.ns, sys.executable, *args], cwd=cwd,
                                    stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT, env=env)
        finally:
            f.close()

    def pids(self, host: Host) -> list[int]:
        r = _run(["ip", "netns", "pids", host.ns], check=False)
        return [int(p) for p in r.stdout.split()]

    def cut(self, host: Host) -> None:
        _run(["ip", "link", "set", host.outer, "down"])

    def close(self) -> None:
        """Kill what still runs in the namespaces (by pid), delete them and their veths."""
        for h in self.hosts:
            for pid in self.pids(h):
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
        for h in self.hosts:
            deadline = time.monotonic() + 5
            while any(alive(p) for p in self.pids(h)) and time.monotonic() < deadline:
                time.sleep(0.05)
            _run(["ip", "netns", "del", h.ns], check=False)
            _run(["ip", "link", "del", h.outer], check=False)  # gone with the namespace, normally
        self.hosts.clear()
