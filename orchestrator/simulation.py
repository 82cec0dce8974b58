"""One run of one rule on one scenario, over a swarm, recorded to MCAP.

The virtual clock (`orchestrator.clock.Clock`) orders what is due. Scheduled rules
(self-triggered): each agent's next instant is granted by `orchestrator.grants`, in conservative
parallel rounds or one instant at a time; all agents due at the same instant first sample, then
schedule (docs/paper.md, "Same instant"). Monitored rules
(event-triggered): windows of monitoring checks, each window an item of the clock, run by the
agents on their own. Nothing here reads wall-clock time except to report how long the run took.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from agent import rules, trace, wire
from agent.config import AgentConfig
from agent.records import (NS, ErrorRecord, EventRecord, FormationRecord, MessageRecord, Sample,
                           StateRecord)

from . import netloop, predloop
from .grants import parallel_loop, sequential_loop
from .clock import Clock, to_ns
from .network import Network
from .errors import RunDiverged, RunError
from .metrics import formation_spread
from .progress import Progress
from .recorder import Recorder
from .result import RunResult
from .swarm import InProcessSwarm, Swarm, ZenohSwarm
from .tallies import Tally

log = logging.getLogger(__name__)

#: Virtual time covered by one monitoring window command (the agents run its checks on their own).
WINDOW_S = 0.01

#: A run diverges when D(t) exceeds this many times max(D(0), 1), or is not finite.
DIVERGENCE_FACTOR = 1e4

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
    ``sequential``: grant a scheduled rule's instants one at a time, in time order, instead of
    in conservative parallel rounds (`orchestrator.grants`); the log is the same either way.
    """

    path: str | Path | None = None
    out_dir: str | Path = "logs"
    progress: bool | None = None
    on_start: Callable[[Swarm], None] | None = None
    live: int | None = None
    sequential: bool = False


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
        return ZenohSwarm(n_agents, run=run_id, connect=zenoh.connect, listen=zenoh.listen,
                          timeout=zenoh.timeout, start_timeout=zenoh.start_timeout,
                          launcher=zenoh.launcher)
    if transport == "inprocess":
        return InProcessSwarm(run_id)
    raise RunError(f"transport = {transport!r}: expected 'zenoh' or 'inprocess'")


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def log_path(out_dir: str | Path, scenario: Any, rule: str) -> Path:
    seed = f"seed{scenario.seed}" if scenario.seed is not None else "x0"
    return Path(out_dir) / f"{scenario.name}_{rule}_{seed}.mcap"


class _Books:
    """Everything recorded of a run: the log and its tallies, fed from the agents' reports.

    Grid samples are assembled per instant; an instant is written once every agent delivered
    it (p_i needs the neighbours' z there).
    """

    def __init__(self, rec: Recorder, tally: Tally, nbrs: dict[int, tuple[tuple[int, float], ...]],
                 record_ns: int) -> None:
        self.rec = rec
        self.tally = tally
        self.nbrs = nbrs
        self.n = len(nbrs)
        self.record_ns = record_ns
        self.pending: dict[int, dict[int, Sample]] = {}
        self.next_row = 0                 # the first grid instant not written yet
        self.index = dict.fromkeys(nbrs, 0)   # records carried by each agent's reports so far
        self.bound: float | None = None   # D beyond which the run has diverged (set at t = 0)

    def __call__(self, reports: dict[int, wire.Report]) -> None:
        rec, tally = self.rec, self.tally
        for i in sorted(reports):
            r = reports[i]
            k = self.index[i]
            for v in r.events:
                ev = EventRecord.from_wire(i, v)
                tally.event(ev)
                rec.event(ev, (i, k))
                k += 1
            for v in r.messages:
                m = MessageRecord.from_wire(v)
                tally.message(m)
                rec.message(m, (i, k))
                k += 1
            self.index[i] = k
            for v in r.telemetry:
                s = Sample.from_wire(v)
                self.pending.setdefault(s.t_ns, {})[i] = s
        self._flush()

    def release(self, upto_ns: int) -> None:
        """No record before ``upto_ns`` is to come from the agents: write what is held before
        it, and before the first grid row still missing a sample (its records come later)."""
        self.rec.release(min(upto_ns, self.next_row))

    def _flush(self) -> None:
        for g in sorted(self.pending):
            row = self.pending[g]
            if len(row) < self.n:
                break
            del self.pending[g]
            self.next_row = g + self.record_ns
            Z = np.array([row[i].z for i in range(1, self.n + 1)])
            for i in range(1, self.n + 1):
                s = row[i]
                p = np.zeros(Z.shape[1])
                for j, w in self.nbrs[i]:
                    p += w * (Z[j - 1] - Z[i - 1])
                self.rec.state(StateRecord(
                    g, i, s.x, s.x_hat, s.z, float(np.linalg.norm(p)),
                    float(np.linalg.norm(np.array(s.p_held) - p)), float(np.linalg.norm(s.eps))))
            D = formation_spread(Z)
            if self.bound is None:
                self.bound = DIVERGENCE_FACTOR * max(D, 1.0) if math.isfinite(D) else 0.0
            if math.isfinite(D):  # JSON holds no NaN or inf: such a D is said in the error
                f = FormationRecord(g, D)
                self.rec.formation(f)
                self.tally.formation(f)
            if not math.isfinite(D) or D > self.bound:
                raise RunDiverged(f"the formation diverged: D = {D:.4g} at t = {g / NS:.6g} s "
                                  f"(bound {self.bound:.4g} = {DIVERGENCE_FACTOR:g} x max(D(0), 1))",
                                  g / NS, D)


