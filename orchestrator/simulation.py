"""The virtual clock: one run of one rule on one scenario, over a swarm, recorded to MCAP.

Virtual time is integer nanoseconds. Scheduled rules (self-triggered): a queue ordered by
(time, agent id); all agents due at the same instant first sample, then schedule (DESIGN.md,
"Same instant"); a grant is never earlier than one already made. Monitored rules
(event-triggered): the checks of a monitoring period, run by the agents in windows.
Nothing here reads wall-clock time except to report how long the run took.
"""

from __future__ import annotations

import heapq
import math
import queue
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from agent import trace, wire
from agent.config import AgentConfig
from agent.rules import get_rule
from agent.triggering import COND_INIT

from .errors import RunError
from .metrics import formation_spread, settling_report
from .recorder import Recorder
from .swarm import InProcessSwarm, Swarm, ZenohSwarm

NS = 1_000_000_000
#: Virtual time covered by one monitoring window command (the agents run its checks on their own).
WINDOW_S = 0.01


def to_ns(seconds: float) -> int:
    return int(round(seconds * NS))


def build_configs(scenario: Any, design: Any, rule: str, run: str) -> list[AgentConfig]:
    """Every agent's configuration from the resolved scenario and its design."""
    get_rule(rule)  # fail early on an unknown rule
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
            rule_params={},
        ))
    return cfgs


@dataclass
class AgentTally:
    """Counts for one agent, built from the reports as the run goes."""

    id: int
    triggers: Counter = field(default_factory=Counter)
    sent: Counter = field(default_factory=Counter)
    received: Counter = field(default_factory=Counter)
    bytes_sent: int = 0
    bytes_received: int = 0
    sample_times: list[int] = field(default_factory=list)

    def to_json(self, conditions: tuple[str, ...]) -> dict:
        gaps = np.diff(np.array(self.sample_times, dtype=np.int64)) if len(self.sample_times) > 1 else None
        by_cond = {c: int(self.triggers.get(c, 0)) for c in conditions}
        for c, k in self.triggers.items():
            if c not in by_cond and c != COND_INIT:
                by_cond[c] = int(k)
        return {
            "id": self.id,
            "triggers": {"total": sum(by_cond.values()), "by_condition": by_cond},
            "messages": {
                "sent": int(sum(self.sent.values())), "received": int(sum(self.received.values())),
                "bytes_sent": self.bytes_sent, "bytes_received": self.bytes_received,
                "sent_by_kind": dict(sorted(self.sent.items())),
                "received_by_kind": dict(sorted(self.received.items())),
            },
            "inter_event": {
                "mean_s": float(gaps.mean() / NS) if gaps is not None else None,
                "min_s": float(gaps.min() / NS) if gaps is not None else None,
            },
        }


class _Telemetry:
    """Assembles the agents' grid samples; writes a grid instant once every agent delivered it."""

    def __init__(self, n_agents: int, neighbours: dict[int, tuple[tuple[int, float], ...]],
                 recorder: Recorder) -> None:
        self.n = n_agents
        self.nbrs = neighbours
        self.rec = recorder
        self.pending: dict[int, dict[int, list]] = {}
        self.t: list[float] = []
        self.D: list[float] = []

    def add(self, agent: int, samples: list) -> None:
        for s in samples:
            self.pending.setdefault(int(s[0]), {})[agent] = s

    def flush(self) -> None:
        for g in sorted(self.pending):
            row = self.pending[g]
            if len(row) < self.n:
                break
            del self.pending[g]
            Z = np.array([row[i][3] for i in range(1, self.n + 1)])
            for i in range(1, self.n + 1):
                _, x, x_hat, z, p_held, eps = row[i]
                p = np.zeros(Z.shape[1])
                for j, w in self.nbrs[i]:
                    p += w * (Z[j - 1] - Z[i - 1])
                self.rec.state(i, {
                    "t": g / NS, "t_ns": g, "agent": i, "x": x, "x_hat": x_hat, "z": z,
                    "p_norm": float(np.linalg.norm(p)),
                    "e_norm": float(np.linalg.norm(np.array(p_held) - p)),
                    "eps_norm": float(np.linalg.norm(eps)),
                })
            D = formation_spread(Z)
            self.rec.formation(g, D)
            self.t.append(g / NS)
            self.D.append(D)


