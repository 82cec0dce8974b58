"""Agents on several hosts: `python -m orchestrator host`, the standalone `router`, failures
across hosts, the agent launcher killed, and who may join (Zenoh user/password authentication).

The hosts are network namespaces (``ip netns``) joined to the test's own namespace by veth
pairs, with addresses of a private /24 the test picks (10.213.X.0/24, a /30 per veth) and no
route anywhere but that /24: all traffic stays on the loopback or these veths. Everything is
removed at the end, even on failure (the ``net`` fixture kills what runs in a namespace by pid,
then deletes it). These tests need root and iproute2; where namespaces cannot be created they
are skipped, saying why. The others (credentials, the launcher killed) run anywhere.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agent import credentials
from agent.records import agent_topics
from orchestrator import hosts, log as logread, simulation
from orchestrator.bench import hosts as hostbench, netns
from orchestrator.errors import ScenarioError
from orchestrator.simulation import RunOptions

from procs import alive, children, load_factor, popen

ROOT = Path(__file__).resolve().parent.parent
#: The paper scenario's horizon for the runs compared with an in-process run: 746 ST events and
#: 3244 messages, the observer transient with its rounds of agents sampling together (the
#: identity with the in-process run does not depend on the length; over Zenoh each event costs
#: about 6 ms of CPU, the agents' and the orchestrator's).
HORIZON = 0.002
#: Zenoh's link lease of broker_config/*.json5: a host cut off is noticed this long after it
#: last sent anything (its keep-alives go every lease / 4).
LEASE_S = 3.0
#: The requirement: a run whose host is lost ends within this of the loss being noticed.
END_WITHIN_S = 2.0


# --------------------------------------------------------------------------- helpers
def _run(cmd: list[str], check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, check=check)


def agents_of(pid: int) -> list[int]:
    """The agents of a host command or orchestrator ``pid``: the children of its launcher."""
    return [a for launcher in children(pid) for a in children(launcher)]


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def wait_until(cond, limit: float, what: str, step: float = 0.02) -> float:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > limit:
            raise AssertionError(f"{what}: not within {limit} s")
        time.sleep(step)
    return time.monotonic() - t0


Host = netns.Host
Net = netns.Net
_netns_unavailable = netns.unavailable


@pytest.fixture
def net(request):
    """Three namespaces standing in for hosts, removed at the end whatever happens."""
    yield from _namespaces(3)


def _namespaces(k: int):
    reason = _netns_unavailable()
    if reason is not None:
        pytest.skip(reason)
    try:
        n = Net(k)
    except netns.NetnsUnavailable as exc:
        pytest.skip(str(exc))
    try:
        yield n
    finally:
        n.close()


@pytest.fixture
def net4():
    """Four namespaces standing in for hosts, removed at the end whatever happens."""
    yield from _namespaces(4)


@pytest.fixture(scope="module")
def reference(paper, tmp_path_factory) -> Path:
    """The in-process run of the scenario the hosts run: paper, rule st, `HORIZON`."""
    sc, dz = paper
    out = tmp_path_factory.mktemp("reference") / "i.mcap"
    return simulation.run(sc.with_overrides(horizon=HORIZON), dz, "st",
                          simulation.make_swarm("inprocess", sc.n_agents),
                          RunOptions(path=out, progress=False)).path


def typed(path: Path, n: int = 8) -> list:
    return list(logread.open_log(path).typed_records(agent_topics(n, ["event", "message"])))


def raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]


def host_args(endpoint: str, run: str, agents: str, *extra: str) -> list[str]:
    return ["-m", "orchestrator", "host", "--connect", endpoint, "--run", run, "--agents", agents,
            "--start-timeout", "30", *extra]


def orchestrator_cmd(tmp_path: Path, run: str, *where: str, horizon: float = HORIZON) -> list[str]:
    return [sys.executable, "-m", "orchestrator", "run", "--rule", "st", "--horizon", str(horizon),
            "--launch", "none", "--run-id", run, "--out", str(tmp_path), "--no-progress",
            "--start-timeout", "60", *where]


class Watched:
    """A command whose stderr lines are read as they come, each with the time it arrived."""

    def __init__(self, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            with self._cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cond.notify_all()

    def seen(self, text: str) -> float | None:
        with self._cond:
            return next((t for t, ln in self.lines if text in ln), None)

    def wait_for(self, text: str, limit: float) -> float:
        deadline = time.monotonic() + limit
        with self._cond:
            while self.seen(text) is None:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise AssertionError(f"no {text!r} within {limit} s: {self.text()}")
                self._cond.wait(0.1)
            return self.seen(text)

    def wait(self, limit: float) -> int:
        return self.proc.wait(limit)

    def text(self) -> str:
        self._reader.join(5 if self.proc.poll() is not None else 0)
        with self._cond:
            return "\n".join(ln for _, ln in self.lines)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def finish(proc: subprocess.Popen, limit: float) -> int:
    try:
        return proc.wait(limit)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError(f"{proc.args[:8]} still running after {limit} s")


def secret_file(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    path.chmod(mode)
    return path


# --------------------------------------------------------------------------- namespaces
@pytest.mark.timeout(120)
def test_two_hosts_give_the_in_process_events(net, reference, tmp_path) -> None:
    """Agents 1-4 on one host, 5-8 on another (each started by one `host` command, before the
    orchestrator is up: they wait for its router); the orchestrator in the test's namespace with
    ``run --launch none --listen``. The log's events and messages are the in-process run's."""
    run_id = secrets.token_hex(4)           # 8 characters, as the in-process run's id
    endpoint = f"tcp/{net.router_ip}:7447"
    h1, h2 = net.hosts[:2]
    hosts_ = [net.start(h1, host_args(endpoint, run_id, "1-4"), tmp_path / "h1.log"),
              net.start(h2, host_args(endpoint, run_id, "5,6,7,8"), tmp_path / "h2.log")]
    orch = subprocess.run(orchestrator_cmd(tmp_path, run_id, "--listen", endpoint), cwd=ROOT,
                          capture_output=True, text=True, timeout=90)
    codes = [finish(p, 20) for p in hosts_]
    logs = [(tmp_path / f"h{k}.log").read_text() for k in (1, 2)]
    assert orch.returncode == 0, orch.stderr
    assert codes == [0, 0], logs
    assert "agents 1, 2, 3, 4 done" in logs[0] and "agents 5, 6, 7, 8 done" in logs[1]
    log = tmp_path / "paper_st_seed0.mcap"
    assert typed(log) == typed(reference)
    assert raw_messages(log) == raw_messages(reference)
    assert logread.metadata(log)["run_info"]["completed"] is True
    assert net.pids(h1) == [] and net.pids(h2) == []   # each host command left nothing behind


@pytest.mark.slow   # 16 s of CPU (all processes): over 20 s on 2 cores; 23-44 s at load average 18
@pytest.mark.timeout(300)
def test_64_agents_on_four_hosts_started_at_once_give_the_in_process_log(net4, tmp_path) -> None:
    """The start-up storm, smaller: 64 agents of the regular family (random 6-regular graph,
    seed 0) on 4 hosts, each host's 16 started by one `host` command, all four launched at once
    into the orchestrator's router (`orchestrator.bench.hosts`, as benchmarks/hosts256.py runs
    256). Every agent comes up, no host command says anything but that its agents started and
    were done, and the log's content (topic, log time, publish time, payload of every message)
    is the in-process run's."""
    from orchestrator.design import design

    sc = hostbench.family("regular256", 64, 0.0005)
    assert sc.name == "regular64" and sc.n_agents == 64 and sc.graph.degrees() == (6.0,) * 64
    dz = design(sc)
    ref = hostbench.inprocess_run(sc, dz, "st", tmp_path / "inprocess.mcap")
    row = hostbench.hosts_run(sc, dz, "st", net4, 4, tmp_path)
    assert row["ranges"] == [(1, 16), (17, 32), (33, 48), (49, 64)]
    assert row["host_codes"] == [0, 0, 0, 0] and row["problems"] == []
    assert row["agents_measured"] == 64
    assert row["events"] == ref["events"] and row["messages"] == ref["messages"]
    assert row["digest"] == ref["digest"]
    assert logread.metadata(tmp_path / "regular64_st_4hosts.mcap")["run_info"]["completed"] is True
    assert 0 < row["tokens_s"] <= row["ready_s"] and row["pss_mib"]["median"] <= row["rss_mib"]["median"]
    logs = [(tmp_path / f"host{k}.log").read_text() for k in (1, 2, 3, 4)]
    assert all(f"agents {', '.join(str(i) for i in range(lo, hi + 1))} done" in text
               for text, (lo, hi) in zip(logs, row["ranges"])), logs
    assert all(net4.pids(h) == [] for h in net4.hosts)
    print(f"\n64 agents on 4 hosts: ready {row['ready_s']:.2f} s, loop {row['loop_s']:.2f} s "
          f"({row['events']} events), PSS {row['pss_mib']['median']:.1f} MiB / agent")


