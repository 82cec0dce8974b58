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

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Generator, Sequence

from ..errors import OrchestratorError, ScenarioError
from .bisection import ABOVE, BELOW, FOUND, Found, search  # noqa: F401 (the statuses: part of this API)

#: Outcomes of a probe: it settled (the predicate holds), it ran to the end without settling, or
#: its formation diverged (the run stopped there).
SETTLES, UNSETTLED, DIVERGED = "settles", "unsettled", "diverged"

#: The period of the outages ``network.outage_duty`` makes (seconds): every link is down for the
#: first ``duty`` fraction of each period, from t = 0.
OUTAGE_PERIOD_S = 0.1


@dataclass(frozen=True)
class Searchable:
    """A parameter the boundary search can vary: its default range, which end is bad, its unit,
    and what it means."""

    lo: float
    hi: float
    worse: str            # "up": runs fail as it grows; "down": as it shrinks
    unit: str             # "s", "" (a fraction), "B/s", "messages"
    help: str


#: Parameters `find_boundary` can search (the sweep's network parameters, and two derived ones).
SEARCHABLE: dict[str, Searchable] = {
    "network.delay": Searchable(1e-4, 0.1, "up", "s", "one-way delay of every message (s)"),
    "network.loss": Searchable(1e-3, 0.9, "up", "", "probability that a message is lost"),
    "network.bandwidth": Searchable(1e3, 1e6, "down", "B/s",
                                    "bytes/s per link (a message takes size / bandwidth to send)"),
    "network.burst": Searchable(1.0, 100.0, "up", "messages",
                                "mean length of a loss burst, in messages of a link: a "
                                "Gilbert-Elliott chain (all lost in the bad state, none in the "
                                "good one) with the long-run loss of network.loss (needed, "
                                "e.g. --param network.loss=0.05)"),
    "network.outage_duty": Searchable(0.01, 0.9, "up", "",
                                      f"fraction of each {OUTAGE_PERIOD_S * 1e3:g} ms during which "
                                      "every link is down (from its start)"),
}


def settles(row: Any) -> bool:
    """The predicate of a boundary search, on a sweep row (`SweepRow`): the run did not diverge
    and its D(t) stayed within 5 % of D(0) from some grid instant to the horizon (``settle5%D0``
    is a time). It depends on the horizon."""
    return row.diverged_at is None and row.settling_5pct_D0 is not None


def outcome_of(row: Any) -> str:
    """`SETTLES`, `DIVERGED` or `UNSETTLED` for a sweep row."""
    if settles(row):
        return SETTLES
    return DIVERGED if row.diverged_at is not None else UNSETTLED


@dataclass(frozen=True)
class Probe:
    """One run of a search: the parameter's value and what the run did."""

    value: float
    outcome: str                         # SETTLES, UNSETTLED or DIVERGED
    settling_s: float | None = None      # settle5%D0
    D_final: float | None = None
    diverged_at: float | None = None
    log: str = ""
    wall_time_s: float = 0.0

    @property
    def settled(self) -> bool:
        return self.outcome == SETTLES

    @classmethod
    def of_row(cls, value: float, row: Any) -> "Probe":
        """The probe of a finished sweep row."""
        return cls(value, outcome_of(row), row.settling_5pct_D0, row.D_final, row.diverged_at,
                   row.log, row.wall_time_s)


