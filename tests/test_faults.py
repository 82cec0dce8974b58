"""Faults of a swarm of processes: dead and hung agents, interrupted orchestrator, endpoints,
malformed traffic. Each must fail loudly, quickly and cleanly, and lose nothing recorded."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from orchestrator import logread, simulation, swarm
from orchestrator.design import design
from orchestrator.errors import RunError
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def paper():
    sc = load_scenario("paper", horizon=1.5)
    return sc, design(sc)


def children(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def descendants(pid: int) -> list[int]:
    """Children, grandchildren, ... of ``pid`` (agents are forks of the launcher, a child)."""
    out, todo = [], [pid]
    while todo:
        kids = children(todo.pop())
        out += kids
        todo += kids
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_gone(pids: list[int], limit: float) -> float:
    t0 = time.monotonic()
    while any(alive(p) for p in pids):
        if time.monotonic() - t0 > limit:
            raise AssertionError(f"processes {[p for p in pids if alive(p)]} still alive after {limit} s")
        time.sleep(0.02)
    return time.monotonic() - t0


def error_records(path: Path) -> list[dict]:
    return [r for _, _, r in logread.iter_records(path, topics=["/run/error"])]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_agent_killed_or_hung_fails_the_run_naming_it(paper, tmp_path, sig) -> None:
    sc, dz = paper
    victim = 3
    marks: dict[str, float] = {}

    def hook(sw) -> None:
        delay = random.Random(int(sig)).uniform(0.3, 1.0)   # a point of the run, not its start

        def strike() -> None:
            time.sleep(delay)
            marks["pids"] = [p.pid for p in sw.procs.values()]  # type: ignore[assignment]
            marks["t"] = time.monotonic()
            os.kill(sw.procs[victim].pid, sig)
        threading.Thread(target=strike, daemon=True).start()

    path = tmp_path / "fault.mcap"
    with pytest.raises(RunError) as info:
        simulation.run(sc, dz, "st", transport="zenoh", path=path, progress=False, on_swarm=hook,
                       timeout=1.0)
    detected = time.monotonic() - marks["t"]
    err = info.value
    assert err.agent == victim
    assert f"agent {victim}" in str(err) and "virtual time" in str(err)
    limit = 2.0 if sig == signal.SIGKILL else 1.0 + 2.5   # the timeout, then as fast
    assert detected < limit, detected
    wait_gone(marks["pids"], 2.0)                                  # type: ignore[arg-type]
    # the log is finished (summary included) and holds the run up to the failure
    assert logread.has_summary(path)
    recs = error_records(path)
    assert len(recs) == 1 and recs[0]["agent"] == victim and recs[0]["t_ns"] > 0
    t = logread.tallies(path)
    assert t["totals"]["triggers"] > 0 and t["totals"]["messages"] > 0
    last_event = max(r["t_ns"] for tp, _, r in logread.iter_records(path) if tp.endswith("/event"))
    assert last_event <= recs[0]["t_ns"]


def _start_cli(tmp_path: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "orchestrator", "run", "--strategy", "st", "--out", str(tmp_path),
         "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_agents(proc: subprocess.Popen, n: int = 8, limit: float = 30.0) -> list[int]:
    """The agents (and their launcher) of a CLI run, once the run is under way."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        kids = descendants(proc.pid)
        if len(kids) >= n + 1:
            time.sleep(2.0)  # into the run
            return descendants(proc.pid)
        time.sleep(0.05)
    raise AssertionError("the agents did not start")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_orchestrator_stops_agents_and_finishes_the_log(tmp_path, sig, code) -> None:
    proc = _start_cli(tmp_path)
    kids = _wait_agents(proc)
    proc.send_signal(sig)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert wait_gone(kids, 2.0 - (time.monotonic() - t0) + 0.5) < 2.5
    assert time.monotonic() - t0 < 3.0
    log = tmp_path / "paper_st_seed0.mcap"
    assert logread.has_summary(log)
    assert error_records(log)[0]["message"] == "interrupted"
    assert logread.tallies(log)["totals"]["triggers"] > 0


def test_agents_exit_on_their_own_when_the_orchestrator_is_killed(tmp_path) -> None:
    proc = _start_cli(tmp_path)
    kids = _wait_agents(proc)
    proc.kill()
    proc.communicate(timeout=10)
    wait_gone(kids, 3.0)   # they notice the router is gone (0.5 s poll) and leave


