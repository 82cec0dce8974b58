"""Conservative parallel release: the log is the sequential
order's, record for record and in the same file order, over both transports, with and without
a network.

The in-process runs are compared as whole files (every record, its log time and its place in the
file); the Zenoh runs in parallel against the in-process sequential ones (the two orders and the
two transports at once). File order is log-time order for every loop, also ET's windows and
the loops under a network.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from orchestrator import simulation
from orchestrator.bench.runs import ring_scenario
from orchestrator.design import design
from logrecords import records


def file_order(path: Path) -> list[tuple[str, int, bytes]]:
    """Every record as (topic, log time, data), in the order of the file."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def run(sc, dz, path: Path, *, transport: str = "inprocess", sequential: bool = False,
        rule: str = "st") -> simulation.RunResult:
    return simulation.run(sc, dz, rule, simulation.make_swarm(transport, sc.n_agents),
                          simulation.RunOptions(path=path, progress=False, sequential=sequential))


PATH3 = {1: (2,), 2: (1, 3), 3: (2,)}          # 1 - 2 - 3


# ---------------------------------------------------------------------- the same log
@pytest.fixture(scope="module")
def ring32():
    sc = ring_scenario(32, 5e-6)
    return sc, design(sc)


@pytest.fixture(scope="module")
def sequential_logs(paper, ring32, tmp_path_factory) -> dict[str, tuple[Path, simulation.RunResult]]:
    out = tmp_path_factory.mktemp("grants")
    sc, dz = paper
    cases = {"paper": (sc.with_overrides(horizon=0.02), dz), "ring32": ring32}
    return {name: (out / f"{name}_seq.mcap", run(s, d, out / f"{name}_seq.mcap", sequential=True))
            for name, (s, d) in cases.items()}


@pytest.mark.parametrize("name, events_per_round", [("paper", 1.3), ("ring32", 5.0)])
def test_parallel_rounds_write_the_sequential_log_in_fewer_rounds(
        paper, ring32, sequential_logs, tmp_path, name: str, events_per_round: float) -> None:
    sc, dz = (paper[0].with_overrides(horizon=0.02), paper[1]) if name == "paper" else ring32
    seq_path, seq = sequential_logs[name]
    par = run(sc, dz, tmp_path / "par.mcap")
    assert seq.grants["order"] == "sequential" and par.grants["order"] == "parallel"
    events = par.total_triggers + sc.n_agents
    assert events > 400
    # sequentially, a hand-off per instant at which some agent has an event, and a second one
    # (the plans) at each instant where neighbours sample together
    by_t: dict[int, set[int]] = {}
    for e in records(seq_path)[0]:
        by_t.setdefault(e.t_ns, set()).add(e.agent)
    adj = {i: {j for j, _ in sc.graph.neighbours(i)} for i in range(1, sc.n_agents + 1)}
    together = sum(1 for agents in by_t.values() if any(adj[i] & agents for i in agents))
    assert seq.grants["rounds"] == len(by_t) + together
    assert events / par.grants["rounds"] > events_per_round
    a, b = file_order(seq_path), file_order(tmp_path / "par.mcap")
    assert a == b                                 # every record, log time and place in the file
    assert [r[1] for r in a] == sorted(r[1] for r in a)
    assert par.tallies == seq.tallies


def test_parallel_rounds_over_zenoh_write_the_sequential_log(ring32, sequential_logs,
                                                            tmp_path) -> None:
    """ring32 (many agents granted at once); the paper scenario's parallel runs over both
    transports are compared in tests/test_cosim.py."""
    sc, dz = ring32
    seq_path, seq = sequential_logs["ring32"]
    par = run(sc, dz, tmp_path / "par.mcap", transport="zenoh")
    assert par.grants["order"] == "parallel" and par.grants["rounds"] < seq.grants["rounds"]
    assert file_order(seq_path) == file_order(tmp_path / "par.mcap")