def run(scenario: Any, design: Any, rule: str, swarm: Swarm,
        options: RunOptions = RunOptions()) -> RunResult:
    """Run ``rule`` ("st", "et", ...) on ``scenario`` with the agents of ``swarm`` (not started
    yet; `make_swarm` makes one) and record it; returns the counts and figures.

    The MCAP file is finished, with its summary and an error record, even when the run fails;
    the error is then re-raised (a `RunError` names the agent at fault in ``agent``).
    """
    rules.load_plugins()
    rule_cls = rules.get_rule(rule)
    path = Path(options.path) if options.path is not None else log_path(options.out_dir, scenario, rule)
    conditions = tuple(rule_cls.conditions)
    configs = build_configs(scenario, design, rule, swarm.run)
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
    books = _Books(rec, tally, nbrs, to_ns(scenario.record_period))
    horizon_ns = to_ns(scenario.horizon)
    progress = options.progress is not False  # None: a bar on a terminal, else a line per 10 %
    bar = Progress(scenario.horizon, f"{rule} ({swarm.transport})") if progress else None
    # Over Zenoh the orchestrator mostly waits for agents: record on a second thread meanwhile.
    absorb = _Absorber(books, threaded=swarm.transport == "zenoh")

    def advanced(t: int) -> None:  # every loop has absorbed all it made before the clock moved on
        absorb.release(t)
        if bar is not None:
            bar.update_to(t / NS)

    clock = Clock(horizon_ns, advanced)
    grants = {"order": "sequential", "rounds": None}
    wall0 = time.perf_counter()
    error: BaseException | None = None
    diverged: RunDiverged | None = None
    try:
        swarm.start(configs)
        if options.on_start is not None:
            options.on_start(swarm)
        net = scenario.network
        pairs = [(i, j) for i in nbrs for j, _ in nbrs[i]]
        ideal = net is None or net.is_ideal(pairs)
        if rule_cls.mode == "predictive":
            predloop.run_loop(swarm, clock, nbrs, absorb, None if ideal else Network(net))
        elif not ideal:
            if rule_cls.mode == "scheduled":
                netloop.scheduled_loop(swarm, clock, nbrs, absorb, Network(net),
                                       net.reply_timeout(pairs), net.retries, scenario.n,
                                       scenario.C.shape[0], parallel=not options.sequential)
                grants = {"order": "sequential" if options.sequential else "parallel", "rounds": None}
            else:
                netloop.monitored_loop(swarm, clock, nbrs, to_ns(scenario.monitor_period), WINDOW_S,
                                       absorb, Network(net), scenario.n)
        elif rule_cls.mode == "scheduled" and options.sequential:
            grants["rounds"] = sequential_loop(swarm, clock, nbrs, absorb)
        elif rule_cls.mode == "scheduled":
            grants = {"order": "parallel",
                      "rounds": parallel_loop(swarm, clock, nbrs, absorb)}
        else:
            _monitored_loop(swarm, clock, sorted(nbrs), to_ns(scenario.monitor_period), absorb)
        absorb(swarm.command({i: wire.Finish(swarm.run, horizon_ns).encode() for i in nbrs}, "Finish"))
        absorb.drain()
        clock.advance(horizon_ns)
    except RunDiverged as exc:  # a result, not a failure: the run stops there, its log finished
        diverged = exc
        absorb.drain(reraise=False)
        rec.error(ErrorRecord(clock.now, None, f"RunDiverged: {exc}"))
    except BaseException as exc:
        error = exc
        absorb.drain(reraise=False)  # everything received is recorded before the error record
        agent = getattr(exc, "agent", None)
        what = (f"{type(exc).__name__}: {exc}" if isinstance(exc, Exception)
                else "interrupted")  # KeyboardInterrupt (SIGINT), SIGTERM, SystemExit
        rec.error(ErrorRecord(clock.now, agent, what))
        if isinstance(exc, RunError):
            raise RunError(f"{exc} [virtual time {clock.now / NS:.6f} s; the log {path} holds "
                           f"everything recorded up to then]", agent=agent) from None
        raise
    finally:
        trace.flush()  # the orchestrator's marks, when FORMATION_COSIM_TRACE is set
        if bar is not None:
            bar.close()
        try:
            swarm.close()
        finally:
            absorb.drain(reraise=False)
            wall = time.perf_counter() - wall0
            div = None if diverged is None else {"t": diverged.t, "D": finite_or_none(diverged.D)}
            result = RunResult(rule=rule, transport=swarm.transport, path=path, run_id=swarm.run,
                               tallies=tally.result(rule, scenario.horizon), wall_time_s=wall,
                               horizon=scenario.horizon, diverged=div, grants=grants)
            info = {"run_id": swarm.run, "transport": swarm.transport, "wall_time_s": wall,
                    "grants": grants,
                    "completed": error is None and diverged is None,
                    "virtual_time_reached_s": clock.now / NS}
            if div is not None:
                info["diverged"] = div
            rec.finish({"tallies": result.tallies, "run_info": info})
            if live is not None:
                live.close()
    return result