@dataclass(frozen=True)
class Boundary:
    """Where one (rule, seed, fixed parameters) stops settling along ``parameter``.

    ``status``: `FOUND` (``settled_at`` and ``failed_at`` bracket it), `BELOW` (the boundary is
    below ``lo``: the run fails there already, or for ``worse = "down"`` settles there), `ABOVE`
    (it is above ``hi``). ``probes`` are in the order they were run.
    """

    rule: str
    seed: int | None
    parameter: str
    params: dict
    lo: float
    hi: float
    rel_tol: float
    horizon: float
    status: str
    settled_at: float | None
    failed_at: float | None
    non_monotone: bool
    probes: tuple[Probe, ...]
    guaranteed: float | None = None      # the certificate's value for the parameter, if any
    certified: dict | None = None        # the certificate's h_max and tau_star (s), if any
    reply_timeout_s: float | None = None  # ST's reply timeout at the fixed parameters (s)

    @property
    def runs(self) -> int:
        return len(self.probes)

    @property
    def bracket(self) -> tuple[float, float] | None:
        """(low, high) values around the boundary, or None when it is out of the range."""
        if self.settled_at is None or self.failed_at is None:
            return None
        return (min(self.settled_at, self.failed_at), max(self.settled_at, self.failed_at))

    @property
    def value(self) -> float | None:
        """The bracket's midpoint (the boundary to +-rel_tol), or None out of the range."""
        b = self.bracket
        return None if b is None else (b[0] + b[1]) / 2

    @property
    def ratio(self) -> float | None:
        """The boundary over the certificate's guaranteed value, when both exist."""
        v = self.value
        return None if v is None or not self.guaranteed else v / self.guaranteed

    @property
    def failure(self) -> str | None:
        """What the first failing probe next to the boundary did (`UNSETTLED` or `DIVERGED`);
        out of the range, what the probe at the good end did when it failed."""
        if self.failed_at is None:
            first = self.probes[0] if self.probes else None
            return first.outcome if first is not None and not first.settled else None
        for p in self.probes:
            if self.failed_at is not None and p.value == self.failed_at:
                return p.outcome
        return None

    def to_json(self) -> dict:
        """The boundary as a JSON object."""
        return {"rule": self.rule, "seed": self.seed, "parameter": self.parameter,
                "params": dict(self.params), "range": [self.lo, self.hi], "rel_tol": self.rel_tol,
                "horizon": self.horizon, "status": self.status, "value": self.value,
                "bracket": list(self.bracket) if self.bracket else None,
                "settled_at": self.settled_at, "failed_at": self.failed_at,
                "non_monotone": self.non_monotone, "runs": self.runs,
                "guaranteed": self.guaranteed, "ratio": self.ratio, "certificate": self.certified,
                "reply_timeout_s": self.reply_timeout_s,
                "probes": [{"value": p.value, "outcome": p.outcome, "settling_s": p.settling_s,
                            "D_final": p.D_final, "diverged_at": p.diverged_at, "log": p.log,
                            "wall_time_s": p.wall_time_s} for p in self.probes]}


# ------------------------------------------------------------------------------- the scenarios
def check_parameter(parameter: str, option: str = "--find-boundary") -> Searchable:
    """The `Searchable` of ``parameter``; `ScenarioError` naming the ones there are otherwise."""
    if parameter not in SEARCHABLE:
        raise ScenarioError([(option, parameter,
                              f"expected a parameter the search can vary: {', '.join(SEARCHABLE)}")],
                            option)
    return SEARCHABLE[parameter]


def scenario_at(base: Any, parameter: str, value: float, params: dict[str, Any], rule: str,
                seed: int | None) -> Any:
    """``base`` for ``rule`` and ``seed``, the fixed sweep ``params`` set (`scenario_with`) and
    ``parameter`` = ``value``, validated."""
    from ..scenario import scenario_from_dict
    from .params import scenario_with

    sc = base.with_overrides(seed=seed) if seed is not None else base
    if parameter in ("network.delay", "network.loss", "network.bandwidth"):
        return scenario_with(sc, {**params, parameter: value}, rule)
    sc = scenario_with(sc, params, rule)
    data = sc.to_dict()
    net = dict(data.get("network") or {})
    if parameter == "network.burst":
        loss = net.get("loss", 0.0)
        if not isinstance(loss, (int, float)) or not 0 < loss <= 0.5:
            raise ScenarioError([("network.loss", loss if isinstance(loss, (int, float)) else "a table",
                                  "expected a probability in (0, 0.5] for network.burst to keep "
                                  "(e.g. --param network.loss=0.05)")], "--find-boundary")
        if value < 1:
            raise ScenarioError([("network.burst", value, "expected a mean burst length >= 1 "
                                  "message")], "--find-boundary")
        p_bg = 1.0 / value
        net["loss"] = {"model": "gilbert", "p_good_bad": min(1.0, loss * p_bg / (1 - loss)),
                       "p_bad_good": p_bg, "loss_good": 0.0, "loss_bad": 1.0}
    elif parameter == "network.outage_duty":
        if not 0 < value < 1:
            raise ScenarioError([("network.outage_duty", value, "expected a fraction in (0, 1)")],
                                "--find-boundary")
        periods = int(math.ceil(sc.horizon / OUTAGE_PERIOD_S))
        net["outages"] = list(net.get("outages") or []) + [
            {"agent": i, "from": k * OUTAGE_PERIOD_S, "to": (k + value) * OUTAGE_PERIOD_S}
            for k in range(periods) for i in range(1, sc.n_agents + 1)]
    data["network"] = net
    return scenario_from_dict(data, source=f"{sc.source} with {parameter} = {value:g}")


