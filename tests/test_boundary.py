"""The boundary search: the bisection on scripted outcomes (bracket, tolerance, out-of-range
cases, a non-monotone outcome), the derived network parameters, one real search, the CLI."""

from __future__ import annotations

import math

import pytest

from orchestrator.errors import ScenarioError
from orchestrator.sweep import boundary as bd
from orchestrator.sweep.boundary import DIVERGED, SETTLES, UNSETTLED, Probe
from orchestrator.sweep.boundary_report import table_lines


def scripted(settles_at) -> object:
    """A probe that settles where ``settles_at(value)`` holds, else diverges."""
    return lambda v: Probe(v, SETTLES if settles_at(v) else DIVERGED)


def test_monotone_delay_boundary_is_bracketed_to_5_percent() -> None:
    true = 0.0123
    b = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1, probe=scripted(lambda v: v < true))
    assert b.status == bd.FOUND and not b.non_monotone
    lo, hi = b.bracket
    assert lo < true <= hi
    assert b.settled_at == lo and b.failed_at == hi          # the delay breaks going up
    assert hi - lo <= 0.05 * (hi + lo)                       # half-width <= 5 % of the midpoint
    assert abs(b.value - true) <= 0.05 * b.value
    # the scan: the ends and two values geometrically between them, probed first
    assert [p.value for p in b.probes[:4]] == pytest.approx([1e-4, 1e-3, 1e-2, 0.1])
    # then geometric bisection of (0.01, 0.1): sqrt(0.01 * 0.1) = 0.0316 fails, and so on
    assert b.probes[4].value == pytest.approx(math.sqrt(1e-3))
    # the bracket is as narrow as needed, not narrower: the last halving was needed
    assert b.runs == 9
    outcomes = {p.value: p.settled for p in b.probes}
    assert all(outcomes[v] == (v < true) for v in outcomes)
    assert b.failure == DIVERGED


def test_rel_tol_sets_the_number_of_bisections() -> None:
    kw = dict(probe=scripted(lambda v: v < 0.0123))
    coarse = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1, rel_tol=0.2, **kw)
    fine = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1, rel_tol=0.01, **kw)
    for b, tol in ((coarse, 0.2), (fine, 0.01)):
        lo, hi = b.bracket
        assert hi - lo <= tol * (hi + lo) and lo < 0.0123 <= hi
    assert coarse.runs < 9 < fine.runs


def test_settles_at_hi_and_fails_at_lo_are_out_of_range() -> None:
    above = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1, probe=scripted(lambda v: True))
    assert (above.status, above.value, above.bracket, above.runs) == (bd.ABOVE, None, None, 4)
    below = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1, probe=scripted(lambda v: False))
    assert (below.status, below.value, below.runs, below.non_monotone) == (bd.BELOW, None, 4, False)
    lines = table_lines([above, below])
    assert "> 100 ms" in lines[2] and "< 0.1 ms" in lines[3]


def test_non_monotone_outcome_reports_the_first_crossing_and_flags_it() -> None:
    # fails in (0.5 ms, 2 ms) and above 50 ms, settles between: the scan sees 1 ms fail, 10 ms settle
    b = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1,
                         probe=scripted(lambda v: not (5e-4 < v < 2e-3 or v > 0.05)))
    assert b.status == bd.FOUND and b.non_monotone
    lo, hi = b.bracket
    assert lo <= 5e-4 < hi and hi - lo <= 0.05 * (hi + lo)
    assert "(non-monotone)" in table_lines([b])[2]
    # failing at lo but settling farther: out of range, flagged too
    b2 = bd.find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1, probe=scripted(lambda v: v > 5e-4))
    assert (b2.status, b2.non_monotone) == (bd.BELOW, True)


def test_bandwidth_breaks_going_down_and_loss_from_zero_is_bisected_evenly_first() -> None:
    b = bd.find_boundary(None, "st", 0, "network.bandwidth", 1e3, 1e6,
                         probe=scripted(lambda v: v > 5000))
    assert b.status == bd.FOUND and b.failed_at < b.settled_at
    lo, hi = b.bracket
    assert lo <= 5000 < hi and hi - lo <= 0.05 * (hi + lo)
    assert [p.value for p in b.probes[:4]] == pytest.approx([1e6, 1e5, 1e4, 1e3])
    ls = bd.find_boundary(None, "st", 0, "network.loss", 0.0, 0.9, probe=scripted(lambda v: v < 0.07))
    assert [p.value for p in ls.probes[:4]] == pytest.approx([0.0, 0.3, 0.6, 0.9])
    assert ls.probes[4].value == pytest.approx(0.15)          # arithmetic: one end is 0
    assert ls.bracket[0] < 0.07 <= ls.bracket[1]


