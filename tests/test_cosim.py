"""The paper scenario as a swarm: Zenoh agent processes against in-process agents, both rules.

Identity and determinism need only a short horizon (`SHORT`, `SHORT_ST`: hundreds of ST events,
hundreds of ET checks, the observer transient under way): one run per (rule, transport), shared
by the tests below. Convergence is checked once, in-process, over the paper's whole horizon, against the
counts and figures of the README's sample output.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agent.records import (KIND_PUBLICATION, KIND_QUERY, KIND_REPLY, NS, EventRecord,
                           MessageRecord, agent_topics)
import locked
from orchestrator import log as logread, simulation
from orchestrator.cli import main as cli_main

SHORT = 0.05
#: ST's runs of the identity tests are shorter: 996 events and 4290 messages by 5 ms, the observer
#: transient with its rounds of agents sampling together (over Zenoh each event costs about 6 ms
#: of CPU, and the events after these 5 ms come at a slower pace of the same kind).
SHORT_ST = 0.005
RULES = ("st", "et")


def run(sc, dz, rule: str, transport: str, path: Path) -> simulation.RunResult:
    return simulation.run(sc, dz, rule, simulation.make_swarm(transport, sc.n_agents),
                          simulation.RunOptions(path=path, progress=False))


@pytest.fixture(scope="module")
def short(paper):
    sc, dz = paper
    return sc.with_overrides(horizon=SHORT), dz


@pytest.fixture(scope="module")
def runs(short, tmp_path_factory) -> dict[tuple[str, str], simulation.RunResult]:
    sc, dz = short
    out = tmp_path_factory.mktemp("cosim")
    horizon = {"st": SHORT_ST, "et": SHORT}
    return {(rule, transport): run(sc.with_overrides(horizon=horizon[rule]), dz, rule, transport,
                                   out / f"{rule}_{transport}.mcap")
            for rule in RULES for transport in ("inprocess", "zenoh")}


def raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]


def typed(path: Path, n: int, channel: str) -> list:
    return list(logread.open_log(path).typed_records(agent_topics(n, [channel])))


# ---------------------------------------------------------------------- identity, determinism
@pytest.mark.parametrize("rule", RULES)
def test_zenoh_and_inprocess_give_identical_records(runs, short, rule: str) -> None:
    sc, _ = short
    a, b = runs[rule, "inprocess"], runs[rule, "zenoh"]
    assert (a.transport, b.transport) == ("inprocess", "zenoh")
    if rule == "st":  # parallel grants over both (test_grants.py: the same log as sequential ones)
        assert a.grants["order"] == b.grants["order"] == "parallel"
    ev_a, ev_b = typed(a.path, sc.n_agents, "event"), typed(b.path, sc.n_agents, "event")
    assert all(type(e) is EventRecord for e in ev_a)
    assert len(ev_a) > (1000 if rule == "st" else 80)
    assert {e.agent for e in ev_a} == set(range(1, sc.n_agents + 1))
    # same instants to the nanosecond, agents, conditions, norms, scheduled instants, details
    assert ev_a == ev_b
    ms_a, ms_b = typed(a.path, sc.n_agents, "message"), typed(b.path, sc.n_agents, "message")
    assert all(type(m) is MessageRecord for m in ms_a) and len(ms_a) > 4000
    assert ms_a == ms_b
    assert a.agents == b.agents and a.settling == b.settling
    # and the whole recorded content: every message, event, state sample and D(t), byte for byte
    assert raw_messages(a.path) == raw_messages(b.path)


#: The horizons of the determinism test's own runs: the observer transient under way, hundreds
#: of ST events (746 in 2 ms), 10 ET checks of every agent (a run repeated gives the same log
#: however long it is; three short runs cost less than two of `SHORT`).
SEEDED = {"st": 0.002, "et": 0.01}


@pytest.mark.parametrize("rule", RULES)
def test_same_seed_gives_the_same_log_content_and_another_seed_does_not(short, tmp_path,
                                                                        rule: str) -> None:
    sc, dz = short
    sc = sc.with_overrides(horizon=SEEDED[rule])
    first = run(sc, dz, rule, "inprocess", tmp_path / "first.mcap")
    again = run(sc, dz, rule, "inprocess", tmp_path / "again.mcap")
    assert raw_messages(again.path) == raw_messages(first.path)
    assert again.tallies == first.tallies
    assert first.total_triggers > (500 if rule == "st" else 40)
    other = run(sc.with_overrides(seed=1), dz, rule, "inprocess", tmp_path / "seed1.mcap")
    assert raw_messages(other.path) != raw_messages(first.path)   # the comparison can tell runs apart


# ---------------------------------------------------------------------- what the messages are
def test_st_each_query_is_answered_and_the_count_follows_from_the_events(runs, short) -> None:
    """At an event of agent i at t: one query to each of its d_i neighbours, each answered by
    that neighbour at the same t; when neighbours sample at the same t, a second round of one
    query (and reply) to each of them. Nothing else is sent."""
    sc, _ = short
    res = runs["st", "zenoh"]
    nbrs = {i: [j for j, _ in sc.graph.neighbours(i)] for i in range(1, sc.n_agents + 1)}
    events = typed(res.path, sc.n_agents, "event")
    at: dict[int, set[int]] = {}
    for e in events:
        at.setdefault(e.t_ns, set()).add(e.agent)
    expected = Counter()
    for e in events:
        co = [j for j in nbrs[e.agent] if j in at[e.t_ns]]
        for j in nbrs[e.agent] + co:
            expected[e.t_ns, e.agent, j] += 1
    msgs = typed(res.path, sc.n_agents, "message")
    queries = Counter((m.t_ns, m.sender, m.receiver) for m in msgs if m.kind == KIND_QUERY)
    replies = Counter((m.t_ns, m.receiver, m.sender) for m in msgs if m.kind == KIND_REPLY)
    assert {m.kind for m in msgs} == {KIND_QUERY, KIND_REPLY}
    assert queries == expected
    assert replies == expected                  # from the queried agent, to the querier, same t
    assert sum(1 for t in at if len(at[t]) > 1) >= 1      # t = 0 at least: a second round happened
    assert res.total_messages == 2 * sum(expected.values())
    for a in res.agents:
        i = a["id"]
        asked = sum(k for (_, s, _), k in expected.items() if s == i)
        answered = sum(k for (_, _, r), k in expected.items() if r == i)
        assert a["messages"]["sent_by_kind"] == {"query": asked, "reply": answered}
        assert a["messages"]["received_by_kind"] == {"query": answered, "reply": asked}


def test_et_publishes_to_every_neighbour_at_every_check(runs, short) -> None:
    sc, _ = short
    res = runs["et", "zenoh"]
    period = int(round(sc.monitor_period * NS))
    checks = range(0, int(round(SHORT * NS)), period)
    assert len(checks) == int(round(SHORT / sc.monitor_period))
    expected = Counter((t, i, j) for t in checks for i in range(1, sc.n_agents + 1)
                       for j, _ in sc.graph.neighbours(i))
    msgs = typed(res.path, sc.n_agents, "message")
    assert {m.kind for m in msgs} == {KIND_PUBLICATION}
    assert Counter((m.t_ns, m.sender, m.receiver) for m in msgs) == expected
    for a in res.agents:
        assert a["messages"]["sent"] == len(checks) * len(sc.graph.neighbours(a["id"]))
    # events only at checks (plus the initial sample at 0 of every agent)
    events = typed(res.path, sc.n_agents, "event")
    assert all(e.t_ns % period == 0 for e in events)
    assert sorted(e.agent for e in events if e.t_ns == 0) == list(range(1, sc.n_agents + 1))


# ---------------------------------------------------------------------- the log
def test_count_agrees_with_the_run(runs, capsys) -> None:
    for (rule, transport), res in runs.items():
        assert res.rule == rule and res.transport == transport
        t = logread.tallies(res.path)
        assert t["agents"] == res.agents and t["totals"] == res.tallies["totals"]
        assert t["rule"] == t["strategy"] == rule
        assert cli_main(["count", str(res.path), "--json"]) == 0
        printed = json.loads(capsys.readouterr().out)
        assert printed["totals"]["triggers"] == res.total_triggers
        assert printed["totals"]["messages"] == res.total_messages
        assert printed["totals"]["bytes"] == sum(a["messages"]["bytes_sent"] for a in res.agents)
        assert [a["triggers"]["by_condition"] for a in printed["agents"]] == \
            [a["triggers"]["by_condition"] for a in res.agents]
        # the trigger counts are the event records (less the sample at t = 0)
        per_agent = Counter(r["agent"] for tp, _, r in logread.iter_records(res.path)
                            if tp.endswith("/event") and r["condition"] != "init")
        assert [a["triggers"]["total"] for a in res.agents] == \
            [per_agent[a["id"]] for a in res.agents]


def test_log_has_summary_statistics_and_metadata(runs, short) -> None:
    sc, _ = short
    res = runs["st", "zenoh"]
    with open(res.path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    for a in res.agents:
        assert by_topic[f"/agent_{a['id']}/message"] == a["messages"]["sent"]
        assert by_topic[f"/agent_{a['id']}/event"] == a["triggers"]["total"] + 1   # + the t = 0 sample
    grid = int(round(SHORT_ST / sc.record_period)) + 1
    assert by_topic["/formation"] == grid
    assert all(by_topic[f"/agent_{i}/state"] == grid for i in range(1, sc.n_agents + 1))
    meta = logread.metadata(res.path)
    assert {"scenario", "design", "run", "tallies", "run_info"} <= set(meta)
    assert meta["scenario"]["name"] == "paper"
    assert meta["run"]["rule"] == "st" and logread.run_rule(meta["run"]) == "st"
    assert logread.run_rule({"strategy": "et"}) == "et"          # the name in older logs
    assert meta["run_info"]["transport"] == "zenoh" and meta["run_info"]["completed"] is True
    assert meta["run_info"]["run_id"] == res.run_id
    assert meta["run_info"]["virtual_time_reached_s"] == pytest.approx(SHORT_ST)
    assert np.allclose(meta["design"]["K"], [[2.1879, 0, -0.0947], [0, 2.1818, 0], [-0.0947, 0, 2.1797]],
                       atol=3e-4)


# ---------------------------------------------------------------------- convergence, once
#: The README's sample output (seed 0, the whole 1.5 s): triggers per agent, messages sent per
#: agent, D(0), the peak of D, the final D, the settling time to 5 % of D(0).
README = {
    "et": dict(triggers=[77, 94, 70, 125, 187, 99, 74, 191], by_condition={"13": 916, "14": 1},
               sent=[30000, 45000, 30000, 30000, 30000, 45000, 30000, 30000],
               D0=14.14, D_peak=487.5, D_final=0.1265, settle=1.2740),
    "st": dict(triggers=[1373, 1395, 1776, 2451, 3383, 1915, 1393, 3361],
               by_condition={"55": 5642, "58": 11405},
               sent=[7510, 9261, 7406, 10069, 11140, 11928, 8070, 9496],
               D0=14.14, D_peak=409.9, D_final=0.1474, settle=1.2960),
}


@pytest.mark.parametrize("rule", [pytest.param("et", marks=pytest.mark.slow), "st"])
def test_formation_converges_over_the_whole_horizon(paper, tmp_path, rule: str) -> None:
    sc, dz = paper
    assert sc.horizon == 1.5
    res = run(sc, dz, rule, "inprocess", tmp_path / f"{rule}.mcap")
    want = README[rule]
    s = res.settling
    # the run's last bits depend on numpy, scipy and the OpenBLAS kernel: the README's figures
    # are those of requirements.lock's environment
    if locked.differences():
        # elsewhere an event can move by one step and the rest of the run with it: measured on
        # the Haswell kernel, ET 915 triggers (77, 94, 71, 124, 186, 98, 73, 192) and D_final
        # 0.1247 for the README's 917 and 0.1265; ST the same as the README's
        assert res.total_triggers == pytest.approx(sum(want["triggers"]), rel=0.01)
        assert res.total_messages == pytest.approx(sum(want["sent"]), rel=0.01)
        assert s["D0"] == pytest.approx(want["D0"], abs=0.005)
        assert s["D_peak"] == pytest.approx(want["D_peak"], rel=0.005)
        assert s["D_final"] == pytest.approx(want["D_final"], rel=0.05)
        assert s["settling_5pct_D0"] == pytest.approx(want["settle"], abs=0.01)
    else:
        assert [a["triggers"]["total"] for a in res.agents] == want["triggers"]
        assert res.total_triggers == sum(want["triggers"])            # et 917, st 17047
        by_cond = Counter()
        for a in res.agents:
            by_cond.update(a["triggers"]["by_condition"])
        assert dict(by_cond) == want["by_condition"]
        assert [a["messages"]["sent"] for a in res.agents] == want["sent"]
        assert res.total_messages == sum(want["sent"])                # et 270000, st 74880
        if rule == "st":
            kinds = Counter()
            for a in res.agents:
                kinds.update(a["messages"]["sent_by_kind"])
            assert kinds == {"query": 37440, "reply": 37440}
        assert s["D0"] == pytest.approx(want["D0"], abs=0.005)
        assert s["D_peak"] == pytest.approx(want["D_peak"], abs=0.05)
        assert s["D_final"] == pytest.approx(want["D_final"], abs=5e-5)
        assert s["settling_5pct_D0"] == pytest.approx(want["settle"], abs=5e-4)
    # the observer transient makes D peak far above D(0); at the end D is far below its peak
    assert s["D_peak"] > 10 * s["D0"] and s["D_final"] < 1e-3 * s["D_peak"]
    # D(1.5) is the last /formation record
    last = list(logread.iter_records(res.path, topics=["/formation"]))[-1][2]
    assert last["t_ns"] == int(1.5 * NS) and last["D"] == s["D_final"]
