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
from agent.records import KIND_PUBLICATION, KIND_QUERY, MessageRecord

from .clock import Clock
from .errors import RunError
from .network import Network
from .swarm import Swarm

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


def scheduled_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable, net: Network,
                   timeout_ns: int, retries: int) -> None:
    """ST under a network: ask at t_k, answers at their arrivals, apply at the last reply's
    arrival or at the timeout (re-sending missing queries up to ``retries`` times)."""
    run = swarm.run
    order = {i: tuple(j for j, _ in nbrs[i]) for i in nbrs}
    held: dict[int, dict[int, int]] = {i: {} for i in nbrs}   # i -> j -> answered-at, newest arrived
    rounds: dict[int, _Round] = {}
    rid = 0
    for i in sorted(nbrs):
        clock.schedule(0, ("sample", i), P_SAMPLE)

    def send_queries(i: int, targets, t: int, resent: bool) -> list[MessageRecord]:
        r = rounds[i]
        recs = []
        for j in sorted(targets):
            nbytes = len(wire.StateQuery(run, t, i, j, wire.PHASE_SAMPLE).encode())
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
            reps = swarm.command({i: wire.Fetch(run, t, [j for j, _, _ in f], [s for _, s, _ in f]).encode()
                                  for i, f in fetch.items()}, f"Fetch at t = {t} ns")
            for i in sorted(reps):
                rep = reps[i]
                rids = {j: r_id for j, _, r_id in fetch[i]}
                msgs = []
                for v in rep.messages:  # the replies, j -> i, sent now
                    m = MessageRecord.from_wire(v)
                    tr = net.send(m.t_ns, m.sender, m.receiver, m.nbytes)
                    msgs.append(MessageRecord(m.t_ns, m.sender, m.receiver, m.kind, m.nbytes,
                                              tr.arrival_ns, tr.fate))
                    if tr.arrival_ns >= 0:
                        clock.schedule(tr.arrival_ns, ("arrive", i, m.sender, m.t_ns, rids[m.sender]), P_ARRIVE)
                out[i] = wire.Report(rep.run, i, None, -1, rep.next_ns, rep.events,
                                     [m.to_wire() for m in msgs], rep.telemetry)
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
            reps = swarm.command(cmds, f"Apply at t = {t} ns")
            for i in sorted(reps):
                nxt = reps[i].next_ns
                if nxt <= t:
                    raise RunError(f"agent {i} asked for t = {nxt} ns at t = {t} ns; expected a later "
                                   f"instant", agent=i)
                del rounds[i]
                clock.schedule(nxt, ("sample", i), P_SAMPLE)
            out = reps
        if out:
            absorb(out)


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
    sizes: dict[tuple[int, int], int] = {}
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
                key = (t.bit_length(), j)
                nbytes = sizes.get(key)
                if nbytes is None:
                    nbytes = sizes[key] = len(wire.Estimate(run, t, j, zeros).encode())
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