@dataclass(frozen=True)
class RunResult:
    """What a run produced: the log, the counts per agent, and the figures of the formation."""

    strategy: str
    transport: str
    path: Path
    run_id: str
    conditions: tuple[str, ...]
    agents: tuple[dict, ...]
    settling: dict
    wall_time_s: float
    horizon: float

    @property
    def total_triggers(self) -> int:
        return sum(a["triggers"]["total"] for a in self.agents)

    @property
    def total_messages(self) -> int:
        return sum(a["messages"]["sent"] for a in self.agents)

    @property
    def min_inter_event_s(self) -> float | None:
        vals = [a["inter_event"]["min_s"] for a in self.agents if a["inter_event"]["min_s"] is not None]
        return min(vals) if vals else None

    def tallies(self) -> dict:
        """The object `count --json` prints (DESIGN.md, "Command line")."""
        return {
            "strategy": self.strategy,
            "conditions": list(self.conditions),
            "agents": list(self.agents),
            "totals": {"triggers": self.total_triggers, "messages": self.total_messages,
                       "bytes": sum(a["messages"]["bytes_sent"] for a in self.agents)},
            "settling": self.settling,
            "min_inter_event_s": self.min_inter_event_s,
            "horizon": self.horizon,
        }


def log_path(out_dir: str | Path, scenario: Any, rule: str) -> Path:
    seed = f"seed{scenario.seed}" if scenario.seed is not None else "x0"
    return Path(out_dir) / f"{scenario.name}_{rule}_{seed}.mcap"


