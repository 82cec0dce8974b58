"""One run of one rule on one scenario, over a swarm, recorded to MCAP.

`run` sets a run up and records it: the scenario's agent configurations, the recorder and its
books, the swarm, and the environment of virtual time (`orchestrator.sim`) with the protocol of
the rule's mode over the run's links, released in conservative parallel or one instant at a
time. Nothing here reads wall-clock time except to report how long the run took (and, asked
for, to wait for a live viewer and to pace the run: delays outside the model).
"""

from __future__ import annotations

import gc
import logging
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from agent import rules, trace, wire
from agent.config import AgentConfig
from agent.records import NS, ErrorRecord
from agent.errors import shown
from agent.units import to_ns

from .errors import RunDiverged, RunError, RunZeno
from .log import Recorder
from .progress import Progress
from .sim import RELEASES, Books, Environment, IdealLinks, NetworkLinks, protocol_for
from .result import RunResult
from .swarm import InProcessSwarm, Swarm, ZenohSwarm
from .tallies import Tally
from .versions import run_versions

log = logging.getLogger(__name__)

__all__ = ["RunOptions", "RunResult", "ZenohOptions", "build_configs", "log_path", "make_swarm", "run",
           "to_ns"]


def build_configs(scenario: Any, design: Any, rule: str, run: str) -> list[AgentConfig]:
    """Every agent's configuration from the resolved scenario and its design; the rule's
    parameters are the scenario's ``[rule]`` table, checked and completed by the rule."""
    rules.load_plugins()
    # The loader checked the [rule] table against every rule of the scenario; this rule takes
    # the parameters it declares.
    params = rules.resolve_params(rule, scenario.rule_params, strict=False)
    cfgs = []
    for i in range(1, scenario.n_agents + 1):
        cfgs.append(AgentConfig(
            run=run, agent_id=i, n_agents=scenario.n_agents, A=scenario.A, B=scenario.B,
            C=scenario.C, G=scenario.G, K=design.K, alpha=float(scenario.alpha),
            kappa=float(scenario.kappa), mu_e=float(design.mu_e), mu_E=float(design.mu_E),
            norm_A=float(design.norm_A), norm_AGC=float(design.norm_AGC),
            norm_aBBP=float(design.norm_aBBP), norm_G=float(design.norm_G),
            neighbours=tuple((int(j), float(w)) for j, w in scenario.graph.neighbours(i)),
            formation=tuple(scenario.formation.h), x0=scenario.x0[i - 1], xhat0=scenario.xhat0[i - 1],
            rule=rule, reading_14=scenario.reading_14, horizon_ns=to_ns(scenario.horizon),
            monitor_ns=to_ns(scenario.monitor_period), record_ns=to_ns(scenario.record_period),
            rule_params=dict(params),
        ))
    return cfgs


@dataclass(frozen=True)
class RunOptions:
    """How a run is recorded and watched (where the agents live is the swarm's business).

    ``path``: the MCAP file (default: `log_path` in ``out_dir``); ``progress``: on stderr, a
    bar on a terminal, else a line per 10 % of virtual time (default; False: none); ``on_start``: called with the swarm once
    every agent is up (tests use it to disturb a run); ``live``: serve the run's channels over
    the Foxglove WebSocket protocol on this port of 127.0.0.1 while it runs (0: a free port);
    ``live_wait``: with ``live``, wait up to this many wall seconds for a viewer to subscribe
    before the run starts (then start anyway, `orchestrator.live.LiveView.wait_for_viewer`);
    ``pace``: at most this many virtual seconds per wall second (`orchestrator.live.Pacer`; the
    log is the same at any pace);
    ``sequential``: grant a scheduled rule's instants one at a time, in time order, instead of
    in conservative parallel (`orchestrator.sim.release`); the log is the same either way;
    ``through_network``: run the rule's network protocol even when the scenario's network is
    ideal (every delay and loss zero): the comparison of a rule's two protocols.
    """

    path: str | Path | None = None
    out_dir: str | Path = "logs"
    progress: bool | None = None
    on_start: Callable[[Swarm], None] | None = None
    live: int | None = None
    live_wait: float | None = None
    pace: float | None = None
    sequential: bool = False
    through_network: bool = False


@dataclass(frozen=True)
class ZenohOptions:
    """How `make_swarm` starts agent processes (see `ZenohSwarm`)."""

    connect: str | None = None
    listen: str | None = None
    launcher: str = "fork"
    timeout: float = 10.0
    start_timeout: float = 60.0


