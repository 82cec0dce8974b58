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

from agent.records import agent_topics
from orchestrator import log as logread, simulation
from orchestrator.errors import RunError
from orchestrator.simulation import RunOptions, ZenohOptions
from orchestrator.swarm import zenoh as zenoh_swarm

from procs import alive, children, popen

ROOT = Path(__file__).resolve().parent.parent
#: The horizon of the short runs compared with an in-process run: ST has 746 events by 2 ms (the
#: observer transient; about 6 ms of CPU each over Zenoh), ET 500 checks by 50 ms (5 windows;
#: agents busy for a second over Zenoh).
SHORT = {"st": 0.002, "et": 0.05}


def run(sc, dz, rule: str, transport: str, path: Path, on_start=None, **zenoh) -> simulation.RunResult:
    sw = simulation.make_swarm(transport, sc.n_agents, zenoh=ZenohOptions(**zenoh))
    return simulation.run(sc, dz, rule, sw, RunOptions(path=path, progress=False, on_start=on_start))


@pytest.fixture(scope="module")
def reference(paper, tmp_path_factory) -> dict[str, Path]:
    """In-process runs of both rules over their `SHORT` horizons (what an undisturbed run records)."""
    sc, dz = paper
    out = tmp_path_factory.mktemp("reference")
    return {rule: run(sc.with_overrides(horizon=h), dz, rule, "inprocess", out / f"{rule}.mcap").path
            for rule, h in SHORT.items()}


def raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]


def typed(path: Path, channel: str, n: int = 8) -> list:
    return list(logread.open_log(path).typed_records(agent_topics(n, [channel])))


def descendants(pid: int) -> list[int]:
    """Children, grandchildren, ... of ``pid`` (agents are forks of the launcher, a child)."""
    out, todo = [], [pid]
    while todo:
        kids = children(todo.pop())
        out += kids
        todo += kids
    return out


def wait_gone(pids: list[int], limit: float) -> float:
    t0 = time.monotonic()
    while any(alive(p) for p in pids):
        if time.monotonic() - t0 > limit:
            raise AssertionError(f"processes {[p for p in pids if alive(p)]} still alive after {limit} s")
        time.sleep(0.02)
    return time.monotonic() - t0


def error_records(path: Path) -> list[dict]:
    return [r for _, _, r in logread.iter_records(path, topics=["/run/error"])]


#: A wall-clock bound is this many times what the test needs on an idle machine (or, where the
#: bound is the point, the configured timeout), measured from the event it is about.
HEADROOM = 5.0
#: The command timeout of the run whose agent is SIGSTOPped: the hung agent is noticed after it.
HUNG_TIMEOUT = 1.0
#: `ZenohSwarm.close` stops every agent, whatever state it is in, within this (Stop 0.5 s, a wait
#: of 1 s, SIGTERM 0.5 s, SIGKILL; a SIGSTOPped agent takes all of it: 2.2 s when idle).
CLOSE_S = 2.5


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_agent_killed_or_hung_fails_the_run_naming_it(paper, tmp_path, sig) -> None:
    """A killed agent is noticed at once (its liveliness token goes), well before the command
    timeout (10 s here); a stopped one after the timeout (1 s here). Either way the run fails
    naming it, the agents are stopped, and the log holds everything up to then."""
    sc, dz = paper
    victim = 3
    timeout = 10.0 if sig == signal.SIGKILL else HUNG_TIMEOUT
    marks: dict[str, object] = {}

    def hook(sw) -> None:
        delay = random.Random(int(sig)).uniform(0.3, 1.0)   # a point of the run, not its start
        close = sw.close

        def closing() -> None:  # the run gave up: the moment of detection (clean-up follows)
            marks["closing"] = time.monotonic()
            close()
        sw.close = closing

        def strike() -> None:
            time.sleep(delay)
            marks["pids"] = [p.pid for p in sw.procs.values()]
            marks["t"] = time.monotonic()
            os.kill(sw.procs[victim].pid, sig)
        threading.Thread(target=strike, daemon=True).start()

    path = tmp_path / "fault.mcap"
    with pytest.raises(RunError) as info:
        run(sc, dz, "st", "zenoh", path, on_start=hook, timeout=timeout)
    cleaned = time.monotonic() - marks["closing"]  # type: ignore[operator]
    detected = marks["closing"] - marks["t"]  # type: ignore[operator]
    err = info.value
    assert err.agent == victim
    assert f"agent {victim}" in str(err) and "virtual time" in str(err)
    # a stopped agent: noticed after the timeout, then as fast (1.0 s after the stop when idle);
    # a killed one: at once (0.02 s when idle), so within a limit below its 10 s timeout
    limit = HEADROOM * HUNG_TIMEOUT
    assert detected < limit < timeout or (sig == signal.SIGSTOP and detected < limit), \
        f"noticed {detected:.2f} s after the signal"
    # then every agent is stopped, the stopped one too (0.3 s, 2.2 s when idle)
    assert cleaned < HEADROOM * CLOSE_S, f"clean-up took {cleaned:.2f} s"
    wait_gone(marks["pids"], HEADROOM)                             # type: ignore[arg-type]
    # the log is finished (summary included) and holds the run up to the failure
    assert logread.has_summary(path)
    recs = error_records(path)
    assert len(recs) == 1 and recs[0]["agent"] == victim and recs[0]["t_ns"] > 0
    t = logread.tallies(path)
    assert t["totals"]["triggers"] > 0 and t["totals"]["messages"] > 0
    last_event = max(r["t_ns"] for tp, _, r in logread.iter_records(path) if tp.endswith("/event"))
    assert last_event <= recs[0]["t_ns"]
    assert logread.metadata(path)["run_info"]["completed"] is False


