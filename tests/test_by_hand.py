"""Agents started by hand (as on other hosts): the orchestrator waits for them and runs as usual."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from agent.records import agent_topics
from orchestrator import log as logread, simulation
from orchestrator.simulation import RunOptions, ZenohOptions
from orchestrator.launcher import free_port

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow  # 6 s; tests/test_hosts.py runs agents started outside the orchestrator too
@pytest.mark.timeout(240)  # above the waits below, so that they report what went wrong
def test_agents_started_by_hand_give_the_in_process_events(paper, tmp_path) -> None:
    sc, dz = paper
    sc = sc.with_overrides(horizon=0.02)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = "byhand01"
    out: dict = {}

    def orchestrate() -> None:
        try:
            sw = simulation.make_swarm("zenoh", sc.n_agents, run_id=run_id,
                                       zenoh=ZenohOptions(launcher="none", listen=endpoint))
            out["res"] = simulation.run(sc, dz, "st", sw, RunOptions(path=tmp_path / "z.mcap", progress=False))
        except BaseException as exc:  # reported below
            out["err"] = exc

    t = threading.Thread(target=orchestrate)
    t.start()
    agents = []
    try:
        # what a user types on each host (here all on 127.0.0.1); retried until the router is up
        for i in range(1, sc.n_agents + 1):
            agents.append(subprocess.Popen(
                [sys.executable, "-m", "agent", "--connect", endpoint, "--run", run_id, "--id", str(i)],
                cwd=ROOT))
        t.join(120)
    finally:
        codes = []
        for a in agents:  # an agent still there is killed, and the orchestrator's error shown
            try:
                codes.append(a.wait(20))
            except subprocess.TimeoutExpired:
                a.kill()
                a.wait()
                codes.append(None)
    assert not t.is_alive(), "the orchestrator did not finish within 120 s"
    assert "err" not in out, out.get("err")
    res = out["res"]
    assert codes == [0] * sc.n_agents          # each agent left on the orchestrator's Stop
    assert res.run_id == run_id and res.transport == "zenoh"
    ref = simulation.run(sc, dz, "st", simulation.make_swarm("inprocess", sc.n_agents),
                         RunOptions(path=tmp_path / "i.mcap", progress=False))
    assert res.agents == ref.agents
    typed = lambda p: list(logread.open_log(p).typed_records(agent_topics(sc.n_agents, ["event", "message"])))
    assert typed(res.path) == typed(ref.path)
    assert res.total_triggers > 100
