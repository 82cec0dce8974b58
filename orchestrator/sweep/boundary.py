"""The boundary in simulation: how far a network parameter can go before a run stops settling.

For one scenario, rule and seed, `find_boundary` searches the value of one network parameter
(`SEARCHABLE`: the delay, the loss, the bandwidth, a loss burst length, an outage duty cycle)
where the run stops settling, by bisection to a relative tolerance; `find_boundaries` does so
for several rules, seeds and fixed parameter combinations at once, the searches side by side in
forked workers (each search itself is sequential: its next value depends on its last outcome).

**The predicate.** A run *settles* (`settles`) when it did not diverge and its formation error
D(t) stays within 5 % of D(0) from some recording-grid instant to the end of the run: the
sweep's ``settle5%D0`` column (`orchestrator.metrics.settling_report`) is a time, not ``-``.
It depends on the horizon: a run whose D would fall below 5 % of D(0) just after the horizon
counts as not settled (the paper's scenario settles at about 1.2-1.4 s, so a horizon below
1.5 s makes every run fail there).

**The search.** The parameter's range [lo, hi] has a good end (where runs settle: lo for the
delay, the loss, a burst, an outage; hi for the bandwidth) and a bad end. The ends and ``scan``
values between them are probed first (evenly spaced when lo = 0, else geometrically); from the
good end, the first pair of neighbours where a settling value is followed by a failing one is
the first crossing; it is then bisected (geometric midpoint when both ends are > 0, else the
arithmetic one) until the bracket's half-width is at most ``rel_tol`` of its midpoint: the
boundary value is that midpoint, to +-rel_tol. A failing scan value followed by a settling one
(farther from the good end) means the outcome is not monotone in the parameter: the first
crossing is still reported and the boundary is flagged ``non_monotone``. When the run fails at
the good end already, or still settles at the bad end, the boundary lies outside the range and
is reported as such (``< lo`` or ``> hi``), with no value.

**Against the certificate.** ``ratio`` is the boundary over what the certificate guarantees for
the same parameter (`guaranteed`): for the delay, tau* (`orchestrator.certificate`, when it is
installed); the other parameters have no certified value (``n/a``).
"""

from __future__ import annotations

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Generator, Sequence

from ..errors import ScenarioError
from .bisection import ABOVE, BELOW, FOUND, Found, search
# what a search finds, and the scenarios of its probes: defined there, importable from here
from .boundary_result import (
    DIVERGED, OUTAGE_PERIOD_S, SEARCHABLE, SETTLES, UNSETTLED, Boundary, Probe, Searchable,
    outcome_of, settles,
)
from .boundary_scenarios import (
    certificate_values, check_parameter, guaranteed, log_glob, probe_tag, reply_timeout_s,
    scenario_at,
)

__all__ = [
    "ABOVE", "BELOW", "DIVERGED", "FOUND", "OUTAGE_PERIOD_S", "SEARCHABLE", "SETTLES", "UNSETTLED",
    "Boundary", "Found", "Probe", "Searchable", "certificate_values", "check_parameter",
    "find_boundaries", "find_boundary", "guaranteed", "log_glob", "outcome_of", "probe_tag",
    "reply_timeout_s", "scenario_at", "search", "settles",
]


@dataclass
class _Job:
    """One search under way: its generator, the values of its current batch, its probes."""

    key: tuple
    rule: str
    seed: int | None
    params: dict
    gen: Generator
    batch: list[float] = field(default_factory=list)
    got: dict[int, Probe] = field(default_factory=dict)
    probes: list[Probe] = field(default_factory=list)
    found: Found | None = None