def certificate_values(scenario: Any) -> dict[str, float] | None:
    """The certificate's ``h_max`` and ``tau_star`` (s) for ``scenario``, or None when
    `orchestrator.certificate` is not installed or does not apply (imported here, when asked)."""
    try:
        from ..certificate import certificate  # type: ignore[import-not-found]
    except ImportError:
        return None
    try:
        c = certificate(scenario)
    except OrchestratorError:
        return None
    return {"h_max": float(c.h_max), "tau_star": float(c.tau_star)}


def guaranteed(parameter: str, certified: dict[str, float] | None) -> float | None:
    """What the certificate guarantees for ``parameter``: tau* (s) for the delay; None for the
    other parameters (no certified loss, bandwidth, burst or outage), or without a certificate."""
    if parameter != "network.delay" or not certified:
        return None
    tau = certified.get("tau_star")
    return tau if tau is not None and math.isfinite(tau) and tau > 0 else None


def reply_timeout_s(scenario: Any) -> float | None:
    """The ST reply timeout of ``scenario``'s network (s), None without one: how long a lost
    reply keeps its querier on the old value."""
    net = getattr(scenario, "network", None)
    if net is None:
        return None
    pairs = [(i, j) for i, j, _ in scenario.graph.edges] + [(j, i) for i, j, _ in scenario.graph.edges]
    return net.reply_timeout(pairs) / 1e9


# ------------------------------------------------------------------------------- running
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


def _tag(params: dict[str, Any], parameter: str, value: float) -> str:
    return "".join(f"_{k}-{v:g}" for k, v in {**params, parameter: value}.items())


def log_glob(name: str, rule: str, seed: int | None, params: dict[str, Any], parameter: str) -> str:
    """The file names of a search's logs in its directory (for the refusal to overwrite)."""
    fixed = "".join(f"_{k}-{v:g}" for k, v in params.items())
    return f"{name}_{rule}_seed{seed}{fixed}_{parameter}-*.mcap"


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
        tag = _tag(j.params, parameter, value)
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
        _run_pool(queue, jobs, make_cell, record)
    return [results[j.key] for j in jobs_list]


#: The cells of the probes under way, by slot: set before a worker forks, read by it.
_SLOTS: dict[int, Any] = {}


def _worker(slot: int, conn: Any) -> None:
    """A forked worker: run the cell of ``slot``, send its row (or what went wrong) and exit."""
    from .execute import send_row

    send_row(_SLOTS[slot], conn)


def _run_pool(queue: list, jobs: int, make_cell: Callable, record: Callable) -> None:
    """Run the probes of ``queue`` (and those `record` adds) in up to ``jobs`` forked workers,
    each started as soon as a slot is free, as `orchestrator.sweep.execute.LocalPool` does
    for a sweep (SIGINT to the runs in flight when stopped early)."""
    import multiprocessing
    import os
    import signal
    from multiprocessing.connection import wait

    from ..errors import RunError

    ctx = multiprocessing.get_context("fork")
    running: dict[int, tuple[Any, Any, Any, int, float]] = {}
    slot = 0
    try:
        while queue or running:
            while queue and len(running) < jobs:
                j, k, v = queue.pop(0)
                _SLOTS[slot] = make_cell(j, v)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_worker, args=(slot, send), daemon=True)
                proc.start()
                send.close()
                running[slot] = (proc, recv, j, k, v)
                slot += 1
            ready = wait([r[1] for r in running.values()])
            for s, (proc, recv, j, k, v) in list(running.items()):
                if recv not in ready:
                    continue
                try:
                    kind, value = recv.recv()
                except EOFError:
                    proc.join()
                    kind, value = "error", f"its worker process ended with exit code {proc.exitcode}"
                proc.join()
                recv.close()
                del running[s]
                cell = _SLOTS.pop(s)
                if kind != "row":
                    raise RunError(f"run {j.rule}, seed {j.seed}{cell.shown_params} ({cell.path}): {value}")
                queue[:0] = record(j, k, Probe.of_row(v, value))
    finally:
        for proc, *_ in running.values():
            try:
                os.kill(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for proc, recv, *_ in running.values():
            proc.join(10.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
            recv.close()
        _SLOTS.clear()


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