def _start_cli(tmp_path: Path) -> subprocess.Popen:
    return popen(
        [sys.executable, "-m", "orchestrator", "run", "--rule", "st", "--out", str(tmp_path),
         "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_agents(proc: subprocess.Popen, n: int = 8, limit: float = 60.0) -> None:
    """Until the agents (and their launcher) of a CLI run are up."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        if len(descendants(proc.pid)) >= n + 1:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the orchestrator exited with {proc.returncode}: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError("the agents did not start")


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory) -> dict[str, tuple[subprocess.Popen, Path]]:
    """Three `run` commands (the paper's 8 agents over Zenoh, its whole horizon: a minute of wall
    time and more), by the name of the signal a test below stops one with: each with its --out.
    Started at once, so that their start-ups overlap; each under way (its agents up, then a
    second into the run: hundreds of events) before any is stopped."""
    procs: dict[str, tuple[subprocess.Popen, Path]] = {}
    try:
        for name in ("SIGINT", "SIGTERM", "SIGKILL"):
            out = tmp_path_factory.mktemp(f"cli_{name}")
            procs[name] = (_start_cli(out), out)
        for proc, _ in procs.values():
            _wait_agents(proc)
        time.sleep(1.0)  # into the run
        yield procs
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.communicate()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_orchestrator_stops_agents_and_finishes_the_log(cli_runs, sig, code) -> None:
    proc, out = cli_runs[sig.name]
    try:
        kids = descendants(proc.pid)
        assert proc.poll() is None and len(kids) >= 9
        proc.send_signal(sig)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=120)   # a safety net: idle, it takes under a second
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == code, err
    assert "Traceback" not in err
    wait_gone(kids, HEADROOM * CLOSE_S - (time.monotonic() - t0))   # 0.3 s when idle
    log = out / "paper_st_seed0.mcap"
    assert logread.has_summary(log)
    assert [r["message"] for r in error_records(log)] == ["interrupted"]
    assert logread.tallies(log)["totals"]["triggers"] > 0
    assert logread.metadata(log)["run_info"]["completed"] is False


def test_agents_exit_on_their_own_when_the_orchestrator_is_killed(cli_runs) -> None:
    from agent.process import ROUTER_CHECK_S

    proc, _ = cli_runs["SIGKILL"]
    try:
        kids = descendants(proc.pid)
        assert proc.poll() is None
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert len(kids) >= 9
    # they notice the router is gone (polled every 0.5 s) and leave: 0.5 s when idle
    wait_gone(kids, HEADROOM * 2 * ROUTER_CHECK_S)


def test_connect_to_nothing_fails_at_once(tmp_path, capsys) -> None:
    """No router at the endpoint: exit 1 with one line at once, not after the 60 s start-up
    timeout (the command's `cli.main` in this process: an interpreter's start adds nothing to
    what is tested)."""
    from orchestrator.cli import main

    port = zenoh_swarm.free_port()   # nothing listens there
    t0 = time.monotonic()
    code = main(["run", "--rule", "st", "--horizon", "0.01", "--connect", f"tcp/127.0.0.1:{port}",
                 "--out", str(tmp_path), "--no-progress", "--start-timeout", "60"])
    took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert code == 1, err
    assert f"tcp/127.0.0.1:{port}" in err and "cannot connect" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert took < 10.0, took


def test_a_busy_port_is_avoided(paper, tmp_path, monkeypatch) -> None:
    """The first free port the swarm is handed is taken by the time it binds: it takes another,
    and the run records what the in-process run records. (ET over 5 ms, 5 checks of every agent:
    the port is chosen before the run starts, so a longer run would show nothing more.)"""
    import socket

    sc, dz = paper
    sc = sc.with_overrides(horizon=0.005)
    ref = run(sc, dz, "et", "inprocess", tmp_path / "inprocess.mcap").path
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    busy_port = busy.getsockname()[1]
    handed: list[int] = []
    real = zenoh_swarm.free_port

    def free_port() -> int:
        handed.append(busy_port if not handed else real())
        return handed[-1]

    monkeypatch.setattr(zenoh_swarm, "free_port", free_port)
    seen: dict[str, str] = {}
    try:
        res = run(sc, dz, "et", "zenoh", tmp_path / "p.mcap",
                  on_start=lambda sw: seen.update(endpoint=sw.endpoint))
    finally:
        busy.close()
    assert handed[0] == busy_port and len(handed) == 2
    assert seen["endpoint"] == f"tcp/127.0.0.1:{handed[1]}"
    assert logread.has_summary(res.path)
    assert len(raw_messages(ref)) > 1000
    assert raw_messages(res.path) == raw_messages(ref)


@pytest.mark.parametrize("rule", ["et", "st"])
def test_malformed_traffic_is_rejected_and_the_run_is_unchanged(paper, reference, tmp_path, rule, capfd) -> None:
    """A foreign session sprays the run's keys with garbage, wrong shapes, other runs' and stale
    messages; the agents drop them, and the run gives the events of an undisturbed run."""
    import msgpack
    import zenoh

    from agent import keys, wire, zenoh_config

    sc, dz = paper
    sc = sc.with_overrides(horizon=SHORT[rule])
    stop = threading.Event()
    sent = {"n": 0}
    threads: list[threading.Thread] = []

    def hook(sw) -> None:
        def spray() -> None:
            time.sleep(0.3)  # past t = 0, so that the estimate dated 0 below is stale
            with zenoh.open(zenoh_config.load("agent", connect=sw.endpoint)) as s:
                junk = [b"\x00\xffgarbage", msgpack.packb({"x": 1}), msgpack.packb([3, sw.run_id, 5]),
                        wire.Estimate("0ther0rn", 10**6, 2, [1.0, 2.0, 3.0]).encode(),
                        wire.Estimate(sw.run_id, 0, 2, [1e6, 1e6, 1e6]).encode(),       # stale, claims 2
                        wire.Estimate(sw.run_id, 10**6, 5, [0.0, 0.0, 0.0]).encode(),   # wrong sender
                        msgpack.packb([2, sw.run_id, 0, 1, ["__import__('os').system('touch /tmp/pwn')"], [], []])]
                while not stop.is_set():
                    for i in range(1, sc.n_agents + 1):
                        for j in junk:
                            s.put(keys.key(sw.run_id, 2 if i == 1 else i, "est"), j)
                        for what in ("state", "ctl"):
                            for reply in s.get(keys.key(sw.run_id, i, what), payload=junk[sent["n"] % 3], timeout=1.0):
                                pass
                        sent["n"] += 1
                    time.sleep(0.01)
        threads.append(threading.Thread(target=spray, daemon=True))
        threads[0].start()

    try:
        res = run(sc, dz, rule, "zenoh", tmp_path / "z.mcap", on_start=hook)
    finally:
        stop.set()
        for t in threads:
            t.join(10)  # its session closed: nothing of it outlives the test
    assert sent["n"] > 8
    ref = reference[rule]
    assert typed(res.path, "event") == typed(ref, "event")
    assert res.agents == logread.tallies(ref)["agents"]
    assert raw_messages(res.path) == raw_messages(ref)      # everything recorded, byte for byte
    err = capfd.readouterr().err
    assert "dropped" in err or "rejected" in err
    assert not Path("/tmp/pwn").exists()


@pytest.mark.slow
def test_same_log_content_under_cpu_load(paper, reference, tmp_path) -> None:
    """Zenoh runs of both rules with both cores busy record byte for byte what the in-process
    runs record."""
    sc, dz = paper
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = {rule: run(sc.with_overrides(horizon=h), dz, rule, "zenoh", tmp_path / f"{rule}.mcap").path
                  for rule, h in SHORT.items()}
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    for rule, path in loaded.items():
        content = raw_messages(path)
        assert len(content) > 1000
        assert content == raw_messages(reference[rule]), rule