def test_agents_split_over_hosts_in_contiguous_ranges() -> None:
    assert hostbench.split(256, 4) == [(1, 64), (65, 128), (129, 192), (193, 256)]
    assert hostbench.split(10, 3) == [(1, 3), (4, 7), (8, 10)]
    assert hostbench.split(5, 1) == [(1, 5)]
    with pytest.raises(hostbench.BenchError, match="expected 1 <= hosts <= agents"):
        hostbench.split(3, 4)


@pytest.mark.timeout(120)
def test_a_host_cut_off_fails_the_run_naming_its_agents(net, tmp_path) -> None:
    """Host 2's link is cut mid-run (``ip link set <veth> down``). Zenoh notices after its lease
    (3 s); the orchestrator (CLI) then exits 1 within 2 s with one line naming agents 5-8 of that
    host, its log finished. The host cut off stops its agents once its router is gone, host 1's
    leave on the orchestrator's Stop; nothing is left in either namespace."""
    run_id = secrets.token_hex(4)
    endpoint = f"tcp/{net.router_ip}:7447"
    h1, h2 = net.hosts[:2]
    hosts_ = [net.start(h1, host_args(endpoint, run_id, "1-4"), tmp_path / "h1.log"),
              net.start(h2, host_args(endpoint, run_id, "5-8"), tmp_path / "h2.log")]
    orch = Watched(orchestrator_cmd(tmp_path, run_id, "--listen", endpoint, horizon=1.5))
    try:
        running = orch.wait_for("agents connected; running", 60)
        time.sleep(1.0)                       # into the run: a few hundred events
        cut = time.monotonic()
        net.cut(h2)
        code = orch.wait(30)
        ended = time.monotonic()
    finally:
        orch.stop()
    err = orch.text()
    assert running and code == 1, err
    noticed = orch.seen("lost; waiting")
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "agents 5, 6, 7, 8 of host" in errors[0] and "disappeared" in errors[0], err
    assert "Traceback" not in err
    slow = load_factor()   # 1 when idle
    assert noticed is not None and noticed - cut < LEASE_S + slow, f"noticed {noticed - cut:.2f} s after the cut"
    assert ended - noticed < END_WITHIN_S * slow, f"the run ended {ended - noticed:.2f} s after the loss was noticed"
    print(f"\nlink cut -> loss noticed {noticed - cut:.2f} s -> orchestrator exited {ended - noticed:.2f} s "
          f"later ({ended - cut:.2f} s after the cut)")
    log = tmp_path / "paper_st_seed0.mcap"
    assert logread.has_summary(log)
    records = [r for _, _, r in logread.iter_records(log, topics=["/run/error"])]
    assert len(records) == 1 and records[0]["agent"] == 5
    assert logread.metadata(log)["run_info"]["completed"] is False
    # both hosts end by themselves: the cut one once Zenoh tells it its router is gone
    codes = [finish(p, 20) for p in hosts_]
    gone = time.monotonic() - cut
    logs = [(tmp_path / f"h{k}.log").read_text() for k in (1, 2)]
    assert codes[1] == 1 and "is gone" in logs[1], logs[1]
    assert codes[0] == 0, logs[0]
    assert net.pids(h1) == [] and net.pids(h2) == []
    print(f"host cut off: its processes all gone {gone:.2f} s after the cut")


