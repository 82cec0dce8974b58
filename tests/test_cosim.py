"""The paper scenario as a swarm: Zenoh agent processes vs in-process, both strategies.

One run per (strategy, transport) over the paper's whole horizon, shared by the tests below.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from orchestrator import logread, simulation
from orchestrator.cli import main as cli_main
from orchestrator.design import design
from orchestrator.scenario import load_scenario

HORIZON = 1.5


@pytest.fixture(scope="module")
def paper():
    sc = load_scenario("paper", horizon=HORIZON)
    return sc, design(sc)


@pytest.fixture(scope="module")
def runs(paper, tmp_path_factory) -> dict[tuple[str, str], simulation.RunResult]:
    sc, dz = paper
    out = tmp_path_factory.mktemp("cosim")
    res = {}
    for rule in ("st", "et"):
        for transport in ("inprocess", "zenoh"):
            res[rule, transport] = simulation.run(sc, dz, rule, transport=transport,
                                                  path=out / f"{rule}_{transport}.mcap", progress=False)
    return res


def raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]


def events(path: Path) -> list[tuple[int, int, str]]:
    return sorted((r["t_ns"], r["agent"], r["condition"])
                  for topic, _, r in logread.iter_records(path) if topic.endswith("/event"))


@pytest.mark.parametrize("rule", ["st", "et"])
def test_zenoh_and_inprocess_give_identical_events_and_counts(runs, rule: str) -> None:
    a, b = runs[rule, "inprocess"], runs[rule, "zenoh"]
    ev_a, ev_b = events(a.path), events(b.path)
    assert len(ev_a) > 100
    assert ev_a == ev_b                      # same times to the nanosecond, agents, conditions
    assert a.agents == b.agents              # same triggers and messages per agent, same bytes
    # and the whole recorded content: every message, event and state sample, byte for byte
    assert raw_messages(a.path) == raw_messages(b.path)


def test_same_seed_gives_the_same_log_content(paper, runs, tmp_path) -> None:
    sc, dz = paper
    again = simulation.run(sc, dz, "st", transport="inprocess", path=tmp_path / "again.mcap", progress=False)
    assert raw_messages(again.path) == raw_messages(runs["st", "inprocess"].path)


@pytest.mark.parametrize("rule", ["st", "et"])
def test_formation_converges(runs, rule: str) -> None:
    s = runs[rule, "zenoh"].settling
    # the observer transient makes D peak far above D(0); at the end D is far below its peak
    assert s["D_peak"] > 10 * s["D0"]
    assert s["D_final"] < 1e-3 * s["D_peak"]
    assert s["settling_5pct_peak"] is not None and s["settling_5pct_peak"] < HORIZON


def test_st_messages_only_at_the_querying_agents_trigger_instants(runs) -> None:
    path = runs["st", "zenoh"].path
    instants: dict[int, set[int]] = {}
    msgs = []
    for topic, _, r in logread.iter_records(path):
        if topic.endswith("/event"):
            instants.setdefault(r["agent"], set()).add(r["t_ns"])
        elif topic.endswith("/message"):
            msgs.append(r)
    assert msgs
    for r in msgs:
        asker = r["sender"] if r["kind"] == "query" else r["receiver"]
        assert r["kind"] in ("query", "reply")
        assert r["t_ns"] in instants[asker], r
    # one query and one reply per neighbour at each of its samples (plus the same-instant second
    # round at t = 0, where all agents sample together)
    queries = sum(1 for r in msgs if r["kind"] == "query")
    assert queries == sum(1 for r in msgs if r["kind"] == "reply")


def test_et_publishes_to_every_neighbour_at_every_check(paper, runs) -> None:
    sc, _ = paper
    checks = int(round(HORIZON / sc.monitor_period))
    res = runs["et", "zenoh"]
    for a in res.agents:
        assert a["messages"]["sent"] == checks * len(sc.graph.neighbours(a["id"]))
    st = runs["st", "zenoh"]
    assert st.total_messages < res.total_messages


def test_count_agrees_with_the_run(runs, capsys) -> None:
    import json

    for (rule, transport), res in runs.items():
        assert logread.tallies(res.path)["agents"] == list(res.agents)
        assert cli_main(["count", str(res.path), "--json"]) == 0
        printed = json.loads(capsys.readouterr().out)
        assert printed["totals"] == {"triggers": res.total_triggers, "messages": res.total_messages,
                                     "bytes": printed["totals"]["bytes"]}
        assert [a["triggers"]["by_condition"] for a in printed["agents"]] == \
            [a["triggers"]["by_condition"] for a in res.agents]


def test_log_has_summary_statistics_and_metadata(runs) -> None:
    path = runs["st", "zenoh"].path
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    res = runs["st", "zenoh"]
    for a in res.agents:
        assert by_topic[f"/agent_{a['id']}/message"] == a["messages"]["sent"]
        assert by_topic[f"/agent_{a['id']}/event"] == a["triggers"]["total"] + 1   # + the t = 0 sample
    meta = logread.metadata(path)
    assert {"scenario", "design", "run", "tallies", "run_info"} <= set(meta)
    assert meta["scenario"]["name"] == "paper"
    assert np.allclose(meta["design"]["K"], [[2.1879, 0, -0.0947], [0, 2.1818, 0], [-0.0947, 0, 2.1797]], atol=3e-4)
