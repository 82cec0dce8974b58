"""Hosts for Dask over TLS, in network namespaces: `Lan` (namespaces on one switched /24) and
`TlsCluster` (a scheduler and two workers on them), for tests/test_cluster.py and
benchmarks/dask_sweep.py.

`Lan` joins ``n`` namespaces and the caller's own by a bridge that lives in a namespace of its
own (one veth from each to it, one private 10.213.X.0/24 no address of this machine uses):
switched, so nothing is routed or forwarded and no other address is ever contacted. `Lan.close`
kills what runs in the namespaces by pid and deletes them, the bridge's namespace and the veths.
Root and iproute2 are needed (`netns_unavailable` says why not).
"""

from __future__ import annotations

import os
import random
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

from orchestrator.bench.netns import unavailable
from orchestrator.certs import identity, make_pki
from orchestrator.sweep import cluster
from orchestrator.sweep.cluster import DaskExecutor, executor_for

from procs import alive

ROOT = Path(__file__).resolve().parent.parent
#: Where the scheduler listens in its own namespace (nothing else is there).
PORT = 8786


def _ip(args: list[str], check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


class LanUnavailable(RuntimeError):
    """No private /24 is free for the namespaces."""


class Lan:
    """``n`` namespaces and the test's own on one switched /24 (see the module's docstring):
    this namespace is 10.213.X.1, host k 10.213.X.(k+1)."""

    def __init__(self, n: int) -> None:
        self.tag = secrets.token_hex(3)
        used = _ip(["-4", "addr"]).stdout + _ip(["-4", "route"]).stdout
        free = [x for x in range(256) if f"10.213.{x}." not in used]
        if not free:
            raise LanUnavailable("no free 10.213.X.0/24 for the namespaces")
        self.net = f"10.213.{random.choice(free)}"
        self.switch = f"fcs-{self.tag}-sw"
        self.here = f"fcs{self.tag}r"
        self.hosts: list[str] = []
        self.procs: list[subprocess.Popen] = []
        try:
            _ip(["netns", "add", self.switch])
            _ip(["-n", self.switch, "link", "add", "br0", "type", "bridge"])
            _ip(["-n", self.switch, "link", "set", "br0", "up"])
            self._port(self.here, None, f"{self.net}.1")
            for k in range(1, n + 1):
                ns = f"fcs-{self.tag}-h{k}"
                _ip(["netns", "add", ns])
                self.hosts.append(ns)
                _ip(["-n", ns, "link", "set", "lo", "up"])
                self._port(f"fcs{self.tag}h{k}", ns, self.ip(k))
        except BaseException:
            self.close()
            raise

    def _port(self, name: str, ns: str | None, addr: str) -> None:
        """A veth from namespace ``ns`` (None: this one), address ``addr``, to the bridge."""
        peer = name + "s"
        _ip(["link", "add", name, "type", "veth", "peer", "name", peer])
        _ip(["link", "set", peer, "netns", self.switch])
        _ip(["-n", self.switch, "link", "set", peer, "master", "br0", "up"])
        if ns is not None:
            _ip(["link", "set", name, "netns", ns])
        at = ["-n", ns] if ns is not None else []
        _ip([*at, "addr", "add", f"{addr}/24", "dev", name])
        _ip([*at, "link", "set", name, "up"])

    def ip(self, k: int) -> str:
        return f"{self.net}.{k + 1}"

    def start(self, k: int, args: list[str], log: Path) -> subprocess.Popen:
        """``python ARGS`` in host k's namespace (``ip netns exec`` execs it: the same pid), with
        this checkout importable and encryption required of every Dask link."""
        env = {**os.environ, "PYTHONPATH": str(ROOT),
               "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
               "DASK_TEMPORARY_DIRECTORY": str(log.parent)}  # Dask's scratch space beside the log
        with open(log, "w") as f:
            p = subprocess.Popen(["ip", "netns", "exec", self.hosts[k - 1], sys.executable, *args],
                                 cwd=ROOT, stdin=subprocess.DEVNULL, stdout=f,
                                 stderr=subprocess.STDOUT, env=env)
        self.procs.append(p)
        return p

    def close(self) -> None:
        """Kill what runs in the namespaces (by pid), delete them, the switch and this veth."""
        pids = [int(p) for ns in self.hosts
                for p in _ip(["netns", "pids", ns], check=False).stdout.split()]
        pids += [p.pid for p in self.procs]
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        for p in self.procs:
            p.wait()
        deadline = time.monotonic() + 5
        while any(alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        for ns in [*self.hosts, self.switch]:
            for _ in range(20):  # a namespace still busy is deleted on a later try
                r = _ip(["netns", "del", ns], check=False)
                if not Path("/run/netns", ns).exists():
                    break
                time.sleep(0.1)
            else:
                print(f"lan: could not delete namespace {ns}: {r.stderr.strip()}", file=sys.stderr)
        _ip(["link", "del", self.here], check=False)  # gone with its peer, normally
        self.hosts.clear()


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None if they can."""
    return unavailable()


def tls_args(pki: Path, name: str) -> list[str]:
    return ["--tls-ca-file", str(pki / "ca.pem"), "--tls-cert", str(pki / f"{name}.pem"),
            "--tls-key", str(pki / f"{name}-key.pem")]


class TlsCluster:
    """A scheduler on host 1 and a worker of one thread on each of hosts 2 and 3, over TLS."""

    def __init__(self, lan: Lan, tmp: Path, preload: bool = True) -> None:
        self.lan, self.tmp = lan, tmp
        self.pki = tmp / "pki"
        make_pki(self.pki, ["scheduler", "worker1", "worker2", "client"],
                 hosts=[lan.ip(k) for k in (1, 2, 3)])
        self.address = f"tls://{lan.ip(1)}:{PORT}"
        self.scheduler = lan.start(1, ["-m", "dask", "scheduler", "--host", f"tls://{lan.ip(1)}",
                                       "--port", str(PORT), "--no-dashboard",
                                       "--dashboard-address", "127.0.0.1:0",
                                       *tls_args(self.pki, "scheduler")], tmp / "scheduler.log")
        self.workers = {}
        for k, name in ((2, "worker1"), (3, "worker2")):
            self.workers[lan.ip(k)] = lan.start(k, [
                "-m", "dask", "worker", self.address, "--host", lan.ip(k), "--nthreads", "1",
                "--no-nanny", "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                "--local-directory", str(tmp / name),
                *(["--preload", "orchestrator.sweep.cluster"] if preload else []),
                *tls_args(self.pki, name)], tmp / f"{name}.log")

    def client(self):
        """A client of the cluster with this test's certificate, once both workers are in."""
        from distributed import Client

        c = Client(self.address, security=cluster.security_of(identity(self.pki, "client")),
                   timeout=60, set_as_default=False)
        c.wait_for_workers(len(self.workers), timeout=120)
        return c

    def executor(self) -> DaskExecutor:
        return executor_for(self.address, certs=self.pki)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in self.tmp.glob("*.log"))