@pytest.mark.timeout(120)
def test_a_hosts_agents_killed_fail_the_run_at_once(net, tmp_path) -> None:
    """Host 2's agents are killed (SIGKILL) mid-run: the orchestrator (CLI) exits 1 at once with
    one line naming agents 5-8, its log finished; both host commands end, leaving nothing."""
    run_id = secrets.token_hex(4)
    endpoint = f"tcp/{net.router_ip}:7447"
    h1, h2 = net.hosts[:2]
    hosts_ = [net.start(h1, host_args(endpoint, run_id, "1-4"), tmp_path / "h1.log"),
              net.start(h2, host_args(endpoint, run_id, "5-8"), tmp_path / "h2.log")]
    orch = Watched(orchestrator_cmd(tmp_path, run_id, "--listen", endpoint, horizon=1.5))
    try:
        orch.wait_for("agents connected; running", 60)
        time.sleep(1.0)              # Init, then a few hundred events
        victims = agents_of(hosts_[1].pid)
        assert len(victims) == 4
        t0 = time.monotonic()
        for pid in victims:
            os.kill(pid, signal.SIGKILL)
        code = orch.wait(30)
        took = time.monotonic() - t0
    finally:
        orch.stop()
    err = orch.text()
    assert code == 1, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "agents 5, 6, 7, 8 of host" in lines[0], err
    assert "Traceback" not in err
    assert took < END_WITHIN_S * load_factor(), f"the run ended {took:.2f} s after the kill"
    print(f"\nhost's agents killed -> orchestrator exited {took:.2f} s later")
    codes = [finish(p, 20) for p in hosts_]
    assert codes[1] == 1 and "killed by signal 9" in (tmp_path / "h2.log").read_text()
    assert codes[0] == 0
    log = tmp_path / "paper_st_seed0.mcap"
    assert logread.has_summary(log) and logread.metadata(log)["run_info"]["completed"] is False
    assert net.pids(h1) == [] and net.pids(h2) == []


