"""The network in virtual time: the table, the model's draws, and hand-checked semantics of runs.

A 3-agent triangle (the paper's plant on K3) keeps the runs short; the identity of the two
transports and of the zero network with no network runs on the paper scenario itself.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agent.records import FATE_DELIVERED, FATE_LOST, FATE_OUTAGE, EventRecord
from orchestrator.design import design
from orchestrator.errors import ScenarioError
from orchestrator.log import Log

from logrecords import content, records
from orchestrator.network import (_BLOCK, Delay, LinkSpec, Loss, Network, NetworkSpec, Outage,
                                  philox_block, read_network)
from orchestrator.scenario import scenario_from_dict
from orchestrator.simulation import RunOptions, make_swarm, run
from orchestrator.validate import Problems

from agent.units import NS  # noqa: E402


# ---------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def triangle(paper):
    """The paper's plant and gains on a triangle of 3 agents, 0.05 s."""
    sc, _ = paper
    d = sc.to_dict()
    d["graph"] = {"n": 3, "edges": [[1, 2], [2, 3], [1, 3]]}
    d["initial"] = {"seed": 0}
    d["run"]["horizon"] = 0.05
    s = scenario_from_dict(d)
    return s, design(s)


def _run(sc, ds, rule: str, path: Path, transport: str = "inprocess"):
    return run(sc, ds, rule, make_swarm(transport, sc.n_agents), RunOptions(path=path, progress=False))


_records, _content = records, content



# ---------------------------------------------------------------------------- the table
def test_network_table_problems_name_their_fields(triangle) -> None:
    sc, _ = triangle
    bad = {"delay": {"dist": "gamma"}, "loss": 1.5, "bandwidth": -3, "jitter": 1,
           "outages": [{"agent": 4, "from": 0.2, "to": 0.1}], "retries": -1,
           "link": [{"between": [1, 1], "delay": 1e-3}]}
    with pytest.raises(ScenarioError) as ei:
        sc.with_network(bad)
    fields = [f for f, _, _ in ei.value.problems]
    assert fields == ["network.jitter", "network.delay.dist", "network.bandwidth", "network.loss",
                      "network.link[0].between", "network.outages[0].agent", "network.outages[0].to",
                      "network.retries"]
    assert "expected a probability in [0, 1]" in str(ei.value)


def test_link_overrides_pairs_over_agents_over_default() -> None:
    p = Problems()
    spec = read_network(p, {"delay": 1e-3, "link": [{"between": [1, 2], "delay": 5e-3},
                                                     {"agent": 2, "bandwidth": 1000.0, "delay": 2e-3}]},
                        7, 3)
    assert not p and spec is not None and spec.seed == 7
    assert spec.link(1, 2).delay.value == 5e-3 and spec.link(2, 1).bandwidth == 1000.0
    assert spec.link(2, 3).delay.value == 2e-3 and spec.link(3, 2).bandwidth == 1000.0
    assert spec.link(1, 3) == LinkSpec(Delay(value=1e-3))
    # the default timeout: 4 nominal round trips of the slowest link (5 ms + 100 B at 1000 B/s)
    assert spec.reply_timeout([(1, 2), (2, 3), (1, 3)]) == round(4 * 2 * (5e-3 + 0.1) * NS)


# ---------------------------------------------------------------------------- the model
def test_draws_are_counter_based_per_link() -> None:
    spec = NetworkSpec(LinkSpec(Delay(dist="uniform", low=0.0, high=1e-3)), seed=3)
    a, b = Network(spec), Network(spec)
    seq_a = [a.send(k * 1000, 1, 2, 40).arrival_ns for k in range(20)]
    for k in range(20):       # b interleaves another link: link 1 -> 2 draws the same
        b.send(k * 1000, 2, 1, 40)
        b.send(k * 1000, 1, 3, 40)
    seq_b = [b.send(k * 1000, 1, 2, 40).arrival_ns for k in range(20)]
    assert seq_a == seq_b
    # message k of the link draws the k-th Philox block keyed by (seed, sender, receiver)
    u = (int(philox_block(3, 1, 2, 5)[0]) >> 11) * 2.0 ** -53
    assert seq_a[5] == 5000 + round(u * 1e-3 * NS)


