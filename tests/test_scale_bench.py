"""``bench --against-n`` (orchestrator.bench.scale.against_n) and its family: every agent of
degree 6 at every N, the figures of a run consistent with its counts, and the raised bound on
the work within one instant that lets ``predict`` start on a graph of more than 32 edges."""

from __future__ import annotations

import pytest

from orchestrator.bench import scale
from orchestrator.cli import main


@pytest.mark.parametrize("n", [8, 20])
def test_family_is_6_regular_with_auto_gains(n):
    from orchestrator.gains import auto_beta, auto_gamma

    sc = scale.regular_scenario(n, 2e-3)
    assert sc.n_agents == n and sc.horizon == 2e-3 and sc.name == f"regular{n}"
    assert sc.graph.degrees() == (6.0,) * n and len(sc.graph.edges) == 3 * n
    assert sc.beta == auto_beta(sc.graph.lambda_2) and sc.gamma == auto_gamma(sc.graph.lambda_N)


def test_predict_on_a_graph_of_many_edges_is_not_stopped_by_the_micro_step_bound(tmp_path):
    """At t = 0 of predict every agent pushes to every neighbour: 2 |E| push arrivals at one
    instant, each a step back to an earlier phase. They are one micro-step, not 2 |E|: a 6-regular
    graph of 12 agents (36 edges, 72 arrivals, more than MAX_MICROSTEPS) runs, and its first
    instant takes a handful of micro-steps."""
    from orchestrator import simulation
    from orchestrator.design import design
    from orchestrator.sim import environment

    sc = scale.regular_scenario(12, 2e-4)
    assert 2 * len(sc.graph.edges) > environment.MAX_MICROSTEPS
    res = simulation.run(sc, design(sc), "predict", simulation.make_swarm("inprocess", 12),
                         simulation.RunOptions(path=tmp_path / "predict12.mcap", progress=False))
    # every agent pushed to each of its 6 neighbours at t = 0 at least
    assert res.diverged is None and res.zeno is None and res.total_messages >= 2 * len(sc.graph.edges)


def test_against_n_rows(monkeypatch, capsys):
    res = scale.against_n([12], ["st", "predict"], horizon=2e-3)
    assert [(r["n"], r["rule"]) for r in res["rows"]] == [(12, "st"), (12, "predict")]
    for r in res["rows"]:
        assert r["edges"] == 36 and r["events"] == r["triggers"] + 12 and r["events"] > 12
        loop = r["loop_s"]["median"]
        assert r["wall_per_virtual_s"]["median"] == pytest.approx(loop / 2e-3)
        assert r["events_per_s"]["median"] == pytest.approx(r["events"] / loop)
        assert r["peak_rss_mb"] > 0 and r["estimate_mb"] == pytest.approx(100 + 64 * 144 / 1e6 + 18)
    text = scale.format_against_n(res)
    assert "regular" in text and text.count("\n") == 4   # title, header, rule, two rows
    assert main(["bench", "--against-n", "8", "--horizon", "0.002"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("against N, in-process") and "\n8 " in out


def test_scaling_study_scenarios_and_table(tmp_path):
    import importlib.util
    from pathlib import Path

    from orchestrator.scenario import load_scenario

    spec = importlib.util.spec_from_file_location(
        "scaling", Path(__file__).resolve().parent.parent / "benchmarks" / "scaling.py")
    scaling = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scaling)
    reg = load_scenario(str(scaling.family_scenario_path("regular", 16, tmp_path)))
    ws = load_scenario(str(scaling.family_scenario_path("ws", 16, tmp_path)))
    assert reg.name == "regular16" and reg.graph.degrees() == (6.0,) * 16
    assert ws.name == "ws16" and len(ws.graph.edges) == 16 * 3   # rewiring keeps |E| = N k / 2
    assert reg.formation.h == load_scenario("regular256").formation.h
    row = {"family": "regular", "n": 16, "horizon_s": 0.01, "rule": "st", "seeds": 3,
           "messages_per_agent_s": 500.0, "events_per_agent_s": 40.0, "settling_5pct_D0_s": None,
           "D_final": 1.5, "wall_per_virtual_s": 2000.0, "events_per_wall_s": 80.0, "wall_s": 20.0,
           "settled": 0, "diverged": 0, "message_saving_vs_et": 0.25}
    table = scaling.markdown([row])
    assert table.splitlines()[2] == ("| regular | 16 | 0.01 s | st | 500 | 25.0 % | 40 | - | 1.5 "
                                     "| 2,000 | 80 |")