def find_boundaries(base: Any, rules: Sequence[str], seeds: Sequence[int | None], parameter: str,
                    lo: float | None = None, hi: float | None = None, *,
                    params: dict[str, list[Any]] | None = None, rel_tol: float = 0.05,
                    scan: int = 2, max_probes: int = 40, jobs: int = 1,
                    out_dir: str | Path = "logs/boundary", transport: str = "inprocess",
                    on_probe: Callable[[Boundary | None, str, int | None, dict, Probe], None] | None = None,
                    probe: Callable[[str, int | None, dict, float], Probe] | None = None,
                    overwrite: bool = True) -> list[Boundary]:
    """The boundary along ``parameter`` of every (fixed combination of ``params``, seed, rule)
    of scenario ``base`` (a `Scenario`, its horizon as it should run).

    Parameters
    ----------
    base : the scenario (`orchestrator.scenario.Scenario`).
    rules, seeds : registered rule names and seeds; every pair is searched.
    parameter : a key of `SEARCHABLE`.
    lo, hi : the range searched (default: the parameter's, `SEARCHABLE`).
    params : fixed sweep parameters (`orchestrator.sweep.SWEEPABLE` names -> values); each
        combination of their values is searched on its own, e.g. ``{"network.delay": [1e-3,
        5e-3]}`` for the loss boundary at two delays.
    rel_tol : the boundary's relative precision (half-width of the bracket over its midpoint).
    scan : values probed between lo and hi before bisecting (they show a non-monotone outcome).
    jobs : probes run at once in forked workers (probes of different searches; 1: here).
    out_dir : directory of the probes' MCAP logs,
        ``<scenario>_<rule>_seed<N>[_<param>-<value>...]_<parameter>-<value>.mcap``.
    on_probe : called after each probe with (None, rule, seed, fixed params, `Probe`), and with the
        `Boundary` as first argument when that probe ended its search.
    probe : replaces the run (tests): (rule, seed, fixed params, value) -> `Probe`.
    overwrite : False refuses (`OutputPathError`, before any run) when ``out_dir`` holds logs of
        an earlier search of the same (rule, seed, fixed parameters, parameter).

    Returns
    -------
    The `Boundary` of each search, in the order combination, seed, rule.

    Raises
    ------
    ScenarioError : an unknown parameter, a range the parameter cannot take, a scenario value out
        of its range (named with its field).
    RunError : a probe's run failed (it names the rule, seed and value).
    """
    from .plan import combos

    spec = check_parameter(parameter)
    lo = spec.lo if lo is None else float(lo)
    hi = spec.hi if hi is None else float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise ScenarioError([("--range", f"{lo:g},{hi:g}", "expected 0 <= LO < HI")], "--range")
    if not 0 < rel_tol < 1:
        raise ScenarioError([("--rel-tol", rel_tol, "expected a fraction in (0, 1)")], "--rel-tol")
    if scan < 0:
        raise ScenarioError([("--scan", scan, "expected an integer >= 0")], "--scan")
    if probe is None:
        from agent.rules import param_problems

        from .study import check_rules

        check_rules(rules)
        problems = param_problems(rules, base.rule_params)
        if problems:
            raise ScenarioError(problems, "--rules")
        if jobs > 1 and transport != "inprocess":
            raise ScenarioError([("--jobs", jobs, "expected 1 with --transport zenoh")], "--jobs")
    params = dict(params or {})
    if parameter in params:
        raise ScenarioError([("--param", parameter, "expected it not to be fixed: "
                              "--find-boundary searches it")], "--param")
    out = Path(out_dir)
    jobs_list: list[_Job] = []
    for combo in combos(params):
        for seed in seeds:
            for rule in rules:
                gen = search(lo, hi, spec.worse, rel_tol, scan, max_probes)
                j = _Job((tuple(combo.items()), seed, rule), rule, seed, dict(combo), gen)
                j.batch = next(gen)
                jobs_list.append(j)
    if probe is None:
        from ..outpaths import output_dir, refuse_existing

        # every scenario of the range checked, and old logs refused, before any run starts
        for j in jobs_list:
            for v in (lo, hi):
                scenario_at(base, parameter, v, j.params, j.rule, j.seed)
        output_dir(out, "--out", "the MCAP logs")
        if out.is_dir():
            refuse_existing(sorted(p for j in jobs_list for p in out.glob(
                log_glob(base.name, j.rule, j.seed, j.params, parameter))), overwrite,
                elsewhere="--out DIR for another directory")
        output_dir(out, "--out", "the MCAP logs", create=True)
    context: dict[tuple, tuple[dict | None, float | None]] = {}
    if probe is None:   # the certificate does not depend on the network, the reply timeout does
        for c in combos(params):
            sc = scenario_at(base, parameter, lo, c, rules[0], seeds[0] if seeds else None)
            context[tuple(c.items())] = (certificate_values(sc),
                                         None if parameter == "network.delay" else reply_timeout_s(sc))

    def make_cell(j: _Job, value: float) -> Any:
        from ..design import design, require_runnable
        from .plan import Cell

        sc = scenario_at(base, parameter, value, j.params, j.rule, j.seed)
        dz = design(sc)
        require_runnable(dz)
        tag = probe_tag(j.params, parameter, value)
        return Cell(j.rule, j.seed, {**j.params, parameter: value}, sc, dz, transport,
                    out / f"{sc.name}_{j.rule}_seed{j.seed}{tag}.mcap", tag)

    def finish(j: _Job) -> Boundary:
        f = j.found
        assert f is not None
        certified, timeout = context.get(tuple(j.params.items()), (None, None))
        return Boundary(j.rule, j.seed, parameter, j.params, lo, hi, rel_tol, base.horizon,
                        f.status, f.settled_at, f.failed_at, f.non_monotone, tuple(j.probes),
                        guaranteed(parameter, certified), certified, timeout)

    results: dict[tuple, Boundary] = {}

    def record(j: _Job, k: int, p: Probe) -> list[tuple[_Job, int, float]]:
        """Store probe k of j's batch; when the batch is complete, advance the search. Returns
        the probes to start next."""
        j.got[k] = p
        done_b = None
        nxt: list[tuple[_Job, int, float]] = []
        if len(j.got) == len(j.batch):
            ps = [j.got[i] for i in range(len(j.batch))]
            j.probes.extend(ps)
            j.got = {}
            try:
                j.batch = j.gen.send([q.settled for q in ps])
                nxt = [(j, i, v) for i, v in enumerate(j.batch)]
            except StopIteration as stop:
                j.found = stop.value
                done_b = results[j.key] = finish(j)
        if on_probe is not None:
            on_probe(done_b, j.rule, j.seed, j.params, p)
        return nxt

    # a search's next probes go first: searches end one after the other, not all at the end
    queue: list[tuple[_Job, int, float]] = [(j, i, v) for j in jobs_list for i, v in enumerate(j.batch)]
    if probe is not None or jobs <= 1:
        from .execute import run_cell

        while queue:
            j, k, v = queue.pop(0)
            p = probe(j.rule, j.seed, j.params, v) if probe is not None else \
                Probe.of_row(v, run_cell(make_cell(j, v)))
            queue[:0] = record(j, k, p)
    else:
        from ..errors import RunError
        from .execute import fork_runs

        def take() -> tuple[Any, tuple[_Job, int, float, Any]] | None:
            if not queue:
                return None
            j, k, v = queue.pop(0)
            cell = make_cell(j, v)
            return cell, (j, k, v, cell)

        runs = fork_runs(take, jobs)
        try:
            for (j, k, v, cell), kind, value in runs:
                if kind != "row":
                    raise RunError(f"run {j.rule}, seed {j.seed}{cell.shown_params} ({cell.path}): {value}")
                queue[:0] = record(j, k, Probe.of_row(v, value))
        finally:
            runs.close()
    return [results[j.key] for j in jobs_list]