def run(scenario: Any, design: Any, rule: str, *, transport: str = "zenoh",
        out_dir: str | Path = "logs", path: str | Path | None = None, connect: str | None = None,
        listen: str | None = None, launcher: str = "fork", run_id: str | None = None,
        timeout: float = 10.0, start_timeout: float = 60.0, progress: bool | None = None,
        on_swarm: Callable[[Swarm], None] | None = None) -> RunResult:
    """Run ``rule`` ("st", "et", ...) on ``scenario`` and record it; returns the counts and figures.

    ``transport`` is "zenoh" (agent processes) or "inprocess". Over Zenoh, ``launcher`` says how
    agents start ("fork", "exec", or "none": by hand, with ``run_id`` and the router endpoint,
    ``listen`` for the embedded router or ``connect`` for yours). The MCAP file is finished, with
    its summary and an error record, even when the run fails; the error is then re-raised.
    """
    rule_cls = get_rule(rule)
    if transport == "zenoh":
        swarm: Swarm = ZenohSwarm(scenario.n_agents, run=run_id, connect=connect, listen=listen,
                                  timeout=timeout, start_timeout=start_timeout, launcher=launcher)
    elif transport == "inprocess":
        swarm = InProcessSwarm(run_id)
    else:
        raise RunError(f"transport must be 'zenoh' or 'inprocess'; got {transport!r}")
    path = Path(path) if path is not None else log_path(out_dir, scenario, rule)
    conditions = tuple(rule_cls.conditions)
    rec = Recorder(path, scenario.n_agents, {
        "scenario": scenario.to_dict(), "design": design.to_dict(),
        "run": {"strategy": rule, "mode": rule_cls.mode, "conditions": list(conditions)},
    })
    tallies = {i: AgentTally(i) for i in range(1, scenario.n_agents + 1)}
    nbrs = {i: tuple(scenario.graph.neighbours(i)) for i in tallies}
    tele = _Telemetry(scenario.n_agents, nbrs, rec)
    horizon_ns = to_ns(scenario.horizon)
    if progress is None:
        progress = sys.stderr.isatty()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=scenario.horizon, unit="s", desc=f"{rule} ({transport})", leave=False,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s virtual [{elapsed}<{remaining}]")
    clock = {"t": 0}

    def advance(t_ns: int) -> None:
        if bar is not None and t_ns > clock["t"]:
            bar.update((min(t_ns, horizon_ns) - clock["t"]) / NS)
        clock["t"] = max(clock["t"], min(t_ns, horizon_ns))

    def record(reports: dict[int, wire.Report]) -> None:
        for i in sorted(reports):
            r = reports[i]
            for ev in r.events:
                t_ns, cond, n_p, n_e, n_eps, next_ns, details = ev
                tallies[i].triggers[cond] += 1
                tallies[i].sample_times.append(t_ns)
                rec.event(i, {
                    "t": t_ns / NS, "t_ns": t_ns, "agent": i, "condition": cond, "p_norm": n_p,
                    "e_norm": n_e, "eps_norm": n_eps,
                    "next_t": next_ns / NS if next_ns >= 0 else None,
                    "T1": details.get("T1"), "T2": details.get("T2"), "details": details,
                })
            for t_ns, s, d, kind, nb in r.messages:
                tallies[s].sent[kind] += 1
                tallies[s].bytes_sent += nb
                tallies[d].received[kind] += 1
                tallies[d].bytes_received += nb
                rec.message(t_ns, s, d, kind, nb)
            tele.add(i, r.telemetry)
        tele.flush()

    # Over Zenoh the orchestrator mostly waits for agents: record on a second thread meanwhile.
    absorb = _Absorber(record, threaded=transport == "zenoh")
    wall0 = time.perf_counter()
    error: BaseException | None = None
    try:
        swarm.start(build_configs(scenario, design, rule, swarm.run))
        if on_swarm is not None:
            on_swarm(swarm)
        if rule_cls.mode == "scheduled":
            _scheduled_loop(swarm, scenario, nbrs, horizon_ns, absorb, advance)
        else:
            _monitored_loop(swarm, scenario, horizon_ns, absorb, advance)
        absorb(swarm.command({i: wire.Finish(swarm.run, horizon_ns).encode() for i in tallies}, "Finish"))
        absorb.drain()
        advance(horizon_ns)
    except BaseException as exc:
        error = exc
        absorb.drain(reraise=False)  # everything received is recorded before the error record
        agent = getattr(exc, "agent", None)
        what = (f"{type(exc).__name__}: {exc}" if isinstance(exc, Exception)
                else "interrupted")  # KeyboardInterrupt (SIGINT), SIGTERM, SystemExit
        rec.error(clock["t"], agent, what)
        if isinstance(exc, RunError):
            raise RunError(f"{exc} [virtual time {clock['t'] / NS:.6f} s; the log {path} holds "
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
            t_arr, D_arr = np.array(tele.t), np.array(tele.D)
            result = RunResult(
                strategy=rule, transport=transport, path=path, run_id=swarm.run,
                conditions=conditions,
                agents=tuple(tallies[i].to_json(conditions) for i in sorted(tallies)),
                settling=settling_report(t_arr, D_arr), wall_time_s=wall, horizon=scenario.horizon)
            rec.finish({
                "tallies": result.tallies(),
                "run_info": {"run_id": swarm.run, "transport": transport, "wall_time_s": wall,
                             "completed": error is None, "virtual_time_reached_s": clock["t"] / NS},
            })
    return result


class _Absorber:
    """Hands the agents' reports to ``record``, on a second thread when ``threaded`` (FIFO, so
    the log is the same either way). `drain` waits until everything handed over is recorded."""

    def __init__(self, record: Callable[[dict], None], threaded: bool) -> None:
        self._record = record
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


def _scheduled_loop(swarm: Swarm, scenario: Any, nbrs: dict[int, tuple[tuple[int, float], ...]],
                    horizon_ns: int, absorb: Callable, advance: Callable) -> None:
    """Grant each agent its instants in (time, agent id) order; same instant: sample, then schedule."""
    queue = [(0, i) for i in sorted(nbrs)]
    heapq.heapify(queue)
    last = 0
    while queue and queue[0][0] < horizon_ns:
        t = queue[0][0]
        if t < last:
            raise RunError(f"virtual clock would go back from {last} ns to {t} ns")
        last = t
        batch = []
        while queue and queue[0][0] == t:
            batch.append(heapq.heappop(queue)[1])
        due = set(batch)
        cot = {i: [j for j, _ in nbrs[i] if j in due] for i in batch}
        advance(t)
        reports = swarm.command({i: wire.Grant(swarm.run, t, cot[i]).encode() for i in batch},
                                f"Grant at t = {t} ns")
        second = {i: wire.Schedule(swarm.run, t, cot[i]).encode() for i in batch if cot[i]}
        if second:
            later = swarm.command(second, f"Schedule at t = {t} ns")
            for i, r in later.items():  # merge each agent's two reports in order
                a = reports[i]
                reports[i] = wire.Report(a.run, a.agent, None, r.next_ns, a.events + r.events,
                                         a.messages + r.messages, a.telemetry + r.telemetry)
        absorb(reports)
        for i in batch:
            nxt = reports[i].next_ns
            if nxt <= t:
                raise RunError(f"agent {i} asked for t = {nxt} ns at t = {t} ns; expected a later instant")
            heapq.heappush(queue, (nxt, i))


def _monitored_loop(swarm: Swarm, scenario: Any, horizon_ns: int, absorb: Callable,
                    advance: Callable) -> None:
    """Windows of monitoring checks; the agents publish and evaluate at every check inside."""
    h = to_ns(scenario.monitor_period)
    per = max(1, int(math.floor(WINDOW_S * NS / h)))
    t0 = 0
    agents = list(range(1, scenario.n_agents + 1))
    while t0 < horizon_ns:
        t1 = min(horizon_ns, t0 + per * h)
        advance(t0)
        absorb(swarm.command({i: wire.Window(swarm.run, t0, t1).encode() for i in agents},
                             f"Window [{t0}, {t1}) ns"))
        t0 = t1
