"""Agents started by hand (as on other hosts): the orchestrator waits for them and runs as usual."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

from orchestrator import logread, simulation
from orchestrator.design import design
from orchestrator.scenario import load_scenario
from orchestrator.swarm import free_port

ROOT = Path(__file__).resolve().parent.parent


def test_agents_started_by_hand_give_the_in_process_events(tmp_path) -> None:
    sc = load_scenario("paper", horizon=0.02)
    dz = design(sc)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = "byhand01"
    out: dict = {}

    def orchestrate() -> None:
        try:
            out["res"] = simulation.run(sc, dz, "st", transport="zenoh", path=tmp_path / "z.mcap",
                                        launcher="none", listen=endpoint, run_id=run_id, progress=False)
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
    ref = simulation.run(sc, dz, "st", transport="inprocess", path=tmp_path / "i.mcap", progress=False)
    assert res.agents == ref.agents
    ev = lambda p: [(r["t_ns"], r["agent"], r["condition"]) for tp, _, r in logread.iter_records(p)
                    if tp.endswith("/event")]
    assert ev(res.path) == ev(ref.path)
