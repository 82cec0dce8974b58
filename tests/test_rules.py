"""Triggering rules through the interface: et and st unchanged, a toy rule from this file over both
transports (it reaches the agent processes through $FORMATION_COSIM_RULES), and the exact first
crossing of st-local's local watch.

This file is also the rule plugin the agent processes import (by path), so its module-level
imports stay light: the orchestrator is imported inside the tests.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agent import triggering as trg
from agent.errors import AgentError
from agent.rules import (PLUGINS_ENV, RULES, CheckContext, Decision, EventContext, Rule, Verdict,
                         get_rule, load_plugins, register)


# ------------------------------------------------------------------ toy rules (the plugin part)
@register
class PeriodicSelfTriggered(Rule):
    """Toy: sample p_i every 1 ms, whatever happens (one neighbour query per event, as in ST)."""

    name = "test-periodic-1ms"
    mode = "scheduled"
    conditions = ("periodic",)

    def next_instant(self, ctx: EventContext) -> Decision:
        return Decision(1e-3, "periodic")


@register
class OnlyThirteen(Rule):
    """Toy: the event-triggered rule with (13) alone."""

    name = "test-et13"
    mode = "monitored"
    conditions = ("13",)

    def check(self, ctx: CheckContext) -> Verdict:
        n_e = trg.norm(ctx.p_held - ctx.p_now)
        fired = n_e > 0 and n_e >= self.cfg.mu_e * trg.norm(ctx.p_now)
        return Verdict("13" if fired else None, n_e)


# ------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def paper_short():
    from orchestrator.design import design
    from orchestrator.scenario import load_scenario

    def make(horizon: float, seed: int = 0):
        sc = load_scenario("paper", seed=seed, horizon=horizon)
        return sc, design(sc)

    return make


def _run(paper_short, rule: str, horizon: float, path: Path, transport: str = "inprocess"):
    from orchestrator import simulation

    sc, dz = paper_short(horizon)
    return simulation.run(sc, dz, rule, transport=transport, path=path, progress=False)


def _events(path: Path) -> list[dict]:
    from orchestrator.logread import iter_records

    return sorted((r for topic, _, r in iter_records(path) if topic.endswith("/event")),
                  key=lambda r: (r["t_ns"], r["agent"]))


# ------------------------------------------------------------------ et and st unchanged
#: Seed 0, horizon 0.01 s, in-process: the counts of et and st before the rule interface grew
#: (recorded with the code of commit 29e2e5a; the 0.1 s figures were st 8906 messages / 2024
#: triggers, et 18000 / 169).
BASELINE = {
    "st": (4798, 1113, [{"55": 0, "58": 62}, {"55": 0, "58": 92}, {"55": 0, "58": 635},
                        {"55": 0, "58": 75}, {"55": 0, "58": 78}, {"55": 0, "58": 45},
                        {"55": 0, "58": 84}, {"55": 4, "58": 38}]),
    "et": (1800, 57, [{"13": 6, "14": 0}, {"13": 8, "14": 0}, {"13": 9, "14": 1}, {"13": 7, "14": 0},
                      {"13": 7, "14": 0}, {"13": 5, "14": 0}, {"13": 7, "14": 0}, {"13": 7, "14": 0}]),
}


@pytest.mark.parametrize("rule", ["st", "et"])
def test_paper_rules_keep_their_events(paper_short, tmp_path, rule: str) -> None:
    res = _run(paper_short, rule, 0.01, tmp_path / f"{rule}.mcap")
    messages, triggers, by_cond = BASELINE[rule]
    assert (res.total_messages, res.total_triggers) == (messages, triggers)
    assert [a["triggers"]["by_condition"] for a in res.agents] == by_cond


def test_st_events_are_the_triggering_functions_schedule(paper_short, tmp_path) -> None:
    """Every st event: next instant = t + floor(min(T1, T2)) ns, and the next event is attributed
    to (55) iff T1 <= T2, as `agent.triggering.st_schedule` says."""
    res = _run(paper_short, "st", 0.003, tmp_path / "st.mcap")
    evs = _events(res.path)
    assert len(evs) > 50
    by_agent: dict[int, list[dict]] = {}
    for e in evs:
        by_agent.setdefault(e["agent"], []).append(e)
    for seq in by_agent.values():
        for a, b in zip(seq, seq[1:]):
            s = trg.st_schedule(a["T1"], a["T2"] if a["T2"] >= 0 else math.inf)
            assert b["t_ns"] == a["t_ns"] + trg.seconds_to_step_ns(s.dt, 10**12)
            assert b["condition"] == s.condition


def test_st_local_events_follow_its_rule(paper_short, tmp_path) -> None:
    res = _run(paper_short, "st-local", 0.005, tmp_path / "stl.mcap")
    assert res.conditions == ("55", "14L")
    evs = _events(res.path)
    assert len(evs) > 50
    last: dict[int, dict] = {}
    for e in evs:
        a = last.get(e["agent"])
        if a is not None:
            TL = a["details"]["T_local"]
            TL = math.inf if TL < 0 else TL
            assert e["t_ns"] == a["t_ns"] + trg.seconds_to_step_ns(min(a["T1"], TL), 10**12)
            assert e["condition"] == ("55" if a["T1"] <= TL else "14L")
        last[e["agent"]] = e


# ------------------------------------------------------------------ a rule from this file
def test_toy_rules_are_registered_and_listed() -> None:
    assert get_rule("test-periodic-1ms") is PeriodicSelfTriggered
    assert {"et", "st", "st-local", "test-et13"} <= set(RULES)


def test_toy_monitored_rule_runs_in_process(paper_short, tmp_path) -> None:
    res = _run(paper_short, "test-et13", 0.005, tmp_path / "et13.mcap")
    assert res.conditions == ("13",)
    assert res.total_triggers > 0
    assert all(set(a["triggers"]["by_condition"]) == {"13"} for a in res.agents)


def test_toy_scheduled_rule_over_both_transports(paper_short, tmp_path, monkeypatch) -> None:
    """The agent processes do not import this file by themselves: $FORMATION_COSIM_RULES names
    it, they inherit the variable and import it when they look the rule up."""
    monkeypatch.setenv(PLUGINS_ENV, str(Path(__file__).resolve()))
    horizon = 0.02
    a = _run(paper_short, "test-periodic-1ms", horizon, tmp_path / "inproc.mcap")
    b = _run(paper_short, "test-periodic-1ms", horizon, tmp_path / "zenoh.mcap", transport="zenoh")
    # events at 0 (the initial sample), 1 ms, ..., 19 ms: 19 periodic triggers per agent
    assert [ag["triggers"]["by_condition"] for ag in a.agents] == [{"periodic": 19}] * 8
    assert a.agents == b.agents
    assert [(e["t_ns"], e["agent"], e["condition"]) for e in _events(a.path)] == \
           [(e["t_ns"], e["agent"], e["condition"]) for e in _events(b.path)]
    # every agent samples at every ms together with its neighbours: sample + schedule queries
    deg = sum(len(n) for n in (paper_short(horizon)[0].graph.neighbours(i) for i in range(1, 9)))
    assert a.total_messages == 20 * 2 * 2 * deg


def test_plugins_by_module_name_and_bad_plugins(tmp_path, monkeypatch) -> None:
    mod = tmp_path / "my_rules_mod.py"
    mod.write_text("from agent.rules import Decision, Rule, register\n"
                   "@register\nclass Every2ms(Rule):\n    name = 'test-every-2ms'\n"
                   "    mode = 'scheduled'\n    conditions = ('p2',)\n"
                   "    def next_instant(self, ctx):\n        return Decision(2e-3, 'p2')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv(PLUGINS_ENV, "my_rules_mod")
    assert get_rule("test-every-2ms").conditions == ("p2",)
    with pytest.raises(AgentError, match="no_such_rules_module"):
        load_plugins("no_such_rules_module")
    monkeypatch.setenv(PLUGINS_ENV, "")
    with pytest.raises(AgentError, match=f"unknown triggering rule 'nope'.*{PLUGINS_ENV}"):
        get_rule("nope")


def test_register_refuses_a_bad_mode() -> None:
    class Bad(Rule):
        name = "test-bad"
        mode = "sometimes"
        conditions = ("x",)

    with pytest.raises(AgentError, match="mode = 'sometimes'"):
        register(Bad)


# ------------------------------------------------------------------ st-local: the first crossing
PAPER_A = np.array([[1.0, 0, 0], [0, 2, 0], [-2, 0, 1]])
PAPER_C = np.array([[0.0, 1, 1]])
PAPER_G = np.array([[605.0], [1584], [-1551]])


@pytest.fixture(scope="module")
def crossing():
    from agent.rules_local import LocalCrossing

    return LocalCrossing(PAPER_A, PAPER_C, PAPER_G)


def _dense_g(E0: np.ndarray, eps_k: np.ndarray, upto: float, points: int) -> tuple[np.ndarray, np.ndarray]:
    """||C e^{(A-GC)s} E0 - eps_k|| on a uniform grid of [0, upto] (exact exponentials)."""
    from scipy.linalg import expm

    F = PAPER_A - PAPER_G @ PAPER_C
    s = np.linspace(0.0, upto, points)
    step = expm(F * (s[1] - s[0]))
    Es = np.empty((points, 3))
    E = np.array(E0, dtype=float)
    for k in range(points):
        Es[k] = E
        E = step @ E
    return s, np.linalg.norm(Es @ PAPER_C.T - eps_k, axis=1)


def _g_exact(E0, eps_k, s: float) -> float:
    from scipy.linalg import expm

    F = PAPER_A - PAPER_G @ PAPER_C
    return float(np.linalg.norm(PAPER_C @ expm(F * s) @ E0 - eps_k))


def test_peak_bound_covers_the_transient(crossing) -> None:
    s, _ = _dense_g(np.zeros(3), np.zeros(1), 0.3, 3)
    from scipy.linalg import expm

    F = PAPER_A - PAPER_G @ PAPER_C
    peak = max(np.linalg.norm(expm(F * t), 2) for t in np.linspace(0, 0.3, 3001))
    assert 74 < peak <= crossing.peak < 1.5 * peak


@pytest.mark.parametrize("seed", range(6))
def test_local_crossing_is_exact_and_first(crossing, seed: int) -> None:
    rng = np.random.default_rng(seed)
    E0 = rng.uniform(-10, 10, 3)
    eps_k = PAPER_C @ E0
    _, g = _dense_g(E0, eps_k, 0.2, 2001)
    thr = float(g.max() * rng.uniform(0.05, 0.95))     # it crosses within 0.2 s
    s_star = crossing.first(E0, eps_k, thr, 0.2)
    assert s_star is not None
    assert abs(_g_exact(E0, eps_k, s_star) - thr) <= 1e-9 * thr
    _, g = _dense_g(E0, eps_k, s_star, 20001)
    assert np.all(g[:-1] < thr)               # no earlier crossing on a dense check


def test_local_crossing_finds_a_low_first_peak(crossing) -> None:
    """The watched error of this E0 rises to a small local maximum (1.7e-3 at 5.95 ms), falls back
    and later grows to 0.059: with the threshold just below the first peak, the crossing is at that
    peak, not on the later rise (which a bracketing on a coarse grid would report)."""
    E0 = np.array([-6.337280448871927, -4.165699744868698, 4.413130786682354])
    eps_k = PAPER_C @ E0
    s, g = _dense_g(E0, eps_k, 0.05, 50001)
    inner = np.nonzero((g[1:-1] > g[:-2]) & (g[1:-1] > g[2:]))[0] + 1
    k = int(inner[0])
    assert 0.005 < s[k] < 0.007 and g[k] < 0.05 * g.max()
    later = k + int(np.nonzero(g[k:] < 0.5 * g[k])[0][0])       # the dip after the first peak
    for rel in (1e-3, 1e-6, 1e-9):
        thr = float(g[k]) * (1 - rel)
        s_star = crossing.first(E0, eps_k, thr, 0.05)
        assert s_star is not None and s_star <= s[k] + (s[1] - s[0]) < s[later]
        assert abs(_g_exact(E0, eps_k, s_star) - thr) <= 1e-9 * thr
        assert np.all(g[s < s_star] < thr)
    # and just above the first peak, the crossing is the later rise
    s_late = crossing.first(E0, eps_k, float(g[k]) * 1.01, 0.05)
    assert s_late is not None and s_late > s[later]


def test_local_crossing_none_and_edge_cases(crossing) -> None:
    E0 = np.array([0.3, -0.2, 0.1])
    eps_k = PAPER_C @ E0
    # the watched error stays below 1e3 forever: bounded by ||eps_k|| + ||C|| peak ||E0||
    assert crossing.first(E0, eps_k, 1e3, math.inf) is None
    assert crossing.first(E0, eps_k, 1e3, 0.5) is None
    assert crossing.first(np.zeros(3), np.zeros(1), 0.1, 0.5) is None      # E = 0 stays 0
    assert crossing.first(E0, eps_k, 0.0, 0.5) == 0.0                         # p_i = 0
    s = crossing.first(E0, eps_k, 0.05, 0.5)
    assert s is not None and crossing.first(E0, eps_k, 0.05, s * 0.999) is None
