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
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        kids = children(proc.pid)
        if len(kids) >= n:
            time.sleep(3.0)  # well into the run (Init imports scipy in every agent)
            return children(proc.pid)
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