def test_connect_to_nothing_fails_at_once(tmp_path) -> None:
    port = swarm.free_port()   # nothing listens there
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "orchestrator", "run", "--strategy", "st", "--horizon", "0.01",
                        "--connect", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path), "--no-progress"],
                       cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert f"tcp/127.0.0.1:{port}" in r.stderr and "cannot connect" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert time.monotonic() - t0 < 5.0


def test_a_busy_port_is_avoided(paper, tmp_path, monkeypatch) -> None:
    import socket

    sc, dz = paper
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    ports = iter([busy.getsockname()[1]])
    real = swarm.free_port
    monkeypatch.setattr(swarm, "free_port", lambda: next(ports, None) or real())
    try:
        res = simulation.run(sc.with_overrides(horizon=0.002), dz, "st", transport="zenoh",
                             path=tmp_path / "p.mcap", progress=False)
    finally:
        busy.close()
    assert res.total_triggers >= 0 and logread.has_summary(res.path)


def _events(path: Path) -> list[tuple[int, int, str]]:
    return [(r["t_ns"], r["agent"], r["condition"]) for tp, _, r in logread.iter_records(path)
            if tp.endswith("/event")]


@pytest.mark.parametrize("rule, horizon", [("et", 0.05), ("st", 0.05)])
def test_malformed_traffic_is_rejected_and_the_run_is_unchanged(paper, tmp_path, rule, horizon, capfd) -> None:
    """A foreign session sprays the run's keys with garbage, wrong shapes, other runs' and stale
    messages; the agents drop them, and the run gives the events of an undisturbed run."""
    import msgpack
    import zenoh

    from agent import keys, wire, zenoh_config

    sc, dz = paper
    sc = sc.with_overrides(horizon=horizon)
    stop = threading.Event()
    sent = {"n": 0}

    def hook(sw) -> None:
        def spray() -> None:
            time.sleep(0.3)  # past t = 0, so that the estimate dated 0 below is stale
            with zenoh.open(zenoh_config.load("agent", connect=sw.endpoint)) as s:
                junk = [b"\x00\xffgarbage", msgpack.packb({"x": 1}), msgpack.packb([3, sw.run, 5]),
                        wire.Estimate("0ther0rn", 10**6, 2, [1.0, 2.0, 3.0]).encode(),
                        wire.Estimate(sw.run, 0, 2, [1e6, 1e6, 1e6]).encode(),       # stale, claims 2
                        wire.Estimate(sw.run, 10**6, 5, [0.0, 0.0, 0.0]).encode(),   # wrong sender
                        msgpack.packb([2, sw.run, 0, 1, ["__import__('os').system('touch /tmp/pwn')"], [], []])]
                while not stop.is_set():
                    for i in range(1, sc.n_agents + 1):
                        for j in junk:
                            s.put(keys.key(sw.run, 2 if i == 1 else i, "est"), j)
                        for what in ("state", "ctl"):
                            for reply in s.get(keys.key(sw.run, i, what), payload=junk[sent["n"] % 3], timeout=1.0):
                                pass
                        sent["n"] += 1
                    time.sleep(0.01)
        threading.Thread(target=spray, daemon=True).start()

    try:
        res = simulation.run(sc, dz, rule, transport="zenoh", path=tmp_path / "z.mcap", progress=False,
                             on_swarm=hook)
    finally:
        stop.set()
    ref = simulation.run(sc, dz, rule, transport="inprocess", path=tmp_path / "i.mcap", progress=False)
    assert sent["n"] > 8
    assert _events(res.path) == _events(ref.path)
    assert res.agents == ref.agents
    err = capfd.readouterr().err
    assert "dropped" in err or "rejected" in err
    assert not Path("/tmp/pwn").exists()


def test_same_log_content_under_cpu_load(paper, tmp_path) -> None:
    """Five Zenoh runs with both cores busy give byte-identical message content."""
    from mcap.reader import make_reader

    sc, dz = paper
    sc = sc.with_overrides(horizon=0.05)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        contents = []
        for k in range(5):
            r = simulation.run(sc, dz, "st" if k % 2 == 0 else "et", transport="zenoh",
                               path=tmp_path / f"{k}.mcap", progress=False)
            with open(r.path, "rb") as f:
                contents.append([(c.topic, m.log_time, m.data)
                                 for _, c, m in make_reader(f).iter_messages(log_time_order=True)])
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert contents[0] == contents[2] == contents[4]
    assert contents[1] == contents[3]
    assert len(contents[0]) > 1000
