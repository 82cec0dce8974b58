"""The rule ``predict`` run by the orchestrator: exact predictions without innovation, the limit
of small thresholds, and the two transports (its math alone: tests/test_predict_math.py)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.records import KIND_PUSH
from agent.units import to_ns
from orchestrator.sim import Environment, IdealLinks, Sequential
from orchestrator.sim.protocols import Predictive
from orchestrator.scenario import scenario_from_dict
from orchestrator.simulation import RunOptions, build_configs, make_swarm, run
from orchestrator.sweep import scenario_with

from logrecords import content, records


_records, _content = records, content



@pytest.fixture(scope="module")
def exact(paper):
    """The paper scenario with x_hat(0) = x(0): eps = 0 for ever, so nothing is unpredictable."""
    sc, ds = paper
    d = sc.with_overrides(horizon=0.03).to_dict()
    d["initial"] = {"x": d["initial"]["x"], "x_hat": d["initial"]["x"]}
    return scenario_with(scenario_from_dict(d), {"rule.push_on_control": True}, "predict"), ds


def test_without_innovation_the_prediction_is_exact(exact) -> None:
    """At every instant of the run, every agent's p~_i equals the true p_i (from its neighbours'
    own states), and no push comes from the prediction test: each push after t = 0 is made at
    a control event of its sender."""
    sc, ds = exact
    swarm = make_swarm("inprocess", sc.n_agents)
    swarm.start(build_configs(sc, ds, "predict", swarm.run_id))
    nbrs = {i: tuple(sc.graph.neighbours(i)) for i in range(1, sc.n_agents + 1)}
    worst = [0.0]
    checked = [0]
    pushes: list[tuple[int, int]] = []
    controls: set[tuple[int, int]] = set()

    class Probe:
        """Books that look at every agent's prediction each time the run settles its records."""

        verdict = None

        def add_wire(self, agent, events, messages, samples) -> None:
            pushes.extend((m.t_ns, m.sender) for m in messages if m.kind == KIND_PUSH)
            controls.update((e[0], agent) for e in events)

        def release(self, upto_ns: int) -> None:
            pass

        def settle(self) -> None:
            t = env.now
            if t == 0:
                return   # mid-way through the initial pushes
            cores = {i: rt.core for i, rt in swarm.runtimes.items()}
            z = {i: c._own(t)[3] for i, c in cores.items()}
            for i, c in cores.items():
                p_true = sum(w * (z[j] - z[i]) for j, w in nbrs[i])
                p_tilde = c.rule.p_tilde(t, c._state())
                worst[0] = max(worst[0], float(np.linalg.norm(p_tilde - p_true) / np.linalg.norm(p_true)))
                checked[0] += 1

    env = Environment(swarm, Probe(), nbrs, to_ns(sc.horizon), Sequential(), IdealLinks())
    try:
        env.run(Predictive(env.adj))
    finally:
        swarm.close()
    assert checked[0] > 500
    assert worst[0] < 1e-9
    later = [(t, i) for t, i in pushes if t > 0]
    assert later and all((t, i) in controls for t, i in later)


@pytest.mark.slow  # 6 s: an ET run monitored every 0.1 us
def test_small_thresholds_approach_et_with_a_fast_monitor(paper, tmp_path) -> None:
    """With c and delta_0 small, agents push so often that p~ is nearly p: the control events
    approach those of ET monitored every 0.1 us, the closer the smaller the thresholds."""
    sc, ds = paper
    base = sc.with_overrides(horizon=2.5e-4)
    et = run(base.with_overrides(monitor_period=1e-7), ds, "et", make_swarm("inprocess", sc.n_agents),
             RunOptions(path=tmp_path / "et.mcap", progress=False))
    ev_et = [e for e in _records(et.path)[0] if e.condition != "init"]
    gaps = {}
    for c in (3e-2, 3e-3):
        pr_sc = scenario_with(base, {"rule.c": c, "rule.delta_0": c / 100}, "predict")
        pr = run(pr_sc, ds, "predict", make_swarm("inprocess", sc.n_agents),
                 RunOptions(path=tmp_path / f"pr{c}.mcap", progress=False))
        ev_pr = [e for e in _records(pr.path)[0] if e.condition != "init"]
        d = []
        for i in range(1, sc.n_agents + 1):
            a = [e.t_ns for e in ev_et if e.agent == i]
            b = [e.t_ns for e in ev_pr if e.agent == i]
            if c == 3e-3:
                assert len(a) == len(b)
            d += [abs(x - y) for x, y in zip(a[:2], b[:2])]   # before the runs drift apart
        gaps[c] = float(np.mean(d))
    assert len(ev_et) > 15
    assert gaps[3e-3] < 0.3 * gaps[3e-2] and gaps[3e-3] < 300   # ns


def test_zenoh_and_in_process_give_the_same_predict_log(paper, tmp_path) -> None:
    sc, ds = paper
    sc = scenario_with(sc.with_overrides(horizon=0.02), {}, "predict")
    a = run(sc, ds, "predict", make_swarm("inprocess", sc.n_agents),
            RunOptions(path=tmp_path / "in.mcap", progress=False))
    b = run(sc, ds, "predict", make_swarm("zenoh", sc.n_agents),
            RunOptions(path=tmp_path / "z.mcap", progress=False))
    ca = _content(a.path)
    assert len(ca) > 300 and ca == _content(b.path)
    _, msgs = _records(a.path)
    assert {m.kind for m in msgs} == {KIND_PUSH}


def test_predict_under_a_network_pushes_are_delayed_and_lost(paper, tmp_path) -> None:
    sc, ds = paper
    sc = scenario_with(sc.with_overrides(horizon=0.02), {"rule.max_silence": 2e-3}, "predict")
    sc = sc.with_network({"delay": 1e-3, "loss": 0.2})
    res = run(sc, ds, "predict", make_swarm("inprocess", sc.n_agents),
              RunOptions(path=tmp_path / "n.mcap", progress=False))
    evs, msgs = _records(res.path)
    assert {m.fate for m in msgs} == {"delivered", "lost"}
    assert all(m.arrival_ns == m.t_ns + 1_000_000 for m in msgs if m.fate == "delivered")
    # with max_silence, no agent is silent for longer than 2 ms (pushes by sender)
    for i in range(1, sc.n_agents + 1):
        ts = sorted({m.t_ns for m in msgs if m.sender == i})
        assert ts[0] == 0 and max(np.diff(ts)) <= 2_000_000