def find_boundary(base_scenario: Any, rule: str, seed: int | None, parameter: str,
                  lo: float | None = None, hi: float | None = None, rel_tol: float = 0.05, *,
                  params: dict[str, Any] | None = None, scan: int = 2, max_probes: int = 40,
                  out_dir: str | Path = "logs/boundary",
                  probe: Callable[[float], Probe] | None = None) -> Boundary:
    """The boundary along ``parameter`` of one rule and seed on ``base_scenario``
    (`find_boundaries` with one search, its probes run here one after the other).

    Parameters
    ----------
    base_scenario : the scenario (its horizon is the runs').
    rule, seed : the rule and seed.
    parameter : a key of `SEARCHABLE`.
    lo, hi : the range (default: the parameter's).
    rel_tol : the relative precision of the boundary (+-).
    params : fixed sweep parameters, one value each (e.g. ``{"network.delay": 1e-3}``).
    scan, max_probes, out_dir : as in `find_boundaries`.
    probe : replaces the run (tests): value -> `Probe`.

    Returns
    -------
    The `Boundary`.

    Examples
    --------
    >>> b = find_boundary(None, "st", 0, "network.delay", 1e-4, 0.1,
    ...                   probe=lambda v: Probe(v, SETTLES if v < 0.02 else DIVERGED))
    >>> b.status, round(b.value, 4), b.runs, b.non_monotone
    ('found', 0.0198, 9, False)
    """
    fixed = {k: [v] for k, v in (params or {}).items()}
    wrapped = None if probe is None else (lambda _r, _s, _p, v: probe(v))
    if base_scenario is None:
        if probe is None:
            raise ScenarioError([("base_scenario", None, "expected a scenario")], "find_boundary")
        base_scenario = _NoScenario()
    (b,) = find_boundaries(base_scenario, [rule], [seed], parameter, lo, hi, params=fixed,
                           rel_tol=rel_tol, scan=scan, max_probes=max_probes, jobs=1,
                           out_dir=out_dir, probe=wrapped)
    return b


class _NoScenario:
    """Stands in for a scenario when a scripted probe replaces the runs."""

    horizon = float("nan")
    name = "scripted"
