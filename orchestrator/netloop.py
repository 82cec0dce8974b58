"""A run's loops under a network (docs/network.md): the clock orders, by virtual time, every
query's delivery, every reply's arrival, reply timeouts and applications (scheduled rules), and
the publications of monitoring checks with their arrivals (monitored rules).

The `orchestrator.network.Network` decides each message's fate; the agents are told only when to
answer (`wire.Fetch`), when to apply and with which replies (`wire.Apply`), and which
publication each check uses (`wire.NetWindow`). Records of what the orchestrator decided (a
query's fate, a reply's arrival) are written with the agents' own.

Within one instant: samples, then query deliveries (answers), reply arrivals, timeouts, and last
applications; an answer therefore reports the state its agent holds before any application at
that same instant.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Callable

from agent import wire
from agent.core import fetch_rounds
from agent.records import KIND_PUBLICATION, KIND_QUERY, KIND_REPLY, MessageRecord

from .clock import Clock
from .errors import RunError
from .grants import later_instant
from .network import Network
from .swarm import Swarm, pipelined

P_SAMPLE, P_DELIVER, P_ARRIVE, P_TIMEOUT, P_APPLY = range(5)

Nbrs = dict[int, tuple[tuple[int, float], ...]]


@dataclass
class _Round:
    """One ST event of an agent, from its instant t_k to its application."""

    rid: int
    t_k: int
    waiting: set[int]
    attempt: int = 0
    done: bool = False


def _report(run: str, i: int, messages: list[MessageRecord]) -> wire.Report:
    """A report of agent i holding ``messages``: the orchestrator's records of its sends."""
    return wire.Report(run, i, None, -1, -1, [], [m.to_wire() for m in messages], [])


class _Fetches:
    """Fetch commands in flight (parallel grants): a Fetch by agent i reads the states of its
    targets and only adds to what i holds, so it may run while the loop goes on, until i gets
    another command or one of its targets applies. `wait` collects until none of the given
    agents is busy (issuing, or read by, a Fetch in flight)."""

    def __init__(self, swarm: Swarm, parallel: bool) -> None:
        self.swarm = pipelined(swarm)
        self.parallel = parallel
        self.flying: dict[int, tuple[set[int], list[tuple]]] = {}   # i -> (targets, expected replies)

    def submit(self, cmds: dict[int, bytes], expect: dict[int, list[tuple]], what: str) -> None:
        self.wait(set(cmds))
        self.swarm.submit(cmds, what)
        for i in cmds:
            self.flying[i] = ({m[1] for m in expect[i]}, expect[i])
        if not self.parallel:
            self.wait(set(cmds))

    def wait(self, agents: set[int] | None = None) -> None:
        while self.flying and (agents is None or any(
                i in agents or targets & agents for i, (targets, _) in self.flying.items())):
            for i, rep in self.swarm.collect().items():
                _, expect = self.flying.pop(i)
                got = [tuple(MessageRecord.from_wire(v).to_wire()[:5]) for v in rep.messages]
                if got != expect or rep.events or rep.telemetry:
                    raise RunError(f"agent {i} answered a Fetch with {got}; expected the replies "
                                   f"{expect}", agent=i)