def test_a_boundary_at_zero_stops_at_max_probes() -> None:
    b = bd.find_boundary(None, "st", 0, "network.loss", 0.0, 0.9, max_probes=12,
                         probe=scripted(lambda v: v == 0))
    assert b.status == bd.FOUND and b.runs == 12 and b.settled_at == 0.0
    assert b.failed_at == pytest.approx(0.3 / 2 ** 8)


def test_several_searches_each_get_their_own_boundary_and_every_probe_is_reported() -> None:
    true = {("st", 0): 0.004, ("st", 1): 0.006, ("et", 0): 0.03, ("et", 1): 1.0}
    seen = []

    def on_probe(done, rule, seed, fixed, p):
        seen.append((rule, seed, fixed, p.value, done is not None))

    bs = bd.find_boundaries(bd._NoScenario(), ["st", "et"], [0, 1], "network.delay",
                            params={"network.loss": [0.0, 0.05]}, on_probe=on_probe,
                            probe=lambda r, s, f, v: Probe(v, SETTLES if v < true[r, s] else UNSETTLED))
    assert [(b.params["network.loss"], b.seed, b.rule) for b in bs] == [
        (0.0, 0, "st"), (0.0, 0, "et"), (0.0, 1, "st"), (0.0, 1, "et"),
        (0.05, 0, "st"), (0.05, 0, "et"), (0.05, 1, "st"), (0.05, 1, "et")]
    for b in bs:
        t = true[b.rule, b.seed]
        if t > 0.1:
            assert b.status == bd.ABOVE
        else:
            assert b.bracket[0] < t <= b.bracket[1] and b.failure == UNSETTLED
    assert len(seen) == sum(b.runs for b in bs)
    assert sum(done for *_, done in seen) == len(bs)       # the last probe of each ends it
    summary = "\n".join(table_lines(bs))
    assert "4/4" not in summary and "1/2" in summary and "2/2" in summary
    assert "n/a" in summary                                 # no certificate for a scripted search


def test_bad_ranges_and_parameters_are_refused_with_the_option_named() -> None:
    p = scripted(lambda v: True)
    with pytest.raises(ScenarioError, match="--find-boundary = kappa: expected a parameter .*network.delay"):
        bd.find_boundary(None, "st", 0, "kappa", probe=p)
    with pytest.raises(ScenarioError, match="--range"):
        bd.find_boundary(None, "st", 0, "network.delay", 0.1, 0.01, probe=p)
    with pytest.raises(ScenarioError, match="--rel-tol"):
        bd.find_boundary(None, "st", 0, "network.delay", rel_tol=0, probe=p)
    with pytest.raises(ScenarioError, match="--param = network.delay"):
        bd.find_boundary(None, "st", 0, "network.delay", params={"network.delay": 1e-3}, probe=p)


def test_the_predicate_is_the_sweeps_settling_column() -> None:
    from types import SimpleNamespace as NS

    assert bd.outcome_of(NS(diverged_at=None, settling_5pct_D0=1.3)) == SETTLES
    assert bd.outcome_of(NS(diverged_at=None, settling_5pct_D0=None)) == UNSETTLED
    assert bd.outcome_of(NS(diverged_at=0.7, settling_5pct_D0=None)) == DIVERGED


def test_burst_and_outage_duty_scenarios(paper_scenario) -> None:
    sc = paper_scenario.with_overrides(horizon=0.25)
    s = bd.scenario_at(sc, "network.burst", 4.0, {"network.loss": 0.05, "network.delay": 1e-3}, "st", 2)
    loss = s.to_dict()["network"]["loss"]
    assert loss["model"] == "gilbert" and (loss["loss_good"], loss["loss_bad"]) == (0.0, 1.0)
    assert loss["p_bad_good"] == 0.25                       # mean burst 1 / p_bad_good = 4
    pi_bad = loss["p_good_bad"] / (loss["p_good_bad"] + loss["p_bad_good"])
    assert pi_bad == pytest.approx(0.05)                    # the long-run loss kept
    assert s.seed == 2 and s.rule == "st"
    with pytest.raises(ScenarioError, match="network.loss"):
        bd.scenario_at(sc, "network.burst", 4.0, {}, "st", 0)
    o = bd.scenario_at(sc, "network.outage_duty", 0.3, {}, "st", 0).to_dict()["network"]["outages"]
    assert len(o) == 3 * 8                                   # 3 periods of 0.1 s, every agent
    assert sorted({(round(x["from"], 12), round(x["to"], 12)) for x in o}) == \
        [(0.0, 0.03), (0.1, 0.13), (0.2, 0.23)]
    assert sorted({x["agent"] for x in o}) == list(range(1, 9))