def test_draws_taken_in_blocks_are_the_counter_based_ones() -> None:
    # a link takes its draws `_BLOCK` messages at a time: across the edges of those blocks
    # message k still draws the k-th Philox block of its link
    spec = NetworkSpec(LinkSpec(Delay(dist="uniform", low=0.0, high=1e-3), loss=Loss(p=0.3)), seed=9)
    net = Network(spec)
    got = [net.send(0, 4, 1, 40) for _ in range(2 * _BLOCK + 3)]
    for k in (0, 1, _BLOCK - 1, _BLOCK, 2 * _BLOCK + 2):
        u_delay, u_loss = ((int(r) >> 11) * 2.0 ** -53 for r in philox_block(9, 4, 1, k)[:2])
        lost = u_loss < 0.3
        assert got[k].index == k
        assert got[k].fate == (FATE_LOST if lost else FATE_DELIVERED)
        assert got[k].arrival_ns == (-1 if lost else round(u_delay * 1e-3 * NS))
    assert {g.fate for g in got} == {FATE_LOST, FATE_DELIVERED}


def test_fifo_on_a_bandwidth_limited_link_hand_computed() -> None:
    # 1000 B/s: 45 B take 45 ms; delay 1 ms. Sent at 0, 10 ms and 100 ms:
    # the first ends at 45 ms, arrives 46; the second waits, ends at 90, arrives 91;
    # the third finds the link free, ends at 145, arrives 146.
    net = Network(NetworkSpec(LinkSpec(Delay(value=1e-3), bandwidth=1000.0)))
    got = [net.send(t, 1, 2, 45).arrival_ns for t in (0, 10_000_000, 100_000_000)]
    assert got == [46_000_000, 91_000_000, 146_000_000]
    assert net.send(0, 2, 1, 45).arrival_ns == 46_000_000   # the other direction is its own link


def test_outage_loses_everything_under_way() -> None:
    net = Network(NetworkSpec(LinkSpec(Delay(value=2e-3)),
                              outages=(Outage((1, 2), 10_000_000, 20_000_000),)))
    fates = {t: net.send(t, 1, 2, 40).fate for t in (7_000_000, 8_000_000, 15_000_000, 19_999_999, 20_000_000)}
    # sent at 8 ms it arrives at 10 ms, inside the outage; sent at 7 ms it arrives before
    assert fates == {7_000_000: FATE_DELIVERED, 8_000_000: FATE_OUTAGE, 15_000_000: FATE_OUTAGE,
                     19_999_999: FATE_OUTAGE, 20_000_000: FATE_DELIVERED}
    assert net.send(15_000_000, 1, 3, 40).fate == FATE_DELIVERED    # another link


def test_gilbert_elliott_loss_fraction_within_four_sigma() -> None:
    pgb, pbg, lg, lb = 0.02, 0.25, 0.01, 0.6
    loss = Loss(gilbert=True, p_good_bad=pgb, p_bad_good=pbg, loss_good=lg, loss_bad=lb)
    net = Network(NetworkSpec(LinkSpec(loss=loss), seed=11))
    n = 100_000
    lost = sum(net.send(k, 1, 2, 40).fate == FATE_LOST for k in range(n))
    pi_b = pgb / (pgb + pbg)
    mean = loss.stationary
    assert mean == pytest.approx(pi_b * lb + (1 - pi_b) * lg)
    lam = 1 - pgb - pbg        # the chain's second eigenvalue: losses are correlated (bursts)
    var = (mean * (1 - mean) + 2 * (lb - lg) ** 2 * pi_b * (1 - pi_b) * lam / (1 - lam)) / n
    assert abs(lost / n - mean) < 4 * math.sqrt(var)
    # and the bursts are there: more consecutive losses than Bernoulli losses of that rate give
    net2 = Network(NetworkSpec(LinkSpec(loss=loss), seed=12))
    seq = [net2.send(k, 1, 2, 40).fate == FATE_LOST for k in range(20_000)]
    pairs = sum(a and b for a, b in zip(seq, seq[1:])) / (len(seq) - 1)
    assert pairs > 3 * mean ** 2