class _Absorber:
    """Hands the agents' reports to ``books``, on a second thread when ``threaded`` (FIFO, so
    the log is the same either way). `drain` waits until everything handed over is recorded;
    `release` passes on, in turn, that no record before an instant is to come."""

    def __init__(self, books: _Books, threaded: bool) -> None:
        self._books = books
        self._record = self._apply
        self._error: BaseException | None = None
        self._q: queue.SimpleQueue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q = queue.SimpleQueue()
            self._idle = threading.Event()
            self._idle.set()
            self._pending = 0
            self._lock = threading.Lock()
            self._thread = threading.Thread(target=self._work, name="recorder", daemon=True)
            self._thread.start()

    def _apply(self, item: dict | int) -> None:
        if isinstance(item, int):
            self._books.release(item)
        else:
            self._books(item)

    def release(self, upto_ns: int) -> None:
        self(upto_ns)  # type: ignore[arg-type]

    def __call__(self, reports: dict) -> None:
        if self._error is not None:
            raise self._error
        if self._q is None:
            self._record(reports)
            return
        with self._lock:
            self._pending += 1
            self._idle.clear()
        self._q.put(reports)

    def _work(self) -> None:
        assert self._q is not None
        while True:
            reports = self._q.get()
            if reports is None:
                return
            try:
                if self._error is None:
                    self._record(reports)
            except BaseException as exc:  # surfaced on the main thread
                self._error = exc
            with self._lock:
                self._pending -= 1
                if self._pending == 0:
                    self._idle.set()

    def drain(self, reraise: bool = True) -> None:
        if self._q is not None:
            self._idle.wait()
            if self._thread is not None and self._thread.is_alive() and not reraise:
                self._q.put(None)
                self._thread.join()
                self._q = None
        if reraise and self._error is not None:
            raise self._error


def _monitored_loop(swarm: Swarm, clock: Clock, agents: list[int], period_ns: int,
                    absorb: Callable) -> None:
    """Windows of monitoring checks; the agents publish and evaluate at every check inside."""
    per = max(1, int(math.floor(WINDOW_S * NS / period_ns)))
    clock.schedule(0, "window")
    while clock.pending():
        t0, _ = clock.pop_due()
        t1 = min(clock.horizon_ns, t0 + per * period_ns)
        absorb(swarm.command({i: wire.Window(swarm.run, t0, t1).encode() for i in agents},
                             f"Window [{t0}, {t1}) ns"))
        if t1 < clock.horizon_ns:
            clock.schedule(t1, "window")