def test_a_real_search_in_workers_matches_the_one_here(paper_scenario, tmp_path) -> None:
    """4 ms runs never settle within 5 % of D(0): the boundary is below the range, after the
    two ends; forked workers (jobs = 2) give the same probes as runs here, and every probe has its log."""
    sc = paper_scenario.with_overrides(horizon=0.004)
    runs = {}
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}"
        runs[jobs] = bd.find_boundaries(sc, ["st"], [0], "network.delay", 1e-4, 1e-2,
                                        scan=0, jobs=jobs, out_dir=out, overwrite=False)
        for b in runs[jobs]:
            assert b.status == bd.BELOW and b.runs == 2 and b.horizon == 0.004
            for p in b.probes:
                assert p.outcome == UNSETTLED and p.D_final > 0
                assert p.log == str(out / f"paper_{b.rule}_seed0_network.delay-{p.value:g}.mcap")
        assert len(list(out.glob("*.mcap"))) == 2
    key = lambda b: [(p.value, p.outcome, p.D_final) for p in b.probes]  # noqa: E731
    assert [key(b) for b in runs[1]] == [key(b) for b in runs[2]]
    from orchestrator.outpaths import OutputPathError

    with pytest.raises(OutputPathError, match="--overwrite"):
        bd.find_boundaries(sc, ["st"], [0], "network.delay", 1e-4, 1e-2, scan=1,
                           out_dir=tmp_path / "j1", overwrite=False)


def test_cli_refuses_an_unknown_parameter_naming_those_there_are(capsys) -> None:
    from orchestrator.cli import main

    with pytest.raises(SystemExit) as exc:
        rc = main(["sweep", "--find-boundary", "network.jitter", "--no-progress"])
        raise SystemExit(rc)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "network.jitter" in err[0]
    for name in bd.SEARCHABLE:
        assert name in err[0]


def test_find_boundary_docstring_example_runs() -> None:
    import doctest

    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner()
    for t in finder.find(bd.find_boundary, "find_boundary", globs=vars(bd)):
        runner.run(t)
    assert runner.summarize(verbose=False).failed == 0 and runner.summarize(verbose=False).attempted == 2


def test_median_and_its_ratio_when_found_boundaries_decide_it() -> None:
    """Seeds below and above the range still leave a median (and its ratio to tau*) when the
    middle boundaries were found; with one out of the range in the middle the median is a span."""
    import dataclasses

    def group(trues):
        return [dataclasses.replace(bd.find_boundary(None, "et", s, "network.delay", 1e-3, 0.03,
                                                     probe=scripted(lambda v, t=t: v < t)),
                                    guaranteed=0.0075) for s, t in enumerate(trues)]

    def summary_row(bs):
        lines = table_lines(bs)
        return lines[lines.index("") + 3].split()

    odd = group([5e-4, 1.0, 0.002, 0.014, 0.003])         # < 1 ms, > 30 ms and three found
    assert [b.status for b in odd[:2]] == [bd.BELOW, bd.ABOVE]
    mid = odd[4].value                                     # the middle of the five, found
    assert sorted(b.value for b in odd[2:])[1] == mid
    row = summary_row(odd)
    assert row[1:3] == [f"{mid * 1e3:.4g}", "ms"] and "3/5" in row
    assert row[-1] == f"{mid / 0.0075:.3g}"
    even = group([5e-4, 0.002, 0.003, 1.0])                # the two middle ones found: their mean
    row = summary_row(even)
    assert row[1] == f"{(even[1].value + even[2].value) / 2 * 1e3:.4g}"
    assert row[-1] == f"{(even[1].value + even[2].value) / 2 / 0.0075:.3g}"
    span = group([5e-4, 5e-4, 0.002, 0.003])              # < 1 ms in the middle: no value
    row = summary_row(span)
    assert row[1:3] == ["<", "1"] and ".." in row and row[-1] == "n/a"


def test_the_reply_timeout_line_is_for_rules_that_query() -> None:
    """A loss search notes how long a lost reply holds a querying rule (st, periodic: mode
    "scheduled"); et publishes and predict pushes, with no reply to lose: no such line."""
    import dataclasses

    def searched(rule):
        b = bd.find_boundary(None, rule, 0, "network.loss", 1e-3, 0.5, probe=scripted(lambda v: v < 0.1))
        return dataclasses.replace(b, reply_timeout_s=0.008,
                                   certified={"h_max": 0.009686, "tau_star": 0.007561})

    def notes(bs):
        return [ln for ln in table_lines(bs) if "lost reply" in ln]

    assert notes([searched("et"), searched("predict")]) == []
    assert notes([searched("et"), searched("st"), searched("periodic")]) == [
        "(at the scenario's network: a lost reply holds st, periodic on the old value for the "
        "reply timeout, 8 ms = 0.83 h_max)"]