# ---------------------------------------------------------------------------- runs by hand
def test_constant_delay_moves_each_st_application_to_t_k_plus_2d(triangle, tmp_path) -> None:
    sc, ds = triangle
    d = 1.5e-3
    res = _run(sc.with_network({"delay": d}), ds, "st", tmp_path / "d.mcap")
    evs, msgs = _records(res.path)
    assert len(evs) > 10
    for e in evs:
        assert e.t_ns - e.t_sample_ns == 2 * round(d * NS)
        assert all(age == round(d * NS) for _, age in e.ages_ns)   # answered at t_k + d
        assert e.next_ns > e.t_ns
    # every query reached its neighbour d later and every reply came back d after that
    assert all(m.fate == FATE_DELIVERED and m.arrival_ns - m.t_ns == round(d * NS) for m in msgs)
    # an agent asks again only after it applied: its next t_k is its event's next instant
    by_agent: dict[int, list[EventRecord]] = {}
    for e in evs:
        by_agent.setdefault(e.agent, []).append(e)
    for es in by_agent.values():
        assert [e.t_sample_ns for e in es[1:]] == [e.next_ns for e in es[:-1]]


def test_a_link_that_loses_everything_applies_at_the_timeout_with_what_it_held(triangle, tmp_path) -> None:
    sc, ds = triangle
    timeout = 2e-3
    net = {"delay": 1e-4, "reply_timeout": timeout,
           "link": [{"between": [1, 2], "loss": 1.0}]}
    res = _run(sc.with_network(net), ds, "st", tmp_path / "l.mcap")
    evs, msgs = _records(res.path)
    on_12 = [m for m in msgs if {m.sender, m.receiver} == {1, 2}]
    assert on_12 and all(m.fate == FATE_LOST and m.arrival_ns == -1 for m in on_12)
    assert not any(m.kind == "reply" and {m.sender, m.receiver} == {1, 2} for m in msgs)  # never asked
    for e in evs:
        ages = dict(e.ages_ns)
        if e.agent in (1, 2):
            assert e.t_ns - e.t_sample_ns == round(timeout * NS)   # a reply is always missing
            assert ages[2 if e.agent == 1 else 1] == -1            # never heard: no term in p
        else:
            assert e.t_ns - e.t_sample_ns == 2 * round(1e-4 * NS)
    assert res.tallies["totals"]["lost"] == len(on_12)
    assert res.tallies["totals"]["delivered"] == len(msgs) - len(on_12)


def test_retries_resend_the_missing_query_after_each_timeout(triangle, tmp_path) -> None:
    sc, ds = triangle
    net = {"delay": 1e-4, "reply_timeout": 1e-3, "retries": 2,
           "link": [{"between": [1, 2], "loss": 1.0}]}
    res = _run(sc.with_network(net), ds, "st", tmp_path / "r.mcap")
    evs, msgs = _records(res.path)
    ev1 = [e for e in evs if e.agent == 1]
    q12 = [m for m in msgs if m.kind == "query" and (m.sender, m.receiver) == (1, 2)]
    # each event of agent 1: a first query, two re-sends 1 ms apart, applied at 3 ms
    assert all(e.t_ns - e.t_sample_ns == 3_000_000 for e in ev1)
    first = [m for m in q12 if not m.resent]
    again = [m for m in q12 if m.resent]
    assert [m.t_ns for m in first][:len(ev1)] == [e.t_sample_ns for e in ev1]
    assert len(again) >= 2 * len(ev1)
    assert res.tallies["agents"][0]["messages"]["resent"] == sum(1 for m in msgs if m.resent and m.sender == 1)