@pytest.mark.timeout(120)
def test_with_authentication_a_client_without_credentials_is_refused(net, reference, tmp_path) -> None:
    """Everyone joins a standalone router (``router --credentials``) in the test's namespace: the
    orchestrator (``run --connect --credentials``) and two hosts with the credentials. From a
    third namespace, a host command without them, and a Zenoh client with a wrong password, are
    refused at connect; the run records exactly the in-process run's events and messages."""
    run_id = secrets.token_hex(4)
    endpoint = f"tcp/{net.router_ip}:7448"
    users = secret_file(tmp_path / "users", "formation:" + secrets.token_urlsafe(16) + "\n")
    wrong = secret_file(tmp_path / "wrong", "formation:not-the-password\n")
    h1, h2, h3 = net.hosts
    procs: list[subprocess.Popen] = []
    try:
        router = popen([sys.executable, "-m", "orchestrator", "router", "--listen", endpoint,
                                   "--credentials", str(users)], cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        procs.append(router)
        hosts_ = [net.start(h1, host_args(endpoint, run_id, "1-4", "--credentials", str(users)),
                            tmp_path / "h1.log"),
                  net.start(h2, host_args(endpoint, run_id, "5-8", "--credentials", str(users)),
                            tmp_path / "h2.log")]
        procs += hosts_
        orch = subprocess.Popen(orchestrator_cmd(tmp_path, run_id, "--connect", endpoint,
                                                 "--credentials", str(users)),
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(orch)
        # meanwhile, from the third host: no credentials, then a wrong password
        intruder = net.start(h3, host_args(endpoint, run_id, "3"), tmp_path / "h3.log")
        probe = net.start(h3, ["-c", PROBE, endpoint, str(wrong)], tmp_path / "probe.log")
        procs += [intruder, probe]
        assert finish(intruder, 30) == 1
        assert finish(probe, 30) == 0, (tmp_path / "probe.log").read_text()
        out, err = orch.communicate(timeout=90)
        codes = [finish(p, 20) for p in hosts_]
        router.send_signal(signal.SIGINT)
        rerr = router.communicate(timeout=10)[1]
        assert router.returncode == 0, rerr
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    refused = (tmp_path / "h3.log").read_text()
    assert "refused" in refused and "--credentials" in refused, refused
    assert len([ln for ln in refused.splitlines() if ln.startswith("error:")]) == 1, refused
    assert (tmp_path / "probe.log").read_text().split() == ["refused", "refused"]
    assert orch.returncode == 0, err
    assert codes == [0, 0]
    log = tmp_path / "paper_st_seed0.mcap"
    assert typed(log) == typed(reference)
    assert raw_messages(log) == raw_messages(reference)
    assert "user/password authentication on" in rerr
    assert net.pids(h1) == net.pids(h2) == net.pids(h3) == []


#: A Zenoh client of the run's router without credentials, then with the wrong ones (argv[2]):
#: prints "refused" or "admitted" for each.
PROBE = """
import os, sys, zenoh
from agent import credentials, zenoh_config
os.environ.pop(credentials.ENV_FILE, None)
for env in ({}, {credentials.ENV_FILE: sys.argv[2]}):
    os.environ.update(env)
    try:
        zenoh.open(zenoh_config.load("agent", connect=sys.argv[1])).close()
        print("admitted")
    except zenoh.ZError:
        print("refused")
"""


# --------------------------------------------------------------------------- this host only
def test_killing_the_agent_launcher_fails_the_run_with_one_line(tmp_path) -> None:
    """The agent launcher (the forkserver the agents are forked from) is killed mid-run. Before,
    the run went on and ended in a traceback (``subprocess.TimeoutExpired`` from the swarm's
    close, which waited for exit reports that only the launcher could give). Now: exit 1 with
    one line naming the launcher, the agents stopped (the kernel sends them SIGTERM when their
    launcher dies), the log finished."""
    orch = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "--rule", "st", "--out",
                             str(tmp_path), "--no-progress"], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: len(agents_of(orch.pid)) >= 8, 60, "the agents")
        time.sleep(1.0)                            # into the run
        launcher = children(orch.pid)[0]
        agents = agents_of(orch.pid)
        assert "agent.launcher" in cmdline(launcher) and len(agents) == 8
        t0 = time.monotonic()
        os.kill(launcher, signal.SIGKILL)
        _, err = orch.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if orch.poll() is None:
            orch.kill()
            orch.communicate()
    assert orch.returncode == 1, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert f"the agent launcher (pid {launcher}) was killed by signal 9" in err
    assert took < 5.0, took                        # 0.4 s when idle
    wait_until(lambda: not any(alive(p) for p in agents), 5, "the agents gone")
    log = tmp_path / "paper_st_seed0.mcap"
    assert logread.has_summary(log) and logread.metadata(log)["run_info"]["completed"] is False