def scheduled_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable, net: Network,
                   timeout_ns: int, retries: int, n: int, q: int, parallel: bool = True) -> None:
    """ST under a network: ask at t_k, answers at their arrivals, apply at the last reply's
    arrival or at the timeout (re-sending missing queries up to ``retries`` times).

    ``parallel``: Fetches run while the loop goes on (`_Fetches`); a reply's size, and so its
    fate, is known before it is made (its vectors have fixed sizes), so every draw of the network
    comes in the order of the sequential loop, and the log is the same."""
    run = swarm.run
    order = {i: tuple(j for j, _ in nbrs[i]) for i in nbrs}
    held: dict[int, dict[int, int]] = {i: {} for i in nbrs}   # i -> j -> answered-at, newest arrived
    rounds: dict[int, _Round] = {}
    rid = 0
    fetches = _Fetches(swarm, parallel)
    zn, zq = [0.0] * n, [0.0] * q   # a reply's vectors: only their lengths count for its size
    for i in sorted(nbrs):
        clock.schedule(0, ("sample", i), P_SAMPLE)

    def send_queries(i: int, targets, t: int, resent: bool) -> list[MessageRecord]:
        r = rounds[i]
        recs = []
        for j in sorted(targets):
            nbytes = wire.encoded_size(wire.StateQuery(run, t, i, j, wire.PHASE_SAMPLE))
            tr = net.send(t, i, j, nbytes)
            recs.append(MessageRecord(t, i, j, KIND_QUERY, nbytes, tr.arrival_ns, tr.fate, resent))
            if tr.arrival_ns >= 0:
                clock.schedule(tr.arrival_ns, ("deliver", i, j, t, r.rid), P_DELIVER)
        clock.schedule(t + timeout_ns, ("timeout", i, r.rid, r.attempt), P_TIMEOUT)
        return recs

    while clock.pending():
        t, prio, items = clock.pop_group()
        out: dict[int, wire.Report] = {}
        if prio == P_SAMPLE:
            for _, i in items:
                rid += 1
                rounds[i] = _Round(rid, t, set(order[i]))
                out[i] = _report(run, i, send_queries(i, order[i], t, False))
        elif prio == P_DELIVER:
            fetch: dict[int, list[tuple[int, int, int]]] = {}
            for _, i, j, sent, r_id in items:
                fetch.setdefault(i, []).append((j, sent, r_id))
            cmds, expect = {}, {}
            for i in sorted(fetch):
                f = fetch[i]
                rids = {j: r_id for j, _, r_id in f}
                targets = [j for j, _, _ in f]
                cmds[i] = wire.Fetch(run, t, targets, [s for _, s, _ in f]).encode()
                msgs, expect[i] = [], []
                # the replies, j -> i, sent now, in the order the agent makes them
                for j in (j for once in fetch_rounds(targets, [s for _, s, _ in f]) for j in once):
                    nbytes = wire.encoded_size(wire.StateReply(run, t, j, zn, zq, zn))
                    tr = net.send(t, j, i, nbytes)
                    msgs.append(MessageRecord(t, j, i, KIND_REPLY, nbytes, tr.arrival_ns, tr.fate))
                    expect[i].append((t, j, i, KIND_REPLY, nbytes))
                    if tr.arrival_ns >= 0:
                        clock.schedule(tr.arrival_ns, ("arrive", i, j, t, rids[j]), P_ARRIVE)
                out[i] = _report(run, i, msgs)
            fetches.submit(cmds, expect, f"Fetch at t = {t} ns")
        elif prio == P_ARRIVE:
            for _, i, j, answered, r_id in items:
                if answered > held[i].get(j, -1):
                    held[i][j] = answered
                r = rounds.get(i)
                if r is not None and r.rid == r_id and not r.done and j in r.waiting:
                    r.waiting.discard(j)
                    if not r.waiting:
                        r.done = True
                        clock.schedule(t, ("apply", i), P_APPLY)
        elif prio == P_TIMEOUT:
            for _, i, r_id, attempt in items:
                r = rounds.get(i)
                if r is None or r.rid != r_id or r.done or r.attempt != attempt:
                    continue
                if r.attempt < retries:
                    r.attempt += 1
                    out[i] = _report(run, i, send_queries(i, r.waiting, t, True))
                else:
                    r.done = True
                    clock.schedule(t, ("apply", i), P_APPLY)
        else:  # P_APPLY
            cmds = {}
            for _, i in items:
                cmds[i] = wire.Apply(run, t, rounds[i].t_k, [held[i].get(j, -1) for j in order[i]]).encode()
            fetches.wait(set(cmds))   # their own Fetches, and those reading them, are done
            reps = swarm.command(cmds, f"Apply at t = {t} ns")
            for i in sorted(reps):
                nxt = later_instant(i, t, reps[i].next_ns)
                del rounds[i]
                clock.schedule(nxt, ("sample", i), P_SAMPLE)
            out = reps
        if out:
            absorb(out)
    fetches.wait()


def monitored_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, period_ns: int, window_s: float,
                   absorb: Callable, net: Network, n: int) -> None:
    """ET under a network: every check's publications go on their links; each check uses, per
    neighbour, the newest publication arrived by then (an older one arriving later is ignored)."""
    run = swarm.run
    agents = sorted(nbrs)
    order = {i: tuple(j for j, _ in nbrs[i]) for i in agents}
    per = max(1, int(math.floor(window_s * 1e9 / period_ns)))
    pending: dict[tuple[int, int], list[tuple[int, int]]] = {(i, j): [] for i in agents for j in order[i]}
    newest: dict[tuple[int, int], int] = dict.fromkeys(pending, -1)
    zeros = [0.0] * n
    t0 = 0
    while t0 < clock.horizon_ns:
        clock.advance(t0)
        t1 = min(clock.horizon_ns, t0 + per * period_ns)
        first = -(-t0 // period_ns) * period_ns
        checks = range(first, min(t1, clock.horizon_ns), period_ns)
        use: dict[int, list[int]] = {i: [] for i in agents}
        transits = {}
        for t in checks:
            for j in agents:
                nbytes = wire.encoded_size(wire.Estimate(run, t, j, zeros))
                for i in order[j]:
                    tr = net.send(t, j, i, nbytes)
                    transits[t, j, i] = (tr, nbytes)
                    if tr.arrival_ns >= 0:
                        heapq.heappush(pending[i, j], (tr.arrival_ns, t))
            for i in agents:
                row = use[i]
                for j in order[i]:
                    heap = pending[i, j]
                    while heap and heap[0][0] <= t:
                        _, s = heapq.heappop(heap)
                        if s > newest[i, j]:
                            newest[i, j] = s
                    row.append(newest[i, j])
        reps = swarm.command({i: wire.NetWindow(run, t0, t1, use[i]).encode() for i in agents},
                             f"Window [{t0}, {t1}) ns")
        for i in sorted(reps):
            rep = reps[i]
            msgs = []
            for v in rep.messages:
                m = MessageRecord.from_wire(v)
                got = transits.get((m.t_ns, m.sender, m.receiver))
                if m.kind != KIND_PUBLICATION or got is None or got[1] != m.nbytes:
                    raise RunError(f"agent {i} sent a {m.kind} of {m.nbytes} bytes to {m.receiver} at "
                                   f"{m.t_ns} ns the network did not expect", agent=i)
                tr = got[0]
                msgs.append(MessageRecord(m.t_ns, m.sender, m.receiver, m.kind, m.nbytes,
                                          tr.arrival_ns, tr.fate).to_wire())
            reps[i] = wire.Report(rep.run, i, None, -1, rep.next_ns, rep.events, msgs, rep.telemetry)
        absorb(reps)
        t0 = t1