def test_nothing_crosses_a_link_during_its_outage(triangle, tmp_path) -> None:
    sc, ds = triangle
    out = (0.01, 0.025)
    net = {"delay": {"dist": "exponential", "mean": 2e-4}, "reply_timeout": 1e-3,
           "outages": [{"agent": 3, "from": out[0], "to": out[1]}]}
    for rule in ("st", "et"):
        res = _run(sc.with_network(net), ds, rule, tmp_path / f"o_{rule}.mcap")
        _, msgs = _records(res.path)
        a, b = round(out[0] * NS), round(out[1] * NS)
        touching = [m for m in msgs if 3 in (m.sender, m.receiver)]
        crossing = [m for m in touching if m.fate == FATE_DELIVERED and m.t_ns < b and m.arrival_ns >= a]
        assert crossing == []
        lost = [m for m in touching if m.fate == FATE_OUTAGE]
        assert lost and all(m.t_ns < b for m in lost)
        assert not any(m.fate == FATE_OUTAGE for m in msgs if 3 not in (m.sender, m.receiver))


def test_et_uses_the_newest_publication_arrived_by_its_check(triangle, tmp_path) -> None:
    sc, ds = triangle
    d = 0.25e-3   # 2.5 monitoring periods: check t uses the publication of t - 0.3 ms
    res = _run(sc.with_network({"delay": d}), ds, "et", tmp_path / "e.mcap")
    evs, msgs = _records(res.path)
    h = round(sc.monitor_period * NS)
    assert all(m.arrival_ns == m.t_ns + round(d * NS) for m in msgs)
    for e in evs:
        assert e.t_sample_ns == e.t_ns
        want = -1 if e.t_ns < round(d * NS) else (e.t_ns - round(d * NS)) // h * h
        assert all((e.t_ns - age if age >= 0 else -1) == want for _, age in e.ages_ns)


# ---------------------------------------------------------------------------- identities
@pytest.mark.parametrize("rule", ["st", "et"])
def test_zero_network_gives_the_log_of_no_network(paper, tmp_path, rule: str) -> None:
    sc, ds = paper
    sc = sc.with_overrides(horizon=0.05)
    a = _run(sc, ds, rule, tmp_path / "none.mcap")
    b = _run(sc.with_network({"delay": 0.0, "loss": 0.0}), ds, rule, tmp_path / "zero.mcap")
    assert _content(a.path) == _content(b.path)
    assert a.tallies == b.tallies


def test_a_tiny_delay_changes_almost_nothing_for_st(paper, tmp_path) -> None:
    """The network loop, at 1 ns, against the loop without a network: the same triggers; the
    messages differ by the second round of the same-instant rule at t = 0 only."""
    sc, ds = paper
    sc = sc.with_overrides(horizon=0.1)
    a = _run(sc, ds, "st", tmp_path / "none.mcap")
    b = _run(sc.with_network({"delay": 1e-9}), ds, "st", tmp_path / "ns.mcap")
    assert b.total_triggers == a.total_triggers
    second_round = 2 * sum(len(sc.graph.neighbours(i)) for i in range(1, sc.n_agents + 1))
    assert a.total_messages - b.total_messages == second_round
    assert b.settling["D_final"] == pytest.approx(a.settling["D_final"], rel=1e-4)