def make_swarm(transport: str, n_agents: int, run_id: str | None = None,
               zenoh: ZenohOptions = ZenohOptions()) -> Swarm:
    """A swarm for ``transport`` ("zenoh": agent processes; "inprocess": direct calls)."""
    if transport == "zenoh":
        return ZenohSwarm(n_agents, run_id=run_id, connect=zenoh.connect, listen=zenoh.listen,
                          timeout=zenoh.timeout, start_timeout=zenoh.start_timeout,
                          launcher=zenoh.launcher)
    if transport == "inprocess":
        return InProcessSwarm(run_id)
    raise RunError(f"transport = {shown(transport)}: expected 'zenoh' or 'inprocess'")


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def divergence_cause(books: Books, scenario: Any, design: Any, t: float,
                     adj: dict[int, tuple[int, ...]]) -> dict | None:
    """`Books.divergence` against the certificate of the scenario's design (None if the
    certificate cannot be computed: the diagnosis is an aid, never a reason to fail)."""
    from .certificate import certificate

    try:
        cert = certificate(scenario, design)
    except Exception as exc:  # noqa: BLE001
        log.warning("no diagnosis of the divergence: the certificate failed (%s)", exc)
        return None
    net = scenario.network
    delay = max((net.link(i, j).nominal_one_way() for i in adj for j in adj[i]), default=0.0) \
        if net is not None else 0.0
    return books.divergence(t, cert.h_max, cert.tau_star, delay)


def log_path(out_dir: str | Path, scenario: Any, rule: str) -> Path:
    seed = f"seed{scenario.seed}" if scenario.seed is not None else "x0"
    return Path(out_dir) / f"{scenario.name}_{rule}_{seed}.mcap"


def _on_time(bar: Progress | None, pace: float | None) -> Callable[[int], None] | None:
    """What the environment calls with each instant it moves on to: the progress bar, and the
    wall-clock pacing of ``pace`` (outside the model: it only delays)."""
    if pace is None:
        return None if bar is None else (lambda t: bar.update_to(t / NS))
    from .live import Pacer

    pacer = Pacer(pace)
    if bar is None:
        return pacer
    return lambda t: (pacer(t), bar.update_to(t / NS))


#: Allocations between two collections of the youngest generation while a run goes (Python's
#: default is 700): a run makes and keeps many small objects (records, messages), and each young
#: collection walks those still alive; cycles are rare and the memory bound stays small.
GC_YOUNG_THRESHOLD = 50_000


@contextmanager
def _collector_for_a_run() -> Iterator[None]:
    """The cyclic garbage collector tuned for a run, as it was afterwards: the objects alive
    before it (modules, the scenario, sympy's caches) are kept out of its sight (`gc.freeze`),
    since each full collection walked them all again, and it looks at young objects every
    `GC_YOUNG_THRESHOLD` allocations. Together up to a fifth of an ET run's CPU; no result
    depends on when garbage is collected."""
    thresholds = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(max(thresholds[0], GC_YOUNG_THRESHOLD), *thresholds[1:])
    try:
        yield
    finally:
        gc.set_threshold(*thresholds)
        gc.unfreeze()