# Under a network, Fetches (a querier reading its neighbours' states as the queries arrive) run
# while the loop goes on; every draw of the network must come in the sequential order.
NETWORKS = {
    "paper": ({"delay": {"dist": "uniform", "low": 5e-5, "high": 2e-4}, "loss": 0.05, "retries": 1}, 0.05),
    "ring32": ({"delay": {"dist": "uniform", "low": 1e-9, "high": 2e-8}}, 5e-6),
}


@pytest.mark.parametrize("name", ["paper", "ring32"])
def test_under_a_network_parallel_fetches_write_the_sequential_log(paper, ring32, tmp_path,
                                                                   name: str) -> None:
    table, horizon = NETWORKS[name]
    sc, dz = paper if name == "paper" else ring32
    sc = sc.with_overrides(horizon=horizon).with_network(table)
    seq = run(sc, dz, tmp_path / "seq.mcap", sequential=True)
    par = run(sc, dz, tmp_path / "par.mcap")
    # over Zenoh only for the paper: test_network.py compares the transports on other networks
    over = run(sc, dz, tmp_path / "zen.mcap", transport="zenoh") if name == "paper" else par
    assert (seq.grants["order"], par.grants["order"]) == ("sequential", "parallel")
    assert seq.total_triggers > 250 and seq.total_messages > 1400
    if name == "paper":   # lost replies and re-sent queries: the draws of every link in order
        assert seq.tallies["totals"]["lost"] > 30 and seq.tallies["totals"]["resent"] > 30
    a = file_order(tmp_path / "seq.mcap")
    assert a == file_order(tmp_path / "par.mcap") == file_order(over.path)
    assert par.tallies == seq.tallies == over.tallies


def test_every_log_is_in_log_time_order(paper, tmp_path) -> None:
    """ET windows hand over 10 ms of checks at a time, agent by agent; the network loops record
    a query's fate at its sending: the file is in log-time order all the same."""
    sc, dz = paper
    short = sc.with_overrides(horizon=0.015)
    netted = short.with_network({"delay": 1e-3, "loss": 0.1})
    for k, (s, rule) in enumerate([(short, "et"), (netted, "st"), (netted, "et"), (short, "predict")]):
        path = tmp_path / f"{k}.mcap"
        run(s, dz, path, rule=rule)
        times = [r[1] for r in file_order(path)]
        assert len(times) > 250
        assert times == sorted(times), (rule, k)


def test_conservative_rounds_of_a_log_are_the_sequential_rounds_at_most_and_by_hand() -> None:
    from orchestrator.sim import conservative_rounds

    # 1 - 2 - 3: 1 and 3 at 0, 5; 2 at 0, 3. Rounds: {1,2,3} at 0; {2} at 3; {1,3} at 5.
    assert conservative_rounds({1: [0, 5], 2: [0, 3], 3: [0, 5]}, PATH3) == 3
    # 2 at 4 waits for 1 and 3 at 2: {1,2,3} at 0, {1,3} at 2, {2} at 4, {1} at 6.
    assert conservative_rounds({1: [0, 2, 6], 2: [0, 4], 3: [0, 2]}, PATH3) == 4


def test_a_runs_conservative_rounds_are_fewer_than_its_instants(paper, ring32, sequential_logs) -> None:
    from orchestrator.sim import conservative_rounds

    for name, sc in (("paper", paper[0]), ("ring32", ring32[0])):
        path, seq = sequential_logs[name]
        instants: dict[int, list[int]] = {}
        for e in records(path)[0]:
            instants.setdefault(e.agent, []).append(e.t_ns)
        adj = {i: tuple(j for j, _ in sc.graph.neighbours(i)) for i in instants}
        rounds = conservative_rounds({i: sorted(ts) for i, ts in instants.items()}, adj)
        events = sum(len(ts) for ts in instants.values())
        assert len(instants) == sc.n_agents
        # fewer than one per instant, and more than the most events of one agent
        assert max(len(ts) for ts in instants.values()) <= rounds < seq.grants["rounds"] <= events
        assert events / rounds > (1.3 if name == "paper" else 5.0)