@pytest.mark.parametrize("rule", ["st", "et"])
def test_zenoh_and_in_process_agree_under_a_rough_network(paper, tmp_path, rule: str) -> None:
    sc, ds = paper
    net = {"delay": {"dist": "lognormal", "median": 1e-4, "sigma": 0.5, "base": 1e-5},
           "loss": {"model": "gilbert", "p_good_bad": 0.05, "p_bad_good": 0.3, "loss_good": 0.0,
                    "loss_bad": 0.7},
           "outages": [{"agent": 3, "from": 0.01, "to": 0.03}], "reply_timeout": 1e-3, "retries": 1}
    sc = sc.with_overrides(horizon=0.05).with_network(net)
    a = _run(sc, ds, rule, tmp_path / "in.mcap")
    b = _run(sc, ds, rule, tmp_path / "z.mcap", transport="zenoh")
    ca, cb = _content(a.path), _content(b.path)
    assert len(ca) > 1000 and ca == cb
    fates = {m.fate for m in _records(a.path)[1]}
    assert fates == {FATE_DELIVERED, FATE_LOST, FATE_OUTAGE}


def test_a_diverging_run_stops_cleanly_and_says_so(triangle, tmp_path) -> None:
    sc, ds = triangle
    sc = sc.with_overrides(horizon=1.0).with_network({"delay": 0.03})
    res = _run(sc, ds, "st", tmp_path / "div.mcap")
    assert res.diverged is not None and res.diverged["t"] < 1.0
    assert res.diverged["D"] > 1e4 * res.settling["D0"]
    log = Log(res.path)
    info = log.metadata()["run_info"]
    assert info["completed"] is False and info["diverged"]["t"] == res.diverged["t"]


def test_network_figure_and_replay_check_under_a_network(triangle, tmp_path, capsys) -> None:
    import struct

    from orchestrator import load_run
    from orchestrator.cli import main
    from orchestrator.plot import PIXELS

    sc, ds = triangle
    net = {"delay": {"dist": "exponential", "mean": 3e-4}, "loss": 0.2, "reply_timeout": 1e-3}
    res = _run(sc.with_network(net), ds, "st", tmp_path / "n.mcap")
    r = load_run(res.path)
    evs, msgs = _records(res.path)
    assert len(r.ages) == sum(len(e.ages_ns) for e in evs)
    assert (r.messages["fate"] != "delivered").sum() == res.tallies["totals"]["lost"] > 0
    assert main(["plot", str(res.path), "-o", str(tmp_path / "fig"), "--only", "network"]) == 0
    head = (tmp_path / "fig" / "network.png").read_bytes()[16:24]
    assert struct.unpack(">II", head) == PIXELS["network"]
    capsys.readouterr()
    assert main(["replay", "--check", str(res.path)]) == 0
    assert "reproduces all" in capsys.readouterr().out


def test_count_and_compare_report_the_network(triangle, tmp_path, capsys) -> None:
    import json

    from orchestrator.cli import main

    sc, ds = triangle
    a = _run(sc, ds, "st", tmp_path / "ideal.mcap")
    b = _run(sc.with_network({"delay": 5e-4, "loss": 0.1, "reply_timeout": 2e-3, "retries": 1}),
             ds, "st", tmp_path / "net.mcap")
    _, msgs = _records(b.path)
    capsys.readouterr()
    assert main(["count", "--json", str(b.path)]) == 0
    c = json.loads(capsys.readouterr().out)
    assert c["totals"]["lost"] == sum(not m.delivered for m in msgs) > 0
    assert c["totals"]["delivered"] == sum(m.delivered for m in msgs)
    assert c["totals"]["resent"] == sum(m.resent for m in msgs) > 0
    for row in c["agents"]:
        mine = [m for m in msgs if m.sender == row["id"]]
        assert row["messages"]["lost"] == sum(not m.delivered for m in mine)
        assert row["age_of_information"]["max_s"] >= row["age_of_information"]["mean_s"] >= 5e-4
    assert main(["count", str(b.path)]) == 0
    text = capsys.readouterr().out
    assert "lost (of those sent)" in text and "age of information at use, mean (ms)" in text
    assert main(["count", "--json", str(a.path)]) == 0
    assert "lost" not in json.loads(capsys.readouterr().out)["totals"]   # no network: as before
    assert main(["compare", "--json", str(a.path), str(b.path)]) == 0
    cmp = json.loads(capsys.readouterr().out)
    assert cmp["totals"]["lost"] == [None, c["totals"]["lost"]]