@pytest.fixture(scope="module")
def local_router():
    """A router on a free port of 127.0.0.1 (this process), as `python -m orchestrator router`;
    one for the module (each test's keys are its own)."""
    from orchestrator.launcher import free_port
    from orchestrator.router import Router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Router(listen=endpoint) as r:
        yield endpoint, r


STOPS = [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -9)]


@pytest.fixture(scope="module")
def waiting_hosts(local_router):
    """A host command of agents 2, 5, 7 for each signal of `STOPS` (by its name), each of a run
    of its own that never starts: started at once, so that their start-ups overlap, and each
    with its agents up, connected and waiting for their orchestrator before any is stopped."""
    endpoint, _ = local_router
    hosts_: dict[str, subprocess.Popen] = {}
    try:
        for sig, _ in STOPS:
            hosts_[sig.name] = popen(
                [sys.executable, *host_args(endpoint, f"stop{int(sig)}", "2,5,7", "--start-timeout", "300")],
                cwd=ROOT, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for host in hosts_.values():
            wait_until(lambda: len(agents_of(host.pid)) == 3, 60, "the host's agents")
        time.sleep(0.5)                            # connected, waiting for their orchestrator
        yield hosts_
    finally:
        for host in hosts_.values():
            if host.poll() is None:
                host.kill()
            host.communicate()


@pytest.mark.parametrize("sig, code", STOPS)
def test_a_host_command_stopped_leaves_nothing(waiting_hosts, sig, code) -> None:
    """SIGINT and SIGTERM reach the host's agents (as SIGTERM: each closes its session); the
    command exits 130 / 143 once they are gone. Killed outright (SIGKILL), it cannot pass anything
    on, but its launcher sees its input close and exits, and the kernel stops the agents then."""
    host = waiting_hosts[sig.name]
    try:
        assert host.poll() is None, host.communicate()
        assert len(agents_of(host.pid)) == 3
        procs = [*children(host.pid), *agents_of(host.pid)]
        host.send_signal(sig)
        _, err = host.communicate(timeout=20)
    finally:
        if host.poll() is None:
            host.kill()
            host.communicate()
    assert host.returncode == code, err
    wait_until(lambda: not any(alive(p) for p in procs), 5, "the launcher and agents gone")
    if sig != signal.SIGKILL:
        assert "Traceback" not in err and "agents 2, 5, 7 stopped" in err, err


def test_credentials_file_must_be_private(tmp_path) -> None:
    path = secret_file(tmp_path / "c", "alice:s3cr:et\n", 0o600)
    assert credentials.read_file(path) == credentials.Credentials("alice", "s3cr:et", f"file {path}")
    assert credentials.read_file(path).password == "s3cr:et"         # split at the first ':'
    assert "s3cr" not in repr(credentials.read_file(path))           # never shown
    for mode in (0o644, 0o640, 0o604, 0o660):
        path.chmod(mode)
        with pytest.raises(credentials.CredentialsError, match=r"chmod 600"):
            credentials.read_file(path)
    path.chmod(0o400)
    assert credentials.read_file(path).user == "alice"
    bad = secret_file(tmp_path / "bad", "alice\n")
    with pytest.raises(credentials.CredentialsError, match=r"line 1: expected user:password"):
        credentials.read_file(bad)
    two = secret_file(tmp_path / "two", "a:1\n\nb:2\n")
    assert [c.user for c in credentials.read_dictionary(two)] == ["a", "b"]
    with pytest.raises(credentials.CredentialsError, match="a client needs exactly one"):
        credentials.read_file(two)
    assert credentials.from_env({}) is None
    env = {credentials.ENV_USER: "bob", credentials.ENV_PASSWORD: "pw"}
    assert credentials.from_env(env).user == "bob"
    with pytest.raises(credentials.CredentialsError, match="expected both set"):
        credentials.from_env({credentials.ENV_USER: "bob"})


@pytest.mark.parametrize("argv", [
    ["-m", "orchestrator", "host", "--connect", "tcp/127.0.0.1:9", "--run", "x", "--agents", "1"],
    ["-m", "orchestrator", "run", "--rule", "st", "--launch", "none", "--listen", "tcp/127.0.0.1:9"],
    ["-m", "orchestrator", "router", "--listen", "tcp/127.0.0.1:9"],
    ["-m", "agent", "--connect", "tcp/127.0.0.1:9", "--run", "x", "--id", "1"],
])
def test_a_readable_credentials_file_is_refused_with_one_line(tmp_path, argv) -> None:
    path = secret_file(tmp_path / "users", "alice:do-not-show\n", 0o644)
    r = subprocess.run([sys.executable, *argv, "--credentials", str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "mode 0644" in r.stderr and f"chmod 600 {path}" in r.stderr
    assert "do-not-show" not in r.stderr + r.stdout


def test_the_router_refuses_clients_without_valid_credentials(tmp_path, monkeypatch) -> None:
    """What Zenoh does with ``transport.auth.usrpwd``, through the zenoh Python package: the
    router's dictionary admits its users; no credentials, a wrong password or an unknown user
    are refused when the session opens (``zenoh.open`` raises)."""
    import zenoh

    from agent import zenoh_config
    from orchestrator.launcher import free_port
    from orchestrator.router import Router

    users = secret_file(tmp_path / "users", "alice:right\nbob:other\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    monkeypatch.setenv(credentials.ENV_FILE, str(users))
    with Router(listen=endpoint) as router:
        assert router.auth == f"file {users.resolve()}"
        monkeypatch.delenv(credentials.ENV_FILE)

        def opens(**env) -> bool:
            for k in (credentials.ENV_USER, credentials.ENV_PASSWORD):
                monkeypatch.delenv(k, raising=False)
            for k, v in env.items():
                monkeypatch.setenv(k, v)
            try:
                zenoh.open(zenoh_config.load("agent", connect=endpoint)).close()
                return True
            except zenoh.ZError:
                return False

        user, pw = credentials.ENV_USER, credentials.ENV_PASSWORD
        assert opens(**{user: "alice", pw: "right"}) and opens(**{user: "bob", pw: "other"})
        assert not opens()
        assert not opens(**{user: "alice", pw: "wrong"})
        assert not opens(**{user: "carol", pw: "right"})


def test_host_and_router_options_are_checked() -> None:
    assert hosts.parse_agents("3,4,7") == (3, 4, 7)
    assert hosts.parse_agents("7,1-3") == (1, 2, 3, 7)
    for bad in ("", "0", "3,3", "4-2", "x", "1,,2", "-1"):
        with pytest.raises(ScenarioError, match="--agents"):
            hosts.parse_agents(bad)
    assert hosts.check_endpoint("tcp/10.0.0.1:7447") and hosts.check_endpoint("tcp/[::1]:7447")
    for bad in ("10.0.0.1:7447", "tcp/10.0.0.1", "tcp/10.0.0.1:0", "tcp/host:99999"):
        with pytest.raises(ScenarioError, match="--connect"):
            hosts.check_endpoint(bad)
    with pytest.raises(ScenarioError, match="--run"):
        hosts.check_run_id("a/b")


def test_a_router_on_a_busy_port_fails_with_one_line(local_router, capsys) -> None:
    """(The command's `cli.main` in this process: an interpreter's start adds nothing to what is
    tested; the exit codes of the commands as processes are tested above.)"""
    from orchestrator.cli import main

    endpoint, _ = local_router                    # taken by the fixture's router
    code = main(["router", "--listen", endpoint])
    err = capsys.readouterr().err
    assert code == 1, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert f"cannot open the Zenoh router on {endpoint}" in err


def test_a_querier_is_waited_for_until_it_has_a_route(local_router) -> None:
    """`agent.process.wait_matching` (what an agent does at Init with its neighbours' queriers):
    a querier of a key nobody serves still matches nothing after the wait; once a client
    declares the queryable, the wait ends with every querier matched, and the first query
    after it gets its reply (a client's querier that had no route yet ended a query at once
    with none)."""
    import zenoh

    from agent import zenoh_config
    from agent.process import wait_matching

    endpoint, _ = local_router
    key = f"cosim/wm{secrets.token_hex(3)}/1/state"
    with zenoh.open(zenoh_config.load("agent", connect=endpoint)) as asking, \
            zenoh.open(zenoh_config.load("agent", connect=endpoint)) as serving:
        querier = asking.declare_querier(key, timeout=5.0)
        checks: list[int] = []
        assert wait_matching({1: querier}, 0.3, check=lambda: checks.append(1)) == [1]
        assert checks                                   # the check ran while it waited
        def answer(query) -> None:
            with query:
                query.reply(key, b"x")

        queryable = serving.declare_queryable(key, answer)
        assert wait_matching({1: querier}, 30.0) == []
        assert querier.matching_status.matching is True
        assert [r.ok.payload.to_bytes() for r in querier.get()] == [b"x"]
        queryable.undeclare()
        querier.undeclare()