def run(scenario: Any, design: Any, rule: str, swarm: Swarm,
        options: RunOptions = RunOptions()) -> RunResult:
    """Run ``rule`` ("st", "et", ...) on ``scenario`` with the agents of ``swarm`` (not started
    yet; `make_swarm` makes one) and record it; returns the counts and figures.

    The MCAP file is finished, with its summary and an error record, even when the run fails;
    the error is then re-raised (a `RunError` names the agent at fault in ``agent``).
    """
    rules.load_plugins()
    rule_cls = rules.get_rule(rule)
    from .matched import resolve   # "auto:RULE" parameters: measured on a reference run first

    scenario = resolve(scenario, design, rule)
    path = Path(options.path) if options.path is not None else log_path(options.out_dir, scenario, rule)
    conditions = tuple(rule_cls.conditions)
    configs = build_configs(scenario, design, rule, swarm.run_id)
    versions = run_versions()  # for run_info: metadata, never in a message
    live = None
    if options.live is not None:
        from .live import LiveView  # foxglove-sdk, an optional extra

        live = LiveView(options.live)
    try:
        rec = Recorder(path, scenario.n_agents, {
            "scenario": scenario.to_dict(), "design": design.to_dict(),
            "run": {"rule": rule, "mode": rule_cls.mode, "conditions": list(conditions)},
        }, tee=live, ordered=True)
    except BaseException:
        if live is not None:
            live.close()
        raise
    tally = Tally(scenario.n_agents, conditions)
    nbrs = {i: tuple(scenario.graph.neighbours(i)) for i in range(1, scenario.n_agents + 1)}
    # Over Zenoh the orchestrator mostly waits for agents: records are written on a second thread.
    books = Books(rec, tally, nbrs, to_ns(scenario.record_period), threaded=swarm.transport == "zenoh")
    # A regularised rule's gaps are never below its min_interval, a monitored rule's never
    # below its monitoring period: the Zeno watch looks below those only.
    min_interval = float(configs[0].rule_params.get("min_interval") or 0.0) if configs else 0.0
    if min_interval > 0:
        books.zeno_gap_ns = min(books.zeno_gap_ns, to_ns(min_interval))
    if rule_cls.mode == "monitored":
        books.zeno_gap_ns = min(books.zeno_gap_ns, to_ns(scenario.monitor_period))
    horizon_ns = to_ns(scenario.horizon)
    progress = options.progress is not False  # None: a bar on a terminal, else a line per 10 %
    bar = Progress(scenario.horizon, f"{rule} ({swarm.transport})") if progress else None
    net = scenario.network
    adj = {i: tuple(j for j, _ in nbrs[i]) for i in nbrs}
    ideal = net is None or net.is_ideal([(i, j) for i in adj for j in adj[i]])
    if options.through_network:
        if net is None:
            raise RunError("through_network needs the scenario's [network] table (a zero one: "
                           "delay = 0); the scenario has none")
        ideal = False
    links = IdealLinks() if ideal else NetworkLinks(net)
    release = RELEASES["sequential" if options.sequential else "parallel"]()
    env = Environment(swarm, books, nbrs, horizon_ns, release, links,
                      on_time=_on_time(bar, options.pace))
    wall0 = time.perf_counter()
    error: BaseException | None = None
    diverged: RunDiverged | None = None
    zeno: RunZeno | None = None
    why: dict | None = None
    try:
        if live is not None and options.live_wait is not None:
            live.wait_for_viewer(options.live_wait)
            wall0 = time.perf_counter()  # the run starts now
        swarm.start(configs)
        if options.on_start is not None:
            options.on_start(swarm)
        with _collector_for_a_run():
            env.run(protocol_for(rule_cls.mode, scenario, adj, links, rule))
        env.finish(wire.Finish(swarm.run_id, horizon_ns).encode())
        books.drain()
    except RunDiverged as exc:  # a result, not a failure: the run stops there, its log finished
        diverged = exc
        books.drain(reraise=False)
        rec.error(ErrorRecord(env.now, None, f"RunDiverged: {exc}"))
        why = divergence_cause(books, scenario, design, exc.t, adj)
    except RunZeno as exc:  # stopped like a diverged run: the log finished, exit 1
        zeno = exc
        books.drain(reraise=False)
        rec.error(ErrorRecord(env.now, exc.agent, f"RunZeno: {exc}"))
    except BaseException as exc:
        error = exc
        books.drain(reraise=False)  # everything received is recorded before the error record
        agent = getattr(exc, "agent", None)
        what = (f"{type(exc).__name__}: {exc}" if isinstance(exc, Exception)
                else "interrupted")  # KeyboardInterrupt (SIGINT), SIGTERM, SystemExit
        rec.error(ErrorRecord(env.now, agent, what))
        if isinstance(exc, RunError):
            raise RunError(f"{exc} [virtual time {env.now / NS:.6f} s; the log {path} holds "
                           f"everything recorded up to then]", agent=agent) from None
        raise
    finally:
        trace.flush()  # the orchestrator's marks, when FORMATION_COSIM_TRACE is set
        if bar is not None:
            bar.close()
        try:
            swarm.close()
        finally:
            books.drain(reraise=False)
            wall = time.perf_counter() - wall0
            div = None if diverged is None else {"t": diverged.t, "D": finite_or_none(diverged.D)}
            if div is not None and why is not None:
                div["cause"] = why["cause"]
                div["why"] = why["text"]
            grants = {"order": release.name, "rounds": env.handoffs}
            zd = None if zeno is None else zeno.to_dict()
            result = RunResult(rule=rule, transport=swarm.transport, path=path, run_id=swarm.run_id,
                               tallies=tally.result(rule, scenario.horizon), wall_time_s=wall,
                               horizon=scenario.horizon, diverged=div, grants=grants, zeno=zd)
            info = {"run_id": swarm.run_id, "transport": swarm.transport, "wall_time_s": wall,
                    "grants": grants,
                    "completed": error is None and diverged is None and zeno is None,
                    "virtual_time_reached_s": env.now / NS, "versions": versions}
            if div is not None:
                info["diverged"] = {"t": div["t"], "D": div["D"]}
            if why is not None:
                info["divergence"] = why
            if zd is not None:
                info["zeno"] = zd
            rec.finish({"tallies": result.tallies, "run_info": info})
            if live is not None:
                live.close()
    return result