@pytest.mark.parametrize("rule", ["et", "st"])
def test_an_ideal_network_through_the_network_protocol_differs_exactly_in_its_annotations(
        paper, tmp_path, rule: str) -> None:
    """A zero network sent through the network protocol (not recognised as ideal): every record
    is the ideal protocol's but for what the network protocol adds (a message's fate and
    arrival, an event's instant of asking and ages of information, all zero here) and, for st,
    the second query round of the same-instant rule at t = 0, which the network protocol does
    not make (its answers report the state held before any application at that instant), with
    the T1 (56) and phi1 it gives at t = 0; every event is at the same instant with the same
    values otherwise."""
    import dataclasses
    from collections import Counter

    from agent.records import MessageRecord
    from orchestrator.log import Log
    from orchestrator.simulation import RunOptions, make_swarm, run as run_

    sc, ds = paper
    sc = sc.with_overrides(horizon=0.02)
    ideal = run_(sc, ds, rule, make_swarm("inprocess", sc.n_agents), RunOptions(path=tmp_path / "a.mcap", progress=False))
    net = run_(sc.with_network({"delay": 0.0}), ds, rule, make_swarm("inprocess", sc.n_agents),
               RunOptions(path=tmp_path / "b.mcap", progress=False, through_network=True))
    a, b = list(Log(ideal.path).typed_records()), list(Log(net.path).typed_records())
    plain = []
    for r in b:
        if type(r) is MessageRecord:
            assert (r.fate, r.arrival_ns, r.resent) == (FATE_DELIVERED, r.t_ns, False)
            r = dataclasses.replace(r, fate="", arrival_ns=-1)
        elif type(r) is EventRecord:
            assert r.t_sample_ns == r.t_ns and all(age == 0 for _, age in r.ages_ns)
            assert [j for j, _ in r.ages_ns] == [j for j, _ in sc.graph.neighbours(r.agent)]
            r = dataclasses.replace(r, t_sample_ns=-1, ages_ns=())
        plain.append(r)
    if rule == "st":   # the second round at t = 0: a query and a reply on every link, each way
        def at0(records):
            return Counter(repr(r) for r in records if type(r) is MessageRecord and r.t_ns == 0)
        once, twice = at0(plain), at0(a)
        assert sum(once.values()) == 2 * 2 * 9          # 9 edges of the paper's graph, each way
        assert sum(twice.values()) == 2 * sum(once.values())
        assert all(twice[k] >= c for k, c in once.items())   # the first round is the same
        a = [r for r in a if not (type(r) is MessageRecord and r.t_ns == 0)]
        plain = [r for r in plain if not (type(r) is MessageRecord and r.t_ns == 0)]
        assert ideal.total_messages - net.total_messages == 36

        # and at t = 0, phi1 and T1 (56), which read the p_j of the neighbours: sampled at t = 0
        # already (ideal), or as held before (network); T2 (59) decides the next instant there
        def at0_details(records):
            out = []
            for r in records:
                if type(r) is EventRecord and r.t_ns == 0:
                    assert r.details["T2"] < r.details["T1"]
                    r = dataclasses.replace(r, details={"T2": r.details["T2"]})
                out.append(r)
            return out
        changed = [(x.details["T1"], y.details["T1"]) for x, y in zip(
            sorted((r for r in a if type(r) is EventRecord and r.t_ns == 0), key=lambda r: r.agent),
            sorted((r for r in plain if type(r) is EventRecord and r.t_ns == 0), key=lambda r: r.agent))]
        assert len(changed) == 8 and all(x != y for x, y in changed)
        a, plain = at0_details(a), at0_details(plain)
    assert sorted(map(repr, plain)) == sorted(map(repr, a))
    assert ideal.total_triggers == net.total_triggers
